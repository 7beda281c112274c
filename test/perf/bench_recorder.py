#!/usr/bin/env python3
"""Recorder throughput and memory: a synthetic run of S seconds of sim time into recorder_node.

Usage: ``python test/perf/bench_recorder.py [--seconds 600] [--json PATH]``. This process publishes what
a 1 kHz lockstep run publishes (joint_states, effort_command, clock per tick) as fast as the recorder
takes it, then the sim's run_finished event; recorder_node (a separate process) writes the bag. Like the
sim, it holds the next tick while the recorder's ``recorder_progress`` is more than the window behind
(``panda_bench_sim.backlog``): without that, a recorder short of CPU let the writers' histories fill and
the publish failed (``RCLError: cannot publish data``). Prints messages per second, how often and how long
it waited for the recorder, the recorder's resident memory sampled through the run (flat = no growth with
run length), the bag size and whether every message arrived.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402


def _rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def run_benchmark(seconds: float, timeout: float = 3600.0) -> dict:
    import rclpy
    from builtin_interfaces.msg import Time
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from panda_bench_sim.backlog import RecorderBacklog
    from panda_bench_sim.contract import events as ev
    from panda_bench_sim.contract.messages import joint_state_msg, set_stamp
    from panda_bench_sim.contract.panda import JOINT_NAMES
    from panda_bench_sim.contract.qos import LATCHED_ALL_QOS, LATCHED_QOS, STREAM_QOS
    from panda_bench_sim.contract.topics import RECORDER_PROGRESS
    from panda_bench_sim.ros_io import isolated_env, reserve_domain_id

    ticks = int(round(seconds * 1000))
    domain, lock = reserve_domain_id()
    env = isolated_env(domain)
    env["PYTHONPATH"] = str(REPO)
    tmp = Path(tempfile.mkdtemp(prefix="panda_bench_recorder_"))
    bag = tmp / "bag"
    config = tmp / "config.json"  # given, so the recorder does not wait for nodes' parameters (a hand run's)
    config.write_text(json.dumps({"source": "bench_recorder"}))
    rec = subprocess.Popen([sys.executable, "-m", "panda_bench_tasks.recorder", "--ros-args", "-p", f"output:={bag}",
                            "-p", "wait_for_task:=false", "-p", "drain_timeout:=60.0", "-p", f"config_file:={config}"],
                           env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("recorder_bench", context=context)
    pubs = {t: node.create_publisher(JointState, t, STREAM_QOS) for t in ("joint_states", "effort_command")}
    clock_pub = node.create_publisher(Clock, "clock", STREAM_QOS)
    events_pub = node.create_publisher(String, "events", LATCHED_ALL_QOS)
    backlog = RecorderBacklog(1_000_000)
    node.create_subscription(Time, RECORDER_PROGRESS,
                             lambda m: backlog.progress(m.sec * 1_000_000_000 + m.nanosec, time.monotonic()),
                             LATCHED_QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    deadline = time.monotonic() + 60
    while any(p.get_subscription_count() < 1 for p in (*pubs.values(), clock_pub)) and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    time.sleep(0.5)
    samples: list[tuple[float, float]] = []
    stop = threading.Event()

    def sample() -> None:
        t0 = time.monotonic()
        while not stop.is_set():
            samples.append((time.monotonic() - t0, _rss_mb(rec.pid)))
            stop.wait(1.0)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    js, cmd, clock = JointState(), JointState(), Clock()
    js.name = cmd.name = list(JOINT_NAMES)
    q = np.linspace(-1, 1, 7)
    t_start = time.monotonic()
    stalled = ""
    for k in range(ticks):
        stamp = k * 1_000_000
        if backlog.recorded_ns is None or backlog.must_hold(stamp):  # as the sim: wait for the recorder
            backlog.hold(time.monotonic())
            while backlog.recorded_ns is None or backlog.must_hold(stamp):
                executor.spin_once(timeout_sec=0.01)
                if backlog.stalled_s(time.monotonic()) > 60.0 or rec.poll() is not None:
                    stalled = f"the recorder made no progress for 60 s at tick {k} (exit code {rec.poll()})"
                    break
            backlog.release(time.monotonic())
            if stalled:
                break
        joint_state_msg(js, stamp, q, q, q)
        pubs["joint_states"].publish(js)
        joint_state_msg(cmd, stamp, tau=q)
        pubs["effort_command"].publish(cmd)
        set_stamp(clock.clock, stamp + 1_000_000)
        clock_pub.publish(clock)
    published_s = time.monotonic() - t_start
    done = String()
    done.data = ev.make_event("sim", ev.RUN_FINISHED, ticks * 1_000_000, status="completed", ticks=ticks,
                              physics_steps=ticks - 1)
    events_pub.publish(done)
    try:
        rec.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        rec.kill()
    total_s = time.monotonic() - t_start
    stop.set()
    sampler.join()
    node.destroy_node()
    rclpy.shutdown(context=context)
    lock.close()
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    size_mb = sum(f.stat().st_size for f in bag.iterdir()) / 2**20
    rss = [r for _, r in samples if np.isfinite(r)]
    third = max(1, len(rss) // 3)
    result = {
        "sim_seconds": seconds, "ticks": ticks, "messages": 3 * ticks,
        "recorded": {"joint_states": counts.get("/joint_states", 0), "effort_command": counts.get("/effort_command", 0),
                     "clock": counts.get("/clock", 0)},
        "dropped": 3 * ticks - sum(counts.get(t, 0) for t in ("/joint_states", "/effort_command", "/clock")),
        "wall_s": round(total_s, 2), "publish_wall_s": round(published_s, 2),
        "messages_per_s": round(3 * ticks / total_s, 1),
        "sim_rtf_equivalent": round(seconds / total_s, 2),
        "rss_mb_first_third_mean": round(float(np.mean(rss[:third])), 1) if rss else None,
        "rss_mb_last_third_mean": round(float(np.mean(rss[-third:])), 1) if rss else None,
        "rss_mb_peak": round(max(rss), 1) if rss else None,
        "bag_mb": round(size_mb, 1), "recorder_exit_code": rec.returncode,
        "waits_for_recorder": backlog.holds, "waited_s": round(backlog.held_s, 2), "stalled": stalled,
    }
    for f in bag.iterdir():
        f.unlink()
    bag.rmdir()
    config.unlink()
    tmp.rmdir()
    return result


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=600.0, help="sim time of the synthetic run, s (default 600)")
    parser.add_argument("--json", metavar="PATH", help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    result = run_benchmark(args.seconds)
    print(f"recorder: {result['messages']} messages ({args.seconds:g} s of 1 kHz sim) in {result['wall_s']} s = "
          f"{result['messages_per_s']} msg/s ({result['sim_rtf_equivalent']}x real time), dropped {result['dropped']}")
    print(f"recorder flow control: waited {result['waits_for_recorder']} times, {result['waited_s']} s in all"
          + (f"; STALLED: {result['stalled']}" if result["stalled"] else ""))
    print(f"recorder RSS: first third {result['rss_mb_first_third_mean']} MB, last third "
          f"{result['rss_mb_last_third_mean']} MB, peak {result['rss_mb_peak']} MB; bag {result['bag_mb']} MB")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
