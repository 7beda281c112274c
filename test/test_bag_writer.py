"""RunBag: log times from payloads, the fast MCAP path, the CDR encoders (against rclpy's messages); the
recorder's one message per stamp (OncePerStamp, and a real recorder_node fed repeats)."""
import json
import time

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from panda_bench_sim.contract.cdr import (
    Float64MultiArrayEncoder,
    JointStateEncoder,
    encode_clock,
    encode_string,
    ros_to_cdr,
    string_from_cdr,
)
from panda_bench_sim.contract.panda import JOINT_NAMES
from panda_bench_tasks.bag import BagExistsError, OncePerStamp, RunBag


def _messages(n):
    enc = JointStateEncoder(JOINT_NAMES)
    rng = np.random.default_rng(1)
    for k in range(n):
        yield "joint_states", enc.encode(k * 1_000_000, *rng.normal(size=(3, 7)))
        yield "clock", encode_clock(k * 1_000_000)
    yield "events", encode_string(json.dumps({"event": "x", "stamp_ns": 5}))


def test_fast_path_writes_the_same_file_as_rosbags(tmp_path, monkeypatch):
    from panda_bench_tasks import bag as bag_module

    n = 3000  # several 1 MiB chunks
    # Same bag name in two folders: the name is written into the file's metadata record.
    fast = RunBag(tmp_path / "fast" / "run", "aic", {"a": 1, "é": "ü " * 60})
    monkeypatch.setattr(bag_module, "ROSBAGS_YAML", None)  # rosbags' own YAML (ruamel) for the reference
    slow = RunBag(tmp_path / "slow" / "run", "aic", {"a": 1, "é": "ü " * 60})
    slow._storage = None  # rosbags' own Writer.write
    del slow._writer.storage.close_chunk  # and rosbags' own close_chunk (RunBag packs the message index)
    monkeypatch.undo()
    for bag in (fast, slow):
        for topic, data in _messages(n):
            bag.write(topic, data)
    fast.close()
    monkeypatch.setattr(bag_module, "ROSBAGS_YAML", None)
    slow.close()
    read = {}
    for name in ("fast", "slow"):
        with AnyReader([tmp_path / name / "run"]) as reader:
            read[name] = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
    assert read["fast"] == read["slow"] and len(read["fast"]) == 2 * n + 1
    # Byte for byte (chunks, indexes, statistics, the QoS of every channel, the metadata record), but for the
    # folder the metadata record names; metadata.yaml too.
    fast_bytes = (tmp_path / "fast/run/run.mcap").read_bytes()
    slow_bytes = (tmp_path / "slow/run/run.mcap").read_bytes()
    assert fast_bytes.index(b"serialized_metadata") > 1_000_000
    assert fast_bytes.replace(b"/fast/", b"/slow/") == slow_bytes
    assert (tmp_path / "fast/run/metadata.yaml").read_text() == (tmp_path / "slow/run/metadata.yaml").read_text()
    assert fast.counts["joint_states"] == n


def test_block_writes_are_the_records_of_single_writes(tmp_path):
    """write_block (the in-process engine's bulk path) writes the very records write() would, chunked alike."""
    from panda_bench_sim.contract.cdr import encode_clock_block

    n = 5000  # several chunks; blocks of 700 rows cross the chunk limit mid-block
    rng = np.random.default_rng(2)
    stamps = np.arange(n, dtype=np.int64) * 1_000_000 + 999_999_000
    q, qd, tau = rng.normal(size=(3, n, 7))
    js, cmd = JointStateEncoder(JOINT_NAMES), JointStateEncoder(JOINT_NAMES, ("effort",))
    labels = ("stamp", "a", "b")
    state = Float64MultiArrayEncoder(labels)
    rows = rng.normal(size=(n, 3))
    one, block = RunBag(tmp_path / "one" / "run", "aic", {}), RunBag(tmp_path / "block" / "run", "aic", {})
    del one._writer.storage.close_chunk  # single writes indexed by rosbags' own close_chunk
    for lo in range(0, n, 700):
        hi = min(n, lo + 700)
        for k in range(lo, hi):
            one.write("joint_states", js.encode(stamps[k], q[k], qd[k], tau[k]), int(stamps[k]))
        for k in range(lo, hi):
            one.write("effort_command", cmd.encode(stamps[k], tau[k]), int(stamps[k]))
        for k in range(lo, hi):
            one.write("clock", encode_clock(stamps[k]), int(stamps[k]))
        for k in range(lo, hi):
            one.write("aic/state", state.encode(rows[k]), int(stamps[k]))
        block.write_block("joint_states", stamps[lo:hi],
                          js.encode_block(stamps[lo:hi], q[lo:hi], qd[lo:hi], tau[lo:hi]))
        block.write_block("effort_command", stamps[lo:hi], cmd.encode_block(stamps[lo:hi], tau[lo:hi]))
        block.write_block("clock", stamps[lo:hi], encode_clock_block(stamps[lo:hi]))
        block.write_block("aic/state", stamps[lo:hi], state.encode_block(rows[lo:hi]))
    one.close()
    block.close()
    assert one.counts == block.counts and block.counts["joint_states"] == n
    a = (tmp_path / "one/run/run.mcap").read_bytes()
    b = (tmp_path / "block/run/run.mcap").read_bytes()
    end = a.index(b"serialized_metadata")
    assert end > 3_000_000 and a[:end] == b[:end]


def test_log_time_comes_from_the_message(tmp_path):
    bag = RunBag(tmp_path / "b", "mrac", {})
    enc = JointStateEncoder(JOINT_NAMES)
    assert bag.write("joint_states", enc.encode(1_234_000_000, *np.zeros((3, 7)))) == 1_234_000_000
    assert bag.write("events", encode_string('{"stamp_ns": 77, "event": "e"}')) == 77
    state = Float64MultiArrayEncoder(("stamp", "x")).encode(np.array([2.5, 1.0]))
    assert bag.write("mrac/state", state) == 2_500_000_000
    assert bag.write("mrac/state",
                     Float64MultiArrayEncoder(("stamp", "x")).encode(np.array([2.75, 1.0]))) == 2_750_000_000
    # Other layouts (read without deserialising): odd label lengths, a data offset, no data at all.
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    for labels, data, expected in ((["abcde", "xy"], [3.125, 1.0], 3_125_000_000), ([], [0.5], 500_000_000),
                                   (["q"], [], 0)):
        msg = Float64MultiArray(data=data)
        msg.layout.dim = [MultiArrayDimension(label=label, size=1, stride=1) for label in labels]
        msg.layout.data_offset = 3
        assert bag.write("mrac/state", ros_to_cdr(msg, "std_msgs/msg/Float64MultiArray")) == expected, labels
    bag.close()


def test_existing_bag_path_is_refused(tmp_path):
    (tmp_path / "b").mkdir()
    with pytest.raises(BagExistsError, match="exists"):
        RunBag(tmp_path / "b", "aic", {})


def test_encoders_match_rclpy_messages():
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

    from panda_bench_sim.contract.messages import float_array, joint_state_msg

    q = np.linspace(-1, 1, 7)
    full = JointStateEncoder(JOINT_NAMES).encode(3_000_000_001, q, 2 * q, 3 * q)
    msg = deserialize_message(full, JointState)
    assert msg.header.stamp.sec == 3 and msg.header.stamp.nanosec == 1
    assert list(msg.name) == list(JOINT_NAMES) and np.array_equal(msg.effort, 3 * q)
    ref = JointState()
    ref.name = list(JOINT_NAMES)
    joint_state_msg(ref, 3_000_000_001, q, 2 * q, 3 * q)
    assert full == ros_to_cdr(ref, "sensor_msgs/msg/JointState")
    effort = JointStateEncoder(JOINT_NAMES, ("effort",)).encode(5, q)
    cmd = deserialize_message(effort, JointState)
    assert len(cmd.position) == 0 and np.array_equal(cmd.effort, q)
    labels = ("stamp", "free_energy")
    array_msg = Float64MultiArray()
    array_msg.layout.dim = [MultiArrayDimension(label=lb, size=1, stride=1) for lb in labels]
    array_msg.data = float_array(np.array([1.5, 2.0]))
    assert Float64MultiArrayEncoder(labels).encode(np.array([1.5, 2.0])) == ros_to_cdr(
        array_msg, "std_msgs/msg/Float64MultiArray")
    text = '{"event": "run_finished"}'
    assert deserialize_message(encode_string(text), String).data == text
    assert string_from_cdr(encode_string(text)) == text


def test_bags_say_ros_distro_jazzy_and_keep_a_config_set_after_opening(tmp_path):
    """A hand run's recorder learns the configuration after opening; metadata.yaml and the MCAP's
    own metadata record both name the distro the run used."""
    from panda_bench_sim.contract.bag_format import parse_metadata_json

    bag = RunBag(tmp_path / "b", "mrac", {})
    bag.set_config({"controller": {"name": "mrac"}, "nodes": {"/sim_node": {"plant": "gaz2019"}}})
    bag.close()
    meta = yaml.safe_load((tmp_path / "b" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["ros_distro"] == "jazzy"
    assert parse_metadata_json(meta["custom_data"]["panda_bench"])["nodes"] == {"/sim_node": {"plant": "gaz2019"}}
    mcap = (tmp_path / "b" / "b.mcap").read_bytes()
    assert b"ros_distro: jazzy" in mcap and b"ros_distro: rosbags" not in mcap


def _topic(bag, topic: str) -> list[tuple[int, bytes]]:
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [(t, bytes(raw)) for _, t, raw in reader.messages(connections=conns)]


def _states(*stamps_and_offsets):
    enc = JointStateEncoder(JOINT_NAMES)
    return [enc.encode(stamp, np.full(7, offset), np.zeros(7), np.zeros(7)) for stamp, offset in stamps_and_offsets]


def test_once_per_stamp_keeps_the_last_of_the_first_stamp_then_drops_identical_repeats(tmp_path):
    bag = RunBag(tmp_path / "run", "aic", {})
    stream = OncePerStamp(bag, "joint_states")
    a, b, c, d, e = _states((0, 0.1), (0, 0.2), (1_000_000, 0.3), (1_000_000, 0.4), (2_000_000, 0.5))
    for data in (a, a, b, b):  # the paused sim's repeats; its start pose changed meanwhile
        stream(data)
    assert bag.counts["joint_states"] == 0 and stream.count == 1  # held until the stamp is settled
    for data in (c, c, d, e):  # a re-sent c is a repeat; d (another message of the same stamp) is not
        stream(data)
    assert stream.count == 4
    stream.flush()
    bag.close()
    assert _topic(tmp_path / "run", "/joint_states") == [(0, b), (1_000_000, c), (1_000_000, d), (2_000_000, e)]


def test_recorder_node_records_each_stamp_once(graph, tmp_path):
    """A paused sim's repeats and a controller's re-sent answers reach the recorder; the bag has each tick once."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, String

    from panda_bench_sim.contract import events as ev
    from panda_bench_sim.contract.qos import LATCHED_ALL_QOS, STREAM_QOS

    config = tmp_path / "config.json"
    config.write_text(json.dumps({"scenario": {"ground_truth_topic": True}}))  # a noisy scenario's run
    bag = tmp_path / "bag"
    proc = graph.spawn("panda_bench_tasks.recorder", "-p", f"output:={bag}", "-p", "controller:=aic",
                       "-p", f"config_file:={config}", "-p", "wait_for_task:=false")
    node = graph.node
    pubs = {topic: node.create_publisher(JointState, topic, STREAM_QOS)
            for topic in ("joint_states", "ground_truth/joint_states", "effort_command")}
    pubs["aic/state"] = node.create_publisher(Float64MultiArray, "aic/state", STREAM_QOS)
    events = node.create_publisher(String, "events", LATCHED_ALL_QOS)
    graph.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in [*pubs.values(), events]), 60.0,
                     "recorder_node's subscriptions")
    paused_a, paused_b, tick1, tick2 = _states((0, 0.1), (0, 0.2), (1_000_000, 0.3), (2_000_000, 0.4))
    command = JointStateEncoder(JOINT_NAMES, ("effort",)).encode
    hold, answer, cmd1, stranger = (command(0, np.zeros(7)), command(0, np.ones(7)),
                                    command(1_000_000, np.full(7, 2.0)), command(1_000_000, np.full(7, 9.0)))
    state = Float64MultiArrayEncoder(("stamp", "x")).encode
    s_hold, s_answer, s_10 = state(np.array([0.0, 1.0])), state(np.array([0.0, 2.0])), state(np.array([0.01, 3.0]))
    sent = {"joint_states": [paused_a, paused_a, paused_b, paused_b, paused_b, tick1, tick1, tick2],
            "ground_truth/joint_states": [paused_a, paused_b, paused_b, tick1, tick2],
            "effort_command": [hold, hold, answer, answer, answer, cmd1, cmd1, stranger],
            "aic/state": [s_hold, s_answer, s_answer, s_10]}
    for topic, messages in sent.items():
        for data in messages:
            pubs[topic].publish(data)
    settle = time.monotonic() + 0.5
    graph.spin_until(lambda: time.monotonic() > settle, what="delivery")
    events.publish(String(data=ev.make_event("sim", ev.RUN_FINISHED, 3_000_000, status="completed", ticks=3,
                                             physics_steps=3, clock_messages=0)))
    graph.spin_until(lambda: proc.poll() is not None, 60.0, "the recorder closing its bag")
    assert proc.returncode == 0
    ticks = [(0, paused_b), (1_000_000, tick1), (2_000_000, tick2)]
    assert _topic(bag, "/joint_states") == ticks and _topic(bag, "/ground_truth/joint_states") == ticks
    assert _topic(bag, "/effort_command") == [(0, answer), (1_000_000, cmd1), (1_000_000, stranger)]
    assert _topic(bag, "/aic/state") == [(0, s_answer), (10_000_000, s_10)]


def test_tf_encoder_writes_rosbags_bytes_and_the_recorder_reads_its_stamp(tmp_path):
    """TFMessageEncoder (--live's /tf) against rosbags' serializer for frame names of every padding length; the
    bag's log time of a TFMessage is its first transform's stamp (record_tf)."""
    from panda_bench_sim.contract.cdr import TFMessageEncoder, typestore

    ts = typestore()
    M = ts.types
    frames = [("panda_link0", "panda_link1"), ("a", "bc"), ("def", "ghij"), ("k" * 5, "l" * 6)]
    rng = np.random.default_rng(4)
    translations, rotations = rng.normal(size=(4, 3)), rng.normal(size=(4, 4))
    stamp = 12_345_678_901
    ref = M["tf2_msgs/msg/TFMessage"](transforms=[M["geometry_msgs/msg/TransformStamped"](
        header=M["std_msgs/msg/Header"](stamp=M["builtin_interfaces/msg/Time"](sec=12, nanosec=345_678_901),
                                        frame_id=parent), child_frame_id=child,
        transform=M["geometry_msgs/msg/Transform"](
            translation=M["geometry_msgs/msg/Vector3"](x=t[0], y=t[1], z=t[2]),
            rotation=M["geometry_msgs/msg/Quaternion"](x=r[0], y=r[1], z=r[2], w=r[3])))
        for (parent, child), t, r in zip(frames, translations, rotations)])
    data = TFMessageEncoder(frames).encode(stamp, translations, rotations)
    assert data == bytes(ts.serialize_cdr(ref, "tf2_msgs/msg/TFMessage"))
    bag = RunBag(tmp_path / "bag", "aic", {}, tf=True)
    assert bag.write("/tf", data) == stamp
    bag.close()
