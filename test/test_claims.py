"""The paper's claims judged at the n a study uses (issue 21, items 3-5): per-run rates, Holm-adjusted tests
with "too few seeds to decide", every part of a claim checked (the worst joint included), plant text generated
from the runs' scenarios, and the claims table. Hand-built summaries only: no simulation, no bags."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from test_stats import _Suite as FakeSuite

from panda_bench_analysis import stats
from panda_bench_analysis.study_stats import (
    CLAIM_TEXT,
    all_reached,
    claim_evidence,
    claims_rows,
    claims_table,
    judge,
    plant_text,
    run_rate,
    study_stats,
)
from panda_bench_analysis.table_format import strict_jsonable

FAST = stats.BootstrapSettings(resamples=999, seed=7)
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
IDEAL = {"name": "ideal", "text": "description: ideal plant (exact sensors and actuation)\n"}
NOISY = {"name": "realistic", "text": ("description: realistic\ninterface: fci\nsensors:\n"
                                       "  position_noise_std: 2.0e-5\n  position_resolution: 1.2e-5\n"
                                       "  velocity_estimate:\n    cutoff_hz: 200.0\n"
                                       "actuation:\n  torque_rate_limit: 1000.0\n")}
POS, VEL, EFF = "joint_position_controller", "joint_velocity_controller", "joint_effort_controller"
# A little seed-to-seed spread, different for every seed (distinct magnitudes: no ties in the ranks).
WOBBLE = np.array([0.013, -0.021, 0.034, -0.008, 0.027, -0.016, 0.005, -0.031, 0.019, -0.012, 0.024, -0.003,
                   0.009, -0.026, 0.015, -0.019, 0.031, -0.006, 0.011, -0.023])


class _Summary(dict):
    """A run's summary: keys it does not set read as NaN (as an analysis of a run without them would)."""

    def __missing__(self, key):
        return math.nan


class _Run:
    def __init__(self, controller, seed, task, scenario):
        self.controller, self.task, self.plant, self.run_status = controller, task, "gaz2019", "completed"
        self.config = {"seed": seed, "scenario": dict(scenario), "controller": {"name": controller}}


class _RunAnalysis:
    def __init__(self, controller, seed, task="robustness", scenario=IDEAL, hp=1.0, worst="panda_joint2",
                 joint_hp=None, **summary):
        self.run = _Run(controller, seed, task, scenario)
        self.name = f"{controller}-{task}-s{seed}"
        base = {"moves": 20, "moves_reached": 20, "moves_all_reached": True, "pushes": 0, "pushes_recovered": 0,
                "time_to_reach_charged_mean_s": 1.0, "hp_rms_Nm": hp, "hp_rms_worst_joint": worst}
        base.update(summary)
        if "moves_reached" in summary and "moves_all_reached" not in summary:
            base["moves_all_reached"] = base["moves_reached"] == base["moves"]
        joint_hp = joint_hp if joint_hp is not None else [hp] * 7
        self.metrics = {"summary": _Summary(base), "disturbances": [],
                        "jitter": {"joint": {"hp_rms_Nm": dict(zip(JOINTS, joint_hp))}}}


def _Suite(runs):
    return FakeSuite(runs, FAST)


def basic_suite(seeds: int, scenario=IDEAL) -> _Suite:
    """Position clearly worst, effort clearly smoothest, on every joint and every seed."""
    runs = []
    for k in range(seeds):
        for ctrl, level in ((POS, 3.0), (VEL, 2.0), (EFF, 1.0)):
            hp = level + WOBBLE[k] * level
            runs.append(_RunAnalysis(ctrl, k, scenario=scenario, hp=hp,
                                     joint_hp=[hp * (1 + 0.01 * j) for j in range(7)],
                                     time_to_reach_charged_mean_s=1.0 + WOBBLE[k] + 0.001 * len(ctrl)))
    return _Suite(runs)


def advanced_suite(seeds: int, mrac_hp=5.0, worst="panda_joint2", mrac_time=0.6) -> _Suite:
    runs = []
    for k in range(seeds):
        runs.append(_RunAnalysis("aic", k, hp=1.0 + WOBBLE[k], time_to_reach_charged_mean_s=1.0 + WOBBLE[k]))
        runs.append(_RunAnalysis("mrac", k, hp=mrac_hp * (1.0 + 2 * WOBBLE[k]), worst=worst,
                                 time_to_reach_charged_mean_s=mrac_time + 1.5 * WOBBLE[k]))
    return _Suite(runs)


# ---------------------------------------------------------------------------------- too few seeds
def test_six_seeds_three_pairs_is_too_few_to_decide():
    """Three pairs on 6 seeds: every difference of one sign gives p = 2/2^6 = 0.031, Holm × 3 = 0.094 > 0.05."""
    e = claim_evidence(basic_suite(6))["basic_jitter"]
    tested = [p for p in e.parts if math.isfinite(p.p)]
    assert len(tested) == 3 and all(p.state == "too few" for p in tested)
    for p in tested:
        assert p.n == 6 and p.family == 3
        assert p.p == pytest.approx(0.03125) and p.p_holm == pytest.approx(0.09375)
        assert p.p_floor == pytest.approx(0.09375) and p.needed == 7
        assert p.ci_low > 0 or p.ci_high < 0  # the interval alone would have said "supported"
    assert e.verdict == "too few seeds"
    assert "smallest attainable Holm p = 0.094 > 0.05; needs ≥ 7 seeds" in e.why
    row = judge(["paper", "ours", "old verdict", "why"], {"basic_jitter": e}, "basic_jitter")
    assert row[2].startswith("too few seeds to decide (on the intervals; ") and "0.094" in row[2]
    # The same data on 7 seeds: 3 × 2/2^7 = 0.047 ≤ 0.05, and every part holds.
    e7 = claim_evidence(basic_suite(7))["basic_jitter"]
    assert e7.verdict == "agrees" and all(p.state == "supported" for p in e7.parts), e7.text


def test_a_single_test_claim_decides_at_six_seeds_not_at_five():
    e = claim_evidence(advanced_suite(6))["mrac_faster"]
    (p,) = e.parts
    assert p.family == 1 and p.p_holm == pytest.approx(0.03125) and e.verdict == "agrees"
    e5 = claim_evidence(advanced_suite(5))["mrac_faster"]
    assert e5.verdict == "too few seeds" and "smallest attainable Holm p = 0.062 > 0.05; needs ≥ 6 seeds" in e5.why


def test_supported_needs_the_interval_and_the_adjusted_p():
    """The interval excluding 0 is not enough (Wilcoxon p 0.11), nor is p without the interval (an outlier)."""
    def verdict(d):
        runs = []
        for k, x in enumerate(d):
            runs.append(_RunAnalysis("aic", k, time_to_reach_charged_mean_s=20.0))
            runs.append(_RunAnalysis("mrac", k, time_to_reach_charged_mean_s=20.0 - x))
        (p,) = claim_evidence(_Suite(runs))["mrac_faster"].parts
        return p

    p = verdict([10.2, 10.1, 10.3, -1.0, -1.1, -1.2, 10.4, 10.5])  # MRAC faster on 5 of 8 seeds, by a lot
    assert p.ci_high < 0 and p.p_holm == pytest.approx(0.109375) and p.state == "unclear"
    p = verdict([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 100.0])  # always faster, one seed by 100 s
    assert p.p_holm == pytest.approx(0.0078125) and p.ci_low < 0 < p.ci_high and p.state == "unclear"
    p = verdict([-0.5 - w for w in WOBBLE[:8]])  # MRAC slower on every seed: contradicted, on both counts
    assert p.ci_low > 0 and p.p_holm <= 0.05 and p.state == "contradicted"


def test_same_time_is_an_equivalence_test():
    """TOST: the interval within ±margin and both one-sided tests (1/2^n each, Holm × 3) at 6 seeds."""
    e = claim_evidence(basic_suite(6))["basic_same_time"]
    assert e.verdict == "agrees", e.text
    for p in e.parts:
        assert p.p == pytest.approx(1 / 64) and p.p_holm == pytest.approx(3 / 64) and p.p_floor == pytest.approx(3 / 64)
    slow = basic_suite(6)
    for ra in slow.runs:
        if ra.run.controller == POS:
            ra.metrics["summary"]["time_to_reach_charged_mean_s"] += 2.0  # far beyond the 0.2 s margin
    e = claim_evidence(slow)["basic_same_time"]
    states = {p.part.split(" (")[0]: p.state for p in e.parts}
    assert states == {"effort = position": "contradicted", "effort = velocity": "supported",
                      "position = velocity": "contradicted"}, states
    assert e.verdict == "partly" and e.why.startswith("failed: effort = position") and "position = velocity" in e.why
    assert "beyond the range: Holm p = 0.0469" in e.why  # 3 × 1/2^6: the one-sided test past the margin


def test_response_times_need_more_seeds_with_five_controllers():
    runs = []
    for k in range(6):
        for ctrl in (POS, VEL, EFF, "aic", "mrac"):
            ra = _RunAnalysis(ctrl, k, response_time_mean_s=0.18 + WOBBLE[k])
            ra.metrics["disturbances"] = [{"all": {"tv_rate_Nm_s": 1.0}}]
            runs.append(ra)
    e = claim_evidence(_Suite(runs))["response_times"]
    # TOST per controller (one-sided tests: 1/2^6 each), Holm over the five: 5/64 = 0.078 > 0.05 whatever the data
    assert all(p.family == 5 and p.p_floor == pytest.approx(5 / 64) and p.state == "too few" for p in e.parts)
    assert e.verdict == "too few seeds" and "smallest attainable Holm p = 0.078 > 0.05; needs ≥ 7 seeds" in e.why


# ---------------------------------------------------------------------------------- rates per run
def test_rates_are_per_run_not_pooled_moves():
    runs = [_RunAnalysis("aic", k) for k in range(6)]
    runs[0].metrics["summary"].update(moves_reached=19, moves_all_reached=False)
    for k, ra in enumerate(runs[:4]):
        ra.metrics["summary"].update(pushes=3, pushes_recovered=3 if k else 2)
    st = study_stats(_Suite(runs))
    rates = {r["what"]: r for r in st.rates}
    moves = rates["runs reaching every move"]
    assert (moves["k"], moves["n"], moves["events_k"], moves["events_n"]) == (5, 6, 119, 120)
    assert (moves["ci_low"], moves["ci_high"]) == pytest.approx(
        (stats.wilson(5, 6).ci_low, stats.wilson(5, 6).ci_high))  # 5 of 6 runs, not 119 of 120 moves
    pushes = rates["runs recovering from every push"]
    assert (pushes["k"], pushes["n"], pushes["events_k"], pushes["events_n"]) == (3, 4, 11, 12)
    # an older summary without moves_all_reached: from its counts
    assert all_reached({"moves": 4, "moves_reached": 4}) is True and all_reached({"moves": 0}) is None
    assert run_rate([{"moves": 4, "moves_reached": 3}, {"moves": 4, "moves_reached": 4}], all_reached).k == 1


def test_accuracy_rule_a_study_can_meet():
    """Share of runs reaching every move, Wilson lower bound ≥ 0.8: possible from 16 runs (16/16: 0.806)."""
    assert stats.wilson_min_n(0.8) == 16 and stats.wilson(16, 16).ci_low >= 0.8 > stats.wilson(15, 15).ci_low
    e = claim_evidence(advanced_suite(16))["accuracy"]
    assert e.verdict == "agrees" and all(p.n == 16 and p.state == "supported" for p in e.parts)
    e = claim_evidence(advanced_suite(8))["accuracy"]
    assert e.verdict == "too few seeds" and "needs ≥ 16 runs" in e.why
    half = advanced_suite(16)
    for ra in half.runs:
        if ra.run.controller == "mrac" and ra.run.config["seed"] % 2:
            ra.metrics["summary"].update(moves_reached=19, moves_all_reached=False)  # 8 of 16 runs miss one move
    e = claim_evidence(half)["accuracy"]
    assert e.verdict == "partly" and "failed: MRAC reaches every pose (runs reaching every move 8/16" in e.why


# ---------------------------------------------------------------------------------- every part checked
def test_mrac_jitter_checks_the_worst_joint_and_names_the_failed_part():
    e = claim_evidence(advanced_suite(6))["mrac_jitter"]
    assert e.verdict == "agrees" and [p.state for p in e.parts] == ["supported", "supported"], e.text
    much, joint = e.parts
    assert much.estimate == pytest.approx(np.exp(np.mean(np.log(5.0 * (1 + 2 * WOBBLE[:6]) / (1 + WOBBLE[:6])))))
    assert much.ci_low > 2.0 and joint.n == 6 and joint.estimate == 1.0
    e = claim_evidence(advanced_suite(6, worst="panda_joint4"))["mrac_jitter"]
    assert e.verdict == "partly" and [p.state for p in e.parts] == ["supported", "contradicted"]
    assert e.why.startswith("failed: joint 2 worst") and "j4 6" in e.why and "j2 worst in 0/6" in e.why
    e = claim_evidence(advanced_suite(6, mrac_hp=1.3))["mrac_jitter"]  # more, but not "much more"
    assert e.parts[0].state == "contradicted" and e.parts[0].ci_high < 2.0 and "failed: MRAC ≥ 2× AIC" in e.why


def test_basic_jitter_every_joint_part():
    suite = basic_suite(7)
    for ra in suite.runs:
        if ra.run.controller == EFF:  # effort above position on joint 7 in every run
            ra.metrics["jitter"]["joint"]["hp_rms_Nm"]["panda_joint7"] = 10.0
    e = claim_evidence(suite)["basic_jitter"]
    every = e.parts[-1]
    assert every.part.startswith("position above effort on every joint") and (every.n, every.state) == (
        7, "contradicted")
    assert e.verdict == "partly" and "failed: position above effort on every joint" in e.why


# ---------------------------------------------------------------------------------- text from the scenario
def test_plant_text_follows_the_scenario():
    ideal = plant_text(basic_suite(2).runs)
    assert "ideal: exact sensors, no torque noise" in ideal and "can only come from the loop itself" in ideal
    noisy = plant_text(basic_suite(2, scenario=NOISY).runs)
    assert "no sensor" not in noisy and "only come from the loop" not in noisy
    assert "position noise σ 2e-05 rad" in noisy and "position quantization 1.2e-05 rad" in noisy
    assert "200 Hz low-pass" in noisy and "torque-rate limit 1000 N·m/s" in noisy
    assert "not only from the loop itself" in noisy
    both = plant_text(basic_suite(2).runs + basic_suite(2, scenario=NOISY).runs)
    assert "ideal: exact sensors" in both and "realistic: position noise" in both and "not only" in both
    unknown = plant_text(basic_suite(2, scenario={"name": "realistic"}).runs)  # the scenario's text not recorded
    assert "not recorded" in unknown and "no sensor" not in unknown


def test_paper_comparison_jitter_text_from_the_scenario():
    """Section 7's jitter rows, built from hand-made runs: the plant sentence follows the runs' scenario."""
    from panda_bench_analysis.tables import paper_comparison

    def rows(suite):
        suite.params.metrics = type("M", (), {"abs_band_rad": 0.01, "hf_cutoff_hz": 20.0, "recovery_band_rad": 0.01})()
        for ra in suite.runs:
            ra.run.reference = type("R", (), {"interpolation": "quintic"})()
            ra.baseline_name = "reference"
        return {r[0]: r for r in paper_comparison(suite).rows}

    noisy = rows(basic_suite(6, scenario=NOISY))[CLAIM_TEXT["basic_jitter"]]
    assert "no sensor noise" not in noisy[3] and "position noise σ 2e-05 rad" in noisy[3]
    assert noisy[2].startswith("too few seeds to decide (on the intervals; ") and "needs ≥ 7 seeds" in noisy[2]
    ideal = rows(basic_suite(7))[CLAIM_TEXT["basic_jitter"]]
    assert "ideal: exact sensors" in ideal[3] and ideal[2].startswith("reproduced (on the intervals")


def test_paper_comparison_names_tied_worst_joints_in_joint_order():
    """MRAC's worst joints with equal counts are listed by name, not in a set's order (which follows the string
    hash: report.md differed between two runs of the same code)."""
    from panda_bench_analysis import tables

    suite = advanced_suite(6)
    suite.params.metrics = type("M", (), {"abs_band_rad": 0.01, "hf_cutoff_hz": 20.0, "recovery_band_rad": 0.01})()
    for k, ra in enumerate(suite.runs):
        ra.run.reference = type("R", (), {"interpolation": "quintic"})()
        ra.baseline_name = "reference"
        if ra.run.controller == "mrac":
            ra.metrics["summary"]["hp_rms_worst_joint"] = ("panda_joint4", "panda_joint2", "panda_joint6")[k % 3]
    row = {r[0]: r for r in tables.paper_comparison(suite).rows}[CLAIM_TEXT["mrac_jitter"]]
    assert "worst joint: j2 in 2/6 runs, j4 in 2/6 runs, j6 in 2/6 runs" in row[1], row[1]


# ---------------------------------------------------------------------------------- the claims table
def test_claims_table_lists_each_part_with_n_interval_and_adjusted_p():
    suite = basic_suite(6)
    table = claims_table(suite)
    assert table.headers[:4] == ["claim (paper)", "part", "metric: definition", "n"]
    jitter = [r for r in table.rows if r[0] == CLAIM_TEXT["basic_jitter"]]
    assert len(jitter) == 4  # three pairs and the every-joint part
    first = jitter[0]
    assert first[1] == "position > velocity" and first[3] == "6 pairs"
    assert first[2].startswith("hp_rms_Nm: per run, the RMS of the high-passed applied torque")
    assert "Student-t" in first[4] and first[4].startswith("1 [")
    assert first[5].startswith("0.0938 (raw 0.0312; Holm over 3; smallest attainable 0.094)")
    assert first[6] == "too few seeds (needs ≥ 7 pairs)" and first[7] == "too few seeds to decide"
    assert jitter[3][5] == "— (a rate)" and "Wilson" in jitter[3][4]
    rows = claims_rows(suite)
    assert {r["claim"] for r in rows} == {"accuracy", "basic_same_time", "basic_jitter"}
    assert all({"n", "ci_low", "ci_high", "p_holm", "p_floor", "needed", "state", "claim_verdict", "definition"}
               <= set(r) for r in rows)
    json.dumps(strict_jsonable(rows), allow_nan=False)
    assert claims_table(_Suite([_RunAnalysis("aic", 0)])) is None  # single samples: no table
