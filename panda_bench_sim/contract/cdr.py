"""CDR bytes of the 1 kHz messages, without ROS: what the nodes publish raw and the engine records.

Byte-identical to what Fast DDS puts on the wire for the same message
(little-endian CDR, encapsulation header ``00 01 00 00``, zero padding; test_bag_writer
checks it against rclpy's serializer). sim_node and controller_node publish these
bytes as serialized messages on ``joint_states``, ``effort_command``, ``clock`` and
``<controller>/state``; the in-process engine writes the same bytes into its bag, so
the engines agree bit for bit by construction.

Decoding is a fast path for the fixed layouts these encoders produce (names in
``JOINT_NAMES`` order, the expected array lengths, no frame_id): anything else
returns ``None`` and the node falls back to rclpy's full deserialisation.
"""
from __future__ import annotations

import math
import struct

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_typestore

STAMP = struct.Struct("<iI")
STRING_LEN = struct.Struct("<I")
NS_PER_S = 1_000_000_000
_FIELDS = ("position", "velocity", "effort")


def stamp_from_cdr(data: bytes | memoryview, offset: int = 4) -> int:
    """Sim-time stamp (ns) of a CDR payload whose first field is a Time (header.stamp or clock); ``offset`` 8
    reads the first element's of a message that is a sequence of stamped ones (a TFMessage)."""
    sec, nanosec = STAMP.unpack_from(data, offset)
    return sec * NS_PER_S + nanosec


def string_from_cdr(data: bytes | memoryview) -> str:
    """The text of a std_msgs/String CDR payload."""
    (n,) = STRING_LEN.unpack_from(data, 4)
    return bytes(data[8:8 + n - 1]).decode("utf-8", errors="replace")


def _cdr_string(buf: bytearray, text: str) -> None:
    _align(buf, 4)
    raw = text.encode() + b"\x00"
    buf += STRING_LEN.pack(len(raw)) + raw


def _align(buf: bytearray, n: int) -> None:
    # Alignment counts from the end of the 4-byte encapsulation header.
    pad = (-(len(buf) - 4)) % n
    buf += b"\x00" * pad


class JointStateEncoder:
    """sensor_msgs/JointState CDR for fixed names and fixed array lengths, filled in place per tick.

    ``fields`` says which of position/velocity/effort carry ``len(names)`` values (the others are
    empty), e.g. ``("effort",)`` for ``effort_command``.
    """

    def __init__(self, names, fields=_FIELDS, frame_id: str = ""):
        n = len(names)
        buf = bytearray(b"\x00\x01\x00\x00")
        buf += b"\x00" * 8  # stamp, filled per message
        _cdr_string(buf, frame_id)
        _align(buf, 4)
        buf += STRING_LEN.pack(n)
        for name in names:
            _cdr_string(buf, name)
        self.offsets: list[int] = []
        self.fields = tuple(f for f in _FIELDS if f in fields)
        for f in _FIELDS:
            _align(buf, 4)
            count = n if f in fields else 0
            buf += STRING_LEN.pack(count)
            if count:
                _align(buf, 8)
                self.offsets.append(len(buf))
                buf += b"\x00" * (8 * n)
        self._template = buf
        self.template = bytes(buf)
        self.size = len(buf)
        self._n = n
        # The fixed bytes between the stamp and each array, for the decoder's layout check.
        bounds = [12] + [x for o in self.offsets for x in (o, o + 8 * n)] + [len(buf)]
        self._fixed = [(bounds[i], bounds[i + 1], self.template[bounds[i]:bounds[i + 1]])
                       for i in range(0, len(bounds), 2)]

    def encode(self, stamp: int, *arrays) -> bytes:
        """CDR bytes for ``stamp`` (ns) and one float64 array per configured field, in field order."""
        buf = self._template
        STAMP.pack_into(buf, 4, *divmod(int(stamp), NS_PER_S))
        n8 = 8 * self._n
        for offset, values in zip(self.offsets, arrays):
            buf[offset:offset + n8] = values.tobytes()
        return bytes(buf)

    def encode_block(self, stamps: np.ndarray, *arrays: np.ndarray) -> np.ndarray:
        """Many messages at once: rows of a uint8 (n, size) array, each row the bytes :meth:`encode`
        gives for ``stamps[i]`` and the i-th row of every (n, len(names)) array."""
        out = _stamped_rows(self.template, stamps)
        n8 = 8 * self._n
        for offset, values in zip(self.offsets, arrays):
            out[:, offset:offset + n8] = _bytes_rows(values)
        return out

    def decode(self, data) -> tuple[int, list[np.ndarray]] | None:
        """``(stamp_ns, [array per field])`` if ``data`` has exactly this encoder's layout, else None."""
        if len(data) != self.size:
            return None
        mv = memoryview(data)
        for lo, hi, fixed in self._fixed:
            if mv[lo:hi] != fixed:
                return None
        sec, nanosec = STAMP.unpack_from(data, 4)
        buf = np.frombuffer(data, dtype=np.uint8)
        return sec * NS_PER_S + nanosec, [buf[o:o + 8 * self._n].view(np.float64).copy() for o in self.offsets]


class TFMessageEncoder:
    """tf2_msgs/TFMessage CDR for a fixed list of (parent, child) frames, filled in place per message: every
    transform stamped alike, translations and rotations (x, y, z, w) from (n, 3) and (n, 4) arrays."""

    def __init__(self, frames: list[tuple[str, str]]):
        buf = bytearray(b"\x00\x01\x00\x00")
        buf += STRING_LEN.pack(len(frames))
        self._stamps: list[int] = []
        self._values: list[int] = []
        for parent, child in frames:
            _align(buf, 4)
            self._stamps.append(len(buf))
            buf += b"\x00" * 8
            _cdr_string(buf, parent)
            _cdr_string(buf, child)
            _align(buf, 8)
            self._values.append(len(buf))
            buf += b"\x00" * 56  # translation x, y, z; rotation x, y, z, w
        self._template = buf

    def encode(self, stamp: int, translations: np.ndarray, rotations: np.ndarray) -> bytes:
        buf = self._template
        sec_nsec = STAMP.pack(*divmod(int(stamp), NS_PER_S))
        values = np.ascontiguousarray(np.hstack([translations, rotations]), dtype="<f8")
        for k, (at_stamp, at_values) in enumerate(zip(self._stamps, self._values)):
            buf[at_stamp:at_stamp + 8] = sec_nsec
            buf[at_values:at_values + 56] = values[k].tobytes()
        return bytes(buf)


def encode_clock(stamp: int) -> bytes:
    """rosgraph_msgs/Clock CDR."""
    return b"\x00\x01\x00\x00" + STAMP.pack(*divmod(int(stamp), NS_PER_S))


def encode_clock_block(stamps: np.ndarray) -> np.ndarray:
    """:func:`encode_clock` of every stamp, as rows of a uint8 (n, 12) array."""
    return _stamped_rows(b"\x00\x01\x00\x00" + bytes(8), stamps)


def _stamped_rows(template: bytes, stamps: np.ndarray) -> np.ndarray:
    """``template`` repeated once per stamp, with the stamp's (sec, nanosec) at bytes 4..12."""
    stamps = np.asarray(stamps, dtype=np.int64)
    out = np.empty((len(stamps), len(template)), dtype=np.uint8)
    out[:] = np.frombuffer(template, dtype=np.uint8)
    sec, nanosec = np.divmod(stamps, NS_PER_S)
    out[:, 4:8] = _bytes_rows(sec.astype("<i4")[:, None])
    out[:, 8:12] = _bytes_rows(nanosec.astype("<u4")[:, None])
    return out


def _bytes_rows(values: np.ndarray) -> np.ndarray:
    """A (n, k) little-endian array as a uint8 (n, k * itemsize) view."""
    values = np.ascontiguousarray(values)
    if values.dtype.byteorder == ">":
        values = values.astype(values.dtype.newbyteorder("<"))
    return values.view(np.uint8).reshape(len(values), -1)


def encode_string(text: str) -> bytes:
    """std_msgs/String CDR, padded to a multiple of 4 bytes as Fast DDS sends it."""
    buf = bytearray(b"\x00\x01\x00\x00")
    _cdr_string(buf, text)
    _align(buf, 4)
    return bytes(buf)


class MultiArrayFirstValue:
    """data[0] of std_msgs/Float64MultiArray payloads (NaN when data is empty), without deserialising.

    The layout part before ``data`` is walked once per distinct layout and remembered, so a stream
    with a fixed labelled layout (a controller's ``<controller>/state``) costs one bytes comparison and
    one unpack per message.
    """

    _DOUBLE = struct.Struct("<d")

    def __init__(self):
        self._prefix: bytes | None = None
        self._offset = 0

    def __call__(self, data) -> float:
        prefix = self._prefix
        if prefix is None or len(data) < self._offset + 8 or data[:len(prefix)] != prefix:
            offset, count = self._walk(data)
            if count == 0:
                return math.nan
            self._prefix, self._offset = bytes(data[:offset]), offset
        return self._DOUBLE.unpack_from(data, self._offset)[0]

    @staticmethod
    def _walk(data) -> tuple[int, int]:
        """(byte offset of data[0], len(data)) of one payload; positions count from the encapsulation header."""
        def aligned(pos: int, n: int) -> int:
            return pos + (-(pos - 4)) % n

        (dims,) = STRING_LEN.unpack_from(data, 4)
        pos = 8
        for _ in range(dims):
            pos = aligned(pos, 4)
            (n,) = STRING_LEN.unpack_from(data, pos)
            pos = aligned(pos + 4 + n, 4) + 8  # label, size, stride
        pos = aligned(pos, 4) + 4  # data_offset
        (count,) = STRING_LEN.unpack_from(data, pos)
        return aligned(pos + 4, 8), count


class Float64MultiArrayEncoder:
    """std_msgs/Float64MultiArray CDR with a fixed labelled layout (one dimension per value, size 1)."""

    def __init__(self, labels):
        buf = bytearray(b"\x00\x01\x00\x00")
        buf += STRING_LEN.pack(len(labels))
        for label in labels:
            _cdr_string(buf, label)
            _align(buf, 4)
            buf += STRING_LEN.pack(1) + STRING_LEN.pack(1)  # size, stride
        _align(buf, 4)
        buf += STRING_LEN.pack(0)  # data_offset
        buf += STRING_LEN.pack(len(labels))
        _align(buf, 8)
        self.offset = len(buf)
        self._n = len(labels)
        buf += b"\x00" * (8 * len(labels))
        self._template = buf
        self.template = bytes(buf)

    def encode(self, values) -> bytes:
        buf = self._template
        buf[self.offset:] = values.tobytes()
        return bytes(buf)

    def encode_block(self, values: np.ndarray) -> np.ndarray:
        """:meth:`encode` of every row of a (n, len(labels)) array, as rows of a uint8 array."""
        values = np.asarray(values, dtype="<f8")
        out = np.empty((len(values), len(self.template)), dtype=np.uint8)
        out[:] = np.frombuffer(self.template, dtype=np.uint8)
        out[:, self.offset:] = _bytes_rows(values)
        return out


_typestore = None


def typestore():
    """rosbags' Jazzy typestore (message definitions and CDR serialisation), built once: it is the slow
    part of a cold import."""
    global _typestore
    if _typestore is None:
        _typestore = get_typestore(Stores.ROS2_JAZZY)
    return _typestore


def ros_to_cdr(msg, msgtype: str) -> bytes:
    """CDR of an rclpy message, with zero padding, via rosbags' serializer.

    rclpy's own serializer leaves padding bytes uninitialised (and may append slack), so its
    output is not reproducible; copying the message field by field into rosbags' type gives the
    canonical bytes a DDS writer puts on the wire.
    """
    return bytes(typestore().serialize_cdr(_to_rosbags(msg, msgtype), msgtype))


def _to_rosbags(msg, msgtype: str):
    store = typestore()
    cls = store.types[msgtype]
    fields = store.fielddefs[msgtype][1]
    values = {}
    for name, (kind, detail) in fields:
        value = getattr(msg, name)
        values[name] = _convert(value, kind, detail, np)
    return cls(**values)


def _convert(value, kind, detail, np):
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
