#!/usr/bin/env python3
"""Where a compiled in-process tick's time goes, against the bare-step ceiling: the budget behind row (h).

One run per controller (``pick_and_place`` on ``--scenario``, lockstep 1 kHz, recording, after a warm-up run),
its three PyBullet calls and its compiled tick each timed by a wrapper (so the parts add up to more than the
unwrapped run, by the wrappers' own cost, about 0.1 µs a call), then the same run unwrapped for the tick's real
time. The compiled tick's call cost (unboxing getJointStates' nested tuples and the arrays, boxing the returned
torques) is a compiled stub of the same signature called with the run's last arguments.

Printed per controller, in µs per tick and as a share of twice the bare step (the tick that (h)'s 0.5 allows):
the bare step, stepSimulation, getJointStates, setJointMotorControlArray, the compiled tick (its call apart),
and the rest (the Python loop, the bag's blocks, the segments' noise blocks, the general loop's event ticks).

Usage: ``python test/perf/bench_tick.py [--scenario NAME] [--duration S] [--controllers C ...]``. No
assertions: this measures, the unit tests judge.
"""
from __future__ import annotations

import argparse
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
import pybullet  # noqa: E402
from numba import njit, typeof  # noqa: E402

from panda_bench_controllers.registry import CONTROLLERS  # noqa: E402
from panda_bench_tasks import engine  # noqa: E402
from panda_bench_tasks.run_model import RunSpec  # noqa: E402
from panda_bench_tasks.runner import run_one  # noqa: E402

TASK = "pick_and_place"
CALLS = ("stepSimulation", "getJointStates", "setJointMotorControlArray")
STUB_CALLS = 20000


@njit
def _stub_plain(i, t_ns, states, coef, ktimes, work, plant_rows, rows, stamps):
    return 0, engine.NO_TORQUES


@njit
def _stub_scenario(i, t_ns, states, coef, ktimes, work, plant_rows, rows, stamps, runtime, counts, noise, truth):
    return 0, engine.NO_TORQUES


def _timed(fn, key: str, spent: dict):
    clock = time.perf_counter_ns

    def wrapper(*args, **kwargs):
        t0 = clock()
        out = fn(*args, **kwargs)
        spent[key] += clock() - t0
        return out
    return wrapper


def _call_cost(args: tuple) -> float:
    """µs per call of a compiled stub with the tick's signature, on the tick's own last arguments."""
    stub = _stub_plain if len(args) == 9 else _stub_scenario
    signature = tuple(typeof(a) for a in args)
    stub.compile(signature)
    entry = stub.overloads[signature].entry_point
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter_ns()
        for _ in range(STUB_CALLS):
            entry(*args)
        best = min(best, (time.perf_counter_ns() - t0) / STUB_CALLS / 1e3)
    return best


def breakdown(controller: str, scenario: str, duration: float, out: Path) -> dict:
    """One controller's tick, in µs: the bare step, each part, the tick unwrapped."""
    spec = dict(out=out, duration=duration, scenario=scenario, engine="inprocess", quiet=True)
    run_one(RunSpec(controller, TASK, name=f"{controller}-warm-up", **{**spec, "duration": 0.05}))
    bare = bench_physics.bench_bare(bench_physics.load_preset("gaz2019"), 3000, 0.001)
    plain = run_one(RunSpec(controller, TASK, name=f"{controller}-plain", **spec))
    spent = dict.fromkeys((*CALLS, "compiled"), 0)
    last: dict = {}
    originals = {name: getattr(pybullet, name) for name in CALLS}
    real_entry = engine.tick_entry

    def timed_entry(tick, *args):
        entry = real_entry(tick, *args)

        def call(*a):
            last["args"] = a
            return timed_tick(*a)
        timed_tick = _timed(entry, "compiled", spent)
        return call

    try:
        for name in CALLS:
            setattr(pybullet, name, _timed(originals[name], name, spent))
        engine.tick_entry = timed_entry
        wrapped = run_one(RunSpec(controller, TASK, name=f"{controller}-timed", **spec))
    finally:
        for name, fn in originals.items():
            setattr(pybullet, name, fn)
        engine.tick_entry = real_entry
    ticks = round(wrapped.sim_time_s * 1e3)
    parts = {name: spent[name] / ticks / 1e3 for name in spent}
    call = _call_cost(last["args"]) if "args" in last else 0.0
    tick_us = 1e3 / plain.rtf_running
    return {"bare": bare, "tick": tick_us, **parts, "tick_call": call,
            "rest": tick_us - sum(parts.values()), "compiled_share": wrapped.compiled_ticks / max(ticks, 1)}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="realistic", help="the scenario (default realistic)")
    parser.add_argument("--duration", type=float, default=10.0, help="sim seconds per run (default 10)")
    parser.add_argument("--controllers", nargs="*", default=None, help="built-ins to run (default: all)")
    args = parser.parse_args(argv)
    out = Path(tempfile.mkdtemp(prefix="panda_bench_tick_"))
    try:
        rows = {c: breakdown(c, args.scenario, args.duration, out) for c in args.controllers or list(CONTROLLERS)}
    finally:
        shutil.rmtree(out, ignore_errors=True)
    print(f"machine: {bench_physics.machine_facts()}")
    print(f"\n{TASK} on {args.scenario}, {args.duration:g} s sim, in process, recording: µs per tick (share of the "
          f"tick (h) allows, twice the bare step)")
    head = ("bare", "tick", "ratio", "step", "getJointStates", "setJointMotor", "compiled", "(its call)", "rest")
    print("  " + f"{'controller':28s}" + "".join(f"{h:>15s}" for h in head))
    for controller, r in rows.items():
        budget = 2.0 * r["bare"]
        cells = [f"{r['bare']:.2f}", f"{r['tick']:.2f}", f"{r['bare'] / r['tick']:.3f}"]
        cells += [f"{r[k]:.2f} ({r[k] / budget:.0%})" for k in (*CALLS, "compiled", "tick_call", "rest")]
        print("  " + f"{controller:28s}" + "".join(f"{c:>15s}" for c in cells)
              + ("" if r["compiled_share"] > 0.99 else f"  compiled {r['compiled_share']:.0%} of ticks"))
    return rows


if __name__ == "__main__":
    main()
