"""``sim_node``: the PyBullet Panda on topics (a thin adapter around :class:`PandaPlant`).

Publishes ``joint_states`` every control tick (the measurement of the
``scenario``'s sensor model; when it is not exact, also ``ground_truth/joint_states``,
the simulator's state at the same stamp) and ``clock`` at the rate of the
``clock_rate`` parameter (0 = every physics step; stamps carry sim time, so no
node needs the clock to place a message), takes ``effort_command`` and
``disturbance``, reports on ``events``. Starts paused; ``~/start`` begins the run,
``~/reset`` puts it back at the initial pose.

The 1 kHz topics go out as serialized CDR (``panda_bench_sim.cdr``, the bytes the
in-process engine records) and ``effort_command`` is taken serialized: a message in
the canonical layout is read in place, any other one (reordered names, a typed
publisher's padding) through rclpy's deserialiser and the full checks.

Lockstep (default): ``joint_states`` for tick k goes out, and the plant steps
only once the ``effort_command`` stamped with tick k has arrived, so results
depend on the configuration alone. Free-run: the plant steps at wall-clock rate
with the latest command, and missed deadlines and command latency are reported.
"""
from __future__ import annotations

import bisect
import math
import sys
import threading
import time

import numpy as np
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from . import events as ev
from . import scenario as sc
from .cdr import JointStateEncoder, encode_clock, encode_string
from .config import ConfigError, clock_interval_steps
from .core import PandaPlant, SimulationDiverged, load_preset, robot_description
from .panda import JOINT_NAMES, N_JOINTS, READY_POSE, JointNameError, joint_index, outside_limits
from .ros_io import (LATCHED_ALL_QOS, LATCHED_QOS, NS_PER_S, STREAM_QOS, make_executor, run_node,
                     spin_until_stopped, stamp_ns)

MODES = ("lockstep", "free_run")


def _descriptor(description: str, lo: float | None = None, hi: float | None = None) -> ParameterDescriptor:
    d = ParameterDescriptor(description=description)
    if lo is not None:
        d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    return d


class SimNode(Node):
    def __init__(self, **kwargs):
        super().__init__("sim_node", **kwargs)
        self.declare_parameter("plant", "gaz2019", _descriptor("plant preset name (config/plant/<name>.yaml) or YAML path"))
        self.declare_parameter("scenario", "ideal", _descriptor(
            "scenario name (config/scenarios/<name>.yaml) or YAML path: sensors, actuation, mismatch, payload, pushes"))
        self.declare_parameter("seed", 0, _descriptor("seed of every random draw of the scenario (>= 0)"))
        self.declare_parameter("initial_pose", READY_POSE.tolist(), _descriptor("initial joint positions, rad (7 values)"))
        self.declare_parameter("physics_step", 0.001, _descriptor("physics step, s", 1e-5, 0.01))
        self.declare_parameter("control_period", 0.001,
                               _descriptor("control period, s; a whole multiple of physics_step", 1e-5, 1.0))
        self.declare_parameter("mode", "lockstep", _descriptor("lockstep (deterministic) or free_run (wall clock)"))
        self.declare_parameter("lockstep_timeout", 5.0,
                               _descriptor("wall-clock seconds to wait for a command before the run fails", 0.01, 3600.0))
        self.declare_parameter("stop_time", 0.0, _descriptor("sim time at which the run ends, s; 0 = never", 0.0, 1e7))
        self.declare_parameter("gravity_compensation", False,
                               _descriptor("add g(q) inside the plant (Franka's effort-without-gravity convention)"))
        self.declare_parameter("clock_rate", 0.0, _descriptor(
            "rate of /clock in sim time, Hz; 0 = every physics step (Gazebo's plugin: 10 Hz); the clock period "
            "must be a whole multiple of physics_step", 0.0, 1e6))
        self.declare_parameter("autostart", False, _descriptor("start stepping right away instead of waiting for ~/start"))
        self.declare_parameter("required_state_subscribers", 0, ParameterDescriptor(
            description="~/start is refused until joint_states has this many matched subscriptions (no lost ticks)"))
        self.declare_parameter("required_clock_subscribers", 0, ParameterDescriptor(
            description="~/start is refused until clock has this many matched subscriptions"))
        p = {name: self.get_parameter(name).value for name in
             ("plant", "scenario", "seed", "initial_pose", "physics_step", "control_period", "mode", "lockstep_timeout", "stop_time",
              "gravity_compensation", "autostart", "required_state_subscribers", "required_clock_subscribers",
              "clock_rate")}
        src = "sim_node parameters"
        if p["mode"] not in MODES:
            raise ConfigError(src, "mode", f"expected one of {', '.join(MODES)}, got {p['mode']!r}")
        q0 = np.asarray(p["initial_pose"], dtype=float)
        if q0.shape != (N_JOINTS,) or not np.all(np.isfinite(q0)):
            raise ConfigError(src, "initial_pose", f"expected {N_JOINTS} finite numbers, got {list(p['initial_pose'])}")
        if outside_limits(q0):
            raise ConfigError(src, "initial_pose", f"outside the joint limits at {outside_limits(q0)}")
        ratio = p["control_period"] / p["physics_step"]
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(src, "control_period", f"{p['control_period']} s is not a whole multiple of "
                              f"physics_step {p['physics_step']} s")
        self.preset = load_preset(p["plant"])
        self.scenario = sc.load_scenario(p["scenario"])
        seed = sc.check_seed(p["seed"], f"{src}: seed")
        self.plant = PandaPlant(self.preset, p["physics_step"], p["gravity_compensation"], scenario=self.scenario,
                                seed=seed, control_period=p["control_period"])
        self.q0 = sc.initial_pose(q0, self.plant.draws)
        self.mode = p["mode"]
        self.substeps = int(round(ratio))
        self.physics_ns = int(round(p["physics_step"] * NS_PER_S))
        self.period_ns = self.physics_ns * self.substeps
        self.clock_every = clock_interval_steps(float(p["clock_rate"]), self.physics_ns, src)
        self.lockstep_timeout = p["lockstep_timeout"]
        self.n_ticks = int(round(p["stop_time"] * NS_PER_S / self.period_ns)) if p["stop_time"] > 0 else None
        self.required_subscribers = {"joint_states": p["required_state_subscribers"],
                                     "clock": p["required_clock_subscribers"]}

        self.clock_pub = self.create_publisher(Clock, "clock", STREAM_QOS)
        self.state_pub = self.create_publisher(JointState, "joint_states", STREAM_QOS)
        # The truth, for the recorder only (controllers never subscribe); absent when it equals the measurement.
        self.truth_pub = (self.create_publisher(JointState, "ground_truth/joint_states", STREAM_QOS)
                          if self.scenario.publishes_ground_truth else None)
        self.events_pub = self.create_publisher(String, "events", LATCHED_ALL_QOS)
        # The plant's URDF, latched, as robot_state_publisher offers it: RViz, Foxglove and the bag see the arm.
        self.description_pub = self.create_publisher(String, "robot_description", LATCHED_QOS)
        self.description_pub.publish(encode_string(robot_description(self.preset)))  # canonical CDR, as recorded
        self.create_subscription(JointState, "effort_command", self._on_command_raw, STREAM_QOS, raw=True)
        self.create_subscription(WrenchStamped, "disturbance", self._on_disturbance, LATCHED_ALL_QOS)
        # ~/start and ~/reset live on a companion node spun in its own thread: rclpy's fast events
        # executor (used for the 1 kHz topics) does not serve services in this rclpy release.
        self._lock = threading.RLock()
        self.service_node = Node(f"{self.get_name()}_services", namespace=self.get_namespace(), context=self.context,
                                 start_parameter_services=False)
        base = self.get_fully_qualified_name()
        self.service_node.create_service(Trigger, f"{base}/start", self._on_start)
        self.service_node.create_service(Trigger, f"{base}/reset", self._on_reset)

        self._state_codec = JointStateEncoder(JOINT_NAMES)  # joint_states and ground_truth/joint_states
        self._command_codec = JointStateEncoder(JOINT_NAMES, ("effort",))
        self._event_msg = String()
        # Disturbance schedule: (stamp_ns, arrival order, link, force, torque), applied in stamp order.
        self._schedule: list[tuple[int, int, str, list, list]] = []
        self._arrivals = 0
        for p_ in self.plant.draws.pushes if self.plant.draws is not None else ():  # the scenario's drawn pushes
            for stamp, force in ((p_.start_ns, list(p_.force)), (p_.end_ns, [0.0, 0.0, 0.0])):
                self._schedule.append((stamp, self._arrivals, p_.link, force, [0.0, 0.0, 0.0]))
                self._arrivals += 1
        self._schedule.sort(key=lambda e: e[:2])
        self._reset_run()
        self._watchdog = self.create_timer(0.05, self._check_timeout)
        self.get_logger().info(f"plant '{self.preset.name}', scenario '{self.scenario.name}' (seed {seed}), {self.mode}, control {self.period_ns / 1e6:g} ms, "
                               f"physics {self.physics_ns / 1e6:g} ms, paused until ~/start")
        if p["autostart"]:
            self.start()

    # -- run state ---------------------------------------------------------------------------
    def _reset_run(self) -> None:
        self.plant.reset(self.q0)
        self.tick = 0
        self.physics_steps = 0
        self.clock_messages = 0
        self.running = False
        self.finished = False
        self.status = None
        self._next_disturbance = 0
        self._active_disturbance = None
        self._last_publish_wall = None
        self._latencies: list[float] = []
        self._published_wall: dict[int, float] = {}  # free-run: stamp → wall time of its joint_states
        self._missed = 0
        self._command_stamp_ns = None

    @property
    def now_ns(self) -> int:
        return self.physics_steps * self.physics_ns

    def event(self, event: str, **fields) -> None:
        self._event_msg.data = ev.make_event("sim", event, self.now_ns, **fields)
        self.events_pub.publish(self._event_msg)

    def error(self, message: str, fail: bool = True) -> None:
        self.get_logger().error(message)
        self.event(ev.ERROR, message=message)
        if fail and self.running:
            self.finish("failed", message)

    def start(self) -> tuple[bool, str]:
        if self.running:
            return False, "already running"
        if self.finished:
            return False, "run finished; call ~/reset first"
        wiring = [("joint_states", self.state_pub), ("clock", self.clock_pub)]
        if self.truth_pub is not None:  # the recorder: every joint_states subscriber but the controller
            wiring.append(("ground_truth/joint_states", self.truth_pub))
        for topic, pub in wiring:
            required = self.required_subscribers.get(topic, max(0, self.required_subscribers["joint_states"] - 1))
            matched = pub.get_subscription_count()
            if matched < required:
                return False, f"not wired yet: {topic} has {matched} of {required} subscriptions matched"
        self.running = True
        self.event(ev.RUN_STARTED, mode=self.mode, period_ns=self.period_ns, physics_ns=self.physics_ns,
                   ticks=self.n_ticks, plant=self.preset.name)
        self._publish_clock()
        self._publish_state()
        if self.mode == "free_run":
            self._next_deadline = time.monotonic() + self.period_ns * 1e-9
        return True, "started"

    def finish(self, status: str, reason: str = "") -> None:
        self.running = False
        self.finished = True
        self.status = status
        fields = {"status": status, "ticks": self.tick, "physics_steps": self.physics_steps,
                  "clock_messages": self.clock_messages}
        if reason:
            fields["reason"] = reason
        if self.mode == "free_run" and self._latencies:
            lat = np.array(self._latencies) * 1e6
            fields.update(missed_deadlines=self._missed, latency_mean_us=float(lat.mean()),
                          latency_p99_us=float(np.percentile(lat, 99)), latency_max_us=float(lat.max()))
        self.event(ev.RUN_FINISHED, **fields)
        self.get_logger().info(f"run {status} at t = {self.now_ns * 1e-9:.3f} s after {self.tick} ticks"
                               + (f": {reason}" if reason else ""))

    # -- publishing --------------------------------------------------------------------------
    def _publish_clock(self) -> None:
        self.clock_pub.publish(encode_clock(self.now_ns))
        self.clock_messages += 1

    def _publish_state(self) -> None:
        if self.truth_pub is not None:
            q, qd, tau = self.plant.state()
            self.truth_pub.publish(self._state_codec.encode(self.now_ns, q, qd, tau))
            q, qd, tau = self.plant.measure()
        else:
            q, qd, tau = self.plant.state()
        self.state_pub.publish(self._state_codec.encode(self.now_ns, q, qd, tau))
        self._last_publish_wall = time.monotonic()
        if self.mode == "free_run":
            self._published_wall[self.now_ns] = self._last_publish_wall
            if len(self._published_wall) > 1000:  # answers older than a second are not coming
                self._published_wall.pop(next(iter(self._published_wall)))

    # -- stepping ----------------------------------------------------------------------------
    def _advance(self) -> None:
        """One control period: the held command through ``substeps`` physics steps, then the next state."""
        last_tick = self.n_ticks is not None and self.tick + 1 >= self.n_ticks
        try:
            for k in range(self.substeps):
                self._apply_due_disturbances()
                self.plant.step()
                self.physics_steps += 1
                # /clock at its rate, and always after the run's last step (clock_interval_steps).
                if self.physics_steps % self.clock_every == 0 or (last_tick and k == self.substeps - 1):
                    self._publish_clock()
        except SimulationDiverged as exc:
            self.error(str(exc))
            return
        self.tick += 1
        if self.n_ticks is not None and self.tick >= self.n_ticks:
            self.finish("completed")
            return
        self._publish_state()

    def _apply_due_disturbances(self) -> None:
        now = self.now_ns
        while self._next_disturbance < len(self._schedule) and self._schedule[self._next_disturbance][0] <= now:
            stamp, _, link, force, torque = self._schedule[self._next_disturbance]
            self._next_disturbance += 1
            self.plant.set_wrench(link, force, torque)
            ending = not any(force) and not any(torque)
            self.event(ev.DISTURBANCE_END if ending else ev.DISTURBANCE_START, link=link, force=force, torque=torque,
                       scheduled_ns=stamp)

    # -- callbacks ---------------------------------------------------------------------------
    def _on_command_raw(self, data: bytes) -> None:
        decoded = self._command_codec.decode(data)
        with self._lock:
            if decoded is None:  # not the canonical layout: full deserialisation and checks
                self._on_command_locked(deserialize_message(data, JointState))
            elif self.running:
                stamp, (tau,) = decoded
                self._apply_command(stamp, tau)

    def _on_command_locked(self, msg) -> None:
        if not self.running:
            return
        stamp = stamp_ns(msg.header.stamp)
        where = f"effort_command at t = {stamp * 1e-9:.3f} s"
        try:
            order = joint_index(msg.name, where) if msg.name else None
        except JointNameError as exc:
            self.error(f"rejected {exc}")
            return
        if len(msg.effort) != N_JOINTS:
            self.error(f"rejected {where}: {len(msg.effort)} effort values, expected {N_JOINTS}")
            return
        tau = np.frombuffer(msg.effort, dtype=np.float64) if hasattr(msg.effort, "tobytes") else np.array(msg.effort)
        if order is not None:
            tau = tau[order]
        self._apply_command(stamp, tau)

    def _apply_command(self, stamp: int, tau: np.ndarray) -> None:
        if not np.isfinite(tau).all():
            bad = [JOINT_NAMES[i] for i in np.flatnonzero(~np.isfinite(tau))]
            self.error(f"rejected effort_command at t = {stamp * 1e-9:.3f} s: NaN or infinite effort on {bad}")
            return
        if self.mode == "lockstep":
            if stamp != self.now_ns:
                kind = "stale" if stamp < self.now_ns else "future"
                self.error(f"rejected effort_command at t = {stamp * 1e-9:.3f} s: {kind} stamp, the current tick "
                           f"is t = {self.now_ns * 1e-9:.3f} s")
                return
            self.plant.set_effort(tau)
            self._advance()
        else:
            self.plant.set_effort(tau)
            published = self._published_wall.pop(stamp, None)
            if published is not None:  # command latency: joint_states out → its answer in
                self._latencies.append(time.monotonic() - published)

    def _on_disturbance(self, msg: WrenchStamped) -> None:
        with self._lock:
            self._on_disturbance_locked(msg)

    def _on_disturbance_locked(self, msg) -> None:
        link = msg.header.frame_id
        stamp = stamp_ns(msg.header.stamp)
        if link not in self.plant.link_names:
            self.error(f"rejected disturbance at t = {stamp * 1e-9:.3f} s: unknown link '{link}'; known: "
                       f"{', '.join(self.plant.link_names)}", fail=False)
            return
        f, m = msg.wrench.force, msg.wrench.torque
        force, torque = [f.x, f.y, f.z], [m.x, m.y, m.z]
        if not all(math.isfinite(v) for v in force + torque):
            self.error(f"rejected disturbance on {link} at t = {stamp * 1e-9:.3f} s: NaN or infinite wrench",
                       fail=False)
            return
        # A stamp in the past means now: it sorts before every pending entry and applies next step.
        # Only during a run: between runs the clock still shows the last run's end, but the next run
        # starts from t = 0 after ~/reset, so a wrench meant for it must keep its stamp.
        if self.running:
            stamp = max(stamp, self.now_ns)
        entry = (stamp, self._arrivals, link, force, torque)
        self._arrivals += 1
        pos = bisect.bisect_right([e[:2] for e in self._schedule], entry[:2], lo=self._next_disturbance)
        self._schedule.insert(pos, entry)
        self.event("disturbance_scheduled", link=link, scheduled_ns=stamp, force=force, torque=torque)

    def _on_start(self, request, response):
        with self._lock:
            response.success, response.message = self.start()
        return response

    def _on_reset(self, request, response):
        with self._lock:
            return self._reset_locked(response)

    def _reset_locked(self, response):
        self._reset_run()  # the latched disturbance schedule stays and replays from its start
        self.event("reset")
        response.success, response.message = True, "reset to the initial pose, paused"
        return response

    def _check_timeout(self) -> None:
        with self._lock:
            self._check_timeout_locked()

    def _check_timeout_locked(self) -> None:
        if not self.running:
            return
        if self.mode == "free_run":
            return
        waited = time.monotonic() - self._last_publish_wall
        if waited > self.lockstep_timeout:
            self.error(f"no command from controller for t = {self.now_ns * 1e-9:.3f} s "
                       f"(waited {waited:.1f} s wall clock, lockstep_timeout {self.lockstep_timeout:g} s)")

    # -- free-run loop -----------------------------------------------------------------------
    def free_run_step_if_due(self) -> float:
        """Step when the wall-clock deadline has passed; returns seconds until the next deadline."""
        if not (self.running and self.mode == "free_run"):
            return 0.01
        now = time.monotonic()
        if now < self._next_deadline:
            return self._next_deadline - now
        if now - self._next_deadline > self.period_ns * 1e-9:
            self._missed += 1
        self._next_deadline += self.period_ns * 1e-9
        self._advance()
        return max(0.0, self._next_deadline - time.monotonic())


class _SimRunner(SimNode):
    def spin(self) -> None:
        from rclpy.executors import SingleThreadedExecutor

        services = SingleThreadedExecutor(context=self.context)
        services.add_node(self.service_node)
        thread = threading.Thread(target=spin_until_stopped, args=(services,), daemon=True)
        thread.start()
        executor = make_executor()
        executor.add_node(self)
        if self.mode == "lockstep":
            spin_until_stopped(executor)
        else:
            spin_until_stopped(executor, lambda: min(self._free_run_step(), 0.01))
        thread.join(timeout=1.0)

    def _free_run_step(self) -> float:
        with self._lock:
            return self.free_run_step_if_due()

    def close(self) -> None:
        self.plant.close()
        self.service_node.destroy_node()


def main(args=None) -> None:
    sys.exit(run_node(_SimRunner, "sim_node", args))


if __name__ == "__main__":
    main()
