#!/usr/bin/env python3
"""CPU cost of the model-based laws: µs per ``update()`` of the effort (feedforward + PD), computed-torque
and joint-impedance controllers while they follow a quintic P1 → P2 move, and µs per call of the nominal
model's queries (inverse dynamics, mass matrix) from Python and, where it exists, of the compiled
``inverse_dynamics_into`` from inside a compiled loop.

Usage: ``python test/perf/bench_model.py [--ticks N] [--plant NAME] [--json PATH]``. CPU time
(time.process_time_ns), so other load on the machine matters less; the same script on an older checkout
gives the "before" figures (it uses only the public API there). No assertions: this measures, the unit
tests judge.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from panda_bench_controllers.gains import build_controller  # noqa: E402
from panda_bench_controllers.trajectory import quintic_move  # noqa: E402
from panda_bench_sim.core import nominal_model  # noqa: E402
from panda_bench_sim.panda import P1_LEFT_BIN, P2_PLACE  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_physics import machine_facts  # noqa: E402
from profile_engine import _cpu_us  # noqa: E402

CONTROLLERS = ("joint_effort_controller", "computed_torque_controller", "joint_impedance_controller")
H = 0.001


def update_cost(controller: str, plant: str, ticks: int) -> float:
    """µs CPU per update() along a 2 s quintic move (states near the reference, as in a run)."""
    core, _, _ = build_controller(controller, plant)
    traj = quintic_move(0.0, 2.0, P1_LEFT_BIN, P2_PLACE)
    ts = np.arange(ticks) * H % 2.0
    states = [(q + 1e-3, qd) for q, qd, _ in zip(*traj.sample_many(ts))]
    core.set_reference(traj)
    core.activate(0.0, P1_LEFT_BIN, np.zeros(7))
    k = 0

    def tick():
        nonlocal k
        q, qd = states[k % ticks]
        core.update(ts[k % ticks], q, qd)
        k += 1

    us = _cpu_us(tick, ticks)
    core.state_values()  # exercised once, as the engine does every 10 ticks
    return us


def model_costs(plant: str, calls: int) -> dict:
    model = nominal_model(plant)
    rng = np.random.default_rng(0)
    q, qd, qdd = P2_PLACE + rng.uniform(-0.1, 0.1, 7), rng.uniform(-1, 1, 7), rng.uniform(-5, 5, 7)
    out = {"inverse_dynamics_python_us": _cpu_us(lambda: model.inverse_dynamics(q, qd, qdd), calls),
           "mass_matrix_python_us": _cpu_us(lambda: model.mass_matrix(q), calls)}
    try:
        from numba import njit

        from panda_bench_sim.dynamics import inverse_dynamics_into
    except ImportError:  # a checkout before the compiled dynamics
        out["inverse_dynamics_in_kernel_us"] = None
        return out

    @njit
    def loop(model_arrays, q, qd, qdd, n):
        tau = np.empty(7)
        for _ in range(n):
            q[0] += 1e-12  # a new state every call
            inverse_dynamics_into(model_arrays, q, qd, qdd, tau, True)
        return tau

    arrays = model.kernel_arrays
    loop(arrays, q.copy(), qd, qdd, 10)
    n = calls * 20
    t0 = time.process_time_ns()
    loop(arrays, q.copy(), qd, qdd, n)
    out["inverse_dynamics_in_kernel_us"] = (time.process_time_ns() - t0) / n / 1e3
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ticks", type=int, default=20000, help="update() calls per controller (default 20000)")
    ap.add_argument("--plant", default="gaz2019", help="plant preset of the nominal model (default gaz2019)")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    result = {"machine": machine_facts(), "plant": args.plant, "ticks": args.ticks, "repo": str(REPO),
              "update_us": {c: update_cost(c, args.plant, args.ticks) for c in CONTROLLERS},
              "model": model_costs(args.plant, args.ticks)}
    print(f"CPU: {result['machine']['cpu']}  ({args.plant}, {args.ticks} calls each, CPU time, {REPO})")
    for c, us in result["update_us"].items():
        print(f"  {c + '.update()':<40} {us:8.2f} µs")
    for key, us in result["model"].items():
        print(f"  {key.removesuffix('_us'):<40} " + ("     n/a" if us is None else f"{us:8.2f} µs"))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
