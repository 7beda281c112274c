"""Statistics over repeated runs: how sure each number and each comparison is.

Plain functions of arrays (no bags, no report), every choice stated in the
result so a reader can redo it:

* :func:`describe` — n, mean, median, standard deviation, a bootstrap
  confidence interval of the mean (``scipy.stats.bootstrap``, BCa, a stated
  number of resamples and seed) and beside it the Student-t interval
  (:func:`t_interval`);
* :func:`wilson` — the Wilson score interval of a rate k/n (moves reached,
  pushes recovered), via ``scipy.stats.binomtest``;
* :func:`paired` — two controllers on the same seeds: the paired Wilcoxon
  signed-rank test (``scipy.stats.wilcoxon``, two-sided), the mean paired
  difference and the matched-pairs rank-biserial correlation, each with a
  paired bootstrap interval;
* :func:`holm` — Holm's step-down adjustment of a family of p-values;
* :func:`direction` — what an interval says about "a < b";
* :func:`signed_rank` — the Wilcoxon signed-rank p of one sample of differences (two- or one-sided);
* :func:`wilcoxon_floor`, :func:`holm_floor`, :func:`pairs_needed` — the smallest p a signed-rank test
  (and Holm over a family of m of them) can reach with n pairs, and the n it takes to reach a level;
* :func:`wilson_min_n` — the fewest trials whose Wilson lower bound can reach a level at all.

Which interval decides: BCa undercovers at the n a study uses (simulated in test/test_stats.py for a
nominal 95 %: 86 % at n = 6 and 92 % at n = 20 on normal data, 85 % at n = 6 on lognormal data), the
t-interval keeps its coverage (95 % and 94 % on normal data, where it is exact; 91 % at n = 6 on the
lognormal). The claims (:mod:`.study_stats`) therefore use the t-interval of the mean (of the paired
differences); BCa is reported beside it.

With fewer than two samples there is no interval: the functions return NaN
bounds, and the report says the numbers are single samples.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats

__all__ = ["BootstrapSettings", "Description", "Rate", "Paired", "describe", "wilson", "paired", "holm",
           "direction", "pairs_by_key", "t_interval", "signed_rank", "wilcoxon_floor", "holm_floor", "pairs_needed",
           "wilson_min_n"]


@dataclass(frozen=True)
class BootstrapSettings:
    """How every bootstrap interval is computed (written into the report)."""

    confidence: float = 0.95
    resamples: int = 10_000
    seed: int = 12345
    method: str = "BCa"

    def as_dict(self) -> dict:
        return asdict(self)


DEFAULT = BootstrapSettings()


@dataclass(frozen=True)
class Description:
    n: int
    mean: float
    median: float
    std: float        # sample standard deviation (ddof 1); NaN for n < 2
    ci_low: float     # bootstrap interval of the mean; NaN for n < 2
    ci_high: float
    t_ci_low: float = math.nan   # Student-t interval of the mean (:func:`t_interval`); NaN for n < 2
    t_ci_high: float = math.nan

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Rate:
    k: int
    n: int
    rate: float
    ci_low: float     # Wilson score interval; NaN for n = 0
    ci_high: float

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Paired:
    """a − b on matched samples (the same seeds)."""

    n: int                       # pairs with both values finite
    mean_difference: float       # mean of a − b
    diff_ci_low: float
    diff_ci_high: float
    rank_biserial: float         # (W+ − W−)/(W+ + W−) of the differences: +1 every a > b, −1 every a < b
    rb_ci_low: float
    rb_ci_high: float
    statistic: float             # Wilcoxon signed-rank statistic (scipy's: the smaller rank sum)
    p_value: float               # two-sided; 1.0 when every difference is zero, NaN for n < 1
    p_holm: float = math.nan     # Holm-adjusted within its family (set by the caller with holm())
    diff_t_low: float = math.nan   # Student-t interval of the mean difference (:func:`t_interval` of a − b)
    diff_t_high: float = math.nan

    def as_dict(self) -> dict:
        return asdict(self)


def _finite(values) -> np.ndarray:
    x = np.asarray(values, dtype=float).ravel()
    return x[np.isfinite(x)]


def _bootstrap(data: tuple, statistic, settings: BootstrapSettings, paired: bool = False) -> tuple[float, float]:
    """scipy.stats.bootstrap interval; a sample with no spread has the point as its interval (BCa is undefined)."""
    first = data[0]
    if first.size < 2:
        return math.nan, math.nan
    point = float(statistic(*data, axis=-1))
    spread = any(np.ptp(d) > 0 for d in data) if not paired else np.ptp(data[0] - data[1]) > 0
    if not spread:
        return point, point
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy's degenerate-distribution warning: handled below
        res = stats.bootstrap(data, statistic, paired=paired, vectorized=True, n_resamples=settings.resamples,
                              confidence_level=settings.confidence, method=settings.method,
                              random_state=np.random.default_rng(settings.seed))
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    if not (math.isfinite(lo) and math.isfinite(hi)):  # BCa can fail on tiny, lumpy samples: percentile then
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = stats.bootstrap(data, statistic, paired=paired, vectorized=True, n_resamples=settings.resamples,
                                  confidence_level=settings.confidence, method="percentile",
                                  random_state=np.random.default_rng(settings.seed))
        lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return lo, hi


def describe(values, settings: BootstrapSettings = DEFAULT) -> Description:
    """n, mean, median, std and the bootstrap interval of the mean of the finite values."""
    x = _finite(values)
    if x.size == 0:
        return Description(0, math.nan, math.nan, math.nan, math.nan, math.nan)
    lo, hi = _bootstrap((x,), np.mean, settings)
    std = float(np.std(x, ddof=1)) if x.size > 1 else math.nan
    t_lo, t_hi = t_interval(x, settings.confidence)
    return Description(int(x.size), float(np.mean(x)), float(np.median(x)), std, lo, hi, t_lo, t_hi)


def t_interval(values, confidence: float = 0.95) -> tuple[float, float]:
    """Student-t interval of the mean of the finite values: mean ± t(1 − (1 − confidence)/2, n − 1)·s/√n.

    Exact for normal data at any n ≥ 2 (the bootstrap's BCa interval is not: it undercovers at small n);
    (NaN, NaN) for n < 2, (mean, mean) when every value is the same."""
    x = _finite(values)
    if x.size < 2:
        return math.nan, math.nan
    mean = float(np.mean(x))
    half = float(stats.t.ppf(0.5 + confidence / 2, x.size - 1) * np.std(x, ddof=1) / math.sqrt(x.size))
    return mean - half, mean + half


def wilson(k: int, n: int, confidence: float = 0.95) -> Rate:
    """k successes of n: the rate and its Wilson score interval."""
    if n <= 0:
        return Rate(int(k), 0, math.nan, math.nan, math.nan)
    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return Rate(int(k), int(n), k / n, float(ci.low), float(ci.high))


def _mean_difference(a, b, axis=-1):
    return np.mean(a - b, axis=axis)


def _rank_biserial(a, b, axis=-1):
    """Matched-pairs rank-biserial correlation (R+ − R−)/(R+ + R−), ranks of |a − b| without the zero
    differences (as Wilcoxon's default zero_method); vectorized over leading axes for the bootstrap."""
    d = np.moveaxis(np.asarray(a, dtype=float) - np.asarray(b, dtype=float), axis, -1)
    magnitude = np.where(d == 0, np.nan, np.abs(d))
    ranks = stats.rankdata(magnitude, axis=-1, nan_policy="omit")
    plus = np.nansum(np.where(d > 0, ranks, 0.0), axis=-1)
    minus = np.nansum(np.where(d < 0, ranks, 0.0), axis=-1)
    total = plus + minus
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, (plus - minus) / np.where(total > 0, total, 1.0), 0.0)


def paired(a, b, settings: BootstrapSettings = DEFAULT) -> Paired:
    """Compare matched samples ``a`` and ``b`` (same length; pairs with a non-finite value are dropped)."""
    a = np.asarray(a, dtype=float).ravel()
    b = np.asarray(b, dtype=float).ravel()
    if a.shape != b.shape:
        raise ValueError(f"paired samples need equal lengths, got {a.size} and {b.size}")
    keep = np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    n = int(a.size)
    if n == 0:
        return Paired(0, *([math.nan] * 8))
    d = a - b
    mean_d = float(d.mean())
    d_lo, d_hi = _bootstrap((a, b), _mean_difference, settings, paired=True)
    rb = float(_rank_biserial(a, b))
    rb_lo, rb_hi = _bootstrap((a, b), _rank_biserial, settings, paired=True)
    if np.all(d == 0):
        stat, p = 0.0, 1.0
    else:
        res = stats.wilcoxon(a, b, alternative="two-sided")
        stat, p = float(res.statistic), float(res.pvalue)
    t_lo, t_hi = t_interval(d, settings.confidence)
    return Paired(n, mean_d, d_lo, d_hi, rb, rb_lo, rb_hi, stat, p, diff_t_low=t_lo, diff_t_high=t_hi)


def signed_rank(d, alternative: str = "two-sided") -> float:
    """Wilcoxon signed-rank p of the differences ``d`` against 0 (``scipy.stats.wilcoxon``, zeros dropped);
    ``alternative`` "greater": d is above 0. 1.0 when every difference is 0, NaN without a finite one."""
    x = _finite(d)
    if x.size == 0:
        return math.nan
    if np.all(x == 0):
        return 1.0
    return float(stats.wilcoxon(x, alternative=alternative).pvalue)


def wilcoxon_floor(n: int, alternative: str = "two-sided") -> float:
    """The smallest p the Wilcoxon signed-rank test can give with ``n`` non-zero differences (every difference
    of one sign): 2/2^n two-sided, 1/2^n one-sided, as scipy's exact test (n ≤ 50); beyond 50 pairs scipy
    uses the normal approximation (no continuity correction), and so does this. 1.0 for n < 1.

    With n = 6 seeds the two-sided test cannot go below 0.031, whatever the data."""
    n = int(n)
    if n < 1:
        return 1.0
    sides = 2.0 if alternative == "two-sided" else 1.0
    if n <= 50:
        return min(1.0, sides / 2.0 ** n)
    z = (n * (n + 1) / 4) / math.sqrt(n * (n + 1) * (2 * n + 1) / 24)
    return min(1.0, sides * float(stats.norm.sf(z)))


def holm_floor(n: int, m: int, alternative: str = "two-sided") -> float:
    """The smallest Holm-adjusted p a family of ``m`` signed-rank tests on ``n`` pairs each can reach:
    Holm multiplies the smallest p by m (and the adjusted p-values never fall below it), so
    m × :func:`wilcoxon_floor` (n), capped at 1. Three pairs of controllers on 6 seeds: 3 × 0.031 = 0.094."""
    return min(1.0, max(int(m), 1) * wilcoxon_floor(n, alternative))


def pairs_needed(m: int = 1, alpha: float = 0.05, alternative: str = "two-sided") -> int:
    """The fewest pairs n with :func:`holm_floor` (n, m) ≤ ``alpha``: the seeds a claim tested by ``m``
    signed-rank tests needs before it can be decided at all (two-sided, α = 0.05: 6 for one test, 7 for
    three)."""
    n = 1
    while holm_floor(n, m, alternative) > alpha:
        n += 1
    return n


def wilson_min_n(level: float, confidence: float = 0.95) -> int:
    """The fewest trials n whose Wilson lower bound reaches ``level`` when every trial succeeds.

    At k = n the Wilson lower bound is n/(n + z²), so n ≥ level·z²/(1 − level): at 95 % confidence 73 trials
    for a level of 0.95, 16 for 0.8, 4 for 0.5. Below it no outcome can show the rate is at least ``level``."""
    z = float(stats.norm.ppf(0.5 + confidence / 2))
    n = max(1, math.ceil(level * z * z / (1.0 - level) - 1e-9))
    while wilson(n, n, confidence).ci_low < level:  # guard the rounding
        n += 1
    return n


def holm(p_values) -> np.ndarray:
    """Holm's step-down adjusted p-values (same order as given; NaN stays NaN and is not counted)."""
    p = np.asarray(p_values, dtype=float)
    out = np.full(p.shape, math.nan)
    idx = np.flatnonzero(np.isfinite(p))
    m = idx.size
    if m == 0:
        return out
    order = idx[np.argsort(p[idx], kind="stable")]
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out


def direction(low: float, high: float) -> str:
    """What the interval of a − b says: ``"a < b"``, ``"a > b"``, ``"unclear"`` (contains 0) or ``"no interval"``."""
    if not (math.isfinite(low) and math.isfinite(high)):
        return "no interval"
    if high < 0:
        return "a < b"
    if low > 0:
        return "a > b"
    return "unclear"


def pairs_by_key(a: dict, b: dict) -> tuple[list, np.ndarray, np.ndarray]:
    """Match two {key (e.g. seed): value} samples on their common keys, sorted: (keys, a values, b values)."""
    keys = sorted(set(a) & set(b))
    return keys, np.array([a[k] for k in keys], dtype=float), np.array([b[k] for k in keys], dtype=float)
