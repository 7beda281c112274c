"""The leaderboard's ranking and its report: from the evaluation's scored runs to ``leaderboard.md``.

:func:`rank` turns the per-run records of ``panda_bench_tasks.leaderboard.evaluate`` (one per held-out run:
entrant, shipped or tuned gains, task, scenario, seed, cost and its terms, a few metrics, the admissibility
verdict) into the result (plain data, ``leaderboard.json``); :func:`write_leaderboard` writes it as
markdown with three figures. Every number comes from :mod:`.leaderboard_stats` and :mod:`.stats`.

Which gains an entrant is ranked with: its tuned gains when their mean held-out cost over every evaluation
run is below the shipped gains', else the shipped ones (the table says so). The negative controls are
scored beside the ranking, never ranked.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import leaderboard_stats as ls
from . import stats

__all__ = ["rank", "write_leaderboard", "FIGURES_FOLDER", "PARETO_AXES", "PAPER_PAIRS"]

FIGURES_FOLDER = "leaderboard_figures"
OVERALL = "overall"
COMPLETED = "completed by all"  # the section over the run settings every ranked controller completed
# The Pareto front's axes: (metric, what it stands for, runs it is taken over)
PARETO_AXES = (("rmse_rad", "accuracy: tracking RMSE (rad)", "all"),
               ("hp_rms_Nm", "jitter: high-pass torque RMS (N·m)", "all"),
               ("peak_deviation_max_rad", "push rejection: peak deviation against the twin (rad)", "pushed"))
# The paper's pairwise claims the ranking can test with equal tuning: (claim, a, b, metric, a is claimed lower)
PAPER_PAIRS = (("MRAC completes the moves faster than AIC", "mrac", "aic", "time_to_reach_charged_mean_s"),
               ("MRAC jitters more than AIC", "aic", "mrac", "hp_rms_Nm"),
               ("AIC reacts more smoothly to a push than MRAC", "aic", "mrac", "push_tv_excess_mean_Nm_s"))


def _blocks(records: list[dict]) -> list[tuple]:
    return sorted({(r["task"], r["scenario"], r["seed"]) for r in records})


def _row(records: list[dict], entrant: str, gains: str, blocks: list[tuple], value=lambda r: r["cost"]) -> np.ndarray:
    by = {(r["task"], r["scenario"], r["seed"]): r for r in records if r["entrant"] == entrant and r["gains"] == gains}
    out = []
    for b in blocks:
        r = by.get(b)
        v = value(r) if r is not None else None
        out.append(math.nan if v is None else float(v))
    return np.array(out, dtype=float)


def _num(v) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def _section(records, rows: list[tuple[str, str]], negatives: list[str], blocks: list[tuple]) -> dict:
    table = np.vstack([_row(records, e, g, blocks) for e, g in rows]) if rows else np.empty((0, len(blocks)))
    seeds = np.array([b[2] for b in blocks])
    sc = ls.scores(table)
    ranks = ls.rank_intervals(table, seeds)
    pairs = ls.pairwise(table, [e for e, _ in rows])
    neg = ls.scores(np.vstack([_row(records, e, "negative control", blocks) for e in negatives])) if negatives else []
    inside = set(blocks)

    def failed(e: str, g: str) -> int:
        return sum(r["status"] != "completed" for r in records if r["entrant"] == e and r["gains"] == g
                   and (r["task"], r["scenario"], r["seed"]) in inside)

    return {"blocks": len(blocks), "seeds": sorted({int(s) for s in seeds}),
            "rows": [{"entrant": e, "gains": g, **s.as_dict(), "failed": failed(e, g),
                      **{"rank": r.rank, "rank_low": r.low, "rank_high": r.high}}
                     for (e, g), s, r in zip(rows, sc, ranks)],
            "pairs": [p.as_dict() for p in pairs],
            "too_few_seeds_at": stats.pairs_needed(max(1, len(pairs))),
            "negative_controls": [{"entrant": e, **s.as_dict(), "failed": failed(e, "negative control")}
                                  for e, s in zip(negatives, neg)]}


def _shares(records: list[dict], entrant: str, gains: str) -> dict[str, float]:
    """The objective's terms' shares of the mean cost over the entrant's completed runs (a failed run's cost is
    the failure penalty alone: it is counted in the failed runs, not here)."""
    runs = [r for r in records if r["entrant"] == entrant and r["gains"] == gains and r["status"] == "completed"]
    keys = sorted({k for r in runs for k in r["terms"]})
    return ls.term_shares({k: np.array([r["terms"].get(k, 0.0) for r in runs]) for k in keys})


def _metric_mean(records, entrant, gains, metric, pushed_only: bool) -> float:
    v = [r["metrics"].get(metric) for r in records if r["entrant"] == entrant and r["gains"] == gains
         and r["status"] == "completed" and (not pushed_only or (r["metrics"].get("pushes") or 0) > 0)]
    v = [x for x in v if x is not None]
    return float(np.mean(v)) if v else math.nan


def rank(board: dict, calibration: dict, tuning: dict, records: list[dict]) -> dict:
    """The leaderboard's result from the evaluation's scored runs (see the module docstring)."""
    entrants = [c["label"] for c in board["controllers"]]
    negatives = [c["label"] for c in board["negative_controls"]]
    blocks = _blocks(records)

    # Shipped or tuned: decided once, on the mean over every evaluation run; the paired test beside it.
    choice, tests = [], []
    for e in entrants:
        shipped, tuned = _row(records, e, "shipped", blocks), _row(records, e, "tuned", blocks)
        ok = np.isfinite(shipped) & np.isfinite(tuned)
        d = tuned[ok] - shipped[ok]
        ms, mt = float(np.nanmean(shipped)), float(np.nanmean(tuned))
        tests.append(stats.signed_rank(d))
        choice.append({"entrant": e, "shipped_mean": ms, "tuned_mean": mt, "n": int(ok.sum()),
                       "mean_difference": float(np.mean(d)) if d.size else math.nan,
                       "ranked_with": "tuned" if mt < ms else "shipped"})
    for c, p, ph in zip(choice, tests, stats.holm(tests)):
        c.update(p_value=p, p_holm=float(ph))
    rows = [(c["entrant"], c["ranked_with"]) for c in choice]

    sections = {OVERALL: _section(records, rows, negatives, blocks)}
    # The same comparison on the run settings every ranked controller completed: how well each does where all
    # of them work, apart from who failed where (the failure penalty dominates a mean it enters).
    done = {(r["task"], r["scenario"], r["seed"]) for r in records}
    for e, g in rows:
        done &= {(r["task"], r["scenario"], r["seed"]) for r in records
                 if r["entrant"] == e and r["gains"] == g and r["status"] == "completed"}
    sections[COMPLETED] = _section(records, rows, negatives, [b for b in blocks if b in done])
    for scen in board["evaluation"]["scenarios"]:
        sections[scen] = _section(records, rows, negatives, [b for b in blocks if b[1] == scen])
    per_task = {}
    for task in board["evaluation"]["tasks"]:
        tb = [b for b in blocks if b[0] == task]
        per_task[task] = {e: s.as_dict() for (e, _), s in
                          zip(rows, ls.scores(np.vstack([_row(records, e, g, tb) for e, g in rows])))}

    points = np.array([[_metric_mean(records, e, g, m, which == "pushed") for m, _, which in PARETO_AXES]
                       for e, g in rows])
    front = ls.pareto_front(points)
    pareto = [{"entrant": e, "gains": g, **{m: _num(v) for (m, _, _), v in zip(PARETO_AXES, pt)},
               "on_front": bool(f)} for (e, g), pt, f in zip(rows, points, front)]

    admissible = []
    for e, g in rows + [(n, "negative control") for n in negatives]:
        judged = [r["admissible"] for r in records if r["entrant"] == e and r["gains"] == g
                  and r["admissible"] is not None]
        admissible.append({"entrant": e, "gains": g, **stats.wilson(sum(judged), len(judged)).as_dict()})

    shares = {f"{e}|{g}": _shares(records, e, g) for e in entrants for g in ("shipped", "tuned")}
    ranked_shares = {e: shares[f"{e}|{g}"] for e, g in rows}

    paper = []
    labels = dict(rows)
    found = [pp for pp in PAPER_PAIRS if pp[1] in labels and pp[2] in labels]
    ps = []
    for claim, a, b, metric in found:
        xa = _row(records, a, labels[a], blocks, lambda r, m=metric: r["metrics"].get(m))
        xb = _row(records, b, labels[b], blocks, lambda r, m=metric: r["metrics"].get(m))
        ok = np.isfinite(xa) & np.isfinite(xb)
        d = xa[ok] - xb[ok]
        ps.append(stats.signed_rank(d))
        paper.append({"claim": claim, "a": a, "b": b, "metric": metric, "n": int(ok.sum()),
                      "mean_a": _num(float(np.mean(xa[ok])) if ok.any() else math.nan),
                      "mean_b": _num(float(np.mean(xb[ok])) if ok.any() else math.nan)})
    for row, p, ph in zip(paper, ps, stats.holm(ps)):
        floor = stats.holm_floor(row["n"], len(paper))
        if floor >= 0.05:
            verdict = "too few seeds"
        elif ph < 0.05:
            verdict = "confirmed" if row["mean_a"] < row["mean_b"] else "overturned"
        else:
            verdict = "undecided"
        row.update(p_value=p, p_holm=float(ph), verdict=verdict)

    failed = [{"run": r["run"], "reason": r["reason"]} for r in records if r["status"] != "completed"]
    ranked = set(rows)
    failed_where: dict[tuple[str, str], int] = {}
    for r in records:
        if r["status"] != "completed" and (r["entrant"], r["gains"]) in ranked:
            failed_where[(r["task"], r["scenario"])] = failed_where.get((r["task"], r["scenario"]), 0) + 1
    return {"board": board, "calibration": calibration, "tuning": tuning, "gains": choice, "sections": sections,
            "per_task": per_task, "pareto": pareto, "pareto_axes": [list(a) for a in PARETO_AXES],
            "admissible": admissible, "shares": shares, "dominant_term": ls.dominant_term(ranked_shares),
            "paper": paper, "runs": len(records), "failed_runs": failed,
            "failed_where": [{"task": t, "scenario": sc, "runs": n} for (t, sc), n in sorted(failed_where.items())]}


# ---------------------------------------------------------------------------------- markdown
def _f(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v:.{digits}g}"


def _p(v) -> str:
    return "—" if v is None or not math.isfinite(v) else (f"{v:.2g}" if v >= 0.001 else f"{v:.1e}")


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return (["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            + ["| " + " | ".join(r) + " |" for r in rows] + [""])


def _score(s: dict) -> str:
    return f"{_f(s['mean'])} {_interval(s['ci_low'], s['ci_high'])}"


def _ranked_with(g: dict) -> str:
    if g["ranked_with"] == "tuned":
        return "tuned"
    if g["tuned_mean"] == g["shipped_mean"]:
        return "shipped (the tuning kept the shipped gains)"
    return "shipped (tuned did worse on held-out runs)"


def _ranked_rows(sec: dict) -> list[dict]:
    return sorted(sec["rows"], key=lambda r: (r["rank"], r["entrant"]))


def _interval(lo, hi, digits: int = 3) -> str:
    return "—" if lo is None or not math.isfinite(lo) else f"[{_f(lo, digits)}, {_f(hi, digits)}]"


def _ranks_figure(result: dict, path: Path) -> None:
    import matplotlib  # lazy: matplotlib loads only when figures are drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: as above

    sec = result["sections"][OVERALL]
    rows = _ranked_rows(sec)[::-1]
    neg = sec["negative_controls"]
    fig, ax = plt.subplots(figsize=(7, 0.45 * (len(rows) + len(neg)) + 1.2))
    y = np.arange(len(rows))
    means = np.array([r["mean"] for r in rows])
    lo = np.array([r["ci_low"] if r["ci_low"] is not None else np.nan for r in rows], dtype=float)
    hi = np.array([r["ci_high"] if r["ci_high"] is not None else np.nan for r in rows], dtype=float)
    ax.errorbar(means, y, xerr=[np.nan_to_num(means - lo), np.nan_to_num(hi - means)], fmt="o", color="C0",
                capsize=3)
    labels = [f"{r['entrant']} ({r['gains']})" for r in rows]
    for i, n in enumerate(neg):
        ax.plot([n["mean"]], [len(rows) + i], "x", color="0.5")
        labels.append(f"{n['entrant']} (negative control, not ranked)")
    ax.set_yticks(np.arange(len(labels)), labels, fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("held-out cost: mean, 95 % t-interval (log; lower is better)")
    ax.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _pareto_figure(result: dict, path: Path) -> None:
    import matplotlib  # lazy: matplotlib loads only when figures are drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: as above

    (mx, lx, _), (my, lyl, _), (mz, lz, _) = PARETO_AXES
    pts = [p for p in result["pareto"] if p[mx] is not None and p[my] is not None]
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    push = np.array([p[mz] if p[mz] is not None else np.nan for p in pts], dtype=float)
    size = 40 + 260 * (push / np.nanmax(push) if np.isfinite(push).any() else np.zeros_like(push))
    for i, (p, s) in enumerate(zip(pts, np.nan_to_num(size, nan=40))):
        ax.scatter([p[mx]], [p[my]], s=s, color="C3" if p["on_front"] else "C0", alpha=0.7)
        # staggered labels: controllers close together stay readable
        ax.annotate(p["entrant"], (p[mx], p[my]), fontsize=7, xytext=(6, 9 * i - 4 * len(pts)),
                    textcoords="offset points",
                    arrowprops={"arrowstyle": "-", "lw": 0.4, "color": "0.5"})
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(lx)
    ax.set_ylabel(lyl)
    ax.set_title(f"red: on the Pareto front; marker area: {lz}", fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _shares_figure(result: dict, path: Path) -> None:
    import matplotlib  # lazy: matplotlib loads only when figures are drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: as above

    shares = result["shares"]
    names = [k for k in shares if shares[k]]
    terms = sorted({t for k in names for t in shares[k]})
    fig, ax = plt.subplots(figsize=(7, 0.35 * len(names) + 1.5))
    left = np.zeros(len(names))
    for i, t in enumerate(terms):
        v = np.array([shares[k].get(t, 0.0) for k in names])
        ax.barh(np.arange(len(names)), v, left=left, label=t, color=f"C{i % 10}")
        left += v
    ax.set_yticks(np.arange(len(names)), [k.replace("|", " — ") for k in names], fontsize=7)
    ax.set_xlabel("share of the mean cost of the completed held-out runs")
    ax.set_xlim(0, 1)
    ax.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_leaderboard(result: dict, folder: Path, *, invocations: list[dict] | None = None,
                      provenance: dict | None = None) -> Path:
    """``folder/leaderboard.md`` and its figures (``folder/leaderboard_figures/*.svg``); returns the md path."""
    folder = Path(folder)
    figs = folder / FIGURES_FOLDER
    figs.mkdir(parents=True, exist_ok=True)
    _ranks_figure(result, figs / "ranks.svg")
    _pareto_figure(result, figs / "pareto.svg")
    _shares_figure(result, figs / "shares.svg")
    (folder / "leaderboard.md").write_text("\n".join(_markdown(result, invocations or [], provenance or {})))
    return folder / "leaderboard.md"


def _made_by(invocations: list[dict], provenance: dict) -> list[str]:
    """How the result was made: the command, and each invocation's commit, machine, stages, wall time."""
    if not provenance:
        return []
    total = sum(i.get("wall_time_s", 0.0) for i in invocations)
    runs = sum(i.get("runs", 0) for i in invocations)
    lines = [f"Made by `{provenance.get('command', 'panda-bench leaderboard')}`: {runs} runs in "
             f"{total / 60:.1f} min of wall time over {len(invocations)} invocation(s)"
             + (":" if len(invocations) > 1 else f", at commit `{provenance.get('commit', '?')}` on "
                f"{provenance.get('cpu', '?')} ({provenance.get('cores', '?')} cores, "
                f"{provenance.get('python', '?')}).")]
    if len(invocations) > 1:
        lines += ["", *(f"- {i.get('started', '?')}: commit `{i.get('commit', '?')}` on {i.get('cpu', '?')} "
                        f"({i.get('cores', '?')} cores), finished the {i.get('stage') or 'no'} stage, "
                        f"{i.get('runs', 0)} runs, {i.get('wall_time_s', 0.0) / 60:.1f} min" for i in invocations)]
    return lines + [""]


def _markdown(result: dict, invocations: list[dict], provenance: dict) -> list[str]:
    b = result["board"]
    ev, tr, bud = b["evaluation"], b["training"], b["budget"]
    sec = result["sections"][OVERALL]
    adm = {(a["entrant"], a["gains"]): a for a in result["admissible"]}
    front = {p["entrant"] for p in result["pareto"] if p["on_front"]}
    lines = [f"# Leaderboard: {b['name']}", "", b["description"], ""]
    lines += _made_by(invocations, provenance)
    lines += [f"Every controller was tuned with the same budget against the same objective, then its shipped and "
              f"its tuned gains ran on **held-out runs**: seeds {ev['seeds']} (the tuner saw {tr['seeds']}), tasks "
              f"{', '.join(ev['tasks'])} ({', '.join(b['held_out_tasks'])} never tuned on), scenarios "
              f"{', '.join(ev['scenarios'])} (tuned on {', '.join(tr['scenarios'])}); pushed runs' push metrics "
              "are measured against their undisturbed same-seed twins. The score is the tuning objective's cost "
              "on those runs (lower is better).", ""]
    lines += _summary(result)
    seeds = len(sec["seeds"])
    lines += ["## Ranking (all held-out runs)", "",
              f"{sec['blocks']} run settings (task × scenario × seed) per controller; score = mean cost with its "
              "95 % Student-t interval; rank interval = 2.5–97.5 % percentiles of the rank over "
              f"{ls.RANK_RESAMPLES} bootstrap resamples of the seeds (with {seeds} seeds only "
              f"{math.comb(2 * seeds - 1, seeds)} distinct resamples exist: read a narrow rank interval with the "
              "pairwise tests below); admissible = share of runs a real Panda "
              "would accept (its limits, Wilson 95 % interval); failed runs = diverged or stopped, each scored "
              f"with the failure penalty ({_f(b['penalty'].get('failed'))}); Pareto = on the front over accuracy × "
              "jitter × push rejection.", ""]
    rows = []
    for r in _ranked_rows(sec):
        a = adm[(r["entrant"], r["gains"])]
        rows.append([str(r["rank"]), f"**{r['entrant']}**", r["gains"], f"{_f(r['mean'])} "
                     f"{_interval(r['ci_low'], r['ci_high'])}", _interval(r["rank_low"], r["rank_high"], 2),
                     f"{r['failed']}/{sec['blocks']}", f"{_f(a['rate'], 2)} {_interval(a['ci_low'], a['ci_high'], 2)}",
                     "yes" if r["entrant"] in front else ""])
    for n in sec["negative_controls"]:
        a = adm[(n["entrant"], "negative control")]
        rows.append(["—", n["entrant"], "negative control (not ranked)",
                     f"{_f(n['mean'])} {_interval(n['ci_low'], n['ci_high'])}", "—", f"{n['failed']}/{sec['blocks']}",
                     f"{_f(a['rate'], 2)} {_interval(a['ci_low'], a['ci_high'], 2)}", ""])
    lines += _table(["rank", "controller", "gains ranked", "score [95 % CI]", "rank interval", "failed runs",
                     "admissible [95 % CI]", "Pareto"], rows)
    lines += ["![scores](leaderboard_figures/ranks.svg)", ""]
    lines += _pairs_text(sec, "all held-out runs")

    done = result["sections"][COMPLETED]
    lines += ["## Where every controller completed", "",
              f"The same ranking over the {done['blocks']} of {sec['blocks']} run settings that every ranked "
              "controller completed (no failure penalty in any mean): how well each does where all of them work.",
              ""]
    lines += _table(["rank", "controller", "gains", "score [95 % CI]", "rank interval"],
                    [[str(r["rank"]), r["entrant"], r["gains"], _score(r), _interval(r["rank_low"], r["rank_high"], 2)]
                     for r in _ranked_rows(done)])
    lines += _pairs_text(done, "where every controller completed", brief=True)
    lines += ["## Per scenario", ""]
    for scen in ev["scenarios"]:
        s = result["sections"][scen]
        lines += [f"### {scen}", ""]
        lines += _table(["rank", "controller", "gains", "score [95 % CI]", "rank interval"],
                        [[str(r["rank"]), r["entrant"], r["gains"], _score(r),
                          _interval(r["rank_low"], r["rank_high"], 2)] for r in _ranked_rows(s)]
                        + [["—", n["entrant"], "negative control", _score(n), "—"]
                           for n in s["negative_controls"]])
        lines += _pairs_text(s, scen, brief=True)

    lines += ["## Per task", "", "Mean held-out cost per task (95 % t-interval); a task marked *held out* was never "
              "a tuning task.", ""]
    tasks = ev["tasks"]
    lines += _table(["controller"] + [t + (" (*held out*)" if t in b["held_out_tasks"] else "") for t in tasks],
                    [[e] + [_score(result["per_task"][t][e]) for t in tasks] for e in result["per_task"][tasks[0]]])

    lines += ["## Shipped or tuned gains", "",
              "Each controller is ranked with its tuned gains only when their mean held-out cost is below its shipped "
              "gains'; a tuned set that does worse on held-out runs keeps the shipped gains in the ranking. The "
              "paired signed-rank test of tuned − shipped over the same runs stands beside it (Holm over the "
              "controllers).", ""]
    lines += _table(["controller", "shipped", "tuned", "n", "tuned − shipped", "p (Holm)", "ranked with"],
                    [[g["entrant"], _f(g["shipped_mean"]), _f(g["tuned_mean"]), str(g["n"]), _f(g["mean_difference"]),
                      _p(g["p_holm"]), _ranked_with(g)]
                     for g in result["gains"]])

    lines += ["## The budget", "",
              f"Every controller: **{bud['trials']} trials**, each trial the same {bud['runs_per_trial']} training "
              f"runs (tasks {', '.join(tr['tasks'])} × scenarios {', '.join(tr['scenarios'])} × seeds {tr['seeds']}), "
              f"no pruning: {bud['trials'] * bud['runs_per_trial']} model evaluations each; sampler {bud['sampler']}, "
              f"seed {bud['seed']}. Rule for search dimensions: the same trials for every controller, at least "
              f"{bud['min_trials_per_dimension']:g} per dimension of the largest search space (checked when the "
              "file is read).", ""]
    tun = result["tuning"]
    lines += _table(["controller", "search dimensions", "trials per dimension", "start cost (training)",
                     "best cost (training)", "best trial", "trial wall time (s)"],
                    [[c["label"], str(c["dimensions"]), _f(bud["trials"] / c["dimensions"]),
                      _f(tun[c["label"]]["start_cost"]), _f(tun[c["label"]]["best_cost"]),
                      str(tun[c["label"]]["best_trial"]), f"{tun[c['label']]['trial_wall_time_s']:.0f}"]
                     for c in b["controllers"]])

    cal = result["calibration"]
    lines += ["## The objective and its balance", "",
              "A run's cost = Σ weight × metric + penalties (a failed run costs the failure penalty alone; an "
              "undefined metric costs its penalty; a push metric counts only on runs with pushes). Each weight is "
              "the relative weight divided by the term's scale: the median over the controllers of the term's mean "
              "on the training runs at the shipped gains, so no term dominates by its units.", ""]
    lines += _table(["term", "relative weight", "scale", "weight"],
                    [[m, _f(w), _f(cal["scale"][m]), _f(w / cal["scale"][m])] for m, w in b["weights"].items()])
    lines += [f"Penalties: {', '.join(f'{k} {v:g}' for k, v in b['penalty'].items())}.", ""]
    terms = sorted({t for s in result["shares"].values() for t in s})
    lines += ["Share of each term in the mean cost of the completed held-out runs (per controller and gains; a "
              "failed run costs the failure penalty alone and is counted in the failed runs instead):", ""]
    lines += _table(["controller — gains"] + terms,
                    [[k.replace("|", " — ")] + [_f(s.get(t, 0.0), 2) for t in terms]
                     for k, s in result["shares"].items() if s])
    dom = result["dominant_term"]
    lines += [("No single term makes up more than half of every ranked controller's cost."
               if dom is None else f"**{dom} makes up more than half of every ranked controller's cost**: the "
                                   "objective is dominated by it."), "",
              "![shares](leaderboard_figures/shares.svg)", ""]

    lines += ["## Pareto front", "",
              "Per controller (its ranked gains), the mean over its held-out runs of: " + "; ".join(
                  f"{label} ({'runs with pushes' if which == 'pushed' else 'all runs'})"
                  for _, label, which in PARETO_AXES) + ". On the front: no other controller is at least as good on "
              "all three and better on one.", ""]
    lines += _table(["controller", "gains"] + [m for m, _, _ in PARETO_AXES] + ["on the front"],
                    [[p["entrant"], p["gains"]] + [_f(p[m]) for m, _, _ in PARETO_AXES] + ["yes" if p["on_front"]
                                                                                        else ""]
                     for p in result["pareto"]])
    lines += ["![pareto](leaderboard_figures/pareto.svg)", ""]

    if result["paper"]:
        lines += ["## The paper's claims under equal tuning", "",
                  "Zhang & Liu (2021) compared hand-tuned gains; here each controller has its ranked gains. Paired "
                  "signed-rank over the held-out run settings, Holm over these claims.", ""]
        lines += _table(["claim", "metric", "n", "first", "second", "p (Holm)", "verdict"],
                        [[p["claim"], p["metric"], str(p["n"]), f"{p['a']} {_f(p['mean_a'])}",
                          f"{p['b']} {_f(p['mean_b'])}", _p(p["p_holm"]), p["verdict"]] for p in result["paper"]])
    if result["failed_runs"]:
        lines += [f"## Failed runs ({len(result['failed_runs'])})", "",
                  "Scored with the failure penalty; the reason each one gave:", ""]
        lines += [f"- {f['run']}: {f['reason']}" for f in result["failed_runs"][:40]]
        if len(result["failed_runs"]) > 40:
            lines.append(f"- … and {len(result['failed_runs']) - 40} more (leaderboard.json)")
        lines.append("")
    return lines


def _summary(result: dict) -> list[str]:
    """What the ranking says, in a few lines, each with its numbers."""
    sec, done = result["sections"][OVERALL], result["sections"][COMPLETED]
    first = _ranked_rows(sec)[0]
    tuned = [g["entrant"] for g in result["gains"] if g["ranked_with"] == "tuned"]
    decided = sum(p["verdict"] in ("a better", "b better") for p in sec["pairs"])
    lines = ["## In short", "",
             f"- **First on all held-out runs: {first['entrant']}** ({first['gains']} gains), score "
             f"{_score(first)}, {first['failed']} of {sec['blocks']} runs failed."]
    failing = [r for r in _ranked_rows(sec) if r["failed"]]
    if failing:
        where: dict[str, int] = {}
        for f in result["failed_where"]:
            where[f"{f['task']} on {f['scenario']}"] = where.get(f"{f['task']} on {f['scenario']}", 0) + f["runs"]
        lines.append("- Failed runs weigh most in that ranking (each costs the failure penalty): "
                     + ", ".join(f"{r['entrant']} {r['failed']}" for r in failing) + f" of {sec['blocks']}; "
                     "where: " + ", ".join(f"{k} ({v})" for k, v in sorted(where.items(), key=lambda kv: -kv[1])[:4])
                     + ".")
    if done["rows"] and done["blocks"]:
        order = _ranked_rows(done)
        lines.append(f"- **Where every controller completed** ({done['blocks']} of {sec['blocks']} run settings): "
                     f"first **{order[0]['entrant']}**, score {_score(order[0])}; last {order[-1]['entrant']}.")
    lines.append(f"- Tuned gains beat the shipped ones on the held-out runs for {len(tuned)} of "
                 f"{len(result['gains'])} controllers" + (f" ({', '.join(tuned)})" if tuned else "")
                 + "; the others are ranked with their shipped gains.")
    lines.append(f"- {decided} of {len(sec['pairs'])} pairs are decided on all held-out runs (Holm, α = 0.05).")
    if result["paper"]:
        lines.append("- The paper's claims under equal tuning: " + "; ".join(
            f"{p['claim']}: **{p['verdict']}**" for p in result["paper"]) + ".")
    return lines + [""]


def _pairs_text(sec: dict, where: str, brief: bool = False) -> list[str]:
    pairs = sec["pairs"]
    if not pairs:
        return []
    decided = [p for p in pairs if p["verdict"] in ("a better", "b better")]
    few = sum(p["verdict"] == "too few seeds" for p in pairs)
    lines = [f"Pairwise ({where}): paired Wilcoxon signed-rank of the cost difference over the {sec['blocks']} run "
             f"settings, Holm over the {len(pairs)} pairs: {len(decided)} decided at α = 0.05"
             + (f", {few} with too few seeds (the family needs ≥ {sec['too_few_seeds_at']} pairs)" if few else "")
             + "."]
    if decided:
        lines[-1] += " Better (lower cost): " + "; ".join(
            (f"{p['a']} < {p['b']}" if p["verdict"] == "a better" else f"{p['b']} < {p['a']}")
            + f" (p {_p(p['p_holm'])})" for p in decided) + "."
    lines.append("")
    if not brief:
        lines += _table(["a", "b", "n", "mean cost a − b", "p", "p (Holm)", "verdict"],
                        [[p["a"], p["b"], str(p["n"]), _f(p["mean_difference"]), _p(p["p_value"]), _p(p["p_holm"]),
                          p["verdict"]] for p in pairs])
    return lines
