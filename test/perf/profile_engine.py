#!/usr/bin/env python3
"""Where an in-process tick goes: CPU µs per 1 kHz tick, by part, for every controller.

Each part is timed on its own in a tight loop (CPU time, so other load on a shared machine
disturbs it less), on the Panda at the ready pose holding gravity, the controller following the
pick_and_place reference; the engine's own CPU time per tick (recording on) is
measured on a real run (with the time its block flushes take). The in-run step is the run's tick minus the
other parts: it holds the step itself and the loop's few Python operations (the ticks the general loop
runs, around events and pushes, included).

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
from panda_bench_sim.contract.panda import READY_POSE  # noqa: E402
from panda_bench_sim.core import PandaPlant, load_preset  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_physics  # noqa: E402

TASK = "pick_and_place"


def _cpu_us(fn, n: int) -> float:
    for _ in range(min(200, n)):
        fn()
    t0 = time.process_time_ns()
    for _ in range(n):
        fn()
    return (time.process_time_ns() - t0) / n / 1e3


def pybullet_parts(n: int) -> dict:
    """µs per call of PyBullet's three calls of a tick: the bare step (the ceiling) and, on the Panda holding
    READY_POSE, the state read and the torque write."""
    plant = PandaPlant(load_preset("gaz2019"), 0.001)
    try:
        plant.reset(READY_POSE)
        c, body, joints = plant.bullet_ids
        forces = tuple(plant.gravity(READY_POSE).tolist())
        return {
            "stepSimulation (bare: the ceiling)": bench_physics.bench_bare(load_preset("gaz2019"), n, 0.001,
                                                                           time.process_time_ns),
            "getJointStates": _cpu_us(lambda: pybullet.getJointStates(body, joints, physicsClientId=c), n),
            "setJointMotorControlArray": _cpu_us(lambda: pybullet.setJointMotorControlArray(
                body, joints, pybullet.TORQUE_CONTROL, forces=forces, physicsClientId=c), n),
        }
    finally:
        plant.close()


def compiled_tick(controller: str, n: int) -> float:
    """µs per call of the engine's compiled tick (state read, law, recording row, clamp, losses) for this
    controller's law, called through its entry point as the engine calls it, on a fixed measurement."""
    from panda_bench_sim.contract.messages import trajectory_from_msg, trajectory_to_msg
    from panda_bench_tasks import engine
    from panda_bench_tasks.task import load_task

    core, _, _ = build_controller(controller, "gaz2019", None)
    core.set_reference(trajectory_from_msg(trajectory_to_msg(load_task(TASK).trajectory)))
    plant = PandaPlant(load_preset("gaz2019"), 0.001)
    try:
        plant.reset(READY_POSE)
        q, qd, _ = plant.state()
        core.activate(0.0, q, qd)
        c, body, joints = plant.bullet_ids
        states = pybullet.getJointStates(body, joints, physicsClientId=c)
        law, (coef, ktimes, work) = core.compiled_law()
        plant_rows = plant.fast_tick_rows()
        rows, stamps = np.zeros((1000, 4, 7)), np.zeros(1000, dtype=np.int64)
        kernel = engine.compiled_tick_for(law)
        entry = engine.tick_entry(kernel, 0, 0, states, coef, ktimes, work, plant_rows, rows, stamps)
        tick = [0]

        def call():
            tick[0] += 1
            entry(tick[0] % 1000, tick[0] * 1_000_000, states, coef, ktimes, work, plant_rows, rows, stamps)

        return _cpu_us(call, n)
    finally:
        plant.close()


def engine_run(controller: str, seconds: float) -> dict:
    """CPU µs per tick of a real in-process run (recording on): the whole loop, and its block flushes."""
    from panda_bench_tasks import engine
    from panda_bench_tasks.run_model import RunSpec
    from panda_bench_tasks.runner import run_one

    flush = [0]
    real_flush = engine._Blocks.flush

    def timed_flush(self):
        t0 = time.process_time_ns()
        try:
            real_flush(self)
        finally:
            flush[0] += time.process_time_ns() - t0

    engine._Blocks.flush = timed_flush
    try:
        with tempfile.TemporaryDirectory() as out:
            r = run_one(RunSpec(controller, TASK, out=Path(out), duration=seconds, engine="inprocess", quiet=True))
    finally:
        engine._Blocks.flush = real_flush
    ticks = seconds * 1e3
    return {"tick": r.run_cpu_s * 1e6 / ticks, "flush": flush[0] / 1e3 / ticks}


def state_values_part(controller: str, n: int) -> float:
    from panda_bench_sim.contract.messages import trajectory_from_msg, trajectory_to_msg
    from panda_bench_tasks.task import load_task

    core, _, _ = build_controller(controller, "gaz2019", None)
    core.set_reference(trajectory_from_msg(trajectory_to_msg(load_task(TASK).trajectory)))
    core.activate(0.0, READY_POSE.copy(), np.zeros(7))
    core.update(0.001, READY_POSE.copy(), np.zeros(7))
    return _cpu_us(core.state_values, max(n // 10, 50)) / 10


def profile(seconds: float, n: int, controllers=None) -> dict:
    bullet = pybullet_parts(n)
    out = {}
    for controller in controllers or list(CONTROLLERS):
        engine_run(controller, 0.05)  # compiles (or loads) the compiled tick first: not a tick's cost
        run = engine_run(controller, seconds)
        parts = {"stepSimulation (in the run: tick − everything else)": 0.0,
                 "getJointStates": bullet["getJointStates"],
                 "setJointMotorControlArray": bullet["setJointMotorControlArray"],
                 "compiled tick (read, law, row, clamp, losses)": compiled_tick(controller, n),
                 "controller state_values / 10": state_values_part(controller, n),
                 "recording: block flushes (bulk CDR + MCAP)": run["flush"]}
        parts["stepSimulation (in the run: tick − everything else)"] = run["tick"] - sum(parts.values())
        out[controller] = {"us_per_tick": {k: round(v, 2) for k, v in parts.items()},
                           "tick_us_recording": round(run["tick"], 2),
                           "bare_step_us": round(bullet["stepSimulation (bare: the ceiling)"], 2),
                           "ratio_to_ceiling_cpu": round(bullet["stepSimulation (bare: the ceiling)"] / run["tick"], 3)}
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
        print(f"\n{controller}: {row['tick_us_recording']:.1f} µs CPU per tick with recording; bare step "
              f"{row['bare_step_us']:.2f} µs; bare step / tick = {row['ratio_to_ceiling_cpu']:.3f}")
        for part, us in row["us_per_tick"].items():
            print(f"  {part:48s} {us:7.2f} µs  {100 * us / row['tick_us_recording']:5.1f} %")


if __name__ == "__main__":
    main()
