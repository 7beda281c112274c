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
import re
import sys
import tempfile
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from panda_bench_sim.contract.config import ConfigError

from .analysis import DEFINITIONS, SuiteAnalysis, analyze_folder, load_parameters, report_pool, report_workers
from .bag import BagError, find_bags, results_folder
from .choices import DEFAULT_FIGURES, FIGURES_HELP, parse_figures
from .figures import write_figures
from .study_stats import (
    admissibility_rates,
    admissibility_table,
    claims_rows,
    claims_table,
    comparison_tables,
    description_tables,
    engine_suite,
    figure_choice,
    planned_figure_runs,
    study_stats,
    suite_engines,
)
from .table_format import PAPER_TABLE, Table, display_label, fmt, strict_jsonable
from .tables import (
    comparison_table,
    controller_tables,
    engine_claims,
    engine_tables,
    gain_sets_table,
    jitter_table,
    paper_comparison,
    paper_tables,
    push_table,
    runs_table,
    schedule_table,
    segment_table,
    summary_sentences,
    write_machine_readable,
)

__all__ = ["analyze", "main", "build_report", "PAPER_TABLE", "write_figures", "paper_comparison"]


# ---------------------------------------------------------------------------------- document model
# Widest table the page shows in one piece: more columns are split into parts (Table.parts) so that a
# table fits a 1200 px window without horizontal scrolling (test_report checks it in Chromium).
MAX_COLUMNS = 10
#: report.html embeds its figures up to this many bytes (before base64) and links the rest as the files next
#: to it (figures/), so the page stays under about 10 MB whatever the study's size.
EMBED_BUDGET_BYTES = 6_000_000
PAGE_CSS = (
    "body{font-family:sans-serif;max-width:1160px;margin:1.5em auto;padding:0 16px;line-height:1.4}"
    "table{border-collapse:collapse;margin:0.5em 0 1.5em;font-size:0.85em;max-width:100%}"
    "th,td{border:1px solid #bbb;padding:3px 6px;text-align:left;vertical-align:top}"
    "td,th{overflow-wrap:anywhere}th{background:#eee}"
    "caption{caption-side:top;text-align:left;font-style:italic;padding:3px 0}"
    "figure{margin:1em 0}figure img{max-width:100%;height:auto;display:block}"
    "figcaption{font-style:italic;font-size:0.9em}"
    ".summary{background:#f4f7fb;border-left:4px solid #4a78b0;padding:0.6em 1em;font-size:1.05em}"
    "nav>ul{columns:2;column-gap:3em}nav>ul>li{break-inside:avoid}"
    "math{font-size:1.05em}"
)


@dataclass
class Figure:
    """A figure of the report: ``path`` is the SVG embedded in the HTML; ``files`` every format written
    (the Markdown links the PNG)."""

    path: Path
    caption: str
    files: tuple[Path, ...] = ()

    def file(self, suffix: str) -> Path:
        return next((f for f in self.files if f.suffix == suffix), self.path)


def slug(text: str) -> str:
    """GitHub's heading anchor: lower case, punctuation dropped, spaces → hyphens (so report.md links work there)."""
    out = "".join(c for c in text.lower() if c.isalnum() or c in " -_")
    return out.replace(" ", "-")


# Notation in the text is written as x_{k+1}, x_k, q_target: a one-letter symbol (Latin or Greek, optionally
# with a dot) followed by a subscript. Parameter names (abs_band_rad) never match: their base is a word.
_SUBSCRIPT = re.compile(r"(?<![\w\u0300-\u036f])([A-Za-z\u0370-\u03ff]\u0307?)_(\{[^{}]+\}|[A-Za-z0-9]+)")
_UNICODE_SUB = str.maketrans("0123456789+−-=()aehijklmnoprstuvx", "₀₁₂₃₄₅₆₇₈₉₊₋₋₌₍₎ₐₑₕᵢⱼₖₗₘₙₒₚᵣₛₜᵤᵥₓ")


def math_unicode(text: str) -> str:
    """Subscripts as Unicode where every character has a subscript form (τₖ₊₁), else left as written."""
    def sub(m):
        base, idx = m.group(1), m.group(2).strip("{}").replace(" ", "")
        conv = idx.translate(_UNICODE_SUB)
        return base + conv if all(c != o for c, o in zip(conv, idx)) else m.group(0)

    return _SUBSCRIPT.sub(sub, text)


def math_html(escaped: str) -> str:
    """Subscripted symbols of (HTML-escaped) text as inline MathML: <math><msub>…</msub></math>."""
    def token(t: str) -> str:
        if t.isdigit():
            return f"<mn>{t}</mn>"
        if t in "+−-=":
            return f"<mo>{t}</mo>"
        return f"<mi>{t}</mi>" if len(t) == 1 else f"<mtext>{t}</mtext>"

    def sub(m):
        base, idx = m.group(1), m.group(2).strip("{}").replace(" ", "")
        parts = re.findall(r"\d+|[+−\-=]|[^\d+−\-=]+", idx)
        inner = "".join(token(t) for t in parts)
        if len(parts) > 1:
            inner = f"<mrow>{inner}</mrow>"
        return f"<math><msub><mi>{base}</mi>{inner}</msub></math>"

    return _SUBSCRIPT.sub(sub, escaped)


class Doc:
    """A tiny block document rendered to both Markdown and self-contained HTML, so they never diverge.

    ``contents()`` marks where the linked table of contents goes (every h2 and h3, filled in at rendering);
    tables wider than :data:`MAX_COLUMNS` are split into parts.
    """

    def __init__(self):
        self.blocks: list[tuple] = []
        self._anchors: dict[str, int] = {}

    def h(self, level: int, text: str):
        base = slug(text)
        n = self._anchors.get(base, 0)
        self._anchors[base] = n + 1
        self.blocks.append(("h", level, text, base if n == 0 else f"{base}-{n}"))

    def p(self, text: str, cls: str = ""):
        self.blocks.append(("p", text, cls))

    def ul(self, items: list[str]):
        if items:
            self.blocks.append(("ul", items))

    def contents(self):
        self.blocks.append(("toc",))

    def table(self, t: Table):
        for part in t.parts(min(t.max_columns or MAX_COLUMNS, MAX_COLUMNS)):
            self.blocks.append(("table", part))

    def fig(self, f: Figure):
        self.blocks.append(("fig", f))

    def _headings(self, levels=(2, 3)):
        return [(b[1], b[2], b[3]) for b in self.blocks if b[0] == "h" and b[1] in levels]

    def to_markdown(self, base: Path) -> str:
        out = []
        for b in self.blocks:
            kind = b[0]
            if kind == "h":
                out.append("#" * b[1] + " " + b[2])
            elif kind == "p":
                out.append(math_unicode(b[1]))
            elif kind == "ul":
                out.append("\n".join(f"- {math_unicode(i)}" for i in b[1]))
            elif kind == "toc":
                out.append("\n".join(("  " if lvl == 3 else "") + f"- [{text}](#{anchor})"
                                     for lvl, text, anchor in self._headings() if anchor != "contents"))
            elif kind == "table":
                t: Table = b[1]
                lines = []
                if t.caption:
                    lines.append(f"*{math_unicode(t.caption)}*\n")
                esc = [[math_unicode(c).replace("|", "\\|").replace("\n", " ") for c in r]
                       for r in [t.headers] + t.rows]
                lines.append("| " + " | ".join(esc[0]) + " |")
                lines.append("|" + "|".join("---" for _ in t.headers) + "|")
                lines += ["| " + " | ".join(r) + " |" for r in esc[1:]]
                out.append("\n".join(lines))
            elif kind == "fig":
                f: Figure = b[1]
                png = f.file(".png").relative_to(base).as_posix()
                extra = ", ".join(f"[{x.suffix[1:].upper()}]({x.relative_to(base).as_posix()})" for x in f.files
                                  if x.suffix != ".png")
                out.append(f"![{f.caption}]({png})\n\n*{math_unicode(f.caption)}*" + (f" ({extra})" if extra else ""))
        return "\n\n".join(out) + "\n"

    def to_html(self, title: str, base: Path | None = None, embed_budget: int | None = None) -> str:
        """The page; figures embedded while their bytes stay within ``embed_budget`` (default
        :data:`EMBED_BUDGET_BYTES`), then linked relative to ``base`` (the page's folder)."""
        budget = EMBED_BUDGET_BYTES if embed_budget is None else embed_budget
        embedded = linked = 0

        def e(text: str) -> str:
            return math_html(html.escape(text))

        out = [f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
               f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"><title>{html.escape(title)}"
               f"</title><style>{PAGE_CSS}</style></head><body>"]
        for b in self.blocks:
            kind = b[0]
            if kind == "h":
                lvl = min(b[1], 6)
                out.append(f"<h{lvl} id=\"{html.escape(b[3])}\">{e(b[2])}</h{lvl}>")
            elif kind == "p":
                cls = f" class=\"{b[2]}\"" if b[2] else ""
                out.append(f"<p{cls}>{e(b[1])}</p>")
            elif kind == "ul":
                out.append("<ul>" + "".join(f"<li>{e(i)}</li>" for i in b[1]) + "</ul>")
            elif kind == "toc":
                items, open_sub = [], False
                for lvl, text, anchor in self._headings():
                    if anchor == "contents":
                        continue
                    link = f"<a href=\"#{html.escape(anchor)}\">{e(text)}</a>"
                    if lvl == 2:
                        if open_sub:
                            items.append("</ul></li>")
                            open_sub = False
                        elif items:
                            items.append("</li>")
                        items.append(f"<li>{link}")
                    else:
                        if not open_sub:
                            items.append("<ul>")
                            open_sub = True
                        items.append(f"<li>{link}</li>")
                items.append("</ul></li>" if open_sub else "</li>" if items else "")
                out.append("<nav id=\"toc\"><ul>" + "".join(items) + "</ul></nav>")
            elif kind == "table":
                t = b[1]
                cap = f"<caption>{e(t.caption)}</caption>" if t.caption else ""
                head = "".join(f"<th>{e(h)}</th>" for h in t.headers)
                body = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in t.rows)
                out.append(f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
            elif kind == "fig":
                f = b[1]
                raw = f.path.read_bytes()
                if base is None or embedded + len(raw) <= budget:
                    mime = "image/svg+xml" if f.path.suffix == ".svg" else "image/png"
                    src = f"data:{mime};base64,{base64.b64encode(raw).decode()}"
                    embedded += len(raw)
                else:  # past the budget: the file beside the page
                    src = html.escape(f.path.relative_to(base).as_posix())
                    linked += 1
                out.append(f"<figure><img alt=\"{html.escape(f.caption)}\" src=\"{src}\">"
                           f"<figcaption>{e(f.caption)}</figcaption></figure>")
        if linked:
            out.insert(1, f"<p class=\"note\">{linked} figures are linked from figures/ rather than embedded, to keep "
                          "this page small: keep it beside its figures folder.</p>")
        out.append("</body></html>\n")
        return "\n".join(out)


# ---------------------------------------------------------------------------------- the report
def build_report(suite: SuiteAnalysis, out: Path, figures: str | int = DEFAULT_FIGURES,
                 pool=None) -> tuple[Path, Path]:
    """Write figures, machine-readable files, report.md and report.html into ``out``; returns (md, html).
    ``figures``: which runs get figures of their own (:func:`.study_stats.figure_choice`); ``pool``: processes
    to draw them on (default: a pool of its own)."""
    out.mkdir(parents=True, exist_ok=True)
    engines = suite_engines(suite)
    # two engines: the report's own sections on the reference engine's runs, "Across simulators" on both
    main = engine_suite(suite, engines[0]) if len(engines) > 1 else suite
    cmp = engine_claims(suite)
    choice = figure_choice(main, figures)
    data: dict = {}

    def data_files():  # while the workers draw the runs' figures
        files = write_machine_readable(suite, out)  # every run, each engine's named by its run
        st = study_stats(main)
        admissible = admissibility_rates(main, st.settings.confidence)
        stats_file = out / "statistics.json"
        statistics = {**st.as_dict(), "admissibility": admissible, "claims": claims_rows(main)}
        if cmp is not None:
            statistics["engines"] = cmp.as_dict()
        stats_file.write_text(json.dumps(strict_jsonable(statistics), indent=1, allow_nan=False) + "\n")
        data.update(files=files + [stats_file], st=st, admissible=admissible)

    figs = write_figures(main, out / "figures", choice, pool, meanwhile=data_files)
    files, st, admissible = data["files"], data["st"], data["admissible"]
    res = main.results
    doc = Doc()
    title = "panda bench — controller benchmark report"
    doc.h(1, title)
    doc.p(f"Results: {res.root.resolve()} — generated {datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')} "
          f"— {len(suite.runs)} run(s) analysed, {len(res.skipped) + len(main.errors)} bag(s) skipped, "
          f"{len(main.failed)} run(s) not completed. Parameters: {main.params.source}.")
    doc.p(" ".join(summary_sentences(main)), cls="summary")
    if cmp is not None:
        counts = ", ".join(f"{e}: {n} completed runs" for e, n in cmp.runs.items())
        doc.p(f"These results hold runs on two physics engines ({counts}). "
              f"Sections 1–7 and 9 show the {cmp.engines[0]} runs; section 'Across simulators' compares the "
              f"engines (metrics.json and the CSV files list every run, a {cmp.engines[1]} run's name ending in "
              f"-{cmp.engines[1]}).")

    doc.h(2, "Contents")
    doc.contents()

    doc.h(2, "1. Runs")
    if main.runs:
        doc.table(runs_table(main))
    else:
        doc.p("No run could be analysed (see the skipped bags below).")

    doc.h(2, "2. Skipped bags and failed runs")
    skipped = [(s.path, s.reason) for s in res.skipped] + main.errors
    if skipped:
        doc.table(Table(["bag", "why it was skipped"], [[b, r] for b, r in skipped], "bags not analysed"))
    else:
        doc.p("No bag was skipped.")
    if res.summary_problem:
        doc.p(res.summary_problem)
    if main.failed:
        doc.table(Table(["run", "controller", "task", "status", "reason", "bag", "analysed"],
                        [[f["run"], f["controller"], f["task"], f["status"], f["reason"] or "—", f["bag"] or "—",
                          fmt(f["analysed"])] for f in main.failed],
                        "runs that did not complete (from the bags' run_finished and summary.json); analysed runs "
                        "are evaluated on the data they recorded"))
    else:
        doc.p("Every run completed.")

    doc.h(2, "3. Summary per controller")
    doc.p("One table per controller, one column per run (task). Times to reach are means over the move segments that "
          "reached their target; '—' means not reached, not applicable or no data.")
    for ctrl, t in controller_tables(main):
        doc.h(3, f"{display_label(ctrl)} ({ctrl})")
        doc.table(t)

    doc.h(2, "4. Comparison across controllers")
    if main.runs:
        doc.p("Both schedules side by side: on the smooth quintic schedule the time to reach is measured from "
              "the move's end (the lag behind the reference), on the paper's step schedule from the goal switch; "
              "jitter on the high-passed torque and energy above gravity, so the motion itself does not dominate; "
              "robustness by peak deviation, deviation IAE and the time to recover 50 %/90 % of the peak, which do "
              "not depend on where a fixed band sits. The open-loop effort feedforward is the NEGATIVE CONTROL: "
              "it shows what feedback buys and is never 'the effort controller'.")
        doc.table(schedule_table(main))
        doc.table(comparison_table(main))
        if figs.get("comparison"):
            doc.fig(_figure(figs["comparison"], "Comparison across controllers: time to reach, error, jitter and "
                                                "push response, one bar per task; n/m above a bar: it rests on n of "
                                                "m moves or pushes; a cross: no value (failed, not reached, no "
                                                "pushes)"))
    gains_table = gain_sets_table(main)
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
              f"deviation, the {b.confidence:.0%} Student-t interval of the mean (the one the claims use: it keeps "
              f"its coverage at small n) and the bootstrap interval beside it (scipy.stats.bootstrap, "
              f"{b.method}, {b.resamples} resamples, seed {b.seed}); rates per run (a run reaches all its moves, or "
              "recovers from all its pushes, or not) with Wilson score intervals over the runs. Completed runs only.")
        for t in description_tables(st):
            doc.table(t)
        for (task, scen), paths in figs.get("intervals", {}).items():
            if paths:
                doc.fig(_figure(paths, f"Task {task}, scenario {scen}: every seed's value per controller (box, dots) "
                                       f"and the mean with its {b.confidence:.0%} bootstrap interval"))
        doc.h(3, "4.2 Pairwise comparisons on the same seeds")
        doc.p("Each pair of controllers on the seeds both ran (paired): mean difference A − B and matched-pairs "
              "rank-biserial correlation, each with a paired bootstrap interval, the Wilcoxon signed-rank test "
              "(two-sided) and its p-value Holm-adjusted over the pairs of the same metric, task and scenario. "
              "'interval says' reads the interval of A − B: lower / higher where it excludes 0, 'unclear' where it "
              "does not.")
        for t in comparison_tables(st):
            doc.table(t)
        doc.h(3, "4.3 Admissible on a real Panda")
        doc.table(admissibility_table(admissible, b.confidence))

    doc.h(2, "5. Robustness: the paper's Table 1 and Table 2")
    doc.p("'force applied at' = onset of each push (sim time, s); 'response time' = push duration + recovery time "
          "(until every joint is back within the recovery band of the undisturbed motion and stays), per push. "
          "The undisturbed motion is the run's twin where it has one (the same controller, gains, plant, scenario "
          "and seed with the pushes off; "
          + (f"{len(main.twins)} twins here" if main.twins else "none here: push effects are against the "
             "reference and include each controller's own tracking lag") + "); the detail table's last column "
          "names each push's baseline.")
    for t in paper_tables(main):
        doc.table(t)
    pt = push_table(main)
    if pt.rows:
        doc.table(pt)

    doc.h(2, "6. Figures per run")
    drawn = choice.runs
    doc.p(f"{len(drawn)} of {len(main.runs)} runs have figures of their own: {choice.sentence}. `panda-bench "
          "analyze --figures all|pushed|none|N` draws another choice.")
    if drawn and len(drawn) < len(main.runs):
        doc.table(Table(["run", "why it has figures"], [[ra.name, choice.why[id(ra)]] for ra in drawn],
                        "the runs drawn here"))
    for ra in drawn:
        f = figs[id(ra)]
        doc.h(3, f"{display_label(ra.run.controller)} — {ra.run.task} — {ra.name}")
        doc.fig(_figure(f["positions"], f"{ra.name}: joint positions (solid) against the reference (dashed); "
                                        "dash-dotted green lines: goal switches; red bands: pushes; last panel: "
                                        "end-effector error"))
        doc.fig(_figure(f["efforts"], f"{ra.name}: applied joint torque (orange band: its range at this zoom) and "
                                      "commanded torque (thin black, on top) at the full control rate; last panel: "
                                      "total variation per joint"))
        if f["disturbances"]:
            doc.fig(_figure(f["disturbances"], f"{ra.name}: deviation from the undisturbed motion "
                                               f"({ra.baseline_name}) around each push"))
        if f.get("motion"):
            doc.fig(_figure(f["motion"], f"{ra.name}: the arm around each push (side view, links from the "
                                         "forward kinematics), the push arrow on its link and, in grey, the "
                                         f"undisturbed motion ({ra.baseline_name})"))

    doc.h(2, "7. Our results beside the paper")
    doc.p("Zhang & Liu 2021 (docs/reference.md, Paper numbers), point by point. Each verdict — reproduced, partly, not "
          "reproduced or not testable here — is computed from the numbers above (completed runs only) and "
          "carries the number it rests on; 'why' names what differs between their setup and ours (band, push "
          "length, schedule).")
    if st.repeated:
        alpha = 1 - st.settings.confidence
        doc.p(f"With repeated runs each claim is split into its parts and each part judged on its "
              f"{st.settings.confidence:.0%} interval and its test: paired differences between two controllers on "
              "the same task, scenario and seed (pooled over all of them) with the Student-t interval of the mean "
              "(the bootstrap BCa interval undercovers at these n) and the Wilcoxon signed-rank test, its p "
              "Holm-adjusted over the claim's own tests; 'the same' and 'within a factor 2' as equivalence tests "
              "(TOST); rates per run (a run reaches all its moves or not), Wilson over the runs. A part holds only "
              f"where its interval excludes the other answer and its adjusted p ≤ {alpha:.2g}; 'reproduced' when "
              "every part holds, 'partly' or 'not reproduced' when a part is contradicted (named), 'too few seeds "
              f"to decide' when the smallest adjusted p these n can reach exceeds {alpha:.2g} (with the seeds it "
              "would take), 'inconclusive' otherwise. Table 7.1 lists every part.")
    else:
        doc.p("The runs are single samples (one seed each): the verdicts compare single numbers, without "
              "intervals, and say nothing about how sure they are.")
    doc.table(paper_comparison(main))
    claims = claims_table(main)
    if claims is not None:
        doc.h(3, "7.1 Claims, tests and verdicts")
        doc.table(claims)

    if cmp is not None:
        ref, other = cmp.engines
        doc.h(2, "Across simulators")
        doc.p(f"The same study on {ref} and {other}: the same controllers, gains, tasks, scenarios and seeds (every "
              "draw of a seed is the engine's too), so each run on one engine has its pair on the other. Does a "
              "conclusion depend on the integrator, the joint model or the limit solver? Each claim judged on each "
              "engine alone, the controllers' ranking compared between engines, and every key metric's paired "
              f"difference {other} − {ref} with its interval.")
        for t in engine_tables(cmp, st.settings.confidence):
            doc.table(t)

    doc.h(2, "8. Metric definitions and parameters")
    doc.table(Table(["metric", "definition"], [[k, v] for k, v in DEFINITIONS]))
    doc.table(Table(["parameter", "value"], [[k, str(v)] for k, v in main.params.as_dict().items()],
                    f"parameters used ({main.params.source})"))

    doc.h(2, "9. Per-run details")
    for ra in main.runs:
        doc.h(3, f"{display_label(ra.run.controller)} — {ra.run.task} — {ra.name}")
        doc.table(segment_table(ra))
        doc.table(jitter_table(ra))

    doc.h(2, "10. Files")
    doc.ul([f"{p.name}" for p in files] + ["figures/ (each figure as SVG and PNG, the comparison and interval "
                                            "figures also as PDF)",
                                            "report.md (this report, figures linked)",
                                            "report.html (self-contained up to "
                                            f"{EMBED_BUDGET_BYTES / 1e6:g} MB of figures, the rest linked from "
                                            "figures/)"])

    md = out / "report.md"
    md.write_text(doc.to_markdown(out))
    page = out / "report.html"
    page.write_text(doc.to_html(title, out))
    return md, page


def _figure(paths, caption: str) -> Figure:
    """A report figure from the files :func:`write_figures` wrote (SVG first)."""
    return Figure(paths[0], caption, tuple(paths))


def analyze(results_dir, out_dir=None, params_path=None, figures: str | int = DEFAULT_FIGURES) -> Path:
    """Analyse every bag under ``results_dir`` and write the report; returns the path of report.html.

    Raises :class:`~panda_bench_analysis.bag.BagError` when the folder holds no bag at all and
    :class:`ConfigError` for a bad parameter file or ``figures`` value. Bad bags are skipped and listed in the
    report.
    """
    return _analyze(results_dir, out_dir, load_parameters(params_path), parse_figures(figures))[1]


def _analyze(results_dir, out_dir, params, figures) -> tuple[SuiteAnalysis, Path]:
    """The runs' metrics on worker processes (:func:`analyze_folder`; the runs summary.json says will get
    figures keep their whole analysis in a temporary folder), then the report with its per-run figures drawn on
    the same processes."""
    results_dir = Path(results_dir)
    if out_dir is None:
        base = results_dir if results_dir.is_dir() else results_dir.parent
        out_dir = base / "report"
    pool = report_pool(report_workers(len(find_bags(results_dir)) if results_dir.exists() else 1))
    # the runs summary.json says will get figures keep their whole analysis here until they are drawn
    keep = tempfile.TemporaryDirectory(prefix="panda_bench_report_")
    try:
        suite = analyze_folder(results_dir, params, pool, lambda rows: planned_figure_runs(rows, figures),
                               Path(keep.name))
        if pool is not None:
            study_stats(suite, pool=pool)  # the bootstraps on the workers too (cached for the report)
        _, page = build_report(suite, Path(out_dir), figures, pool)
    finally:
        if pool is not None:
            pool.shutdown()
        keep.cleanup()
    return suite, page


def main(argv=None) -> int:
    """``panda-bench analyze RESULTS_DIR [--out DIR] [--params FILE] [--figures RULE]``; exit 0 ok, 1 nothing
    analysable, 2 error."""
    parser = argparse.ArgumentParser(
        prog="panda-bench analyze",
        description="Analyse the run bags in RESULTS_DIR (rosbag2 MCAP directories or .mcap files): metrics per "
                    "goal segment, jitter, pushes and energy; writes report.md, a self-contained report.html, "
                    "metrics.json and CSV tables.")
    parser.add_argument("results_dir", metavar="RESULTS_DIR", help="folder of run bags (or one bag)")
    parser.add_argument("--out", metavar="DIR", help="output folder (default: RESULTS_DIR/report)")
    parser.add_argument("--params", metavar="FILE",
                        help="YAML overriding config/analysis.yaml (sections 'metrics' and 'analysis')")
    parser.add_argument("--figures", default=DEFAULT_FIGURES, metavar="auto|all|pushed|none|N", help=FIGURES_HELP)
    args = parser.parse_args(argv)
    try:
        figures = parse_figures(args.figures)
        params = load_parameters(args.params)
        results_folder(args.results_dir)  # no such folder, no bag: said before any worker starts
    except (BagError, ConfigError) as exc:
        print(f"panda-bench analyze: {exc}", file=sys.stderr)
        return 2
    suite, page = _analyze(args.results_dir, args.out, params, figures)
    for s in suite.results.skipped:
        print(f"skipped {s.path}: {s.reason}", file=sys.stderr)
    for bag, problem in suite.errors:
        print(f"skipped {bag}: {problem}", file=sys.stderr)
    print(f"{len(suite.runs)} run(s) analysed; report: {page}")
    if not suite.runs:
        print("panda-bench analyze: no bag could be analysed", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
