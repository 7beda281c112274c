#!/usr/bin/env python3
"""``make perf``: the performance figures of issue 6 in one table, plus JSON.

(a) ceiling: bare PyBullet steps per second of the Panda model;
(b) in-process real-time factor per controller at 1 kHz, with and without recording;
(c) graph real-time factor per controller at 1 kHz, lockstep, recorder on;
(d) recorder throughput and memory over a long sim-time run;
(e) analysis time of a 60 s bag.

Usage: ``python test/perf/run_perf.py [--quick] [--json PATH]``. ``--quick`` shrinks every size so the
test suite can check that the scripts work (its figures mean nothing). Each figure comes with the
machine and the configuration that produced it.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
for p in (str(REPO), str(REPO / "test" / "perf")):
    if p not in sys.path:
        sys.path.insert(0, p)

import bench_physics  # noqa: E402
import bench_recorder  # noqa: E402

from panda_bench_controllers.registry import CONTROLLERS  # noqa: E402

TASK = "pick_and_place"


def _spec(controller: str, out: Path, duration: float, engine: str, record: bool = True):
    from panda_bench_tasks.launcher import RunSpec

    return RunSpec(controller, TASK, out=out, duration=duration, engine=engine, record=record, quiet=True)


def inprocess_rtf(duration: float, out: Path, controllers) -> dict:
    from panda_bench_tasks.launcher import prepare, run_one

    table = {}
    for controller in controllers:
        row = {}
        for record in (True, False):
            spec = _spec(controller, out / f"inproc-{int(record)}", duration, "inprocess", record)
            prepare(spec)
            t0 = time.perf_counter()
            result = run_one(spec)
            wall = time.perf_counter() - t0
            row["recording" if record else "no_recording"] = round(result.sim_time_s / wall, 2)
            row["status"] = result.status
        table[controller] = row
    return table


def graph_rtf(duration: float, out: Path, controllers) -> dict:
    from panda_bench_tasks.launcher import run_one

    table = {}
    for controller in controllers:
        result = run_one(_spec(controller, out / "graph", duration, "graph"))
        # The run's own real-time factor: sim time over the wall time between ~/start and the end.
        table[controller] = {"rtf": round(result.rtf_running, 2), "rtf_with_startup": round(result.rtf, 2),
                             "status": result.status}
    return table


def analysis_time(seconds: float, out: Path) -> dict:
    from panda_bench_analysis.report import analyze
    from panda_bench_tasks.launcher import run_one

    spec = _spec("aic", out / "analysis", seconds, "inprocess")
    spec.task = "robustness"
    result = run_one(spec)
    t0 = time.perf_counter()
    from panda_bench_analysis.analysis import analyze_run, load_parameters
    from panda_bench_analysis.bag import load_bag

    run = load_bag(Path(result.bag))
    analyze_run(run, load_parameters())
    metrics_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    analyze(out / "analysis", out / "analysis-report")
    report_s = time.perf_counter() - t0
    return {"bag_sim_seconds": seconds, "load_and_metrics_s": round(metrics_s, 3),
            "full_report_with_figures_s": round(report_s, 3)}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes: check that the benchmarks run")
    parser.add_argument("--json", metavar="PATH", default=str(REPO / "perf-results" / "perf.json"),
                        help="where to write the figures (default perf-results/perf.json)")
    args = parser.parse_args(argv)
    quick = args.quick
    work = Path(tempfile.mkdtemp(prefix="panda_bench_perf_"))
    try:
        figures = {"machine": bench_physics.machine_facts(),
                   "configuration": {"control_period_s": 0.001, "physics_step_s": 0.001, "mode": "lockstep",
                                     "plant": "gaz2019", "task": TASK, "quick": quick}}
        phys = bench_physics.main(["--steps", "500" if quick else "20000"])
        figures["a_ceiling"] = phys
        duration = 0.5 if quick else 16.0
        controllers = ["joint_effort_controller", "aic"] if quick else list(CONTROLLERS)
        figures["b_inprocess_rtf"] = {"sim_seconds": duration,
                                      "per_controller": inprocess_rtf(duration, work, controllers)}
        gduration = 0.3 if quick else 10.0
        figures["c_graph_rtf"] = {"sim_seconds": gduration,
                                  "per_controller": graph_rtf(gduration, work, controllers[-1:] if quick else controllers)}
        figures["d_recorder"] = bench_recorder.run_benchmark(2.0 if quick else 600.0)
        figures["e_analysis"] = analysis_time(1.0 if quick else 60.0, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    _print_table(figures)
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(figures, indent=1, default=str))
    print(f"figures written to {out}")
    return figures


def _print_table(f: dict) -> None:
    m = f["machine"]
    print(f"\nmachine: {m}")
    print(f"configuration: {f['configuration']}")
    a = f["a_ceiling"]
    print("\n(a) ceiling")
    us = a["us_per_step"]["bare_step_simulation"]
    print(f"  bare PyBullet step: {us:.2f} µs -> {1e6 / us:,.0f} steps/s ({1e3 / us:.1f}x real time at 1 kHz)")
    for name, v in a["us_per_step"].items():
        print(f"  {name:42s} {v:8.2f} µs")
    print(f"\n(b) in-process real-time factor ({f['b_inprocess_rtf']['sim_seconds']} s sim, {TASK})")
    print(f"  {'controller':28s} {'recording':>10s} {'no recording':>13s}")
    for c, row in f["b_inprocess_rtf"]["per_controller"].items():
        print(f"  {c:28s} {row['recording']:10.2f} {row['no_recording']:13.2f}")
    print(f"\n(c) graph real-time factor, lockstep, recorder on ({f['c_graph_rtf']['sim_seconds']} s sim)")
    for c, row in f["c_graph_rtf"]["per_controller"].items():
        print(f"  {c:28s} {row['rtf']:10.2f}   (with start-up: {row['rtf_with_startup']:.2f}; {row['status']})")
    d = f["d_recorder"]
    print(f"\n(d) recorder: {d['sim_seconds']} s of 1 kHz sim, {d['messages']} messages, {d['messages_per_s']} msg/s, "
          f"dropped {d['dropped']}, RSS first/last third {d['rss_mb_first_third_mean']}/{d['rss_mb_last_third_mean']} MB "
          f"(peak {d['rss_mb_peak']} MB), bag {d['bag_mb']} MB")
    e = f["e_analysis"]
    print(f"\n(e) analysis of a {e['bag_sim_seconds']} s bag: load + metrics {e['load_and_metrics_s']} s, "
          f"full report with figures {e['full_report_with_figures_s']} s")


if __name__ == "__main__":
    main()
