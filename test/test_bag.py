"""Bag → arrays (panda_bench_analysis.bag) on bags written here in the recorder's format, good and bad.

``write_run_bag`` and ``synthetic_run`` are also used by test_report.py.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from panda_bench_analysis.analysis import load_parameters
from panda_bench_analysis.bag import BagError, find_bags, load_bag, load_results
from panda_bench_analysis.metrics import MetricParameters
from panda_bench_sim.contract import events as ev
from panda_bench_sim.contract.config import ConfigError
from panda_bench_sim.contract.panda import JOINT_NAMES, READY_POSE
from panda_bench_sim.contract.trajectory import quintic_schedule

NS = 1_000_000_000
MS = 1_000_000
STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types
JS = "sensor_msgs/msg/JointState"


# ---------------------------------------------------------------------------------- bag writing
def _time(ns: int):
    sec, nsec = divmod(int(ns), NS)
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)


def _header(ns: int, frame: str = ""):
    return T["std_msgs/msg/Header"](stamp=_time(ns), frame_id=frame)


def trajectory_msg(traj):
    Dur = T["builtin_interfaces/msg/Duration"]
    Pt = T["trajectory_msgs/msg/JointTrajectoryPoint"]
    empty = np.empty(0)
    points = []
    for k, t in enumerate(traj.times):
        sec, nsec = divmod(int(round(t * NS)), NS)
        points.append(Pt(positions=np.array(traj.positions[k]),
                         velocities=empty if traj.velocities is None else np.array(traj.velocities[k]),
                         accelerations=empty if traj.accelerations is None else np.array(traj.accelerations[k]),
                         effort=empty, time_from_start=Dur(sec=sec, nanosec=nsec)))
    return T["trajectory_msgs/msg/JointTrajectory"](header=_header(0), joint_names=list(traj.joint_names),
                                                    points=points)


def joint_state(ns, names, q=None, qd=None, tau=None, frame=""):
    def arr(x):
        return np.empty(0) if x is None else np.array(x, dtype=float)  # a contiguous copy for the serializer

    return T[JS](header=_header(ns, frame), name=list(names), position=arr(q), velocity=arr(qd), effort=arr(tau))


def write_run_bag(path, stamps_ns, q, qd, tau, trajectory, *, command=None, events=(), wrenches=(), config=None,
                  status=None, state=None, clock=True, joint_names=JOINT_NAMES, skip_topics=(), close=True,
                  frames=None):
    """Write one run directory as the recorder does (rosbags Writer, version 9, MCAP, log time = stamp).

    ``events``: (stamp_ns, source, event, fields); ``wrenches``: (stamp_ns, link, force) on /disturbance;
    ``state``: (topic, labels, rows) with labels[0] == "stamp" (s); ``frames``: per-tick frame_id of
    /joint_states; ``close=False`` aborts the writer like a crashed recorder: only flushed chunks reach the
    file, no summary, no footer, no metadata.yaml.
    """
    path = Path(path)
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()

    def conn(topic, msgtype):
        return None if topic in skip_topics else w.add_connection(topic, msgtype, typestore=STORE)

    c_clock = conn("/clock", "rosgraph_msgs/msg/Clock") if clock else None
    c_js = conn("/joint_states", JS)
    c_cmd = conn("/effort_command", JS)
    c_ref = conn("/reference_trajectory", "trajectory_msgs/msg/JointTrajectory")
    c_dist = conn("/disturbance", "geometry_msgs/msg/WrenchStamped")
    c_ev = conn("/events", "std_msgs/msg/String")
    c_state = conn(state[0], "std_msgs/msg/Float64MultiArray") if state is not None else None
    if config is not None:
        w.set_custom_data("panda_bench", json.dumps(config))
    if status is not None:
        w.set_custom_data("panda_bench_status", json.dumps(status))
    out = []

    def put(c, ns, msg, msgtype):
        if c is not None:
            out.append((int(ns), len(out), c, bytes(STORE.serialize_cdr(msg, msgtype))))

    put(c_ref, 0, trajectory_msg(trajectory), "trajectory_msgs/msg/JointTrajectory")
    for ns, source, event, fields in events:
        put(c_ev, ns, T["std_msgs/msg/String"](data=ev.make_event(source, event, ns, **fields)), "std_msgs/msg/String")
    V = T["geometry_msgs/msg/Vector3"]
    for ns, link, force in wrenches:
        wrench = T["geometry_msgs/msg/Wrench"](force=V(x=float(force[0]), y=float(force[1]), z=float(force[2])),
                                               torque=V(x=0.0, y=0.0, z=0.0))
        put(c_dist, ns, T["geometry_msgs/msg/WrenchStamped"](header=_header(ns, link), wrench=wrench),
            "geometry_msgs/msg/WrenchStamped")
    for k, ns in enumerate(stamps_ns):
        if c_clock is not None:
            put(c_clock, ns, T["rosgraph_msgs/msg/Clock"](clock=_time(ns)), "rosgraph_msgs/msg/Clock")
        put(c_js, ns, joint_state(ns, joint_names, q[k], qd[k], tau[k], frames[k] if frames else ""), JS)
        if command is not None:
            put(c_cmd, ns, joint_state(ns, joint_names, tau=command[k]), JS)
    if state is not None:
        topic, labels, rows = state
        Dim = T["std_msgs/msg/MultiArrayDimension"]
        layout = T["std_msgs/msg/MultiArrayLayout"](dim=[Dim(label=x, size=1, stride=1) for x in labels],
                                                    data_offset=0)
        for row in rows:
            put(c_state, int(round(row[0] * NS)), T["std_msgs/msg/Float64MultiArray"](layout=layout,
                                                                                      data=np.asarray(row, float)),
                "std_msgs/msg/Float64MultiArray")
    out.sort(key=lambda x: (x[0], x[1]))
    for ns, _, c, data in out:
        w.write(c, ns, data)
    if close:
        w.close()
    else:
        w.abort()
    return path


# ---------------------------------------------------------------------------------- a synthetic run
GOAL = READY_POSE + np.array([0.4, -0.2, 0.3, 0.25, -0.3, 0.2, 0.5])
LAG = 0.02  # s, first-order lag of the synthetic "controller"


def config_for(controller="joint_position_controller", task="synthetic", **extra):
    cfg = {"version": "0.1.0", "engine": "inprocess", "robot": "panda", "seed": 0,
           "plant": {"name": "gaz2019", "urdf": "panda.urdf"},
           "controller": {"name": controller, "params": {"p": [600.0] * 7}},
           "task": {"name": task, "source": "test", "text": "", "summary": {}},
           "control_period_ns": MS, "physics_step_ns": MS, "initial_pose": READY_POSE.tolist(),
           "stop_time": 0.8, "mode": "lockstep"}
    cfg.update(extra)
    return cfg


def synthetic_run(n=800, push=True, move=(0.1, 0.3)):
    """Arrays of a deterministic run: quintic move READY_POSE → GOAL, q follows with a first-order lag,
    a 50 ms push on panda_link4 that bends joint 4 by a half sine of 0.05 rad lasting 0.2 s."""
    traj = quintic_schedule([move[0]], [GOAL], move[1], q_start=READY_POSE)
    stamps = np.arange(n, dtype=np.int64) * MS
    t = stamps / NS
    q_ref = traj.sample_many(t)[0]
    q = np.empty_like(q_ref)
    q[0] = q_ref[0]
    a = np.exp(-1e-3 / LAG)
    for k in range(1, n):  # discrete first-order lag behind the reference
        q[k] = a * q[k - 1] + (1 - a) * q_ref[k - 1]
    t_on, t_off = 0.5, 0.55
    if push:
        bump = np.where((t >= t_on) & (t <= t_on + 0.2), 0.05 * np.sin(np.pi * (t - t_on) / 0.2), 0.0)
        q[:, 3] -= bump
    qd = np.gradient(q, t, axis=0)
    tau = 10.0 * np.sin(2 * np.pi * 3.0 * t)[:, None] * np.arange(1, 8) + 0.1 * (np.arange(n) % 2)[:, None]
    command = tau + 1.0
    events = [(0, "sim", ev.RUN_STARTED, {"mode": "lockstep"}),
              (0, "task", ev.SEGMENT_START, {"pose": "initial", "kind": "hold", "index": 0}),
              (int(move[0] * NS), "task", ev.SEGMENT_START, {"pose": "goal", "kind": "move", "index": 1})]
    wrenches = []
    if push:
        events += [(int(t_on * NS), "sim", ev.DISTURBANCE_START, {"link": "panda_link4", "force": [0.0, -40.0, 0.0]}),
                   (int(t_off * NS), "sim", ev.DISTURBANCE_END, {"link": "panda_link4", "force": [0.0, 0.0, 0.0]})]
        wrenches = [(int(t_on * NS), "panda_link4", (0.0, -40.0, 0.0)), (int(t_off * NS), "panda_link4", (0, 0, 0))]
    status = {"event": ev.RUN_FINISHED, "status": "completed", "ticks": n, "source": "sim",
              "stamp_ns": int(stamps[-1])}
    events.append((int(stamps[-1]), "sim", ev.RUN_FINISHED, {"status": "completed", "ticks": n}))
    labels = ["stamp"] + [f"p_term/{j}" for j in JOINT_NAMES]
    rows = np.column_stack([t[::10], tau[::10]])
    return dict(stamps_ns=stamps, q=q, qd=qd, tau=tau, trajectory=traj, command=command, events=events,
                wrenches=wrenches, status=status, state=("/joint_position_controller/state", labels, rows))


def write_synthetic(path, config=None, **kw):
    run = synthetic_run(**{k: kw.pop(k) for k in ("n", "push", "move") if k in kw})
    run.update(kw)
    return write_run_bag(path, config=config_for() if config is None else config, **run), run


# ---------------------------------------------------------------------------------- tests
def test_round_trip_arrays_config_events(tmp_path):
    bag, src = write_synthetic(tmp_path / "run1")
    r = load_bag(bag)
    np.testing.assert_array_equal(r.stamp_ns, src["stamps_ns"])
    np.testing.assert_array_equal(r.t, src["stamps_ns"] / NS)
    np.testing.assert_array_equal(r.q, src["q"])
    np.testing.assert_array_equal(r.qd, src["qd"])
    np.testing.assert_array_equal(r.tau, src["tau"])
    np.testing.assert_array_equal(r.command_t, src["stamps_ns"] / NS)
    np.testing.assert_array_equal(r.command, src["command"])
    # The reference comes back through the shared sampler, bit for bit.
    np.testing.assert_array_equal(r.q_ref, src["trajectory"].sample_many(r.t)[0])
    assert r.reference.interpolation == "quintic"
    assert r.config == config_for()
    assert (r.controller, r.task, r.plant, r.run_status) == ("joint_position_controller", "synthetic", "gaz2019",
                                                           "completed")
    assert r.status["ticks"] == 800
    assert len(r.disturbances) == 1
    d = r.disturbances[0]
    assert (d.link, d.force, d.t_on, d.t_off, d.source) == ("panda_link4", (0.0, -40.0, 0.0), 0.5, 0.55, "events")
    assert [e["event"] for e in r.events_named(ev.SEGMENT_START)] == [ev.SEGMENT_START] * 2
    st = r.controller_states["/joint_position_controller/state"]
    assert st.labels == tuple(f"p_term/{j}" for j in JOINT_NAMES)
    np.testing.assert_array_equal(st.t, src["state"][2][:, 0])
    np.testing.assert_array_equal(st.column("p_term/panda_joint3"), src["tau"][::10, 2])
    assert r.topic_counts["/clock"] == 800 and r.topic_counts["/joint_states"] == 800
    assert not r.truncated and r.warnings == []


@pytest.mark.parametrize("emitter", ["pure", "libyaml"])
def test_config_with_a_long_task_text_survives_the_metadata_yaml(tmp_path, monkeypatch, emitter):
    """rosbags writes metadata.yaml with ruamel.yaml. Its pure emitter (a machine without ruamel.yaml.clib, or
    a bag written before it was a dependency) folds long double-quoted lines right after an escaped
    backslash (the JSON's \\n); libyaml's does not. Either way the loader returns the exact configuration."""
    import ruamel.yaml.main

    from panda_bench_sim.contract.config import data_dir

    if emitter == "pure":
        monkeypatch.setattr(ruamel.yaml.main, "CEmitter", None)  # YAML(typ="safe") then takes the pure emitter
    else:
        assert ruamel.yaml.main.CEmitter is not None  # ruamel.yaml.clib, a dependency
    text = (data_dir("config") / "tasks" / "robustness.yaml").read_text() + 'a "quoted" back\\slash → ✓\n'
    cfg = config_for(task={"name": "robustness", "source": "config/tasks/robustness.yaml", "text": text,
                           "summary": {"duration_s": 16.0}})
    bag, _ = write_synthetic(tmp_path / "long", n=200, config=cfg)
    raw = (bag / "metadata.yaml").read_text()
    stored = __import__("yaml").safe_load(raw)["rosbag2_bagfile_information"]["custom_data"]["panda_bench"]
    if emitter == "pure":
        with pytest.raises(ValueError):  # the writer's fold really is there: plain JSON parsing fails
            json.loads(stored)
    else:
        assert json.loads(stored) == json.loads(json.dumps(cfg))
    r = load_bag(bag)
    assert r.config == cfg and r.warnings == []
    mcap = next(bag.glob("*.mcap"))
    shutil.copy(mcap, tmp_path / "loose.mcap")  # the MCAP's own metadata record has the same fold
    assert load_bag(tmp_path / "loose.mcap").config == cfg


def test_message_record_headers_read_little_endian_at_each_body():
    """The MCAP walk's record length (u64 before the body), channel (u16) and log time (u64 at +6), read for
    every message body at once: numpy's little-endian views of the same bytes, the top bit included."""
    from panda_bench_analysis.bag import _message_headers

    rng = np.random.default_rng(3)
    buf = rng.integers(0, 256, 4000, dtype=np.uint8)
    offs = np.sort(rng.choice(np.arange(8, 3980), 300, replace=False)).astype(np.int64)

    def view(rel, width, dtype):
        return np.array([buf[o + rel:o + rel + width].view(dtype)[0] for o in offs]).astype(np.int64)

    lens, chan, logt = _message_headers(buf, offs)
    assert np.array_equal(lens, view(-8, 8, "<u8")) and np.array_equal(chan, view(0, 2, "<u2"))
    assert np.array_equal(logt, view(6, 8, "<u8")) and (lens < 0).any()  # a set top bit wraps as astype does
    assert all(a.size == 0 for a in _message_headers(buf, np.zeros(0, np.int64)))


def test_joint_order_and_mixed_layouts_decode_exactly(tmp_path):
    """Columns come back in panda_joint1..7 order whatever the message order, and messages whose layout differs
    (a frame_id on some) take the per-message path without changing the numbers."""
    src = synthetic_run(n=300, push=False)
    perm = [6, 2, 0, 4, 1, 5, 3]
    names = [JOINT_NAMES[i] for i in perm]
    frames = ["" if k % 3 else "base" for k in range(300)]
    bag = write_run_bag(tmp_path / "perm", src["stamps_ns"], src["q"][:, perm], src["qd"][:, perm],
                        src["tau"][:, perm], src["trajectory"], command=src["command"][:, perm], joint_names=names,
                        frames=frames, config=config_for())
    r = load_bag(bag)
    np.testing.assert_array_equal(r.q, src["q"])
    np.testing.assert_array_equal(r.tau, src["tau"])
    np.testing.assert_array_equal(r.command, src["command"])
    np.testing.assert_array_equal(r.stamp_ns, src["stamps_ns"])


def test_extra_gripper_joints_are_dropped(tmp_path):
    src = synthetic_run(n=200, push=False)
    names = list(JOINT_NAMES) + ["panda_finger_joint1", "panda_finger_joint2"]

    def wide(a):
        return np.hstack([a, np.full((a.shape[0], 2), 0.04)])

    bag = write_run_bag(tmp_path / "gripper", src["stamps_ns"], wide(src["q"]), wide(src["qd"]), wide(src["tau"]),
                        src["trajectory"], command=wide(src["command"]), joint_names=names, config=config_for())
    r = load_bag(bag)
    np.testing.assert_array_equal(r.q, src["q"])
    np.testing.assert_array_equal(r.command, src["command"])
    assert "/joint_states: ignored joints ['panda_finger_joint1', 'panda_finger_joint2'] (not panda_joint1..7)" \
        in r.warnings


def test_disturbances_from_the_topic_when_the_sim_reported_none(tmp_path):
    src = synthetic_run(n=700)
    src["events"] = [e for e in src["events"] if e[2] not in (ev.DISTURBANCE_START, ev.DISTURBANCE_END)]
    bag = write_run_bag(tmp_path / "topic", config=config_for(), **src)
    (d,) = load_bag(bag).disturbances
    assert (d.link, d.force, d.t_on, d.t_off, d.source) == ("panda_link4", (0.0, -40.0, 0.0), 0.5, 0.55, "topic")


def test_crashed_recorder_bag_without_metadata_is_read_up_to_the_last_flushed_chunk(tmp_path):
    # ~1 MB chunks: 4000 ticks of joint_states + effort_command + clock fill more than two.
    src = synthetic_run(n=4000)
    cfg = config_for()
    src["events"].insert(0, (0, "recorder", "run_config", {"config": cfg}))
    bag = write_run_bag(tmp_path / "crashed", close=False, config=cfg, **src)
    assert not (bag / "metadata.yaml").exists()
    r = load_bag(bag)
    assert r.truncated
    n = r.t.size
    assert 1000 < n < 4000  # the unflushed last chunk is lost, the rest is exact
    np.testing.assert_array_equal(r.q, src["q"][:n])
    np.testing.assert_array_equal(r.stamp_ns, src["stamps_ns"][:n])
    assert r.config == cfg  # from the run_config event: the metadata never got written
    assert r.status is None and r.run_status == "unknown"
    text = " ".join(r.warnings)
    assert "no metadata.yaml" in text and "crashed.mcap" in text and "truncated" in text


def test_cut_mcap_with_metadata_is_refused_and_names_the_file(tmp_path):
    """A closed bag (metadata.yaml) whose MCAP was cut afterwards is not the run its metadata describes: it is
    refused with the reason (a results folder skips it), unlike a bag whose recorder died (read up to the damage)."""
    bag, src = write_synthetic(tmp_path / "cut", n=4000)
    mcap = next(bag.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(BagError) as err:
        load_bag(bag)
    assert str(err.value).startswith(f"{bag}: cut.mcap is truncated or damaged (")
    assert "although metadata.yaml says the bag was closed" in str(err.value) and "\n" not in str(err.value)


def test_corrupt_and_empty_files_give_one_clear_line(tmp_path):
    bad = tmp_path / "garbage"
    bad.mkdir()
    (bad / "garbage.mcap").write_bytes(b"this is not a bag at all" * 10)
    with pytest.raises(BagError) as exc:
        load_bag(bad)
    assert str(exc.value) == f"{bad / 'garbage.mcap'}: not an MCAP file (bad magic bytes)"
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "empty.mcap").write_bytes(b"")
    with pytest.raises(BagError, match="empty.mcap: empty file"):
        load_bag(empty)
    nothing = tmp_path / "nothing"
    nothing.mkdir()
    with pytest.raises(BagError, match="no metadata.yaml and no .mcap file"):
        load_bag(nothing)


def test_header_only_mcap_has_no_joint_states(tmp_path):
    bag, _ = write_synthetic(tmp_path / "short", n=300)
    mcap = next(bag.glob("*.mcap"))
    (bag / "metadata.yaml").unlink()
    mcap.write_bytes(mcap.read_bytes()[:40])  # magic and header only: every message lost
    with pytest.raises(BagError) as exc:
        load_bag(bag)
    assert str(exc.value).startswith(f"{bag}: missing /joint_states and /reference_trajectory")


def test_missing_reference_topic_is_named(tmp_path):
    src = synthetic_run(n=300)
    bag = write_run_bag(tmp_path / "noref", config=config_for(), skip_topics=("/reference_trajectory",), **src)
    with pytest.raises(BagError) as exc:
        load_bag(bag)
    msg = str(exc.value)
    assert msg.startswith(f"{bag}: missing /reference_trajectory;") and "/joint_states" in msg


def test_missing_optional_topics_are_warnings(tmp_path):
    src = synthetic_run(n=300)
    bag = write_run_bag(tmp_path / "bare", config=config_for(), skip_topics=("/effort_command", "/events"), **src)
    r = load_bag(bag)
    assert r.command.shape == (0, 7)
    assert "topic /effort_command missing" in r.warnings and "topic /events missing" in r.warnings
    assert r.status["status"] == "completed"  # from the metadata
    assert r.disturbances[0].source == "topic"


def test_another_robot_is_rejected(tmp_path):
    src = synthetic_run(n=200, push=False)
    names = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
             "wrist_3_joint", "extra_joint"]
    bag = write_run_bag(tmp_path / "ur", config=config_for(), joint_names=names, **src)
    with pytest.raises(BagError) as exc:
        load_bag(bag)
    assert str(exc.value).startswith(f"{bag}: not a Panda run: /joint_states: joint names")
    bag2, _ = write_synthetic(tmp_path / "ur_cfg", n=200, config=config_for(robot="ur5"))
    with pytest.raises(BagError, match=r"ur_cfg: recorded robot is 'ur5', not 'panda'"):
        load_bag(bag2)


def test_results_folder_keeps_good_bags_and_lists_bad_ones(tmp_path):
    root = tmp_path / "results"
    write_synthetic(root / "good_a")
    write_synthetic(root / "good_b", config=config_for(controller="aic"),
                    status={"event": "run_finished", "status": "failed", "reason": "simulation diverged"})
    src = synthetic_run(n=200)
    write_run_bag(root / "noref", config=config_for(), skip_topics=("/reference_trajectory",), **src)
    (root / "junk").mkdir()
    (root / "junk" / "junk.mcap").write_bytes(b"\x00" * 64)
    (root / "summary.json").write_text(json.dumps([
        {"run": "good_a", "controller": "joint_position_controller", "task": "synthetic", "status": "completed",
         "reason": "", "bag": "good_a"},
        {"run": "never", "controller": "mrac", "task": "synthetic", "status": "failed",
         "reason": "controller node exited with code 1", "bag": None},
        {"run": "gone", "controller": "aic", "task": "synthetic", "status": "completed", "reason": "",
         "bag": "gone"}]))
    assert [p.name for p in find_bags(root)] == ["good_a", "good_b", "junk", "noref"]
    res = load_results(root)
    assert sorted(r.name for r in res.runs) == ["good_a", "good_b"]
    assert {Path(s.path).name: s.reason.split(";")[0] for s in res.skipped} == {
        "junk": "not an MCAP file (bad magic bytes)", "noref": "missing /reference_trajectory",
        "gone": "listed in summary.json but no bag found there"}
    failed = {f["run"]: f for f in res.failed_runs()}
    assert set(failed) == {"good_b", "never"}
    assert failed["good_b"]["reason"] == "simulation diverged" and failed["good_b"]["analysed"]
    assert failed["never"]["reason"] == "controller node exited with code 1" and not failed["never"]["analysed"]


def test_folder_without_bags(tmp_path):
    with pytest.raises(BagError) as exc:
        load_results(tmp_path)
    assert str(exc.value) == (f"{tmp_path}: no run bags found (expected run directories with metadata.yaml and "
                              "an .mcap file, or .mcap files)")
    with pytest.raises(BagError, match="no such results directory"):
        load_results(tmp_path / "missing")


def test_a_single_bare_mcap_file_is_a_bag(tmp_path):
    bag, src = write_synthetic(tmp_path / "run", n=300)
    mcap = next(bag.glob("*.mcap"))
    loose = tmp_path / "loose.mcap"
    shutil.copy(mcap, loose)
    r = load_bag(loose)
    np.testing.assert_array_equal(r.q, src["q"])
    assert r.config == config_for()  # the MCAP's own rosbag2 metadata record
    assert r.name == "loose" and not r.truncated


# ---------------------------------------------------------------------------------- parameters
def test_shipped_parameters_cover_every_metric_parameter():
    p = load_parameters()
    assert set(p.metrics.as_dict()) == set(MetricParameters().as_dict())
    d = p.as_dict()
    assert d["abs_band_rad"] == 0.01 and d["ee_link"] == "panda_link8" and d["rise_low"] == 0.1
    assert p.source.endswith("config/analysis.yaml")


def test_parameter_overrides_and_errors(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("metrics:\n  abs_band_rad: 0.02\n  welch_nperseg: 512\nanalysis:\n  ee_link: panda_link7\n")
    p = load_parameters(f)
    assert (p.metrics.abs_band_rad, p.metrics.welch_nperseg, p.ee_link) == (0.02, 512, "panda_link7")
    assert p.metrics.rel_band == 0.02  # not overridden
    f.write_text("metrics:\n  abs_band: 0.02\n")
    with pytest.raises(ConfigError, match=r"p.yaml: metrics.abs_band: unknown key"):
        load_parameters(f)
    f.write_text("metrics:\n  rel_band: -1\n")
    with pytest.raises(ConfigError, match=r"p.yaml: metrics.rel_band: must be >= 0.0"):
        load_parameters(f)
