"""``recorder_node``: every topic of a run into one rosbag2 MCAP bag, raw, nothing dropped.

Subscriptions are raw (serialized CDR bytes straight from DDS, no deserialising
on the 1 kHz path); log time is the message's sim-time stamp. The bag closes
cleanly when the run is over — the sim's ``run_finished`` says how many ticks
there were, and the recorder waits until it holds all of them — or on
SIGINT/SIGTERM (then with status failed). The run's configuration goes into the
bag's metadata: a JSON file from the launcher (``config_file``), or, for a hand
run (``ros2 run``, ``ros2 launch``), gathered from the parameters of every other
node in the recorder's namespace once the graph is wired, in the launcher's layout
(plus ``nodes``: each node's parameters as it reported them).

``record_tf`` adds ``/tf`` and ``/tf_static`` (off by default: the bag stays the engines' bag).

Repeats are recorded once: on ``clock``, ``joint_states``, ``ground_truth/joint_states``, ``/tf``,
``effort_command`` and ``<controller>/state`` a message with the stamp of the one before
it (a paused sim repeating its state, a controller re-sending its answer) is not written
again, so the bag is the in-process engine's, one message per tick (``bag.OncePerStamp``).

Events are written in (stamp, payload) order, whatever order the nodes' messages arrived in, and without
the wall-clock fields of the sim's ``run_finished``, which the bag's status keeps (``bag.SortedEvents``):
a graph run's bag is the same on a loaded machine.

Flow control (``panda_bench_sim.backlog``): the recorder reports on ``recorder_progress`` the stamp up to
which it holds every lockstep stream, and the sim holds its next tick while it is too far ahead, so a
recorder short of CPU slows the run down instead of filling the writers' histories (a full one fails the
publisher).
"""
from __future__ import annotations

import functools
import json
import shutil
import sys
import time
from pathlib import Path

from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory

from panda_bench_sim.backlog import ACK_EVERY_TICKS
from panda_bench_sim.contract import events as ev
from panda_bench_sim.contract.bag_format import has_ground_truth
from panda_bench_sim.contract.cdr import string_from_cdr, typestore
from panda_bench_sim.contract.config import ConfigError
from panda_bench_sim.contract.qos import (
    DISTURBANCE_QOS,
    LATCHED_ALL_QOS,
    LATCHED_QOS,
    STREAM_QOS,
    TF_QOS,
    TF_STATIC_QOS,
)
from panda_bench_sim.contract.topics import (
    CLOCK,
    DISTURBANCE,
    EFFORT_COMMAND,
    EVENTS,
    GROUND_TRUTH,
    JOINT_STATES,
    RECORDER_PROGRESS,
    REFERENCE,
    TF,
    TF_STATIC,
    WRENCH_TYPE,
    state_topic,
)
from panda_bench_sim.ros_io import (
    descriptor,
    make_executor,
    run_node,
    spin_until_stopped,
    wall_timer,
)
from panda_bench_sim.tf import MISSING_TF2_MSGS, tf_message_type
from panda_bench_tasks.run_model import RunSpec, prepare

from .bag import BagExistsError, OncePerStamp, RunBag, SortedEvents


def _push_key(link, force, torque) -> tuple:
    """A push as message and event both give it (repr: a NaN wrench matches itself)."""
    return str(link), repr([float(v) for v in force or ()]), repr([float(v) for v in torque or ()])


def _take(pending: list, key: tuple):
    """The value of the first ``(key, value)`` of ``pending``, removed from it; None when there is none."""
    for i, (k, value) in enumerate(pending):
        if k == key:
            del pending[i]
            return value
    return None


# The topics whose publishers are the run's own nodes (sim, controller, task): the ones asked for parameters.
RUN_NODE_TOPICS = (JOINT_STATES, EFFORT_COMMAND, REFERENCE)
_TYPES = {"clock": (Clock, STREAM_QOS), "joint_states": (JointState, STREAM_QOS),
          "effort_command": (JointState, STREAM_QOS), "reference_trajectory": (JointTrajectory, LATCHED_QOS),
          "disturbance": (WrenchStamped, DISTURBANCE_QOS), "events": (String, LATCHED_ALL_QOS),
          "robot_description": (String, LATCHED_QOS)}


class RecorderNode(Node):
    def __init__(self, **kwargs):
        super().__init__("recorder_node", **kwargs)
        output = self.declare_parameter("output", "", descriptor(
            "bag directory to create (must not exist)", read_only=True)).value
        controller = self.declare_parameter("controller", "joint_position_controller", descriptor(
            "controller whose <controller>/state topic is recorded", read_only=True)).value
        config_file = self.declare_parameter("config_file", "", descriptor(
            "JSON file with the run configuration for the bag metadata; empty = gathered from the other nodes' "
            "parameters", read_only=True)).value
        self.wait_for_task = self.declare_parameter("wait_for_task", True, descriptor(
            "at the end of the run, also wait for the task node's task_finished event", read_only=True)).value
        self.drain_timeout = self.declare_parameter("drain_timeout", 5.0, descriptor(
            "wall-clock seconds to wait for outstanding messages after run_finished")).value
        self.gather_timeout = self.declare_parameter("gather_timeout", 20.0, descriptor(
            "hand runs: wall-clock seconds after run_finished to wait for the other nodes' parameters "
            "(service discovery is slow on a loaded machine)")).value
        record_tf = self.declare_parameter("record_tf", False, descriptor(
            "also record /tf and /tf_static (sim_node's tf_rate); off by default, so a bag is the engines' bag",
            read_only=True)).value
        if not output:
            raise ConfigError("recorder_node parameters", "output", "required: the bag directory to create")
        tf_message = tf_message_type() if record_tf else None
        if record_tf and tf_message is None:
            raise ConfigError("recorder_node parameters", "record_tf", MISSING_TF2_MSGS)
        config = {}
        if config_file:
            try:
                config = json.loads(Path(config_file).read_text())
            except (OSError, ValueError) as exc:
                raise ConfigError(config_file, "", f"cannot read the run configuration: {exc}") from None
        try:
            self.bag = RunBag(output, controller, config, namespace=self.get_namespace(), tf=record_tf)
        except BagExistsError as exc:
            raise ConfigError(output, "output", f"{exc}; set another output") from None
        self.gather = not config_file
        if not self.gather:
            self.bag.write_config_event()
        topics = dict(_TYPES)
        self.ground_truth = has_ground_truth(config)
        if self.ground_truth:
            topics[GROUND_TRUTH] = (JointState, STREAM_QOS)
        topics[state_topic(controller)] = (Float64MultiArray, STREAM_QOS)
        if record_tf:
            topics.update({TF: (tf_message, TF_QOS), TF_STATIC: (tf_message, TF_STATIC_QOS)})
        # The stamped streams a paused sim and its controller repeat: one message per stamp.
        self.streams = {topic: OncePerStamp(self.bag, topic) for topic in topics
                        if topic in (CLOCK, JOINT_STATES, EFFORT_COMMAND, GROUND_TRUTH, TF, state_topic(controller))}
        self.events = SortedEvents(self.bag)
        # The lockstep streams whose latest stamp is reported on recorder_progress (the sim waits for it).
        self._lockstep = [self.streams[t] for t in (JOINT_STATES, EFFORT_COMMAND, GROUND_TRUTH) if t in self.streams]
        self.progress_pub = self.create_publisher(Time, RECORDER_PROGRESS, LATCHED_QOS)
        self._unreported = 0  # effort_command messages since the last report
        self.subscriptions_by_topic = {}
        for topic, (msg_type, qos) in topics.items():
            callback = (self._on_event if topic == EVENTS else self._on_disturbance if topic == DISTURBANCE
                        else self._writer_for(topic))
            self.subscriptions_by_topic[topic] = self.create_subscription(msg_type, topic, callback, qos, raw=True)
        self.expected: dict[str, int] | None = None
        self.state_name = state_topic(controller)
        self._state_decimation = 0  # from the controller's controller_ready (0: unknown, e.g. an external node)
        self.task_finished = False
        self.finished_wall: float | None = None
        self.done = False
        self.started = False  # the sim said run_started
        self._pushes: list[tuple[tuple, bytes]] = []  # disturbance messages waiting for the sim's word
        self._push_times: list[tuple[tuple, int]] = []  # the sim's word on pushes not received yet
        self.events_pub = None
        self._gathering: dict[str, dict] = {}  # node → its parameters ({} until it answered)
        self._to_ask: dict[str, tuple] = {}  # node → its (list, get) parameter clients
        self._asked: dict[str, float] = {}  # node → wall time of the last request
        self._all_known = False
        wall_timer(self, 0.05, self._on_timer)
        self._known_since: dict[str, float] = {}  # stream → wall time its publisher was first known
        self._ready_timer = wall_timer(self, 0.05, self._announce_ready)
        self.get_logger().info(f"recording to {output}")

    # -- wiring and the hand run's configuration ------------------------------------------------
    # Streams whose first message must not be lost: the run waits for recorder_ready (the sim's required_ready).
    _STREAMS = ("clock", "joint_states", "effort_command")

    # Discovery is not symmetric: a publisher this reader knows may not have matched it yet, and what it
    # sends until then never arrives (an external controller lost its first commands so). On the lockstep
    # streams a message received proves the match (the paused sim's repeats, the controller's answers to
    # them); with nothing sent before the start (paused_state_rate 0) they get this much wall time after
    # their publisher is known. /clock's paused repeats are not waited for: known is enough, as before.
    _PROVEN = ("joint_states", "effort_command")
    _UNPROVEN_GRACE_S = 2.0

    def _announce_ready(self) -> None:
        now = time.monotonic()
        for topic in self._STREAMS:
            if self.subscriptions_by_topic[topic].get_publisher_count() < 1:
                self._known_since.pop(topic, None)
                return
            self._known_since.setdefault(topic, now)
        if any(self.streams[t].count == 0 and now - self._known_since[t] < self._UNPROVEN_GRACE_S
               for t in self._PROVEN):
            return
        self._ready_timer.cancel()
        self._report_progress()
        if self.events_pub is None:
            self.events_pub = self.create_publisher(String, "events", LATCHED_ALL_QOS)
        self.events_pub.publish(String(data=ev.make_event(self.get_name(), "recorder_ready", 0)))

    def _gather_node_parameters(self) -> None:
        """Ask every other node of this namespace for all its parameters (answers arrive asynchronously)."""
        self._ask_timer = wall_timer(self, 0.1, self._ask_when_ready)
        self._ask_when_ready()

    def _discover_nodes(self) -> None:
        # The run's own nodes only: those publishing its state, commands and reference (sim, controller,
        # task), never another node of the namespace (the ros2 CLI's hidden daemon, a user's viewer) that
        # may never answer. The graph names a node only once its discovery info arrived, which may be after
        # its topics matched: look again on every tick until the bag closes.
        me = self.get_fully_qualified_name()
        for topic in RUN_NODE_TOPICS:
            for info in self.get_publishers_info_by_topic(self.resolve_topic_name(topic)):
                name = info.node_name
                fqn = f"{info.node_namespace.rstrip('/')}/{name}"
                if fqn == me or fqn in self._to_ask or name.startswith("_"):  # "_": a hidden node
                    continue
                self._gathering[fqn] = {}
                self._to_ask[fqn] = (self.create_client(ListParameters, f"{fqn}/list_parameters"),
                                     self.create_client(GetParameters, f"{fqn}/get_parameters"))

    def _run_nodes_known(self) -> bool:
        """The publishers of the run's own topics (sim, controller, task) are all named and asked."""
        for topic in RUN_NODE_TOPICS:
            for info in self.get_publishers_info_by_topic(self.resolve_topic_name(topic)):
                fqn = f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                if fqn not in self._to_ask:
                    return False
        return True

    def _ask_when_ready(self) -> None:
        # A request sent before the client has matched its service is lost, and so may be the answer when
        # the service's reply writer has not matched yet: ask once ready, again every second until answered.
        self._discover_nodes()
        now = time.monotonic()
        for fqn, (lister, getter) in self._to_ask.items():
            if self._gathering[fqn] or now - self._asked.get(fqn, -1e9) < 1.0:
                continue
            if lister.service_is_ready() and getter.service_is_ready():
                self._asked[fqn] = now
                future = lister.call_async(ListParameters.Request())
                future.add_done_callback(lambda f, fqn=fqn, getter=getter: self._got_names(fqn, getter, f))
        self._all_known = self._run_nodes_known()

    def _got_names(self, fqn: str, getter, future) -> None:
        names = sorted(future.result().result.names)
        request = GetParameters.Request(names=names)
        getter.call_async(request).add_done_callback(lambda f: self._got_values(fqn, names, f))

    def _got_values(self, fqn: str, names, future) -> None:
        values = [parameter_value_to_python(v) for v in future.result().values]
        self._gathering[fqn] = {n: (list(v) if isinstance(v, (list, tuple)) or hasattr(v, "tolist") else v)
                                for n, v in zip(names, values)}
        answered = {fqn: p for fqn, p in self._gathering.items() if p}
        self.bag.set_config(config_from_node_parameters(answered))  # the latest and fullest so far

    def _writer_for(self, topic: str):
        stream = self.streams.get(topic)
        write = stream if stream is not None else functools.partial(self.bag.write, topic)
        if topic == EFFORT_COMMAND:  # a tick's last stream: count towards the next progress report
            def callback(data: bytes) -> None:
                write(data)
                self._unreported += 1
                if self._unreported >= ACK_EVERY_TICKS:
                    self._report_progress()
                if self.expected is not None:
                    self._check_done()

            return callback

        def callback(data: bytes) -> None:
            write(data)
            if self.expected is not None:
                self._check_done()

        return callback

    # -- flow control -------------------------------------------------------------------------------
    def _progress_ns(self) -> int:
        """The stamp up to which every lockstep stream is held (0 before the run's first tick)."""
        stamps = [s.stamp for s in self._lockstep]
        return 0 if None in stamps else min(stamps)

    def _report_progress(self) -> None:
        self._unreported = 0
        progress = self._progress_ns()
        self.events.release(progress)
        if not self.done:
            self.progress_pub.publish(Time(sec=progress // 1_000_000_000, nanosec=progress % 1_000_000_000))

    def _on_timer(self) -> None:
        if self._ready_timer.is_canceled():  # ready: report also when no tick came for a while
            self._report_progress()
        self._check_done()

    # -- pushes at the time they take effect ------------------------------------------------------
    # A push's stamp may lie in the past (stamp 0 from `ros2 topic pub` means "now"); the sim applies it
    # at max(stamp, its time) and says so in its disturbance_scheduled (or, rejected, error) event. The
    # bag logs each push at that time: a message waits for its event (or an event for its message),
    # matched by link and wrench in order; one the sim never answered is logged at its own stamp.
    def _on_disturbance(self, data: bytes) -> None:
        msg = typestore().deserialize_cdr(data, WRENCH_TYPE)
        f, m = msg.wrench.force, msg.wrench.torque
        key = _push_key(msg.header.frame_id, [f.x, f.y, f.z], [m.x, m.y, m.z])
        scheduled_ns = _take(self._push_times, key)
        if scheduled_ns is None:
            self._pushes.append((key, data))
        else:
            self.bag.write(DISTURBANCE, data, scheduled_ns)

    def _on_push_event(self, event: dict) -> None:
        key = _push_key(event.get("link"), event.get("force"), event.get("torque"))
        data = _take(self._pushes, key)
        if data is None:
            self._push_times.append((key, int(event["scheduled_ns"])))
        else:
            self.bag.write(DISTURBANCE, data, int(event["scheduled_ns"]))

    def _on_event(self, data: bytes) -> None:
        text = string_from_cdr(data)
        self.events(data, text)
        event = ev.parse_event(text)
        kind = event.get("event")
        if event.get("source") == "sim" and kind in ("disturbance_scheduled", ev.ERROR) and "scheduled_ns" in event:
            self._on_push_event(event)
        if kind == ev.RUN_STARTED and event.get("source") == "sim":
            self.started = True
            if self.gather and not self._gathering:
                self._gather_node_parameters()  # the run is wired: every node of it is up and discovered
        elif kind == "controller_ready" and isinstance(event.get("state_decimation"), int):
            self._state_decimation = event["state_decimation"]
        elif kind == ev.RUN_FINISHED and event.get("source") == "sim":
            self.bag.set_status(event)
            ticks = int(event.get("ticks", 0))
            self.expected = {"joint_states": ticks, "effort_command": ticks,
                             "clock": int(event.get("clock_messages", int(event.get("physics_steps", 0)) + 1))}
            if self.ground_truth:
                self.expected[GROUND_TRUTH] = ticks
            # <controller>/state at ticks 0, d, 2d, …: on its own topic it may come after the last joint_states
            d = self._state_decimation
            if d and ticks > 0:
                self.expected[self.state_name] = (ticks - 1) // d + 1
            self.finished_wall = time.monotonic()
        elif kind == ev.TASK_FINISHED:
            self.task_finished = True
        self._check_done()

    def missing(self) -> dict[str, int]:
        if self.expected is None:
            return {}
        counts = {t: self.streams[t].count if t in self.streams else self.bag.counts[t] for t in self.expected}
        return {t: n - counts[t] for t, n in self.expected.items() if counts[t] < n}

    def _check_done(self) -> None:
        if self.done or self.expected is None:
            return
        complete = not self.missing() and (self.task_finished or not self.wait_for_task)
        # A hand run's configuration: the nodes' answers may still be on their way (slow discovery).
        gathered = not self.gather or (self._all_known and self._gathering and all(self._gathering.values()))
        waited = time.monotonic() - self.finished_wall
        timed_out = waited > self.drain_timeout and (gathered or waited > self.gather_timeout)
        if (complete and gathered) or timed_out:
            if not complete:
                self.get_logger().error(f"closing with messages missing after {self.drain_timeout:g} s: "
                                        f"{self.missing() or 'task_finished event'}")
            elif not gathered:
                silent = [fqn for fqn, params in self._gathering.items() if not params] or ["every node"]
                self.get_logger().warning(f"no parameters from {', '.join(silent)} within {self.gather_timeout:g} s: "
                                          "the bag's configuration lacks them")
            self.done = True

    def close(self) -> None:
        # Ticks written before the flush: a paused sim's repeated tick 0 is still held, not yet a tick run.
        ran = self.started or self.bag.counts[JOINT_STATES] > 0
        for stream in self.streams.values():
            stream.flush()
        for _, data in self._pushes:  # never answered by the sim: at their own stamps
            self.bag.write(DISTURBANCE, data)
        self._pushes.clear()
        self.events.flush()
        if self.gather and any(self._gathering.values()):
            self.bag.write_config_event()  # what the nodes said, also as an event (the metadata has it already)
        if self.bag.status is None:  # stopped (signal, launcher) before the sim said the run was over
            self.bag.set_status({"source": "recorder", "event": ev.RUN_FINISHED, "status": "failed",
                                 "reason": "recording stopped before the run finished"})
        missing = self.missing()
        if missing and self.bag.status is not None:
            self.bag.set_status({**self.bag.status, "recorder_missing": missing})
        self.bag.close()
        if self.gather and not ran:
            # A hand run (ros2 launch) that failed before its first tick, e.g. on a bad argument: no bag is
            # left behind, so the corrected command can use the same output. (panda-bench run keeps its
            # failed bag: the launcher recorded why in it.)
            shutil.rmtree(self.bag.path, ignore_errors=True)
            self.get_logger().info(f"the run never started: removed {self.bag.path}")
            return
        self.get_logger().info(f"bag closed: {self.bag.path} ({sum(self.bag.counts.values())} messages)")

    def spin(self) -> None:
        executor = make_executor()
        executor.add_node(self)
        spin_until_stopped(executor, lambda: False if self.done else 0.1)
        # Stragglers on other topics (the last controller state) may still be in flight: take them.
        deadline = time.monotonic() + 0.2
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)


def config_from_node_parameters(nodes: dict[str, dict]) -> dict:
    """The launcher's run configuration (``prepare``) rebuilt from the nodes' parameters, plus ``nodes``.

    A node that is not there (a user's own task or controller) leaves its part out; a configuration
    the launcher would refuse is kept as parameters only, with the reason under ``config_error``.
    """
    def find(name: str) -> dict:
        return next((p for fqn, p in nodes.items() if fqn.rsplit("/", 1)[-1] == name), {})

    sim, ctl, task = find("sim_node"), find("controller_node"), find("task_node")
    config: dict = {"source": "node parameters (gathered by recorder_node)"}
    if ctl.get("controller") and task.get("task"):
        stop = float(sim.get("stop_time") or 0.0)
        spec = RunSpec(ctl["controller"], task["task"], plant=sim.get("plant", ctl.get("plant", "gaz2019")),
                       duration=stop if stop > 0 else None, mode=sim.get("mode", "lockstep"),
                       lockstep_timeout=float(sim.get("lockstep_timeout", 5.0)),
                       gains_file=ctl.get("gains_file") or None, record=False)
        for key in ("scenario", "seed", "physics"):  # sim_node parameters of scenario runs (physics "": the preset's)
            if sim.get(key) not in (None, "") and hasattr(spec, key):
                setattr(spec, key, sim[key])
        try:
            config.update(prepare(spec))
        except ConfigError as exc:
            config["config_error"] = str(exc)
        else:
            config["engine"] = "graph"
            if sim.get("initial_pose"):
                config["initial_pose"] = [float(v) for v in sim["initial_pose"]]
            config["control_period_ns"] = int(round(float(sim.get("control_period", 0.001)) * 1e9))
            config["physics_step_ns"] = int(round(float(sim.get("physics_step", 0.001)) * 1e9))
            params = config["controller"]["params"]
            for key in params:  # -p overrides and live values at the start win over the gain file
                if key in ctl:
                    params[key] = ctl[key]
    config["nodes"] = nodes
    return config


def main(args=None) -> None:
    sys.exit(run_node(RecorderNode, "recorder_node", args))


if __name__ == "__main__":
    main()
