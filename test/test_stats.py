"""Statistics of repeated runs, checked against hand-computed values on small synthetic tables."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from panda_bench_analysis import stats

FAST = stats.BootstrapSettings(resamples=2000, seed=7)

# A synthetic study table: one metric of three controllers on the same 8 seeds. "slow" is "fast" plus 1 s
# (plus a little seed noise), "twin" is "fast" plus zero-mean noise: a clear and an unclear difference.
SEEDS = list(range(8))
FAST_S = np.array([1.10, 0.95, 1.30, 1.05, 0.90, 1.20, 1.00, 1.15])
NOISE = np.array([0.03, -0.02, 0.01, -0.04, 0.02, 0.00, -0.01, 0.04])
TABLE = {"fast": dict(zip(SEEDS, FAST_S)), "slow": dict(zip(SEEDS, FAST_S + 1.0 + NOISE)),
         "twin": dict(zip(SEEDS, FAST_S + np.array([0.05, -0.05, 0.02, -0.02, 0.04, -0.04, 0.01, -0.01])))}


def test_describe_hand_values():
    d = stats.describe([1.0, 2.0, 3.0, 4.0, 10.0, math.nan], FAST)
    assert d.n == 5 and d.mean == pytest.approx(4.0) and d.median == pytest.approx(3.0)
    assert d.std == pytest.approx(math.sqrt(12.5))  # squared deviations 9+4+1+0+36 over n-1 = 4
    assert d.ci_low < 4.0 < d.ci_high


def test_bootstrap_interval_contains_known_mean_and_is_reproducible():
    rng = np.random.default_rng(3)
    x = 5.0 + rng.normal(0.0, 1.0, 30)
    d = stats.describe(x, FAST)
    assert d.ci_low < 5.0 < d.ci_high
    assert d.ci_high - d.ci_low < 1.5  # 95 % of a mean of 30 N(0,1): about ±0.36·2
    assert stats.describe(x, FAST) == d  # stated seed: the same interval every time
    other = stats.describe(x, stats.BootstrapSettings(resamples=2000, seed=8))
    assert (other.ci_low, other.ci_high) != (d.ci_low, d.ci_high)
    # scipy's own call with the same settings gives the same bounds
    ref = sps.bootstrap((x,), np.mean, n_resamples=2000, method="BCa", confidence_level=0.95,
                        random_state=np.random.default_rng(7)).confidence_interval
    assert (d.ci_low, d.ci_high) == pytest.approx((ref.low, ref.high))


def test_single_sample_and_constant_sample():
    one = stats.describe([2.5], FAST)
    assert one.n == 1 and one.mean == 2.5 and math.isnan(one.ci_low) and math.isnan(one.ci_high)
    const = stats.describe([0.5] * 6, FAST)
    assert (const.ci_low, const.ci_high) == (0.5, 0.5)
    assert stats.describe([], FAST).n == 0


def test_wilson_hand_values():
    # z = 1.959964: centre (0.8 + z²/20)/(1 + z²/10) = 0.716740, half-width
    # z/(1 + z²/10)·sqrt(0.8·0.2/10 + z²/400) = 0.226578
    r = stats.wilson(8, 10)
    assert r.rate == 0.8
    assert (r.ci_low, r.ci_high) == pytest.approx((0.490162, 0.943318), abs=1e-6)
    full = stats.wilson(20, 20)
    assert full.ci_high == pytest.approx(1.0) and full.ci_low == pytest.approx(20 / (20 + 1.959964 ** 2), abs=1e-6)
    assert math.isnan(stats.wilson(0, 0).ci_low)


def test_holm_hand_values():
    # sorted 0.01, 0.03, 0.04 times 3, 2, 1 -> 0.03, 0.06, 0.04 -> monotone 0.03, 0.06, 0.06
    adj = stats.holm([0.01, 0.04, 0.03, math.nan])
    assert adj[:3] == pytest.approx([0.03, 0.06, 0.06]) and math.isnan(adj[3])
    assert stats.holm([0.6, 0.9]) == pytest.approx([1.0, 1.0])  # capped at 1


def test_rank_biserial_hand_value():
    # differences 1, 2, -3, 4 -> ranks 1, 2, 3, 4; R+ = 7, R- = 3 -> (7 - 3)/10
    p = stats.paired([2.0, 4.0, 0.0, 9.0], [1.0, 2.0, 3.0, 5.0], FAST)
    assert p.rank_biserial == pytest.approx(0.4) and p.mean_difference == pytest.approx(1.0)


def test_paired_comparisons_on_the_synthetic_table():
    keys, fast, slow = stats.pairs_by_key(TABLE["fast"], TABLE["slow"])
    assert keys == SEEDS
    clear = stats.paired(fast, slow, FAST)
    assert clear.n == 8 and clear.mean_difference == pytest.approx(-1.0 - NOISE.mean())
    assert clear.diff_ci_high < 0 and stats.direction(clear.diff_ci_low, clear.diff_ci_high) == "a < b"
    assert clear.rank_biserial == -1.0
    ref = sps.wilcoxon(fast, slow)  # the same arrays through scipy directly
    assert clear.p_value == pytest.approx(ref.pvalue) and clear.statistic == pytest.approx(ref.statistic)

    _, f2, twin = stats.pairs_by_key(TABLE["fast"], TABLE["twin"])
    unclear = stats.paired(f2, twin, FAST)
    assert unclear.diff_ci_low < 0 < unclear.diff_ci_high
    assert stats.direction(unclear.diff_ci_low, unclear.diff_ci_high) == "unclear"
    assert unclear.p_value == pytest.approx(sps.wilcoxon(f2, twin).pvalue)
    assert unclear.p_value > 0.5 > clear.p_value

    adj = stats.holm([clear.p_value, unclear.p_value])
    assert adj[0] == pytest.approx(min(1.0, 2 * clear.p_value))


def test_paired_drops_incomplete_pairs_and_handles_ties():
    p = stats.paired([1.0, math.nan, 3.0], [1.0, 2.0, 3.0], FAST)
    assert p.n == 2 and p.p_value == 1.0 and p.mean_difference == 0.0
    with pytest.raises(ValueError):
        stats.paired([1.0], [1.0, 2.0])
    assert stats.direction(math.nan, math.nan) == "no interval"


# ---------------------------------------------------------------------------------- claims judged on intervals
class _Run:
    def __init__(self, controller, seed, task="robustness", scenario="realistic"):
        self.controller, self.task, self.plant, self.run_status = controller, task, "gaz2019", "completed"
        self.config = {"seed": seed, "scenario": {"name": scenario}, "controller": {"name": controller}}


class _RunAnalysis:
    def __init__(self, controller, seed, **summary):
        self.run = _Run(controller, seed)
        base = {"moves": 20, "moves_reached": 20, "pushes": 0, "pushes_recovered": 0}
        self.metrics = {"summary": {**base, **summary}, "disturbances": []}


class _Suite:
    """The slice of SuiteAnalysis the study statistics read: completed runs grouped by controller, parameters."""

    def __init__(self, runs):
        self.runs = runs
        self.params = type("P", (), {"statistics": FAST})()
        self.derived = {}

    def by_controller(self, completed_only=False):
        out = {}
        for ra in self.runs:
            out.setdefault(ra.run.controller, []).append(ra)
        return out


def _suite(mrac_offset: float, seeds=SEEDS) -> _Suite:
    runs = []
    for k in seeds:
        runs.append(_RunAnalysis("aic", k, time_to_reach_mean_s=FAST_S[k] + 1.0, tv_rate_Nm_s=10.0 + NOISE[k]))
        runs.append(_RunAnalysis("mrac", k, time_to_reach_mean_s=FAST_S[k] + 1.0 + mrac_offset + NOISE[k],
                                 tv_rate_Nm_s=50.0 + 3 * NOISE[k]))
    return _Suite(runs)


@pytest.mark.parametrize("offset, verdict", [(-0.5, "agrees"), (0.5, "disagrees"), (0.0, "inconclusive")])
def test_claims_agree_only_where_the_interval_says_so(offset, verdict):
    from panda_bench_analysis.study_stats import claim_evidence, study_stats

    suite = _suite(offset)
    assert study_stats(suite).repeated
    ev = claim_evidence(suite)
    assert ev["mrac_faster"].verdict == verdict, ev["mrac_faster"].text
    assert ev["mrac_jitter"].verdict == "agrees"  # 50 vs 10 N·m/s on every seed
    assert ev["accuracy"].verdict == "agrees"  # 160/160 moves: Wilson lower bound 160/(160 + z²) = 0.977
    assert "n = 8 pairs" in ev["mrac_faster"].text


def test_accuracy_claim_uses_the_wilson_bound():
    from panda_bench_analysis.study_stats import claim_evidence

    suite = _suite(0.0)
    for ra in suite.runs:
        if ra.run.controller == "mrac" and ra.run.config["seed"] < 3:
            ra.metrics["summary"]["moves_reached"] = 3  # 109/160 reached: Wilson upper bound below 0.95
    ev = claim_evidence(suite)
    assert ev["accuracy"].verdict == "partly" and "MRAC 109/160" in ev["accuracy"].text
    few = _suite(0.0, seeds=[0, 1])  # 40/40 reached: lower bound 40/(40 + z²) = 0.912 < 0.95
    assert claim_evidence(few)["accuracy"].verdict == "inconclusive"


def test_single_seed_gives_no_intervals():
    from panda_bench_analysis.study_stats import claim_evidence, study_stats

    suite = _suite(-0.5, seeds=[0])
    assert not study_stats(suite).repeated and claim_evidence(suite) == {}
