#!/usr/bin/env python3
"""The ``realistic`` in-process loop against the bare-step ceiling, per built-in controller: the general Python
loop (every tick through the plant's and the scenario runtimes' numpy code) and the compiled tick (the sensor
model, the actuation and the fci interface inside the law's compiled tick).

Each run: ``pick_and_place`` on ``realistic`` (fci, noise, quantization, velocity estimate, rate limit,
mismatch), lockstep 1 kHz, recording on, after a warm-up run (numba cache); right before and right after
it the bare ``stepSimulation`` ceiling under the same load (as test/perf/run_perf.py's ``ceiling_rtf``,
averaged), so the ratio holds across machines. Wall-clock and CPU-time ratios (CPU time is less disturbed
by other load), the median of ``--repeat`` runs; ``compiled`` says what share of the ticks the compiled
tick ran.

Usage: ``python test/perf/bench_realistic.py [--duration S] [--repeat N] [--scenario NAME]
[--controllers C ...] [--json PATH]``. No assertions: this measures, the unit tests judge.
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
for p in (str(REPO), str(REPO / "test" / "perf")):
    if p not in sys.path:
        sys.path.insert(0, p)

import bench_physics  # noqa: E402

from panda_bench_controllers.registry import CONTROLLERS  # noqa: E402
from panda_bench_tasks import engine  # noqa: E402
from panda_bench_tasks.run_model import RunSpec  # noqa: E402
from panda_bench_tasks.runner import run_one  # noqa: E402

TASK = "pick_and_place"
PATHS = ("general", "compiled")
CEILING_STEPS = 3000  # ~0.05 s of bare steps right before each run


def ceiling(clock, physics: str = "pybullet") -> float:
    """Real-time factor of the engine's bare step (stepSimulation, mj_step) at 1 ms physics, measured now on
    ``clock``: each engine's loop is measured against its own ceiling."""
    bare = bench_physics.bench_bare_mujoco if physics == "mujoco" else bench_physics.bench_bare
    return 1e3 / bare(bench_physics.load_preset("gaz2019"), CEILING_STEPS, 0.001, clock)


def one_run(controller: str, scenario: str, path: str, duration: float, out: Path, name: str,
            physics: str = "pybullet") -> dict:
    """One run of ``controller`` on ``scenario`` through ``path`` (the general loop only, or the compiled tick
    where it applies) on ``physics``, with its ceilings; the ratios."""
    real_for_run = engine._FastTicks.for_run
    if path == "general":
        engine._FastTicks.for_run = classmethod(lambda *a: None)
    try:
        before = ceiling(time.perf_counter_ns, physics), ceiling(time.process_time_ns, physics)
        r = run_one(RunSpec(controller, TASK, out=out, name=name, duration=duration, scenario=scenario,
                            engine="inprocess", quiet=True, physics=physics))
        after = ceiling(time.perf_counter_ns, physics), ceiling(time.process_time_ns, physics)
    finally:
        engine._FastTicks.for_run = real_for_run
    # The ceiling right before and right after the run, averaged: load that drifts during the run moves both.
    wall_ceiling, cpu_ceiling = (before[0] + after[0]) / 2, (before[1] + after[1]) / 2
    ticks = round(r.sim_time_s * 1e3)
    rtf_cpu = r.sim_time_s / r.run_cpu_s if r.run_cpu_s > 0 else 0.0
    return {"ratio_to_ceiling": r.rtf_running / wall_ceiling, "ratio_to_ceiling_cpu": rtf_cpu / cpu_ceiling,
            "rtf": r.rtf_running, "ceiling_rtf": wall_ceiling, "cpu_us_per_tick": r.run_cpu_s * 1e6 / max(ticks, 1),
            "compiled_share": r.compiled_ticks / max(ticks, 1), "completed": float(r.status == "completed")}


def measure(duration: float = 10.0, repeat: int = 3, scenario: str = "realistic", controllers=None,
            physics: str = "pybullet") -> dict:
    work = Path(tempfile.mkdtemp(prefix="panda_bench_realistic_"))
    table = {}
    try:
        for controller in controllers or list(CONTROLLERS):
            table[controller] = {}
            for path in PATHS:  # warm-up: the compiled tick loaded (or compiled) before it is timed
                one_run(controller, scenario, path, 0.05, work, f"{controller}-{path}-warm-up", physics)
            runs = {path: [] for path in PATHS}
            for k in range(repeat):  # the two paths alternate, so slow load changes touch both alike
                for path in PATHS:
                    runs[path].append(one_run(controller, scenario, path, duration, work, f"{controller}-{path}-{k}",
                                              physics))
            for path in PATHS:
                table[controller][path] = {key: round(statistics.median(r[key] for r in runs[path]), 3)
                                           for key in runs[path][0]}
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return {"machine": bench_physics.machine_facts(),
            "run": f"{TASK} on {scenario}, {physics}, {duration:g} s sim, inprocess, lockstep 1 kHz, recording",
            "physics": physics,
            "repeat": repeat, "per_controller": table}


def print_figures(figures: dict) -> None:
    print(f"\n(h) {figures['run']}: ratio to the engine's bare-step ceiling, general loop vs compiled tick; "
          f"median of {figures['repeat']}")
    print(f"  {'controller':28s} {'general':>8s} {'compiled':>9s} {'CPU general':>12s} {'CPU compiled':>13s} "
          f"{'µs/tick':>16s} {'compiled ticks':>15s}")
    for controller, row in figures["per_controller"].items():
        g, c = row["general"], row["compiled"]
        print(f"  {controller:28s} {g['ratio_to_ceiling']:8.3f} {c['ratio_to_ceiling']:9.3f} "
              f"{g['ratio_to_ceiling_cpu']:12.3f} {c['ratio_to_ceiling_cpu']:13.3f} "
              f"{g['cpu_us_per_tick']:7.1f} -> {c['cpu_us_per_tick']:5.1f} {c['compiled_share']:15.1%}"
              + ("" if c["completed"] and g["completed"] else "  (run failed)"))


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="sim seconds per run (default 10)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per path and controller (default 3; the median)")
    parser.add_argument("--scenario", default="realistic", help="the scenario (default realistic)")
    parser.add_argument("--controllers", nargs="*", default=None, help="built-ins to run (default: all)")
    parser.add_argument("--physics", choices=("pybullet", "mujoco"), default="pybullet",
                        help="the engine, measured against its own bare-step ceiling (default pybullet)")
    parser.add_argument("--json", metavar="PATH", default=None, help="also write the figures here")
    args = parser.parse_args(argv)
    figures = measure(args.duration, args.repeat, args.scenario, args.controllers, args.physics)
    print(f"machine: {figures['machine']}")
    print_figures(figures)
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1))
    return figures


if __name__ == "__main__":
    main()
