#!/usr/bin/env python3
"""What a single ``panda-bench`` command costs besides its run: ``--help``, and ``run`` from the process's
start to its end minus the run's own loop (start-up: imports, numba cache, PyBullet, the bag; and closing).

Each command is a fresh process, as a user types it, with this checkout on the path. The run is
``pick_and_place`` for ``--duration`` s, in process, recording; its loop time is the run's sim time over
the real-time factor it prints. The overhead is stated in seconds and as a multiple of the bare-step time
of a 28 s run measured in the same go (so it compares across machines). Median of ``--repeat``.

Usage: ``python test/perf/bench_startup.py [--duration S] [--repeat N] [--json PATH]``. No assertions.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
for p in (str(REPO), str(REPO / "test" / "perf")):
    if p not in sys.path:
        sys.path.insert(0, p)

import bench_physics  # noqa: E402

TASK_SECONDS = 28.0  # pick_and_place's length: the run the overhead is compared with
RESULT_LINE = re.compile(r"sim (?P<sim>[\d.]+) s .* (?P<rtf>[\d.]+)x real time")


def command(args: list[str], timeout: float = 600) -> tuple[float, str]:
    """``panda-bench ARGS`` in a fresh process with this checkout on the path: (wall s, stdout); raises
    RuntimeError (with the end of stderr) when it fails."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "panda_bench_tasks.cli", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"panda-bench {' '.join(args)} failed: {done.stderr[-400:]}")
    return wall, done.stdout


def measure(duration: float = 2.0, repeat: int = 3) -> dict:
    bare_us = bench_physics.bench_bare(bench_physics.load_preset("gaz2019"), 3000, 0.001, time.perf_counter_ns)
    bare_run_s = TASK_SECONDS * 1000 * bare_us * 1e-6  # bare stepSimulation for a 28 s run at 1 kHz
    helps, totals, loops = [], [], []
    with tempfile.TemporaryDirectory(prefix="panda_bench_startup_") as work:
        command(["run", "--controller", "joint_effort_controller", "--task", "pick_and_place", "--engine",
                  "inprocess", "--duration", str(duration), "--out", str(Path(work) / "warm"), "--quiet"])
        for k in range(repeat):
            helps.append(command(["--help"])[0])
            wall, out = command(["run", "--controller", "joint_effort_controller", "--task", "pick_and_place",
                                  "--engine", "inprocess", "--duration", str(duration), "--out",
                                  str(Path(work) / f"r{k}"), "--quiet"])
            m = RESULT_LINE.search(out)
            totals.append(wall)
            loops.append(float(m["sim"]) / float(m["rtf"]))
    overhead = statistics.median(t - lo for t, lo in zip(totals, loops))
    return {"duration_s": duration, "repeat": repeat, "help_s": round(statistics.median(helps), 3),
            "run_total_s": round(statistics.median(totals), 3), "run_loop_s": round(statistics.median(loops), 3),
            "run_overhead_s": round(overhead, 3), "bare_steps_28s_run_s": round(bare_run_s, 3),
            "overhead_per_bare_28s_run": round(overhead / bare_run_s, 3)}


def print_figures(f: dict) -> None:
    print(f"\n(i) one command's cost besides its run (fresh process each; median of {f['repeat']})")
    print(f"  panda-bench --help: {f['help_s']:.3f} s")
    print(f"  panda-bench run (in process, {f['duration_s']:g} s sim): {f['run_total_s']:.3f} s in all, loop "
          f"{f['run_loop_s']:.3f} s, overhead {f['run_overhead_s']:.3f} s = {f['overhead_per_bare_28s_run']:.2f}x "
          f"the bare steps of a 28 s run ({f['bare_steps_28s_run_s']:.3f} s here)")


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=2.0, help="sim seconds of the run (default 2)")
    parser.add_argument("--repeat", type=int, default=3, help="commands per figure (default 3; the median)")
    parser.add_argument("--json", metavar="PATH", default=None, help="also write the figures here")
    args = parser.parse_args(argv)
    figures = measure(args.duration, args.repeat)
    print_figures(figures)
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1))
    return figures


if __name__ == "__main__":
    main()
