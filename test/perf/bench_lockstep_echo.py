#!/usr/bin/env python3
"""Lockstep throughput of sim_node against a trivial echo controller in another process.

Usage: ``python test/perf/bench_lockstep_echo.py [--seconds S] [--json PATH]``. Starts sim_node and
the echo controller (this file with ``--echo``) on a private ROS domain, waits until both are
wired, starts the run and times it from the ``~/start`` call to the ``run_finished`` event.
Prints ticks per second and the real-time factor; ``main(argv)`` returns the figures as a dict.
The cost per tick is the whole loop: joint_states out, echo in and out, one physics step, clock.
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

READY = "echo ready"


def echo_main() -> int:
    """The echo controller: answers every joint_states with a zero effort_command of the same stamp."""
    import signal

    import numpy as np
    import rclpy
    from sensor_msgs.msg import JointState

    from panda_bench_sim.contract.messages import float_array
    from panda_bench_sim.contract.panda import JOINT_NAMES
    from panda_bench_sim.contract.qos import STREAM_QOS
    from panda_bench_sim.node import make_executor

    rclpy.init()
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    node = rclpy.create_node("echo_controller")
    cmd = JointState()
    cmd.name = list(JOINT_NAMES)
    cmd.effort = float_array(np.zeros(len(JOINT_NAMES)))
    pub = node.create_publisher(JointState, "effort_command", STREAM_QOS)

    def on_state(msg):
        cmd.header.stamp = msg.header.stamp
        pub.publish(cmd)

    sub = node.create_subscription(JointState, "joint_states", on_state, STREAM_QOS)
    executor = make_executor()
    executor.add_node(node)
    announced = False
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.05)
            # Wired both ways: the sim reads our commands and we read its states.
            if not announced and pub.get_subscription_count() >= 1 and sub.get_publisher_count() >= 1:
                print(READY, flush=True)
                announced = True
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _lines(stream, out: queue.Queue) -> None:
    for line in stream:
        out.put(line.rstrip("\n"))


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def run_benchmark(seconds: float, control_period: float, physics_step: float, timeout: float) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from panda_bench_sim.contract import events as ev
    from panda_bench_sim.contract.qos import LATCHED_ALL_QOS
    from panda_bench_sim.ros_io import isolated_env, reserve_domain_id

    domain, lock = reserve_domain_id()
    env = isolated_env(domain)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    procs: list[subprocess.Popen] = []
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("bench_lockstep", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        sim = subprocess.Popen(
            [sys.executable, "-m", "panda_bench_sim.node", "--ros-args", "-p", f"stop_time:={seconds}",
             "-p", f"control_period:={control_period}", "-p", f"physics_step:={physics_step}",
             "-p", "gravity_compensation:=true", "-p", "lockstep_timeout:=10.0"],
            env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(sim)
        echo = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--echo"], env=env, cwd=REPO,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(echo)
        lines: dict[str, queue.Queue] = {"sim": queue.Queue(), "echo": queue.Queue()}
        for name, proc in (("sim", sim), ("echo", echo)):
            threading.Thread(target=_lines, args=(proc.stdout, lines[name]), daemon=True).start()
        events: list[dict] = []
        node.create_subscription(String, "events", lambda m: events.append(ev.parse_event(m.data)), LATCHED_ALL_QOS)
        client = node.create_client(Trigger, "sim_node/start")

        def output(name):
            got = []
            while not lines[name].empty():
                got.append(lines[name].get())
            return "\n".join(got[-20:])

        def spin_until(predicate, limit, what):
            deadline = time.monotonic() + limit
            while not predicate():
                for name, proc in (("sim", sim), ("echo", echo)):
                    if proc.poll() is not None:
                        raise RuntimeError(f"{name} exited with {proc.returncode} while waiting for {what}:\n"
                                           f"{output(name)}")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"timed out after {limit} s waiting for {what}")
                executor.spin_once(timeout_sec=0.01)

        echo_ready = []

        def echo_is_ready():
            while not lines["echo"].empty():
                echo_ready.append(lines["echo"].get() == READY)
            return any(echo_ready)

        spin_until(lambda: client.service_is_ready() and echo_is_ready(), 60.0, "sim_node and the echo controller")
        # The echo saw the sim's publisher; give the sim's side of that match a moment as well,
        # since the first joint_states is published once, on start.
        settle = time.monotonic() + 0.5
        spin_until(lambda: time.monotonic() > settle, 5.0, "settling")

        t0 = time.monotonic()
        future = client.call_async(Trigger.Request())
        spin_until(future.done, 30.0, "the reply of sim_node/start")
        if not future.result().success:
            raise RuntimeError(f"sim_node/start refused: {future.result().message}")

        def finished():
            return next((e for e in events if e.get("event") == ev.RUN_FINISHED), None)

        spin_until(lambda: finished() is not None, timeout, "run_finished")
        wall = time.monotonic() - t0
        done = finished()
        if done["status"] != "completed":
            raise RuntimeError(f"run {done['status']}: {done.get('reason', '')}")
        ticks = done["ticks"]
        sim_time = done["physics_steps"] * physics_step
        return {"ticks": ticks, "physics_steps": done["physics_steps"], "sim_time_s": sim_time, "wall_s": wall,
                "ticks_per_s": ticks / wall, "real_time_factor": sim_time / wall, "us_per_tick": wall / ticks * 1e6}
    finally:
        for proc in procs:
            _stop(proc)
            if proc.stdout:
                proc.stdout.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        lock.close()


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="sim time of the run, s (default 10)")
    parser.add_argument("--control-period", type=float, default=0.001, help="control period, s (default 0.001)")
    parser.add_argument("--physics-step", type=float, default=0.001, help="physics step, s (default 0.001)")
    parser.add_argument("--timeout", type=float, default=600.0, help="wall-clock limit for the run, s")
    parser.add_argument("--json", metavar="PATH", help="also write the figures to this JSON file")
    parser.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)  # the echo controller process
    args = parser.parse_args(argv)
    if args.echo:
        sys.exit(echo_main())
    if args.seconds <= 0:
        parser.error("--seconds must be positive")

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_physics import machine_facts

    figures = run_benchmark(args.seconds, args.control_period, args.physics_step, args.timeout)
    result = {"machine": machine_facts(),
              "config": {"seconds": args.seconds, "control_period_s": args.control_period,
                         "physics_step_s": args.physics_step, "mode": "lockstep", "plant": "gaz2019",
                         "executor": os.environ.get("PANDA_BENCH_EXECUTOR", "single_threaded"),
                         "rmw": os.environ.get("RMW_IMPLEMENTATION", "default")},
              **figures}
    m = result["machine"]
    print(f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, pybullet {m['pybullet']}")
    print(f"config:  lockstep, control {args.control_period * 1e3:g} ms, physics {args.physics_step * 1e3:g} ms, "
          f"{args.seconds:g} s sim time, executor {result['config']['executor']}, rmw {result['config']['rmw']}")
    print(f"ticks:   {figures['ticks']} in {figures['wall_s']:.2f} s wall")
    print(f"lockstep ticks/s: {figures['ticks_per_s']:.0f} ({figures['us_per_tick']:.0f} µs per tick)")
    print(f"real-time factor: {figures['real_time_factor']:.3f}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
