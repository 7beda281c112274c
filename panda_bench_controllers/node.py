"""``controller_node``: one executable for the five controllers, a thin adapter around a core.

``--ros-args -p controller:=aic`` picks the core; its gains come from
``config/controllers/<controller>[.<plant>].yaml`` (or ``gains_file``) and any
``-p key:=value`` overrides them. Every ``joint_states`` is answered with one
``effort_command`` carrying the same stamp (lockstep). ``<controller>/state``
carries decimated, labelled internals; ``<controller>/commands`` drives the
controller directly, as forward_command_controller does.

``joint_states`` is taken and ``effort_command`` / ``<controller>/state`` are
published serialized (``panda_bench_sim.cdr``): the sim's canonical layout is read
in place; any other joint_states (reordered names, other lengths) goes through
rclpy's deserialiser and the full checks.
"""
from __future__ import annotations

import sys

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory

from panda_bench_sim import events as ev
from panda_bench_sim.cdr import Float64MultiArrayEncoder, JointStateEncoder
from panda_bench_sim.config import ConfigError
from panda_bench_sim.panda import JOINT_NAMES, N_JOINTS, JointNameError, joint_index
from panda_bench_sim.ros_io import LATCHED_ALL_QOS, LATCHED_QOS, STREAM_QOS, run_node, stamp_ns, trajectory_from_msg

from .registry import CONTROLLERS
from .gains import build_controller, default_gains_file, load_gains


def _declare(node: Node, name: str, default, description: str):
    # Dynamic typing: `-p p:=[600, 600, ...]` arrives as an integer array; the core validates types.
    return node.declare_parameter(name, default, ParameterDescriptor(description=description, dynamic_typing=True))


def _param_default(value):
    """A parameter value in a comparable, declarable form: sequences become lists of floats."""
    if isinstance(value, (np.ndarray, tuple, list)) or hasattr(value, "tolist"):
        return [float(v) for v in value]
    return value


class ControllerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("controller_node", **kwargs)
        name = self.declare_parameter("controller", "joint_position_controller", ParameterDescriptor(
            description=f"controller core: {', '.join(CONTROLLERS)}")).value
        plant = self.declare_parameter("plant", "gaz2019", ParameterDescriptor(
            description="plant preset whose nominal model the effort controller uses; also picks the gain file")).value
        scenario = self.declare_parameter("scenario", "ideal", ParameterDescriptor(
            description="the run's scenario: only a payload it declares known enters the controller's model "
                        "(mismatch never does)")).value
        gains_file = self.declare_parameter("gains_file", "", ParameterDescriptor(
            description="ROS 2 parameter file with the gains; empty = config/controllers/<controller>[.<plant>].yaml"
        )).value
        self.state_decimation = self.declare_parameter("state_decimation", 10, ParameterDescriptor(
            description="publish <controller>/state every N control ticks (0 = never)")).value
        self.required_subscribers = self.declare_parameter("required_command_subscribers", 1, ParameterDescriptor(
            description="announce controller_ready on events once effort_command has this many matched "
                        "subscriptions (and <controller>/state one fewer) and a reference has arrived")).value
        if name not in CONTROLLERS:
            raise ConfigError("controller_node parameters", "controller",
                              f"unknown controller '{name}'; known: {', '.join(CONTROLLERS)}")
        path = gains_file or str(default_gains_file(name, plant))
        file_params = load_gains(path, name)
        overrides = {}
        for key, spec in CONTROLLERS[name].PARAMETERS.items():
            default = _param_default(file_params.get(key, spec.default))
            value = _declare(self, key, default, spec.description).value
            if key not in file_params or _param_default(value) != default:
                overrides[key] = _param_default(value)
        self.core, self.params, source = build_controller(name, plant, path, overrides, scenario=scenario)
        self.controller_name = name
        self.get_logger().info(f"{name} on plant '{plant}', gains from {source}")

        self.effort_pub = self.create_publisher(JointState, "effort_command", STREAM_QOS)
        self.state_pub = self.create_publisher(Float64MultiArray, f"{name}/state", STREAM_QOS)
        self.events_pub = self.create_publisher(String, "events", LATCHED_ALL_QOS)
        self.create_subscription(JointState, "joint_states", self._on_joint_states_raw, STREAM_QOS, raw=True)
        self.create_subscription(JointTrajectory, "reference_trajectory", self._on_trajectory, LATCHED_QOS)
        self.create_subscription(Float64MultiArray, f"{name}/commands", self._on_commands, 10)

        self._state_codec = JointStateEncoder(JOINT_NAMES)
        self._command_codec = JointStateEncoder(JOINT_NAMES, ("effort",))
        self._state_encoder = Float64MultiArrayEncoder(("stamp",) + tuple(self.core.state_labels()))
        self._event = String()
        self._names: tuple | None = None
        self._order = None
        self._ticks = 0
        self._reported: set[str] = set()
        self._has_reference = False
        self._ready_timer = self.create_timer(0.05, self._announce_ready)

    def _announce_ready(self) -> None:
        """One controller_ready event once nothing this node publishes can be lost (a launcher waits for it)."""
        n = self.required_subscribers
        if (self._has_reference and self.effort_pub.get_subscription_count() >= n
                and self.state_pub.get_subscription_count() >= n - 1):
            self.event("controller_ready", 0)
            self._ready_timer.cancel()

    def event(self, event: str, stamp: int, **fields) -> None:
        self._event.data = ev.make_event(self.get_name(), event, stamp, controller=self.controller_name, **fields)
        self.events_pub.publish(self._event)

    def error_once(self, key: str, stamp: int, message: str) -> None:
        """Log and report a problem once per kind, so a persistent fault does not flood the bag."""
        self.get_logger().error(message)
        if key not in self._reported:
            self._reported.add(key)
            self.event(ev.ERROR, stamp, message=message)

    # -- callbacks ---------------------------------------------------------------------------
    def _on_trajectory(self, msg: JointTrajectory) -> None:
        try:
            traj = trajectory_from_msg(msg)
        except (JointNameError, ValueError) as exc:
            self.error_once("trajectory", 0, f"rejected reference_trajectory: {exc}")
            return
        self.core.set_reference(traj)
        self._has_reference = True
        self.event("reference_received", 0, points=len(msg.points))
        self.get_logger().info(f"reference_trajectory: {len(msg.points)} points, {traj.interpolation} until "
                               f"t = {traj.times[-1]:.3f} s")

    def _on_commands(self, msg: Float64MultiArray) -> None:
        try:
            self.core.set_command(np.asarray(msg.data, dtype=float))
        except ValueError as exc:
            self.error_once("commands", 0, f"rejected {self.controller_name}/commands: {exc}")

    def _on_joint_states_raw(self, data: bytes) -> None:
        decoded = self._state_codec.decode(data)
        if decoded is None:  # not the sim's canonical layout: full deserialisation and checks
            self._on_joint_states(deserialize_message(data, JointState))
            return
        stamp, (q, qd, _) = decoded
        if not (np.isfinite(q).all() and np.isfinite(qd).all()):
            self._nonfinite(stamp, q, qd)
            return
        self._answer(stamp, q, qd)

    def _on_joint_states(self, msg: JointState) -> None:
        stamp = stamp_ns(msg.header.stamp)
        names = tuple(msg.name)
        if names != self._names:
            try:
                self._order = joint_index(names, f"joint_states at t = {stamp * 1e-9:.3f} s")
            except JointNameError as exc:
                self.error_once("names", stamp, f"no command sent: {exc}")
                return
            self._names = names
        if len(msg.position) != len(names) or len(msg.velocity) != len(names):
            self.error_once("sizes", stamp, f"no command sent: joint_states at t = {stamp * 1e-9:.3f} s has "
                            f"{len(msg.position)} positions and {len(msg.velocity)} velocities for "
                            f"{len(names)} joints")
            return
        q = np.frombuffer(msg.position, dtype=np.float64) if hasattr(msg.position, "tobytes") else np.array(msg.position)
        qd = np.frombuffer(msg.velocity, dtype=np.float64) if hasattr(msg.velocity, "tobytes") else np.array(msg.velocity)
        if self._order is not None:
            q, qd = q[self._order], qd[self._order]
        if not (np.isfinite(q).all() and np.isfinite(qd).all()):
            self._nonfinite(stamp, q, qd)
            return
        self._answer(stamp, q, qd)

    def _nonfinite(self, stamp: int, q: np.ndarray, qd: np.ndarray) -> None:
        bad = [JOINT_NAMES[i] for i in np.flatnonzero(~(np.isfinite(q) & np.isfinite(qd)))]
        self.error_once("nan", stamp, f"non-finite measurement on {bad} at t = {stamp * 1e-9:.3f} s: zero effort sent")
        self._publish(stamp, np.zeros(N_JOINTS))

    def _answer(self, stamp: int, q: np.ndarray, qd: np.ndarray) -> None:
        t = stamp * 1e-9
        if not self.core.is_active:
            self.core.activate(t, q, qd)
        self._publish(stamp, self.core.update(t, q, qd))

    def _publish(self, stamp: int, tau: np.ndarray) -> None:
        self.effort_pub.publish(self._command_codec.encode(stamp, tau))
        self._ticks += 1
        if self.state_decimation and self._ticks % self.state_decimation == 1 % self.state_decimation:
            values = np.concatenate(([stamp * 1e-9], self.core.state_values()))
            self.state_pub.publish(self._state_encoder.encode(values))


def main(args=None) -> None:
    sys.exit(run_node(ControllerNode, "controller_node", args))


if __name__ == "__main__":
    main()
