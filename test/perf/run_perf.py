#!/usr/bin/env python3
"""``make perf``: the speed figures of every engine in one table, plus JSON.

(a) ceiling: bare PyBullet steps per second of the Panda model;
(b) per engine and controller at 1 kHz, lockstep: the real-time factor and its ratio to the bare-step
    ceiling measured right before that run (so the ratio holds across machines and load);
    inprocess with and without recording, composed and graph with the recorder on;
(c) the suite's wall time with each engine (the paper study, ``panda-bench suite --engine E``);
(d) recorder throughput and memory over a long sim-time run;
(e) analysis time of a 60 s bag;
(f) the in-process tick by part (CPU µs per tick; test/perf/profile_engine.py);
(g) what ``--live`` costs per tick, unwatched and with one Foxglove client (test/perf/bench_live.py);
(h) the ``realistic`` in-process loop's ratio to the bare-step ceiling per controller, the general loop
    against the compiled tick (test/perf/bench_realistic.py);
(i) one command's cost besides its run: ``--help``, and ``run``'s start-up plus close against the bare
    steps of a 28 s run (test/perf/bench_startup.py);
(j) a 14-run study (--jobs 1, in process, bags): wall over the sum of its engine loops, the sim time it
    delivers against the bare-step ceiling, and its report (``panda-bench analyze``: wall, CPU, peak RSS of
    the largest process and of the process tree, report.html size, each against its target;
    test/perf/bench_report.py);
(k) a 10-trial tuning on ``fair``: wall over the sum of its runs' loops (test/perf/bench_pipeline.py);
(l) with ``--report-results DIR``, the report of an existing folder, e.g. the 140-run ``robustness_mc``
    study (opt-in: making it takes several minutes on 2 cores).

Usage: ``python test/perf/run_perf.py [--quick] [--json PATH] [--suite-duration S] [--suite-engines E ...]
[--report-results DIR]``.
``--quick`` shrinks every size so the test suite can check that the scripts work (its figures mean
nothing). Each figure comes with the machine and the configuration that produced it.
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

import bench_live  # noqa: E402
import bench_physics  # noqa: E402
import bench_pipeline  # noqa: E402
import bench_realistic  # noqa: E402
import bench_recorder  # noqa: E402
import bench_report  # noqa: E402
import bench_startup  # noqa: E402
import profile_engine  # noqa: E402

from panda_bench_controllers.registry import CONTROLLERS  # noqa: E402

TASK = "pick_and_place"


ENGINES = ("inprocess", "composed", "graph")
CEILING_STEPS = 3000  # ~0.1 s of bare steps right before each run: the ceiling under the same load


def _spec(controller: str, out: Path, duration: float, engine: str, record: bool = True):
    from panda_bench_tasks.run_model import RunSpec

    return RunSpec(controller, TASK, out=out, duration=duration, engine=engine, record=record, quiet=True)


def ceiling_rtf(steps: int = CEILING_STEPS, clock=time.perf_counter_ns) -> float:
    """Real-time factor of bare stepSimulation at 1 ms physics, measured now (wall clock, or CPU time
    with ``clock=time.process_time_ns``)."""
    us = bench_physics.bench_bare(bench_physics.load_preset("gaz2019"), steps, 0.001, clock)
    return 1e3 / us


def engine_rtf(engine: str, duration: float, out: Path, controllers, record: bool = True) -> dict:
    """Per controller: the run's real-time factor (stepping only, no process start-up) and its ratio to
    the bare-step ceiling measured just before it."""
    from panda_bench_tasks.runner import run_one

    table = {}
    for controller in controllers:
        if engine == "inprocess":  # compile (or load) the compiled tick first: a one-off, not the run's speed
            run_one(_spec(controller, out / "warm-up", 0.05, engine, record))
        spec = _spec(controller, out / f"{engine}-{int(record)}", duration, engine, record)
        ceiling = ceiling_rtf()
        ceiling_cpu = ceiling_rtf(clock=time.process_time_ns) if engine == "inprocess" else None
        result = run_one(spec)
        rtf = result.rtf_running
        row = {"rtf": round(rtf, 2), "ceiling_rtf": round(ceiling, 1), "ratio_to_ceiling": round(rtf / ceiling, 3),
               "rtf_with_startup": round(result.rtf, 2), "status": result.status}
        if ceiling_cpu and result.run_cpu_s > 0:
            # One process: the same ratio in CPU time, which other load on a shared machine disturbs less.
            rtf_cpu = result.sim_time_s / result.run_cpu_s
            row.update(rtf_cpu=round(rtf_cpu, 2), ceiling_rtf_cpu=round(ceiling_cpu, 1),
                       ratio_to_ceiling_cpu=round(rtf_cpu / ceiling_cpu, 3))
        table[controller] = row
    return table


def suite_wall_time(engine: str, out: Path, duration: float | None, controllers=None) -> dict:
    """Wall time of the paper study (what `make bench` runs) with one engine, sequential runs, no report."""
    from panda_bench_tasks.study import SUITE_STUDY, load_study, override, run_study

    study = override(load_study(SUITE_STUDY), controllers=controllers)
    t0 = time.perf_counter()
    outcome = run_study(study, out / f"suite-{engine}", jobs=1, quiet=True, duration=duration, engine=engine)
    wall = time.perf_counter() - t0
    sim = sum(r.sim_time_s for r in outcome.results)
    return {"runs": len(outcome.results), "sim_seconds": round(sim, 1), "wall_s": round(wall, 1),
            "failed": sum(r.status != "completed" for r in outcome.results)}


def analysis_time(seconds: float, out: Path) -> dict:
    from panda_bench_analysis.report import analyze
    from panda_bench_tasks.runner import run_one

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
    parser.add_argument("--suite-duration", type=float, default=None,
                        help="sim seconds per suite run (default: each task's own length, as make bench)")
    parser.add_argument("--suite-engines", nargs="*", choices=ENGINES, default=None,
                        help="engines whose suite wall time is measured (default: all; none: skip)")
    parser.add_argument("--skip-recorder", action="store_true", help="skip (d), the 600 s recorder benchmark")
    parser.add_argument("--report-results", type=Path, default=None, metavar="DIR",
                        help="(j) also the report of this results folder, e.g. the 140-run robustness_mc study")
    args = parser.parse_args(argv)
    quick = args.quick
    work = Path(tempfile.mkdtemp(prefix="panda_bench_perf_"))
    try:
        figures = {"machine": bench_physics.machine_facts(), "load_average_at_start": _load(),
                   "configuration": {"control_period_s": 0.001, "physics_step_s": 0.001, "mode": "lockstep",
                                     "plant": "gaz2019", "task": TASK, "quick": quick}}
        phys = bench_physics.main(["--steps", "500" if quick else "20000"])
        figures["a_ceiling"] = phys
        controllers = ["joint_effort_controller", "aic"] if quick else list(CONTROLLERS)
        durations = {"inprocess": 0.5 if quick else 16.0, "composed": 0.3 if quick else 10.0,
                     "graph": 0.3 if quick else 10.0}
        engines = {}
        engines["inprocess"] = engine_rtf("inprocess", durations["inprocess"], work, controllers)
        engines["inprocess_no_recording"] = engine_rtf("inprocess", durations["inprocess"], work, controllers,
                                                       record=False)
        for engine in ("composed", "graph"):
            engines[engine] = engine_rtf(engine, durations[engine], work, controllers[-1:] if quick else controllers)
        figures["b_engines"] = {"sim_seconds": durations, "per_engine": engines}
        suite_engines = args.suite_engines
        if suite_engines is None:  # the quick check exercises the same code on the two fast engines
            suite_engines = ("inprocess", "composed") if quick else ENGINES
        suite_duration = 0.2 if quick else args.suite_duration
        figures["c_suite"] = {"sim_seconds_per_run": suite_duration or "task length",
                              "per_engine": {e: suite_wall_time(e, work, suite_duration,
                                                                controllers[-1:] if quick else None)
                                             for e in suite_engines}}
        if args.skip_recorder:
            figures["d_recorder"] = {"skipped": "--skip-recorder"}
        else:
            try:
                figures["d_recorder"] = bench_recorder.run_benchmark(2.0 if quick else 600.0)
            except Exception as exc:  # noqa: BLE001 - a failed benchmark is a figure too; the others still count
                figures["d_recorder"] = {"error": f"{type(exc).__name__}: {exc}"}
        figures["e_analysis"] = analysis_time(1.0 if quick else 60.0, work)
        figures["f_inprocess_profile"] = profile_engine.profile(0.2 if quick else 3.0, 200 if quick else 3000,
                                                                controllers)
        figures["g_live"] = bench_live.measure(0.5 if quick else 10.0, 1 if quick else 5)
        figures["h_realistic"] = bench_realistic.measure(0.3 if quick else 10.0, 1 if quick else 3,
                                                         controllers=controllers)
        # the same loops on MuJoCo, against MuJoCo's own bare-step ceiling
        figures["h_realistic_mujoco"] = bench_realistic.measure(0.3 if quick else 10.0, 1 if quick else 3,
                                                                controllers=controllers, physics="mujoco")
        figures["i_startup"] = bench_startup.measure(0.3 if quick else 2.0, 1 if quick else 3)
        figures["jk_pipeline"] = bench_pipeline.measure(quick)
        if args.report_results is not None:
            figures["l_report_results"] = bench_report.measure(results=args.report_results, work=work / "report")
        figures["load_average_at_end"] = _load()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    _print_table(figures)
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(figures, indent=1, default=str))
    print(f"figures written to {out}")
    return figures


def _load() -> list[float]:
    import os

    return [round(x, 2) for x in os.getloadavg()]


def _print_table(f: dict) -> None:
    m = f["machine"]
    print(f"\nmachine: {m}")
    print(f"load average (1, 5, 15 min) at start {f['load_average_at_start']}, at end {f['load_average_at_end']}")
    print(f"configuration: {f['configuration']}")
    a = f["a_ceiling"]
    print("\n(a) ceiling")
    us = a["us_per_step"]["bare_step_simulation"]
    print(f"  bare PyBullet step: {us:.2f} µs -> {1e6 / us:,.0f} steps/s ({1e3 / us:.1f}x real time at 1 kHz)")
    mj = a["us_per_step"].get("bare_mj_step")
    if mj:  # the MuJoCo ceiling beside PyBullet's (docs/design.md, Physics engines)
        print(f"  bare MuJoCo step:   {mj:.2f} µs -> {1e6 / mj:,.0f} steps/s ({1e3 / mj:.1f}x real time at 1 kHz); "
              f"MuJoCo/PyBullet ceiling ratio {us / mj:.2f}")
    for name, v in a["us_per_step"].items():
        print(f"  {name:42s} {v:8.2f} µs")
    b = f["b_engines"]
    print(f"\n(b) real-time factor per engine ({TASK}, sim seconds {b['sim_seconds']}); ceiling = bare-step "
          f"real-time factor measured right before each run")
    print(f"  {'engine':24s} {'controller':28s} {'rtf':>7s} {'ceiling':>8s} {'ratio':>6s} {'with start-up':>14s}")
    for engine, rows in b["per_engine"].items():
        for c, row in rows.items():
            cpu = (f"  CPU time: rtf {row['rtf_cpu']:.2f}, ceiling {row['ceiling_rtf_cpu']:.1f}, "
                   f"ratio {row['ratio_to_ceiling_cpu']:.3f}") if "rtf_cpu" in row else ""
            print(f"  {engine:24s} {c:28s} {row['rtf']:7.2f} {row['ceiling_rtf']:8.1f} {row['ratio_to_ceiling']:6.3f} "
                  f"{row['rtf_with_startup']:14.2f}  {row['status']}{cpu}")
    c = f["c_suite"]
    print(f"\n(c) suite wall time (paper study, sequential, sim seconds per run: {c['sim_seconds_per_run']})")
    for engine, row in c["per_engine"].items():
        print(f"  {engine:12s} {row['runs']} runs, {row['sim_seconds']} s sim, wall {row['wall_s']} s, "
              f"failed {row['failed']}")
    d = f["d_recorder"]
    if "messages" not in d:
        print(f"\n(d) recorder: {d}")
    else:
        print(f"\n(d) recorder: {d['sim_seconds']} s of 1 kHz sim, {d['messages']} messages, {d['messages_per_s']} "
              f"msg/s, dropped {d['dropped']}, RSS first/last third {d['rss_mb_first_third_mean']}/"
              f"{d['rss_mb_last_third_mean']} MB (peak {d['rss_mb_peak']} MB), bag {d['bag_mb']} MB, waited for the "
              f"recorder {d['waits_for_recorder']} times ({d['waited_s']} s)" + (f", STALLED: {d['stalled']}"
                                                                                  if d["stalled"] else ""))
    e = f["e_analysis"]
    print(f"\n(e) analysis of a {e['bag_sim_seconds']} s bag: load + metrics {e['load_and_metrics_s']} s, "
          f"full report with figures {e['full_report_with_figures_s']} s")
    print("\n(f) in-process tick by part, CPU µs per tick (test/perf/profile_engine.py)")
    profile_engine.print_profile(f["f_inprocess_profile"])
    bench_live.print_figures(f["g_live"])
    bench_realistic.print_figures(f["h_realistic"])
    bench_realistic.print_figures(f["h_realistic_mujoco"])
    bench_startup.print_figures(f["i_startup"])
    bench_pipeline.print_figures(f["jk_pipeline"])
    if "l_report_results" in f:
        bench_report.print_figures(f["l_report_results"], "(l)")


if __name__ == "__main__":
    main()
