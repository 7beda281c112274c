"""``sim_node``: the PyBullet Panda on topics (a thin adapter around :class:`PandaPlant`).

Publishes ``joint_states`` every control tick (the measurement of the
``scenario``'s sensor model; when it is not exact, also ``ground_truth/joint_states``,
the simulator's state at the same stamp) and ``clock`` at the rate of the
``clock_rate`` parameter (0 = every physics step; stamps carry sim time, so no
node needs the clock to place a message), takes ``effort_command`` and
``disturbance``, reports on ``events``. Starts paused; ``~/start`` begins the run,
``~/reset`` puts it back at the initial pose.

While paused (before the start, after ``~/reset``) it repeats the state it stands in on
``joint_states`` (and ``ground_truth/joint_states``) and its sim time on ``clock`` every
1/``paused_state_rate`` s of wall clock, stamped with the sim time (0), as a ``ros2 topic echo`` user
expects: the very bytes the run's first tick will publish (tick 0's measurement is taken once, so a
noisy sensor's stream is not advanced by the repeats). A controller may answer them; the sim ignores commands while
paused, and after the start a re-sent answer for tick 0 that equals the applied one.

The 1 kHz topics go out as serialized CDR (``panda_bench_sim.contract.cdr``, the bytes the
in-process engine records) and ``effort_command`` is taken serialized: a message in
the canonical layout is read in place, any other one (reordered names, a typed
publisher's padding) through rclpy's deserialiser and the full checks.

The run's length and start pose come from the task when not given: with
``stop_time`` 0 the run ends at the last point of ``reference_trajectory`` (the
task's end), and an unset ``initial_pose`` is its first point. ``autostart``
starts the run by itself once it is wired (the subscriber counts and the
``*_ready`` events of ``required_ready``), as ``panda-bench run`` does.

Lockstep (default): ``joint_states`` for tick k goes out, and the plant steps
only once the ``effort_command`` stamped with tick k has arrived, so results
depend on the configuration alone. Free-run: the plant steps at wall-clock rate
with the latest command, and missed deadlines and command latency are reported.
A recorder that reports its progress on ``recorder_progress`` takes part in the flow
control (``backlog``): in lockstep the next tick is held while the recorder is too far
behind, and the run fails with the reason when it makes no progress for
``lockstep_timeout``; a free run ends when the recorder falls too far behind.
A malformed command ends the run when the controller is the only publisher of
``effort_command``; with other publishers on the topic it may be a stranger's,
so it is rejected with a ``command_rejected`` event and the run goes on.
"""
from __future__ import annotations

import bisect
import math
import sys
import threading
import time

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from panda_bench_sim.contract.messages import NS_PER_S, stamp_ns, trajectory_from_msg
from panda_bench_sim.contract.qos import DISTURBANCE_QOS, LATCHED_ALL_QOS, LATCHED_QOS, STREAM_QOS
from panda_bench_sim.ros_io import DIAGNOSTICS_TOPIC, diagnostic_array, durations_us

from . import scenario as sc
from .backlog import FREE_RUN_LIMIT_TICKS, REPORT_HOLD_S, RecorderBacklog
from .contract import events as ev
from .contract.cdr import JointStateEncoder, encode_clock, encode_string
from .contract.config import ConfigError, clock_interval_steps
from .contract.panda import JOINT_NAMES, N_JOINTS, READY_POSE, JointNameError, joint_index, outside_limits
from .contract.physics import check_physics
from .contract.topics import RECORDER_PROGRESS
from .core import PandaPlant, ReflexStop, RunStopped, load_preset
from .kinematics import Kinematics
from .limits import answer_latency
from .pacing import Pacer
from .ros_io import descriptor, make_executor, run_node, spin_until_stopped, wall_timer
from .tf import MISSING_TF2_MSGS, TfBroadcaster, tf_message_type

MODES = ("lockstep", "free_run")
# Cannot change while the node runs: `ros2 param set` answers that they are read-only.
_FIXED = dict(read_only=True)


class SimNode(Node):
    def __init__(self, **kwargs):
        super().__init__("sim_node", **kwargs)
        self.declare_parameter("plant", "gaz2019", descriptor(
            "plant preset name (config/plant/<name>.yaml) or YAML path", **_FIXED))
        self.declare_parameter("scenario", "ideal", descriptor(
            "scenario name (config/scenarios/<name>.yaml) or YAML path: sensors, actuation, mismatch, payload, pushes",
            **_FIXED))
        self.declare_parameter("seed", 0, descriptor("seed of every random draw of the scenario (>= 0)", **_FIXED))
        # [] defaults: dynamic typing, as an uninitialised parameter would break `ros2 param dump` (rclpy).
        self.declare_parameter("initial_pose", [], descriptor(
            "initial joint positions, rad (7 values); [] = the first point of reference_trajectory (the task's "
            "start pose), the ready pose until one arrives", dynamic_typing=True, **_FIXED))
        self.declare_parameter("physics", "", descriptor(
            "physics engine: pybullet or mujoco; \"\" = the plant preset's (PyBullet by default)", **_FIXED))
        self.declare_parameter("physics_step", 0.001, descriptor("physics step, s", 1e-5, 0.01, **_FIXED))
        self.declare_parameter("control_period", 0.001,
                               descriptor("control period, s; a whole multiple of physics_step", 1e-5, 1.0, **_FIXED))
        self.declare_parameter("mode", "lockstep", descriptor("lockstep (deterministic) or free_run (wall clock)",
                                                              **_FIXED))
        self.declare_parameter("lockstep_timeout", 5.0,
                               descriptor("wall-clock seconds to wait for a command before the run fails", 0.01,
                                          3600.0))
        self.declare_parameter("stop_time", 0.0, descriptor(
            "sim time at which the run ends, s; 0 = at the end of reference_trajectory (the task's length), "
            "never without one", 0.0, 1e7, **_FIXED))
        self.declare_parameter("gravity_compensation", False,
                               descriptor("add g(q) inside the plant (Franka's effort-without-gravity convention)",
                                          **_FIXED))
        self.declare_parameter("clock_rate", 0.0, descriptor(
            "rate of /clock in sim time, Hz; 0 = every physics step (Gazebo's plugin: 10 Hz); the clock period "
            "must be a whole multiple of physics_step", 0.0, 1e6, **_FIXED))
        self.declare_parameter("paused_state_rate", 10.0, descriptor(
            "while paused (before ~/start, after ~/reset): joint_states (and ground_truth/joint_states) repeated "
            "at this wall-clock rate, Hz, stamped with the sim time; the bytes of the run's first tick; 0 = none",
            0.0, 1000.0, **_FIXED))
        self.declare_parameter("diagnostics_rate", 1.0, descriptor(
            "wall-clock rate of the status on /diagnostics (ticks, answer waits, rejected commands), Hz; 0 = off",
            0.0, 100.0, **_FIXED))
        self.declare_parameter("tf_rate", 50.0, descriptor(
            "rate of /tf (every moving link, from the simulator's state, as robot_state_publisher sends it) in sim "
            "time, Hz; its period must be a whole multiple of control_period; 0 = no /tf and /tf_static",
            0.0, 1000.0, **_FIXED))
        self.declare_parameter("pace", 0.0, descriptor(
            "lockstep: hold the run to this multiple of real time, for a viewer (1 = real time); 0 = as fast as "
            "the controller answers. Changes no result", 0.0, 1000.0, **_FIXED))
        self.declare_parameter("autostart", False, descriptor(
            "start by itself once the run is wired (required_* below; without required_ready, once a controller "
            "publishes effort_command) instead of waiting for ~/start", **_FIXED))
        self.declare_parameter("required_state_subscribers", 0, descriptor(
            "the run starts only once joint_states has this many matched subscriptions (no lost ticks)", **_FIXED))
        self.declare_parameter("required_clock_subscribers", 0, descriptor(
            "the run starts only once clock has this many matched subscriptions", **_FIXED))
        self.declare_parameter("required_ready", [], descriptor(
            "node names whose *_ready event (on events) the run waits for, e.g. [controller_node, task_node, "
            "recorder_node]; a task_ready also makes it wait for the task's disturbances", dynamic_typing=True,
            **_FIXED))
        p = {name: self.get_parameter(name).value for name in
             ("plant", "scenario", "seed", "initial_pose", "physics", "physics_step", "control_period", "mode",
              "lockstep_timeout", "stop_time", "gravity_compensation", "autostart", "required_state_subscribers",
              "required_clock_subscribers", "required_ready", "clock_rate", "paused_state_rate",
              "diagnostics_rate", "tf_rate", "pace")}
        src = "sim_node parameters"
        if p["mode"] not in MODES:
            raise ConfigError(src, "mode", f"expected one of {', '.join(MODES)}, got {p['mode']!r}")
        ready = p["required_ready"]
        if not isinstance(ready, (list, tuple)) or not all(isinstance(n, str) for n in ready):
            raise ConfigError(src, "required_ready", f"expected a list of node names, got {ready!r}")
        pose = p["initial_pose"]
        if isinstance(pose, (str, bool)) or not isinstance(pose, (list, tuple)) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in pose):
            raise ConfigError(src, "initial_pose", f"expected {N_JOINTS} numbers, got {pose!r}")
        self.pose_from_reference = len(pose) == 0
        q0 = READY_POSE.copy() if self.pose_from_reference else np.asarray(pose, dtype=float)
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
        physics = check_physics(p["physics"], src, "physics") if p["physics"] else None
        try:
            self.plant = PandaPlant(self.preset, p["physics_step"], p["gravity_compensation"], scenario=self.scenario,
                                    seed=seed, control_period=p["control_period"], physics=physics)
        except ValueError as exc:  # an option the scenario excludes (gravity_compensation on fci)
            raise ConfigError(src, "gravity_compensation", str(exc)) from None
        self.q0 = sc.initial_pose(q0, self.plant.draws)
        self.mode = p["mode"]
        if p["pace"] > 0 and self.mode == "free_run":
            raise ConfigError(src, "pace", "free_run already runs at the wall clock's rate; pace is for lockstep")
        self._pacer = Pacer(p["pace"])
        self.substeps = int(round(ratio))
        self.physics_ns = int(round(p["physics_step"] * NS_PER_S))
        self.period_ns = self.physics_ns * self.substeps
        self.clock_every = clock_interval_steps(float(p["clock_rate"]), self.physics_ns, src)
        self.lockstep_timeout = p["lockstep_timeout"]
        self.n_ticks = int(round(p["stop_time"] * NS_PER_S / self.period_ns)) if p["stop_time"] > 0 else None
        self.length_from_reference = self.n_ticks is None
        self.autostart = p["autostart"]
        self.required_subscribers = {"joint_states": p["required_state_subscribers"],
                                     "clock": p["required_clock_subscribers"]}
        self.required_ready = set(p["required_ready"] or ())
        self.ready: dict[str, dict] = {}  # node name → its *_ready event
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.clock_pub = self.create_publisher(Clock, "clock", STREAM_QOS)
        self.state_pub = self.create_publisher(JointState, "joint_states", STREAM_QOS)
        # The truth, for the recorder only (controllers never subscribe); absent when it equals the measurement.
        self.truth_pub = (self.create_publisher(JointState, "ground_truth/joint_states", STREAM_QOS)
                          if self.scenario.publishes_ground_truth else None)
        self.events_pub = self.create_publisher(String, "events", LATCHED_ALL_QOS)
        # The plant's URDF, latched, as robot_state_publisher offers it: RViz, Foxglove and the bag see the arm.
        self.description_pub = self.create_publisher(String, "robot_description", LATCHED_QOS)
        self.description_pub.publish(encode_string(self.plant.robot_description()))  # canonical CDR, as recorded
        self._tf = None  # /tf every tf_every ticks (and while paused), from the truth
        if p["tf_rate"] > 0:
            self.tf_every = clock_interval_steps(float(p["tf_rate"]), self.period_ns, src, "tf_rate")
            tf_message = tf_message_type()
            if tf_message is None:
                self.get_logger().warning(f"tf_rate {p['tf_rate']:g} Hz: {MISSING_TF2_MSGS}")
            else:
                kinematics = Kinematics.from_string(self.plant.robot_description(), "the plant's robot_description")
                self._tf = TfBroadcaster(self, kinematics, tf_message)
        self._command_sub = self.create_subscription(JointState, "effort_command", self._on_command_raw, STREAM_QOS,
                                                     raw=True)
        self.create_subscription(WrenchStamped, "disturbance", self._on_disturbance, DISTURBANCE_QOS)
        self.create_subscription(JointTrajectory, "reference_trajectory", self._on_reference, LATCHED_QOS)
        if self.required_ready:
            self.create_subscription(String, "events", self._on_event, LATCHED_ALL_QOS)
        self._lock = threading.RLock()  # free-run stepping runs beside the executor's callbacks
        self.create_service(Trigger, "~/start", self._on_start)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self._command_topic = self.resolve_topic_name("effort_command")
        self._waits: list[float] = []  # lockstep: wall seconds from joint_states out to its command, this window
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        rate = float(p["diagnostics_rate"])
        self._diagnostics_timer = wall_timer(self, 1.0 / rate, self._publish_diagnostics) if rate > 0 else None
        self._command_publishers: set[str] = set()  # every node seen publishing effort_command this run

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
        self._backlog = RecorderBacklog(self.period_ns)
        self.create_subscription(Time, RECORDER_PROGRESS, self._on_recorder_progress, LATCHED_QOS)
        self._reset_run()
        self._watchdog = wall_timer(self, 0.05, self._check_timeout)
        rate = float(p["paused_state_rate"])
        self._paused_timer = wall_timer(self, 1.0 / rate, self._publish_paused_state) if rate > 0 else None
        self._graph_poll = wall_timer(self, 1.0, self._poll_command_publishers)
        waits = "autostart once wired" if self.autostart else "paused until ~/start"
        self.get_logger().info(f"plant '{self.preset.name}' on {self.plant.physics}, scenario '{self.scenario.name}' "
                               f"(seed {seed}), "
                               f"{self.mode}, control {self.period_ns / 1e6:g} ms, "
                               f"physics {self.physics_ns / 1e6:g} ms, "
                               f"{waits}")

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
        self._latencies: list[float] = []  # wall s from each joint_states going out to its answer, this run
        self._published_wall: dict[int, float] = {}  # free-run: stamp → wall time of its joint_states
        self._missed = 0
        self._command_stamp_ns = None
        self._rejected = 0
        self._autostart_waiting = ""
        self._first_state = None  # tick 0's (truth, measurement) bytes, taken once (the paused state's too)
        self._first_command = None  # the command applied at tick 0
        self._backlog.reset()

    @property
    def now_ns(self) -> int:
        return self.physics_steps * self.physics_ns

    def event(self, event: str, **fields) -> None:
        self._event_msg.data = ev.make_event("sim", event, self.now_ns, **fields)
        self.events_pub.publish(self._event_msg)

    def error(self, message: str, fail: bool = True, **fields) -> None:
        self.get_logger().error(message)
        self.event(ev.ERROR, message=message, **fields)
        if fail and self.running:
            self.finish("failed", message)

    def start(self) -> tuple[bool, str]:
        if self.running:
            return False, "already running"
        if self.finished:
            return False, "run finished; call ~/reset first"
        unwired = self.unwired()
        if unwired:
            return False, f"not wired yet: {unwired}"
        self.running = True
        self._command_publishers = set(self._publisher_names())
        self.event(ev.RUN_STARTED, mode=self.mode, period_ns=self.period_ns, physics_ns=self.physics_ns,
                   ticks=self.n_ticks, plant=self.preset.name)
        self._publish_clock()
        self._pacer.start(self.now_ns)
        self._publish_state(self._first_messages())
        self._publish_tf()
        if self.mode == "free_run":
            self._next_deadline = time.monotonic() + self.period_ns * 1e-9
        return True, "started"

    def unwired(self) -> str:
        """What the run still waits for before it may start ("" when wired)."""
        wiring = [("joint_states", self.state_pub), ("clock", self.clock_pub)]
        if self.truth_pub is not None:  # the recorder: every joint_states subscriber but the controller
            wiring.append(("ground_truth/joint_states", self.truth_pub))
        for topic, pub in wiring:
            required = self.required_subscribers.get(topic, max(0, self.required_subscribers["joint_states"] - 1))
            matched = pub.get_subscription_count()
            if matched < required:
                return f"{topic} has {matched} of {required} subscriptions matched"
        if self.autostart and not self.required_ready and (self._command_sub.get_publisher_count() < 1
                                                           or self.state_pub.get_subscription_count() < 1):
            # autostart without required_ready still waits for a controller (publishing effort_command and
            # reading joint_states): a run without one fails after lockstep_timeout on its first tick
            return "no controller yet (an effort_command publisher reading joint_states)"
        missing = sorted(self.required_ready - set(self.ready))
        if missing:
            return f"no *_ready event yet from {', '.join(missing)}"
        task = self.ready.get("task_node")
        if task is not None and len(self._schedule) < int(task.get("disturbances", 0)):
            return f"{len(self._schedule)} of the task's {task['disturbances']} disturbance messages received"
        if "task_node" in self.required_ready and self.n_ticks is None:
            return "no reference_trajectory yet (the run's length)"
        return ""

    def finish(self, status: str, reason: str = "") -> None:
        self.running = False
        self.finished = True
        self.status = status
        fields = {"status": status, "ticks": self.tick, "physics_steps": self.physics_steps,
                  "clock_messages": self.clock_messages}
        if reason:
            fields["reason"] = reason
        if self.mode == "free_run":
            fields["missed_deadlines"] = self._missed
        # Wall clock (events.WALL_CLOCK_FIELDS): in the bag's status, not in its events.
        if self._latencies:
            fields["answer_latency"] = answer_latency(self._latencies, self.period_ns * 1e-9)
        self._backlog.release(time.monotonic())
        if self._backlog.holds:
            fields["recorder_backlog"] = self._backlog.stats(time.monotonic())
        self.event(ev.RUN_FINISHED, **fields)
        self.get_logger().info(f"run {status} at t = {self.now_ns * 1e-9:.3f} s after {self.tick} ticks"
                               + (f": {reason}" if reason else ""))

    # -- publishing --------------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        """The sim's status, as ros2_control's controller manager reports it: state, ticks, the wait for each
        answer (lockstep, this window), rejected commands, missed deadlines (free run), holds for the recorder."""
        with self._lock:
            waits, self._waits = self._waits, []
            state = "running" if self.running else "finished" if self.finished else "paused"
            level = 2 if self.status == "failed" else 1 if self._rejected else 0
            values = {"state": state, "mode": self.mode, "tick": self.tick, "sim_time_s": self.now_ns * 1e-9,
                      "rejected_commands": self._rejected, "missed_deadlines": self._missed,
                      "answers_this_window": len(waits), "recorder_holds": self._backlog.holds,
                      "waiting_for_recorder": self._backlog.holding,
                      **{f"answer_wait_{k}": v for k, v in durations_us(waits).items()}}
            message = f"{state}, tick {self.tick}" + (f", {self._rejected} commands rejected" if self._rejected else "")
            self.diagnostics_pub.publish(diagnostic_array(self.now_ns, f"{self.get_fully_qualified_name()}: simulation",
                                                          level, message, values))

    # -- publishing (the run's topics) -------------------------------------------------------
    def _publish_clock(self) -> None:
        self.clock_pub.publish(encode_clock(self.now_ns))
        self.clock_messages += 1

    def _state_messages(self) -> tuple[bytes | None, bytes]:
        """(ground truth or None, measurement) of now, as CDR; the measurement advances the sensor model."""
        truth = None
        if self.truth_pub is not None:
            q, qd, tau = self.plant.state()
            truth = self._state_codec.encode(self.now_ns, q, qd, tau)
            q, qd, tau = self.plant.measure()
        else:
            q, qd, tau = self.plant.state()
        return truth, self._state_codec.encode(self.now_ns, q, qd, tau)

    def _first_messages(self) -> tuple[bytes | None, bytes]:
        """Tick 0's messages, measured once per reset of the plant: the paused state repeats them, the start
        publishes them, so the repeats leave the noise stream (and the run's bag) as they were."""
        if self._first_state is None:
            self._first_state = self._state_messages()
        return self._first_state

    def _publish_paused_state(self) -> None:
        with self._lock:
            if not (self.running or self.finished):
                self._send_state(*self._first_messages())
                # and its sim time, so `ros2 topic echo --once /clock` answers on a paused sim too (a repeat,
                # not counted in the run's clock_messages; the recorder writes each stamp once)
                self.clock_pub.publish(encode_clock(self.now_ns))
                self._publish_tf()

    def _publish_tf(self) -> None:
        if self._tf is not None:
            self._tf.publish(self.now_ns, self.plant.state()[0])

    def _send_state(self, truth: bytes | None, measured: bytes) -> None:
        if truth is not None:
            self.truth_pub.publish(truth)
        self.state_pub.publish(measured)

    def _publish_state(self, messages: tuple[bytes | None, bytes] | None = None) -> None:
        messages = self._state_messages() if messages is None else messages
        self._last_publish_wall = time.monotonic()  # the answer's latency includes sending the state
        self._send_state(*messages)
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
        except RunStopped as exc:  # diverged (a reflex stops at the command, below)
            self.error(str(exc))
            return
        self.tick += 1
        if self.n_ticks is not None and self.tick >= self.n_ticks:
            self.finish("completed")
            return
        behind = self._backlog.behind_ticks(self.now_ns)
        if self.mode == "free_run" and behind > FREE_RUN_LIMIT_TICKS:
            self.error(f"the recorder fell {behind} ticks behind at t = {self.now_ns * 1e-9:.3f} s (a free run "
                       f"cannot wait for it; the limit is {FREE_RUN_LIMIT_TICKS})")
            return
        if self.mode == "lockstep" and self._backlog.must_hold(self.now_ns):
            self._backlog.hold(time.monotonic())  # the tick goes out once the recorder has caught up
            return
        self._publish_tick()

    def _publish_tick(self) -> None:
        """The state of the tick just stepped to (the controller answers it), after the pace's wait."""
        self._pacer.wait(self.now_ns)
        self._publish_state()
        if self._tf is not None and self.tick % self.tf_every == 0:
            self._publish_tf()

    def _on_recorder_progress(self, msg: Time) -> None:
        with self._lock:
            wall = time.monotonic()
            self._backlog.progress(msg.sec * NS_PER_S + msg.nanosec, wall)
            if self._backlog.holding and self.running and not self._backlog.must_hold(self.now_ns):
                self._backlog.release(wall)
                self._publish_tick()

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
        where = f"effort_command stamped t = {stamp * 1e-9:.3f} s"
        try:
            order = joint_index(msg.name, where) if msg.name else None
        except JointNameError as exc:
            self.reject(str(exc))
            return
        if len(msg.effort) != N_JOINTS:
            self.reject(f"{where}: {len(msg.effort)} effort values, expected {N_JOINTS}")
            return
        tau = np.frombuffer(msg.effort, dtype=np.float64) if hasattr(msg.effort, "tobytes") else np.array(msg.effort)
        if order is not None:
            tau = tau[order]
        self._apply_command(stamp, tau)

    def _apply_command(self, stamp: int, tau: np.ndarray) -> None:
        if not np.isfinite(tau).all():
            bad = [JOINT_NAMES[i] for i in np.flatnonzero(~np.isfinite(tau))]
            self.reject(f"effort_command stamped t = {stamp * 1e-9:.3f} s: NaN or infinite effort on {bad}")
            return
        if self.mode == "lockstep":
            if self._backlog.holding:
                return  # the tick's state has not gone out yet (held for the recorder): nothing answers it
            if stamp != self.now_ns:
                if stamp == 0 and self.tick == 1 and np.array_equal(tau, self._first_command):
                    return  # tick 0's answer again: it answered the paused state too, or crossed the start
                kind = "stale" if stamp < self.now_ns else "future"
                self.reject(f"effort_command stamped t = {stamp * 1e-9:.3f} s: {kind} stamp, the current tick "
                            f"is t = {self.now_ns * 1e-9:.3f} s")
                return
            if self.tick == 0:
                self._first_command = np.array(tau, dtype=float)
            if self._last_publish_wall is not None:
                wait = time.monotonic() - self._last_publish_wall
                self._latencies.append(wait)
                if self._diagnostics_timer is not None:
                    self._waits.append(wait)
            if self._set_effort(tau):
                self._advance()
        else:
            if not self._set_effort(tau):
                return
            published = self._published_wall.pop(stamp, None)
            if published is not None:  # command latency: joint_states out → its answer in
                self._latencies.append(time.monotonic() - published)

    def _set_effort(self, tau: np.ndarray) -> bool:
        """Hand the command to the plant; False when the robot's reflexes stopped the run on it."""
        try:
            self.plant.set_effort(tau)
        except ReflexStop as exc:
            self.error(str(exc))
            return False
        return True

    def reject(self, problem: str) -> None:
        """A command that cannot be applied. rclpy does not say which publisher sent a message, so the
        publishers of effort_command seen during the run decide: the controller alone → its command is
        broken and the run fails (as in the in-process engine); several → it may be a stranger's, so it
        is reported and the run goes on (in lockstep the tick still waits for a valid command)."""
        now = f"at t = {self.now_ns * 1e-9:.3f} s"
        self._command_publishers.update(self._publisher_names())
        publishers = sorted(self._command_publishers)
        if len(publishers) <= 1:
            self.error(f"rejected {problem} ({now}" + (f", from {publishers[0]})" if publishers else ")"))
            return
        self._rejected += 1
        message = (f"rejected {problem} ({now}; effort_command has {len(publishers)} publishers: "
                   f"{', '.join(publishers)}; the run goes on)")
        if self._rejected <= 10 or self._rejected % 1000 == 0:  # a flood of bad commands must not flood the bag
            self.get_logger().warning(message)
            self.event("command_rejected", message=message, publishers=publishers, rejected=self._rejected)

    def _publisher_names(self) -> list[str]:
        out = []
        for info in self.get_publishers_info_by_topic(self._command_topic):
            ns = info.node_namespace.rstrip("/")
            out.append(f"{ns}/{info.node_name}")
        return out

    def _poll_command_publishers(self) -> None:
        with self._lock:
            if self.running:
                self._command_publishers.update(self._publisher_names())

    def _on_disturbance(self, msg: WrenchStamped) -> None:
        with self._lock:
            self._on_disturbance_locked(msg)

    def _on_disturbance_locked(self, msg) -> None:
        link = msg.header.frame_id
        # A stamp in the past means now: it sorts before every pending entry and applies next step.
        # Only during a run: between runs the clock still shows the last run's end, but the next run
        # starts from t = 0 after ~/reset, so a wrench meant for it must keep its stamp. Every line and
        # event about it gives this time (the recorder logs the push at it).
        stamp = stamp_ns(msg.header.stamp)
        if self.running:
            stamp = max(stamp, self.now_ns)
        f, m = msg.wrench.force, msg.wrench.torque
        force, torque = [f.x, f.y, f.z], [m.x, m.y, m.z]
        if link not in self.plant.link_names:
            self.error(f"rejected disturbance at t = {stamp * 1e-9:.3f} s: unknown link '{link}'; known: "
                       f"{', '.join(self.plant.link_names)}", fail=False, link=link, scheduled_ns=stamp,
                       force=force, torque=torque)
            return
        if not all(math.isfinite(v) for v in force + torque):
            self.error(f"rejected disturbance on {link} at t = {stamp * 1e-9:.3f} s: NaN or infinite wrench",
                       fail=False, link=link, scheduled_ns=stamp, force=force, torque=torque)
            return
        entry = (stamp, self._arrivals, link, force, torque)
        self._arrivals += 1
        pos = bisect.bisect_right([e[:2] for e in self._schedule], entry[:2], lo=self._next_disturbance)
        self._schedule.insert(pos, entry)
        self.event("disturbance_scheduled", link=link, scheduled_ns=stamp, force=force, torque=torque)

    def _on_reference(self, msg: JointTrajectory) -> None:
        """The task's reference: its last point is the run's end (stop_time 0), its first the start pose."""
        with self._lock:
            try:
                traj = trajectory_from_msg(msg)
            except (JointNameError, ValueError) as exc:
                self.error(f"rejected reference_trajectory: {exc}", fail=False)
                return
            if self.length_from_reference and not self.finished:
                self.n_ticks = max(1, int(round(traj.times[-1] * NS_PER_S / self.period_ns)))
                if self.running and self.tick >= self.n_ticks:
                    self.finish("completed")
            if self.pose_from_reference and not (self.running or self.finished):
                q0 = np.asarray(traj.positions[0], dtype=float)
                if outside_limits(q0):
                    self.error(f"rejected reference_trajectory as the start pose: outside the joint limits at "
                               f"{outside_limits(q0)}", fail=False)
                else:
                    self.q0 = sc.initial_pose(q0, self.plant.draws)
                    self.plant.reset(self.q0)
                    self._first_state = None  # the paused state is the new pose's
            if self.length_from_reference or self.pose_from_reference:
                self.get_logger().info("reference_trajectory: " + ", ".join(
                    ([f"run length {self.n_ticks} ticks"] if self.length_from_reference else [])
                    + (["start pose from its first point"] if self.pose_from_reference else [])))

    def _on_event(self, msg: String) -> None:
        event = ev.parse_event(msg.data)
        kind, source = str(event.get("event", "")), str(event.get("source", ""))
        if kind.endswith("_ready") and source in self.required_ready:
            with self._lock:
                self.ready[source] = event

    def _on_set_parameters(self, params) -> SetParametersResult:
        for param in params:  # read-only ones never get here: rclpy refuses them first
            if param.name == "lockstep_timeout":
                value = param.value
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                    return SetParametersResult(successful=False, reason="lockstep_timeout: expected seconds > 0")
                self.lockstep_timeout = float(value)
        return SetParametersResult(successful=True)

    def _try_autostart(self) -> None:
        if not self.autostart or self.running or self.finished:
            return
        ok, why = self.start()
        if not ok and why != self._autostart_waiting:
            self._autostart_waiting = why
            self.get_logger().info(f"autostart waits: {why}")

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
        self._try_autostart()
        if not self.running:
            return
        if self.mode == "free_run":
            return
        if self._backlog.holding:  # the tick waits for the recorder, not for the controller
            self._check_recorder_locked()
            return
        waited = time.monotonic() - self._last_publish_wall
        if waited > self.lockstep_timeout:
            self.error(f"no command from controller for t = {self.now_ns * 1e-9:.3f} s "
                       f"(waited {waited:.1f} s wall clock, lockstep_timeout {self.lockstep_timeout:g} s)")

    def _check_recorder_locked(self) -> None:
        b, wall = self._backlog, time.monotonic()
        where = (f"it holds t = {(b.recorded_ns or 0) * 1e-9:.3f} s, the sim is at t = {self.now_ns * 1e-9:.3f} s "
                 f"({b.behind_ticks(self.now_ns)} ticks ahead)")
        stalled = b.stalled_s(wall)
        if stalled > self.lockstep_timeout:
            self.error(f"the recorder fell behind and made no progress for {stalled:.1f} s wall clock: {where} "
                       f"(lockstep_timeout {self.lockstep_timeout:g} s)")
        elif not b.reported and wall - b.held_since > REPORT_HOLD_S:
            b.reported = True
            self.get_logger().info(f"waiting for the recorder: {where}")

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
        # ~/start, ~/reset and the parameter services are served by the same (events) executor as the topics.
        executor = make_executor()
        executor.add_node(self)
        if self.mode == "lockstep":
            spin_until_stopped(executor)
        else:
            spin_until_stopped(executor, lambda: min(self._free_run_step(), 0.01), batch=False)

    def _free_run_step(self) -> float:
        with self._lock:
            return self.free_run_step_if_due()

    def close(self) -> None:
        self.plant.close()


def main(args=None) -> None:
    sys.exit(run_node(_SimRunner, "sim_node", args))


if __name__ == "__main__":
    main()
