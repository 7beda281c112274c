"""RunBag: log times from payloads, the fast MCAP path, the CDR encoders (against rclpy's messages)."""
import json

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from panda_bench_sim.panda import JOINT_NAMES
from panda_bench_tasks.bag import (BagExistsError, Float64MultiArrayEncoder, JointStateEncoder, RunBag, encode_clock,
                                   encode_string, ros_to_cdr, string_from_cdr)


def _messages(n):
    enc = JointStateEncoder(JOINT_NAMES)
    rng = np.random.default_rng(1)
    for k in range(n):
        yield "joint_states", enc.encode(k * 1_000_000, *rng.normal(size=(3, 7)))
        yield "clock", encode_clock(k * 1_000_000)
    yield "events", encode_string(json.dumps({"event": "x", "stamp_ns": 5}))


def test_fast_path_writes_the_same_file_as_rosbags(tmp_path):
    n = 3000  # several 1 MiB chunks
    # Same bag name in two folders: the name is written into the file's metadata record.
    fast = RunBag(tmp_path / "fast" / "run", "aic", {"a": 1})
    slow = RunBag(tmp_path / "slow" / "run", "aic", {"a": 1})
    slow._storage = None  # rosbags' own Writer.write
    del slow._writer.storage.close_chunk  # and rosbags' own close_chunk (RunBag packs the message index)
    for bag in (fast, slow):
        for topic, data in _messages(n):
            bag.write(topic, data)
        bag.close()
    read = {}
    for name in ("fast", "slow"):
        with AnyReader([tmp_path / name / "run"]) as reader:
            read[name] = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
    assert read["fast"] == read["slow"] and len(read["fast"]) == 2 * n + 1
    # Chunks, indexes and statistics byte for byte; the trailing rosbag2 metadata record differs only
    # by the folder it names.
    fast_bytes = (tmp_path / "fast/run/run.mcap").read_bytes()
    slow_bytes = (tmp_path / "slow/run/run.mcap").read_bytes()
    end = fast_bytes.index(b"serialized_metadata")
    assert end > 1_000_000 and fast_bytes[:end] == slow_bytes[:end]
    assert fast.counts["joint_states"] == n


def test_block_writes_are_the_records_of_single_writes(tmp_path):
    """write_block (the in-process engine's bulk path) writes the very records write() would, chunked alike."""
    from panda_bench_sim.cdr import encode_clock_block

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
        block.write_block("joint_states", stamps[lo:hi], js.encode_block(stamps[lo:hi], q[lo:hi], qd[lo:hi], tau[lo:hi]))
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
    assert bag.write("mrac/state", Float64MultiArrayEncoder(("stamp", "x")).encode(np.array([2.75, 1.0]))) == 2_750_000_000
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

    from panda_bench_sim.ros_io import float_array, joint_state_msg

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
    from panda_bench_tasks.bag import parse_metadata_json

    bag = RunBag(tmp_path / "b", "mrac", {})
    bag.set_config({"controller": {"name": "mrac"}, "nodes": {"/sim_node": {"plant": "gaz2019"}}})
    bag.close()
    meta = yaml.safe_load((tmp_path / "b" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["ros_distro"] == "jazzy"
    assert parse_metadata_json(meta["custom_data"]["panda_bench"])["nodes"] == {"/sim_node": {"plant": "gaz2019"}}
    mcap = (tmp_path / "b" / "b.mcap").read_bytes()
    assert b"ros_distro: jazzy" in mcap and b"ros_distro: rosbags" not in mcap
