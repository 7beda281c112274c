#!/usr/bin/env python3
"""Where an in-process tick goes: CPU µs per 1 kHz tick, by part, for every controller.

Each part is timed on its own in a tight loop (CPU time, so other load on a shared machine
disturbs it less), on the Panda at the ready pose holding gravity, the controller following the
pick_and_place reference; the engine's own CPU time per tick (with and without recording) is
measured on a real run of the same length. "loop and the rest" is the engine's tick minus the sum of
the parts: the engine's Python bookkeeping (task and disturbance schedules, calls, checks).

Usage: ``python test/perf/profile_engine.py [--seconds S] [--steps N] [--json PATH]``.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import pybullet  # noqa: E402

from panda_bench_controllers.gains import build_controller  # noqa: E402
from panda_bench_controllers.registry import CONTROLLERS  # noqa: E402
from panda_bench_sim.core import PandaPlant, load_preset  # noqa: E402
from panda_bench_sim.panda import READY_POSE  # noqa: E402

TASK = "pick_and_place"


def _cpu_us(fn, n: int) -> float:
    for _ in range(min(200, n)):
        fn()
    t0 = time.process_time_ns()
    for _ in range(n):
        fn()
    return (time.process_time_ns() - t0) / n / 1e3


def plant_parts(n: int) -> dict:
    """µs per physics step: the bare step, PyBullet's state read and torque write, the plant's own Python."""
    plant = PandaPlant(load_preset("gaz2019"), 0.001)
    try:
        plant.reset(READY_POSE)
        tau = plant.gravity(READY_POSE)
        plant.set_effort(tau)
        c, body, joints = plant._client, plant._body, plant._joints
        forces = [0.0] * 7  # torques add up until the next step: time the call with zeros
        parts = {
            "stepSimulation (the ceiling)": _cpu_us(lambda: pybullet.stepSimulation(physicsClientId=c), n),
            "getJointStates": _cpu_us(lambda: pybullet.getJointStates(body, joints, physicsClientId=c), n),
            "setJointMotorControlArray": _cpu_us(lambda: pybullet.setJointMotorControlArray(
                body, joints, pybullet.TORQUE_CONTROL, forces=forces, physicsClientId=c), n),
        }
        plant.reset(READY_POSE)
        plant.set_effort(tau)
        step = _cpu_us(plant.step, n)
        parts["plant: losses, state arrays, divergence check"] = step - sum(parts.values())
        parts["plant.set_effort (copy, checks, clamp)"] = _cpu_us(lambda: plant.set_effort(tau), n)
        parts["plant.state (three copies)"] = _cpu_us(plant.state, n)
        return parts
    finally:
        plant.close()


def controller_parts(controller: str, n: int) -> dict:
    """µs per tick of the controller's update and (every 10th tick) its diagnostics."""
    from panda_bench_controllers.trajectory import trajectory_from_msg
    from panda_bench_sim.ros_io import trajectory_to_msg
    from panda_bench_tasks.task import load_task

    core, _, _ = build_controller(controller, "gaz2019", None)
    core.set_reference(trajectory_from_msg(trajectory_to_msg(load_task(TASK).trajectory)))
    q, qd = READY_POSE.copy(), np.zeros(7)
    core.activate(0.0, q, qd)
    tick = [0]

    def update():
        tick[0] += 1
        core.update(tick[0] * 1e-3, q, qd)

    return {"controller update": _cpu_us(update, n),
            "controller state_values / 10": _cpu_us(core.state_values, max(n // 10, 50)) / 10}


def engine_tick(controller: str, seconds: float, record: bool) -> float:
    """CPU µs per tick of the in-process engine's loop on a real run."""
    from panda_bench_tasks.launcher import RunSpec, run_one

    with tempfile.TemporaryDirectory() as out:
        r = run_one(RunSpec(controller, TASK, out=Path(out), duration=seconds, engine="inprocess", record=record,
                            quiet=True))
    return r.run_cpu_s / (seconds * 1e3) * 1e6


def profile(seconds: float, n: int, controllers=None) -> dict:
    plant = plant_parts(n)
    out = {}
    for controller in controllers or list(CONTROLLERS):
        parts = dict(plant)
        parts.update(controller_parts(controller, n))
        with_rec, without = engine_tick(controller, seconds, True), engine_tick(controller, seconds, False)
        parts["recording (blocks: arrays, bulk CDR + MCAP)"] = with_rec - without
        parts["loop and the rest"] = with_rec - sum(parts.values())
        out[controller] = {"us_per_tick": {k: round(v, 2) for k, v in parts.items()},
                           "tick_us_recording": round(with_rec, 2), "tick_us_no_recording": round(without, 2),
                           "ratio_to_ceiling_cpu": round(plant["stepSimulation (the ceiling)"] / with_rec, 3)}
    return out


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="sim seconds of each engine run (default 5)")
    parser.add_argument("--steps", type=int, default=5000, help="calls per timed part (default 5000)")
    parser.add_argument("--json", metavar="PATH", help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    result = profile(args.seconds, args.steps)
    print_profile(result)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    return result


def print_profile(result: dict) -> None:
    for controller, row in result.items():
        print(f"\n{controller}: {row['tick_us_recording']:.1f} µs CPU per tick with recording "
              f"({row['tick_us_no_recording']:.1f} without); bare step / tick = {row['ratio_to_ceiling_cpu']:.3f}")
        for part, us in row["us_per_tick"].items():
            print(f"  {part:48s} {us:7.2f} µs  {100 * us / row['tick_us_recording']:5.1f} %")


if __name__ == "__main__":
    main()
