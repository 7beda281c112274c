#!/usr/bin/env python3
"""CPU µs per controller ``update()`` and per ``state_values()``, each law on its own.

Each controller is built as the engine builds it (``gains.build_controller`` on the ``gaz2019``
plant), follows the pick_and_place reference (as ``profile_engine.py`` does) from the ready pose,
and is called in a tight loop timed with ``time.process_time_ns`` (CPU time, which other load on a
shared machine disturbs less than wall time); each figure is the best of ``--repeat`` loops. The
first calls (numba compilation, caches) are not timed. A bare ``stepSimulation`` of the Panda is
timed in the same run, so the figures can be read as fractions of the physics ceiling on any machine.

Usage: ``python test/perf/bench_laws.py [--calls N] [--repeat R] [--controllers NAME ...] [--json PATH]``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from bench_physics import machine_facts  # noqa: E402
from profile_engine import TASK, pybullet_parts  # noqa: E402  (importing it puts the checkout on sys.path)
from profile_engine import _cpu_us as cpu_us  # noqa: E402

#: The laws timed by default (registry name → what it is); any registry name is accepted on the command line.
LAWS = {
    "aic": "Active Inference Controller",
    "mrac": "Model Reference Adaptive Controller",
}


def following_reference(controller: str):
    """A configured, active controller following the pick_and_place reference from the ready pose."""
    from panda_bench_controllers.gains import build_controller
    from panda_bench_sim.contract.messages import trajectory_from_msg, trajectory_to_msg
    from panda_bench_sim.contract.panda import READY_POSE
    from panda_bench_tasks.task import load_task

    core, _, _ = build_controller(controller, "gaz2019", None)
    core.set_reference(trajectory_from_msg(trajectory_to_msg(load_task(TASK).trajectory)))
    core.activate(0.0, READY_POSE.copy(), np.zeros(7))
    return core


def law_costs(controller: str, calls: int, repeat: int = 3) -> dict:
    """µs CPU per ``update()`` (a 1 kHz tick of the pick_and_place reference) and per ``state_values()``,
    each the best of ``repeat`` loops (other load only ever adds time)."""
    from panda_bench_sim.contract.panda import READY_POSE

    core = following_reference(controller)
    q, qd = READY_POSE.copy(), np.zeros(7)
    tick = [0]

    def update():
        tick[0] += 1
        core.update(tick[0] * 1e-3, q, qd)

    return {"update_us": round(min(cpu_us(update, calls) for _ in range(repeat)), 3),
            "state_values_us": round(min(cpu_us(core.state_values, max(calls // 10, 50)) for _ in range(repeat)), 3)}


def bench(controllers, calls: int, repeat: int = 3) -> dict:
    ceiling = min(pybullet_parts(calls)["stepSimulation (bare: the ceiling)"] for _ in range(repeat))
    return {"machine": machine_facts(), "calls": calls, "repeat": repeat, "bare_step_simulation_us": round(ceiling, 3),
            "laws": {name: law_costs(name, calls, repeat) for name in controllers}}


def print_bench(result: dict) -> None:
    ceiling = result["bare_step_simulation_us"]
    print(f"CPU: {result['machine']['cpu']}; CPU time, best of {result['repeat']} loops of {result['calls']} "
          "update() calls (a tenth for state_values())")
    print(f"bare stepSimulation: {ceiling:.2f} µs CPU per step")
    print(f"{'controller':28s} {'update µs':>10s} {'/ step':>7s} {'state_values µs':>16s} {'/ 10 ticks':>11s}")
    for name, row in result["laws"].items():
        print(f"{name:28s} {row['update_us']:10.2f} {row['update_us'] / ceiling:7.3f} "
              f"{row['state_values_us']:16.2f} {row['state_values_us'] / 10:11.2f}")


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20000, help="timed calls of update() (default 20000; "
                        "state_values() gets a tenth)")
    parser.add_argument("--repeat", type=int, default=3, help="loops per figure, the best is kept (default 3)")
    parser.add_argument("--controllers", nargs="+", default=list(LAWS), metavar="NAME",
                        help=f"controllers to time (default: {' '.join(LAWS)})")
    parser.add_argument("--json", metavar="PATH", help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    result = bench(args.controllers, args.calls, args.repeat)
    print_bench(result)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main()
