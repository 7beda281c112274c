#!/usr/bin/env python3
"""CPU cost of the model-based laws and of the nominal model: µs per ``update()`` (and per
``state_values()``) of the effort (feedforward + PD), computed-torque and joint-impedance controllers
following the pick_and_place reference (``bench_laws.py``'s loop, with the bare stepSimulation of the
same run), and µs per call of the model's queries (inverse dynamics, mass matrix) from Python and, where
it exists, of the compiled ``inverse_dynamics_into`` from inside a compiled loop.

Usage: ``python test/perf/bench_model.py [--calls N] [--repeat R] [--plant NAME] [--json PATH]``. CPU
time (time.process_time_ns), each figure the best of R loops (other load only ever adds time); the same
script on an older checkout gives the "before" figures (it uses only the public API there). No
assertions: this measures, the unit tests judge.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from bench_laws import bench  # noqa: E402  (importing it puts the checkout on sys.path)
from profile_engine import _cpu_us  # noqa: E402

CONTROLLERS = ("joint_effort_controller", "computed_torque_controller", "joint_impedance_controller")


def model_costs(plant: str, calls: int, repeat: int = 3) -> dict:
    from panda_bench_sim.contract.panda import P2_PLACE
    from panda_bench_sim.core import nominal_model

    model = nominal_model(plant)
    rng = np.random.default_rng(0)
    q, qd, qdd = P2_PLACE + rng.uniform(-0.1, 0.1, 7), rng.uniform(-1, 1, 7), rng.uniform(-5, 5, 7)
    out = {"inverse_dynamics_python_us": min(_cpu_us(lambda: model.inverse_dynamics(q, qd, qdd), calls)
                                             for _ in range(repeat)),
           "mass_matrix_python_us": min(_cpu_us(lambda: model.mass_matrix(q), calls) for _ in range(repeat))}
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
    best = []
    for _ in range(repeat):
        t0 = time.process_time_ns()
        loop(arrays, q.copy(), qd, qdd, n)
        best.append((time.process_time_ns() - t0) / n / 1e3)
    out["inverse_dynamics_in_kernel_us"] = min(best)
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=20000, help="timed calls of each (default 20000)")
    ap.add_argument("--repeat", type=int, default=3, help="loops per figure, the best one kept (default 3)")
    ap.add_argument("--plant", default="gaz2019", help="plant preset of the model queries (default gaz2019; "
                    "the laws run on gaz2019, as the engine builds them)")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    result = bench(CONTROLLERS, args.calls, args.repeat)
    result["model"] = model_costs(args.plant, args.calls, args.repeat)
    print(f"CPU: {result['machine']['cpu']}; {args.calls} calls each, best of {args.repeat}, CPU time, "
          f"checkout {Path(__file__).resolve().parents[2]}")
    print(f"  {'bare stepSimulation':<40} {result['bare_step_simulation_us']:8.2f} µs")
    for name, row in result["laws"].items():
        print(f"  {name + '.update()':<40} {row['update_us']:8.2f} µs   "
              f"state_values() {row['state_values_us']:.2f} µs")
    for key, us in result["model"].items():
        print(f"  {key.removesuffix('_us'):<40} " + ("     n/a" if us is None else f"{us:8.2f} µs"))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main()
