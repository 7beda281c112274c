"""`panda-bench export`: the Foxglove/RViz copy of a run bag (/tf, /robot_description, push markers, /rosout).

The run is a real in-process run of the short task with one push; /tf is checked against PyBullet's own
forward kinematics of the recorded joint_states (an implementation independent of panda_bench_sim.kinematics).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pybullet
import pytest
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation
from test_launcher import SHORT_TASK, TICKS, payloads

from panda_bench_analysis.export import export_run, sample_indices
from panda_bench_analysis.export import main as export_main
from panda_bench_sim.core import PandaPlant, load_preset
from panda_bench_sim.kinematics import Kinematics
from panda_bench_tasks.cli import main as launcher_main

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def run_bag(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("export_run")
    task = root / "short.yaml"
    task.write_text(SHORT_TASK)
    assert launcher_main(["run", "--controller", "joint_position_controller", "--task", str(task), "--out",
                          str(root / "runs"), "--engine", "inprocess", "--quiet"]) == 0
    return root / "runs" / "joint_position_controller-short"


@pytest.fixture(scope="module")
def exported(run_bag, tmp_path_factory) -> Path:
    return export_run(run_bag, tmp_path_factory.mktemp("exported"), rate=100.0)


def _messages(bag: Path, topic: str):
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(connections=conns)]


def _world_frames(tf_msg) -> dict[str, np.ndarray]:
    """Compose the parent → child transforms of one TFMessage into 4×4 world (root) transforms."""
    local = {}
    for tr in tf_msg.transforms:
        T = np.eye(4)
        r, p = tr.transform.rotation, tr.transform.translation
        T[:3, :3] = Rotation.from_quat([r.x, r.y, r.z, r.w]).as_matrix()
        T[:3, 3] = [p.x, p.y, p.z]
        local[tr.child_frame_id] = (tr.header.frame_id, T)
    world = {}

    def frame(link):
        if link not in local:
            return np.eye(4)  # the root
        if link not in world:
            parent, T = local[link]
            world[link] = frame(parent) @ T
        return world[link]

    for link in local:
        frame(link)
    return world


def test_tf_equals_pybullet_forward_kinematics_of_the_joint_states(run_bag, exported):
    states = {t: np.array(m.position) for t, m in _messages(run_bag, "/joint_states")}
    tfs = _messages(exported, "/tf")
    stamps = [t for t, _ in tfs]
    # 100 Hz over a 0.9 s run at 1 kHz: every 10th tick, the last one too; stamps are joint_states stamps.
    assert stamps == [k * 10_000_000 for k in range(90)] + [(TICKS - 1) * 1_000_000]
    for t, msg in tfs:
        assert all(tr.header.stamp.sec * 10**9 + tr.header.stamp.nanosec == t for tr in msg.transforms)
    with PandaPlant(load_preset("gaz2019")) as plant:
        links = [name for name, idx in plant._bullet.link_index.items() if idx >= 0]
        assert {tr.child_frame_id for tr in tfs[0][1].transforms} == set(links)  # every link but the root
        moved = 0.0
        for t, msg in tfs[::9]:
            q = states[t]
            plant.reset(q)
            world = _world_frames(msg)
            for link in links:
                pos, quat = pybullet.getLinkState(plant._body, plant._bullet.link_index[link],
                                                  computeForwardKinematics=1, physicsClientId=plant._client)[4:6]
                np.testing.assert_allclose(world[link][:3, 3], pos, atol=1e-6, err_msg=f"{link} at {t}")
                np.testing.assert_allclose(world[link][:3, :3], Rotation.from_quat(quat).as_matrix(), atol=1e-6)
            moved = max(moved, float(np.abs(q - states[0]).max()))
        assert moved > 0.1  # the comparison covered a moving arm, not one pose


def test_export_keeps_every_run_message_and_adds_the_description(run_bag, exported):
    with AnyReader([run_bag]) as reader:
        topics = {c.topic for c in reader.connections}
    for topic in topics:
        assert payloads(exported, topic) == payloads(run_bag, topic), topic
    (_, desc), = _messages(exported, "/robot_description")
    assert desc.data == load_preset("gaz2019").urdf_path.read_text()
    meta = (exported / "metadata.yaml").read_text()
    assert "panda_bench_export" in meta and "panda_bench_status" in meta
    logs = _messages(exported, "/rosout")
    assert any(m.name == "sim" and m.msg.startswith("run_finished") for _, m in logs)
    assert [t for t, _ in logs] == sorted(t for t, _ in logs)


def test_push_is_an_arrow_on_the_link_com_along_the_force(run_bag, exported):
    markers = _messages(exported, "/disturbance_markers")
    adds = [(t, m) for t, m in markers if m.markers[0].action == m.markers[0].ADD]
    deletes = [(t, m) for t, m in markers if m.markers[0].action == m.markers[0].DELETE]
    # The short task pushes panda_link7 with 30 N along +y from 0.40 s for 0.05 s: 5 samples at 100 Hz.
    assert [t for t, _ in adds] == [400_000_000 + k * 10_000_000 for k in range(5)]
    assert [t for t, _ in deletes] == [450_000_000]
    states = {t: np.array(m.position) for t, m in _messages(run_bag, "/joint_states")}
    kin = Kinematics.from_urdf(load_preset("gaz2019").urdf_path)
    for t, msg in adds:
        arrow, label = msg.markers
        assert arrow.type == arrow.ARROW and arrow.header.frame_id == "panda_link0"
        tail, tip = (np.array([p.x, p.y, p.z]) for p in arrow.points)
        np.testing.assert_allclose(tip, kin.com_position(states[t], "panda_link7"), atol=1e-9)
        direction = (tip - tail) / np.linalg.norm(tip - tail)
        np.testing.assert_allclose(direction, [0.0, 1.0, 0.0], atol=1e-12)
        assert label.text == "push 1: 30 N on panda_link7"


def test_exported_bag_opens_with_the_mcap_library(exported, run_bag):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (mcap_file,) = exported.glob("*.mcap")
    counts = {}
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(topics=["/tf", "/disturbance_markers", "/rosout",
                                                                     "/robot_description", "/joint_states"]):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/tf":
                assert len(msg.transforms) == 8
    # /rosout holds the run's /events as log lines: one per event of the source bag.
    events = len(_messages(run_bag, "/events"))
    assert events > 5
    assert counts == {"/tf": 91, "/disturbance_markers": 6, "/rosout": events, "/robot_description": 1,
                      "/joint_states": TICKS}


def test_old_bag_without_robot_description_gets_the_plant_urdf(run_bag, tmp_path):
    """A bag recorded before sim_node published robot_description: the export adds the run's plant URDF."""
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    old = tmp_path / "old"
    with Reader(run_bag) as reader, Writer(old, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for key, value in reader.storage.metadata.custom.items():
            writer.set_custom_data(key, value)
        conns = {c.id: writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest)
                 for c in reader.connections if c.topic != "/robot_description"}
        for c, t, raw in reader.messages(connections=[c for c in reader.connections if c.id in conns]):
            writer.write(conns[c.id], t, raw)
    out = export_run(old, tmp_path / "out", rate=50.0)
    (_, desc), = _messages(out, "/robot_description")
    assert desc.data == load_preset("gaz2019").urdf_path.read_text()
    assert len(_messages(out, "/tf")) == 46  # 50 Hz over 0.9 s, plus the last sample
    assert json.loads(__import__("yaml").safe_load((out / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]["custom_data"]["panda_bench_export"])["rate_hz"] == 50.0


def test_sample_indices_cover_the_run_at_the_rate():
    stamps = np.arange(0, 1000, dtype=np.int64) * 1_000_000
    assert sample_indices(stamps, 100.0).tolist() == list(range(0, 1000, 10)) + [999]
    assert sample_indices(stamps, 2000.0).tolist() == list(range(1000))  # faster than the data: every sample
    assert sample_indices(stamps[:1], 100.0).tolist() == [0]


def test_bad_input_exits_2_with_one_line(run_bag, exported, tmp_path, capsys):
    assert export_main([str(run_bag), "--out", str(exported.parent)]) == 2
    assert capsys.readouterr().err.strip().endswith("exists; an export never overwrites a bag (choose another --out)")
    assert export_main([str(tmp_path), "--out", str(tmp_path / "x")]) == 2
    assert "not a rosbag2 run directory (no metadata.yaml)" in capsys.readouterr().err
    assert export_main([str(run_bag), "--out", str(tmp_path / "y"), "--rate", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--rate must be a positive number of Hz, got 0.0" in err
    assert launcher_main(["export", str(run_bag), "--out", str(tmp_path / "z"), "--rate", "20"]) == 0
    assert "open " in capsys.readouterr().out and (tmp_path / "z" / run_bag.name / "metadata.yaml").is_file()


def test_foxglove_layout_shows_the_exported_topics():
    layout = json.loads((REPO / "config" / "foxglove" / "panda_bench.json").read_text())
    panels = layout["configById"]
    three_d = next(v for k, v in panels.items() if k.startswith("3D!"))
    urdf = next(layer for layer in three_d["layers"].values() if layer["layerId"] == "foxglove.Urdf")
    assert urdf["sourceType"] == "topic" and urdf["topic"] == "/robot_description"
    assert three_d["followTf"] == "panda_link0" and three_d["topics"]["/disturbance_markers"]["visible"]
    plots = [v for k, v in panels.items() if k.startswith("Plot!")]
    paths = {p["value"] for plot in plots for p in plot["paths"]}
    assert {f"/joint_states.position[{j}]" for j in range(7)} <= paths
    assert {f"/joint_states.effort[{j}]" for j in range(7)} <= paths
    assert any(k.startswith("RosOut!") and v["searchTerms"] == [] for k, v in panels.items())

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)
