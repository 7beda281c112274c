#!/usr/bin/env python3
"""Where a composed-engine tick goes: CPU µs per 1 kHz tick, by part, from cProfile of the container.

Runs one ``--engine composed`` run with ``PANDA_BENCH_PROFILE`` set (the container profiles its
spinning with CPU time) and splits the CPU time per tick into the nodes' Python callbacks (and the
plant, controller law, publishing and bag writing inside them) and the rest: rclpy's executor, taking
messages from DDS and Fast DDS itself (C++, seen only as the time outside every Python callback).
cProfile adds its own overhead to every Python call, so the Python parts read high; the total is the
container's CPU time per tick under the profiler.

Usage: ``python test/perf/profile_composed.py [--controller aic] [--seconds 5] [--json PATH]``.
"""
from __future__ import annotations

import argparse
import json
import os
import pstats
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

# (file suffix, function) → part name; cumulative CPU time of each.
CALLBACKS = {
    ("panda_bench_sim/node.py", "_on_command_raw"): "sim_node: effort_command callback (plant step, publishing)",
    ("panda_bench_controllers/node.py", "_on_joint_states_raw"): "controller_node: joint_states callback",
    ("panda_bench_tasks/recorder.py", "callback"): "recorder_node: 1 kHz topic callbacks",
    ("panda_bench_tasks/recorder.py", "_on_event"): "recorder_node: events callback",
    ("panda_bench_tasks/task_node.py", "_on_clock"): "task_node: clock callback",
}
INSIDE = {
    ("panda_bench_sim/core.py", "step"): "  of which plant.step (PyBullet and the plant's arithmetic)",
    ("panda_bench_controllers/base.py", "update"): "  of which controller law (Controller.update)",
    ("rclpy/publisher.py", "publish"): "  of which rclpy publish (every node)",
    ("panda_bench_tasks/bag.py", "write"): "  of which RunBag.write (recorder)",
}


def _cumulative(stats: pstats.Stats, wanted: dict) -> dict[str, float]:
    out = dict.fromkeys(wanted.values(), 0.0)
    for (path, _line, func), (_cc, _nc, _tt, ct, _callers) in stats.stats.items():
        for (suffix, name), label in wanted.items():
            if func == name and path.replace(os.sep, "/").endswith(suffix):
                out[label] += ct
    return out


def profile(controller: str, seconds: float) -> dict:
    from panda_bench_tasks.run_model import RunSpec
    from panda_bench_tasks.runner import run_one

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "container.prof"
        os.environ["PANDA_BENCH_PROFILE"] = str(path)
        try:
            result = run_one(RunSpec(controller, "pick_and_place", out=Path(tmp), duration=seconds, engine="composed",
                                     quiet=True))
        finally:
            os.environ.pop("PANDA_BENCH_PROFILE", None)
        stats = pstats.Stats(str(path))
    ticks = seconds * 1e3
    total = stats.total_tt
    callbacks = _cumulative(stats, CALLBACKS)
    inside = _cumulative(stats, INSIDE)
    parts = {k: v / ticks * 1e6 for k, v in callbacks.items()}
    parts.update({k: v / ticks * 1e6 for k, v in inside.items()})
    parts["executor, DDS take/deliver, Fast DDS (outside Python callbacks)"] = ((total - sum(callbacks.values()))
                                                                                / ticks * 1e6)
    return {"controller": controller, "sim_seconds": seconds, "status": result.status,
            "rtf_under_profiler": round(result.rtf_running, 2), "cpu_us_per_tick": round(total / ticks * 1e6, 1),
            "us_per_tick": {k: round(v, 1) for k, v in parts.items()}}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", default="aic")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--json", metavar="PATH")
    args = parser.parse_args(argv)
    result = profile(args.controller, args.seconds)
    print(f"{result['controller']}, composed, {result['sim_seconds']} s sim ({result['status']}): "
          f"{result['cpu_us_per_tick']} µs CPU per tick under cProfile (rtf {result['rtf_under_profiler']})")
    for part, us in result["us_per_tick"].items():
        print(f"  {part:68s} {us:7.1f} µs")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main()
