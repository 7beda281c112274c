"""``panda-bench run … --live``: the run in Foxglove as it happens, over a Foxglove WebSocket connection.

A :class:`LiveView` is a Foxglove WebSocket server (``foxglove-sdk``) fed with the run's own messages as
the engine produces them (in process: what it writes into the bag; node graph: what the launcher's
best-effort readers receive, so a slow viewer never holds the run back). It offers the topics of a
``panda-bench export`` bag, with their ROS 2 schemas and CDR payloads, so the shipped layout
``config/foxglove/panda_bench.json`` works for a live connection as for a bag:

========================  =====================================  =======================================
topic                     type                                   rate (of sim time)
========================  =====================================  =======================================
``/robot_description``    std_msgs/msg/String                    once, again to every new subscriber
``/tf``                   tf2_msgs/msg/TFMessage                 ``TF_HZ`` (50 Hz): every joint, from the
                                                                 truth (``ground_truth/joint_states`` when
                                                                 the sensors are not exact)
``/joint_states``         sensor_msgs/msg/JointState             ``STATE_HZ`` (100 Hz), the recorded bytes
``/effort_command``       sensor_msgs/msg/JointState             ``STATE_HZ`` (100 Hz), the recorded bytes
``/disturbance_markers``  visualization_msgs/msg/MarkerArray     ``TF_HZ`` while a push acts, then a delete
``/rosout``               rcl_interfaces/msg/Log                 every event
========================  =====================================  =======================================

A sample is sent when its stamp reaches the next multiple of the period (the first at or after it). Log
times are sim time, and the server broadcasts the sim time (Foxglove's Time capability), so the player's
clock follows the run. Nothing here writes to the bag: a live run's bag is the run's bag.
"""
from __future__ import annotations

import sys
import threading
from dataclasses import dataclass

import numpy as np

from panda_bench_analysis.export import log_message, push_markers, push_markers_deleted
from panda_bench_sim.contract import events as ev
from panda_bench_sim.contract.cdr import JointStateEncoder, TFMessageEncoder, string_from_cdr, typestore
from panda_bench_sim.contract.config import ConfigError, data_dir
from panda_bench_sim.contract.panda import JOINT_NAMES
from panda_bench_sim.contract.topics import (
    EFFORT_COMMAND,
    EVENTS,
    GROUND_TRUTH,
    JOINT_STATE_TYPE,
    JOINT_STATES,
    ROBOT_DESCRIPTION,
    STRING_TYPE,
    TF,
    TF_TYPE,
    absolute,
)
from panda_bench_sim.kinematics import Kinematics

from .choices import DEFAULT_PORT

TF_HZ = 50.0
STATE_HZ = 100.0
MARKERS = "/disturbance_markers"
ROSOUT = "/rosout"
MARKER_TYPE = "visualization_msgs/msg/MarkerArray"
LOG_TYPE = "rcl_interfaces/msg/Log"


class _Due:
    """Which samples of a stream to send at ``rate`` Hz of sim time: the first at or after each multiple of
    the period."""

    def __init__(self, rate_hz: float):
        self.period = int(round(1e9 / rate_hz))
        self.next = 0

    def due(self, stamp: int) -> bool:
        """One sample (the graph's messages, 1 kHz): whether it is sent; advances like :meth:`indices`."""
        if stamp < self.next:
            return False
        self.next = (stamp // self.period + 1) * self.period
        return True

    def indices(self, stamps: np.ndarray) -> list[int]:
        out, k = [], 0
        while True:
            k += int(np.searchsorted(stamps[k:], self.next))
            if k >= len(stamps):
                return out
            out.append(k)
            self.next = (int(stamps[k]) // self.period + 1) * self.period
            k += 1


@dataclass
class _Push:
    index: int  # 0-based, in the order the pushes started (the export's numbering)
    link: str
    force: list[float]
    on_ns: int
    off_ns: int | None = None
    deleted: bool = False


class LiveView:
    """A Foxglove WebSocket server showing one run; feed it with :meth:`message` (a message's bytes: the
    node graph's streams, an in-process run's events and URDF) and :meth:`states` (an in-process run's ticks)."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", truth: bool = False, name: str = "run"):
        import foxglove  # lazy: foxglove-sdk loads only for --live
        from foxglove.websocket import Capability, ServerListener  # lazy: as foxglove

        self._ts = typestore()
        self._lock = threading.Lock()  # the server's listener thread re-sends the latched topics
        self._pose_topic = GROUND_TRUTH if truth else JOINT_STATES
        self._decoder = JointStateEncoder(JOINT_NAMES)
        self._encoders = {JOINT_STATES: self._decoder, EFFORT_COMMAND: JointStateEncoder(JOINT_NAMES, ("effort",))}
        self._tf_encoder: TFMessageEncoder | None = None
        self._tf_due, self._state_due = _Due(TF_HZ), {t: _Due(STATE_HZ) for t in self._encoders}
        self._kin: Kinematics | None = None
        self._latched: dict[str, bytes] = {}
        self._pushes: list[_Push] = []
        self.sent: dict[str, int] = {}
        view = self

        class Latched(ServerListener):
            """A client subscribing late still gets the URDF (as a transient-local topic gives it)."""

            def on_subscribe(self, client, channel) -> None:
                view.subscribed(channel.topic)

        self._context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=f"panda bench: {name}", host=host, port=port,
                                                capabilities=[Capability.Time], server_listener=Latched(),
                                                context=self._context)
        except Exception as exc:  # the SDK raises its own error type for a port in use
            raise ConfigError("--live-port", str(port), f"cannot serve a Foxglove connection: {exc}") from None
        self._channels = {}
        self._topics = {}  # Foxglove's (absolute) name → the topic's name here
        for topic, msgtype in ((ROBOT_DESCRIPTION, STRING_TYPE), (TF, TF_TYPE), (JOINT_STATES, JOINT_STATE_TYPE),
                               (EFFORT_COMMAND, JOINT_STATE_TYPE), (MARKERS, MARKER_TYPE), (ROSOUT, LOG_TYPE)):
            name_ = topic if topic.startswith("/") else absolute(topic)
            self._topics[name_] = topic
            schema = foxglove.Schema(name=msgtype, encoding="ros2msg",
                                     data=self._ts.generate_msgdef(msgtype, ros_version=2)[0].encode())
            self._channels[topic] = foxglove.Channel(name_, schema=schema, message_encoding="cdr",
                                                     context=self._context)
        self.url = f"ws://{host}:{self.server.port}"

    def announce(self, out=sys.stderr) -> None:
        print(f"live: {self.url} (Foxglove: Open connection → Foxglove WebSocket; layout "
              f"{data_dir('config') / 'foxglove' / 'panda_bench.json'})", file=out, flush=True)

    # -- input ---------------------------------------------------------------------------------------
    def message(self, topic: str, stamp_ns: int, data) -> None:
        """One message of the run, its CDR bytes (``topic`` relative, as in the bag's namespace): the node graph's
        streams as the launcher receives them, and whatever an in-process run writes one by one (events, the
        URDF). Other topics are not shown."""
        if topic == EVENTS:
            self.event(ev.parse_event(string_from_cdr(data)))
        elif topic == ROBOT_DESCRIPTION:
            self.description(string_from_cdr(data))
        elif topic in self._encoders or topic == self._pose_topic:
            with self._lock:
                if topic in self._encoders and self._state_due[topic].due(stamp_ns) and self._watched(topic):
                    self._log(topic, bytes(data), stamp_ns)
                if topic == self._pose_topic and self._tf_due.due(stamp_ns):
                    decoded = self._decoder.decode(data)  # only a sample /tf shows is decoded
                    if decoded is not None:
                        self._poses(np.array([stamp_ns], dtype=np.int64), decoded[1][0].reshape(1, -1))

    def states(self, stamps: np.ndarray, q, qd, effort, command, pose_q) -> None:
        """Ticks an in-process run has just computed: (n, 7) rows of ``joint_states`` (q, q̇, effort), of
        ``effort_command`` and the positions /tf shows (the truth); stamps ascending."""
        with self._lock:
            for topic, arrays in ((JOINT_STATES, (q, qd, effort)), (EFFORT_COMMAND, (command,))):
                due = self._state_due[topic].indices(stamps)
                if due and self._watched(topic):
                    encode = self._encoders[topic].encode
                    for k in due:
                        self._log(topic, encode(int(stamps[k]), *(a[k] for a in arrays)), int(stamps[k]))
            due = self._tf_due.indices(stamps)
            if due:
                self._poses(stamps[due], pose_q[due])

    def description(self, urdf: str) -> None:
        with self._lock:
            self._kin = Kinematics.from_string(urdf, "the run's robot_description")
            self._tf_encoder = TFMessageEncoder([(parent, child) for child, parent in self._kin.parent_links().items()])
            data = bytes(self._ts.serialize_cdr(self._ts.types[STRING_TYPE](data=urdf), STRING_TYPE))
            self._latched[ROBOT_DESCRIPTION] = data
            self._log(ROBOT_DESCRIPTION, data, 0)

    def event(self, event: dict) -> None:
        """An event: a /rosout line; a push's start and end draw and remove its arrow."""
        with self._lock:
            stamp = int(event.get("stamp_ns", 0))
            if self._watched(ROSOUT):
                self._log(ROSOUT, self._ts.serialize_cdr(log_message(self._ts, event), LOG_TYPE), stamp)
            kind, link = event.get("event"), event.get("link")
            if event.get("source") != "sim" or kind not in (ev.DISTURBANCE_START, ev.DISTURBANCE_END):
                return
            for push in self._pushes:  # a new wrench on a link ends the one before, as in the plant
                if push.link == link and push.off_ns is None:
                    push.off_ns = stamp
            force = [float(f) for f in event.get("force") or (0.0, 0.0, 0.0)]
            if kind == ev.DISTURBANCE_START and any(force):
                self._pushes.append(_Push(len(self._pushes), link, force, stamp))

    def subscribed(self, name: str) -> None:
        """A client subscribed to channel ``name``: a latched topic's message is sent again."""
        with self._lock:
            topic = self._topics.get(name)
            if topic in self._latched:
                self._channels[topic].log(self._latched[topic], log_time=0)

    def close(self) -> None:
        self.server.stop()

    # -- output --------------------------------------------------------------------------------------
    def _watched(self, topic: str) -> bool:
        """Whether a client subscribes to ``topic``: nobody watching, nothing is built."""
        return self._channels[topic].has_sinks()

    def _poses(self, stamps: np.ndarray, Q: np.ndarray) -> None:
        """/tf (and the arrows of the pushes acting) at ``stamps``, for joint positions ``Q``."""
        kin = self._kin
        if kin is None:
            return
        if self._watched(TF):
            local = kin.joint_transforms_many(Q)
            translations = np.stack([p for _, p, _ in local.values()], axis=1)  # (n, joints, 3)
            rotations = np.stack([quat for _, _, quat in local.values()], axis=1)
            for k, stamp in enumerate(stamps.tolist()):
                self._log(TF, self._tf_encoder.encode(stamp, translations[k], rotations[k]), stamp)
        if any(not push.deleted for push in self._pushes) and self._watched(MARKERS):
            self._markers(stamps, Q)
        self.server.broadcast_time(int(stamps[-1]))

    def _markers(self, stamps: np.ndarray, Q: np.ndarray) -> None:
        """Each push's arrow at the frames within its time (start <= stamp < end), then one DELETE at its end,
        sent with the first frame at or after it: frames and the sim's events may come in either order (two
        topics in the node graph), so a push is drawn by its stamps, not by when its events arrived."""
        ts, kin = self._ts, self._kin
        for push in self._pushes:
            if push.deleted or push.link not in kin.link_names:
                continue
            end = push.off_ns if push.off_ns is not None else np.iinfo(np.int64).max
            acting = (stamps >= push.on_ns) & (stamps < end)
            if acting.any():
                com = kin.com_positions_many(Q[acting], push.link)
                for stamp, c in zip(stamps[acting].tolist(), com):
                    markers = push_markers(ts, kin.root, stamp, push.index, push.link, push.force, c)
                    self._log(MARKERS, ts.serialize_cdr(markers, MARKER_TYPE), stamp)
            if push.off_ns is not None and stamps[-1] >= push.off_ns:
                self._log(MARKERS, ts.serialize_cdr(push_markers_deleted(ts, kin.root, push.off_ns, push.index),
                                                    MARKER_TYPE), push.off_ns)
                push.deleted = True

    def _log(self, topic: str, data: bytes, stamp: int) -> None:
        self._channels[topic].log(bytes(data), log_time=stamp)
        self.sent[topic] = self.sent.get(topic, 0) + 1
