"""The tuning report of a ``panda-bench tune --out DIR`` folder: one section per tuned controller.

Reads every ``DIR/<controller>.tuning.json`` the tuner wrote and writes
``DIR/tuning_report.md`` with, per controller, the objective and budget, the
cost of the start and the tuned gains on the training and the held-out seeds
side by side, the Optuna history (cost per trial, best so far, pruned trials)
and the parameter importances (PED-ANOVA), as matplotlib PNGs in ``DIR/figures``.
When the folder holds several controllers (the fair comparison: the same
objective and budget for each), a first table compares them all.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

__all__ = ["write_tuning_report", "history_figure", "importance_figure", "load_tuning_results"]


def load_tuning_results(folder: Path) -> list[dict]:
    out = []
    for p in sorted(Path(folder).glob("*.tuning.json")):
        try:
            out.append(json.loads(p.read_text()))
        except (OSError, ValueError):
            continue
    return out


def _fmt(v, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v:.{digits}g}"


def history_figure(result: dict, path: Path, dpi: float = 100) -> Path:
    """Cost of every finished trial against its number, the best so far, pruned trials hollow."""
    import matplotlib  # lazy: matplotlib loads only when figures are drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib loads only when figures are drawn

    hist = [h for h in result["history"] if h["value"] is not None and h["state"] in ("COMPLETE", "PRUNED")]
    fig, ax = plt.subplots(figsize=(7, 3.6), dpi=dpi)
    done = [h for h in hist if h["state"] == "COMPLETE"]
    pruned = [h for h in hist if h["state"] == "PRUNED"]
    ax.plot([h["number"] for h in done], [h["value"] for h in done], "o", ms=4, color="tab:blue",
            label="trial cost (training runs)")
    if pruned:
        ax.plot([h["number"] for h in pruned], [h["value"] for h in pruned], "o", ms=4, mfc="none",
                color="tab:gray", label="pruned (running mean when stopped)")
    best, xs, ys = math.inf, [], []
    for h in sorted(done, key=lambda h: h["number"]):
        best = min(best, h["value"])
        xs.append(h["number"])
        ys.append(best)
    ax.step(xs, ys, where="post", color="tab:red", label="best so far")
    start = [h for h in done if h.get("start")]
    if start:
        ax.plot([start[0]["number"]], [start[0]["value"]], "s", color="black", ms=6, label="start gains")
    values = [h["value"] for h in hist if h["value"] > 0]
    if values and max(values) / min(values) > 50:
        ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel("cost")
    ax.set_title(f"{result['controller']}: Optuna history ({result['sampler']})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def importance_figure(result: dict, path: Path, dpi: float = 100) -> Path | None:
    """Horizontal bars of the fANOVA importances; None when there are none yet."""
    imp = result.get("importances") or {}
    if not imp:
        return None
    import matplotlib  # lazy: matplotlib loads only when figures are drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib loads only when figures are drawn

    items = sorted(imp.items(), key=lambda kv: kv[1])
    fig, ax = plt.subplots(figsize=(7, 0.4 * len(items) + 1.2), dpi=dpi)
    ax.barh([k for k, _ in items], [v for _, v in items], color="tab:blue")
    ax.set_xlabel("importance (PED-ANOVA, normalised)")
    ax.set_title(f"{result['controller']}: parameter importance")
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def write_tuning_report(folder: Path) -> Path:
    folder = Path(folder)
    results = load_tuning_results(folder)
    lines = ["# Tuning report", ""]
    if not results:
        lines.append("No `*.tuning.json` in this folder.")
    else:
        lines += ["Cost = the objective's weighted sum of per-run metrics (lower is better), mean over the runs of "
                  "each seed set. Start = the gain file the tuner started from (the shipped gains unless --start). "
                  "Held-out seeds are seeds no trial ran.", ""]
        rows = []
        for r in results:
            c = r["validation"]["costs"]
            t = r["trials"]
            rows.append([r["controller"], Path(r["objective"]["source"]).stem, str(r["budget"]),
                         f"{t['complete']} / {t['pruned']}", _fmt(c["start_training"]), _fmt(c["tuned_training"]),
                         _fmt(c["start_held_out"]), _fmt(c["tuned_held_out"]),
                         f"{r['trial_wall_time_s_total']:.0f}"])
        lines += _table(["controller", "objective", "budget (trials)", "complete / pruned", "start: training",
                         "tuned: training", "start: held-out", "tuned: held-out", "trial wall time (s)"], rows)
        lines.append("")
    for r in results:
        ctrl = r["controller"]
        c = r["validation"]["costs"]
        lines += [f"## {ctrl}", "",
                  f"- objective: `{r['objective']['source']}` — {r['cost_definition']}",
                  f"- tasks {', '.join(r['objective']['tasks'])}; scenarios {', '.join(r['objective']['scenarios'])}; "
                  f"training seeds {r['objective']['training_seeds']}; "
                  f"held-out seeds {r['objective']['held_out_seeds']}",
                  f"- budget {r['budget']} trials: {r['trials']['complete']} complete, {r['trials']['pruned']} pruned, "
                  f"{r['trials']['fail']} failed (retried); sampler {r['sampler']}, seed {r['seed']}; study "
                  f"`{r['study_name']}` in `{r['storage']}`",
                  f"- start gains `{r['start_file']}`; tuned gains `{r['gains_file']}` (best trial {r['best_trial']})",
                  ""]
        lines += _table(["gains", "training seeds", "held-out seeds"],
                        [["start", _fmt(c["start_training"]), _fmt(c["start_held_out"])],
                         ["tuned", _fmt(c["tuned_training"]), _fmt(c["tuned_held_out"])]])
        lines.append("")
        lines += _table(["dimension", "range", "best"],
                        [[d["name"], (", ".join(map(str, d["choices"])) if d["choices"] else
                                      f"[{d['low']:g}, {d['high']:g}]{' log' if d['log'] else ''}"
                                      f"{' × start' if d['scale'] else ''}"),
                          str(_fmt(r["best_params"].get(d["name"])) if not d["choices"]
                              else r["best_params"].get(d["name"]))] for d in r["space"]])
        lines.append("")
        fig_dir = folder / "figures"
        h = history_figure(r, fig_dir / f"{ctrl}_history.png")
        lines += [f"![{ctrl} history]({h.relative_to(folder).as_posix()})", ""]
        i = importance_figure(r, fig_dir / f"{ctrl}_importance.png")
        lines += ([f"![{ctrl} importance]({i.relative_to(folder).as_posix()})", ""] if i else
                  ["Parameter importance: not enough completed trials yet.", ""])
    out = folder / "tuning_report.md"
    out.write_text("\n".join(lines) + "\n")
    return out
