"""``recorder_node``: every topic of a run into one rosbag2 MCAP bag, raw, nothing dropped.

Subscriptions are raw (serialized CDR bytes straight from DDS, no deserialising
on the 1 kHz path); log time is the message's sim-time stamp. The bag closes
cleanly when the run is over — the sim's ``run_finished`` says how many ticks
there were, and the recorder waits until it holds all of them — or on
SIGINT/SIGTERM. The run's configuration (a JSON file from the launcher) goes
into the bag's metadata.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory

from panda_bench_sim import events as ev
from panda_bench_sim.config import ConfigError
from panda_bench_sim.ros_io import LATCHED_ALL_QOS, LATCHED_QOS, STREAM_QOS, run_node

from .bag import GROUND_TRUTH, BagExistsError, RunBag, has_ground_truth, state_topic, string_from_cdr

_TYPES = {"clock": (Clock, STREAM_QOS), "joint_states": (JointState, STREAM_QOS),
          "effort_command": (JointState, STREAM_QOS), "reference_trajectory": (JointTrajectory, LATCHED_QOS),
          "disturbance": (WrenchStamped, LATCHED_ALL_QOS), "events": (String, LATCHED_ALL_QOS),
          "robot_description": (String, LATCHED_QOS)}


class RecorderNode(Node):
    def __init__(self, **kwargs):
        super().__init__("recorder_node", **kwargs)
        output = self.declare_parameter("output", "", ParameterDescriptor(
            description="bag directory to create (must not exist)")).value
        controller = self.declare_parameter("controller", "joint_position_controller", ParameterDescriptor(
            description="controller whose <controller>/state topic is recorded")).value
        config_file = self.declare_parameter("config_file", "", ParameterDescriptor(
            description="JSON file with the run configuration for the bag metadata")).value
        self.wait_for_task = self.declare_parameter("wait_for_task", True, ParameterDescriptor(
            description="at the end of the run, also wait for the task node's task_finished event")).value
        self.drain_timeout = self.declare_parameter("drain_timeout", 5.0, ParameterDescriptor(
            description="wall-clock seconds to wait for outstanding messages after run_finished")).value
        if not output:
            raise ConfigError("recorder_node parameters", "output", "required: the bag directory to create")
        config = {}
        if config_file:
            try:
                config = json.loads(Path(config_file).read_text())
            except (OSError, ValueError) as exc:
                raise ConfigError(config_file, "", f"cannot read the run configuration: {exc}") from None
        try:
            self.bag = RunBag(output, controller, config, namespace=self.get_namespace())
        except BagExistsError as exc:
            raise ConfigError(output, "output", str(exc)) from None
        self.bag.write_config_event()
        topics = dict(_TYPES)
        self.ground_truth = has_ground_truth(config)
        if self.ground_truth:
            topics[GROUND_TRUTH] = (JointState, STREAM_QOS)
        topics[state_topic(controller)] = (Float64MultiArray, STREAM_QOS)
        for topic, (msg_type, qos) in topics.items():
            callback = self._on_event if topic == "events" else self._writer_for(topic)
            self.create_subscription(msg_type, topic, callback, qos, raw=True)
        self.expected: dict[str, int] | None = None
        self.task_finished = False
        self.finished_wall: float | None = None
        self.done = False
        self.create_timer(0.05, self._check_done)
        self.get_logger().info(f"recording to {output}")

    def _writer_for(self, topic: str):
        write = self.bag.write

        def callback(data: bytes) -> None:
            write(topic, data)
            if self.expected is not None:
                self._check_done()

        return callback

    def _on_event(self, data: bytes) -> None:
        self.bag.write("events", data)
        event = ev.parse_event(string_from_cdr(data))
        kind = event.get("event")
        if kind == ev.RUN_FINISHED and event.get("source") == "sim":
            self.bag.set_status(event)
            ticks = int(event.get("ticks", 0))
            self.expected = {"joint_states": ticks, "effort_command": ticks,
                             "clock": int(event.get("clock_messages", int(event.get("physics_steps", 0)) + 1))}
            if self.ground_truth:
                self.expected[GROUND_TRUTH] = ticks
            self.finished_wall = time.monotonic()
        elif kind == ev.TASK_FINISHED:
            self.task_finished = True
        self._check_done()

    def missing(self) -> dict[str, int]:
        if self.expected is None:
            return {}
        return {t: n - self.bag.counts[t] for t, n in self.expected.items() if self.bag.counts[t] < n}

    def _check_done(self) -> None:
        if self.done or self.expected is None:
            return
        complete = not self.missing() and (self.task_finished or not self.wait_for_task)
        timed_out = time.monotonic() - self.finished_wall > self.drain_timeout
        if complete or timed_out:
            if not complete:
                self.get_logger().error(f"closing with messages missing after {self.drain_timeout:g} s: "
                                        f"{self.missing() or 'task_finished event'}")
            self.done = True

    def close(self) -> None:
        if self.bag.status is None:  # stopped (signal, launcher) before the sim said the run was over
            self.bag.set_status({"source": "recorder", "event": ev.RUN_FINISHED, "status": "failed",
                                 "reason": "recording stopped before the run finished"})
        missing = self.missing()
        if missing and self.bag.status is not None:
            self.bag.set_status({**self.bag.status, "recorder_missing": missing})
        self.bag.close()
        self.get_logger().info(f"bag closed: {self.bag.path} ({sum(self.bag.counts.values())} messages)")

    def spin(self) -> None:
        from panda_bench_sim.ros_io import make_executor, spin_until_stopped

        executor = make_executor()
        executor.add_node(self)
        spin_until_stopped(executor, lambda: False if self.done else 0.1)
        # Stragglers on other topics (the last controller state) may still be in flight: take them.
        deadline = time.monotonic() + 0.2
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)


def main(args=None) -> None:
    sys.exit(run_node(RecorderNode, "recorder_node", args))


if __name__ == "__main__":
    main()
