"""The report's tables as data, and their machine-readable twins.

A :class:`Table` is headers, rows of strings and a caption; the page builder
(:mod:`panda_bench_analysis.report`) renders it to Markdown and HTML. Here:
the runs / per-controller /
comparison / push / segment / jitter tables, the paper's Tables 1 and 2, the
point-by-point comparison with the paper's findings (verdicts), and
``metrics.json`` / ``*.csv``.
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from panda_bench_sim.contract.panda import JOINT_NAMES

from .analysis import NEGATIVE_CONTROLS, UNITS, RunAnalysis, SuiteAnalysis
from .study_stats import (
    CLAIM_TEXT,
    JITTER,
    MEAN_RANK,
    METRICS,
    MUCH_MORE,
    TAU_RESAMPLES,
    TAU_SEED,
    TIME,
    EngineComparison,
    all_reached,
    claim_evidence,
    cross_verdict,
    engine_comparison,
    engine_suite,
    judge,
    plant_text,
    verdict_word,
)
from .table_format import PAPER_TABLE, Table, display_label, fmt, strict_jsonable

BASIC = ("joint_effort_controller", "joint_position_controller", "joint_velocity_controller")
ADVANCED = ("aic", "mrac")


# ---------------------------------------------------------------------------------- across simulators
def engine_claims(suite: SuiteAnalysis) -> EngineComparison | None:
    """:func:`.study_stats.engine_comparison` with each of the paper's claims judged on each engine's runs alone
    (section 7's verdict, :func:`paper_comparison`) and marked by :func:`.study_stats.cross_verdict`."""
    cmp = engine_comparison(suite)
    if cmp is None or cmp.claims:
        return cmp
    keys = {text: key for key, text in CLAIM_TEXT.items()}
    verdicts: dict[str, dict[str, str]] = {}
    for e in cmp.engines:
        for row in paper_comparison(engine_suite(suite, e)).rows:
            if row[0] in keys:
                verdicts.setdefault(keys[row[0]], {})[e] = row[2]
    for key, by_engine in verdicts.items():
        words = {e: verdict_word(by_engine.get(e, "not testable here")) for e in cmp.engines}
        cmp.claims.append({"claim": key, "claim_text": CLAIM_TEXT[key], "verdicts": {e: by_engine.get(e, "")
                                                                                      for e in cmp.engines},
                           "words": words, "across": cross_verdict(words)})
    return cmp


def engine_tables(cmp: EngineComparison, confidence: float = 0.95) -> list[Table]:
    """The report's "Across simulators": the claims per engine, the ranking agreement, the per-metric differences."""
    ref, other = cmp.engines
    names = {k: (n, u) for k, n, u in METRICS}
    conf = f"{confidence:.0%}"
    claims = Table(["claim (paper)", f"verdict on {ref}", f"verdict on {other}", "across engines"],
                   [[c["claim_text"], c["verdicts"][ref] or "—", c["verdicts"][other] or "—", c["across"]]
                    for c in cmp.claims],
                   "Each claim of section 7 judged on each engine's runs alone (the same rules): 'holds on both' "
                   "where both engines reach the same decided verdict (reproduced, partly or not reproduced), "
                   "'engine-dependent' where they reach different ones, 'undecided on …' where an engine's runs "
                   "do not decide it (too few seeds, inconclusive, not testable)")
    def ranks(labels, values) -> str:
        return ", ".join(f"{display_label(c)} {fmt(x)}" for c, x in zip(labels, values))

    ranking = Table(["task", "scenario", "ranking", "controllers", "seeds", "Kendall's τ", f"{conf} interval",
                     f"mean ranks on {ref}", f"mean ranks on {other}"],
                    [[r["task"], r["scenario"], r["ranking"] if r["ranking"] == MEAN_RANK else names[r["ranking"]][0],
                      str(r["controllers"]), str(r["seeds"]), fmt(r["tau"]),
                      (f"[{fmt(r['ci_low'])}, {fmt(r['ci_high'])}]" if r["seeds"] >= 2 else "one seed: none"),
                      ranks(r["controller_labels"], r["mean_ranks_a"]),
                      ranks(r["controller_labels"], r["mean_ranks_b"])]
                     for r in cmp.rankings],
                    "Ranking agreement per task and scenario: per seed each metric ranks the controllers (1 = lowest); "
                    f"'{MEAN_RANK}' averages the ranks over the seeds and the metrics (time to reach with misses "
                    "charged, tracking RMSE, high-pass torque RMS, effort energy, push response time), the other "
                    "rows over the seeds on one metric; τ is Kendall's τ-b of the two engines' mean ranks (1: the "
                    "same order, −1: reversed); its interval the percentile bootstrap over seeds (the same seeds "
                    f"drawn for both engines, {TAU_RESAMPLES} resamples, RNG seed {TAU_SEED})", keep=3)
    diffs = Table(["task", "scenario", "controller", "metric", "unit", "n", f"mean on {ref}",
                   f"mean {other} − {ref}", f"{conf} t interval", "relative"],
                  [[d["task"], d["scenario"], display_label(d["controller"]), names[d["metric"]][0],
                    names[d["metric"]][1], str(d["n"]), fmt(d["mean_a"]), fmt(d["mean_difference"]),
                    f"[{fmt(d['t_low'])}, {fmt(d['t_high'])}]" if d["n"] >= 2 else "single pair",
                    fmt(d["relative"])] for d in cmp.differences],
                  f"Per task, scenario, controller and key metric: {other} − {ref} paired on the seed (the same "
                  f"task, scenario, seed and gains on both), its mean, the Student-t interval of the mean "
                  f"difference and the difference relative to the mean on {ref}", keep=4)
    return [claims, ranking, diffs]


# ---------------------------------------------------------------------------------- tables
def runs_table(suite: SuiteAnalysis) -> Table:
    rows = []
    for ra in suite.runs:
        mt = ra.metrics
        notes = "; ".join(mt["warnings"]) if mt["warnings"] else ""
        rows.append([ra.name, f"{display_label(mt['controller'])} ({mt['controller']})", mt["task"], mt["plant"],
                     f"{mt.get('scenario', 'ideal')} ({mt.get('seed', 0)})",
                     "truth" if mt.get("state_source") == "ground_truth/joint_states" else "joint_states",
                     str(mt["engine"] or "—"), mt["status"] + (" (truncated)" if mt["truncated"] else ""),
                     fmt(mt["duration_s"], 4), str(mt["ticks"]), mt["reference_interpolation"], mt["push_baseline"],
                     _admissible(mt["summary"]), notes])
    return Table(["run", "controller", "task", "plant", "scenario (seed)", "accuracy on", "engine", "status",
                  "duration (s)", "ticks", "reference", "push baseline", "admissible (config/robot/panda_limits.yaml)",
                  "notes"], rows)


def _admissible(summary: dict) -> str:
    """"yes", or the first limit a real Panda would have stopped the run at (admissibility.verdict)."""
    if summary.get("admissible") is None:
        return summary.get("first_violation") or "—"
    return "yes" if summary["admissible"] else f"no: {summary['first_violation']}"


_SUMMARY_COLUMNS = [
    ("moves reached", lambda s: f"{s['moves_reached']}/{s['moves']}"),
    ("time to reach mean (s)", lambda s: fmt(s["time_to_reach_mean_s"])),
    ("time to reach max (s)", lambda s: fmt(s["time_to_reach_max_s"])),
    ("EE time to reach (s)", lambda s: fmt(s["ee_time_to_reach_mean_s"])),
    ("rise (s)", lambda s: fmt(s["rise_time_mean_s"])),
    ("settling rel (s)", lambda s: fmt(s["settling_time_rel_mean_s"])),
    ("overshoot max (%)", lambda s: fmt(s["overshoot_max_pct"])),
    ("SSE max (rad)", lambda s: fmt(s["steady_state_error_max_rad"])),
    ("RMSE (rad)", lambda s: fmt(s["rmse_rad"])),
    ("EE RMSE (mm)", lambda s: fmt(s["ee_rmse_m"], scale=1e3)),
    ("TV (N·m/s)", lambda s: fmt(s["tv_rate_Nm_s"])),
    ("HF ratio (joint)", lambda s: f"{fmt(s['hf_ratio'])} ({_short(s['hf_worst_joint'])})"),
    ("dominant (Hz)", lambda s: fmt(s["dominant_hz"])),
    ("saturation", lambda s: fmt(s["saturation_ratio"])),
    ("∫τ² (N²m²s)", lambda s: fmt(s["effort_energy_N2m2s"])),
    ("pushes recovered", lambda s: f"{s['pushes_recovered']}/{s['pushes']}" if s["pushes"] else "—"),
    ("response (s)", lambda s: fmt(s["response_time_mean_s"])),
]


def _short(joint) -> str:
    return "—" if not joint else joint.replace("panda_joint", "j")


def controller_tables(suite: SuiteAnalysis) -> list[tuple[str, Table]]:
    """Per controller: one column per run (task), one row per metric (17 metrics by a few runs fit a page)."""
    out = []
    for ctrl, ras in suite.by_controller().items():
        rows = [[ra.run.task, ra.name, ra.metrics["status"]] + [f(ra.metrics["summary"]) for _, f in _SUMMARY_COLUMNS]
                for ra in ras]
        wide = Table(["task", "run", "status"] + [h for h, _ in _SUMMARY_COLUMNS], rows)
        out.append((ctrl, wide.transposed(f"{display_label(ctrl)} ({ctrl}): one column per run")))
    return out


def comparison_table(suite: SuiteAnalysis) -> Table:
    rows = []
    for ctrl, s in suite.controller_summary().items():
        rows.append([f"{display_label(ctrl)} ({ctrl})", str(s["runs"]), ", ".join(s["tasks"]),
                     f"{s['moves_reached']}/{s['moves']}", fmt(s["time_to_reach_mean_s"]), fmt(s["rmse_rad"]),
                     fmt(s["ee_rmse_m"], scale=1e3), fmt(s["steady_state_error_max_rad"]),
                     fmt(s["overshoot_max_pct"]), fmt(s["tv_rate_Nm_s"]), fmt(s["hf_ratio"]),
                     fmt(s["saturation_ratio"]), fmt(s["effort_energy_N2m2s"]),
                     f"{s['pushes_recovered']}/{s['pushes']}" if s["pushes"] else "—",
                     fmt(s["response_time_mean_s"]), fmt(s["peak_deviation_max_rad"]),
                     f"{s['admissible_runs']}/{s['runs']}"])
    wide = Table(["controller", "runs", "tasks", "moves reached", "time to reach (s)", "RMSE (rad)", "EE RMSE (mm)",
                  "SSE max (rad)", "overshoot max (%)", "TV (N·m/s)", "HF ratio", "saturation", "∫τ² (N²m²s)",
                  "pushes recovered", "response (s)", "peak deviation (rad)", "admissible on a real Panda"], rows)
    return wide.transposed("means over each controller's completed runs (worst value for maxima); one column per "
                           "controller")


def gain_set(ra: RunAnalysis) -> str:
    """Which gains a run used: ``shipped`` for a gain file of config/controllers, else the file's name."""
    ctrl = ra.run.config.get("controller")
    path = Path(ctrl.get("gains_file") or "") if isinstance(ctrl, dict) else Path("")
    if not path.name:
        return "unknown"
    return "shipped" if path.parent.name == "controllers" else path.stem


def gain_sets_table(suite: SuiteAnalysis) -> Table | None:
    """Every controller that ran with more than one gain file (hand-tuned vs tuned): one row per gain set,
    means over its completed runs, on the same tasks, scenarios and seeds. None when no controller did."""
    groups: dict[tuple[str, str], list[RunAnalysis]] = {}
    for ctrl, ras in suite.by_controller(completed_only=True).items():
        for ra in ras:
            groups.setdefault((ctrl, gain_set(ra)), []).append(ra)
    several = {c for c, _ in groups if sum(1 for c2, _ in groups if c2 == c) > 1}
    if not several:
        return None
    rows = []
    for (ctrl, gs), ras in groups.items():
        if ctrl not in several:
            continue
        s = [ra.metrics["summary"] for ra in ras]

        def mean(key):
            vals = [float(x[key]) for x in s if x[key] is not None and math.isfinite(float(x[key]))]
            return sum(vals) / len(vals) if vals else math.nan

        reached = sum(x["moves_reached"] for x in s)
        moves = sum(x["moves"] for x in s)
        pushes = sum(x["pushes"] for x in s)
        rec = sum(x["pushes_recovered"] for x in s)
        rows.append([f"{display_label(ctrl)} ({ctrl})", gs, str(len(ras)), f"{reached}/{moves}",
                     fmt(mean("time_to_reach_mean_s")), fmt(mean("rmse_rad")), fmt(mean("itae_rad_s2")),
                     fmt(mean("steady_state_error_max_rad")), fmt(mean("tv_rate_Nm_s")), fmt(mean("hf_ratio")),
                     f"{rec}/{pushes}" if pushes else "—", fmt(mean("peak_deviation_max_rad")),
                     fmt(mean("recovery_time_mean_s"))])
    return Table(["controller", "gains", "runs", "moves reached", "time to reach (s)", "RMSE (rad)", "ITAE (rad·s²)",
                  "SSE max (rad)", "TV (N·m/s)", "HF ratio", "pushes recovered", "peak deviation (rad)",
                  "recovery (s)"], rows,
                 "hand-tuned (shipped) vs tuned gains: means over each gain set's completed runs")


def _schedule(ra: RunAnalysis) -> str:
    """'pushes' for a run with disturbances, else its reference's schedule: 'step' (positions only) or 'quintic'."""
    if ra.metrics["disturbances"]:
        return "pushes"
    return "step" if ra.run.reference.interpolation == "linear" else "quintic"


def _agg(ras: list[RunAnalysis], key: str, how=np.nanmean) -> float:
    v = [ra.metrics["summary"][key] for ra in ras]
    v = [float(x) for x in v if isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)]
    return float(how(v)) if v else math.nan


def _reached(ras: list[RunAnalysis]) -> str:
    if not ras:
        return "—"
    return (f"{sum(ra.metrics['summary']['moves_reached'] for ra in ras)}/"
            f"{sum(ra.metrics['summary']['moves'] for ra in ras)}")


def schedule_comparison(suite: SuiteAnalysis) -> dict[str, dict[str, list[RunAnalysis]]]:
    """Completed runs per controller and schedule ('quintic', 'step', 'pushes')."""
    out: dict[str, dict[str, list[RunAnalysis]]] = {}
    for ctrl, ras in suite.by_controller(completed_only=True).items():
        groups: dict[str, list[RunAnalysis]] = {"quintic": [], "step": [], "pushes": []}
        for ra in ras:
            groups[_schedule(ra)].append(ra)
        out[ctrl] = groups
    return out


def schedule_table(suite: SuiteAnalysis) -> Table:
    """Every controller on both schedules and under pushes, with the measures that measure the controller."""
    rows = []
    for ctrl, g in schedule_comparison(suite).items():
        q, st, pu = g["quintic"], g["step"], g["pushes"]
        pushes = sum(ra.metrics["summary"]["pushes"] for ra in pu)
        rec = sum(ra.metrics["summary"]["pushes_recovered"] for ra in pu)
        name = f"{display_label(ctrl)} ({ctrl})"
        rows.append([
            name,
            _reached(q), fmt(_agg(q, "time_to_reach_after_reference_mean_s")), fmt(_agg(q, "hp_rms_Nm")),
            fmt(_agg(q, "tv_rate_Nm_s")), fmt(_agg(q, "gravity_free_energy_N2m2s")),
            _reached(st), fmt(_agg(st, "time_to_reach_mean_s")), fmt(_agg(st, "hp_rms_Nm")),
            fmt(_agg(st, "tv_rate_Nm_s")), fmt(_agg(st, "gravity_free_energy_N2m2s")),
            f"{rec}/{pushes}" if pushes else "—", fmt(_agg(pu, "peak_deviation_max_rad", np.nanmax)),
            fmt(_agg(pu, "deviation_iae_mean_rad_s")), fmt(_agg(pu, "recovery_50_mean_s")),
            fmt(_agg(pu, "recovery_90_mean_s")),
        ])
    return Table(["controller",
                  "quintic: moves reached", "quintic: lag after the move end (s)", "quintic: HP jitter RMS (N·m)",
                  "quintic: TV (N·m/s)", "quintic: ∫(τ−g)² (N²m²s)",
                  "step: moves reached", "step: time to reach from the switch (s)", "step: HP jitter RMS (N·m)",
                  "step: TV (N·m/s)", "step: ∫(τ−g)² (N²m²s)",
                  "pushes recovered (band)", "peak deviation max (rad)", "deviation IAE (rad·s)",
                  "50 % recovered after (s)", "90 % recovered after (s)"], rows,
                 "every controller on the smooth (quintic) and the paper's step schedule, and under the pushes; "
                 "means over completed runs (peak: worst). Lag = time to reach measured from the reference's "
                 "arrival; HP jitter = RMS of the torque above the high-pass cut-off; 50 %/90 % = time after the "
                 "push until the deviation is back to 50 %/10 % of its peak")


def paper_rows(suite: SuiteAnalysis, group) -> list[list[str]]:
    rows = []
    by = suite.by_controller(completed_only=True)
    for ctrl in group:
        paper_at, paper_resp = PAPER_TABLE[ctrl]
        if ctrl not in by:
            rows.append([display_label(ctrl), "not in these results", "—", paper_at, fmt(paper_resp), "—"])
            continue
        pushed = [ra for ra in by[ctrl] if ra.metrics["disturbances"]]
        if not pushed:
            rows.append([display_label(ctrl), "no pushes in these runs", "—", paper_at, fmt(paper_resp), "—"])
        for ra in pushed:
            ds = ra.metrics["disturbances"]
            at = " and ".join(fmt(d["t_on"], 3) for d in ds)
            resp = [d["all"]["response_time_s"] for d in ds]
            resp_s = " and ".join(fmt(v, 2) for v in resp)
            rows.append([display_label(ctrl), at, resp_s, paper_at, fmt(paper_resp), f"{ra.run.task} / {ra.name}"])
    return rows


def paper_tables(suite: SuiteAnalysis) -> list[Table]:
    headers = ["controller", "force applied at (s)", "response time (s)", "paper: force applied at (s)",
               "paper: response time (s)", "task / run"]
    return [Table(headers, paper_rows(suite, BASIC), "Table 1 (basic controllers), ours beside the paper's"),
            Table(headers, paper_rows(suite, ADVANCED), "Table 2 (advanced controllers), ours beside the paper's")]


def push_table(suite: SuiteAnalysis) -> Table:
    rows = []
    for ra in suite.runs:
        for d in ra.metrics["disturbances"]:
            a, e = d["all"], d["ee"]
            rows.append([f"{display_label(ra.run.controller)} / {ra.name}", str(d["index"] + 1), d["link"],
                         fmt(d["force_norm_N"]), fmt(d["t_on"], 4), fmt(d["duration_s"]),
                         f"{fmt(a['peak_deviation_rad'])} ({_short(a['peak_joint'])})",
                         fmt(e["peak_deviation_m"], scale=1e3), fmt(a["recovery_time_s"]),
                         fmt(a["response_time_s"]), fmt(a["recovered"]), fmt(e["recovery_time_s"]),
                         fmt(a["iae_rad_s"]), fmt(a["saturation_ratio"]), fmt(a["tv_rate_Nm_s"]),
                         fmt(a.get("tv_rate_excess_Nm_s", math.nan)), ra.metrics["push_baseline"]])
    return Table(["controller / run", "push", "link", "force (N)", "onset (s)", "duration (s)",
                  "peak deviation (rad, joint)", "EE peak (mm)", "recovery (s)", "response (s)", "recovered",
                  "EE recovery (s)", "IAE (rad·s)", "saturation", "TV in window (N·m/s)",
                  "TV added over the twin (N·m/s)", "baseline"], rows,
                 "every push in detail", keep=2)


def segment_table(ra: RunAnalysis) -> Table:
    rows = []
    for s in ra.metrics["segments"]:
        a, e = s["all"], s["ee"]
        rows.append([str(s["index"]), s["kind"], s["pose"] or "—", fmt(s["t_start"], 4), fmt(s["t_end"], 4),
                     fmt(a["step_rad"]), fmt(a["time_to_reach_s"]), fmt(e["time_to_reach_s"]), fmt(a["rise_time_s"]),
                     fmt(a["settling_time_rel_s"]), fmt(a["overshoot_pct"]), fmt(a["steady_state_error_rad"]),
                     fmt(e["steady_state_error_m"], scale=1e3), fmt(a["iae_rad_s"]), fmt(a["ise_rad2_s"]),
                     fmt(a["itae_rad_s2"]), fmt(a["rmse_rad"]), fmt(e["rmse_m"], scale=1e3)])
    return Table(["#", "kind", "pose", "start (s)", "end (s)", "step (rad)", "time to reach (s)",
                  "EE time to reach (s)", "rise (s)", "settling rel (s)", "overshoot (%)", "SSE (rad)", "EE SSE (mm)",
                  "IAE (rad·s)", "ISE (rad²·s)", "ITAE (rad·s²)", "RMSE (rad)", "EE RMSE (mm)"], rows,
                 f"{display_label(ra.run.controller)} / {ra.run.task} / {ra.name}: goal segments (all joints)", keep=3)


def jitter_table(ra: RunAnalysis) -> Table:
    j = ra.metrics["jitter"]["joint"]
    rows = [[name, fmt(j["hp_rms_Nm"][name]), fmt(j["transient_hp_rms_Nm"][name]), fmt(j["tv_rate_Nm_s"][name]),
             fmt(j["rms_rate_Nm_s"][name]), fmt(j["hf_ratio"][name]), fmt(j["dominant_hz"][name]),
             fmt(j["saturation_ratio"][name]), fmt(ra.metrics["energy"]["joint"]["effort_energy_N2m2s"][name]),
             fmt(ra.metrics["energy"]["joint"]["work_J"][name])] for name in JOINT_NAMES]
    return Table(["joint", "chatter: high-pass RMS, steady (N·m)", "high-pass RMS, transients (N·m)", "TV (N·m/s)",
                  "RMS τ̇ (N·m/s)", "HF share", "dominant above cut-off (Hz)", "saturation", "∫τ² (N²m²s)",
                  "work (J)"], rows,
                 f"{display_label(ra.run.controller)} / {ra.run.task} / {ra.name}: "
                 "applied-torque jitter and energy per joint")


# ---------------------------------------------------------------------------------- paper comparison
def _vals(suite: SuiteAnalysis, ctrl: str, key: str) -> list[float]:
    out = []
    for ra in suite.by_controller(completed_only=True).get(ctrl, []):
        v = ra.metrics["summary"][key]
        if v is not None and isinstance(v, (int, float)) and math.isfinite(v):
            out.append(float(v))
    return out


def _mean(suite, ctrl, key) -> float:
    v = _vals(suite, ctrl, key)
    return float(np.mean(v)) if v else math.nan


VERDICTS = ("reproduced", "partly", "not reproduced", "not testable here")


def _verdict(hits: int, n: int) -> str:
    """reproduced when every check holds, partly when some do, not reproduced when none; no check: not testable."""
    if n == 0:
        return "not testable here"
    return "reproduced" if hits == n else "partly" if hits else "not reproduced"


def _then(text: str) -> str:
    return f"; {text}" if text else ""


def paper_comparison(suite: SuiteAnalysis) -> Table:
    """The paper's findings (docs/reference.md, Paper numbers), each confronted with our numbers (completed runs).

    Verdict: "reproduced", "partly", "not reproduced" or "not testable here", always with the number it
    rests on; "why" says where the difference comes from our setup (band, push length, schedule) and, for the
    jitter claims, what the runs' scenarios put between controller and plant (:func:`.study_stats.plant_text`,
    generated from the recorded scenarios). Every part of a claim is checked (the worst joint included) and the
    verdict names the parts that failed. With repeated runs (several seeds) the verdict comes from the parts'
    intervals and Holm-adjusted tests (:func:`.study_stats.claim_evidence`): "reproduced" only where every
    part's interval excludes the other answer and its adjusted p ≤ α; "too few seeds to decide" where the
    smallest attainable adjusted p exceeds α.
    """
    evidence = claim_evidence(suite)
    groups = suite.by_controller(completed_only=True)
    sched = schedule_comparison(suite)
    present = set(groups)
    plants = sorted({ra.run.plant for ra in suite.runs})
    plant_note = (f"plant preset {', '.join(plants)}"
                  + (" (Gaz et al. 2019 identified dynamics with friction, not the paper's Gazebo model)"
                     if "gaz2019" in plants else "")
                  + (" (the Gazebo reference model; its link 3/5 inertias are not physical)"
                     if "gazebo_reference" in plants else ""))
    effort_note = ("effort here is the applied torque at the full 1 kHz rate; the paper's ROS 1 Gazebo "
                   "joint_states effort was the commanded torque, often at 50 Hz, which hides chattering")
    band = suite.params.metrics.abs_band_rad
    cutoff = suite.params.metrics.hf_cutoff_hz
    rows = []

    def missing(ctrls):
        gone = [c for c in ctrls if c not in present]
        return f"not in these results: {', '.join(display_label(c) for c in gone)}" if gone else ""

    def step_or_all(ctrl):
        """The step-schedule runs (the paper's goal switching) when there are any, else every run."""
        g = sched.get(ctrl, {})
        return (g.get("step") or [], "step") if g.get("step") else (groups.get(ctrl, []), "all")

    def mean_of(ras, key):
        return _agg(ras, key)

    # 1. accuracy: per run (a run reaches every move or not), the moves beside it
    paper5 = [c for c in BASIC + ADVANCED if c in present]

    def runs_reaching(ras):
        got = [all_reached(ra.metrics["summary"]) for ra in ras]
        got = [g for g in got if g is not None]
        return sum(got), len(got)

    reached = {c: runs_reaching(groups[c]) for c in paper5}
    ours = "; ".join(f"{display_label(c)} {a}/{b} runs (moves {_reached(groups[c])})"
                     for c, (a, b) in reached.items()) or "no runs"
    extra = [c for c in present if c not in paper5]
    if extra:
        ours += " (beyond the paper: " + "; ".join(
            f"{display_label(c)} {'/'.join(map(str, runs_reaching(groups[c])))} runs" for c in groups
            if c in extra) + ")"
    hits = sum(a == b and b > 0 for a, b in reached.values())
    rows.append([CLAIM_TEXT["accuracy"], "runs that reached every move within the band, every task (moves "
                 f"reached beside): {ours}",
                 _verdict(hits, len(reached)) + f" ({hits}/{len(reached)} reach every pose in every run)",
                 f"'reached' = every joint within {band} rad of the target until the segment ends — a stricter, "
                 "measured criterion than the paper's visual check; the effort controller is the inverse-dynamics "
                 "feedforward plus a joint PD, as the paper's setup fed its JointEffortController; the open-loop "
                 "feedforward alone is the negative control and is not counted; " + plant_note])
    rows[-1] = judge(rows[-1], evidence, "accuracy")

    # 2. basic controllers take the same time to reach (on the goal switching: it measures the controller)
    ttr, used = {}, set()
    for c in BASIC:
        if c in present:
            ras, which = step_or_all(c)
            used.add(which)
            ttr[c] = (mean_of(ras, TIME), _reached(ras))
    vals = [v for v, _ in ttr.values() if math.isfinite(v)]
    if len(vals) >= 2:
        spread = max(vals) - min(vals)
        same = spread <= max(0.2 * float(np.mean(vals)), 0.1)
        verdict = ("reproduced" if same else "not reproduced") + f" (spread {fmt(spread)} s)"
        ours = (", ".join(f"{display_label(c)} {fmt(v)} s (moves reached {r})" for c, (v, r) in ttr.items())
                + f" (spread {fmt(spread)} s)")
    else:
        verdict, ours = "not testable here", ", ".join(f"{display_label(c)} {fmt(v)} s"
                                                       for c, (v, _) in ttr.items()) or "—"
    if missing(BASIC):
        ours += f"; {missing(BASIC)}"
    rows.append([CLAIM_TEXT["basic_same_time"],
                 f"mean time to reach, a missed move charged its whole segment length "
                 f"({'step schedule, from the goal switch' if used == {'step'} else 'all runs'}): "
                 f"{ours}", verdict,
                 "measured on the paper's goal switching (pick_and_place_step) where present: there it is each "
                 "loop's bandwidth; on the smooth quintic schedule the move time sets it for any controller that "
                 "tracks (see the lag after the move end in section 4); same = spread ≤ 20 % of the mean (or 0.1 s)"])
    rows[-1] = judge(rows[-1], evidence, "basic_same_time")

    # 3. jitter of the basic controllers, measured on the high-passed torque (does not grow with the motion)
    hp = {c: _mean(suite, c, JITTER) for c in BASIC if c in present}
    tv = {c: _mean(suite, c, "tv_rate_Nm_s") for c in BASIC if c in present}
    if len(hp) >= 2 and all(math.isfinite(v) for v in hp.values()):
        order = sorted(hp, key=hp.get, reverse=True)
        checks = []
        if "joint_position_controller" in hp:
            checks.append(("position worst", order[0] == "joint_position_controller"))
        if "joint_effort_controller" in hp:
            checks.append(("effort smoothest", order[-1] == "joint_effort_controller"))
        all_joints = _all_joints_higher(suite, "joint_position_controller", "joint_effort_controller", "hp_rms_Nm")
        if all_joints is not None:
            checks.append(("position above effort on every joint", all_joints))
        verdict = _verdict(sum(ok for _, ok in checks), len(checks))
        verdict += " (" + "; ".join(f"{name} {'✓' if ok else '✗'}" for name, ok in checks) + ")"
        ours = (f"high-pass (> {fmt(cutoff)} Hz) torque RMS: " + ", ".join(f"{display_label(c)} {fmt(hp[c])} N·m"
                                                                          for c in order)
                + "; total variation: " + ", ".join(f"{display_label(c)} {fmt(tv[c])} N·m/s" for c in order))
    else:
        verdict, ours = "not testable here", missing(BASIC) or "—"
    rows.append([CLAIM_TEXT["basic_jitter"], ours, verdict,
                 effort_note + "; jitter is ranked by the RMS of the high-passed torque, which the motion's own "
                 "slow torque does not inflate (total variation beside it)"
                 + _then(plant_text([ra for c in BASIC for ra in groups.get(c, [])]))])
    rows[-1] = judge(rows[-1], evidence, "basic_jitter")

    # 4. MRAC faster than AIC
    a_r, a_w = step_or_all("aic")
    m_r, m_w = step_or_all("mrac")
    a_t, m_t = mean_of(a_r, TIME), mean_of(m_r, TIME)
    if math.isfinite(a_t) and math.isfinite(m_t):
        verdict = ("reproduced" if m_t < a_t else "not reproduced") + f" (MRAC {fmt(m_t)} s vs AIC {fmt(a_t)} s)"
        ours = (f"mean time to reach, a missed move charged its segment length "
                f"({'step schedule' if a_w == m_w == 'step' else 'all runs'}): MRAC {fmt(m_t)} s (moves reached "
                f"{_reached(m_r)}), AIC {fmt(a_t)} s (moves reached {_reached(a_r)})")
    else:
        verdict = "not testable here"
        ours = missing(ADVANCED) or f"time to reach: MRAC {fmt(m_t)} s, AIC {fmt(a_t)} s (not reached)"
    rows.append([CLAIM_TEXT["mrac_faster"], ours, verdict,
                 "the paper ran AIC and MRAC on different schedules (goals every 6 s vs 3 s, "
                 "docs/reference.md, Poses and schedule), which "
                 "alone gives 30 s vs 20 s, so the cycle time itself is not testable here (every controller gets "
                 "the same schedule); the time to reach each pose is the fair comparison"])
    rows[-1] = judge(rows[-1], evidence, "mrac_faster")

    # 5. MRAC jitters more than AIC, joint 2 worst
    a_hp, m_hp = _mean(suite, "aic", JITTER), _mean(suite, "mrac", JITTER)
    worst = [ra.metrics["summary"].get("hp_rms_worst_joint") for ra in groups.get("mrac", [])]
    worst = [w for w in worst if w]
    seen = ", ".join(f"{_short(w)} in {worst.count(w)}/{len(worst)} runs"
                     for w in sorted(set(worst), key=lambda w: (-worst.count(w), w))) or "—"
    if math.isfinite(a_hp) and math.isfinite(m_hp):
        checks = [(f"much more (≥ {MUCH_MORE:g}×: {fmt(m_hp / a_hp if a_hp > 0 else math.inf)}×)",
                   m_hp >= MUCH_MORE * a_hp),
                  (f"joint 2 worst (worst: {seen})", bool(worst) and worst.count("panda_joint2") == len(worst))]
        verdict = _verdict(sum(ok for _, ok in checks), len(checks))
        verdict += " (" + "; ".join(f"{name} {'✓' if ok else '✗'}" for name, ok in checks) + ")"
        ours = (f"high-pass torque RMS MRAC {fmt(m_hp)} N·m vs AIC {fmt(a_hp)} N·m (total variation MRAC "
                f"{fmt(_mean(suite, 'mrac', 'tv_rate_Nm_s'))} vs AIC {fmt(_mean(suite, 'aic', 'tv_rate_Nm_s'))} "
                f"N·m/s); MRAC's worst joint: {seen}")
    else:
        verdict, ours = "not testable here", missing(ADVANCED) or "—"
    rows.append([CLAIM_TEXT["mrac_jitter"], ours, verdict,
                 effort_note + "; MRAC's adaptive gains grow with the running error sums (reference code's quirks "
                 "kept, docs/reference.md, MRAC), gains as in the reference code "
                 "unless config/controllers says otherwise; 'much more' = at least "
                 f"{MUCH_MORE:g}× the high-pass torque RMS"
                 + _then(plant_text([ra for c in ADVANCED for ra in groups.get(c, [])]))])
    rows[-1] = judge(rows[-1], evidence, "mrac_jitter")

    # 6. AIC reacts more smoothly to the force
    def push_mean(ctrl, key, scope="all"):
        v = [d[scope][key] for ra in groups.get(ctrl, []) for d in ra.metrics["disturbances"]]
        v = [x for x in v if x is not None and isinstance(x, (int, float)) and math.isfinite(x)]
        return float(np.mean(v)) if v else math.nan

    # against the twin, what the push added to the torque's variation; without twins the window's own TV,
    # which holds the controller's noise floor
    twins = all(ra.metrics["push_baseline"] != "reference" for c in ADVANCED for ra in groups.get(c, [])
                if ra.metrics["disturbances"])
    key = "tv_rate_excess_Nm_s" if twins else "tv_rate_Nm_s"
    what = ("torque total variation the push added (the push window's minus the same-seed twin's)" if twins
            else "torque total variation during the pushes (no twins: the noise floor included)")
    a_w, m_w = push_mean("aic", key), push_mean("mrac", key)
    a_p, m_p = push_mean("aic", "peak_deviation_m", "ee"), push_mean("mrac", "peak_deviation_m", "ee")
    if math.isfinite(a_w) and math.isfinite(m_w):
        verdict = ("reproduced" if a_w < m_w else "not reproduced") + f" (AIC {fmt(a_w)} vs MRAC {fmt(m_w)} N·m/s)"
        ours = (f"{what}: AIC {fmt(a_w)} N·m/s, MRAC {fmt(m_w)} N·m/s; EE peak deviation "
                f"{'against the twin' if twins else 'against the reference'} AIC {fmt(a_p, scale=1e3)} mm, "
                f"MRAC {fmt(m_p, scale=1e3)} mm")
    else:
        verdict = "not testable here"
        ours = missing(ADVANCED) or "no pushes recorded for AIC and MRAC"
    rows.append([CLAIM_TEXT["aic_smoother_push"], ours, verdict,
                 "'smoothly' measured as the torque's total variation the push adds over the undisturbed twin "
                 "(the same controller, plant and seed without the push); the push is the task's or the scenario's "
                 "draw, the same for every controller of a seed"])
    rows[-1] = judge(rows[-1], evidence, "aic_smoother_push")

    # 7. response times
    parts, agree, n = [], 0, 0
    for c, (_, paper) in PAPER_TABLE.items():
        if c not in present:
            continue
        ours_c = _mean(suite, c, "response_time_mean_s")
        r90 = _mean(suite, c, "recovery_90_mean_s")
        pushed = any(ra.metrics["disturbances"] for ra in groups[c])
        n += pushed  # a controller without pushes is not counted; one that never recovered counts as a miss
        if not math.isfinite(ours_c):
            parts.append(f"{display_label(c)} — (paper {paper} s; 90 % of the peak recovered after {fmt(r90, 2)} s"
                         + ("" if pushed else "; no pushes") + ")")
            continue
        agree += 0.5 <= ours_c / paper <= 2.0
        parts.append(f"{display_label(c)} {fmt(ours_c, 2)} s (paper {paper} s; 90 % of the peak after {fmt(r90, 2)} s)")
    verdict = _verdict(agree, n) + (f" ({agree}/{n} within a factor 2)" if n else "")
    against_ref = sorted({display_label(c) for c, ras in groups.items() for ra in ras
                          if ra.metrics["disturbances"] and ra.baseline_name == "reference"})
    baseline_note = (f"; {', '.join(against_ref)}: no undisturbed run of the same reference in these results, so "
                     "the deviation is measured from the reference and the controller's own tracking lag counts "
                     "as deviation (run the same task without pushes, e.g. pick_and_place, to separate them)"
                     if against_ref else "")
    push_s = sorted({round(d["duration_s"], 3) for ras in groups.values() for ra in ras
                     for d in ra.metrics["disturbances"]})
    rows.append([CLAIM_TEXT["response_times"], "; ".join(parts) or "no pushes", verdict,
                 f"our setup differs: response = push duration ({', '.join(fmt(v) for v in push_s) or '—'} s here, "
                 "against the paper's instantaneous force of unknown size) + time until every joint is back within "
                 f"{suite.params.metrics.recovery_band_rad} rad of the undisturbed motion (a fixed band: a small push "
                 "may never leave it, a large one takes longer for the same dynamics); the 90 %-of-peak recovery "
                 "does not depend on the band; the paper read its times off plots, so only the order of magnitude "
                 "and the ranking are comparable; " + plant_note + baseline_note])
    rows[-1] = judge(rows[-1], evidence, "response_times")

    # 8. force timing
    times = sorted({tuple(round(d["t_on"], 3) for d in ra.metrics["disturbances"]) for ras in groups.values()
                    for ra in ras if ra.metrics["disturbances"]})
    rows.append(["Forces at different times per controller (3 and 5 s, 3.7 and 5.7 s, ... 6.4 s)",
                 "push onsets in our runs: " + ("; ".join(" and ".join(fmt(t, 3) for t in ts) for ts in times)
                                                or "none"),
                 "not testable here (differs by design)",
                 "the task schedules the pushes (same links, times and forces for every controller), at the middle "
                 "of a move against its direction, so the response times are comparable across controllers"])

    # 9. tuning
    gains = sorted({display_label(c) for c, ras in groups.items() for ra in ras if ra.metrics.get("controller_params")})
    rows.append(["PID tuning was manual and the joints interact; future work: learning-based tuning, gripper and "
                 "payload, more tasks",
                 "gains recorded with every run (metrics.json, controller_params)" + (f" for {', '.join(gains)}"
                                                                                      if gains else ""),
                 "not testable here (not a measurement)",
                 "our gains come from config/controllers, whose comments say which values are published (Franka's "
                 "PD gains, the AIC/MRAC reference code's) and which were tuned by hand here, with the check that "
                 "tuned them (tools/tune_check.py); the payload preset and further tasks run with the same analysis"])
    return Table(["paper (Zhang & Liu 2021)", "ours", "verdict", "why"], rows)


def _all_joints_higher(suite: SuiteAnalysis, a: str, b: str, key: str = "tv_rate_Nm_s") -> bool | None:
    groups = suite.by_controller(completed_only=True)
    ra_a = groups.get(a, [])
    ra_b = groups.get(b, [])
    if not ra_a or not ra_b:
        return None
    tv_a = np.nanmean([[r.metrics["jitter"]["joint"][key][n] for n in JOINT_NAMES] for r in ra_a], axis=0)
    tv_b = np.nanmean([[r.metrics["jitter"]["joint"][key][n] for n in JOINT_NAMES] for r in ra_b], axis=0)
    return bool(np.all(tv_a > tv_b))


# ---------------------------------------------------------------------------------- machine-readable outputs
def _long_rows(suite: SuiteAnalysis):
    # The parameters first, so the file states what its numbers were computed with.
    for key, value in suite.params.as_dict().items():
        yield ["*", "*", "*", "parameter", "", "", key, value, ""]
    for ra in suite.runs:
        mt = ra.metrics
        base = [mt["run"], mt["controller"], mt["task"]]

        def block(scope, index, data):
            for part in ("joint", "all", "ee"):
                for metric, value in (data.get(part) or {}).items():
                    unit = UNITS.get(metric, "")
                    if part == "joint" and isinstance(value, dict):
                        for joint, v in value.items():
                            yield base + [scope, index, joint, metric, v, unit]
                    elif not isinstance(value, (dict, list)):
                        yield base + [scope, index, "all" if part == "all" else "ee", metric, value, unit]

        for key, value in mt["summary"].items():
            if not isinstance(value, list):
                yield base + ["summary", "", "all", key, value, UNITS.get(key, "")]
        for s in mt["segments"]:
            yield from block("segment", s["index"], s)
        yield from block("tracking", "", mt["tracking"])
        yield from block("jitter", "", mt["jitter"])
        yield from block("energy", "", mt["energy"])
        for d in mt["disturbances"]:
            yield from block("disturbance", d["index"], d)


def _csv_value(v):
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "" if not math.isfinite(v) else repr(v)
    return v


def write_machine_readable(suite: SuiteAnalysis, out: Path) -> list[Path]:
    files = []
    p = out / "metrics.json"
    p.write_text(json.dumps(strict_jsonable(suite.as_dict()), indent=1, allow_nan=False) + "\n")
    files.append(p)
    p = out / "metrics_long.csv"
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["run", "controller", "task", "scope", "index", "joint", "metric", "value", "unit"])
        for row in _long_rows(suite):
            w.writerow([_csv_value(v) for v in row])
    files.append(p)
    p = out / "runs.csv"
    keys = list(suite.runs[0].metrics["summary"]) if suite.runs else []
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["run", "controller", "task", "plant", "status", "duration_s", "push_baseline"] + keys)
        for ra in suite.runs:
            mt = ra.metrics
            s = mt["summary"]
            w.writerow([mt["run"], mt["controller"], mt["task"], mt["plant"], mt["status"],
                        _csv_value(mt["duration_s"]), mt["push_baseline"]]
                       + [_csv_value(" ".join(map(str, s[k])) if isinstance(s[k], list) else s[k]) for k in keys])
    files.append(p)
    p = out / "controllers.csv"
    cs = suite.controller_summary()
    ckeys = list(next(iter(cs.values()))) if cs else []
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["controller"] + ckeys)
        for c, s in cs.items():
            w.writerow([c] + [_csv_value(" ".join(s[k]) if isinstance(s[k], list) else s[k]) for k in ckeys])
    files.append(p)
    p = out / "paper_tables.csv"
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        tables = paper_tables(suite)
        w.writerow(["table"] + tables[0].headers)
        for k, t in enumerate(tables, start=1):
            for r in t.rows:
                w.writerow([k] + r)
    files.append(p)
    return files


# ---------------------------------------------------------------------------------- summary
def summary_sentences(suite: SuiteAnalysis) -> list[str]:
    """Three sentences with the study's numbers: accuracy and speed, jitter, robustness (completed runs)."""
    summary = suite.controller_summary()
    # A negative control is expected to fail: it is never "the" smoothest or fastest, and its poses are its own clause.
    cs = {c: s for c, s in summary.items() if c not in NEGATIVE_CONTROLS}
    negatives = {c: s for c, s in summary.items() if c in NEGATIVE_CONTROLS}
    if not cs:
        failed = len(suite.failed)
        return ["No completed run could be analysed.", f"{failed} run(s) did not complete (section 2 says why).",
                "There are no numbers to compare."]
    tasks = sorted({t for s in cs.values() for t in s["tasks"]})
    plants = sorted({ra.run.plant for ra in suite.runs})
    band = suite.params.metrics.abs_band_rad
    moves = sum(s["moves"] for s in cs.values())
    reached = sum(s["moves_reached"] for s in cs.values())

    def ranked(key):
        vals = {c: s[key] for c, s in cs.items() if s[key] is not None and math.isfinite(s[key])}
        return sorted(vals.items(), key=lambda kv: kv[1])

    ttr = ranked("time_to_reach_mean_s")
    completed = sum(s["runs"] for s in summary.values())
    first = (f"{completed} completed runs of {len(summary)} controllers on {', '.join(tasks)} "
             f"(plant {', '.join(plants)}) "
             + ("; apart from the negative control, they " if negatives else "")
             + f"reached {reached} of {moves} poses within {fmt(band)} rad")
    if len(ttr) >= 2:
        first += (f"; fastest on average {display_label(ttr[0][0])} ({fmt(ttr[0][1])} s to reach), slowest "
                  f"{display_label(ttr[-1][0])} ({fmt(ttr[-1][1])} s)")
    never = [display_label(c) for c, s in cs.items() if s["moves"] and not s["moves_reached"]]
    if never:
        first += f", and {', '.join(never)} reached none"
    for c, s in negatives.items():
        first += (f"; the {display_label(c)} reached {s['moves_reached']} of {s['moves']}, "
                  "as a negative control should fail")
    tv = ranked("tv_rate_Nm_s")
    if len(tv) >= 2:
        ratio = tv[-1][1] / tv[0][1] if tv[0][1] > 0 else math.inf
        second = (f"The applied torque was smoothest with {display_label(tv[0][0])} "
                  f"(total variation {fmt(tv[0][1])} N·m/s) "
                  f"and jittered most with {display_label(tv[-1][0])} "
                  f"({fmt(tv[-1][1])} N·m/s, {fmt(ratio, 2)}× as much)")
    elif tv:
        second = f"The applied torque's total variation was {fmt(tv[0][1])} N·m/s ({display_label(tv[0][0])})"
    else:
        second = "No torque jitter could be measured"
    pushes = sum(s["pushes"] for s in cs.values())
    recovered = sum(s["pushes_recovered"] for s in cs.values())
    resp = ranked("response_time_mean_s")
    if pushes:
        third = (f"Of {pushes} pushes, {recovered} were recovered within {fmt(suite.params.metrics.recovery_timeout_s)}"
                 f" s of their end")
        if len(resp) >= 2:
            third += (f"; the mean response was quickest with {display_label(resp[0][0])} ({fmt(resp[0][1])} s) "
                      f"and slowest with {display_label(resp[-1][0])} ({fmt(resp[-1][1])} s)")
    else:
        third = "No run had pushes, so robustness was not measured"
    if suite.failed:
        third += f"; {len(suite.failed)} run(s) did not complete (section 2)"
    return [first + ".", second + ".", third + "."]
