"""Ranking controllers on held-out runs: how good each one is, where it ranks, and how sure that is.

Plain functions of arrays (as :mod:`.stats`), every choice stated in the result. The input is a table
``costs[c, b]``: controller ``c``'s cost on block ``b``, a block being one held-out run setting
(task × scenario × seed) that every controller ran, so differences between controllers are paired;
``seeds[b]`` is the block's seed. A seed draws the plant (mismatch, noise, pushes) for every task and
scenario, so the seed is the unit the rank intervals resample.

* :func:`scores` — each controller's mean cost with its Student-t interval (:func:`.stats.t_interval`,
  the interval the claims use; BCa undercovers at these n);
* :func:`rank_intervals` — the rank of each mean (1 = lowest cost) and its percentile interval over
  bootstrap resamples of the seeds;
* :func:`pairwise` — every pair: the paired Wilcoxon signed-rank test of the cost differences,
  Holm-adjusted over the family of pairs, and "too few seeds" where the family's smallest attainable
  adjusted p (:func:`.stats.holm_floor`) is not below α;
* :func:`pareto_front` — the controllers no other one beats on every axis at once;
* :func:`term_shares` — what share of a controller's mean cost each term of the objective makes up, and
  whether a single term dominates every controller's cost.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from itertools import combinations

import numpy as np

from . import stats

__all__ = ["RANK_RESAMPLES", "RANK_SEED", "DOMINANT_SHARE", "Score", "RankInterval", "Pair", "scores",
           "rank_intervals", "pairwise", "pareto_front", "term_shares", "dominant_term"]

RANK_RESAMPLES = 2000   # bootstrap resamples of the seeds for the rank intervals
RANK_SEED = 12345       # their RNG seed: the same runs give the same intervals
DOMINANT_SHARE = 0.5    # a term "dominates" a controller's cost when it is more than half of it


@dataclass(frozen=True)
class Score:
    n: int            # blocks with a finite cost
    mean: float
    ci_low: float     # Student-t interval of the mean; NaN for n < 2
    ci_high: float

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class RankInterval:
    rank: int         # rank of the mean cost, 1 = lowest (ties share the lower rank)
    low: float        # percentile interval of the rank over bootstrap resamples of the seeds
    high: float

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Pair:
    a: str
    b: str
    n: int                    # blocks with both costs finite
    mean_difference: float    # mean of cost(a) − cost(b): negative, a costs less
    p_value: float            # two-sided Wilcoxon signed-rank
    p_holm: float             # Holm-adjusted over the family of pairs
    verdict: str              # "a better", "b better", "undecided" or "too few seeds"

    def as_dict(self) -> dict:
        return asdict(self)


def _table(costs) -> np.ndarray:
    x = np.asarray(costs, dtype=float)
    if x.ndim != 2:
        raise ValueError(f"costs must be a (controllers, blocks) table, got shape {x.shape}")
    return x


def scores(costs, confidence: float = 0.95) -> list[Score]:
    """Each row's mean cost over its finite blocks, with the Student-t interval of that mean."""
    out = []
    for row in _table(costs):
        x = row[np.isfinite(row)]
        lo, hi = stats.t_interval(x, confidence)
        out.append(Score(int(x.size), float(np.mean(x)) if x.size else math.nan, lo, hi))
    return out


def _ranks(means: np.ndarray) -> np.ndarray:
    """1 = lowest mean; equal means share the lower rank; NaN means rank last."""
    filled = np.where(np.isfinite(means), means, np.inf)
    return np.array([1 + int(np.sum(filled < v)) for v in filled])


def rank_intervals(costs, seeds, confidence: float = 0.95, resamples: int = RANK_RESAMPLES,
                   seed: int = RANK_SEED) -> list[RankInterval]:
    """The rank of each controller's mean cost and its bootstrap percentile interval: the seeds are drawn
    with replacement (each drawn seed brings all its blocks), the means recomputed and ranked."""
    x = _table(costs)
    seeds = np.asarray(seeds)
    if seeds.shape != (x.shape[1],):
        raise ValueError(f"seeds must give one seed per block ({x.shape[1]}), got shape {seeds.shape}")
    point = _ranks(np.nanmean(np.where(np.isfinite(x), x, np.nan), axis=1) if x.size else np.array([]))
    unique = np.unique(seeds)
    if unique.size < 2:
        return [RankInterval(int(r), math.nan, math.nan) for r in point]
    rng = np.random.default_rng(seed)
    members = [np.flatnonzero(seeds == s) for s in unique]
    drawn = np.empty((resamples, x.shape[0]))
    for i in range(resamples):
        pick = np.concatenate([members[j] for j in rng.integers(0, unique.size, unique.size)])
        sub = x[:, pick]
        with np.errstate(invalid="ignore"):
            means = np.array([np.mean(r[np.isfinite(r)]) if np.isfinite(r).any() else np.nan for r in sub])
        drawn[i] = _ranks(means)
    tail = (1 - confidence) / 2 * 100
    lo, hi = np.percentile(drawn, [tail, 100 - tail], axis=0)
    return [RankInterval(int(r), float(a), float(b)) for r, a, b in zip(point, lo, hi)]


def pairwise(costs, names: list[str], alpha: float = 0.05) -> list[Pair]:
    """Every pair (a, b) of rows: the two-sided paired signed-rank test of cost(a) − cost(b) over the blocks
    both finished, Holm-adjusted over all pairs. A pair is decided ("a better": a's costs are lower) when its
    adjusted p is below ``alpha``; when even an all-one-sign outcome could not get there
    (:func:`.stats.holm_floor` of n pairs in this family ≥ α) it says "too few seeds"."""
    x = _table(costs)
    if len(names) != x.shape[0]:
        raise ValueError(f"{len(names)} names for {x.shape[0]} rows")
    found = []
    for i, j in combinations(range(x.shape[0]), 2):
        ok = np.isfinite(x[i]) & np.isfinite(x[j])
        d = x[i, ok] - x[j, ok]
        found.append((i, j, int(ok.sum()), float(np.mean(d)) if d.size else math.nan, stats.signed_rank(d)))
    adjusted = stats.holm([f[4] for f in found])
    m = len(found)
    out = []
    for (i, j, n, diff, p), ph in zip(found, adjusted):
        if stats.holm_floor(n, m) >= alpha:
            verdict = "too few seeds"
        elif ph < alpha:
            verdict = "a better" if diff < 0 else "b better"
        else:
            verdict = "undecided"
        out.append(Pair(names[i], names[j], n, diff, p, float(ph), verdict))
    return out


def pareto_front(points) -> np.ndarray:
    """Rows of ``points`` (controllers × axes, every axis lower-is-better) that no other row dominates (at
    least as good on every axis and better on one). A row with a NaN axis is not on the front and
    dominates nothing."""
    p = np.asarray(points, dtype=float)
    finite = np.all(np.isfinite(p), axis=1)
    front = finite.copy()
    for i in np.flatnonzero(finite):
        for j in np.flatnonzero(finite):
            if i != j and np.all(p[j] <= p[i]) and np.any(p[j] < p[i]):
                front[i] = False
                break
    return front


def term_shares(terms: dict[str, np.ndarray]) -> dict[str, float]:
    """Each term's share of the mean total: mean(term) / Σ mean(terms), over the runs given (each array one
    value per run: weight × metric, or the penalty it cost). {} when the total is not positive."""
    means = {k: float(np.mean(v)) if np.size(v) else 0.0 for k, v in terms.items()}
    total = sum(means.values())
    if not total > 0:
        return {}
    return {k: v / total for k, v in means.items()}


def dominant_term(shares: dict[str, dict[str, float]], level: float = DOMINANT_SHARE) -> str | None:
    """The term that makes up more than ``level`` of every controller's cost (``shares``: controller → its
    :func:`term_shares`), or None when no single term does."""
    if not shares:
        return None
    common = None
    for s in shares.values():
        over = {k for k, v in s.items() if v > level}
        common = over if common is None else common & over
    return sorted(common)[0] if common else None
