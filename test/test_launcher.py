"""End to end through `panda-bench run`: the real node graph, the bag, determinism, the in-process engine."""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

from panda_bench_controllers.registry import CONTROLLERS
from panda_bench_sim.contract.bag_format import parse_metadata_json
from panda_bench_sim.contract.panda import JOINT_NAMES

REPO = Path(__file__).resolve().parent.parent
# A short task: hold, a 0.5 s move with a push in the middle of it, a short hold.
SHORT_TASK = """
description: short test task
profile: quintic
poses:
  initial: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
  place: [0.2, -0.5, 0.0, -2.2, 0.0, 1.7, 0.7853981633974483]
sequence: [initial, place]
move_time: 0.5
dwell: 0.2
disturbances:
  - {link: panda_link7, start: 0.4, duration: 0.05, force: [0.0, 30.0, 0.0]}
"""
TICKS = 900  # 0.2 s dwell + 0.5 s move + 0.2 s dwell at 1 kHz
TOPICS = {"/clock", "/joint_states", "/effort_command", "/reference_trajectory", "/disturbance", "/events",
          "/robot_description"}


def panda_bench(*args, timeout=300):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "panda_bench_tasks.cli", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def payloads(bag: Path, topic: str) -> list[tuple[int, bytes]]:
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return sorted((t, bytes(raw)) for _, t, raw in reader.messages(connections=conns))


def digest(bag: Path, topic: str = "/joint_states") -> str:
    return hashlib.sha256(b"".join(raw for _, raw in payloads(bag, topic))).hexdigest()


@pytest.fixture(scope="module")
def short_task(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("task") / "short.yaml"
    path.write_text(SHORT_TASK)
    return path


@pytest.fixture(scope="module")
def graph_bags(tmp_path_factory, short_task) -> dict[str, Path]:
    """One graph run per controller on the short task (the expensive part, shared by the tests)."""
    out = tmp_path_factory.mktemp("graph")
    bags = {}
    for controller in CONTROLLERS:
        result = panda_bench("run", "--controller", controller, "--task", str(short_task), "--out", str(out),
                             "--quiet")
        assert result.returncode == 0, result.stdout + result.stderr
        bags[controller] = out / f"{controller}-short"
    return bags


def test_run_writes_a_complete_bag(graph_bags):
    bag = graph_bags["aic"]
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert TOPICS | {"/aic/state"} <= set(counts)
        assert counts["/joint_states"] == TICKS
        assert counts["/effort_command"] == TICKS
        assert counts["/clock"] == TICKS // 10 + 1  # 100 Hz /clock, the launcher's default
        assert counts["/disturbance"] == 2
        assert counts["/robot_description"] == 1
        (desc_conn,) = [c for c in reader.connections if c.topic == "/robot_description"]
        (_, log_time, raw), = reader.messages(connections=[desc_conn])
        urdf = reader.deserialize(raw, desc_conn.msgtype).data
        assert log_time == 0 and urdf.startswith("<?xml") and 'name="panda_joint7"' in urdf
        assert counts["/aic/state"] == TICKS // 10
        (state_conn,) = [c for c in reader.connections if c.topic == "/joint_states"]
        first = next(reader.messages(connections=[state_conn]))
        msg = reader.deserialize(first[2], state_conn.msgtype)
        assert list(msg.name) == list(JOINT_NAMES)
    metadata = (bag / "metadata.yaml").read_text()
    assert "storage_identifier: mcap" in metadata
    config = parse_metadata_json(_custom_data(bag)["panda_bench"])
    assert config["controller"]["name"] == "aic"
    assert config["plant"]["name"] == "gaz2019"
    assert config["task"]["name"] == "short" and "short test task" in config["task"]["text"]
    assert config["version"] and "seed" in config
    status = parse_metadata_json(_custom_data(bag)["panda_bench_status"])
    assert status["status"] == "completed" and status["ticks"] == TICKS


def _custom_data(bag: Path) -> dict:
    import yaml

    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["custom_data"]


def test_bag_opens_with_the_mcap_library(graph_bags):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (mcap_file,) = graph_bags["joint_position_controller"].glob("*.mcap")
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                  for _, _, _, m in reader.iter_decoded_messages(topics=["/joint_states"])]
    assert len(stamps) == TICKS
    assert sorted(stamps) == [k * 1_000_000 for k in range(TICKS)]


def test_push_is_applied_at_its_stamp(graph_bags):
    from panda_bench_sim.contract.cdr import string_from_cdr

    events = [json.loads(string_from_cdr(raw)) for _, raw in payloads(graph_bags["aic"], "/events")]
    starts = [e for e in events if e["event"] == "disturbance_start" and e["source"] == "sim"]
    assert [e["stamp_ns"] for e in starts] == [400_000_000]


def test_same_run_twice_gives_identical_joint_states(graph_bags, short_task, tmp_path):
    result = panda_bench("run", "--controller", "aic", "--task", str(short_task), "--out", str(tmp_path), "--quiet")
    assert result.returncode == 0, result.stdout + result.stderr
    assert digest(tmp_path / "aic-short") == digest(graph_bags["aic"])
    assert digest(tmp_path / "aic-short", "/effort_command") == digest(graph_bags["aic"], "/effort_command")


@pytest.mark.parametrize("engine", ["composed", "inprocess"])
@pytest.mark.parametrize("controller", list(CONTROLLERS))
def test_every_engine_writes_the_graphs_bag(graph_bags, short_task, tmp_path, controller, engine):
    result = panda_bench("run", "--controller", controller, "--task", str(short_task), "--out", str(tmp_path),
                         "--engine", engine, "--quiet")
    assert result.returncode == 0, result.stdout + result.stderr
    bag = tmp_path / f"{controller}-short"
    for topic in ("/joint_states", "/effort_command", "/clock", "/disturbance", "/reference_trajectory",
                  "/robot_description", f"/{controller}/state"):
        assert payloads(bag, topic) == payloads(graph_bags[controller], topic), topic
    graph_config = parse_metadata_json(_custom_data(graph_bags[controller])["panda_bench"])
    engine_config = parse_metadata_json(_custom_data(bag)["panda_bench"])
    assert engine_config.pop("engine") == engine and graph_config.pop("engine") == "graph"
    assert engine_config == graph_config
    status = parse_metadata_json(_custom_data(bag)["panda_bench_status"])
    assert status["status"] == "completed" and status["clock_messages"] == TICKS // 10 + 1


def test_bad_task_fails_before_any_process_starts(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(SHORT_TASK.replace("sequence: [initial, place]", "sequence: [initial, nowhere]"))
    result = panda_bench("run", "--controller", "aic", "--task", str(bad), "--out", str(tmp_path / "out"))
    assert result.returncode == 2
    lines = [ln for ln in result.stderr.splitlines() if ln.strip() and "pybullet build time" not in ln]
    assert len(lines) == 1 and str(bad) in lines[0] and "sequence[1]" in lines[0] and "nowhere" in lines[0]
    assert not (tmp_path / "out").exists()


def test_existing_bag_is_never_overwritten(graph_bags, short_task):
    bag = graph_bags["mrac"]
    before = digest(bag)
    result = panda_bench("run", "--controller", "mrac", "--task", str(short_task), "--out", str(bag.parent))
    assert result.returncode == 2
    assert "exists" in result.stderr and str(bag) in result.stderr
    assert digest(bag) == before


def test_unknown_controller_and_plant_fail_with_exit_2(short_task, tmp_path):
    result = panda_bench("run", "--controller", "lqr", "--task", str(short_task), "--out", str(tmp_path))
    assert result.returncode == 2 and "lqr" in result.stderr and "known" in result.stderr
    result = panda_bench("run", "--controller", "aic", "--task", str(short_task), "--plant", "mars",
                         "--out", str(tmp_path))
    assert result.returncode == 2 and "mars" in result.stderr


def test_replay_republishes_the_bag_in_order(graph, graph_bags):
    import threading

    from sensor_msgs.msg import JointState

    from panda_bench_analysis.replay import replay
    from panda_bench_sim.contract.qos import STREAM_QOS

    bag = graph_bags["joint_velocity_controller"]
    received = []
    graph.node.create_subscription(JointState, "/joint_states", lambda m: received.append(m), STREAM_QOS, raw=True)
    matched = threading.Event()

    def play():
        replay(bag, rate=4.0, domain_id=graph.domain, topics={"/joint_states"},
               ready=lambda node: _wait_matched(node, matched))

    thread = threading.Thread(target=play)
    thread.start()
    graph.spin_until(lambda: len(received) >= TICKS or not thread.is_alive() and len(received) >= TICKS,
                     timeout=60, what="replayed joint_states")
    thread.join(timeout=30)
    assert [bytes(r) for r in received] == [raw for _, raw in payloads(bag, "/joint_states")]


def _wait_matched(node, matched):
    import time

    deadline = time.monotonic() + 20
    while node.count_subscribers("/joint_states") < 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)  # let the writer match the probe's reader before the first message
