"""Statistics of a results folder's repeated runs, for the report: groups, intervals, pairwise tests, claims.

Runs are grouped by task and scenario; within a group each controller (its
label: the controller, or the gain file when a study gave it another) has one
run per seed. Per group and controller every summary metric gets
:func:`.stats.describe` (mean, median, bootstrap interval of the mean), the
rates (moves reached, pushes recovered) get Wilson intervals, and every pair of
controllers is compared on the seeds both ran (:func:`.stats.paired`, Holm over
the pairs of one metric in one group). :func:`claim_evidence` judges the
paper's comparative claims on the paired intervals pooled over every task,
scenario and seed both controllers ran: a claim "agrees" only where the
interval excludes the other answer. With one seed per controller and group
there is nothing to put an interval on: :attr:`StudyStats.repeated` is False
and the report says the numbers are single samples.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import stats
from .analysis import PAPER_LABELS, SuiteAnalysis
from .table_format import PAPER_TABLE, Table, fmt

# Summary metrics described per controller: (summary key, label, unit).
METRICS = [
    ("time_to_reach_mean_s", "time to reach", "s"),
    ("cycle_time_s", "cycle time", "s"),
    ("rmse_rad", "tracking RMSE", "rad"),
    ("ee_rmse_m", "EE tracking RMSE", "m"),
    ("steady_state_error_max_rad", "worst steady-state error", "rad"),
    ("overshoot_max_pct", "worst overshoot", "%"),
    ("tv_rate_Nm_s", "torque total variation", "N·m/s"),
    ("hf_ratio", "HF power ratio", "1"),
    ("saturation_ratio", "saturation ratio", "1"),
    ("effort_energy_N2m2s", "effort energy ∫τ²", "N²·m²·s"),
    ("response_time_mean_s", "push response time", "s"),
    ("peak_deviation_max_rad", "push peak deviation", "rad"),
    ("push_tv_rate_Nm_s", "torque total variation during pushes", "N·m/s"),
]
# Metrics compared pairwise (a table row per pair of controllers).
PAIRWISE = ["time_to_reach_mean_s", "rmse_rad", "tv_rate_Nm_s", "hf_ratio", "effort_energy_N2m2s",
            "response_time_mean_s"]
# Panels of the interval figure: (summary key, axis label).
FIGURE_METRICS = [("time_to_reach_mean_s", "time to reach (s)"), ("rmse_rad", "tracking RMSE (rad)"),
                  ("tv_rate_Nm_s", "torque total variation (N·m/s)"), ("hf_ratio", "HF power ratio"),
                  ("effort_energy_N2m2s", "effort energy (N²·m²·s)"), ("response_time_mean_s", "push response (s)")]
BASIC = ("joint_effort_controller", "joint_position_controller", "joint_velocity_controller")
ACCURACY_RATE = 0.95  # "reaches the poses": the Wilson lower bound of moves reached is at least this


def scenario_of(run) -> str:
    s = run.config.get("scenario")
    if isinstance(s, dict):
        return str(s.get("name") or "ideal")
    return str(s) if isinstance(s, str) and s else "ideal"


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

    def samples(self, label: str, key: str, pushed_only: bool = False) -> dict[tuple, float]:
        """{(task, scenario, seed): value} of one controller over every group: the pairing key of the claims."""
        out = {}
        for (lab, task, scen), by_seed in self.values.items():
            if lab != label:
                continue
            for seed, ra in by_seed.items():
                if pushed_only and not ra.metrics["disturbances"]:
                    continue
                out[(task, scen, seed)] = metric_value(ra, key)
        return out

    def as_dict(self) -> dict:
        return {"bootstrap": self.settings.as_dict(), "repeated": self.repeated,
                "groups": [{"task": t, "scenario": s, "seeds": self.seeds[(t, s)]} for t, s in self.groups],
                "descriptions": self.descriptions, "rates": self.rates, "comparisons": self.comparisons}


def study_stats(suite: SuiteAnalysis, settings: stats.BootstrapSettings | None = None) -> StudyStats:
    """The statistics of ``suite``'s completed runs (computed once per suite and settings)."""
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
    for task, scen in groups:
        present = [c for c in controllers if (c, task, scen) in values]
        for c in present:
            runs = values[(c, task, scen)]
            for key, name, unit in METRICS:
                d = stats.describe([metric_value(ra, key) for ra in runs.values()], settings)
                if d.n:
                    out.descriptions.append({"task": task, "scenario": scen, "controller": c, "metric": key,
                                             "label": name, "unit": unit, **d.as_dict()})
            s = [ra.metrics["summary"] for ra in runs.values()]
            for rate, k_key, n_key in (("moves reached", "moves_reached", "moves"),
                                       ("pushes recovered", "pushes_recovered", "pushes")):
                n = sum(int(x[n_key]) for x in s)
                if n:
                    r = stats.wilson(sum(int(x[k_key]) for x in s), n, settings.confidence)
                    out.rates.append({"task": task, "scenario": scen, "controller": c, "what": rate, **r.as_dict()})
        for key in PAIRWISE:
            family = []
            for i, a in enumerate(present):
                for b in present[i + 1:]:
                    va = {seed: metric_value(ra, key) for seed, ra in values[(a, task, scen)].items()}
                    vb = {seed: metric_value(ra, key) for seed, ra in values[(b, task, scen)].items()}
                    _, xa, xb = stats.pairs_by_key(va, vb)
                    p = stats.paired(xa, xb, settings)
                    if p.n:
                        family.append({"task": task, "scenario": scen, "metric": key, "a": a, "b": b, **p.as_dict()})
            for row, adj in zip(family, stats.holm([r["p_value"] for r in family])):
                row["p_holm"] = float(adj)
            out.comparisons += family
    suite.derived["study_stats"] = out
    return out


# ---------------------------------------------------------------------------------- claims (report section 7)
@dataclass(frozen=True)
class Evidence:
    verdict: str   # agrees / disagrees / partly / inconclusive / cannot compare
    text: str


def _combine(parts: list[str]) -> str:
    """Several sub-claims: all supported → agrees; some contradicted → partly (or disagrees if none supported)."""
    if not parts or all(p == "no interval" for p in parts):
        return "cannot compare"
    yes, no = parts.count("supported"), parts.count("contradicted")
    if yes == len(parts):
        return "agrees"
    if no:
        return "partly" if yes else "disagrees"
    return "inconclusive"


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return "—"
    return f"{v:.3g}" if v != 0 else "0"


def _interval(lo: float, hi: float) -> str:
    return f"[{_fmt(lo)}, {_fmt(hi)}]"


def _ordered(st: StudyStats, a: str, b: str, key: str, claim: str, pushed_only: bool = False) -> tuple[str, str]:
    """Sub-claim ``a < b`` (claim "<") or ``a > b`` (">") on the paired difference's interval."""
    _, xa, xb = stats.pairs_by_key(st.samples(a, key, pushed_only), st.samples(b, key, pushed_only))
    p = stats.paired(xa, xb, st.settings)
    says = stats.direction(p.diff_ci_low, p.diff_ci_high)
    want = "a < b" if claim == "<" else "a > b"
    state = ("no interval" if says == "no interval" else "supported" if says == want
             else "unclear" if says == "unclear" else "contradicted")
    return state, (f"{display(a)} − {display(b)} = {_fmt(p.mean_difference)} {_interval(p.diff_ci_low, p.diff_ci_high)}"
                   f" (n = {p.n} pairs, Wilcoxon p = {_fmt(p.p_value)})")


def claim_evidence(suite: SuiteAnalysis) -> dict[str, Evidence]:
    """The paper's claims judged on intervals (empty when the runs are single samples)."""
    st = study_stats(suite)
    if not st.repeated:
        return {}
    conf = f"{st.settings.confidence:.0%}"
    have = set(st.controllers)
    out: dict[str, Evidence] = {}

    # accuracy: every controller reaches (almost) every pose
    parts, texts = [], []
    for c in st.controllers:
        k = sum(r["k"] for r in st.rates if r["controller"] == c and r["what"] == "moves reached")
        n = sum(r["n"] for r in st.rates if r["controller"] == c and r["what"] == "moves reached")
        if not n:
            continue
        w = stats.wilson(k, n, st.settings.confidence)
        parts.append("supported" if w.ci_low >= ACCURACY_RATE else "contradicted" if w.ci_high < ACCURACY_RATE
                     else "unclear")
        texts.append(f"{display(c)} {k}/{n} {_interval(w.ci_low, w.ci_high)}")
    if texts:
        out["accuracy"] = Evidence(_combine(parts), f"moves reached, Wilson {conf}: " + "; ".join(texts)
                                   + f" (agrees where the lower bound ≥ {ACCURACY_RATE:g})")

    # the basic controllers take the same time to reach: equivalence within a margin
    basic = [c for c in BASIC if c in have]
    pooled = [v for c in basic for v in st.samples(c, "time_to_reach_mean_s").values() if math.isfinite(v)]
    if len(basic) >= 2 and pooled:
        margin = max(0.2 * float(np.mean(pooled)), 0.1)
        parts, texts = [], []
        for i, a in enumerate(basic):
            for b in basic[i + 1:]:
                _, xa, xb = stats.pairs_by_key(st.samples(a, "time_to_reach_mean_s"),
                                               st.samples(b, "time_to_reach_mean_s"))
                p = stats.paired(xa, xb, st.settings)
                lo, hi = p.diff_ci_low, p.diff_ci_high
                if not (math.isfinite(lo) and math.isfinite(hi)):
                    parts.append("no interval")
                elif -margin <= lo and hi <= margin:
                    parts.append("supported")
                elif lo > margin or hi < -margin:
                    parts.append("contradicted")
                else:
                    parts.append("unclear")
                texts.append(f"{display(a)} − {display(b)} = {_fmt(p.mean_difference)} {_interval(lo, hi)} s "
                             f"(n = {p.n})")
        out["basic_same_time"] = Evidence(_combine(parts), f"paired differences of the time to reach, {conf}: "
                                          + "; ".join(texts) + f"; same = interval within ±{_fmt(margin)} s")

    # jitter of the basic controllers: position worst, effort smoothest
    subs = [(a, b, ">") for a, b in (("joint_position_controller", "joint_velocity_controller"),
                                     ("joint_position_controller", "joint_effort_controller"))
            if a in have and b in have]
    if "joint_effort_controller" in have and "joint_velocity_controller" in have:
        subs.append(("joint_effort_controller", "joint_velocity_controller", "<"))
    if subs:
        res = [_ordered(st, a, b, "tv_rate_Nm_s", cl) for a, b, cl in subs]
        out["basic_jitter"] = Evidence(_combine([r[0] for r in res]), f"torque total variation (N·m/s), paired {conf}: "
                                       + "; ".join(f"{t} → {s}" for s, t in res))

    if "aic" in have and "mrac" in have:
        s, t = _ordered(st, "mrac", "aic", "time_to_reach_mean_s", "<")
        out["mrac_faster"] = Evidence(_combine([s]), f"time to reach (s), paired {conf}: {t}")
        s, t = _ordered(st, "mrac", "aic", "tv_rate_Nm_s", ">")
        out["mrac_jitter"] = Evidence(_combine([s]), f"torque total variation (N·m/s), paired {conf}: {t}")
        s, t = _ordered(st, "aic", "mrac", "push_tv_rate_Nm_s", "<", pushed_only=True)
        out["aic_smoother_push"] = Evidence(_combine([s]), f"torque total variation during pushes (N·m/s), "
                                                           f"paired {conf}: {t}")

    # response times within a factor of two of the paper's
    parts, texts = [], []
    for c, (_, paper) in PAPER_TABLE.items():
        if c not in have:
            continue
        v = [x for x in st.samples(c, "response_time_mean_s", pushed_only=True).values()]
        d = stats.describe(v, st.settings)
        if d.n < 2:
            parts.append("no interval")
            continue
        lo, hi = paper / 2, paper * 2
        parts.append("supported" if lo <= d.ci_low and d.ci_high <= hi else
                     "contradicted" if d.ci_low > hi or d.ci_high < lo else "unclear")
        texts.append(f"{display(c)} {_fmt(d.mean)} {_interval(d.ci_low, d.ci_high)} s (paper {paper:g} s, n = {d.n})")
    if texts:
        out["response_times"] = Evidence(_combine(parts), f"mean response time, bootstrap {conf}: " + "; ".join(texts)
                                         + "; agrees where the interval lies within a factor 2 of the paper's")
    return out


def judge(row: list[str], evidence: dict[str, Evidence], claim: str) -> list[str]:
    """A section-7 row [paper, ours, verdict, why] with its verdict replaced by the interval's, when there is one."""
    e = evidence.get(claim)
    if e is None:
        return row
    word = {"agrees": "reproduced", "disagrees": "not reproduced", "cannot compare": "not testable here"}.get(
        e.verdict, e.verdict)  # the report's vocabulary (issue 11); "partly" and "inconclusive" stay
    return [row[0], f"{row[1]} — intervals: {e.text}", f"{word} (on the intervals)", row[3]]


# ---------------------------------------------------------------------------------- report tables
def _group_title(task: str, scenario: str) -> str:
    return f"task {task}, scenario {scenario}"


def description_tables(st: StudyStats) -> list:
    """Per group: every metric per controller (n, mean, median, interval) and the rates with Wilson intervals."""
    conf = f"{st.settings.confidence:.0%}"
    out = []
    for task, scen in st.groups:
        rows = []
        for d in st.descriptions:
            if (d["task"], d["scenario"]) != (task, scen):
                continue
            ci = _interval(d["ci_low"], d["ci_high"]) if d["n"] > 1 else "single sample"
            rows.append([display(d["controller"]), d["label"], d["unit"], str(d["n"]), fmt(d["mean"]),
                         fmt(d["median"]), fmt(d["std"]), ci])
        for r in st.rates:
            if (r["task"], r["scenario"]) != (task, scen):
                continue
            rows.append([display(r["controller"]), r["what"], "1", str(r["n"]), f"{r['k']}/{r['n']} = {fmt(r['rate'])}",
                         "—", "—", _interval(r["ci_low"], r["ci_high"]) + " (Wilson)"])
        seeds = st.seeds[(task, scen)]
        out.append(Table(["controller", "metric", "unit", "n", "mean", "median", "std", f"{conf} interval of the mean"],
                         rows, f"{_group_title(task, scen)}: {len(seeds)} seed(s) ({', '.join(map(str, seeds))}); "
                               f"intervals: bootstrap ({st.settings.method}, {st.settings.resamples} resamples, seed "
                               f"{st.settings.seed}) for means, Wilson score for rates"))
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
            says = stats.direction(c["diff_ci_low"], c["diff_ci_high"])
            says = {"a < b": f"{display(c['a'])} lower", "a > b": f"{display(c['a'])} higher"}.get(says, says)
            rows.append([names.get(c["metric"], c["metric"]), display(c["a"]), display(c["b"]), str(c["n"]),
                         fmt(c["mean_difference"]), _interval(c["diff_ci_low"], c["diff_ci_high"]),
                         fmt(c["rank_biserial"]), _interval(c["rb_ci_low"], c["rb_ci_high"]), fmt(c["statistic"]),
                         fmt(c["p_value"]), fmt(c["p_holm"]), says])
        if rows:
            out.append(Table(["metric", "A", "B", "pairs", "mean A − B", f"{conf} interval", "rank-biserial r",
                              f"{conf} interval", "Wilcoxon W", "p", "p (Holm)", "interval says"], rows,
                             f"{_group_title(task, scen)}: paired on seeds; Wilcoxon signed-rank (two-sided), Holm "
                             "over the pairs of each metric; r = (R+ − R−)/(R+ + R−) of the differences A − B; "
                             f"intervals: paired bootstrap ({st.settings.method}, {st.settings.resamples} resamples, "
                             f"seed {st.settings.seed})"))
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


def figure_runs(suite: SuiteAnalysis) -> list:
    """The runs that get figures of their own: all of them, or in a study with several seeds the lowest seed of
    each controller, task and scenario (the other seeds are in the interval figures and the tables)."""
    st = study_stats(suite)
    if not st.repeated:
        return list(suite.runs)
    keep = {id(by_seed[min(by_seed)]) for by_seed in st.values.values()}
    return [ra for ra in suite.runs if id(ra) in keep or ra.run.run_status != "completed"]
