#!/usr/bin/env python3
"""``fci_start.py [--seconds S] [--seed N]``: the start of a run on the raw interface and on Franka's (fci).

Every built-in controller on pick_and_place (in process), on `realistic_raw` (the raw interface: the command
is the motor torque, from τ = 0 at tick 0 through the 1000 N·m/s rate limit), on `realistic` (the same plant
on Franka's torque interface as franka_ros2 runs it: the robot adds gravity and friction, the command goes
through libfranka's rate limit) and on `realistic_libfranka` (libfranka's default 100 Hz command filter before
the rate limit): the largest true-pose error over the first S seconds (the task holds its first pose for 1 s),
where it happened, and the run's status. Prints one table.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from panda_bench_analysis.bag import load_bag  # noqa: E402
from panda_bench_controllers.registry import CONTROLLERS  # noqa: E402
from panda_bench_tasks.run_model import RunSpec  # noqa: E402
from panda_bench_tasks.runner import run_one  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=0.5, help="the window from t = 0 (default 0.5 s)")
    parser.add_argument("--seed", type=int, default=0, help="scenario seed (default 0)")
    parser.add_argument("--controllers", nargs="*", default=list(CONTROLLERS), help="default: every built-in")
    args = parser.parse_args(argv)
    out = Path(tempfile.mkdtemp(prefix="panda_bench_fci_"))
    scenarios = ["realistic_raw", "realistic", "realistic_libfranka"]
    print(f"pick_and_place, first {args.seconds:g} s, seed {args.seed}: max over joints and samples of |q - q_ref| "
          f"(truth)")
    print(f"{'controller':28s} {'scenario':26s} {'max error rad':>14s} {'at t s':>8s} {'joint':>6s}  status")
    for controller in args.controllers:
        for scenario in scenarios:
            result = run_one(RunSpec(controller, "pick_and_place", scenario=scenario, seed=args.seed, out=out,
                                     name=f"{controller}-{scenario}", duration=args.seconds,
                                     engine="inprocess",
                                     quiet=True))
            run = load_bag(result.bag)
            err = np.abs(run.q - run.q_ref)
            k, j = np.unravel_index(int(np.argmax(err)), err.shape)
            status = result.status + (f" ({result.reason[:60]})" if result.reason else "")
            print(f"{controller:28s} {scenario:26s} {err.max():14.2e} {run.t[k]:8.3f} {j + 1:6d}  {status}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
