"""Run bags → numpy arrays: one rosbag2 (MCAP) run directory, or a results folder of them.

A run bag (docs/design.md, Bag format) holds ``/joint_states`` every control tick
(the measurement), ``/ground_truth/joint_states`` (the simulator's state at the
same stamps, in runs whose scenario's sensors are not exact), ``/effort_command``,
the latched ``/reference_trajectory``, ``/disturbance``,
``/events`` (JSON) and optional ``/<controller>/state``; its rosbag2
``custom_data`` carries the run configuration (key ``panda_bench``) and the
final status (``panda_bench_status``). :func:`load_bag` turns one into a
:class:`RunData`; :func:`load_results` loads every bag of a folder, keeping a
clear one-line reason for each bag it has to skip.

Reading strategy. With ``metadata.yaml`` present, rosbags' reader opens the
bag (topics, counts, ``custom_data``, storage checks). The message payloads
of the MCAP file are then collected by a small record walker
(:func:`_scan_mcap`): it touches only record headers in Python and gathers
payloads with numpy, several times faster than rosbags' per-message reader on
a 60 s, 180 000-message bag; rosbags' ``messages()`` is the fallback for
storage it cannot handle (per-message compression). A bag the recorder could
not close lacks ``metadata.yaml``, the MCAP summary and its last, unflushed
chunk: the same walker reads it up to the first damaged byte and the run is
marked ``truncated``. A closed bag (with ``metadata.yaml``) whose MCAP is cut
or damaged was damaged after the recording: it is skipped with the reason.
``/clock`` is never decoded. ``JointState`` and ``Float64MultiArray`` have a fixed CDR layout once the names/labels are
known, so they are decoded with one structured numpy view over all messages,
checked byte for byte against the first message's layout (messages that
differ take rosbags' ``deserialize_cdr``); the few other messages (events,
reference, disturbances) always go through ``deserialize_cdr``.
"""
from __future__ import annotations

import json
import mmap
import os
import struct
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import numpy as np
import yaml
from rosbags.rosbag2 import Reader

from panda_bench_sim.contract import events as ev
from panda_bench_sim.contract import topics
from panda_bench_sim.contract.bag_format import (
    BASE64_PREFIX,
    CONFIG_KEY,
    MCAP_MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_FOOTER,
    OP_MESSAGE,
    OP_METADATA,
    OP_SCHEMA,
    STATUS_KEY,
    parse_metadata_json,
)
from panda_bench_sim.contract.cdr import typestore
from panda_bench_sim.contract.compiled import njit
from panda_bench_sim.contract.messages import trajectory_from_msg
from panda_bench_sim.contract.panda import JOINT_NAMES, N_JOINTS, JointNameError, joint_index
from panda_bench_sim.contract.trajectory import Trajectory

__all__ = ["BagError", "Disturbance", "ControllerState", "RunData", "Results", "SkippedBag", "load_bag",
           "load_results", "find_bags", "read_summary", "run_from_arrays", "decode_events", "decode_reference",
           "ResultsFolder", "results_folder", "try_load_bag", "run_name"]

NS_PER_S = 1_000_000_000
# The contract's topics as a root-namespace graph records them (a namespaced bag is found by suffix).
JOINT_STATES = topics.absolute(topics.JOINT_STATES)
GROUND_TRUTH = topics.absolute(topics.GROUND_TRUTH)
EFFORT_COMMAND = topics.absolute(topics.EFFORT_COMMAND)
REFERENCE = topics.absolute(topics.REFERENCE)
DISTURBANCE = topics.absolute(topics.DISTURBANCE)
EVENTS = topics.absolute(topics.EVENTS)
REQUIRED_TOPICS = (JOINT_STATES, REFERENCE)
OPTIONAL_TOPICS = (EFFORT_COMMAND, EVENTS, DISTURBANCE)  # GROUND_TRUTH is optional and never warned about

_JOINT_STATE = topics.JOINT_STATE_TYPE
_MULTI_ARRAY = topics.STATE_TYPE
_TYPES = {
    JOINT_STATES: _JOINT_STATE,
    GROUND_TRUTH: _JOINT_STATE,
    EFFORT_COMMAND: _JOINT_STATE,
    REFERENCE: topics.TRAJECTORY_TYPE,
    DISTURBANCE: topics.WRENCH_TYPE,
    EVENTS: topics.STRING_TYPE,
}


class BagError(ValueError):
    """A bag that cannot be analysed; ``str`` is ``"<path>: <problem>"``."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


# ---------------------------------------------------------------------------------- data classes
@dataclass(frozen=True)
class Disturbance:
    """One push: a non-zero wrench on ``link`` from ``t_on`` until ``t_off`` (s, sim time).

    ``t_off`` is ``None`` when the data end before the wrench was cleared.
    ``source`` says where it was read: ``"events"`` (the sim's
    disturbance_start/end, i.e. what was actually applied) or ``"topic"``
    (the ``/disturbance`` requests, when the bag has no sim events).
    """

    index: int
    link: str
    force: tuple[float, float, float]
    torque: tuple[float, float, float]
    t_on: float
    t_off: float | None
    source: str

    @property
    def duration(self) -> float | None:
        return None if self.t_off is None else self.t_off - self.t_on

    @property
    def force_norm(self) -> float:
        return float(np.linalg.norm(self.force))


@dataclass(frozen=True)
class ControllerState:
    """A decimated ``/<controller>/state`` stream: ``values[:, k]`` is ``labels[k]`` at times ``t`` (s)."""

    topic: str
    t: np.ndarray
    labels: tuple[str, ...]
    values: np.ndarray

    def column(self, label: str) -> np.ndarray:
        try:
            return self.values[:, self.labels.index(label)]
        except ValueError:
            raise KeyError(f"{self.topic}: no label '{label}'; known: {', '.join(self.labels)}") from None


@dataclass(eq=False)
class RunData:
    """Everything the analysis needs from one run bag, as numpy arrays in ``JOINT_NAMES`` column order.

    ``t`` (s) and ``stamp_ns`` are the ``/joint_states`` stamps (one per
    control tick); ``q`` (rad), ``qd`` (rad/s), ``tau`` (N·m, the torque
    actually applied) are (N, 7). ``q`` and ``qd`` are the *truth*: the
    ``/ground_truth/joint_states`` values when the bag has them (``truth`` is
    True), else ``/joint_states`` (exact sensors: the measurement is the
    truth). ``q_measured``/``qd_measured`` are always ``/joint_states``, what
    the controller saw. ``command_t``/``command`` are the
    controller's ``/effort_command`` (empty when the topic is missing).
    ``config`` is the ``panda_bench`` metadata (``{}`` when the bag has
    none) and ``status`` the final ``run_finished`` event (``None`` when
    neither the metadata nor ``/events`` has one).
    """

    path: Path
    name: str
    config: dict
    status: dict | None
    stamp_ns: np.ndarray
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    command_t: np.ndarray
    command: np.ndarray
    reference: Trajectory
    events: list[dict]
    disturbances: list[Disturbance]
    controller_states: dict[str, ControllerState]
    topic_counts: dict[str, int]
    missing_topics: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    truncated: bool = False
    q_measured: np.ndarray | None = None
    qd_measured: np.ndarray | None = None
    truth: bool = False
    lean: bool = False    # True: the sample arrays were dropped (:meth:`without_samples`)

    def __post_init__(self):
        if self.q_measured is None:
            self.q_measured = self.q
        if self.qd_measured is None:
            self.qd_measured = self.qd

    def __repr__(self) -> str:
        return (f"RunData({str(self.path)!r}, controller={self.controller!r}, task={self.task!r}, "
                f"status={self.run_status!r}, ticks={self.t.size}, pushes={len(self.disturbances)})")

    def without_samples(self) -> "RunData":
        """This run without its per-tick joint data (q, q̇, τ, the commands, the controller states' values):
        what the tables and statistics still read once its metrics are computed — identification, status,
        stamps (a push baseline is matched on them), reference, events and pushes. ``lean`` is True; the
        report of a large results folder keeps these and reloads the few runs it draws."""
        empty = np.zeros((0, N_JOINTS))
        states = {k: ControllerState(s.topic, s.t[:0], s.labels, s.values[:0]) for k, s in
                  self.controller_states.items()}
        return replace(self, q=empty, qd=empty, tau=empty, command_t=np.zeros(0), command=empty,
                       controller_states=states, q_measured=empty, qd_measured=empty, lean=True)

    # -- identification -------------------------------------------------------------------
    @property
    def controller(self) -> str:
        ctrl = self.config.get("controller")
        if isinstance(ctrl, dict) and ctrl.get("name"):
            return str(ctrl["name"])
        if isinstance(ctrl, str) and ctrl:
            return ctrl
        if len(self.controller_states) == 1:  # "/<controller>/state"
            return next(iter(self.controller_states)).strip("/").split("/")[-2]
        return "unknown"

    @property
    def task(self) -> str:
        task = self.config.get("task")
        if isinstance(task, dict) and task.get("name"):
            return str(task["name"])
        if isinstance(task, str) and task:
            return task
        return "unknown"

    @property
    def plant(self) -> str:
        plant = self.config.get("plant")
        if isinstance(plant, dict) and plant.get("name"):
            return str(plant["name"])
        return "unknown"

    @property
    def scenario(self) -> str:
        """The scenario's name (``"ideal"`` for bags from before scenarios existed)."""
        scenario = self.config.get("scenario")
        if isinstance(scenario, dict) and scenario.get("name"):
            return str(scenario["name"])
        return "ideal"

    @property
    def seed(self):
        return self.config.get("seed")

    @property
    def twin_of(self) -> str:
        """The pushed run this one is the undisturbed twin of ("" for any other run)."""
        return str(self.config.get("twin_of") or "")

    @property
    def run_status(self) -> str:
        """``"completed"``, ``"failed"`` or ``"unknown"`` (no run_finished recorded: crashed or cut off)."""
        if not self.status:
            return "unknown"
        return str(self.status.get("status", "unknown"))

    @property
    def failure_reason(self) -> str:
        if not self.status:
            return "no run_finished event in the bag (the run or the recorder stopped early)"
        return str(self.status.get("reason", ""))

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    @property
    def control_period(self) -> float:
        ns = self.config.get("control_period_ns")
        if isinstance(ns, (int, float)) and ns > 0:
            return ns / NS_PER_S
        return float(np.median(np.diff(self.t))) if self.t.size > 1 else 0.001

    # -- reference --------------------------------------------------------------------------
    @cached_property
    def _reference_samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.reference.sample_many(self.t)

    @property
    def q_ref(self) -> np.ndarray:
        """q_d at every joint_states stamp, through the shared sampler."""
        return self._reference_samples[0]

    @property
    def qd_ref(self) -> np.ndarray:
        return self._reference_samples[1]

    def events_named(self, name: str, source: str | None = None) -> list[dict]:
        return [e for e in self.events if e.get("event") == name and (source is None or e.get("source") == source)]


@dataclass(frozen=True)
class SkippedBag:
    path: str
    reason: str


@dataclass
class Results:
    """A results folder: the runs that loaded, the bags that did not, and the launcher's summary."""

    root: Path
    runs: list[RunData]
    skipped: list[SkippedBag]
    summary: list[dict]
    summary_problem: str | None = None

    def failed_runs(self) -> list[dict]:
        """Runs that did not complete: from the bags' status and from summary.json (no duplicates).

        Each entry: ``run``, ``controller``, ``task``, ``status``, ``reason``,
        ``bag`` and ``analysed`` (whether its bag is among :attr:`runs`).
        """
        out: list[dict] = []
        seen: set[str] = set()
        for r in self.runs:
            if r.run_status != "completed":
                out.append({"run": r.name, "controller": r.controller, "task": r.task, "status": r.run_status,
                            "reason": r.failure_reason, "bag": str(r.path), "analysed": True})
                seen.add(r.name)
                seen.add(str(r.path.resolve()))
        base = self.root if self.root.is_dir() else self.root.parent
        for s in self.summary:
            if s.get("status") == "completed":
                continue
            name = str(s.get("run", ""))
            bag = s.get("bag")
            key_bag = str(summary_bag_path(base, bag).resolve()) if bag else None
            if name in seen or (key_bag and key_bag in seen):
                continue
            out.append({"run": name, "controller": s.get("controller", "?"), "task": s.get("task", "?"),
                        "status": s.get("status", "?"), "reason": s.get("reason", ""), "bag": bag or "",
                        "analysed": False})
        return out


# ---------------------------------------------------------------------------------- CDR layouts
class _Cursor:
    """Minimal little-endian CDR walker over one message (alignment relative to byte 4)."""

    def __init__(self, raw: bytes):
        self.raw = raw
        self.pos = 4

    def align(self, n: int) -> None:
        self.pos += (-(self.pos - 4)) % n

    def u32(self) -> int:
        self.align(4)
        (v,) = struct.unpack_from("<I", self.raw, self.pos)
        self.pos += 4
        return v

    def string(self) -> str:
        n = self.u32()
        s = self.raw[self.pos:self.pos + n - 1].decode() if n else ""
        self.pos += n
        return s

    def doubles(self) -> tuple[int, int]:
        """(offset, count) of a float64 sequence; empty sequences are not 8-aligned (rosbags / rmw CDR)."""
        n = self.u32()
        if n:
            self.align(8)
        off = self.pos
        self.pos += 8 * n
        return off, n


def _joint_state_layout(raw: bytes):
    """Names and (offset, count) of position/velocity/effort in one JointState's CDR bytes."""
    c = _Cursor(raw)
    c.pos = 12  # header.stamp: int32 sec, uint32 nanosec
    c.string()  # header.frame_id
    names = [c.string() for _ in range(c.u32())]
    arrays = [c.doubles() for _ in range(3)]
    return names, arrays, c.pos


def _multi_array_layout(raw: bytes):
    """Labels and (offset, count) of the data of one Float64MultiArray."""
    c = _Cursor(raw)
    labels = []
    for _ in range(c.u32()):
        labels.append(c.string())
        c.u32()  # size
        c.u32()  # stride
    c.u32()  # data_offset
    off, n = c.doubles()
    return labels, (off, n), c.pos


def _same_structure(block: np.ndarray, keep: np.ndarray) -> bool:
    """All rows equal the first row on the ``keep`` byte columns (names, counts, padding)."""
    if block.shape[0] < 2:
        return True
    return bool(_rows_equal_on(block, np.flatnonzero(keep)))


@njit(cache=True)
def _rows_equal_on(block, columns):
    """Every row of ``block`` equals its first on ``columns`` (compiled: no copy of the columns, stops early)."""
    for i in range(1, block.shape[0]):
        for j in columns:
            if block[i, j] != block[0, j]:
                return False
    return True


class _Payloads:
    """The CDR payloads of one topic in log order: slices of one shared byte buffer, gathered with numpy."""

    def __init__(self, log_ns: np.ndarray, buf: np.ndarray, starts: np.ndarray, lengths: np.ndarray):
        order = np.argsort(log_ns, kind="stable")
        self.log_ns = log_ns[order]
        self.buf = buf
        self.starts = starts[order]
        self.lengths = lengths[order]

    @classmethod
    def from_list(cls, items: list[tuple[int, bytes]]) -> "_Payloads":
        lengths = np.fromiter((len(d) for _, d in items), dtype=np.int64, count=len(items))
        starts = np.concatenate(([0], np.cumsum(lengths)[:-1])) if items else np.zeros(0, dtype=np.int64)
        buf = np.frombuffer(b"".join(bytes(d) for _, d in items), dtype=np.uint8)
        return cls(np.array([t for t, _ in items], dtype=np.int64), buf, starts.astype(np.int64), lengths)

    def __len__(self) -> int:
        return int(self.log_ns.size)

    def get(self, i: int) -> bytes:
        s = int(self.starts[i])
        return self.buf[s:s + int(self.lengths[i])].tobytes()

    def groups(self):
        """(length, indices, (n, length) uint8 block) per distinct message length."""
        for length in np.unique(self.lengths):
            idx = np.flatnonzero(self.lengths == length)
            n = int(length)
            yield n, idx, _gather(self.buf, self.starts[idx], n)


@njit(cache=True)
def _gather(buf, starts, n):
    """The (len(starts), n) block of ``buf[s:s + n]`` for each start: a copy per row, compiled (a third of the
    time of joining memoryview slices, far less than an (n, length) fancy-index gather)."""
    out = np.empty((starts.size, n), np.uint8)
    for i in range(starts.size):
        s = starts[i]
        out[i, :] = buf[s:s + n]
    return out


def _decode_joint_states(raws: _Payloads, where: str):
    """JointState messages → (stamp_ns, names, position, velocity, effort); arrays are (N, width) or (N, 0).

    Fast path per group of equal-length messages; a group whose non-numeric
    bytes differ from its first message (other names, frame ids) is decoded
    message by message.
    """
    n = len(raws)
    stamps = np.empty(n, dtype=np.int64)
    names: list[str] | None = None
    out: list[np.ndarray | None] = [None, None, None]
    for length, idx, block in raws.groups():
        first = block[0].tobytes()
        fast = first[:2] == b"\x00\x01"  # CDR little endian
        if fast:
            try:
                g_names, arrays, end = _joint_state_layout(first)
                fast = end == length
            except (struct.error, UnicodeDecodeError):
                fast = False
        if fast:
            keep = np.ones(length, dtype=bool)
            keep[4:12] = False
            for off, cnt in arrays:
                keep[off:off + 8 * cnt] = False
            fast = _same_structure(block, keep)
        if fast:
            dtype = np.dtype({"names": ["sec", "nsec", "a0", "a1", "a2"],
                              "formats": ["<i4", "<u4"] + [("<f8", (cnt,)) for _, cnt in arrays],
                              "offsets": [4, 8] + [off for off, _ in arrays], "itemsize": length})
            rec = np.ascontiguousarray(block).view(dtype).reshape(-1)
            stamps[idx] = rec["sec"].astype(np.int64) * NS_PER_S + rec["nsec"]
            cols = [np.asarray(rec[f"a{k}"], dtype=float).reshape(idx.size, arrays[k][1]) for k in range(3)]
        else:
            store = typestore()
            try:
                msgs = [store.deserialize_cdr(raws.get(i), _JOINT_STATE) for i in idx]
            except Exception as exc:
                raise BagError(where, f"cannot decode as {_JOINT_STATE}: {exc}") from None
            g_names = list(msgs[0].name)
            if any(list(m.name) != g_names for m in msgs):
                raise BagError(where, "joint names change between messages")
            stamps[idx] = [m.header.stamp.sec * NS_PER_S + m.header.stamp.nanosec for m in msgs]
            cols = []
            for attr in ("position", "velocity", "effort"):
                widths = {len(getattr(m, attr)) for m in msgs}
                if len(widths) != 1:
                    raise BagError(where, f"{attr} arrays change length between messages")
                cols.append(np.array([np.asarray(getattr(m, attr), dtype=float) for m in msgs]).reshape(idx.size, -1))
        if names is None:
            names = g_names
        elif g_names != names:
            raise BagError(where, f"joint names change between messages ({names} then {g_names})")
        for k in range(3):
            if out[k] is None:
                out[k] = np.empty((n, cols[k].shape[1]))
            elif out[k].shape[1] != cols[k].shape[1]:
                raise BagError(where, "array lengths change between messages")
            out[k][idx] = cols[k]
    empty = np.empty((n, 0))
    return stamps, names or [], *(o if o is not None else empty for o in out)


def _decode_multi_arrays(raws: _Payloads, where: str):
    """Float64MultiArray messages with one label set → (labels, (N, K) data)."""
    labels: list[str] | None = None
    data: np.ndarray | None = None
    for length, idx, block in raws.groups():
        first = block[0].tobytes()
        fast = first[:2] == b"\x00\x01"
        if fast:
            try:
                g_labels, (off, cnt), end = _multi_array_layout(first)
                fast = end == length
            except (struct.error, UnicodeDecodeError):
                fast = False
        if fast:
            keep = np.ones(length, dtype=bool)
            keep[off:off + 8 * cnt] = False
            fast = _same_structure(block, keep)
        if fast:
            dtype = np.dtype({"names": ["d"], "formats": [("<f8", (cnt,))], "offsets": [off], "itemsize": length})
            vals = np.asarray(np.ascontiguousarray(block).view(dtype).reshape(-1)["d"], dtype=float)
            vals = vals.reshape(idx.size, cnt)
        else:
            store = typestore()
            try:
                msgs = [store.deserialize_cdr(raws.get(i), _MULTI_ARRAY) for i in idx]
            except Exception as exc:
                raise BagError(where, f"cannot decode as {_MULTI_ARRAY}: {exc}") from None
            g_labels = [d.label for d in msgs[0].layout.dim]
            if any([d.label for d in m.layout.dim] != g_labels for m in msgs):
                raise BagError(where, "labels change between messages")
            vals = np.array([np.asarray(m.data, dtype=float) for m in msgs]).reshape(idx.size, -1)
        if labels is None:
            labels = g_labels
            data = np.empty((len(raws), vals.shape[1]))
        elif g_labels != labels or vals.shape[1] != data.shape[1]:
            raise BagError(where, "labels change between messages")
        data[idx] = vals
    return labels or [], data if data is not None else np.empty((0, 0))


# ---------------------------------------------------------------------------------- raw reading
@dataclass
class _Raw:
    """Raw messages per topic, the bag's custom_data and how it was read."""

    topics: dict[str, str]                  # topic -> msgtype (every topic in the bag)
    counts: dict[str, int]
    messages: dict[str, _Payloads]          # wanted topics only
    custom: dict[str, str]
    truncated: bool = False
    notes: list[str] = field(default_factory=list)


def _wanted(topic: str, msgtype: str) -> bool:
    if topic in _TYPES or any(topic.endswith(t) for t in _TYPES):
        return True
    return msgtype == _MULTI_ARRAY and topic.endswith("/state")


_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")


def _mcap_string(data, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(data, pos)
    end = pos + 4 + n
    if end > len(data):
        raise struct.error("string past the end of its record")
    return bytes(data[pos + 4:end]).decode(), end


def _decompress(payload, compression: str, size: int) -> bytes:
    if compression == "":
        return payload
    if compression == "zstd":
        import zstandard  # lazy: an optional codec, needed only for chunks compressed so

        return zstandard.ZstdDecompressor().decompress(bytes(payload), max_output_size=size)
    if compression == "lz4":
        import lz4.frame  # lazy: an optional codec, needed only for chunks compressed so

        return lz4.frame.decompress(bytes(payload))
    raise ValueError(f"unsupported MCAP chunk compression '{compression}'")


@njit(cache=True)
def _chunk_records(buf, start, stop):
    """The records of a chunk's content ``buf[start:stop]``: (body offsets of its message records, positions of
    its other records, where the scan stopped, 0 / 1 a record runs past the end / 2 a record header does). The
    hot loop of reading a bag (~3 records per control tick), compiled."""
    cap = (stop - start) // 9 + 1
    msgs = np.empty(cap, np.int64)
    others = np.empty(cap, np.int64)
    nm = no = 0
    pos = start
    status = 0
    while pos <= stop - 9:
        length = np.int64(0)
        for i in range(8):
            length |= np.int64(buf[pos + 1 + i]) << (8 * i)
        end = pos + 9 + length
        if length < 0 or end > stop:
            status = 1
            break
        if buf[pos] == OP_MESSAGE:
            msgs[nm] = pos + 9
            nm += 1
        else:
            others[no] = pos
            no += 1
        pos = end
    if status == 0 and pos != stop:
        status = 2
    return msgs[:nm].copy(), others[:no].copy(), pos, status


@njit(cache=True)
def _little_endian(buf, at, width):
    value = 0
    for k in range(width - 1, -1, -1):
        value = (value << 8) | np.int64(buf[at + k])
    return value


@njit(cache=True)
def _message_headers(buf, offs):
    """Record length (the u64 before the body), channel id (u16 at the body) and log time (u64 at body + 6) of
    the message record whose body starts at each of ``offs``, as int64 (compiled: one pass, no (N, 8) gathers)."""
    n = offs.size
    lens, chan, logt = np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int64)
    for i in range(n):
        at = offs[i]
        lens[i] = _little_endian(buf, at - 8, 8)
        chan[i] = _little_endian(buf, at, 2)
        logt[i] = _little_endian(buf, at + 6, 8)
    return lens, chan, logt


def _scan_mcap(mcap_path: Path, metadata: bool = True) -> _Raw:
    """Walk an MCAP file's records (chunks included) and collect the wanted topics' payloads.

    The walk stops quietly at the first record that runs past the end of the
    file or cannot be parsed: everything before it is used, and the result is
    marked truncated. A file without its footer (an unclosed recorder) is
    truncated too. Only record headers are touched in Python; payloads are
    gathered later with numpy (:class:`_Payloads`). ``metadata=False``: the
    caller has the bag's custom data already (metadata.yaml), the MCAP's
    copy is not parsed.
    """
    try:
        with open(mcap_path, "rb") as f:  # mapped, not copied: the walk reads its headers, the decoders copy out
            size = os.fstat(f.fileno()).st_size
            data = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
    except OSError as exc:
        raise BagError(mcap_path, f"cannot read: {exc.strerror}") from None
    if not size:
        raise BagError(mcap_path, "empty file")
    if data[:8] != MCAP_MAGIC:
        raise BagError(mcap_path, "not an MCAP file (bad magic bytes)")
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    buffers: list = [data]
    found: list[tuple[int, list[int]]] = []  # (buffer index, message record body offsets)
    custom: dict[str, str] = {}
    complete = False
    problem = ""

    def schema_or_channel(buf, op: int, body: int) -> None:
        if op == OP_SCHEMA:
            (sid,) = _U16.unpack_from(buf, body)
            schemas[sid], _ = _mcap_string(buf, body + 2)
        elif op == OP_CHANNEL:
            (cid,) = _U16.unpack_from(buf, body)
            (sid,) = _U16.unpack_from(buf, body + 2)
            topic, _ = _mcap_string(buf, body + 4)
            channels[cid] = (topic, schemas.get(sid, ""))

    def walk(buf, start: int, stop: int, bi: int, top: bool) -> None:
        nonlocal complete, custom
        if not top:  # a chunk's records: the compiled scan, then its few schemas and channels here
            msgs, others, pos, status = _chunk_records(np.frombuffer(buf, dtype=np.uint8), start, stop)
            found.append((bi, msgs))
            for at in others.tolist():
                schema_or_channel(buf, buf[at], at + 9)
            if status == 1:
                raise struct.error(f"record (opcode 0x{buf[pos]:02x}) runs past the end")
            if status == 2:
                raise struct.error("record header past the end")
            return
        offs: list[int] = []  # body offsets of message records; their lengths are gathered with numpy later
        found.append((bi, offs))
        add = offs.append
        unpack = _U64.unpack_from
        pos = start
        limit = stop - 9
        # The file's top level (a chunk's records took the compiled scan above): chunks, schemas, channels, the
        # metadata, the footer, and messages only if a writer put them outside chunks.
        while pos <= limit:
            op = buf[pos]
            body = pos + 9
            end = body + unpack(buf, pos + 1)[0]
            if end > stop:
                raise struct.error(f"record (opcode 0x{op:02x}) runs past the end")
            if op == OP_MESSAGE:
                add(body)
            elif op == OP_CHUNK:
                (usize,) = _U64.unpack_from(buf, body + 16)
                comp, p = _mcap_string(buf, body + 28)
                (csize,) = _U64.unpack_from(buf, p)
                if p + 8 + csize > end:
                    raise struct.error("chunk records run past the chunk")
                if comp == "":
                    walk(buf, p + 8, p + 8 + csize, bi, False)
                else:
                    buffers.append(_decompress(memoryview(buf)[p + 8:p + 8 + csize], comp, usize))
                    walk(buffers[-1], 0, len(buffers[-1]), len(buffers) - 1, False)
            elif op == OP_SCHEMA or op == OP_CHANNEL:
                schema_or_channel(buf, op, body)
            elif op == OP_METADATA:
                name, p = _mcap_string(buf, body)
                if name == "rosbag2" and metadata:
                    p += 4  # byte length of the map
                    while p < end:
                        k, p = _mcap_string(buf, p)
                        v, p = _mcap_string(buf, p)
                        if k == "serialized_metadata":
                            custom = _custom_from_serialized(v)
            elif op == OP_FOOTER:
                complete = True
                return
            pos = end
        if pos != stop:
            raise struct.error("record header past the end")

    try:
        walk(data, 8, len(data), 0, True)
    except Exception as exc:  # any damage: keep what came before it
        problem = str(exc) or type(exc).__name__
    truncated = not complete

    # Vectorised: length, channel id and log time of every message record, then payload slices per topic.
    if len(buffers) > 1:
        base = np.concatenate(([0], np.cumsum([len(b) for b in buffers])[:-1]))
        flat = np.frombuffer(b"".join(bytes(b) for b in buffers), dtype=np.uint8)
    else:
        base = np.zeros(1, dtype=np.int64)
        flat = np.frombuffer(data, dtype=np.uint8)
    offs = np.concatenate([base[bi] + np.asarray(o, dtype=np.int64) for bi, o in found] or [np.zeros(0, np.int64)])

    lens, chan, logt = _message_headers(flat, offs)
    good = lens >= 22
    if not good.all():
        problem = problem or "message record shorter than its header"
        truncated = True
        offs, lens, chan, logt = offs[good], lens[good], chan[good], logt[good]
    counts: dict[str, int] = {t: 0 for t, _ in channels.values()}
    messages: dict[str, _Payloads] = {}
    for cid, (topic, msgtype) in channels.items():
        sel = np.flatnonzero(chan == cid)
        counts[topic] = counts.get(topic, 0) + int(sel.size)
        if _wanted(topic, msgtype):
            messages[topic] = _Payloads(logt[sel], flat, offs[sel] + 22, lens[sel] - 22)
    notes = []
    if truncated:
        n = sum(len(v) for v in messages.values())
        notes.append(f"{mcap_path.name}: file is truncated or damaged ({problem or 'no MCAP footer'}); "
                     f"analysed the {n} needed messages before the damage")
    return _Raw({t: m for t, m in channels.values()}, counts, messages, custom, truncated, notes)


def _read_rosbags(bag_dir: Path) -> _Raw:
    """A closed bag: rosbags reads metadata.yaml (topics, counts, custom_data) and checks the storage; the
    payloads of a single uncompressed-or-zstd MCAP come from :func:`_scan_mcap` (rosbags' per-message reader
    is the slow part of a 60 s bag), anything else through rosbags' messages()."""
    with Reader(bag_dir) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        counts: dict[str, int] = {}
        for c in reader.connections:
            counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
        custom = dict(reader.storage.metadata.custom or {})
        files = [Path(st.path) for st in getattr(reader.storage, "storages", [])]
        # 'file' compression: the storage path is rosbags' decompressed copy; 'message' needs rosbags.
        plain = (reader.compression_mode or "") in ("", "none", "file")
        if plain and len(files) == 1 and files[0].suffix == ".mcap":
            scanned = _scan_mcap(files[0], metadata=False)
            if scanned.truncated:
                raise BagError(bag_dir, _closed_but_damaged(files[0], scanned))
            return _Raw(topics, counts, scanned.messages, custom)
        conns = [c for c in reader.connections if _wanted(c.topic, c.msgtype)]
        items: dict[str, list] = {c.topic: [] for c in conns}
        if conns:
            for conn, ts, data in reader.messages(connections=conns):
                items[conn.topic].append((ts, data))
    return _Raw(topics, counts, {t: _Payloads.from_list(v) for t, v in items.items()}, custom)


def _custom_from_serialized(text: str) -> dict[str, str]:
    """custom_data of rosbag2 metadata YAML (metadata.yaml wraps it in rosbag2_bagfile_information, the MCAP
    metadata record does not)."""
    try:
        info = yaml.safe_load(text) or {}
        info = info.get("rosbag2_bagfile_information", info)
        return {str(k): str(v) for k, v in (info.get("custom_data") or {}).items()}
    except (yaml.YAMLError, AttributeError, TypeError):
        return {}


def _bag_files(path: Path) -> tuple[Path | None, Path | None]:
    """(bag directory with metadata.yaml or None, the .mcap file or None) for a run path."""
    if path.is_file():
        if path.suffix != ".mcap":
            raise BagError(path, "not a bag: expected a rosbag2 directory or an .mcap file")
        return None, path
    if not path.is_dir():
        raise BagError(path, "no such bag (file or directory not found)")
    mcaps = sorted(path.glob("*.mcap"))
    if len(mcaps) > 1:
        raise BagError(path, f"{len(mcaps)} .mcap files in one run directory; expected one")
    meta = path / "metadata.yaml"
    return (path if meta.is_file() else None), (mcaps[0] if mcaps else None)


def _closed_but_damaged(mcap_path: Path, raw: _Raw) -> str:
    """Why a closed bag (metadata.yaml written after its MCAP was complete) with a damaged MCAP is skipped: the
    file was cut or damaged after the recording, so what is left is not the run its metadata describes."""
    problem = raw.notes[0].split(" (", 1)[1].split("); ", 1)[0] if raw.notes else "no MCAP footer"
    n = sum(len(v) for v in raw.messages.values())
    return (f"{mcap_path.name} is truncated or damaged ({problem}) although metadata.yaml says the bag was "
            f"closed: damaged after recording, not analysed ({n} needed messages readable before the damage)")


def _read_raw(path: Path) -> _Raw:
    bag_dir, mcap_path = _bag_files(path)
    if bag_dir is None and mcap_path is None:
        raise BagError(path, "no metadata.yaml and no .mcap file: not a rosbag2 run directory")
    if bag_dir is not None:
        try:
            return _read_rosbags(bag_dir)
        except BagError:
            raise
        except Exception as exc:
            if mcap_path is None:
                raise BagError(path, f"cannot read the bag: {exc}") from None
            raw = _scan_mcap(mcap_path)
            if raw.truncated:
                raise BagError(path, _closed_but_damaged(mcap_path, raw)) from None
            if not raw.custom:  # the MCAP lost its metadata record with its end: take metadata.yaml's
                try:
                    raw.custom = _custom_from_serialized((bag_dir / "metadata.yaml").read_text())
                except OSError:
                    pass
            raw.notes.insert(0, f"rosbags could not read the bag ({exc}); read the .mcap directly")
            return raw
    raw = _scan_mcap(mcap_path)
    if path.is_dir():
        raw.notes.insert(0, "no metadata.yaml (the recorder did not close the bag); read the .mcap directly")
    return raw


# ---------------------------------------------------------------------------------- loading
def _find_topic(raw: _Raw, name: str) -> str | None:
    """The bag topic for ``name``: exact, or the one topic ending in it (a launch namespace)."""
    if name in raw.topics:
        return name
    # "/ns/ground_truth/joint_states" ends in "/joint_states" too: a longer known name is not a hit.
    longer = [k for k in _TYPES if k != name and k.endswith(name)]
    hits = [t for t in raw.topics if t.endswith(name) and not any(t.endswith(k) for k in longer)]
    return hits[0] if len(hits) == 1 else None


def _json_custom(custom: dict, key: str, where: Path, warnings: list[str]) -> dict | None:
    text = custom.get(key)
    if text is None:
        return None
    if text.startswith(BASE64_PREFIX):  # bag_format.metadata_json: JSON that needed escapes
        try:
            text = json.dumps(parse_metadata_json(text))
        except ValueError as exc:
            warnings.append(f"metadata custom_data '{key}' is not valid base64 JSON ({exc}); ignored")
            return None
    try:
        value = json.loads(text)
    except ValueError as exc:
        try:
            value = json.loads(_unfold_json(text))
        except ValueError:
            warnings.append(f"metadata custom_data '{key}' is not valid JSON ({exc}); ignored")
            return None
    if not isinstance(value, dict):
        warnings.append(f"metadata custom_data '{key}' is not a JSON object; ignored")
        return None
    return value


def _unfold_json(text: str) -> str:
    """Undo the YAML writer's fold inside an escape: rosbags writes metadata.yaml with ruamel.yaml, whose
    double-quoted emitter may break a long line right after an escaped backslash, which reads back as
    "\\ n" instead of "\\n". In JSON a backslash is always followed by the escaped character, never by a
    space, so dropping one space after each backslash restores exactly the original text."""
    out = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if c == "\\" and i + 1 < n:
            j = i + 2 if text[i + 1] == " " and i + 2 < n else i + 1
            out.append(c + text[j])
            i = j + 1
        else:
            out.append(c)
            i += 1
    return "".join(out)


def load_bag(path) -> RunData:
    """Load one run (a rosbag2 directory or a bare ``.mcap``) into a :class:`RunData`.

    Raises :class:`BagError` (``"<path>: <problem>"``) when the bag cannot be
    analysed: unreadable or not a bag, no ``/joint_states`` or
    ``/reference_trajectory`` data, or a robot other than the Panda. Lesser
    problems (a missing optional topic, a truncated file, bad metadata) are
    listed in ``RunData.warnings``.
    """
    path = Path(path)
    raw = _read_raw(path)
    warnings = list(raw.notes)
    config = _json_custom(raw.custom, CONFIG_KEY, path, warnings) or {}
    status = _json_custom(raw.custom, STATUS_KEY, path, warnings)

    # Events first: a bag that could not be closed carries its configuration only there.
    events: list[dict] = []
    ev_topic = _find_topic(raw, EVENTS)
    if ev_topic and raw.messages.get(ev_topic):
        msgs = raw.messages[ev_topic]
        events, bad = decode_events((msgs.get(i), int(msgs.log_ns[i])) for i in range(len(msgs)))
        if bad:
            warnings.append(f"{ev_topic}: {bad} message(s) could not be decoded; ignored")
    if not config:
        cfg_events = [e for e in events if e.get("event") == "run_config" and isinstance(e.get("config"), dict)]
        if cfg_events:
            config = cfg_events[0]["config"]
            warnings.append("configuration taken from the run_config event (no bag metadata)")
        else:
            warnings.append("no run configuration in the bag metadata (custom_data 'panda_bench')")
    robot = config.get("robot")
    if robot is not None and robot != "panda":
        raise BagError(path, f"recorded robot is '{robot}', not 'panda'")
    if status is None:
        finished = [e for e in events if e.get("event") == ev.RUN_FINISHED]
        if finished:
            status = finished[-1]

    missing = []
    for name in REQUIRED_TOPICS:
        topic = _find_topic(raw, name)
        if topic is None:
            missing.append(name)
        elif not raw.messages.get(topic):
            missing.append(f"{name} (topic present, 0 messages{' before the damage' if raw.truncated else ''})")
    if missing:
        have = ", ".join(sorted(raw.topics)) or "none"
        damage = f" ({'; '.join(raw.notes)})" if raw.truncated else ""
        raise BagError(path, f"missing {' and '.join(missing)}; topics in the bag: {have}{damage}")
    optional_missing = [n for n in OPTIONAL_TOPICS if _find_topic(raw, n) is None]
    for n in optional_missing:
        warnings.append(f"topic {n} missing")

    # Joint states.
    js_topic = _find_topic(raw, JOINT_STATES)
    stamps, names, pos, vel, eff = _decode_joint_states(raw.messages[js_topic], f"{path}: {js_topic}")
    try:
        order = _arm_columns(names, js_topic, warnings)
    except JointNameError as exc:
        raise BagError(path, f"not a Panda run: {exc}") from None
    for label, arr in (("position", pos), ("velocity", vel), ("effort", eff)):
        if arr.shape[1] != len(names):
            raise BagError(path, f"{js_topic}: {arr.shape[1]} {label} values for {len(names)} joints")
    if order is not None:
        pos, vel, eff = pos[:, order], vel[:, order], eff[:, order]
    stamps, pos, vel, eff, dropped = _monotonic(stamps, pos, vel, eff)
    if dropped:
        warnings.append(f"{js_topic}: dropped {dropped} messages with repeated or out-of-order stamps")

    q_meas, qd_meas = pos, vel
    truth_topic = _find_topic(raw, GROUND_TRUTH)
    truth = False
    if truth_topic and raw.messages.get(truth_topic):
        t_stamps, t_names, t_pos, t_vel, _ = _decode_joint_states(raw.messages[truth_topic], f"{path}: {truth_topic}")
        t_order = _arm_columns(t_names, truth_topic, warnings)
        if t_order is not None:
            t_pos, t_vel = t_pos[:, t_order], t_vel[:, t_order]
        t_stamps, t_pos, t_vel, _ = _monotonic(t_stamps, t_pos, t_vel)
        idx = np.minimum(np.searchsorted(t_stamps, stamps), max(t_stamps.size - 1, 0))
        if t_stamps.size and np.array_equal(t_stamps[idx], stamps):
            pos, vel, truth = t_pos[idx], t_vel[idx], True
        else:
            warnings.append(f"{truth_topic}: does not cover every {js_topic} stamp; accuracy is measured on "
                            f"{js_topic} (the measurement)")

    # Effort commands (optional).
    cmd_topic = _find_topic(raw, EFFORT_COMMAND)
    cmd_t, cmd = _commands(raw, cmd_topic, path, warnings)

    # Reference: the last (latched) message.
    ref_topic = _find_topic(raw, REFERENCE)
    ref_msgs = raw.messages[ref_topic]
    if len(ref_msgs) > 1:
        warnings.append(f"{ref_topic}: {len(ref_msgs)} messages; using the last one (the reference in force)")
    reference = decode_reference(ref_msgs.get(len(ref_msgs) - 1), path, ref_topic)
    disturbances = _disturbances(events, raw, stamps)
    states = _controller_states(raw, path, warnings)
    run = RunData(path=path, name=run_name(path), config=config, status=status, stamp_ns=stamps,
                  t=stamps / NS_PER_S, q=pos, qd=vel, tau=eff, command_t=cmd_t, command=cmd, reference=reference,
                  events=events, disturbances=disturbances, controller_states=states, topic_counts=dict(raw.counts),
                  missing_topics=optional_missing, warnings=warnings, truncated=raw.truncated,
                  q_measured=q_meas, qd_measured=qd_meas, truth=truth)
    if run.t.size < 2:
        raise BagError(path, f"{js_topic}: only {run.t.size} message(s); nothing to analyse")
    return run


def decode_events(payloads) -> tuple[list[dict], int]:
    """``/events`` payloads ((CDR bytes, log time ns), in the bag's order) as the events' dicts, in stamp
    order (a stable sort: one stamp's events stay in the order they were written); also the count of
    payloads that could not be decoded."""
    store = typestore()
    events, bad = [], 0
    for data, log_ns in payloads:
        try:
            e = ev.parse_event(store.deserialize_cdr(data, _TYPES[EVENTS]).data)
        except Exception:
            bad += 1
            continue
        e.setdefault("stamp_ns", int(log_ns))
        events.append(e)
    events.sort(key=lambda e: int(e.get("stamp_ns", 0)))
    return events, bad


def decode_reference(data: bytes, path: Path, topic: str = REFERENCE) -> Trajectory:
    """The latched ``/reference_trajectory`` payload as the Trajectory the controller sampled (BagError when
    it is not a usable Panda trajectory)."""
    try:
        return trajectory_from_msg(typestore().deserialize_cdr(data, _TYPES[REFERENCE]))
    except JointNameError as exc:
        raise BagError(path, f"not a Panda run: {exc}") from None
    except Exception as exc:  # undecodable message or an invalid trajectory
        raise BagError(path, f"{topic}: unusable reference: {exc}") from None


def run_from_arrays(path: Path, config: dict, status: dict | None, stamp_ns: np.ndarray, q: np.ndarray,
                    qd: np.ndarray, tau: np.ndarray, command_ns: np.ndarray, command: np.ndarray,
                    reference: bytes, events: list[tuple[bytes, int]], states: dict[str, tuple],
                    topic_counts: dict[str, int], truth: tuple[np.ndarray, np.ndarray] | None = None) -> RunData:
    """The :class:`RunData` :func:`load_bag` would read from a run's bag, built from what the run's engine
    held instead of the file (``RunSpec.analyze``: the run is analysed where it ran; test_held_run checks
    both give the same values).

    ``config`` and ``status`` are the bag's metadata dicts; ``stamp_ns``, ``q``, ``qd``, ``tau`` the
    ``/joint_states`` stamps and rows (the measurement), ``truth`` the ``/ground_truth/joint_states``
    positions and velocities at the same stamps (None: exact sensors), ``command_ns``/``command`` the
    ``/effort_command`` stream, ``reference`` the reference's CDR payload, ``events`` the ``/events``
    payloads with their log times, ``states`` ``{topic: (stamps s, labels, values)}`` of the controller's
    state stream and ``topic_counts`` the messages per topic. Raises BagError as load_bag does when there
    is nothing to analyse."""
    events_, _ = decode_events(events)
    stamps = np.asarray(stamp_ns, dtype=np.int64)
    q_true, qd_true = truth if truth is not None else (q, qd)
    run = RunData(path=path, name=run_name(path), config=config, status=status, stamp_ns=stamps,
                  t=stamps / NS_PER_S, q=q_true, qd=qd_true, tau=tau, command_t=command_ns / NS_PER_S,
                  command=command, reference=decode_reference(reference, path), events=events_,
                  disturbances=_disturbances(events_, None, stamps),
                  controller_states={topic: ControllerState(topic, np.asarray(t, dtype=float), tuple(labels), values)
                                     for topic, (t, labels, values) in states.items()},
                  topic_counts=dict(topic_counts), q_measured=q, qd_measured=qd, truth=truth is not None)
    if run.t.size < 2:
        raise BagError(path, f"{JOINT_STATES}: only {run.t.size} message(s); nothing to analyse")
    return run


def _arm_columns(names: list[str], topic: str, warnings: list[str]) -> np.ndarray | None:
    """Columns of panda_joint1..7 in ``names`` (None: already in order); extra joints (a gripper) are dropped."""
    if all(n in names for n in JOINT_NAMES) and len(names) > N_JOINTS and len(set(names)) == len(names):
        extra = [n for n in names if n not in JOINT_NAMES]
        warnings.append(f"{topic}: ignored joints {extra} (not panda_joint1..7)")
        return np.array([names.index(n) for n in JOINT_NAMES])
    return joint_index(names, where=topic)


def run_name(path: Path) -> str:
    return path.stem if path.is_file() else path.name


def _monotonic(stamps: np.ndarray, *arrays):
    """Sort by stamp and keep the last message of each repeated stamp; returns (stamps, *arrays, dropped)."""
    if stamps.size < 2 or np.all(np.diff(stamps) > 0):
        return (stamps, *arrays, 0)
    order = np.argsort(stamps, kind="stable")
    s = stamps[order]
    keep = np.ones(s.size, dtype=bool)
    keep[:-1] = s[1:] != s[:-1]
    sel = order[keep]
    return (stamps[sel], *(a[sel] for a in arrays), int(stamps.size - sel.size))


def _commands(raw: _Raw, topic: str | None, path: Path, warnings: list[str]):
    empty = (np.empty(0), np.empty((0, N_JOINTS)))
    if not topic or not raw.messages.get(topic):
        return empty
    try:
        stamps, names, _, _, eff = _decode_joint_states(raw.messages[topic], f"{path}: {topic}")
    except BagError as exc:
        warnings.append(f"{exc.problem}; {topic} ignored")
        return empty
    width = len(names) if names else N_JOINTS  # names may be left empty: then panda_joint1..7 order
    if eff.shape[1] != width:
        warnings.append(f"{topic}: {eff.shape[1]} effort values per message for {width} joints; ignored")
        return empty
    if names:
        try:
            order = _arm_columns(names, topic, warnings)
        except JointNameError as exc:
            warnings.append(f"{exc}; ignored")
            return empty
        if order is not None:
            eff = eff[:, order]
    stamps, eff, _ = _monotonic(stamps, eff)
    return stamps / NS_PER_S, eff


def _disturbances(events: list[dict], raw: _Raw | None, js_stamps: np.ndarray) -> list[Disturbance]:
    """Pushes from the sim's disturbance events (what was applied), else from the /disturbance requests."""
    changes = []  # (t, link, force, torque)
    source = "events"
    sim = [e for e in events if e.get("event") in (ev.DISTURBANCE_START, ev.DISTURBANCE_END)
           and e.get("source", "sim") == "sim"]
    for e in sim:
        force = tuple(float(v) for v in (e.get("force") or (0.0, 0.0, 0.0)))
        torque = tuple(float(v) for v in (e.get("torque") or (0.0, 0.0, 0.0)))
        if e["event"] == ev.DISTURBANCE_END:
            force, torque = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        changes.append((int(e.get("stamp_ns", 0)) / NS_PER_S, str(e.get("link", "")), force, torque))
    topic = _find_topic(raw, DISTURBANCE) if raw is not None else None  # None: the engine's own events only
    if not sim and topic and raw.messages.get(topic):
        source = "topic"
        store = typestore()
        now_ns = int(js_stamps[0]) if js_stamps.size else 0
        msgs = raw.messages[topic]
        for i in range(len(msgs)):
            m = store.deserialize_cdr(msgs.get(i), _TYPES[DISTURBANCE])
            stamp = m.header.stamp.sec * NS_PER_S + m.header.stamp.nanosec
            f, tq = m.wrench.force, m.wrench.torque
            # "A stamp in the past means now": it takes effect when it was logged at the latest.
            changes.append((max(stamp, now_ns) / NS_PER_S, m.header.frame_id, (f.x, f.y, f.z), (tq.x, tq.y, tq.z)))
        changes.sort(key=lambda c: c[0])
    out: list[Disturbance] = []
    active = None
    for t, link, force, torque in changes:
        nonzero = any(force) or any(torque)
        if active is not None:
            out.append(Disturbance(len(out), active[1], active[2], active[3], active[0], t, source))
            active = None
        if nonzero:
            active = (t, link, force, torque)
    if active is not None:
        out.append(Disturbance(len(out), active[1], active[2], active[3], active[0], None, source))
    return out


def _controller_states(raw: _Raw, path: Path, warnings: list[str]) -> dict[str, ControllerState]:
    out = {}
    for topic, msgtype in raw.topics.items():
        if msgtype != _MULTI_ARRAY or not topic.endswith("/state") or not raw.messages.get(topic):
            continue
        try:
            labels, data = _decode_multi_arrays(raw.messages[topic], f"{path}: {topic}")
        except BagError as exc:
            warnings.append(f"{exc.problem} on {topic}; ignored")
            continue
        log_t = raw.messages[topic].log_ns / NS_PER_S
        if labels and labels[0] == "stamp":
            t, labels, data = data[:, 0], labels[1:], data[:, 1:]
        else:
            t = log_t
        out[topic] = ControllerState(topic, np.asarray(t, dtype=float), tuple(labels), data)
    return out


# ---------------------------------------------------------------------------------- results folders
def find_bags(root) -> list[Path]:
    """Run bags under ``root``: directories holding ``metadata.yaml`` or a ``.mcap``, and loose ``.mcap`` files.

    ``root`` itself may be a single bag. Sorted by path.
    """
    root = Path(root)
    if root.is_file():
        return [root]
    if (root / "metadata.yaml").is_file() or any(root.glob("*.mcap")):
        return [root]
    found: set[Path] = set()
    for p in root.rglob("*"):
        if p.name == "metadata.yaml" and p.is_file():
            found.add(p.parent)
        elif p.suffix == ".mcap" and p.is_file():
            found.add(p.parent if p.parent != root else p)
    # A directory bag found through its .mcap and its metadata.yaml is one bag.
    return sorted(found)


def summary_bag_path(base: Path, bag: str) -> Path:
    """Where a summary.json ``bag`` entry is: as written (absolute, or relative to the working directory the
    launcher ran in) if it exists, else relative to the results folder, else by name in it (a moved folder)."""
    p = Path(bag)
    for candidate in (p, base / p, base / p.name):
        if candidate.exists():
            return candidate
    return base / p.name


def read_summary(root: Path) -> tuple[list[dict], str | None]:
    """The launcher's ``summary.json`` (list of run records) and a problem description, if any."""
    path = Path(root) / "summary.json"
    if not path.is_file():
        return [], None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        return [], f"{path}: unreadable ({exc}); ignored"
    if isinstance(data, dict) and isinstance(data.get("runs"), list):
        data = data["runs"]
    if not isinstance(data, list) or not all(isinstance(d, dict) for d in data):
        return [], f"{path}: expected a list of run objects; ignored"
    return data, None


@dataclass
class ResultsFolder:
    """What a results folder holds before any bag is read: its bags (sorted by path), the launcher's summary,
    and the bags the summary lists as completed but that are not there (skipped)."""

    root: Path
    bags: list[Path]
    summary: list[dict]
    summary_problem: str | None
    missing: list[SkippedBag]


def results_folder(root) -> ResultsFolder:
    """The bags and summary of ``root``. Raises :class:`BagError` when ``root`` does not exist or holds no
    bag at all."""
    root = Path(root)
    if not root.exists():
        raise BagError(root, "no such results directory")
    bags = find_bags(root)
    summary, problem = read_summary(root if root.is_dir() else root.parent)
    if not bags:
        if not summary:
            raise BagError(root, "no run bags found (expected run directories with metadata.yaml and an "
                                 ".mcap file, or .mcap files)")
    missing = []
    base = root if root.is_dir() else root.parent
    on_disk = {b.resolve() for b in bags}
    for s in summary:
        # A run the launcher reports as completed must have its bag here; say so when it does not.
        bag = s.get("bag")
        if bag and s.get("status") == "completed" and summary_bag_path(base, bag).resolve() not in on_disk:
            missing.append(SkippedBag(str(summary_bag_path(base, bag)), "listed in summary.json but no bag found "
                                                                        "there"))
    return ResultsFolder(root, bags, summary, problem, missing)


def try_load_bag(bag: Path) -> RunData | SkippedBag:
    """:func:`load_bag`, or the reason it could not be analysed (never raises)."""
    try:
        return load_bag(bag)
    except BagError as exc:
        return SkippedBag(str(bag), exc.problem)
    except Exception as exc:  # a bag must never abort the analysis of the others
        return SkippedBag(str(bag), f"unexpected error while reading: {type(exc).__name__}: {exc}")


def load_results(root) -> Results:
    """Load every bag under ``root``; bags that cannot be analysed are listed in ``Results.skipped``.

    Raises :class:`BagError` when ``root`` does not exist or holds no bag at all.
    """
    folder = results_folder(root)
    runs, skipped = [], list(folder.missing)
    for bag in folder.bags:
        loaded = try_load_bag(bag)
        (skipped if isinstance(loaded, SkippedBag) else runs).append(loaded)
    return Results(folder.root, runs, skipped, folder.summary, folder.summary_problem)
