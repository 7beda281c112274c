"""Conclusions across simulators (issue 27, item 3): the engine difference, the ranking agreement (Kendall's τ with
its bootstrap interval over seeds), the per-claim verdict across engines, and the report's "Across simulators"
section on a small real study of two controllers × two engines × two seeds. Hand-built values first."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from test_claims import _RunAnalysis, _Suite

from panda_bench_analysis.study_stats import (
    ENGINE_METRICS,
    MEAN_RANK,
    cross_verdict,
    engine_comparison,
    engine_difference,
    engine_suite,
    kendall_tau,
    mean_ranks,
    ranking_agreement,
    seed_ranks,
    suite_engines,
    verdict_word,
)

RNG = np.random.default_rng(3)
# 10 seeds × 5 controllers × 3 metrics: controller k around k (a clear order) with seed-to-seed spread
CUBE = RNG.normal(scale=0.3, size=(10, 5, 3)) + np.arange(5)[None, :, None]


# ---------------------------------------------------------------------------------- ranks and τ
def test_seed_ranks_rank_each_seed_and_metric_and_skip_missing_values():
    v = np.array([[[3.0, 1.0], [1.0, 1.0], [2.0, np.nan]]])  # 1 seed × 3 controllers × 2 metrics
    r = seed_ranks(v)
    assert r[0, :, 0].tolist() == [3.0, 1.0, 2.0]
    assert r[0, :2, 1].tolist() == [1.5, 1.5] and math.isnan(r[0, 2, 1])  # a tie shares its rank; NaN: no rank
    assert mean_ranks(v).tolist() == [2.25, 1.25, 2.0]


def test_identical_rankings_give_tau_one_and_reversed_minus_one():
    same = ranking_agreement(CUBE, CUBE.copy())
    assert same["tau"] == pytest.approx(1.0) and same["ci_low"] == pytest.approx(1.0)
    assert same["ci_high"] == pytest.approx(1.0) and same["seeds"] == 10 and same["controllers"] == 5
    reversed_ = ranking_agreement(CUBE, -CUBE)
    assert reversed_["tau"] == pytest.approx(-1.0)
    assert reversed_["ci_low"] == pytest.approx(-1.0) and reversed_["ci_high"] == pytest.approx(-1.0)
    assert kendall_tau([1, 2, 3], [1, 2, 3]) == pytest.approx(1.0)
    assert math.isnan(kendall_tau([1, 1, 1], [1, 2, 3]))  # a constant ranking has no τ
    assert kendall_tau([1, 2, math.nan, 3], [1, 2, 3, math.nan]) == pytest.approx(1.0)  # over the items ranked on both
    gap = CUBE.copy()
    gap[:, 4, :] = np.nan  # a controller without any value on one engine: τ over the other four
    r = ranking_agreement(CUBE, gap)
    assert r["tau"] == pytest.approx(1.0) and r["controllers"] == 4 and math.isnan(r["mean_ranks_b"][4])


def test_tau_interval_is_a_deterministic_bootstrap_over_seeds():
    noisy = CUBE + np.random.default_rng(5).normal(scale=2.0, size=CUBE.shape)  # the other engine: more spread
    a, b = ranking_agreement(CUBE, noisy), ranking_agreement(CUBE, noisy)
    assert a == b  # fixed RNG seed: the same interval on every analysis
    assert a["ci_low"] <= a["tau"] <= a["ci_high"] and a["ci_low"] < a["ci_high"] and a["valid_resamples"] > 1900
    other = ranking_agreement(CUBE, noisy, seed=99)
    assert other["tau"] == a["tau"] and other["rng_seed"] == 99  # τ itself does not depend on the resampling
    # resampling the seeds: with one seed there is nothing to resample
    one = ranking_agreement(CUBE[:1], noisy[:1])
    assert one["seeds"] == 1 and math.isnan(one["ci_low"]) and math.isnan(one["ci_high"])
    with pytest.raises(ValueError, match="one shape"):
        ranking_agreement(CUBE, CUBE[:, :4])


def test_engine_difference_is_paired_on_the_keys_with_its_t_interval():
    a = {0: 1.0, 1: 2.0, 2: 3.0, 3: 4.0}
    b = {0: 1.1, 1: 2.1, 2: 3.3, 3: math.nan, 9: 5.0}  # seed 3 is missing a value, seed 9 has no pair
    d = engine_difference(a, b)
    assert d["n"] == 3 and d["mean_difference"] == pytest.approx(0.5 / 3)
    assert d["t_low"] < d["mean_difference"] < d["t_high"] and d["mean_a"] == pytest.approx(2.0)
    assert d["relative"] == pytest.approx(0.5 / 3 / 2.0)
    one = engine_difference({0: 1.0}, {0: 1.5})
    assert one["n"] == 1 and one["mean_difference"] == 0.5 and math.isnan(one["t_low"])
    assert engine_difference({0: 1.0}, {1: 1.0})["n"] == 0


# ---------------------------------------------------------------------------------- verdicts across engines
@pytest.mark.parametrize("words, label", [
    ({"pybullet": "reproduced", "mujoco": "reproduced"}, "holds on both"),
    ({"pybullet": "not reproduced", "mujoco": "not reproduced"}, "holds on both"),
    ({"pybullet": "partly", "mujoco": "partly"}, "holds on both"),
    ({"pybullet": "reproduced", "mujoco": "partly"}, "engine-dependent"),
    ({"pybullet": "reproduced", "mujoco": "not reproduced"}, "engine-dependent"),
    ({"pybullet": "reproduced", "mujoco": "too few seeds to decide"}, "undecided on mujoco"),
    ({"pybullet": "inconclusive", "mujoco": "not testable here"}, "undecided on pybullet, mujoco"),
])
def test_cross_verdict_labels(words, label):
    assert cross_verdict(words) == label


def test_verdict_word_reads_section_7s_verdicts():
    assert verdict_word("reproduced (on the intervals)") == "reproduced"
    assert verdict_word("too few seeds to decide (on the intervals; needs ≥ 7 seeds)") == "too few seeds to decide"
    assert verdict_word("not reproduced") == "not reproduced"


# ---------------------------------------------------------------------------------- hand-built two-engine suite
def _engine_suite(seeds: int, mujoco_offset: float = 0.0, swap: bool = False) -> _Suite:
    """aic faster and smoother than mrac on PyBullet; MuJoCo the same plus ``mujoco_offset`` (``swap``: reversed)."""
    runs = []
    for k in range(seeds):
        for engine in ("pybullet", "mujoco"):
            for ctrl, level in (("aic", 1.0), ("mrac", 2.0)):
                if engine == "mujoco" and swap:
                    level = 3.0 - level
                off = mujoco_offset if engine == "mujoco" else 0.0
                ra = _RunAnalysis(ctrl, k, hp=level + 0.01 * k + off, rmse_rad=0.1 * level + 0.001 * k,
                                  time_to_reach_charged_mean_s=level + 0.02 * k)
                if engine == "mujoco":
                    ra.run.config["physics"] = {"name": "mujoco", "version": "test"}
                runs.append(ra)
    return _Suite(runs)


def test_engine_comparison_pairs_runs_and_ranks_per_group():
    suite = _engine_suite(4, mujoco_offset=0.5)
    assert suite_engines(suite) == ["pybullet", "mujoco"]
    assert len(engine_suite(suite, "mujoco").runs) == 8 and suite.runs  # the full suite is left as it was
    cmp = engine_comparison(suite)
    assert cmp.engines == ["pybullet", "mujoco"] and cmp.runs == {"pybullet": 8, "mujoco": 8}
    hp = {d["controller"]: d for d in cmp.differences if d["metric"] == "hp_rms_Nm"}
    assert hp["aic"]["n"] == 4 and hp["aic"]["mean_difference"] == pytest.approx(0.5)
    rmse = {d["controller"]: d for d in cmp.differences if d["metric"] == "rmse_rad"}
    assert rmse["mrac"]["mean_difference"] == pytest.approx(0.0)
    assert {d["metric"] for d in cmp.differences} <= set(ENGINE_METRICS)
    overall = next(r for r in cmp.rankings if r["ranking"] == MEAN_RANK)
    assert overall["tau"] == pytest.approx(1.0) and overall["controller_labels"] == ["aic", "mrac"]
    assert overall["mean_ranks_a"] == [1.0, 2.0]
    swapped = next(r for r in engine_comparison(_engine_suite(4, swap=True)).rankings if r["ranking"] == MEAN_RANK)
    assert swapped["tau"] == pytest.approx(-1.0)
    json.dumps(cmp.as_dict(), default=float)


def test_one_engine_has_no_comparison():
    one = _Suite([r for r in _engine_suite(3).runs if "physics" not in r.run.config])
    assert suite_engines(one) == ["pybullet"] and engine_comparison(one) is None


# ---------------------------------------------------------------------------------- a small real study
@pytest.fixture(scope="module")
def two_engine_study(tmp_path_factory):
    from panda_bench_tasks.study import load_study, run_study

    tmp = tmp_path_factory.mktemp("engines")
    path = tmp / "cross.yaml"
    path.write_text("controllers: [aic, joint_position_controller]\ntasks: [pick_and_place]\n"
                    "scenarios: [realistic]\nseeds: 2\nphysics: [pybullet, mujoco]\n")
    outcome = run_study(load_study(path), tmp / "out", jobs=1, quiet=True, duration=0.6, engine="inprocess")
    assert outcome.ok and len(outcome.results) == 8
    return tmp / "out"


def test_report_across_simulators_only_with_two_engines(two_engine_study):
    from panda_bench_analysis.analysis import analyze_results, load_parameters
    from panda_bench_analysis.bag import load_results
    from panda_bench_analysis.report import build_report

    out = two_engine_study
    assert {p.name for p in out.iterdir() if p.name.endswith("-mujoco")} == {
        "aic-pick_and_place-realistic-s0-mujoco", "aic-pick_and_place-realistic-s1-mujoco",
        "joint_position_controller-pick_and_place-realistic-s0-mujoco",
        "joint_position_controller-pick_and_place-realistic-s1-mujoco"}
    suite = analyze_results(load_results(out), load_parameters(None))
    md, _ = build_report(suite, out / "report")
    text = md.read_text()
    assert "## Across simulators" in text and "Kendall's τ" in text
    assert any(label in text for label in ("holds on both", "engine-dependent", "undecided on"))
    data = json.loads((out / "report" / "statistics.json").read_text())
    eng = data["engines"]
    assert eng["engines"] == ["pybullet", "mujoco"] and eng["runs"] == {"pybullet": 4, "mujoco": 4}
    overall = next(r for r in eng["rankings"] if r["ranking"] == MEAN_RANK)
    assert overall["seeds"] == 2 and overall["controllers"] == 2 and -1 <= overall["tau"] <= 1
    rmse = {d["controller"]: d for d in eng["differences"] if d["metric"] == "rmse_rad"}
    assert rmse["aic"]["n"] == 2 and abs(rmse["aic"]["relative"]) < 1e-3  # the engines agree away from limits
    assert {c["claim"] for c in eng["claims"]} and all(
        c["across"] in ("holds on both", "engine-dependent") or c["across"].startswith("undecided on")
        for c in eng["claims"])
    # the report's own sections: the PyBullet runs only (4 of them in the statistics), as a one-engine report
    assert {d["n"] for d in data["descriptions"] if d["metric"] == "rmse_rad"} == {2}
    # one engine: no section, no key (the report as it was)
    single = engine_suite(suite, "pybullet")
    md1, _ = build_report(single, out / "report_pybullet")
    assert "Across simulators" not in md1.read_text()
    assert "engines" not in json.loads((out / "report_pybullet" / "statistics.json").read_text())
