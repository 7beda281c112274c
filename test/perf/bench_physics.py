#!/usr/bin/env python3
"""Cost of one physics step: bare ``pybullet.stepSimulation`` of the Panda vs ``PandaPlant.step()``, and the
same two on MuJoCo (bare ``mj_step`` of the plant's MuJoCo model, ``PandaPlant(physics="mujoco").step()``);
and of one whole plant tick (``set_effort``, ``step``, ``measure``) per scenario, so the scenario layer's
per-tick cost shows as a ratio to the plant without one (``ideal`` must cost nothing).

Usage: ``python test/perf/bench_physics.py [--steps N] [--json PATH]``. Prints a table with the
machine and the configuration; ``main(argv)`` returns the same figures as a dict. No assertions:
this measures, the unit tests judge.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import pybullet  # noqa: E402

from panda_bench_sim.contract.panda import JOINT_NAMES, READY_POSE  # noqa: E402
from panda_bench_sim.core import GRAVITY, PandaPlant, load_preset, urdf_for_preset  # noqa: E402
from panda_bench_tasks.run_model import cpu_model  # noqa: E402

WARMUP = 200


def machine_facts() -> dict:
    """CPU model, core count, Python, PyBullet and numpy versions."""
    cpu = cpu_model()
    try:
        from importlib.metadata import version

        pb_version = version("pybullet")
    except Exception:  # an unusual install without metadata: the C API version still identifies it
        pb_version = f"API {pybullet.getAPIVersion()}"
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "pybullet": pb_version,
            "numpy": np.__version__, "platform": platform.platform()}


def _time_per_call(fn, steps: int, clock=time.perf_counter_ns) -> float:
    """Mean µs per call of ``fn`` over ``steps`` calls, after a warm-up (wall clock; ``clock`` =
    time.process_time_ns gives CPU time, less sensitive to other load on the machine)."""
    for _ in range(min(WARMUP, steps)):
        fn()
    t0 = clock()
    for _ in range(steps):
        fn()
    return (clock() - t0) / steps / 1e3


def bench_bare(preset, steps: int, physics_step: float, clock=time.perf_counter_ns) -> float:
    """µs per bare stepSimulation: the Panda loaded as the plant loads it, motors disabled, no torques."""
    c = pybullet.connect(pybullet.DIRECT)
    try:
        pybullet.setGravity(0, 0, -GRAVITY, physicsClientId=c)
        pybullet.setTimeStep(physics_step, physicsClientId=c)
        body = pybullet.loadURDF(str(preset.urdf_path), useFixedBase=True, flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
                                 physicsClientId=c)
        index = {pybullet.getJointInfo(body, j, physicsClientId=c)[1].decode(): j
                 for j in range(pybullet.getNumJoints(body, physicsClientId=c))}
        joints = [index[n] for n in JOINT_NAMES]
        pybullet.setJointMotorControlArray(body, joints, pybullet.VELOCITY_CONTROL, forces=[0.0] * len(joints),
                                           physicsClientId=c)
        for j, q in zip(joints, READY_POSE):
            pybullet.resetJointState(body, j, float(q), 0.0, physicsClientId=c)
        return _time_per_call(lambda: pybullet.stepSimulation(physicsClientId=c), steps, clock)
    finally:
        pybullet.disconnect(c)


def bench_bare_mujoco(preset, steps: int, physics_step: float, clock=time.perf_counter_ns) -> float:
    """µs per bare mj_step: the Panda as the MuJoCo plant loads it (physics_mujoco.MujocoArm), from READY_POSE at
    rest, no torques: the case of :func:`bench_bare` on the other engine."""
    import mujoco  # lazy: MuJoCo's cases only

    from panda_bench_sim.physics_mujoco import MujocoArm  # lazy: MuJoCo's cases only

    path, root = urdf_for_preset(preset)
    arm = MujocoArm(path, root, physics_step, preset.urdf_path)
    arm.reset_joints(READY_POSE, np.zeros(7))
    model, data = arm.model, arm.data
    return _time_per_call(lambda: mujoco.mj_step(model, data), steps, clock)


def bench_plant(preset, steps: int, physics_step: float, gravity_compensation: bool, wrench: bool = False,
                physics: str | None = None) -> float:
    """µs per PandaPlant.step() holding READY_POSE (friction on as the preset says)."""
    with PandaPlant(preset, physics_step, gravity_compensation, physics=physics) as plant:
        plant.reset(READY_POSE)
        # Hold the pose so the state stays representative for the whole run: the plant adds g(q)
        # itself with gravity compensation, otherwise a held command of g(READY_POSE) does it.
        plant.set_effort(np.zeros(7) if gravity_compensation else plant.gravity(READY_POSE))
        if wrench:
            plant.set_wrench("panda_link7", (0.0, 0.0, 1.0))
        return _time_per_call(plant.step, steps)


TICK_SCENARIOS = (None, "ideal", "sensor_noise", "delay", "mismatch", "realistic")
TICK_ROUNDS = 7


def bench_ticks(preset, steps: int, physics_step: float) -> dict:
    """µs per control tick at 1 kHz — ``set_effort(g(q0))``, ``step()``, ``measure()`` — per scenario
    (None: a plant built without one, the code path from before scenarios). The cases run interleaved,
    ``TICK_ROUNDS`` rounds of ``steps / TICK_ROUNDS`` ticks each, and the fastest round counts: on a
    loaded machine that is the figure least disturbed by other processes."""
    from panda_bench_sim.scenario import load_scenario

    plants, ticks = {}, {}
    for name in TICK_SCENARIOS:
        plant = PandaPlant(preset, physics_step, scenario=None if name is None else load_scenario(name), seed=1,
                           control_period=physics_step)
        plant.reset(READY_POSE)
        hold = plant.gravity(READY_POSE)

        def tick(plant=plant, hold=hold):
            plant.set_effort(hold)
            plant.step()
            plant.measure()

        plants[name], ticks[name] = plant, tick
    best = dict.fromkeys(TICK_SCENARIOS, float("inf"))
    try:
        for _ in range(TICK_ROUNDS):
            for name in TICK_SCENARIOS:
                best[name] = min(best[name], _time_per_call(ticks[name], max(1, steps // TICK_ROUNDS)))
    finally:
        for plant in plants.values():
            plant.close()
    return {f"tick_{name or 'no_scenario'}": v for name, v in best.items()}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000, help="timed steps per case (default 20000)")
    parser.add_argument("--plant", default="gaz2019", help="plant preset (default gaz2019)")
    parser.add_argument("--physics-step", type=float, default=0.001, help="physics step, s (default 0.001)")
    parser.add_argument("--json", metavar="PATH", help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error("--steps must be at least 1")
    preset = load_preset(args.plant)
    config = {"plant": preset.name, "urdf": str(preset.urdf_path), "friction": preset.friction_phi is not None,
              "effort_limit": preset.effort_limit, "physics_step_s": args.physics_step, "steps": args.steps,
              "warmup": min(WARMUP, args.steps)}
    cases = {
        "bare_step_simulation": lambda: bench_bare(preset, args.steps, args.physics_step),
        "plant_step": lambda: bench_plant(preset, args.steps, args.physics_step, False),
        "plant_step_gravity_compensation": lambda: bench_plant(preset, args.steps, args.physics_step, True),
        "plant_step_gravity_compensation_wrench": lambda: bench_plant(preset, args.steps, args.physics_step, True,
                                                                      wrench=True),
        "bare_mj_step": lambda: bench_bare_mujoco(preset, args.steps, args.physics_step),
        "plant_step_mujoco": lambda: bench_plant(preset, args.steps, args.physics_step, False, physics="mujoco"),
    }
    us = {name: fn() for name, fn in cases.items()}
    us.update(bench_ticks(preset, args.steps, args.physics_step))
    result = {"machine": machine_facts(), "config": config, "us_per_step": us,
              "overhead_vs_bare": {k: v / us["bare_step_simulation"] for k, v in us.items()}}

    m = result["machine"]
    print(f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, pybullet {m['pybullet']}, "
          f"numpy {m['numpy']}")
    print(f"config:  plant {preset.name} (friction {'on' if config['friction'] else 'off'}, "
          f"{preset.effort_limit} clamp), physics step {args.physics_step * 1e3:g} ms, {args.steps} steps per case")
    result["tick_vs_no_scenario"] = {k: v / us["tick_no_scenario"] for k, v in us.items() if k.startswith("tick_")}
    print(f"{'case':<42} {'µs/step':>9} {'× bare':>7} {'steps/s':>10} {'× no scenario':>14}")
    for name, v in us.items():
        ratio = f"{result['tick_vs_no_scenario'][name]:14.3f}" if name in result["tick_vs_no_scenario"] else ""
        print(f"{name:<42} {v:9.2f} {result['overhead_vs_bare'][name]:7.2f} {1e6 / v:10.0f} {ratio}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
