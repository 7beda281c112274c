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


def test_t_interval_hand_values():
    # mean 3.5, s = sqrt(3.5), t(0.975, 5) = 2.570582: half-width 2.570582·1.870829/sqrt(6) = 1.963314
    d = stats.describe([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], FAST)
    assert (d.t_ci_low, d.t_ci_high) == pytest.approx((1.536686, 5.463314), abs=1e-6)
    ref = sps.t.interval(0.95, 5, loc=3.5, scale=sps.sem([1, 2, 3, 4, 5, 6]))
    assert stats.t_interval([1, 2, 3, 4, 5, 6]) == pytest.approx(ref)
    assert stats.t_interval([2.0, 2.0, 2.0]) == (2.0, 2.0) and all(map(math.isnan, stats.t_interval([1.0])))
    p = stats.paired([2.0, 4.0, 0.0, 9.0], [1.0, 2.0, 3.0, 5.0], FAST)
    assert (p.diff_t_low, p.diff_t_high) == pytest.approx(stats.t_interval([1.0, 2.0, -3.0, 4.0]))


# Coverage of "95 %" intervals of the mean, simulated with a fixed seed (issue 21: BCa covers 82-87 % at n = 6).
# Measured here (1000 samples for t, 300 for BCa with 999 resamples):
#   normal(1, 0.5)       n = 6:  t 0.95, BCa 0.86      n = 20: t 0.94, BCa 0.92
#   lognormal(0, 0.5)    n = 6:  t 0.91, BCa 0.85      n = 20: t 0.92, BCa 0.92
# The t-interval keeps its coverage on normal data at any n (it is exact there); on skewed data it undercovers
# a little at n = 6, less than BCa, which is why the claims use it.
@pytest.mark.parametrize("n", [6, 20])
def test_t_interval_keeps_its_coverage_at_small_n_and_bca_does_not(n):
    rng = np.random.default_rng(20240 + n)
    normal = rng.normal(1.0, 0.5, (1000, n))
    lo, hi = zip(*(stats.t_interval(x) for x in normal))
    t_cover = np.mean((np.array(lo) <= 1.0) & (1.0 <= np.array(hi)))
    assert 0.93 <= t_cover <= 0.97, t_cover  # 1000 samples: ±0.014 is two standard errors of 0.95
    few = stats.BootstrapSettings(resamples=999, seed=3)
    bca_cover = np.mean([(lambda d: d.ci_low <= 1.0 <= d.ci_high)(stats.describe(x, few)) for x in normal[:300]])
    assert bca_cover < t_cover and (bca_cover < 0.9 if n == 6 else bca_cover < 0.935), bca_cover
    mu = math.exp(0.5 ** 2 / 2)  # the mean of lognormal(0, 0.5): skewed, the harder case
    skewed = rng.lognormal(0.0, 0.5, (1000, n))
    lo, hi = zip(*(stats.t_interval(x) for x in skewed))
    t_skew = np.mean((np.array(lo) <= mu) & (mu <= np.array(hi)))
    assert t_skew >= 0.9, t_skew
    if n == 6:
        bca_skew = np.mean([(lambda d: d.ci_low <= mu <= d.ci_high)(stats.describe(x, few)) for x in skewed[:300]])
        assert bca_skew < 0.88 < t_skew, bca_skew


@pytest.mark.parametrize("n", [1, 2, 3, 5, 6, 7, 10, 20, 50, 51, 60])
def test_wilcoxon_floor_is_scipy_on_differences_of_one_sign(n):
    d = np.arange(1.0, n + 1.0)  # all positive, no ties, no zeros: the most extreme ranks
    with np.errstate(all="ignore"):
        two = sps.wilcoxon(d).pvalue
        one = sps.wilcoxon(d, alternative="greater").pvalue
    assert stats.wilcoxon_floor(n) == pytest.approx(two, rel=1e-9)
    assert stats.wilcoxon_floor(n, "greater") == pytest.approx(one, rel=1e-9)
    assert stats.signed_rank(d) == pytest.approx(two) and stats.signed_rank(-d, "less") == pytest.approx(one)
    assert stats.wilcoxon_floor(6) == pytest.approx(0.03125)


def test_holm_floor_and_the_pairs_a_family_needs():
    # three pairs of controllers on 6 seeds, each every difference of one sign: 3 × 0.03125 = 0.094
    p6 = sps.wilcoxon(np.arange(1.0, 7.0)).pvalue
    assert min(stats.holm([p6, p6, p6])) == pytest.approx(stats.holm_floor(6, 3)) == pytest.approx(0.09375)
    assert stats.holm_floor(7, 3) == pytest.approx(0.046875) and stats.holm_floor(3, 1) == 0.25
    assert stats.pairs_needed(1) == 6 and stats.pairs_needed(3) == 7 and stats.pairs_needed(91) == 12
    assert stats.pairs_needed(3, alternative="greater") == 6  # 3/2^6 = 0.047
    for m in (1, 2, 3, 5, 10, 91):
        n = stats.pairs_needed(m)
        assert stats.holm_floor(n, m) <= 0.05 < stats.holm_floor(n - 1, m)


def test_wilson_min_n():
    # the "all reach the poses" rule of the issue: a Wilson lower bound ≥ 0.95 takes 73 trials, all successes
    assert stats.wilson_min_n(0.95) == 73 and stats.wilson(73, 73).ci_low >= 0.95 > stats.wilson(72, 72).ci_low
    assert stats.wilson_min_n(0.8) == 16 and stats.wilson_min_n(0.5) == 4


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
        base = {"moves": 20, "moves_reached": 20, "moves_all_reached": True, "pushes": 0, "pushes_recovered": 0,
                "hp_rms_worst_joint": "panda_joint2"}
        self.metrics = {"summary": {**base, **summary}, "disturbances": []}


class _Suite:
    """The slice of SuiteAnalysis the study statistics read: completed runs grouped by controller, parameters
    (also test_claims')."""

    def __init__(self, runs, settings=FAST):
        self.runs = runs
        self.params = type("P", (), {"statistics": settings})()
        self.derived = {}

    def by_controller(self, completed_only=False):
        out = {}
        for ra in self.runs:
            out.setdefault(ra.run.controller, []).append(ra)
        return out


def _suite(mrac_offset: float, seeds=SEEDS) -> _Suite:
    runs = []
    for k in seeds:
        runs.append(_RunAnalysis("aic", k, time_to_reach_charged_mean_s=FAST_S[k] + 1.0, hp_rms_Nm=10.0 + NOISE[k]))
        runs.append(_RunAnalysis("mrac", k, time_to_reach_charged_mean_s=FAST_S[k] + 1.0 + mrac_offset + NOISE[k],
                                 hp_rms_Nm=50.0 + 3 * NOISE[k]))
    return _Suite(runs)


@pytest.mark.parametrize("offset, verdict", [(-0.5, "agrees"), (0.5, "disagrees"), (0.0, "inconclusive")])
def test_claims_agree_only_where_the_interval_says_so(offset, verdict):
    from panda_bench_analysis.study_stats import claim_evidence, study_stats

    suite = _suite(offset)
    assert study_stats(suite).repeated
    ev = claim_evidence(suite)
    assert ev["mrac_faster"].verdict == verdict, ev["mrac_faster"].text
    assert ev["mrac_jitter"].verdict == "agrees"  # 50 vs 10 N·m on every seed (5×), joint 2 worst in 8/8 runs
    # 8 of 8 runs reach every move: the Wilson lower bound 8/(8 + z²) = 0.68 cannot reach 0.8 below 16 runs
    assert ev["accuracy"].verdict == "too few seeds" and "needs ≥ 16 runs" in ev["accuracy"].why
    assert "n = 8 pairs" in ev["mrac_faster"].text


def test_accuracy_claim_uses_the_wilson_bound_over_runs():
    from panda_bench_analysis.study_stats import claim_evidence

    suite = _suite(0.0, seeds=range(8))
    for ra in suite.runs:
        if ra.run.controller == "mrac" and ra.run.config["seed"] < 6:
            ra.metrics["summary"].update(moves_reached=19, moves_all_reached=False)  # 2 of 8 runs reach every move
    ev = claim_evidence(suite)
    # MRAC 2/8 runs: Wilson upper bound 0.59 < 0.8, contradicted on 8 runs; AIC 8/8: too few runs to show it
    assert ev["accuracy"].verdict == "disagrees", ev["accuracy"].text
    assert ev["accuracy"].why.startswith("failed: MRAC reaches every pose (runs reaching every move 2/8")
    assert "AIC reaches every pose (n = 8 runs: needs ≥ 16 runs)" in ev["accuracy"].why
    # 5 of 8: upper bound 0.86 ≥ 0.8 and fewer than 16 runs: no verdict either way
    for ra in suite.runs:
        if ra.run.controller == "mrac" and 3 <= ra.run.config["seed"] < 6:
            ra.metrics["summary"].update(moves_reached=20, moves_all_reached=True)
    suite.derived.clear()
    assert claim_evidence(suite)["accuracy"].verdict == "too few seeds"


def test_single_seed_gives_no_intervals():
    from panda_bench_analysis.study_stats import claim_evidence, study_stats

    suite = _suite(-0.5, seeds=[0])
    assert not study_stats(suite).repeated and claim_evidence(suite) == {}
