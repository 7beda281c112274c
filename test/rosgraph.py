"""Helpers for topic-level tests: nodes as subprocesses on a private domain, a probe node in-process."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import rclpy
from rclpy.executors import SingleThreadedExecutor

from panda_bench_sim.ros_io import isolated_env, reserve_domain_id

REPO = Path(__file__).resolve().parent.parent


class Graph:
    """A private ROS domain: child node processes plus an in-process probe node."""

    def __init__(self):
        self.domain, self._lock = reserve_domain_id()
        self.env = isolated_env(self.domain)
        self.env["PYTHONPATH"] = str(REPO) + os.pathsep + self.env.get("PYTHONPATH", "")
        self.procs: list[subprocess.Popen] = []
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain)
        self.node = rclpy.create_node("test_probe", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spawn(self, module: str, *ros_args: str, name: str | None = None, args=()) -> subprocess.Popen:
        cmd = [sys.executable, "-m", module, *args]
        if ros_args:
            cmd += ["--ros-args", *ros_args]
        proc = subprocess.Popen(cmd, env=self.env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True)
        self.procs.append(proc)
        return proc

    def spin_until(self, predicate, timeout: float = 20.0, what: str = "condition") -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                outputs = []
                for p in self.procs:
                    if p.poll() is not None:
                        outputs.append(f"[exited {p.returncode}] {p.stdout.read()[-3000:] if p.stdout else ''}")
                raise AssertionError(f"timed out after {timeout} s waiting for {what}; {outputs}")
            self.executor.spin_once(timeout_sec=0.01)

    def call(self, srv_type, name: str, timeout: float = 20.0):
        client = self.node.create_client(srv_type, name)
        self.spin_until(lambda: client.service_is_ready(), timeout, f"service {name}")
        future = client.call_async(srv_type.Request())
        self.spin_until(future.done, timeout, f"reply of {name}")
        return future.result()

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            if p.stdout:
                p.stdout.close()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
        self._lock.close()
