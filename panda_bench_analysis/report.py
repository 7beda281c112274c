"""Tables, figures and the report of a results folder: ``panda-bench analyze RESULTS_DIR [--out DIR]``.

Writes into the output directory (default ``RESULTS_DIR/report``):

* ``report.md`` (figures linked from ``figures/``) and ``report.html`` (one
  self-contained file, figures embedded) with the same content: runs,
  skipped bags and failed runs, a summary per controller across tasks, the
  comparison across controllers, the paper's Table 1/2 filled from our bags,
  figures (joint positions against the reference, efforts, push responses,
  comparison charts), our results beside the paper's findings point by point,
  and the metric definitions with every parameter value;
* ``metrics.json`` (everything), ``statistics.json`` (intervals and paired
  tests over seeds), ``metrics_long.csv`` (every number, one per row: run,
  scope, index, joint, metric, value, unit), ``runs.csv``, ``controllers.csv``
  and ``paper_tables.csv``.
"""
from __future__ import annotations

import argparse
import base64
import html
import json
import sys
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from panda_bench_sim.config import ConfigError

from .analysis import DEFINITIONS, SuiteAnalysis, analyze_results, load_parameters
from .bag import BagError, load_results
from .figures import write_figures
from .study_stats import comparison_tables, description_tables, figure_runs, study_stats
from .tables import (PAPER_TABLE, Table, _jsonable, _label, comparison_table, controller_tables, fmt, gain_sets_table,
                     jitter_table,
                     paper_comparison, paper_tables, push_table, runs_table, segment_table, write_machine_readable)

__all__ = ["analyze", "main", "build_report", "PAPER_TABLE", "write_figures", "paper_comparison"]


# ---------------------------------------------------------------------------------- document model
@dataclass
class Figure:
    path: Path
    caption: str


class Doc:
    """A tiny block document rendered to both Markdown and self-contained HTML, so they never diverge."""

    def __init__(self):
        self.blocks: list[tuple] = []

    def h(self, level: int, text: str):
        self.blocks.append(("h", level, text))

    def p(self, text: str):
        self.blocks.append(("p", text))

    def ul(self, items: list[str]):
        if items:
            self.blocks.append(("ul", items))

    def table(self, t: Table):
        self.blocks.append(("table", t))

    def fig(self, f: Figure):
        self.blocks.append(("fig", f))

    def to_markdown(self, base: Path) -> str:
        out = []
        for b in self.blocks:
            kind = b[0]
            if kind == "h":
                out.append("#" * b[1] + " " + b[2])
            elif kind == "p":
                out.append(b[1])
            elif kind == "ul":
                out.append("\n".join(f"- {i}" for i in b[1]))
            elif kind == "table":
                t: Table = b[1]
                lines = []
                if t.caption:
                    lines.append(f"*{t.caption}*\n")
                esc = [[c.replace("|", "\\|").replace("\n", " ") for c in r] for r in [t.headers] + t.rows]
                lines.append("| " + " | ".join(esc[0]) + " |")
                lines.append("|" + "|".join("---" for _ in t.headers) + "|")
                lines += ["| " + " | ".join(r) + " |" for r in esc[1:]]
                out.append("\n".join(lines))
            elif kind == "fig":
                f: Figure = b[1]
                out.append(f"![{f.caption}]({f.path.relative_to(base).as_posix()})\n\n*{f.caption}*")
        return "\n\n".join(out) + "\n"

    def to_html(self, title: str) -> str:
        e = html.escape
        out = [f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{e(title)}</title>",
               "<style>body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;line-height:1.4}"
               "table{border-collapse:collapse;margin:0.5em 0 1.5em;font-size:0.85em}"
               "th,td{border:1px solid #bbb;padding:3px 6px;text-align:left;vertical-align:top}"
               "th{background:#eee}caption{caption-side:top;text-align:left;font-style:italic;padding:3px 0}"
               "figure{margin:1em 0}img{max-width:100%}figcaption{font-style:italic;font-size:0.9em}"
               "</style></head><body>"]
        for b in self.blocks:
            kind = b[0]
            if kind == "h":
                lvl = min(b[1], 6)
                anchor = "".join(c if c.isalnum() else "-" for c in b[2].lower()).strip("-")
                out.append(f"<h{lvl} id=\"{e(anchor)}\">{e(b[2])}</h{lvl}>")
            elif kind == "p":
                out.append(f"<p>{e(b[1])}</p>")
            elif kind == "ul":
                out.append("<ul>" + "".join(f"<li>{e(i)}</li>" for i in b[1]) + "</ul>")
            elif kind == "table":
                t = b[1]
                cap = f"<caption>{e(t.caption)}</caption>" if t.caption else ""
                head = "".join(f"<th>{e(h)}</th>" for h in t.headers)
                body = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in t.rows)
                out.append(f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
            elif kind == "fig":
                f = b[1]
                data = base64.b64encode(f.path.read_bytes()).decode()
                out.append(f"<figure><img alt=\"{e(f.caption)}\" src=\"data:image/png;base64,{data}\">"
                           f"<figcaption>{e(f.caption)}</figcaption></figure>")
        out.append("</body></html>\n")
        return "\n".join(out)


# ---------------------------------------------------------------------------------- the report
def build_report(suite: SuiteAnalysis, out: Path) -> tuple[Path, Path]:
    """Write figures, machine-readable files, report.md and report.html into ``out``; returns (md, html)."""
    out.mkdir(parents=True, exist_ok=True)
    figs = write_figures(suite, out / "figures")
    files = write_machine_readable(suite, out)
    st = study_stats(suite)
    stats_file = out / "statistics.json"
    stats_file.write_text(json.dumps(_jsonable(st.as_dict()), indent=1, allow_nan=False) + "\n")
    files.append(stats_file)
    res = suite.results
    doc = Doc()
    title = "panda bench — controller benchmark report"
    doc.h(1, title)
    doc.p(f"Results: {res.root.resolve()} — generated {datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')} "
          f"— {len(suite.runs)} run(s) analysed, {len(res.skipped) + len(suite.errors)} bag(s) skipped, "
          f"{len(suite.failed)} run(s) not completed. Parameters: {suite.params.source}.")

    doc.h(2, "Contents")
    doc.ul(["1. Runs", "2. Skipped bags and failed runs", "3. Summary per controller", "4. Comparison across "
            "controllers", "5. Robustness: the paper's Table 1 and Table 2", "6. Figures per run",
            "7. Our results beside the paper", "8. Metric definitions and parameters", "9. Per-run details",
            "10. Files"])

    doc.h(2, "1. Runs")
    if suite.runs:
        doc.table(runs_table(suite))
    else:
        doc.p("No run could be analysed (see the skipped bags below).")

    doc.h(2, "2. Skipped bags and failed runs")
    skipped = [(s.path, s.reason) for s in res.skipped] + suite.errors
    if skipped:
        doc.table(Table(["bag", "why it was skipped"], [[b, r] for b, r in skipped], "bags not analysed"))
    else:
        doc.p("No bag was skipped.")
    if res.summary_problem:
        doc.p(res.summary_problem)
    if suite.failed:
        doc.table(Table(["run", "controller", "task", "status", "reason", "bag", "analysed"],
                        [[f["run"], f["controller"], f["task"], f["status"], f["reason"] or "—", f["bag"] or "—",
                          fmt(f["analysed"])] for f in suite.failed],
                        "runs that did not complete (from the bags' run_finished and summary.json); analysed runs "
                        "are evaluated on the data they recorded"))
    else:
        doc.p("Every run completed.")

    doc.h(2, "3. Summary per controller")
    doc.p("One table per controller, one row per run (task). Times to reach are means over the move segments that "
          "reached their target; '—' means not reached, not applicable or no data.")
    for ctrl, t in controller_tables(suite):
        doc.h(3, f"{_label(ctrl)} ({ctrl})")
        doc.table(t)

    doc.h(2, "4. Comparison across controllers")
    if suite.runs:
        doc.table(comparison_table(suite))
        if figs.get("comparison"):
            doc.fig(Figure(figs["comparison"], "Comparison across controllers: time to reach, error, jitter and "
                                               "push response, one bar per task"))
    gains_table = gain_sets_table(suite)
    if gains_table is not None:
        doc.h(3, "Hand-tuned vs tuned gains")
        doc.p("Controllers that ran with more than one gain file (config/studies/tuned.yaml: the shipped gains "
              "and the gains `panda-bench tune` found with the same budget and objective for every controller).")
        doc.table(gains_table)
    doc.h(3, "4.1 Statistics over repeated runs (seeds)")
    if not st.repeated:
        doc.p("Every controller ran each task and scenario once (one seed): the numbers in this report are single "
              "samples, so no intervals are shown. A study with several seeds (config/studies/, `seeds: N`) gives "
              "means, medians, confidence intervals and paired tests here.")
    else:
        b = st.settings
        doc.p(f"Per task and scenario, each controller's runs over the seeds: n, mean, median, sample standard "
              f"deviation and the {b.confidence:.0%} bootstrap interval of the mean (scipy.stats.bootstrap, "
              f"{b.method}, {b.resamples} resamples, seed {b.seed}); rates (moves reached, pushes recovered) with "
              "Wilson score intervals. Completed runs only.")
        for t in description_tables(st):
            doc.table(t)
        for (task, scen), path in figs.get("intervals", {}).items():
            if path:
                doc.fig(Figure(path, f"Task {task}, scenario {scen}: every seed's value per controller (box, dots) "
                                     f"and the mean with its {b.confidence:.0%} bootstrap interval"))
        doc.h(3, "4.2 Pairwise comparisons on the same seeds")
        doc.p("Each pair of controllers on the seeds both ran (paired): mean difference A − B and matched-pairs "
              "rank-biserial correlation, each with a paired bootstrap interval, the Wilcoxon signed-rank test "
              "(two-sided) and its p-value Holm-adjusted over the pairs of the same metric, task and scenario. "
              "'interval says' reads the interval of A − B: lower / higher where it excludes 0, 'unclear' where it "
              "does not.")
        for t in comparison_tables(st):
            doc.table(t)

    doc.h(2, "5. Robustness: the paper's Table 1 and Table 2")
    doc.p("'force applied at' = onset of each push (sim time, s); 'response time' = push duration + recovery time "
          "(until every joint is back within the recovery band of the undisturbed motion and stays), per push.")
    for t in paper_tables(suite):
        doc.table(t)
    pt = push_table(suite)
    if pt.rows:
        doc.table(Table(pt.headers, pt.rows, "every push in detail"))

    doc.h(2, "6. Figures per run")
    drawn = figure_runs(suite)
    if len(drawn) < len(suite.runs):
        doc.p(f"{len(drawn)} of {len(suite.runs)} runs: the lowest seed of each controller, task and scenario (and "
              "every run that did not complete); the other seeds are in section 4.1's interval figures and tables.")
    for ra in drawn:
        f = figs[id(ra)]
        doc.h(3, f"{_label(ra.run.controller)} — {ra.run.task} — {ra.name}")
        doc.fig(Figure(f["positions"], f"{ra.name}: joint positions (blue) against the reference (dashed); grey "
                                       "lines: goal segment starts; red: pushes; last panel: end-effector error"))
        doc.fig(Figure(f["efforts"], f"{ra.name}: applied joint torque (orange) and commanded (grey) at the full "
                                     "control rate; last panel: total variation per joint"))
        if f["disturbances"]:
            doc.fig(Figure(f["disturbances"], f"{ra.name}: deviation from the undisturbed motion "
                                              f"({ra.baseline_name}) around each push"))

    doc.h(2, "7. Our results beside the paper")
    doc.p("Zhang & Liu 2021 (REFERENCE.md §1), point by point. Verdicts are computed from the numbers above "
          "(completed runs only); 'why' names what differs between their setup and ours.")
    if st.repeated:
        doc.p(f"With repeated runs each comparative claim is judged on its {st.settings.confidence:.0%} interval: "
              "paired differences between two controllers on the same task, scenario and seed (pooled over all "
              "of them), Wilson intervals for rates, bootstrap intervals for the response times. 'agrees' only "
              "where the interval excludes the other answer, 'disagrees' where it excludes the claim, "
              "'inconclusive' where it contains both.")
    else:
        doc.p("The runs are single samples (one seed each): the verdicts compare single numbers, without "
              "intervals, and say nothing about how sure they are.")
    doc.table(paper_comparison(suite))

    doc.h(2, "8. Metric definitions and parameters")
    doc.table(Table(["metric", "definition"], [[k, v] for k, v in DEFINITIONS]))
    doc.table(Table(["parameter", "value"], [[k, str(v)] for k, v in suite.params.as_dict().items()],
                    f"parameters used ({suite.params.source})"))

    doc.h(2, "9. Per-run details")
    for ra in suite.runs:
        doc.h(3, f"{_label(ra.run.controller)} — {ra.run.task} — {ra.name}")
        doc.table(segment_table(ra))
        doc.table(jitter_table(ra))

    doc.h(2, "10. Files")
    doc.ul([f"{p.name}" for p in files] + ["figures/ (PNG)", "report.md (this report, figures linked)",
                                            "report.html (self-contained)"])

    md = out / "report.md"
    md.write_text(doc.to_markdown(out))
    page = out / "report.html"
    page.write_text(doc.to_html(title))
    return md, page


def analyze(results_dir, out_dir=None, params_path=None) -> Path:
    """Analyse every bag under ``results_dir`` and write the report; returns the path of report.html.

    Raises :class:`~panda_bench_analysis.bag.BagError` when the folder holds no bag at all and
    :class:`ConfigError` for a bad parameter file. Bad bags are skipped and listed in the report.
    """
    results_dir = Path(results_dir)
    params = load_parameters(params_path)
    results = load_results(results_dir)
    suite = analyze_results(results, params)
    if out_dir is None:
        base = results_dir if results_dir.is_dir() else results_dir.parent
        out_dir = base / "report"
    _, page = build_report(suite, Path(out_dir))
    return page


def main(argv=None) -> int:
    """``panda-bench analyze RESULTS_DIR [--out DIR] [--params FILE]``; exit 0 ok, 1 nothing analysable, 2 error."""
    parser = argparse.ArgumentParser(
        prog="panda-bench analyze",
        description="Analyse the run bags in RESULTS_DIR (rosbag2 MCAP directories or .mcap files): metrics per "
                    "goal segment, jitter, pushes and energy; writes report.md, a self-contained report.html, "
                    "metrics.json and CSV tables.")
    parser.add_argument("results_dir", metavar="RESULTS_DIR", help="folder of run bags (or one bag)")
    parser.add_argument("--out", metavar="DIR", help="output folder (default: RESULTS_DIR/report)")
    parser.add_argument("--params", metavar="FILE",
                        help="YAML overriding config/analysis.yaml (sections 'metrics' and 'analysis')")
    args = parser.parse_args(argv)
    try:
        params = load_parameters(args.params)
        results = load_results(args.results_dir)
    except (BagError, ConfigError) as exc:
        print(f"panda-bench analyze: {exc}", file=sys.stderr)
        return 2
    for s in results.skipped:
        print(f"skipped {s.path}: {s.reason}", file=sys.stderr)
    suite = analyze_results(results, params)
    for bag, problem in suite.errors:
        print(f"skipped {bag}: {problem}", file=sys.stderr)
    out = Path(args.out) if args.out else (Path(args.results_dir) if Path(args.results_dir).is_dir()
                                           else Path(args.results_dir).parent) / "report"
    _, page = build_report(suite, out)
    print(f"{len(suite.runs)} run(s) analysed; report: {page}")
    if not suite.runs:
        print("panda-bench analyze: no bag could be analysed", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
