#!/usr/bin/env python3
"""Checks the issue-3 tuning criterion for every controller: closed loop, plant core + controller core.

For each ordered pair of the reference-code poses (P1, P2, P3) and each profile (a 2 s quintic
move, and the reference code's step goal), start at rest at the first pose, move to the second,
and report the time after the move's end until max-over-joints |q − goal| ≤ 0.01 rad for good,
the final error, and whether any joint left its limits. Usage:
    python tools/tune_check.py [--controller NAME ...] [--plant gaz2019] [--pairs P1-P2]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from panda_bench_controllers.gains import build_controller  # noqa: E402
from panda_bench_controllers.registry import CONTROLLERS  # noqa: E402
from panda_bench_sim.contract.panda import P1_LEFT_BIN, P2_PLACE, P3_RIGHT_BIN, Q_MAX, Q_MIN  # noqa: E402
from panda_bench_sim.contract.trajectory import quintic_move, step_schedule  # noqa: E402
from panda_bench_sim.core import PandaPlant, SimulationDiverged, load_preset  # noqa: E402

POSES = {"P1": P1_LEFT_BIN, "P2": P2_PLACE, "P3": P3_RIGHT_BIN}
BAND = 0.01


def run(controller: str, plant_name: str, q_from, q_to, profile: str, move: float = 2.0, after: float = 4.0,
        overrides=None):
    preset = load_preset(plant_name)
    plant = PandaPlant(preset)
    ctl, _, _ = build_controller(controller, plant_name, overrides=overrides)
    t0 = 0.5
    traj = quintic_move(t0, move, q_from, q_to) if profile == "quintic" else step_schedule([t0], [q_to], q_start=q_from)
    plant.reset(q_from)
    ctl.set_reference(traj)
    n = int(round((t0 + (move if profile == "quintic" else 0.001) + after) / 0.001))
    err = np.empty(n)
    limit_violation = False
    q, qd, _ = plant.state()
    ctl.activate(0.0, q, qd)
    try:
        for k in range(n):
            t = k * 0.001
            tau = ctl.update(t, q, qd)
            plant.set_effort(tau)
            plant.step()
            q, qd, _ = plant.state()
            err[k] = np.abs(q - q_to).max()
            if (q < Q_MIN - 1e-3).any() or (q > Q_MAX + 1e-3).any():
                limit_violation = True
    except SimulationDiverged as exc:
        plant.close()
        return float("nan"), float("nan"), True, str(exc)
    plant.close()
    t_end = t0 + (move if profile == "quintic" else 0.001)
    k_end = int(round(t_end / 0.001))
    outside = np.flatnonzero(err[k_end:] > BAND)
    reach = 0.0 if outside.size == 0 else ((outside[-1] + 1) * 0.001 if outside[-1] + 1 < n - k_end else float("nan"))
    return reach, err[-1], limit_violation, ""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--controller", nargs="*", default=list(CONTROLLERS))
    ap.add_argument("--plant", default="gaz2019")
    ap.add_argument("--pairs", nargs="*", default=[f"{a}-{b}" for a in POSES for b in POSES if a != b])
    ap.add_argument("--profiles", nargs="*", default=["quintic", "step"])
    ap.add_argument("--set", nargs="*", default=[], help="override gains: key=yaml-value")
    args = ap.parse_args(argv)
    import yaml
    overrides = {kv.split("=", 1)[0]: yaml.safe_load(kv.split("=", 1)[1]) for kv in args.set}
    ok_all = True
    print(f"{'controller':26s} {'pair':6s} {'profile':8s} {'reach after move end (s)':>25s} "
          f"{'final err (rad)':>16s} limits")
    for c in args.controller:
        for pair in args.pairs:
            a, b = pair.split("-")
            for profile in args.profiles:
                if c == "joint_effort_controller.open_loop":
                    continue  # the negative control: not expected to hold (measured by the benchmark)
                reach, final, viol, msg = run(c, args.plant, POSES[a], POSES[b], profile, overrides=overrides)
                ok = np.isfinite(reach) and reach <= 4.0 and not viol
                ok_all &= ok
                print(f"{c:26s} {pair:6s} {profile:8s} {reach:25.3f} {final:16.5f} {'VIOLATED' if viol else 'ok'}"
                      f"{'' if ok else '  FAIL'} {msg}", flush=True)
    return 0 if ok_all else 1


if __name__ == "__main__":
    sys.exit(main())
