"""Writing a run's rosbag2 MCAP bag (no ROS import): shared by the recorder node and the in-process engine.

The format (topics, metadata keys and encoding, MCAP records) is the contract's
(``panda_bench_sim.contract.bag_format``, docs/design.md, Bag format); this module writes it, fast:
log time = the message's own sim-time stamp, so a bag's timeline is the run's, independent of when DDS
delivered each message.
"""
from __future__ import annotations

import struct
import types
from collections import defaultdict
from contextlib import contextmanager
from functools import lru_cache
from io import BytesIO
from pathlib import Path

import numpy as np
import rosbags.rosbag2.writer
import yaml
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import write_string, write_uint16, write_uint32, write_uint64

from panda_bench_sim.contract import events as ev
from panda_bench_sim.contract.bag_format import (
    CHUNK_BYTES,
    CONFIG_KEY,
    MESSAGE_RECORD,
    MESSAGE_RECORD_FIXED,
    OP_CHUNK,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    STATUS_KEY,
    has_ground_truth,
    metadata_json,
    offered_qos,
    with_ros_distro,
)
from panda_bench_sim.contract.cdr import MultiArrayFirstValue, encode_string, stamp_from_cdr, string_from_cdr, typestore
from panda_bench_sim.contract.topics import (
    EVENTS,
    GROUND_TRUTH,
    JOINT_STATE_TYPE,
    LATCHED,
    ROBOT_DESCRIPTION,
    RUN_TOPICS,
    STAMP_FIRST_TYPES,
    STATE_TYPE,
    TF,
    TF_STATIC,
    TF_TYPE,
    state_topic,
)


def _index_bytes(entries) -> tuple[int, bytes]:
    """(count, little-endian uint64 pairs) of a chunk's message index for one channel: ``entries`` holds
    (log time, offset) tuples from single writes and (k, 2) uint64 arrays from block writes, in order."""
    parts, pending, count = [], [], 0
    for entry in entries:
        if isinstance(entry, tuple):
            pending.append(entry)
            continue
        if pending:
            parts.append(np.array(pending, dtype="<u8").tobytes())
            count += len(pending)
            pending = []
        parts.append(entry.astype("<u8", copy=False).tobytes())
        count += len(entry)
    if pending:
        parts.append(np.array(pending, dtype="<u8").tobytes())
        count += len(pending)
    return count, b"".join(parts)


class _ChunkBuffer:
    """The pending chunk's bytes as a list of parts (``write``, ``tell``, ``getvalue`` as BytesIO): a 1 MiB
    BytesIO grows by reallocating and copying, and the chunk was copied twice more on closing; the parts
    go to the file as they are. A part is kept, not copied: writers hand over buffers they never reuse."""

    __slots__ = ("parts", "size")

    def __init__(self):
        self.parts: list = []
        self.size = 0

    def write(self, data) -> int:
        self.parts.append(data)
        n = len(data) if not isinstance(data, memoryview) else data.nbytes
        self.size += n
        return n

    def tell(self) -> int:
        return self.size

    def getvalue(self) -> bytes:
        return b"".join(self.parts)


def _new_chunk(chunk_type):
    return chunk_type(2**63 - 1, 0, _ChunkBuffer(), defaultdict(list))


def _close_chunk(st) -> None:
    """rosbags' ``McapStorage.close_chunk`` for a :class:`_ChunkBuffer` chunk, with the message index packed
    by numpy (it wrote two uint64 per message through BytesIO, about 1 µs a message): the same bytes
    (test_bag_writer checks the file against rosbags' own)."""
    chunk = st.chunk
    data = chunk.bio
    uncompressed = data.tell()
    compression = st.compression.encode()
    if st.compression or not isinstance(data, _ChunkBuffer):
        body = [st.compressor(data.getvalue())]
    else:
        body = data.parts  # rosbags' compressor for "none" is the identity
    compressed_size = sum(len(p) if not isinstance(p, memoryview) else p.nbytes for p in body)
    header = struct.pack("<QQQI", chunk.message_start_time, chunk.message_end_time, uncompressed, 0)
    header += struct.pack("<I", len(compression)) + compression + struct.pack("<Q", compressed_size)
    bio = st.bio
    chunk_start = bio.tell()
    bio.write(struct.pack("<BQ", OP_CHUNK, len(header) + compressed_size) + header)
    for part in body:
        bio.write(part)
    chunk_end = bio.tell()
    offsets: list[tuple[int, int]] = []
    for cid, msgs in chunk.msgs.items():
        offsets.append((cid, bio.tell()))
        count, index = _index_bytes(msgs)
        bio.write(struct.pack("<BQHI", OP_MESSAGE_INDEX, 6 + len(index), cid, count * 16) + index)
    rec = BytesIO()
    write_uint64(rec, chunk.message_start_time)
    write_uint64(rec, chunk.message_end_time)
    write_uint64(rec, chunk_start)
    write_uint64(rec, chunk_end - chunk_start)
    write_uint32(rec, len(offsets) * 10)
    for cid, offset in offsets:
        write_uint16(rec, cid)
        write_uint64(rec, offset)
    write_uint64(rec, bio.tell() - chunk_end)
    write_string(rec, st.compression)
    write_uint64(rec, compressed_size)
    write_uint64(rec, uncompressed)
    st.chunks.append(rec)
    st.chunk = _new_chunk(type(chunk))

class _LibyamlSafeYaml:
    """The part of ruamel's ``YAML(typ="safe")`` that rosbags' Writer uses (``default_flow_style``, ``dump``), on
    libyaml's emitter: the same text, a third of the time. ruamel's pure-Python representer took ~10 ms of each
    bag's close (metadata.yaml and the MCAP metadata record, each dumped once) and more for the QoS of every
    connection: a warm worker's largest cost between two runs. test_bag_writer checks the files are the same."""

    def __init__(self, typ: str = "safe"):
        self.default_flow_style = False

    def dump(self, data, stream) -> None:
        key = (repr(data), self.default_flow_style)
        text = _SMALL_DUMPS.get(key)
        if text is None:
            # ruamel's safe defaults: keys sorted, unicode as is, 80 columns
            text = yaml.dump(data, Dumper=_DUMPER, default_flow_style=self.default_flow_style, sort_keys=True,
                             allow_unicode=True)
            if len(text) < 1024:  # the QoS of a connection: two kinds in every bag
                _SMALL_DUMPS[key] = text
        stream.write(text)


_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
_SMALL_DUMPS: dict = {}


@lru_cache(maxsize=None)
def _definition(msgtype: str) -> tuple[str, str]:
    """rosbags' (message definition, RIHS01 hash) of ``msgtype``, made once per process: a bag has about nine
    connections, and a warm worker writes one bag after another."""
    store = typestore()
    return store.generate_msgdef(msgtype, ros_version=2)[0], store.hash_rihs01(msgtype)
ROSBAGS_YAML = _LibyamlSafeYaml  # None: rosbags' own (ruamel), as the differential test writes its reference


@contextmanager
def _rosbags_yaml():
    """rosbags' Writer dumping its YAML with :data:`ROSBAGS_YAML` while the block runs (its module's name
    ``YAML``: the Writer has no parameter for it)."""
    if ROSBAGS_YAML is None:
        yield
        return
    own = rosbags.rosbag2.writer.YAML
    rosbags.rosbag2.writer.YAML = ROSBAGS_YAML
    try:
        yield
    finally:
        rosbags.rosbag2.writer.YAML = own


class BagExistsError(FileExistsError):
    """The bag path exists already: a run never overwrites a bag."""


class BagWriteError(OSError):
    """Writing the bag failed (a full disk, a file-size limit); ``str`` is one line naming the file. The bag is
    then left unclosed: no metadata.yaml, so it never claims to be complete; its MCAP reads up to the last
    chunk written (as a killed recorder's)."""


class RunBag:
    """An open run bag: ``write(topic, payload)`` takes CDR bytes and finds the log time itself.

    ``namespace`` prefixes topic names ("/" by default) so the recorded names are the absolute
    ones a graph in that namespace used.
    """

    def __init__(self, path: str | Path, controller: str, config: dict, namespace: str = "/", tf: bool = False):
        self.path = Path(path)
        if self.path.exists():
            raise BagExistsError(f"{self.path}: bag path exists; a run never overwrites a bag")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.set_custom_data(CONFIG_KEY, metadata_json(config))
        self._writer.open()
        prefix = namespace.rstrip("/") + "/"
        topics = dict(RUN_TOPICS)
        if has_ground_truth(config):
            topics[GROUND_TRUTH] = JOINT_STATE_TYPE
        topics[state_topic(controller)] = STATE_TYPE
        if tf:  # absolute names (tf2's); /tf_static is latched
            topics.update({TF: TF_TYPE, TF_STATIC: TF_TYPE})
        self.connections = {}
        self._stamp_first = {}
        with _rosbags_yaml():
            for topic, msgtype in topics.items():
                latched = topic in LATCHED or topic == TF_STATIC
                msgdef, rihs01 = _definition(msgtype)
                conn = self._writer.add_connection(topic if topic.startswith("/") else prefix + topic, msgtype,
                                                   msgdef=msgdef, rihs01=rihs01,
                                                   offered_qos_profiles=[offered_qos(latched)])
                self.connections[topic] = conn
                self._stamp_first[topic] = msgtype in STAMP_FIRST_TYPES
        self.counts = dict.fromkeys(topics, 0)
        self._state_stamp = MultiArrayFirstValue()
        self.status: dict | None = None
        self.closed = False
        self.failed: str | None = None  # why writing the file failed (BagWriteError), if it did
        # Called with (topic, log time, payload) for every message written one by one (events, the URDF,
        # pushes; not the 1 kHz blocks): --live's view of an in-process run.
        self.tap = None
        self._config = config
        storage = getattr(self._writer, "storage", None)
        # rosbags' McapWriter.write builds each record through a dozen small BytesIO writes; at 3 kHz
        # of messages that is the recorder's main cost. The fast path below writes the identical
        # record in one pack (test_bag_writer checks the files are byte-identical).
        fast = all(hasattr(storage, a) for a in ("chunk", "channel_stats", "close_chunk", "message_start_time",
                                                 "compressor", "compression", "chunks", "bio")) and all(
            hasattr(self._writer, a) for a in ("min_timestamp", "max_timestamp", "counts"))
        self._storage = storage if fast else None
        if fast:
            storage.close_chunk = types.MethodType(_close_chunk, storage)
            if storage.chunk.bio.tell() == 0:
                storage.chunk = _new_chunk(type(storage.chunk))

    def log_time(self, topic: str, data: bytes | memoryview) -> int:
        if self._stamp_first[topic]:
            return stamp_from_cdr(data)
        if topic == EVENTS:
            event = ev.parse_event(string_from_cdr(data))
            return int(event.get("stamp_ns", 0))
        if topic == ROBOT_DESCRIPTION:  # published once, before the run starts
            return 0
        if topic in (TF, TF_STATIC):  # the first transform's stamp, after the sequence length
            return stamp_from_cdr(data, 8) if len(data) >= 16 else 0
        # <controller>/state: data[0] is the stamp in seconds (deserialising it cost a millisecond a message)
        stamp_s = self._state_stamp(data)
        return 0 if stamp_s != stamp_s else int(round(stamp_s * 1e9))

    def write(self, topic: str, data: bytes | memoryview, log_time: int | None = None) -> int:
        """Write one CDR payload; returns the log time used (ns)."""
        if log_time is None:
            log_time = self.log_time(topic, data)
        if self.failed is not None:  # after a failed write nothing more goes to the file
            return log_time
        conn = self.connections[topic]
        st = self._storage
        if st is None:
            self._io(self._writer.write, conn, log_time, data)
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
            bio.write(MESSAGE_RECORD.pack(OP_MESSAGE, MESSAGE_RECORD_FIXED + len(data), cid, 0, log_time, log_time)
                      + bytes(data))
            self._writer.counts[cid] += 1
            if bio.tell() > CHUNK_BYTES:
                self._io(st.close_chunk)
        self.counts[topic] += 1
        if self.tap is not None:
            self.tap(topic, log_time, data)
        return log_time

    def write_block(self, topic: str, log_times, payloads) -> None:
        """Write n same-size CDR payloads (the rows of a uint8 (n, size) array) with their log times (ns).

        The records are exactly those :meth:`write` would write one by one, in the same order, packed
        with one numpy operation per block (the in-process engine records 1 kHz topics this way).
        """
        log_times = np.asarray(log_times, dtype=np.int64)
        n = len(log_times)
        if n == 0 or self.failed is not None:
            return
        st = self._storage
        if st is None:
            for t, row in zip(log_times.tolist(), payloads):
                self.write(topic, row.tobytes(), t)
            return
        size = payloads.shape[1]
        record = MESSAGE_RECORD.size + size
        cid = self.connections[topic].id
        # Records as rows of one uint8 array: the fixed header bytes, the two log-time columns, the payload
        # (plain memory copies; a structured dtype with a byte-array field copied byte by byte).
        raw = np.empty((n, record), dtype=np.uint8)
        raw[:, :MESSAGE_RECORD.size] = np.frombuffer(MESSAGE_RECORD.pack(OP_MESSAGE, MESSAGE_RECORD_FIXED + size,
                                                                         cid, 0, 0, 0),
                                                    dtype=np.uint8)
        stamp_bytes = log_times.astype("<u8").view(np.uint8).reshape(n, 8)
        raw[:, 15:23] = stamp_bytes  # log_time
        raw[:, 23:31] = stamp_bytes  # publish_time
        raw[:, MESSAGE_RECORD.size:] = payloads
        raw = raw.reshape(-1)
        lo, hi = int(log_times.min()), int(log_times.max())
        if lo < st.message_start_time:
            st.message_start_time = self._writer.min_timestamp = lo
        if hi > st.message_end_time:
            st.message_end_time = self._writer.max_timestamp = hi
        i = 0
        while i < n:
            chunk = st.chunk
            start = chunk.bio.tell()
            # As write(): the record that takes the chunk past its size limit is the chunk's last one.
            k = min(n - i, max(0, CHUNK_BYTES - start) // record + 1)
            part = log_times[i:i + k]
            chunk.message_start_time = min(chunk.message_start_time, int(part.min()))
            chunk.message_end_time = max(chunk.message_end_time, int(part.max()))
            index = np.empty((k, 2), dtype=np.uint64)
            index[:, 0] = log_times[i:i + k]
            index[:, 1] = np.arange(start, start + k * record, record)
            chunk.msgs[cid].append(index)  # one entry for k messages: _close_chunk packs it
            chunk.bio.write(raw[i * record:(i + k) * record].data)  # raw is this call's own array
            i += k
            if chunk.bio.tell() > CHUNK_BYTES:
                self._io(st.close_chunk)
        st.channel_stats[cid] += n
        self._writer.counts[cid] += n
        self.counts[topic] += n

    def write_config_event(self) -> None:
        """The configuration also as a t = 0 event, so a bag whose recorder died (no metadata) still says it."""
        self.write(EVENTS, config_event(self._config), 0)

    def set_config(self, config: dict) -> None:
        """Replace the run configuration (a hand run's recorder learns it from the nodes after opening)."""
        self._config = config
        self._writer.set_custom_data(CONFIG_KEY, metadata_json(config))

    def set_status(self, status: dict) -> None:
        self.status = status
        self._writer.set_custom_data(STATUS_KEY, metadata_json(status))

    def _io(self, write, *args) -> None:
        """One write to the file; an OSError leaves the bag unclosed (:class:`BagWriteError`)."""
        try:
            write(*args)
        except OSError as exc:
            self._fail(exc)

    def _fail(self, exc: OSError):
        mcap = self.path / f"{self.path.name}.mcap"
        self.failed = f"cannot write the bag: {mcap}: {exc.strerror or exc}"
        self.closed = True
        for f in (getattr(self._storage or getattr(self._writer, "storage", None), "bio", None),):
            try:
                if f is not None:
                    f.close()  # what the file system took stays; nothing more is written
            except OSError:
                pass
        (self.path / "metadata.yaml").unlink(missing_ok=True)  # a half-written one must not claim the bag closed
        raise BagWriteError(self.failed) from None

    def close(self) -> None:
        if self.failed is not None:
            raise BagWriteError(self.failed)
        if not self.closed:
            self.closed = True
            # rosbags writes `ros_distro: rosbags` into the MCAP metadata record and metadata.yaml; the
            # bag is a ROS 2 Jazzy run, as `ros2 bag info` and the analysis should see.
            storage = self._writer.storage
            storage_close = storage.close
            storage.close = lambda version, metadata: storage_close(version, with_ros_distro(metadata))
            meta = self.path / "metadata.yaml"
            try:
                with _rosbags_yaml():
                    self._writer.close()
                meta.write_text(with_ros_distro(meta.read_text()))
            except OSError as exc:
                self._fail(exc)


def config_event(config: dict) -> bytes:
    """The ``/events`` payload of a run's configuration (the recorder's ``run_config`` event, at t = 0)."""
    return encode_string(ev.make_event("recorder", "run_config", 0, config=config))


class OncePerStamp:
    """One stamped stream (``joint_states``, ``effort_command``, ...) into a :class:`RunBag`, one message per stamp.

    A message with the stamp of the one before it is a repeat and is not written again: a paused
    sim repeats the state it stands in (sim_node's ``paused_state_rate``) and a controller re-sends its
    answer, and in-process runs (no repeats) must give the same bag. While the sim is paused its
    state may still change at the same stamp (the start pose arrives with the task's reference, and a
    controller answering before its reference answers again), so the stream's first stamp is held
    back and the last message of that stamp is the one written, once a later stamp arrives or at
    :meth:`flush`; after it, only byte-identical repeats are dropped (another publisher's different
    message of the same stamp is recorded, as it was sent).
    """

    def __init__(self, bag: RunBag, topic: str):
        self.bag, self.topic = bag, topic
        self._stamp: int | None = None
        self._held: bytes | None = None  # the first stamp's latest message, not written yet
        self._last: bytes | None = None  # the last message written

    def __call__(self, data: bytes) -> None:
        stamp = self.bag.log_time(self.topic, data)
        if stamp == self._stamp:
            if self._held is not None:
                self._held = data
                return
            if data == self._last:
                return
        elif self._held is not None:
            self.flush()
        if self._stamp is None:
            self._held = data
        else:
            self.bag.write(self.topic, data, stamp)
            self._last = data
        self._stamp = stamp

    @property
    def stamp(self) -> int | None:
        """The stamp of the stream's latest message (written or held); None before the first."""
        return self._stamp

    @property
    def count(self) -> int:
        """Messages of the stream so far, the held one included."""
        return self.bag.counts[self.topic] + (self._held is not None)

    def flush(self) -> None:
        if self._held is not None:
            self.bag.write(self.topic, self._held, self._stamp)
            self._last, self._held = self._held, None


class SortedEvents:
    """The ``events`` topic into a :class:`RunBag` in one order, however the messages arrived.

    Every node publishes events, and DDS delivers two writers' messages in either order: at t = 0 the
    nodes' ``*_ready`` events and the sim's ``run_started`` came in a different order on a loaded machine.
    Events are held back and written sorted by (stamp, payload) once the run is ``hold_ns`` of sim time past
    them (:meth:`release`), the rest at :meth:`flush`; an event arriving later than that is written as it
    comes. A recorder that dies loses the events it held, less than the chunk it was filling
    (``CHUNK_BYTES`` is about a second of a 1 kHz run). Wall-clock fields of the sim's ``run_finished``
    (``events.WALL_CLOCK_FIELDS``) stay out of the payload; the bag's status keeps them.
    """

    def __init__(self, bag: RunBag, hold_ns: int = 1_000_000_000):
        self.bag, self.hold_ns = bag, int(hold_ns)
        self._held: list[tuple[int, bytes]] = []

    def __call__(self, data: bytes, text: str) -> None:
        """Hold one event: ``data`` its CDR, ``text`` its JSON."""
        stripped = ev.without_wall_clock(text)
        payload = bytes(data) if stripped is text else encode_string(stripped)
        self._held.append((self.bag.log_time(EVENTS, payload), payload))

    def release(self, progress_ns: int) -> None:
        """Write, in order, every held event ``hold_ns`` or more before ``progress_ns``."""
        bound = int(progress_ns) - self.hold_ns
        if self._held and min(self._held)[0] <= bound:
            due = sorted(e for e in self._held if e[0] <= bound)
            self._held = [e for e in self._held if e[0] > bound]
            for stamp, payload in due:
                self.bag.write(EVENTS, payload, stamp)

    def flush(self) -> None:
        for stamp, payload in sorted(self._held):
            self.bag.write(EVENTS, payload, stamp)
        self._held.clear()
