"""Statistics of a results folder's repeated runs, for the report: groups, intervals, pairwise tests, claims.

Runs are grouped by task and scenario; within a group each controller (its
label: the controller, or the gain file when a study gave it another) has one
run per seed. Per group and controller every summary metric gets
:func:`.stats.describe` (mean, median, the Student-t interval of the mean and,
beside it, the bootstrap BCa interval). Rates are per run: a run reaches all
its moves or not, recovers from all its pushes or not, and the share of runs
gets a Wilson interval over the runs. The moves and pushes of one run are not
independent trials, so they are never pooled as such (their totals stand
beside the rate). Every pair of controllers is compared on the seeds both ran
(:func:`.stats.paired`, Holm over the pairs of one metric in one group).

:func:`claim_evidence` judges the paper's claims (report section 7). Each claim
is split into the parts it asserts (:class:`Part`), on samples pooled over
every task, scenario and seed the controllers ran; α = 1 − confidence:

* a comparative part ("MRAC faster than AIC") rests on the paired differences:
  their Student-t interval of the mean (it keeps its coverage at n = 6, BCa
  does not: :mod:`.stats`) and the Wilcoxon signed-rank test (two-sided), its
  p Holm-adjusted over the claim's own tests (the family: the tested parts of
  one claim). Supported only where the interval excludes the other answer AND
  the adjusted p ≤ α; contradicted where the interval excludes the claim and
  the adjusted p ≤ α; "too few seeds" where the smallest adjusted p the family
  can reach at this n (:func:`.stats.holm_floor`) exceeds α, with the seeds it
  would need; else unclear.
* an equivalence part ("the same time", "within a factor 2") is TOST: the
  interval inside the stated range and both one-sided signed-rank tests against
  its ends (p = the larger), Holm over the family.
* a rate part ("reach the poses", "joint 2 worst") is a share of runs with its
  Wilson interval against a stated level: supported where the lower bound ≥
  the level, contradicted where the upper bound < the level, "too few runs"
  below the :func:`.stats.wilson_min_n` runs that could ever show it.

A claim agrees when every part is supported; a contradicted part makes it
"partly" (or "disagrees" when no part is supported); otherwise it is "too few
seeds" when a part could not be decided at this n, else inconclusive. The
verdict names the parts that failed. :func:`claims_table` lists every part.
With one seed per controller and group there is nothing to put an interval
on: :attr:`StudyStats.repeated` is False and the report says the numbers are
single samples.
"""
from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats as sp_stats

from panda_bench_sim.contract.physics import PHYSICS, physics_of

from . import stats
from .analysis import NEGATIVE_CONTROLS, PAPER_LABELS, SuiteAnalysis, controller_order, scenario_data
from .table_format import PAPER_TABLE, Table, fmt

# Summary metrics described per controller: (summary key, label, unit).
METRICS = [
    ("time_to_reach_charged_mean_s", "time to reach, a missed move charged its segment length", "s"),
    ("time_to_reach_mean_s", "time to reach (reached moves only)", "s"),
    ("cycle_time_s", "cycle time", "s"),
    ("rmse_rad", "tracking RMSE", "rad"),
    ("ee_rmse_m", "EE tracking RMSE", "m"),
    ("steady_state_error_max_rad", "worst steady-state error", "rad"),
    ("overshoot_max_pct", "worst overshoot", "%"),
    ("hp_rms_Nm", "high-pass torque RMS (worst joint)", "N·m"),
    ("tv_rate_Nm_s", "torque total variation", "N·m/s"),
    ("hf_ratio", "HF power ratio", "1"),
    ("saturation_ratio", "saturation ratio", "1"),
    ("effort_energy_N2m2s", "effort energy ∫τ²", "N²·m²·s"),
    ("response_time_mean_s", "push response time", "s"),
    ("peak_deviation_max_rad", "push peak deviation", "rad"),
    ("push_tv_rate_Nm_s", "torque total variation during pushes", "N·m/s"),
]
# Metrics compared pairwise (a table row per pair of controllers).
PAIRWISE = ["time_to_reach_charged_mean_s", "time_to_reach_mean_s", "rmse_rad", "hp_rms_Nm", "tv_rate_Nm_s",
            "hf_ratio", "effort_energy_N2m2s", "response_time_mean_s"]
# Panels of the interval figure: (summary key, axis label).
FIGURE_METRICS = [("time_to_reach_charged_mean_s", "time to reach, misses charged (s)"),
                  ("rmse_rad", "tracking RMSE (rad)"), ("hp_rms_Nm", "high-pass torque RMS (N·m)"),
                  ("hf_ratio", "HF power ratio"), ("effort_energy_N2m2s", "effort energy (N²·m²·s)"),
                  ("response_time_mean_s", "push response (s)")]
BASIC = ("joint_effort_controller", "joint_position_controller", "joint_velocity_controller")
ADVANCED = ("aic", "mrac")
# "Reaches the poses": the share of runs that reach every move is at least this (its Wilson lower bound);
# 16 runs per controller can show it at 95 % (stats.wilson_min_n), the 73 a level of 0.95 takes no study has.
ACCURACY_RATE = 0.8
MAJORITY = 0.5         # "joint 2 worst", "above on every joint": in most runs (Wilson lower bound ≥ 0.5)
MUCH_MORE = 2.0        # "much more": the geometric mean of the paired ratios is at least this
SAME_TIME = (0.2, 0.1)  # "the same time": the paired difference within ±max(20 % of the pooled mean, 0.1 s)
JITTER = "hp_rms_Nm"   # the jitter metric of the claims (does not grow with the motion's own slow torque)
TIME = "time_to_reach_charged_mean_s"  # the time-to-reach metric of the claims (misses charged)

# The paper's claims (Zhang & Liu 2021), as section 7 words them.
CLAIM_TEXT = {
    "accuracy": "All five controllers reach the poses (accuracy)",
    "basic_same_time": "The three basic controllers take the same time to reach the poses",
    "basic_jitter": "Position and velocity PID jitter visibly in effort (position worst, all joints, whole task); "
                    "the effort controller shows none",
    "mrac_faster": "MRAC completes the cycle faster than AIC (about 20 s vs 30 s)",
    "mrac_jitter": "MRAC jitters much more than AIC (joint 2 worst)",
    "aic_smoother_push": "AIC reacts more smoothly to the force than MRAC",
    "response_times": "Response times after the force: effort 0.3, position 0.1, velocity 0.2, AIC 0.3, MRAC 0.1 s",
}
# What each metric of the claims is (the claims table's definitions).
CLAIM_METRICS = {
    "moves_all_reached": "a run reaches every one of its moves (every joint within abs_band_rad of the target "
                         "until the segment ends) or not; the share of runs, each run one trial, tasks and "
                         "scenarios pooled",
    TIME: "per run, the mean time to reach over its moves, a missed move charged its whole segment length (the "
          "penalty, so misses cannot look fast); paired on task, scenario and seed",
    JITTER: "per run, the RMS of the high-passed applied torque (above hf_cutoff_hz), largest over the joints; "
            "paired on task, scenario and seed",
    "hp_rms_Nm per joint": "per run and joint, the RMS of the high-passed applied torque; the share of seed pairs "
                           "where the first controller is above the second on all seven joints",
    "hp_rms_worst_joint": "per run, the joint with the largest high-pass torque RMS; the share of runs where it is "
                          "panda_joint2",
    "push_tv_rate_Nm_s": "per run, the applied torque's total variation rate in the push windows, mean over its "
                         "pushes; paired on task, scenario and seed",
    "push_tv_excess_mean_Nm_s": "per run, what its pushes added to the applied torque's total variation rate: the "
                                "push window's minus the same-seed undisturbed twin's, mean over its pushes; paired "
                                "on task, scenario and seed",
    "response_time_mean_s": "per run, push duration + time until every joint is back within the recovery band, "
                            "mean over its pushes",
}


def scenario_of(run) -> str:
    s = run.config.get("scenario")
    if isinstance(s, dict):
        return str(s.get("name") or "ideal")
    return str(s) if isinstance(s, str) and s else "ideal"


def _values(v) -> str:
    """A scenario number or per-joint list, as the text shows it."""
    def one(x: float) -> str:
        return f"{x:.4g}" if abs(x) >= 1 else f"{x:.3g}"

    if isinstance(v, (list, tuple)):
        vals = sorted({float(x) for x in v})
        return one(vals[0]) if len(vals) == 1 else f"{one(vals[0])}–{one(vals[-1])}"
    return one(float(v))


def _nonzero(v) -> bool:
    if isinstance(v, (list, tuple)):
        return any(isinstance(x, (int, float)) and x != 0 for x in v)
    return isinstance(v, (int, float)) and not isinstance(v, bool) and v != 0


def scenario_effects(data: dict) -> tuple[list[str], list[str]]:
    """What a scenario (:func:`scenario_data`) puts between the controller and the plant: (noise: sensor noise,
    quantization, torque noise; other: the velocity estimate, delay, rate limit, command filter, interface)."""
    sensors = data.get("sensors") if isinstance(data.get("sensors"), dict) else {}
    act = data.get("actuation") if isinstance(data.get("actuation"), dict) else {}
    noise, other = [], []
    for key, text, unit in (("position_noise_std", "position noise σ", "rad"),
                            ("velocity_noise_std", "velocity noise σ", "rad/s"),
                            ("position_resolution", "position quantization", "rad")):
        if _nonzero(sensors.get(key)):
            noise.append(f"{text} {_values(sensors[key])} {unit}")
    if _nonzero(act.get("torque_noise_std")):
        noise.append(f"torque noise σ {_values(act['torque_noise_std'])} N·m")
    est = sensors.get("velocity_estimate")
    if isinstance(est, dict):
        other.append(f"velocity estimated from the measured positions ({_values(est.get('cutoff_hz', 0))} Hz "
                     "low-pass)")
    if _nonzero(act.get("delay_ticks")):
        other.append(f"command delay {act['delay_ticks']} tick(s)")
    if _nonzero(act.get("torque_rate_limit")):
        other.append(f"torque-rate limit {_values(act['torque_rate_limit'])} N·m/s")
    if _nonzero(act.get("command_filter_hz")):
        other.append(f"command low-pass {_values(act['command_filter_hz'])} Hz")
    if data.get("interface"):
        other.append(f"interface {data['interface']}")
    return noise, other


def plant_text(runs) -> str:
    """What the scenarios of ``runs`` (RunAnalysis or Run objects) say about where chatter can come from,
    generated from their recorded YAML: never "no sensor noise" on a scenario that has some, and no claim
    either way for a scenario whose definition the runs do not carry."""
    seen: dict[str, tuple] = {}
    for r in runs:
        run = getattr(r, "run", r)
        name = scenario_of(run)
        if name in seen:
            continue
        s = run.config.get("scenario")
        recorded = isinstance(s, dict) and bool(s.get("text"))
        seen[name] = scenario_effects(scenario_data(run)) if recorded or name == "ideal" else None
    if not seen:
        return ""
    described = []
    for name, eff in sorted(seen.items()):
        if eff is None:
            described.append(f"{name}: its definition is not recorded with the runs")
        else:
            described.append(f"{name}: " + (", ".join(eff[0] + eff[1]) or "exact sensors, no torque noise"))
    text = "scenario " + "; ".join(described)
    if any(eff is not None and eff[0] for eff in seen.values()):
        return text + " — so chatter can come from the measurement noise the loop amplifies, not only from the " \
                      "loop itself (derivative kicks on steps, saturation)"
    if any(eff is None for eff in seen.values()):
        return text + " — so these runs cannot say whether sensor noise adds to the chatter"
    return text + " — no sensor or torque noise, so chatter can only come from the loop itself (derivative " \
                  "kicks on steps, saturation)"


def seed_of(run) -> int:
    s = run.config.get("seed", 0)
    return int(s) if isinstance(s, (int, float)) and not isinstance(s, bool) else 0


def label_of(run) -> str:
    """The controller, or the gain file's name when the run used a gain file other than the shipped one."""
    ctrl = run.controller
    cfg = run.config.get("controller")
    gains = cfg.get("gains_file") if isinstance(cfg, dict) else None
    if not gains:
        return ctrl
    stem = Path(str(gains)).stem
    return ctrl if stem in (ctrl, f"{ctrl}.{run.plant}") else stem


def metric_value(ra, key: str) -> float:
    if key == "push_tv_rate_Nm_s":
        v = [d["all"]["tv_rate_Nm_s"] for d in ra.metrics["disturbances"]]
        v = [float(x) for x in v if isinstance(x, (int, float)) and math.isfinite(x)]
        return float(np.mean(v)) if v else math.nan
    v = ra.metrics["summary"].get(key)
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else math.nan


def display(label: str) -> str:
    return PAPER_LABELS.get(label, label)


def all_reached(summary: dict) -> bool | None:
    """Did the run reach every one of its moves? None when it had none."""
    n = int(summary.get("moves") or 0)
    if n <= 0:
        return None
    v = summary.get("moves_all_reached")
    return v if isinstance(v, bool) else int(summary.get("moves_reached") or 0) == n


def all_recovered(summary: dict) -> bool | None:
    """Did the run recover from every one of its pushes? None when it had none."""
    n = int(summary.get("pushes") or 0)
    return None if n <= 0 else int(summary.get("pushes_recovered") or 0) == n


# Per-run rates: (what, the run's outcome, its sub-events (k key, n key) reported beside it).
RATES = [("runs reaching every move", all_reached, "moves_reached", "moves"),
         ("runs recovering from every push", all_recovered, "pushes_recovered", "pushes")]


def run_rate(summaries: list[dict], outcome, confidence: float = 0.95) -> stats.Rate:
    """The share of runs whose ``outcome`` (:func:`all_reached`, :func:`all_recovered`) is True, among those
    where it is defined, with its Wilson interval: every run one trial."""
    got = [outcome(s) for s in summaries]
    got = [g for g in got if g is not None]
    return stats.wilson(sum(got), len(got), confidence)


@dataclass
class StudyStats:
    settings: stats.BootstrapSettings
    groups: list[tuple[str, str]]                      # (task, scenario)
    controllers: list[str]                             # labels, in the report's order
    seeds: dict[tuple[str, str], list[int]]            # group → seeds seen
    values: dict[tuple[str, str, str], dict[int, object]]  # (label, task, scenario) → {seed: RunAnalysis}
    descriptions: list[dict] = field(default_factory=list)
    rates: list[dict] = field(default_factory=list)
    comparisons: list[dict] = field(default_factory=list)

    @property
    def repeated(self) -> bool:
        """Some controller ran a task and scenario with more than one seed."""
        return any(len(v) > 1 for v in self.values.values())

    def runs(self, label: str, pushed_only: bool = False) -> dict[tuple, object]:
        """{(task, scenario, seed): RunAnalysis} of one controller over every group: the pairing key."""
        out = {}
        for (lab, task, scen), by_seed in self.values.items():
            if lab != label:
                continue
            for seed, ra in by_seed.items():
                if pushed_only and not ra.metrics["disturbances"]:
                    continue
                out[(task, scen, seed)] = ra
        return out

    def samples(self, label: str, key: str, pushed_only: bool = False) -> dict[tuple, float]:
        """{(task, scenario, seed): value} of one controller over every group: the pairing key of the claims."""
        return {k: metric_value(ra, key) for k, ra in self.runs(label, pushed_only).items()}

    def as_dict(self) -> dict:
        return {"bootstrap": self.settings.as_dict(), "repeated": self.repeated,
                "intervals": "t: Student-t interval of the mean (the claims use it); ci: bootstrap "
                             f"{self.settings.method} beside it; rates: Wilson over runs",
                "groups": [{"task": t, "scenario": s, "seeds": self.seeds[(t, s)]} for t, s in self.groups],
                "descriptions": self.descriptions, "rates": self.rates, "comparisons": self.comparisons}


def _stats_job(job):
    """One bootstrap (a worker process's job): ``stats.describe`` or ``stats.paired`` of its samples."""
    (kind, *samples), settings = job
    return stats.describe(*samples, settings) if kind == "describe" else stats.paired(*samples, settings)


def _stats_key(kind: str, *samples) -> tuple:
    return (kind, *(np.asarray(x, dtype=float).tobytes() for x in samples))


def _bootstraps(values: dict, groups: list, controllers: list, settings, pool) -> dict:
    """Every describe and paired comparison :func:`study_stats` makes, computed on ``pool`` (each bootstrap
    seeds its own generator from the settings, so where it runs changes nothing): {key: result}."""
    jobs = []
    for task, scen in groups:
        present = [c for c in controllers if (c, task, scen) in values]
        for c in present:
            runs = values[(c, task, scen)]
            jobs += [("describe", [metric_value(ra, key) for ra in runs.values()]) for key, _, _ in METRICS]
        for key in PAIRWISE:
            for i, a in enumerate(present):
                for b in present[i + 1:]:
                    va = {seed: metric_value(ra, key) for seed, ra in values[(a, task, scen)].items()}
                    vb = {seed: metric_value(ra, key) for seed, ra in values[(b, task, scen)].items()}
                    _, xa, xb = stats.pairs_by_key(va, vb)
                    jobs.append(("paired", xa, xb))
    done = pool.map(_stats_job, [(j, settings) for j in jobs], chunksize=max(1, len(jobs) // 32))
    return {_stats_key(*j): r for j, r in zip(jobs, done)}


def study_stats(suite: SuiteAnalysis, settings: stats.BootstrapSettings | None = None, pool=None) -> StudyStats:
    """The statistics of ``suite``'s completed runs (computed once per suite and settings; the bootstraps on
    ``pool``'s processes when given)."""
    settings = settings or getattr(suite.params, "statistics", None) or stats.DEFAULT
    cached = suite.derived.get("study_stats")
    if cached is not None and cached.settings == settings:
        return cached
    values: dict[tuple[str, str, str], dict[int, object]] = {}
    controllers: list[str] = []
    for ctrl, ras in suite.by_controller(completed_only=True).items():
        for ra in ras:
            label = label_of(ra.run)
            if label not in controllers:
                controllers.append(label)
            values.setdefault((label, ra.run.task, scenario_of(ra.run)), {})[seed_of(ra.run)] = ra
    groups = sorted({(t, s) for _, t, s in values}, key=lambda g: (g[0], g[1] != "ideal", g[1]))
    seeds = {g: sorted({seed for (_, t, s), v in values.items() if (t, s) == g for seed in v}) for g in groups}
    out = StudyStats(settings, groups, controllers, seeds, values)
    done = _bootstraps(values, groups, controllers, settings, pool) if pool is not None else {}
    for task, scen in groups:
        present = [c for c in controllers if (c, task, scen) in values]
        for c in present:
            runs = values[(c, task, scen)]
            for key, name, unit in METRICS:
                x = [metric_value(ra, key) for ra in runs.values()]
                d = done.get(_stats_key("describe", x)) or stats.describe(x, settings)
                if d.n:
                    out.descriptions.append({"task": task, "scenario": scen, "controller": c, "metric": key,
                                             "label": name, "unit": unit, **d.as_dict()})
            s = [ra.metrics["summary"] for ra in runs.values()]
            for what, outcome, k_key, n_key in RATES:
                r = run_rate(s, outcome, settings.confidence)
                if r.n:
                    out.rates.append({"task": task, "scenario": scen, "controller": c, "what": what, "unit": "runs",
                                      **r.as_dict(), "events": n_key,
                                      "events_k": sum(int(x.get(k_key) or 0) for x in s),
                                      "events_n": sum(int(x.get(n_key) or 0) for x in s)})
        for key in PAIRWISE:
            family = []
            for i, a in enumerate(present):
                for b in present[i + 1:]:
                    va = {seed: metric_value(ra, key) for seed, ra in values[(a, task, scen)].items()}
                    vb = {seed: metric_value(ra, key) for seed, ra in values[(b, task, scen)].items()}
                    _, xa, xb = stats.pairs_by_key(va, vb)
                    p = done.get(_stats_key("paired", xa, xb)) or stats.paired(xa, xb, settings)
                    if p.n:
                        family.append({"task": task, "scenario": scen, "metric": key, "a": a, "b": b, **p.as_dict()})
            for row, adj in zip(family, stats.holm([r["p_value"] for r in family])):
                row["p_holm"] = float(adj)
            out.comparisons += family
    suite.derived["study_stats"] = out
    return out


# ---------------------------------------------------------------------------------- claims (report section 7)
@dataclass(frozen=True)
class Part:
    """One part of a claim, how it was decided and what it says (a row of :func:`claims_table`)."""

    claim: str                 # CLAIM_TEXT key
    part: str                  # what this part asserts, e.g. "MRAC < AIC"
    metric: str                # CLAIM_METRICS key
    test: str                  # how it is decided
    n: int                     # pairs, runs or runs with pushes (``unit``)
    unit: str
    estimate: float            # mean (difference), geometric-mean ratio or rate, as shown
    ci_low: float
    ci_high: float
    interval: str              # which interval: Student-t of the mean / Wilson over runs
    p: float = math.nan        # the test's p (for the claim); NaN for a rate
    p_holm: float = math.nan   # Holm-adjusted over the claim's family
    p_against: float = math.nan       # Holm-adjusted p of the test against the claim (TOST parts; else = p_holm)
    family: int = 0            # tests in the claim's Holm family
    p_floor: float = math.nan  # the smallest adjusted p the family can reach at this n
    needed: int = 0            # the n this part needs before it can be decided (pairs or runs)
    groups: int = 1            # task × scenario groups the pairs come from
    state: str = "no interval"  # supported / contradicted / unclear / too few / no interval
    detail: str = ""           # the numbers, as the verdict text shows them

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Evidence:
    verdict: str   # agrees / disagrees / partly / too few seeds / inconclusive / cannot compare
    text: str      # the numbers of every part
    parts: tuple = ()
    why: str = ""  # which parts failed or could not be decided, and why


def _combine(parts: list[str]) -> str:
    """A claim's parts: all supported → agrees; some contradicted → partly (disagrees if none supported); else
    too few seeds when a part could not be decided at this n, else inconclusive."""
    if not parts or all(p == "no interval" for p in parts):
        return "cannot compare"
    yes, no = parts.count("supported"), parts.count("contradicted")
    if yes == len(parts):
        return "agrees"
    if no:
        return "partly" if yes else "disagrees"
    if "too few" in parts:
        return "too few seeds"
    return "inconclusive"


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return "—"
    return f"{v:.3g}" if v != 0 else "0"


def _interval(lo: float, hi: float) -> str:
    return f"[{_fmt(lo)}, {_fmt(hi)}]"


@dataclass
class _Test:
    """A tested part before Holm: the sample x whose mean the claim puts inside (low, high)."""

    part: str
    metric: str
    x: np.ndarray
    low: float                 # the claim: low < mean(x) < high (one end infinite: an ordering)
    high: float
    label: str                 # "MRAC − AIC"
    unit: str = "pairs"
    keys: tuple = ()           # the (task, scenario, seed) keys of x
    ratio: bool = False        # x is a log ratio: shown as exp


def _paired_x(st: StudyStats, a: str, b: str, key: str, pushed_only: bool = False, log: bool = False):
    keys, xa, xb = stats.pairs_by_key(st.samples(a, key, pushed_only), st.samples(b, key, pushed_only))
    if log:
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.log(xa) - np.log(xb)
    else:
        x = xa - xb
    keep = np.isfinite(x)
    return tuple(k for k, ok in zip(keys, keep) if ok), x[keep]


def _order(st: StudyStats, a: str, b: str, key: str, claim: str, pushed_only: bool = False) -> _Test:
    """The part ``a < b`` (claim "<") or ``a > b`` (">") on the paired differences."""
    keys, x = _paired_x(st, a, b, key, pushed_only)
    low, high = (-math.inf, 0.0) if claim == "<" else (0.0, math.inf)
    return _Test(f"{display(a)} {claim} {display(b)}", key, x, low, high, f"{display(a)} − {display(b)}", keys=keys)


def _groups(keys) -> int:
    return max(1, len({k[:2] for k in keys}))


def _seeds_text(needed: int, groups: int, unit: str) -> str:
    if groups <= 1:
        return f"needs ≥ {needed} seeds"
    return (f"needs ≥ {needed} {unit} (≥ {math.ceil(needed / groups)} seeds in each of the {groups} task × "
            "scenario groups)")


def _decide(claim: str, tests: list[_Test], st: StudyStats) -> list[Part]:
    """Intervals, tests and Holm over one claim's family; the state of each part."""
    conf = st.settings.confidence
    alpha = 1.0 - conf
    p_for, p_against, alts, ivs = [], [], [], []
    for t in tests:
        lo, hi = stats.t_interval(t.x, conf)
        ivs.append((lo, hi))
        if math.isinf(t.low) or math.isinf(t.high):  # an ordering: one two-sided test at the boundary
            edge = t.high if math.isinf(t.low) else t.low
            p = stats.signed_rank(t.x - edge) if t.x.size else math.nan
            p_for.append(p)
            p_against.append(p)
            alts.append("two-sided")
        else:  # TOST: above the low end and below the high end; against: beyond the end the mean is past
            if t.x.size:
                p_for.append(max(stats.signed_rank(t.x - t.low, "greater"), stats.signed_rank(t.x - t.high, "less")))
                m = float(np.mean(t.x))
                p_against.append(stats.signed_rank(t.x - t.high, "greater") if m > t.high else
                                 stats.signed_rank(t.x - t.low, "less") if m < t.low else 1.0)
            else:
                p_for.append(math.nan)
                p_against.append(math.nan)
            alts.append("greater")
    h_for, h_against = stats.holm(p_for), stats.holm(p_against)
    m = int(np.isfinite(np.asarray(p_for, dtype=float)).sum())
    n_max = max((t.x.size for t in tests), default=0)
    out = []
    for t, (lo, hi), p, hf, ha, alt in zip(tests, ivs, p_for, h_for, h_against, alts):
        n = int(t.x.size)
        floor = max(stats.holm_floor(n_max, m, alt), stats.wilcoxon_floor(n, alt))
        needed = stats.pairs_needed(max(m, 1), alpha, alt)
        groups = _groups(t.keys)
        finite = n >= 2 and math.isfinite(lo) and math.isfinite(hi)
        ordering = alt == "two-sided"  # the claim's range has one end: the interval must exclude it
        inside = finite and ((t.low < lo and hi < t.high) if ordering else (t.low <= lo and hi <= t.high))
        outside = finite and (hi < t.low or lo > t.high)
        if not finite:
            state = "no interval"
        elif inside and hf <= alpha:
            state = "supported"
        elif outside and ha <= alpha:
            state = "contradicted"
        elif floor > alpha:
            state = "too few"
        else:
            state = "unclear"
        show = np.exp if t.ratio else (lambda v: v)
        est = float(show(np.mean(t.x))) if n else math.nan
        slo, shi = (float(show(lo)), float(show(hi))) if math.isfinite(lo) else (lo, hi)
        if ordering:
            tested = f"Wilcoxon p = {_fmt(p)}, Holm p = {_fmt(float(hf))} over {m}"
        else:
            tested = f"TOST p = {_fmt(p)}, Holm p = {_fmt(float(hf))} over {m}"
            if outside:
                tested += f"; beyond the range: Holm p = {_fmt(float(ha))}"
        detail = f"{t.label} = {_fmt(est)} {_interval(slo, shi)} (n = {n} {t.unit}, {tested})"
        if state == "too few":
            detail += (f"; n = {n} {t.unit}: smallest attainable Holm p = {floor:.2g} > {alpha:.2g}, "
                       + _seeds_text(needed, groups, t.unit))
        kind = ("Student-t interval of the mean log ratio (shown as the ratio)" if t.ratio
                else "Student-t interval of the mean")
        test = ("Wilcoxon signed-rank, two-sided" if alt == "two-sided"
                else "TOST: two one-sided Wilcoxon signed-rank tests at the range's ends")
        out.append(Part(claim, t.part, t.metric, f"{test}; Holm over the claim's {m} test(s)", n, t.unit, est,
                        slo, shi, kind, float(p), float(hf), float(ha), m, floor, needed, groups, state, detail))
    return out


def _rate(claim: str, part: str, metric: str, k: int, n: int, level: float, conf: float, unit: str,
          what: str) -> Part:
    """A rate part: k of n runs, Wilson, against ``level``."""
    w = stats.wilson(k, n, conf)
    needed = stats.wilson_min_n(level, conf)
    if n == 0:
        state = "no interval"
    elif w.ci_low >= level:
        state = "supported"
    elif w.ci_high < level:
        state = "contradicted"
    elif n < needed:
        state = "too few"
    else:
        state = "unclear"
    detail = f"{what} {k}/{n} {_interval(w.ci_low, w.ci_high)} (Wilson; claim: ≥ {level:g})"
    if state == "too few":
        detail += f"; n = {n} {unit}: the Wilson lower bound cannot reach {level:g} below {needed} {unit}"
    return Part(claim, part, metric, f"Wilson lower bound ≥ {level:g} (needs ≥ {needed} {unit})", n, unit, w.rate,
                w.ci_low, w.ci_high, f"Wilson score over {unit}", needed=needed, state=state, detail=detail)


def _evidence(parts: list[Part], intro: str, alpha: float) -> Evidence | None:
    """A claim's verdict from its parts (those with data; None when no part has any)."""
    parts = [p for p in parts if p.n > 0]
    if not parts:
        return None
    states = [p.state for p in parts]
    verdict = _combine(states)
    why = []
    failed = [p for p in parts if p.state == "contradicted"]
    if failed:
        why.append("failed: " + "; ".join(f"{p.part} ({p.detail})" for p in failed))
    few = [p for p in parts if p.state == "too few"]
    if few:
        by_reason: dict[str, list[str]] = {}
        for p in few:
            reason = (f"n = {p.n} {p.unit}: smallest attainable Holm p = {p.p_floor:.2g} > "
                      f"{alpha:.2g}; {_seeds_text(p.needed, p.groups, p.unit)}" if math.isfinite(p.p_floor)
                      else f"n = {p.n} {p.unit}: needs ≥ {p.needed} {p.unit}")
            by_reason.setdefault(reason, []).append(p.part)
        why.append("undecided at this n: " + "; ".join(f"{', '.join(names)} ({reason})"
                                                          for reason, names in by_reason.items()))
    unclear = [p for p in parts if p.state == "unclear"]
    if unclear:
        why.append("unclear: " + ", ".join(p.part for p in unclear))
    text = intro + "; ".join(f"{p.part}: {p.detail} → {p.state}" for p in parts)
    return Evidence(verdict, text, tuple(parts), "; ".join(why))


def _all_joints_above(st: StudyStats, a: str, b: str, key: str = JITTER) -> tuple[int, int]:
    """Seed pairs where ``a``'s per-joint ``key`` is above ``b``'s on every joint: (k, n)."""
    ra_a, ra_b = st.runs(a), st.runs(b)
    k = n = 0
    for pair in sorted(set(ra_a) & set(ra_b)):
        ja = ra_a[pair].metrics.get("jitter", {}).get("joint", {}).get(key) or {}
        jb = ra_b[pair].metrics.get("jitter", {}).get("joint", {}).get(key) or {}
        joints = sorted(set(ja) & set(jb))
        va = np.array([ja[j] for j in joints], dtype=float)
        vb = np.array([jb[j] for j in joints], dtype=float)
        if not joints or not (np.all(np.isfinite(va)) and np.all(np.isfinite(vb))):
            continue
        n += 1
        k += bool(np.all(va > vb))
    return k, n


def _short(joint: str) -> str:
    return joint.replace("panda_joint", "j") if joint else "—"


def claim_evidence(suite: SuiteAnalysis) -> dict[str, Evidence]:
    """The paper's claims judged part by part (empty when the runs are single samples); cached per suite."""
    st = study_stats(suite)
    cached = suite.derived.get("claim_evidence")
    if cached is not None and cached[0] == st.settings:
        return cached[1]
    out = {k: e for k, e in _claim_evidence(st).items() if e is not None}
    suite.derived["claim_evidence"] = (st.settings, out)
    return out


def _claim_evidence(st: StudyStats) -> dict[str, Evidence | None]:
    if not st.repeated:
        return {}
    conf = st.settings.confidence
    alpha = 1.0 - conf
    have = set(st.controllers)
    out: dict[str, Evidence | None] = {}

    # accuracy: the share of runs that reach every move, per controller of the paper's five
    parts, extra = [], []
    for c in st.controllers:
        got = [all_reached(ra.metrics["summary"]) for ra in st.runs(c).values()]
        got = [g for g in got if g is not None]
        if not got:
            continue
        if c not in BASIC + ADVANCED:
            if c not in NEGATIVE_CONTROLS:
                extra.append(f"{display(c)} {sum(got)}/{len(got)}")
            continue
        parts.append(_rate("accuracy", f"{display(c)} reaches every pose", "moves_all_reached", sum(got), len(got),
                           ACCURACY_RATE, conf, "runs", "runs reaching every move"))
    if parts:
        beyond = f" (beyond the paper, not counted: {'; '.join(extra)})" if extra else ""
        out["accuracy"] = _evidence(parts, f"share of runs that reach every move, Wilson over runs{beyond}: ", alpha)

    # the basic controllers take the same time to reach: equivalence within a margin (TOST)
    basic = [c for c in BASIC if c in have]
    pooled = [v for c in basic for v in st.samples(c, TIME).values() if math.isfinite(v)]
    if len(basic) >= 2 and pooled:
        margin = max(SAME_TIME[0] * float(np.mean(pooled)), SAME_TIME[1])
        tests = []
        for i, a in enumerate(basic):
            for b in basic[i + 1:]:
                keys, x = _paired_x(st, a, b, TIME)
                tests.append(_Test(f"{display(a)} = {display(b)} (±{_fmt(margin)} s)", TIME, x, -margin, margin,
                                   f"{display(a)} − {display(b)} (s)", keys=keys))
        out["basic_same_time"] = _evidence(_decide("basic_same_time", tests, st),
                                           f"paired differences of the time to reach (misses charged), same = "
                                           f"within ±{_fmt(margin)} s: ", alpha)

    # jitter of the basic controllers: position worst, effort smoothest, position above effort on every joint
    tests = [_order(st, a, b, JITTER, ">") for a, b in (("joint_position_controller", "joint_velocity_controller"),
                                                        ("joint_position_controller", "joint_effort_controller"))
             if a in have and b in have]
    if "joint_effort_controller" in have and "joint_velocity_controller" in have:
        tests.append(_order(st, "joint_effort_controller", "joint_velocity_controller", JITTER, "<"))
    if tests:
        parts = _decide("basic_jitter", tests, st)
        if "joint_position_controller" in have and "joint_effort_controller" in have:
            k, n = _all_joints_above(st, "joint_position_controller", "joint_effort_controller")
            if n:
                parts.append(_rate("basic_jitter", "position above effort on every joint (in most seed pairs)",
                                   "hp_rms_Nm per joint", k, n, MAJORITY, conf, "pairs", "pairs above on all joints"))
        out["basic_jitter"] = _evidence(parts, "high-pass torque RMS (N·m), paired: ", alpha)

    if "aic" in have and "mrac" in have:
        parts = _decide("mrac_faster", [_order(st, "mrac", "aic", TIME, "<")], st)
        misses = ", ".join(
            f"{display(c)} {sum(bool(all_reached(ra.metrics['summary'])) for ra in st.runs(c).values())}/"
            f"{len(st.runs(c))} runs reach every move" for c in ("mrac", "aic"))
        out["mrac_faster"] = _evidence(parts, f"time to reach, a missed move charged its segment length (s), paired "
                                              f"({misses}): ", alpha)

        keys, x = _paired_x(st, "mrac", "aic", JITTER, log=True)
        tests = [_Test(f"MRAC ≥ {MUCH_MORE:g}× AIC (much more)", JITTER, x, math.log(MUCH_MORE), math.inf,
                       "MRAC / AIC", keys=keys, ratio=True)]
        parts = _decide("mrac_jitter", tests, st)
        worst = [ra.metrics["summary"].get("hp_rms_worst_joint") for ra in st.runs("mrac").values()]
        worst = [w for w in worst if w]
        if worst:
            counts = {w: worst.count(w) for w in sorted(set(worst))}
            seen = ", ".join(f"{_short(w)} {k}" for w, k in sorted(counts.items(), key=lambda kv: -kv[1]))
            parts.append(_rate("mrac_jitter", "joint 2 worst (in most runs)", "hp_rms_worst_joint",
                               counts.get("panda_joint2", 0), len(worst), MAJORITY, conf, "runs",
                               f"MRAC's worst joint per run: {seen}; j2 worst in"))
        out["mrac_jitter"] = _evidence(parts, "high-pass torque RMS, paired ratio (geometric mean): ", alpha)

        # against the twins where the runs have them (what the push added), else the window's own TV
        key = ("push_tv_excess_mean_Nm_s" if any(math.isfinite(v) for v in st.samples(
            "aic", "push_tv_excess_mean_Nm_s", pushed_only=True).values()) else "push_tv_rate_Nm_s")
        parts = _decide("aic_smoother_push", [_order(st, "aic", "mrac", key, "<", pushed_only=True)], st)
        out["aic_smoother_push"] = _evidence(parts, ("torque total variation the pushes added over the twin (N·m/s), "
                                                     "paired: " if key != "push_tv_rate_Nm_s" else
                                                     "torque total variation during pushes (N·m/s; no twins), "
                                                     "paired: "), alpha)

    # response times within a factor of two of the paper's (TOST per controller, Holm over the controllers)
    tests = []
    for c, (_, paper) in PAPER_TABLE.items():
        if c not in have:
            continue
        s = st.samples(c, "response_time_mean_s", pushed_only=True)
        keys = tuple(k for k, v in s.items() if math.isfinite(v))
        x = np.array([s[k] for k in keys], dtype=float)
        tests.append(_Test(f"{display(c)} within [{paper / 2:g}, {paper * 2:g}] s (paper {paper:g} s)",
                           "response_time_mean_s", x, paper / 2, paper * 2, f"{display(c)} mean (s)",
                           unit="runs with pushes", keys=keys))
    if tests:
        out["response_times"] = _evidence(_decide("response_times", tests, st), "mean response time per run: ",
                                          alpha)
    return out


def judge(row: list[str], evidence: dict[str, Evidence], claim: str) -> list[str]:
    """A section-7 row [paper, ours, verdict, why] with its verdict replaced by the intervals', when there are
    some: the verdict word, and which parts failed or could not be decided."""
    e = evidence.get(claim)
    if e is None:
        return row
    return [row[0], f"{row[1]} — intervals: {e.text}", verdict_text(e), row[3]]


VERDICT_WORDS = {"agrees": "reproduced", "disagrees": "not reproduced", "cannot compare": "not testable here",
                 "too few seeds": "too few seeds to decide"}  # the report's vocabulary; "partly", "inconclusive" stay


def verdict_text(e: Evidence) -> str:
    word = VERDICT_WORDS.get(e.verdict, e.verdict)
    return f"{word} (on the intervals" + (f"; {e.why})" if e.why else ")")


def claims_rows(suite: SuiteAnalysis) -> list[dict]:
    """Every part of every claim judged on the intervals (statistics.json's "claims"): the part's numbers, its
    claim's words, verdict and what failed."""
    rows = []
    for key, e in claim_evidence(suite).items():
        for p in e.parts:
            rows.append({"claim_text": CLAIM_TEXT[key], **p.as_dict(), "definition": CLAIM_METRICS.get(p.metric, ""),
                         "claim_verdict": e.verdict, "claim_verdict_text": verdict_text(e)})
    return rows


_STATE_WORDS = {"supported": "supported", "contradicted": "contradicted", "unclear": "unclear",
                "no interval": "no interval"}


def claims_table(suite: SuiteAnalysis) -> Table | None:
    """One row per part of each claim: metric and definition, n, interval, adjusted p, what the part says and the
    claim's verdict; None when the runs are single samples."""
    evidence = claim_evidence(suite)
    if not evidence:
        return None
    st = study_stats(suite)
    conf = st.settings.confidence
    rows = []
    for key, e in evidence.items():
        verdict = VERDICT_WORDS.get(e.verdict, e.verdict)
        for p in e.parts:
            if p.state == "too few":
                says = f"too few {'seeds' if math.isfinite(p.p_floor) else p.unit} (needs ≥ {p.needed} {p.unit})"
            else:
                says = _STATE_WORDS[p.state]
            if math.isfinite(p.p) and p.state == "contradicted" and p.p_against != p.p_holm:
                pcol = (f"{_fmt(p.p_against)} beyond the range (TOST {_fmt(p.p_holm)}; Holm over {p.family}; "
                        f"smallest attainable {p.p_floor:.2g})")
            elif math.isfinite(p.p):
                pcol = (f"{_fmt(p.p_holm)} (raw {_fmt(p.p)}; Holm over {p.family}; smallest attainable "
                        f"{p.p_floor:.2g})")
            else:
                pcol = "— (a rate)"
            rows.append([CLAIM_TEXT[key], p.part, f"{p.metric}: {CLAIM_METRICS.get(p.metric, '')}",
                         f"{p.n} {p.unit}", f"{_fmt(p.estimate)} {_interval(p.ci_low, p.ci_high)} ({p.interval})",
                         pcol, says, verdict])
    return Table(["claim (paper)", "part", "metric: definition", "n", f"estimate [{conf:.0%} interval]",
                  "p (Holm-adjusted)", "part says", "claim verdict (section 7)"], rows,
                 f"Every claim of section 7 split into its parts, judged on the repeated runs: comparisons paired on "
                 f"task, scenario and seed (pooled), with the Student-t interval of the mean (BCa undercovers at "
                 f"small n) and the Wilcoxon signed-rank test, Holm over the claim's own tests; equivalences as TOST; "
                 f"rates per run (each run one trial) with Wilson intervals. A part is supported only where its "
                 f"interval excludes the other answer and its adjusted p ≤ {1 - conf:.2g}; 'too few' where the "
                 f"smallest attainable adjusted p at this n exceeds {1 - conf:.2g} (or no rate at this n could "
                 f"reach the level), with the n it would need.")


# ---------------------------------------------------------------------------------- report tables
def _group_title(task: str, scenario: str) -> str:
    return f"task {task}, scenario {scenario}"


def description_tables(st: StudyStats) -> list:
    """Per group: every metric per controller (n, mean, median, t and BCa intervals) and the per-run rates with
    Wilson intervals."""
    conf = f"{st.settings.confidence:.0%}"
    out = []
    for task, scen in st.groups:
        rows = []
        for d in st.descriptions:
            if (d["task"], d["scenario"]) != (task, scen):
                continue
            one = d["n"] < 2
            rows.append([display(d["controller"]), d["label"], d["unit"], str(d["n"]), fmt(d["mean"]),
                         fmt(d["median"]), fmt(d["std"]),
                         "single sample" if one else _interval(d["t_ci_low"], d["t_ci_high"]),
                         "single sample" if one else _interval(d["ci_low"], d["ci_high"])])
        for r in st.rates:
            if (r["task"], r["scenario"]) != (task, scen):
                continue
            rows.append([display(r["controller"]), f"{r['what']} ({r['events']}: {r['events_k']}/{r['events_n']})",
                         "1", str(r["n"]), f"{r['k']}/{r['n']} = {fmt(r['rate'])}", "—", "—",
                         _interval(r["ci_low"], r["ci_high"]) + " (Wilson over runs)", "—"])
        seeds = st.seeds[(task, scen)]
        out.append(Table(["controller", "metric", "unit", "n", "mean", "median", "std", f"{conf} t interval",
                          f"{conf} bootstrap interval"],
                         rows, f"{_group_title(task, scen)}: {len(seeds)} seed(s) ({', '.join(map(str, seeds))}); "
                               "intervals of the mean: Student-t (the claims use it: it keeps its coverage at small "
                               f"n) and bootstrap ({st.settings.method}, {st.settings.resamples} resamples, seed "
                               f"{st.settings.seed}; undercovers at small n); rates per run (a run reaches every "
                               "move or not, recovers from every push or not), Wilson score over the runs, the "
                               "moves or pushes beside them (not independent trials)"))
    return out


def comparison_tables(st: StudyStats) -> list:
    """Per group: every pair of controllers on the seeds both ran, per metric."""
    conf = f"{st.settings.confidence:.0%}"
    names = {k: n for k, n, _ in METRICS}
    out = []
    for task, scen in st.groups:
        rows = []
        for c in st.comparisons:
            if (c["task"], c["scenario"]) != (task, scen):
                continue
            says = stats.direction(c["diff_t_low"], c["diff_t_high"])
            says = {"a < b": f"{display(c['a'])} lower", "a > b": f"{display(c['a'])} higher"}.get(says, says)
            rows.append([names.get(c["metric"], c["metric"]), display(c["a"]), display(c["b"]), str(c["n"]),
                         fmt(c["mean_difference"]), _interval(c["diff_t_low"], c["diff_t_high"]),
                         _interval(c["diff_ci_low"], c["diff_ci_high"]),
                         fmt(c["rank_biserial"]), _interval(c["rb_ci_low"], c["rb_ci_high"]), fmt(c["statistic"]),
                         fmt(c["p_value"]), fmt(c["p_holm"]), says])
        if rows:
            fam = [c for c in st.comparisons if (c["task"], c["scenario"]) == (task, scen)]
            m = max(sum(1 for c in fam if c["metric"] == key) for key in {c["metric"] for c in fam})
            n = max(c["n"] for c in fam)
            floor = stats.holm_floor(n, m)
            alpha = 1 - st.settings.confidence
            attainable = (f"with {n} pairs and {m} pair(s) of controllers per metric the smallest attainable Holm p "
                          f"is {floor:.2g}" + (f" > {alpha:.2g}: no pair can be told apart at this n, needs ≥ "
                                               f"{stats.pairs_needed(m, alpha)} seeds" if floor > alpha else ""))
            out.append(Table(["metric", "A", "B", "pairs", "mean A − B", f"{conf} t interval",
                              f"{conf} bootstrap interval", "rank-biserial r", f"{conf} interval", "Wilcoxon W", "p",
                              "p (Holm)", "t interval says"], rows,
                             f"{_group_title(task, scen)}: paired on seeds; Wilcoxon signed-rank (two-sided), Holm "
                             f"over the pairs of each metric ({attainable}); "
                             "r = (R+ − R−)/(R+ + R−) of the differences A − B; "
                             "intervals of the mean difference: Student-t and paired bootstrap "
                             f"({st.settings.method}, {st.settings.resamples} resamples, seed {st.settings.seed}); "
                             "r's interval: paired bootstrap"))
    return out


def admissibility_rates(suite: SuiteAnalysis, confidence: float = 0.95) -> list[dict]:
    """Per task, scenario and controller (label): the share of runs a real Panda would accept
    (:mod:`.admissibility`'s verdict), every run one trial, failed runs included (a diverged run is judged on
    what it did before), with its Wilson interval; the limit that most often came first, and the graph
    engine's worst p99 answer latency and the runs with an answer later than the 1 ms slot."""
    groups: dict[tuple[str, str, str], list] = {}
    for ras in suite.by_controller().values():
        for ra in ras:
            groups.setdefault((ra.run.task, scenario_of(ra.run), label_of(ra.run)), []).append(ra)
    out = []
    for (task, scen, label), ras in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1] != "ideal",
                                                                           kv[0][1])):
        judged = [ra.metrics["admissibility"] for ra in ras if ra.metrics["admissibility"]["admissible"] is not None]
        firsts: dict[str, int] = {}
        for adm in judged:
            if not adm["admissible"]:
                name = adm["first_violation"].split(" on ", 1)[0]
                firsts[name] = firsts.get(name, 0) + 1
        latencies = [ra.metrics["admissibility"].get("answer_latency") for ra in ras]
        latencies = [x for x in latencies if x]
        r = stats.wilson(sum(bool(adm["admissible"]) for adm in judged), len(judged), confidence)
        out.append({"task": task, "scenario": scen, "controller": label, "runs": len(ras), **r.as_dict(),
                    "first_limits": dict(sorted(firsts.items(), key=lambda kv: -kv[1])),
                    "latency_runs": len(latencies),
                    "answer_latency_p99_max_us": max((x["p99_us"] for x in latencies), default=math.nan),
                    "runs_with_slot_misses": sum(x["misses"] > 0 for x in latencies)})
    return out


def admissibility_table(rows: list[dict], confidence: float = 0.95) -> Table:
    """The admissible rate per controller, task and scenario (:func:`admissibility_rates`)."""
    body = []
    for r in rows:
        first = ", ".join(f"{name} ({k})" for name, k in r["first_limits"].items()) or "—"
        latency = (f"{fmt(r['answer_latency_p99_max_us'])} µs; {r['runs_with_slot_misses']}/{r['latency_runs']}"
                   if r["latency_runs"] else "not measured (in process)")
        body.append([r["task"], r["scenario"], display(r["controller"]), str(r["runs"]),
                     f"{r['k']}/{r['n']} = {fmt(r['rate'])}" if r["n"] else "—",
                     _interval(r["ci_low"], r["ci_high"]) if r["n"] else "—", first, latency])
    return Table(["task", "scenario", "controller", "runs", "admissible", f"{confidence:.0%} interval (Wilson)",
                  "first limit broken (runs)", "answer latency: worst p99; runs with a miss of the 1 ms slot"],
                 body, "Would a real Panda accept the run (config/robot/panda_limits.yaml, the limits torque control "
                       "enforces)? Every run is one trial, failed runs included. Answer latency (node graph "
                       "only): wall clock from joint_states out to the command in, on this machine; reported, "
                       "not counted in the verdict.")


@dataclass
class FigureChoice:
    """The runs that get figures of their own (report order), why each, and the rule in one sentence."""

    rule: str | int
    runs: list
    why: dict = field(default_factory=dict)  # id(run analysis) -> reason
    sentence: str = ""


def figure_choice(suite: SuiteAnalysis, rule: str | int = "auto") -> FigureChoice:
    """Which runs get per-run figures under ``--figures rule`` (:data:`.choices.FIGURE_RULES` or a number N).

    auto: every run when each controller ran each task once (one scenario, one seed: e.g. the paper study);
    otherwise, for a study, each controller on each task once — its first scenario (ideal first) at its lowest
    seed — plus, per controller, task and scenario, the lowest seed that did not complete (a failure needs a
    look); the other scenarios and seeds are in the tables and the comparison and interval figures. N: auto's
    runs first, then the others in turn (each controller and task's next scenario or seed), at most N in all.
    all, pushed (every run with a push), none as they say."""
    runs = list(suite.runs)
    why, single = _figure_reasons(runs, rule)
    if rule == "all":
        sentence = "every run (--figures all)"
    elif rule == "none":
        sentence = "none (--figures none): the tables and the comparison and interval figures stand for every run"
    elif rule == "pushed":
        sentence = "every run with a push (--figures pushed)"
    else:
        if single:
            auto = "every run (each controller ran each task once)"
        else:
            auto = ("each controller on each task once (its first scenario, ideal first, at its lowest seed) and "
                    "each controller, task and scenario's lowest seed that did not complete; the other scenarios "
                    "and seeds are in the tables" + (" and section 4.1's interval figures" if study_stats(suite)
                                                      .repeated else ""))
        sentence = f"{auto} (--figures auto, the default)"
        if isinstance(rule, int):
            sentence = (f"at most {rule} runs (--figures {rule}): auto's first ({auto.split(' (')[0]}), then each "
                        "controller and task's further scenarios and seeds in turn")
    return FigureChoice(rule, [ra for ra in runs if id(ra) in why], why, sentence)


def _figure_reasons(runs: list, rule: str | int) -> tuple[dict[int, str], bool]:
    """:func:`figure_choice`'s rule over ``runs`` (in report order; each with ``.run`` and ``.metrics``):
    ({id(run): why it has figures}, whether each controller ran each task once)."""
    scen_rank = lambda ra: (scenario_of(ra.run) != "ideal", scenario_of(ra.run), seed_of(ra.run))  # noqa: E731
    by_task: dict[tuple, list] = {}  # (controller, task) -> its runs, first scenario and lowest seed first
    for ra in runs:
        by_task.setdefault((label_of(ra.run), ra.run.task), []).append(ra)
    for ras in by_task.values():
        ras.sort(key=scen_rank)
    single = all(len(ras) == 1 for ras in by_task.values())
    if rule == "all":
        return {id(ra): "every run (--figures all)" for ra in runs}, single
    if rule == "none":
        return {}, single
    if rule == "pushed":
        return {id(ra): "pushed (--figures pushed)" for ra in runs if ra.metrics["disturbances"]}, single
    why: dict[int, str] = {}
    if single:
        why = {id(ra): "the only run of its controller and task" for ra in runs}
    else:
        for ras in by_task.values():
            done = [ra for ra in ras if ra.run.run_status == "completed"]
            if done:
                why[id(done[0])] = "its controller on its task: first scenario, lowest seed"
            failed: dict[str, object] = {}
            for ra in ras:
                if ra.run.run_status != "completed":
                    failed.setdefault(scenario_of(ra.run), ra)
            for ra in failed.values():
                why[id(ra)] = "lowest seed of its controller, task and scenario that did not complete"
    if isinstance(rule, int):
        chosen = [ra for ra in runs if id(ra) in why][:rule]
        rest = [[ra for ra in ras if id(ra) not in why] for ras in by_task.values()]
        k = 0
        while len(chosen) < rule and any(k < len(r) for r in rest):
            chosen += [r[k] for r in rest if k < len(r)][:rule - len(chosen)]
            k += 1
        picked = {id(ra) for ra in chosen}
        why = {i: w for i, w in why.items() if i in picked}
        why.update({id(ra): f"a further scenario or seed, up to {rule} runs (--figures {rule})" for ra in chosen
                    if id(ra) not in why})
    return why, single


@dataclass
class _Listed:
    """A run as summary.json lists it, with what :func:`_figure_reasons` reads of a run (no pushes known)."""

    name: str
    run: object
    metrics: dict = field(default_factory=lambda: {"disturbances": []})


def planned_figure_runs(rows: list[dict], rule: str | int = "auto") -> set[str]:
    """The names of the runs :func:`figure_choice` will most likely pick, from a results folder's summary.json
    rows before any bag is read (no gain files or pushes known there: a plan, which the choice after the
    analysis decides)."""
    from types import SimpleNamespace  # lazy: only the report's plan builds these

    listed = []
    for row in rows:
        if row.get("twin_of") or not row.get("run"):
            continue
        config = {"scenario": row.get("scenario") or "ideal", "seed": row.get("seed", 0)}
        run = SimpleNamespace(controller=str(row.get("controller") or "unknown"), plant=str(row.get("plant") or ""),
                              task=str(row.get("task") or "unknown"), run_status=str(row.get("status") or ""),
                              config=config)
        listed.append(_Listed(str(row["run"]), run))
    listed.sort(key=lambda x: (controller_order(x.run.controller), x.run.task, x.name))
    why, _ = _figure_reasons(listed, rule)
    return {x.name for x in listed if id(x) in why}


def figure_runs(suite: SuiteAnalysis, rule: str | int = "auto") -> list:
    """The runs that get figures of their own under ``rule`` (:func:`figure_choice`)."""
    return figure_choice(suite, rule).runs


# ---------------------------------------------------------------------------------- across simulators
# The key metrics compared between engines: the interval figure's, the torque's total variation and the push's
# peak deviation (every one lower is better, so a ranking on them is "best first" on each).
ENGINE_METRICS = ["time_to_reach_charged_mean_s", "rmse_rad", "hp_rms_Nm", "tv_rate_Nm_s", "hf_ratio",
                  "effort_energy_N2m2s", "response_time_mean_s", "peak_deviation_max_rad"]
# The ranking whose agreement is measured: per seed each metric ranks the controllers (1 = lowest), the ranks are
# averaged over the seeds and these metrics ("mean rank"), and Kendall's τ compares the two engines' mean ranks.
RANK_METRICS = ["time_to_reach_charged_mean_s", "rmse_rad", "hp_rms_Nm", "effort_energy_N2m2s",
                "response_time_mean_s"]
MEAN_RANK = "mean rank"  # the ranking over RANK_METRICS (a row of the agreement table beside the per-metric ones)
TAU_RESAMPLES = 2000     # bootstrap resamples of the seeds for τ's interval
TAU_SEED = 12345         # their RNG seed: the interval is the same on every analysis of the same runs
DECIDED = ("reproduced", "not reproduced", "partly")  # section 7's verdict words that decide a claim


def engine_of(run) -> str:
    """The physics engine a run ran on (its bag's configuration; PyBullet when it names none)."""
    return physics_of(run.config)


def suite_engines(suite) -> list[str]:
    """The engines of ``suite``'s runs, PyBullet first."""
    found = {engine_of(ra.run) for ra in suite.runs}
    return [e for e in PHYSICS if e in found] + sorted(found - set(PHYSICS))


def engine_suite(suite, engine: str):
    """``suite`` with only the runs on ``engine`` (its own derived statistics; failed runs and errors kept)."""
    sub = copy.copy(suite)
    sub.runs = [ra for ra in suite.runs if engine_of(ra.run) == engine]
    sub.derived = {}
    return sub


def engine_difference(a: dict, b: dict, confidence: float = 0.95) -> dict:
    """B − A paired on the keys both have (task, scenario, seed), finite pairs only: n, the mean difference, its
    Student-t interval (:func:`.stats.t_interval`; NaN for n < 2), A's mean and the difference relative to it."""
    _, xa, xb = stats.pairs_by_key(a, b)
    keep = np.isfinite(xa) & np.isfinite(xb)
    d = xb[keep] - xa[keep]
    if not d.size:
        return {"n": 0, "mean_difference": math.nan, "t_low": math.nan, "t_high": math.nan, "mean_a": math.nan,
                "relative": math.nan}
    lo, hi = stats.t_interval(d, confidence)
    mean_a = float(np.mean(xa[keep]))
    mean = float(np.mean(d))
    return {"n": int(d.size), "mean_difference": mean, "t_low": lo, "t_high": hi, "mean_a": mean_a,
            "relative": mean / abs(mean_a) if mean_a else (0.0 if mean == 0 else math.nan)}


def seed_ranks(values) -> np.ndarray:
    """``values`` (seeds × controllers × metrics, lower is better): per seed and metric the controllers' ranks,
    1 = lowest, ties sharing their average rank (``scipy.stats.rankdata``); a missing (non-finite) value gets no
    rank and the others are ranked among themselves."""
    v = np.asarray(values, dtype=float)
    ok = np.isfinite(v)
    ranks = sp_stats.rankdata(np.where(ok, v, np.inf), axis=1)  # the missing last: the others' ranks unchanged
    return np.where(ok, ranks, np.nan)


def _mean_over_seeds(ranks: np.ndarray) -> np.ndarray:
    counts = np.isfinite(ranks).sum(axis=(0, 2))
    return np.where(counts > 0, np.nansum(ranks, axis=(0, 2)) / np.maximum(counts, 1), np.nan)


def mean_ranks(values) -> np.ndarray:
    """Each controller's mean rank over seeds and metrics (:func:`seed_ranks`); NaN for one never ranked."""
    return _mean_over_seeds(seed_ranks(values))


def kendall_tau(a, b) -> float:
    """Kendall's τ-b of two rankings (``scipy.stats.kendalltau``) over the items ranked in both (an item without
    a rank on either side is left out); NaN with fewer than two such items or a constant ranking."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    if a.size < 2 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return math.nan
    return float(sp_stats.kendalltau(a, b).statistic)


def ranking_agreement(a, b, confidence: float = 0.95, resamples: int = TAU_RESAMPLES, seed: int = TAU_SEED) -> dict:
    """How two engines rank the same controllers: ``a``, ``b`` are seeds × controllers × metrics (the same seeds
    in the same order, lower is better). τ = Kendall's τ-b of their :func:`mean_ranks` (:func:`kendall_tau`: over
    the controllers ranked on both); its interval is the
    percentile bootstrap over seeds: ``resamples`` times draw the seeds with replacement (the same draw for both
    engines: they are paired on the seed), recompute both mean rankings and τ (NaN draws, a ranking with a tie
    everywhere, are left out). One seed: no interval."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 3:
        raise ValueError(f"expected two seeds × controllers × metrics arrays of one shape, got {a.shape}, {b.shape}")
    sa, sb = seed_ranks(a), seed_ranks(b)  # a seed's ranks do not depend on the other seeds: ranked once
    ra, rb = _mean_over_seeds(sa), _mean_over_seeds(sb)
    tau = kendall_tau(ra, rb)
    n = a.shape[0]
    lo = hi = math.nan
    valid = 0
    if n >= 2 and resamples > 0:
        rng = np.random.default_rng(seed)
        draws = rng.integers(0, n, size=(resamples, n))
        taus = np.array([kendall_tau(_mean_over_seeds(sa[i]), _mean_over_seeds(sb[i])) for i in draws])
        taus = taus[np.isfinite(taus)]
        valid = int(taus.size)
        if valid:
            alpha = 1.0 - confidence
            lo, hi = (float(x) for x in np.quantile(taus, [alpha / 2, 1 - alpha / 2]))
    ranked = int((np.isfinite(ra) & np.isfinite(rb)).sum())  # the controllers τ is over
    return {"seeds": int(n), "controllers": ranked, "tau": tau, "ci_low": lo, "ci_high": hi,
            "resamples": int(resamples), "valid_resamples": valid, "rng_seed": int(seed),
            "mean_ranks_a": [float(x) for x in ra], "mean_ranks_b": [float(x) for x in rb]}


def cross_verdict(words: dict[str, str]) -> str:
    """One claim's verdicts on each engine (section 7's words) → "holds on both" (the same decided verdict on
    every engine), "engine-dependent" (decided differently) or "undecided on <engines>" (not decided there:
    too few seeds, inconclusive, not testable)."""
    undecided = [e for e, w in words.items() if w not in DECIDED]
    if undecided:
        return "undecided on " + ", ".join(undecided)
    return "holds on both" if len(set(words.values())) == 1 else "engine-dependent"


def verdict_word(text: str) -> str:
    """The verdict word of a section-7 verdict ("reproduced (on the intervals; …)" → "reproduced")."""
    return text.split(" (", 1)[0].strip()


@dataclass
class EngineComparison:
    """Two engines' runs of one study set side by side (report section "Across simulators")."""

    engines: list[str]                 # [reference (PyBullet), other]
    runs: dict[str, int]               # engine → completed runs
    differences: list[dict] = field(default_factory=list)
    rankings: list[dict] = field(default_factory=list)
    claims: list[dict] = field(default_factory=list)   # filled by the tables layer (section 7's verdicts)

    def as_dict(self) -> dict:
        return {"engines": self.engines, "runs": self.runs,
                "difference": f"{self.engines[1]} − {self.engines[0]}, paired on task, scenario, seed and "
                              "controller; Student-t interval of the mean difference",
                "ranking": f"Kendall's τ-b of the controllers' mean ranks (per seed and metric, 1 = lowest; "
                           f"'{MEAN_RANK}': over {', '.join(RANK_METRICS)}) on the two engines; percentile "
                           f"bootstrap over seeds ({TAU_RESAMPLES} resamples, RNG seed {TAU_SEED})",
                "differences": self.differences, "rankings": self.rankings, "claims": self.claims}


def engine_comparison(suite) -> EngineComparison | None:
    """The engines compared (None with fewer than two): per task, scenario, controller and key metric the paired
    difference other − reference over seeds; per task and scenario the ranking agreement (overall mean rank and
    per metric). Cached per suite."""
    cached = suite.derived.get("engine_comparison")
    if cached is not None:
        return cached
    engines = suite_engines(suite)
    if len(engines) < 2:
        return None
    ref, other = engines[0], engines[1]
    sts = {e: study_stats(engine_suite(suite, e)) for e in (ref, other)}
    conf = sts[ref].settings.confidence
    out = EngineComparison([ref, other], {e: sum(len(v) for v in st.values.values()) for e, st in sts.items()})
    groups = [g for g in sts[ref].groups if g in sts[other].groups]
    for task, scen in groups:
        ctrls = [c for c in sts[ref].controllers if (c, task, scen) in sts[ref].values
                 and (c, task, scen) in sts[other].values]
        for c in ctrls:
            for key in ENGINE_METRICS:
                va = {s: metric_value(ra, key) for s, ra in sts[ref].values[(c, task, scen)].items()}
                vb = {s: metric_value(ra, key) for s, ra in sts[other].values[(c, task, scen)].items()}
                d = engine_difference(va, vb, conf)
                if d["n"]:
                    out.differences.append({"task": task, "scenario": scen, "controller": c, "metric": key, **d})
        seeds = sorted(set.intersection(*(set(sts[e].values[(c, task, scen)]) for e in (ref, other) for c in ctrls))
                       ) if ctrls else []
        if len(ctrls) < 2 or not seeds:
            continue

        def cube(e, keys):
            return np.array([[[metric_value(sts[e].values[(c, task, scen)][s], k) for k in keys] for c in ctrls]
                             for s in seeds], dtype=float)

        for name, keys in [(MEAN_RANK, RANK_METRICS)] + [(k, [k]) for k in RANK_METRICS]:
            a, b = cube(ref, keys), cube(other, keys)
            usable = [i for i in range(len(keys)) if np.isfinite(a[:, :, i]).any() and np.isfinite(b[:, :, i]).any()]
            if not usable:
                continue
            r = ranking_agreement(a[:, :, usable], b[:, :, usable], conf)
            out.rankings.append({"task": task, "scenario": scen, "ranking": name,
                                 "metrics": [keys[i] for i in usable], "controller_labels": ctrls, **r})
    suite.derived["engine_comparison"] = out
    return out
