"""``controller_node``: one executable for every controller core (built-in or plugin), a thin adapter.

``--ros-args -p controller:=aic`` picks the core (a built-in, an entry point of
``panda_bench.controllers`` or ``package.module:ClassName``); its gains come from
``config/controllers/<controller>[.<plant>].yaml`` (or ``gains_file``) and any
``-p key:=value`` overrides them. Every ``joint_states`` is answered with one
``effort_command`` carrying the same stamp (lockstep). ``<controller>/state``
carries decimated, labelled internals; ``<controller>/commands`` drives the
controller directly, as forward_command_controller does.

``joint_states`` is taken and ``effort_command`` / ``<controller>/state`` are
published serialized (``panda_bench_sim.contract.cdr``): the sim's canonical layout is read
in place; any other joint_states (reordered names, other lengths) goes through
rclpy's deserialiser and the full checks.

Repeats. A paused sim repeats the state it stands in (``paused_state_rate``), the
bytes its first tick will publish. A joint_states equal to the last one answered,
with nothing the answer depends on changed since (reference, commands, gains), is
answered with the very effort_command (and ``<controller>/state``) bytes sent before,
without ``update``: the controller's state (integrators, beliefs, adaptive gains) sees
one tick per stamp. The first state answered activates the controller; until it has
answered another stamp (the sim has not stepped), another state or new inputs at that
stamp re-activate it, so the run starts from the state and inputs of its real first
tick (the start pose from the task, the reference), as the in-process engine does.

Gains are live, as in ros2_control: ``ros2 param set`` on a declared gain is
validated by the core's declaration (type, range, vector length; refused with
the reason otherwise), applied at the next control tick, and reported on
``events`` as ``parameter_changed`` (stamp of that tick, name, old and new
value), so the bag says the run changed gains. ``controller``, ``plant``,
``gains_file`` and the wiring parameters are read-only.
"""
from __future__ import annotations

import math
import sys
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory

from panda_bench_sim.contract import events as ev
from panda_bench_sim.contract.cdr import Float64MultiArrayEncoder, JointStateEncoder
from panda_bench_sim.contract.config import ConfigError
from panda_bench_sim.contract.messages import stamp_ns, trajectory_from_msg
from panda_bench_sim.contract.panda import JOINT_NAMES, N_JOINTS, READY_POSE, JointNameError, joint_index
from panda_bench_sim.contract.qos import LATCHED_ALL_QOS, LATCHED_QOS, STREAM_QOS
from panda_bench_sim.ros_io import DIAGNOSTICS_TOPIC, descriptor, diagnostic_array, durations_us, run_node, wall_timer

from .base import ParamSpec
from .gains import build_controller, default_gains_file, load_gains
from .registry import available_controllers, resolve_controller


def _declare(node: Node, name: str, spec: ParamSpec, default) -> tuple[Any, Any]:
    """Declare a gain with a static type from its ParamSpec (a per-joint vector a double array, a scalar a
    double, a choice a string), so `ros2 param set` of another type (a string or integer array, booleans)
    is refused with rclpy's one line and the node goes on; the description states the range, and a scalar
    carries it as a floating-point range (`ros2 param describe`). Values are validated by the core's
    declaration too, at startup and in the on-set callback. Returns (the declared value, the default in
    the declared type)."""
    if spec.kind == "vector":
        value = [float(default)] * N_JOINTS if np.ndim(default) == 0 else [float(v) for v in default]
        text = f"{spec.description} (7 values, one per joint, each in {spec.range.describe()})"
        return node.declare_parameter(name, value, descriptor(text)).value, value
    if spec.kind == "choice":
        value = str(default)
        text = f"{spec.description} (one of {', '.join(spec.range)})"
        return node.declare_parameter(name, value, descriptor(text)).value, value
    rng, value = spec.range, float(default)
    text = f"{spec.description} (in {rng.describe()})"
    bounded = not (math.isinf(rng.lo) and math.isinf(rng.hi))
    return node.declare_parameter(name, value, descriptor(text, *((rng.lo, rng.hi) if bounded else ()))).value, value


def _param_default(value):
    """A parameter value in a comparable, declarable form: sequences become lists of floats."""
    if isinstance(value, (np.ndarray, tuple, list)) or hasattr(value, "tolist"):
        return [float(v) for v in value]
    return value


def compile_law(build) -> None:
    """One tick (update, state_values) of a throwaway core from ``build()``, before the node answers.

    numba compiles a law's kernels on their first call, which takes seconds with a cold cache (a new
    install, a changed source): on the first tick that would count against the sim's
    lockstep_timeout. The twin is called with the types the node passes (float64 arrays, a float
    time) and follows the hold pose, a one-point trajectory of the same array types as any reference.
    """
    core = build()
    q, qd = READY_POSE.copy(), np.zeros(N_JOINTS)
    core.activate(0.0, q, qd)
    core.update(0.001, q.copy(), qd.copy())
    core.state_values()


class ControllerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("controller_node", **kwargs)
        name = self.declare_parameter("controller", "joint_position_controller", descriptor(
            f"controller core: {', '.join(available_controllers())}, an entry point of panda_bench.controllers, "
            "or package.module:ClassName; NAME.VARIANT picks a gain set", read_only=True)).value
        plant = self.declare_parameter("plant", "gaz2019", descriptor(
            "plant preset whose nominal model the effort controller uses; also picks the gain file",
            read_only=True)).value
        scenario = self.declare_parameter("scenario", "ideal", descriptor(
            "the run's scenario: only a payload it declares known enters the controller's model "
            "(mismatch never does)", read_only=True)).value
        gains_file = self.declare_parameter("gains_file", "", descriptor(
            "ROS 2 parameter file with the gains; empty = config/controllers/<controller>[.<plant>].yaml",
            read_only=True)).value
        self.state_decimation = self.declare_parameter("state_decimation", 10, descriptor(
            "publish <controller>/state every N control ticks (0 = never)", read_only=True)).value
        diagnostics_rate = self.declare_parameter("diagnostics_rate", 1.0, descriptor(
            "wall-clock rate of the status on /diagnostics (answers, update time mean/p99/max), Hz; 0 = off",
            0.0, 100.0, read_only=True)).value
        self.required_subscribers = self.declare_parameter("required_command_subscribers", 1, descriptor(
            "announce controller_ready on events once effort_command has this many matched "
            "subscriptions (and <controller>/state one fewer) and a reference has arrived", read_only=True)).value
        try:
            ref = resolve_controller(name)
        except ConfigError as exc:
            raise ConfigError("controller_node parameters", "controller", f"'{name}': {exc.problem}") from None
        path = gains_file or default_gains_file(name, plant)
        file_params = load_gains(path, name)
        overrides = {}
        for key, spec in ref.cls.PARAMETERS.items():
            value, default = _declare(self, key, spec, file_params.get(key, spec.default))
            if _param_default(value) != _param_default(default):  # only what -p (or a parameter file) changed
                overrides[key] = _param_default(value)
        self.core, self.params, source = build_controller(name, plant, path, overrides, scenario=scenario)
        compile_law(lambda: build_controller(name, plant, path, overrides, scenario=scenario)[0])
        self.controller_name = ref.name  # the law's ROS name: <name>/state, <name>/commands
        self.controller_label = ref.label
        self.get_logger().info(f"{ref.label} ({ref.cls.__module__}.{ref.cls.__qualname__}) on plant '{plant}', "
                               f"gains from {source}")
        self._pending: dict = {}  # validated gain changes, applied at the next tick
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.effort_pub = self.create_publisher(JointState, "effort_command", STREAM_QOS)
        self.state_pub = self.create_publisher(Float64MultiArray, f"{ref.name}/state", STREAM_QOS)
        self.events_pub = self.create_publisher(String, "events", LATCHED_ALL_QOS)
        self.create_subscription(JointState, "joint_states", self._on_joint_states_raw, STREAM_QOS, raw=True)
        self.create_subscription(JointTrajectory, "reference_trajectory", self._on_trajectory, LATCHED_QOS)
        self.create_subscription(Float64MultiArray, f"{ref.name}/commands", self._on_commands, 10)

        self._state_codec = JointStateEncoder(JOINT_NAMES)
        self._command_codec = JointStateEncoder(JOINT_NAMES, ("effort",))
        self._state_encoder = Float64MultiArrayEncoder(("stamp",) + tuple(self.core.state_labels()))
        self._event = String()
        self._names: tuple | None = None
        self._order = None
        self._ticks = 0
        self._reported: set[str] = set()
        self._has_reference = False
        # The last joint_states answered, the inputs it was answered with and the bytes sent (repeats).
        self._inputs = 0  # counts changes of reference, commands and pending gains
        self._answered: tuple[bytes, int] | None = None
        self._answer: bytes = b""
        self._answer_diagnostics: bytes | None = None  # its <controller>/state message, if it had one
        self._sent = 0  # effort_command messages computed (repeats not counted)
        self._activated_ns: int | None = None  # stamp of the state that activated the core
        self._stepped = False  # answered another stamp since activation: the sim has stepped
        self._ready_timer = wall_timer(self, 0.05, self._announce_ready)
        self._update_s: list[float] = []  # wall seconds of each core.update() this diagnostics window
        self._errors = 0
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self._diagnostics_timer = (wall_timer(self, 1.0 / diagnostics_rate, self._publish_diagnostics)
                                   if diagnostics_rate > 0 else None)

    def _on_set_parameters(self, params) -> SetParametersResult:
        """Validate gain changes against the core's declaration; they take effect at the next tick."""
        changes = {p.name: _param_default(p.value) for p in params if p.name in self.core.PARAMETERS}
        if not changes:
            return SetParametersResult(successful=True)  # use_sim_time and the like: rclpy handles them
        try:
            self.core.validate({**self.core.params, **self._pending, **changes}, "ros2 param set")
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=f"{exc.key}: {exc.problem}")
        self._pending.update(changes)
        self._inputs += 1
        return SetParametersResult(successful=True)

    def _apply_pending(self, stamp: int) -> None:
        pending, self._pending = self._pending, {}
        changed = self.core.set_parameters(pending, "ros2 param set")
        for key, (old, new) in changed.items():
            old, new = _param_default(old), _param_default(new)
            self.event("parameter_changed", stamp, name=key, old=old, new=new)
            self.get_logger().info(f"{key} changed at t = {stamp * 1e-9:.3f} s: {old} -> {new}")

    def _announce_ready(self) -> None:
        """One controller_ready event once nothing this node publishes can be lost (a launcher waits for it)."""
        n = self.required_subscribers
        if (self._has_reference and self.effort_pub.get_subscription_count() >= n
                and self.state_pub.get_subscription_count() >= n - 1):
            # with its state decimation: the recorder then knows how many <controller>/state messages the run has
            self.event("controller_ready", 0, state_decimation=self.state_decimation)
            self._ready_timer.cancel()

    def event(self, event: str, stamp: int, **fields) -> None:
        self._event.data = ev.make_event(self.get_name(), event, stamp, controller=self.controller_label, **fields)
        self.events_pub.publish(self._event)

    def error_once(self, key: str, stamp: int, message: str) -> None:
        """Log and report a problem once per kind, so a persistent fault does not flood the bag."""
        self._errors += 1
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
        self._inputs += 1
        self._has_reference = True
        self.event("reference_received", 0, points=len(msg.points))
        self.get_logger().info(f"reference_trajectory: {len(msg.points)} points, {traj.interpolation} until "
                               f"t = {traj.times[-1]:.3f} s")

    def _on_commands(self, msg: Float64MultiArray) -> None:
        try:
            self.core.set_command(np.asarray(msg.data, dtype=float))
        except ValueError as exc:
            self.error_once("commands", 0, f"rejected {self.controller_name}/commands: {exc}")
            return
        self._inputs += 1

    def _on_joint_states_raw(self, data: bytes) -> None:
        if self._answered is not None and self._answered[1] == self._inputs and data == self._answered[0]:
            # A repeat (paused sim): the same answer, no update. Its <controller>/state too: the answer to
            # the paused state may have gone out before the recorder matched, the repeat at the start has not.
            self.effort_pub.publish(self._answer)
            if self._answer_diagnostics is not None:
                self.state_pub.publish(self._answer_diagnostics)
            return
        sent = self._sent
        decoded = self._state_codec.decode(data)
        if decoded is None:  # not the sim's canonical layout: full deserialisation and checks
            self._on_joint_states(deserialize_message(data, JointState))
        else:
            stamp, (q, qd, _) = decoded
            if not (np.isfinite(q).all() and np.isfinite(qd).all()):
                self._nonfinite(stamp, q, qd)
            else:
                self._answer_state(stamp, q, qd)
        self._answered = (data, self._inputs) if self._sent != sent else None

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
        q = (np.frombuffer(msg.position, dtype=np.float64) if hasattr(msg.position, "tobytes")
             else np.array(msg.position))
        qd = (np.frombuffer(msg.velocity, dtype=np.float64) if hasattr(msg.velocity, "tobytes")
              else np.array(msg.velocity))
        if self._order is not None:
            q, qd = q[self._order], qd[self._order]
        if not (np.isfinite(q).all() and np.isfinite(qd).all()):
            self._nonfinite(stamp, q, qd)
            return
        self._answer_state(stamp, q, qd)

    def _nonfinite(self, stamp: int, q: np.ndarray, qd: np.ndarray) -> None:
        bad = [JOINT_NAMES[i] for i in np.flatnonzero(~(np.isfinite(q) & np.isfinite(qd)))]
        self.error_once("nan", stamp, f"non-finite measurement on {bad} at t = {stamp * 1e-9:.3f} s: zero effort sent")
        self._publish(stamp, np.zeros(N_JOINTS))

    def _answer_state(self, stamp: int, q: np.ndarray, qd: np.ndarray) -> None:
        t = stamp * 1e-9
        if self.core.is_active and not self._stepped and stamp == self._activated_ns:
            # The sim has not stepped since activation (paused, its state repeated) and this state or the
            # inputs changed: the answers so far were never applied, the run starts from this one.
            self.core.deactivate()
            self._ticks = 0
        if self._pending:
            self._apply_pending(stamp)
        if not self.core.is_active:
            self.core.activate(t, q, qd)
            self._activated_ns, self._stepped = stamp, False
        t0 = time.perf_counter()
        tau = self.core.update(t, q, qd)
        if self._diagnostics_timer is not None:
            self._update_s.append(time.perf_counter() - t0)
        self._publish(stamp, tau)

    def _publish_diagnostics(self) -> None:
        """The controller's statistics, as ros2_control's controller manager reports them: answers sent,
        the core's update time this window (mean, p99, max), errors."""
        durations, self._update_s = self._update_s, []
        values = {"controller": self.controller_label, "active": self.core.is_active, "answers": self._sent,
                  "updates_this_window": len(durations), "errors": self._errors,
                  **{f"update_{k}": v for k, v in durations_us(durations).items()}}
        level = 1 if self._errors else 0
        message = f"{self.controller_label}: {self._sent} answers"
        if self._errors:
            message += f", {self._errors} errors"
        self.diagnostics_pub.publish(diagnostic_array(self._activated_ns or 0, f"{self.get_fully_qualified_name()}: "
                                                      "controller", level, message, values))

    def _publish(self, stamp: int, tau: np.ndarray) -> None:
        self._answer = self._command_codec.encode(stamp, tau)
        self._stepped = self._stepped or stamp != self._activated_ns
        self._sent += 1
        self.effort_pub.publish(self._answer)
        self._ticks += 1
        self._answer_diagnostics = None
        if self.state_decimation and self._ticks % self.state_decimation == 1 % self.state_decimation:
            values = np.concatenate(([stamp * 1e-9], self.core.state_values()))
            self._answer_diagnostics = self._state_encoder.encode(values)
            self.state_pub.publish(self._answer_diagnostics)


def main(args=None) -> None:
    sys.exit(run_node(ControllerNode, "controller_node", args))


if __name__ == "__main__":
    main()
