#!/usr/bin/env python3
"""A long run through the real node graph: memory of every process over time, and nothing dropped.

Usage: ``python test/perf/bench_long_run.py [--seconds 600] [--controller aic] [--json PATH]``. Runs
``panda-bench run`` on the pick_and_place motion repeated until ``--seconds`` of sim time, samples the
resident memory of the sim, controller, task and recorder processes every few seconds, then checks
that the bag holds every control tick. Prints the memory at the start, middle and end per process.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

MODULES = {"panda_bench_sim.node": "sim_node", "panda_bench_controllers.node": "controller_node",
           "panda_bench_tasks.task_node": "task_node", "panda_bench_tasks.recorder": "recorder_node"}


def _children(pid: int) -> dict[str, int]:
    out = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            cmd = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, ValueError, IndexError):
            continue
        if ppid == pid:
            for module, name in MODULES.items():
                if module in cmd:
                    out[name] = int(stat.parent.name)
    return out


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=600.0, help="sim time of the run (default 600)")
    parser.add_argument("--controller", default="aic")
    parser.add_argument("--json", metavar="PATH")
    args = parser.parse_args(argv)
    import yaml

    from panda_bench_sim.contract.config import data_dir

    work = Path(tempfile.mkdtemp(prefix="panda_bench_long_"))
    task = yaml.safe_load((data_dir("config") / "tasks" / "pick_and_place.yaml").read_text())
    cycle = len(task["sequence"]) - 1
    per_cycle = cycle * (task["move_time"] + task["dwell"])
    task["repetitions"] = int(math.ceil((args.seconds - task["dwell"]) / per_cycle))
    task_file = work / "long.yaml"
    task_file.write_text(yaml.safe_dump(task))
    env = dict(os.environ, PYTHONPATH=str(REPO))
    cmd = [sys.executable, "-m", "panda_bench_tasks.cli", "run", "--controller", args.controller, "--task",
           str(task_file), "--duration", str(args.seconds), "--out", str(work / "out"), "--quiet"]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    samples: dict[str, list[tuple[float, float]]] = {}
    while proc.poll() is None:
        for name, pid in _children(proc.pid).items():
            rss = _rss_mb(pid)
            if rss is not None:
                samples.setdefault(name, []).append((time.monotonic() - t0, rss))
        time.sleep(5.0)
    output = proc.stdout.read()
    from rosbags.highlevel import AnyReader

    bag = work / "out" / f"{args.controller}-long"
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    ticks = int(round(args.seconds * 1000))
    result = {"sim_seconds": args.seconds, "exit_code": proc.returncode, "wall_s": round(time.monotonic() - t0, 1),
              "joint_states": counts.get("/joint_states"), "effort_command": counts.get("/effort_command"),
              "clock": counts.get("/clock"), "expected_ticks": ticks,
              # a tick each on joint_states and effort_command, a physics step each (plus t = 0) on clock
              "dropped": 3 * ticks + 1 - counts.get("/joint_states", 0) - counts.get("/effort_command", 0)
              - counts.get("/clock", 0),
              "rss_mb": {}, "launcher_output": output.strip().splitlines()[-1:]}
    for name, series in samples.items():
        rss = [r for _, r in series]
        n = len(rss)
        result["rss_mb"][name] = {"start": round(rss[min(2, n - 1)], 1), "middle": round(rss[n // 2], 1),
                                  "end": round(rss[-1], 1), "peak": round(max(rss), 1), "samples": n}
    print(f"long run: {args.seconds:g} s sim, exit {proc.returncode}, wall {result['wall_s']} s; "
          f"joint_states {result['joint_states']}/{ticks}, effort_command {result['effort_command']}/{ticks}, "
          f"clock {result['clock']}/{ticks + 1}, dropped {result['dropped']}")
    for name, r in result["rss_mb"].items():
        print(f"  {name:16s} RSS MB start {r['start']:7.1f}  middle {r['middle']:7.1f}  end {r['end']:7.1f}  "
              f"peak {r['peak']:7.1f}  ({r['samples']} samples)")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    import shutil

    shutil.rmtree(work, ignore_errors=True)
    return result


if __name__ == "__main__":
    main()
