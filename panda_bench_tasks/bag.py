"""Writing a run's rosbag2 MCAP bag (no ROS import): shared by the recorder node and the in-process engine.

One bag per run: a directory with ``metadata.yaml`` and one ``.mcap`` (storage
mcap, profile ros2, ros2msg schemas, CDR payloads). Log time = the message's
own sim-time stamp, so a bag's timeline is the run's, independent of when DDS
delivered each message. The run's configuration goes into the metadata's
``custom_data`` under ``panda_bench`` (a JSON string), the final status under
``panda_bench_status``.
"""
from __future__ import annotations

import json
import struct
from pathlib import Path

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from panda_bench_sim import events as ev

# Topic (relative name) → message type, as DESIGN.md's table.
RUN_TOPICS: dict[str, str] = {
    "clock": "rosgraph_msgs/msg/Clock",
    "joint_states": "sensor_msgs/msg/JointState",
    "effort_command": "sensor_msgs/msg/JointState",
    "reference_trajectory": "trajectory_msgs/msg/JointTrajectory",
    "disturbance": "geometry_msgs/msg/WrenchStamped",
    "events": "std_msgs/msg/String",
    "robot_description": "std_msgs/msg/String",
}
GROUND_TRUTH = "ground_truth/joint_states"  # only in runs whose scenario's sensors are not exact
STATE_TYPE = "std_msgs/msg/Float64MultiArray"
# Which topics are latched (transient local) in the graph; recorded so `ros2 bag play` can offer them so.
LATCHED = {"reference_trajectory", "disturbance", "events", "robot_description"}
# Types whose CDR payload starts with a builtin_interfaces/Time (header.stamp or clock) right after
# the 4-byte encapsulation header: the log time is read from bytes 4..12 without deserialising.
_STAMP_FIRST = {"rosgraph_msgs/msg/Clock", "sensor_msgs/msg/JointState", "trajectory_msgs/msg/JointTrajectory",
                "geometry_msgs/msg/WrenchStamped"}
_STAMP = struct.Struct("<iI")
# MCAP Message record: opcode, record length, channel id, sequence, log time, publish time (then data).
_MCAP_MESSAGE = struct.Struct("<BQHIQQ")
_MCAP_CHUNK_BYTES = 2**20  # rosbags' chunk size
_STRING_LEN = struct.Struct("<I")

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


class BagExistsError(FileExistsError):
    """The bag path exists already: a run never overwrites a bag."""


def _qos(latched: bool) -> Qos:
    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST if latched else QosHistory.KEEP_ALL, 1 if latched else 0,
               QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               zero, zero, QosLiveliness.AUTOMATIC, zero, False)


def state_topic(controller: str) -> str:
    return f"{controller}/state"


def has_ground_truth(config: dict) -> bool:
    """Whether the run's sim publishes ``ground_truth/joint_states`` (its measurement is not the truth)."""
    scenario = config.get("scenario")
    return bool(isinstance(scenario, dict) and scenario.get("ground_truth_topic"))


def stamp_from_cdr(data: bytes | memoryview) -> int:
    """Sim-time stamp (ns) of a CDR payload whose first field is a Time."""
    sec, nanosec = _STAMP.unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


def string_from_cdr(data: bytes | memoryview) -> str:
    """The text of a std_msgs/String CDR payload."""
    (n,) = _STRING_LEN.unpack_from(data, 4)
    return bytes(data[8:8 + n - 1]).decode("utf-8", errors="replace")


class RunBag:
    """An open run bag: ``write(topic, payload)`` takes CDR bytes and finds the log time itself.

    ``namespace`` prefixes topic names ("/" by default) so the recorded names are the absolute
    ones a graph in that namespace used.
    """

    def __init__(self, path: str | Path, controller: str, config: dict, namespace: str = "/"):
        self.path = Path(path)
        if self.path.exists():
            raise BagExistsError(f"{self.path}: bag path exists; a run never overwrites a bag (choose another --out)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.set_custom_data("panda_bench", metadata_json(config))
        self._writer.open()
        prefix = namespace.rstrip("/") + "/"
        topics = dict(RUN_TOPICS)
        if has_ground_truth(config):
            topics[GROUND_TRUTH] = "sensor_msgs/msg/JointState"
        topics[state_topic(controller)] = STATE_TYPE
        self.connections = {}
        self._stamp_first = {}
        for topic, msgtype in topics.items():
            conn = self._writer.add_connection(prefix + topic, msgtype, typestore=TYPESTORE,
                                               offered_qos_profiles=[_qos(topic in LATCHED)])
            self.connections[topic] = conn
            self._stamp_first[topic] = msgtype in _STAMP_FIRST
        self.counts = dict.fromkeys(topics, 0)
        self.status: dict | None = None
        self.closed = False
        self._config = config
        storage = getattr(self._writer, "storage", None)
        # rosbags' McapWriter.write builds each record through a dozen small BytesIO writes; at 3 kHz
        # of messages that is the recorder's main cost. The fast path below writes the identical
        # record in one pack (test_bag_writer checks the files are byte-identical).
        fast = all(hasattr(storage, a) for a in ("chunk", "channel_stats", "close_chunk", "message_start_time")) and all(
            hasattr(self._writer, a) for a in ("min_timestamp", "max_timestamp", "counts"))
        self._storage = storage if fast else None

    def log_time(self, topic: str, data: bytes | memoryview) -> int:
        if self._stamp_first[topic]:
            return stamp_from_cdr(data)
        if topic == "events":
            event = ev.parse_event(string_from_cdr(data))
            return int(event.get("stamp_ns", 0))
        if topic == "robot_description":  # published once, before the run starts
            return 0
        # <controller>/state: data[0] is the stamp in seconds (decimated topic, deserialising is cheap)
        msg = TYPESTORE.deserialize_cdr(bytes(data), STATE_TYPE)
        return int(round(msg.data[0] * 1e9)) if len(msg.data) else 0

    def write(self, topic: str, data: bytes | memoryview, log_time: int | None = None) -> int:
        """Write one CDR payload; returns the log time used (ns)."""
        if log_time is None:
            log_time = self.log_time(topic, data)
        conn = self.connections[topic]
        st = self._storage
        if st is None:
            self._writer.write(conn, log_time, data)
        else:
            cid = conn.id
            if log_time < st.message_start_time:
                st.message_start_time = self._writer.min_timestamp = log_time
            if log_time > st.message_end_time:
                st.message_end_time = self._writer.max_timestamp = log_time
            st.channel_stats[cid] += 1
            chunk = st.chunk
            if log_time < chunk.message_start_time:
                chunk.message_start_time = log_time
            if log_time > chunk.message_end_time:
                chunk.message_end_time = log_time
            bio = chunk.bio
            chunk.msgs[cid].append((log_time, bio.tell()))
            bio.write(_MCAP_MESSAGE.pack(0x05, 22 + len(data), cid, 0, log_time, log_time))
            bio.write(data)
            self._writer.counts[cid] += 1
            if bio.tell() > _MCAP_CHUNK_BYTES:
                st.close_chunk()
        self.counts[topic] += 1
        return log_time

    def write_config_event(self) -> None:
        """The configuration also as a t = 0 event, so a bag whose recorder died (no metadata) still says it."""
        self.write("events", encode_string(ev.make_event("recorder", "run_config", 0, config=self._config)), 0)

    def set_status(self, status: dict) -> None:
        self.status = status
        self._writer.set_custom_data("panda_bench_status", metadata_json(status))

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._writer.close()


def metadata_json(value: dict) -> str:
    """JSON for ``custom_data``. rosbags' YAML emitter (ruamel) can fold a long double-quoted line
    right after an escaping backslash, corrupting the JSON; a value that needs backslashes (newlines,
    quotes: the task file's text) is therefore stored as ``base64:<JSON in base64>``."""
    import base64

    text = json.dumps(value, sort_keys=True, default=_jsonable)
    if "\\" in text:
        return "base64:" + base64.b64encode(text.encode()).decode()
    return text


def parse_metadata_json(text: str):
    """Inverse of :func:`metadata_json` (raises ValueError on bad base64 or JSON)."""
    import base64

    if text.startswith("base64:"):
        text = base64.b64decode(text[len("base64:"):]).decode()
    return json.loads(text)


def read_bag_metadata(path: str | Path) -> tuple[dict | None, dict | None]:
    """(configuration, final status) from a closed bag's ``metadata.yaml``; (None, None) while it is open,
    cut off or unreadable: only a closed bag has its metadata, so this is how a study tells complete bags."""
    import yaml

    try:
        info = yaml.safe_load((Path(path) / "metadata.yaml").read_text()) or {}
        custom = info.get("rosbag2_bagfile_information", info).get("custom_data") or {}
    except (OSError, yaml.YAMLError, AttributeError):
        return None, None
    out = []
    for key in ("panda_bench", "panda_bench_status"):
        try:
            value = parse_metadata_json(str(custom[key])) if key in custom else None
        except ValueError:
            value = None
        out.append(value if isinstance(value, dict) else None)
    return out[0], out[1]


def _jsonable(value):
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


# -- CDR encoding of the 1 kHz messages (the in-process engine's hot path) -------------------------
# Byte-identical to what rclpy/Fast DDS put on the wire for the same message (little-endian CDR,
# zero padding), which test_engine checks against rclpy's serializer and against graph bags.

def _cdr_string(buf: bytearray, text: str) -> None:
    _align(buf, 4)
    raw = text.encode() + b"\x00"
    buf += _STRING_LEN.pack(len(raw)) + raw


def _align(buf: bytearray, n: int) -> None:
    # Alignment counts from the end of the 4-byte encapsulation header.
    pad = (-(len(buf) - 4)) % n
    buf += b"\x00" * pad


class JointStateEncoder:
    """sensor_msgs/JointState CDR for fixed names and fixed array lengths, filled in place per tick.

    ``fields`` says which of position/velocity/effort carry ``len(names)`` values (the others are
    empty), e.g. ``("effort",)`` for ``effort_command``.
    """

    def __init__(self, names, fields=("position", "velocity", "effort"), frame_id: str = ""):
        n = len(names)
        buf = bytearray(b"\x00\x01\x00\x00")
        buf += b"\x00" * 8  # stamp, filled per message
        _cdr_string(buf, frame_id)
        _align(buf, 4)
        buf += _STRING_LEN.pack(n)
        for name in names:
            _cdr_string(buf, name)
        self._offsets = []
        for f in ("position", "velocity", "effort"):
            _align(buf, 4)
            count = n if f in fields else 0
            buf += _STRING_LEN.pack(count)
            if count:
                _align(buf, 8)
                self._offsets.append(len(buf))
                buf += b"\x00" * (8 * n)
        self._template = buf
        self._n = n
        self._pack = struct.Struct(f"<{n}d").pack_into

    def encode(self, stamp: int, *arrays) -> bytes:
        """CDR bytes for ``stamp`` (ns) and one float64 array per configured field, in field order."""
        buf = self._template
        _STAMP.pack_into(buf, 4, *divmod(int(stamp), 1_000_000_000))
        for offset, values in zip(self._offsets, arrays):
            buf[offset:offset + 8 * self._n] = values.tobytes()
        return bytes(buf)


def encode_clock(stamp: int) -> bytes:
    """rosgraph_msgs/Clock CDR."""
    return b"\x00\x01\x00\x00" + _STAMP.pack(*divmod(int(stamp), 1_000_000_000))


def encode_string(text: str) -> bytes:
    """std_msgs/String CDR, padded to a multiple of 4 bytes as Fast DDS sends it."""
    buf = bytearray(b"\x00\x01\x00\x00")
    _cdr_string(buf, text)
    _align(buf, 4)
    return bytes(buf)


class Float64MultiArrayEncoder:
    """std_msgs/Float64MultiArray CDR with a fixed labelled layout (one dimension per value, size 1)."""

    def __init__(self, labels):
        buf = bytearray(b"\x00\x01\x00\x00")
        buf += _STRING_LEN.pack(len(labels))
        for label in labels:
            _cdr_string(buf, label)
            _align(buf, 4)
            buf += _STRING_LEN.pack(1) + _STRING_LEN.pack(1)  # size, stride
        _align(buf, 4)
        buf += _STRING_LEN.pack(0)  # data_offset
        buf += _STRING_LEN.pack(len(labels))
        _align(buf, 8)
        self._offset = len(buf)
        self._n = len(labels)
        buf += b"\x00" * (8 * len(labels))
        self._template = buf

    def encode(self, values) -> bytes:
        buf = self._template
        buf[self._offset:] = values.tobytes()
        return bytes(buf)


def ros_to_cdr(msg, msgtype: str) -> bytes:
    """CDR of an rclpy message, with zero padding, via rosbags' serializer.

    rclpy's own serializer leaves padding bytes uninitialised (and may append slack), so its
    output is not reproducible; copying the message field by field into rosbags' type gives the
    canonical bytes a DDS writer puts on the wire.
    """
    return bytes(TYPESTORE.serialize_cdr(_to_rosbags(msg, msgtype), msgtype))


def _to_rosbags(msg, msgtype: str):
    import numpy as np

    cls = TYPESTORE.types[msgtype]
    fields = TYPESTORE.fielddefs[msgtype][1]
    values = {}
    for name, (kind, detail) in fields:
        value = getattr(msg, name)
        values[name] = _convert(value, kind, detail, np)
    return cls(**values)


def _convert(value, kind, detail, np):
    from rosbags.interfaces import Nodetype

    if kind == Nodetype.NAME:  # nested message
        return _to_rosbags(value, detail)
    if kind == Nodetype.BASE:
        return value
    sub_kind, sub_detail = detail[0]
    if sub_kind == Nodetype.BASE and sub_detail[0] not in ("string", "wstring"):
        return np.asarray(value, dtype=_NUMPY_TYPES[sub_detail[0]])
    return [_convert(v, sub_kind, sub_detail, np) for v in value]


_NUMPY_TYPES = {"float64": "float64", "float32": "float32", "int8": "int8", "uint8": "uint8", "int16": "int16",
                "uint16": "uint16", "int32": "int32", "uint32": "uint32", "int64": "int64", "uint64": "uint64",
                "bool": "bool", "byte": "uint8", "char": "uint8", "octet": "uint8"}
