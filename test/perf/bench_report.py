#!/usr/bin/env python3
"""The report of a study: ``panda-bench analyze`` of a results folder as a user types it — wall time, CPU time,
peak memory and the size of report.html, each beside its target (issue 23: a 14-run study's report ≤ 20 s, the
140-run ``robustness_mc``'s ≤ 60 s and ≤ 1 GB; report.html ≤ 10 MB for any study).

Peak memory two ways: the largest single process (what ``/usr/bin/time -v`` calls maximum resident set size;
``getrusage`` of the children, workers included) and the whole process tree's sum, sampled every 0.1 s from
/proc.

By default the study is made first: 7 controllers × pick_and_place × {ideal, realistic}, in process, one run at a
time (``--duration`` s of sim time each; default the task's length). ``--results DIR`` reports an existing
folder instead, e.g. the 140-run study (``panda-bench study robustness_mc --out /tmp/mc --engine inprocess --jobs
2``, several minutes on 2 cores: that is why it is opt-in).

Usage: ``python test/perf/bench_report.py [--results DIR] [--duration S] [--figures RULE] [--json PATH]``. No
assertions; the figures are ratios to the targets.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

STUDY = ("controllers: all\ntasks: [pick_and_place]\nscenarios: [ideal, realistic]\nplant: gaz2019\n"
         "description: 7 controllers x pick_and_place x {ideal, realistic} (make perf, the report row)\n")
TARGET_HTML_MB = 10.0
TARGET_WALL_S = {14: 20.0, 140: 60.0}  # runs (twins not counted) -> the wall-time target
TARGET_RSS_MB = {140: 1000.0}


TICKS = os.sysconf("SC_CLK_TCK")


def _tree(pid: int, cpu: dict[int, float]) -> float:
    """RSS of ``pid`` and every descendant, MB (0 when it is gone); ``cpu`` gets each one's CPU seconds so far
    (user + system: the workers of a forkserver pool are no child the wrapper waits for, so getrusage misses
    them)."""
    total, todo = 0.0, [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/status") as f:
                total += next((int(line.split()[1]) for line in f if line.startswith("VmRSS:")), 0) / 1024
            with open(f"/proc/{p}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            cpu[p] = (int(fields[11]) + int(fields[12])) / TICKS
            with open(f"/proc/{p}/task/{p}/children") as f:
                todo += [int(c) for c in f.read().split()]
        except (OSError, ValueError, IndexError):
            continue
    return total


def _timed(args: list[str]) -> dict:
    """Run ``panda-bench ARGS`` in a fresh process (with a tiny wrapper reporting the children's rusage)."""
    wrapper = ("import resource, subprocess, sys\n"
               "done = subprocess.run([sys.executable, '-m', 'panda_bench_tasks.cli', *sys.argv[1:]])\n"
               "u = resource.getrusage(resource.RUSAGE_CHILDREN)\n"
               "print('RUSAGE', u.ru_maxrss, u.ru_utime + u.ru_stime, done.returncode, file=sys.stderr)\n")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    load = [round(x, 2) for x in os.getloadavg()]
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", wrapper, *args], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    peak = [0.0]
    cpu: dict[int, float] = {}
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            peak[0] = max(peak[0], _tree(proc.pid, cpu))
            stop.wait(0.1)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    out, err = proc.communicate(timeout=3600)
    wall = time.perf_counter() - t0
    stop.set()
    sampler.join()
    line = next((x for x in err.splitlines() if x.startswith("RUSAGE ")), None)
    if proc.returncode != 0 or line is None:
        raise RuntimeError(f"panda-bench {' '.join(args)} failed: {err[-600:]}")
    maxrss_kb, used, rc = line.split()[1:]
    if int(rc) != 0:
        raise RuntimeError(f"panda-bench {' '.join(args)} exited {rc}: {err[-600:]}")
    return {"wall_s": round(wall, 2), "cpu_s": round(max(float(used), sum(cpu.values())), 1),
            "load_average_before": load, "load_average_after": [round(x, 2) for x in os.getloadavg()],
            "peak_rss_mb_largest_process":
            round(int(maxrss_kb) / 1024, 1), "peak_rss_mb_process_tree": round(peak[0], 1), "stdout": out}


def report(results: Path, out: Path, figures: str = "auto") -> dict:
    """``panda-bench analyze RESULTS --out OUT --figures RULE``, measured."""
    row = _timed(["analyze", str(results), "--out", str(out), "--figures", figures])
    row.pop("stdout")
    summary = json.loads((results / "summary.json").read_text()) if (results / "summary.json").is_file() else {}
    runs = [r for r in summary.get("runs", []) if not r.get("twin_of")]
    bags = len(list(results.glob("*/metadata.yaml")))
    html_mb = (out / "report.html").stat().st_size / 1e6
    figs = out / "figures"
    row.update(runs=len(runs), bags=bags, figures=figures, report_html_mb=round(html_mb, 2),
               html_to_target=round(html_mb / TARGET_HTML_MB, 3),
               figures_mb=round(sum(f.stat().st_size for f in figs.iterdir()) / 1e6, 1) if figs.is_dir() else 0.0,
               per_run_figure_sets=len(list(figs.glob("*_positions.svg"))) if figs.is_dir() else 0)
    if len(runs) in TARGET_WALL_S:
        row["wall_to_target"] = round(row["wall_s"] / TARGET_WALL_S[len(runs)], 3)
    if len(runs) in TARGET_RSS_MB:
        row["rss_to_target"] = round(row["peak_rss_mb_largest_process"] / TARGET_RSS_MB[len(runs)], 3)
    return row


def measure(duration: float | None = None, results: Path | None = None, figures: str = "auto",
            work: Path | None = None) -> dict:
    """The report row: of ``results`` when given, else of the 14-run study made here first."""
    with tempfile.TemporaryDirectory(prefix="panda_bench_report_") as tmp:
        base = Path(work or tmp)
        base.mkdir(parents=True, exist_ok=True)
        if results is None:
            study = base / "study14.yaml"
            study.write_text(STUDY)
            results = base / "study14"
            args = ["study", str(study), "--out", str(results), "--engine", "inprocess", "--jobs", "1", "--quiet",
                    "--no-report"] + (["--duration", str(duration)] if duration else [])
            made = _timed(args)
            made.pop("stdout")
        else:
            made = None
        row = report(Path(results), base / "report", figures)
        row["results"] = str(results) if made is None else "the 14-run study, made here"
        if made is not None:
            row["study_wall_s"] = made["wall_s"]
            row["sim_seconds_per_run"] = duration or "task length"
        return row


def print_figures(row: dict, label: str = "(j)") -> None:
    target = {k: v for k, v in (("wall", row.get("wall_to_target")), ("rss", row.get("rss_to_target"))) if v}
    print(f"\n{label} report of a study ({row['results']}: {row['runs']} runs, {row['bags']} bags, --figures "
          f"{row['figures']}): wall {row['wall_s']} s (load average {row['load_average_before']} before), CPU "
          f"{row['cpu_s']} s (every process), peak RSS "
          f"{row['peak_rss_mb_largest_process']} MB largest process / {row['peak_rss_mb_process_tree']} MB "
          f"process tree, report.html "
          f"{row['report_html_mb']} MB ({row['html_to_target']} of 10 MB), figures/ {row['figures_mb']} MB, "
          f"{row['per_run_figure_sets']} runs with figures of their own"
          + "".join(f", {k} {v} of target" for k, v in target.items()))


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=None, help="report this results folder (default: make "
                        "the 14-run study first)")
    parser.add_argument("--duration", type=float, default=None, help="sim seconds per run of the 14-run study "
                        "(default: the task's length)")
    parser.add_argument("--figures", default="auto", help="--figures of panda-bench analyze (default auto)")
    parser.add_argument("--json", metavar="PATH", default=None, help="also write the figures here")
    args = parser.parse_args(argv)
    row = measure(args.duration, args.results, args.figures)
    print_figures(row)
    if args.json:
        Path(args.json).write_text(json.dumps(row, indent=1))
    return row


if __name__ == "__main__":
    main()
