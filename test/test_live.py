"""``panda-bench run --live``: a Foxglove WebSocket client against a real run, in process and as the node graph.

The client is ``tools/live_watch.py`` (the ``websockets`` library speaking the Foxglove WebSocket protocol as
the Foxglove app does: subprotocol ``foxglove.sdk.v1``, serverInfo and advertise as JSON, subscribe, binary
message data); it subscribes to every channel and keeps what arrives until the server closes at the run's end. What it
received is then checked against the run's bag: /tf against the forward kinematics of the recorded state at
each frame's stamp, /joint_states against the recorded bytes, the push arrows against the pushed link's CoM.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from frames import SHORT_TASK, assert_chain_is_the_forward_kinematics
from rosbags.highlevel import AnyReader

from panda_bench_sim.contract.cdr import typestore
from panda_bench_sim.kinematics import Kinematics

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tools"))
from live_watch import watch  # noqa: E402  (the client of tools/live_watch.py)

TOPICS = {"/robot_description": "std_msgs/msg/String", "/tf": "tf2_msgs/msg/TFMessage",
          "/joint_states": "sensor_msgs/msg/JointState", "/effort_command": "sensor_msgs/msg/JointState",
          "/disturbance_markers": "visualization_msgs/msg/MarkerArray", "/rosout": "rcl_interfaces/msg/Log"}


def watch_run(tmp_path: Path, engine: str, name: str):
    """``panda-bench run --live --pace 1`` with one client connected from the printed URL to the server's end."""
    task = tmp_path / "live.yaml"
    task.write_text(SHORT_TASK)
    cmd = [sys.executable, "-m", "panda_bench_tasks.cli", "run", "--controller", "mrac", "--task", str(task),
           "--engine", engine, "--live", "--live-port", "0", "--pace", "1", "--quiet", "--name", name,
           "--out", str(tmp_path / "out")]
    proc = subprocess.Popen(cmd, cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    err: list[str] = []
    url = None
    for line in proc.stderr:
        err.append(line)
        if line.startswith("live: ws://"):
            url = line.split()[1]
            break
    assert url, "".join(err)
    drain = threading.Thread(target=lambda: err.extend(proc.stderr), daemon=True)
    drain.start()
    watched = watch(url, timeout=240)
    out = proc.stdout.read()
    proc.wait(timeout=60)
    drain.join(timeout=5)
    return watched, subprocess.CompletedProcess(cmd, proc.returncode, out, "".join(err))


def bag_messages(bag: Path) -> dict[str, list[tuple[int, bytes, object]]]:
    out: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, bytes(raw), reader.deserialize(raw, conn.msgtype)))
    return out


def check_live_view(watched, bag: dict, engine: str) -> None:
    ts = typestore()
    # Every topic of an exported bag, with its ROS 2 schema and CDR: the shipped layout works as for a bag.
    advertised = {ch["topic"]: ch for ch in watched.channels.values()}
    assert {t: ch["schemaName"] for t, ch in advertised.items()} == TOPICS
    assert all(ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg" for ch in advertised.values())
    assert "time" in watched.server_info["capabilities"]
    # the shipped layout's topics are all on the connection (3D: the URDF and /tf; plots; the log; the arrows)
    layout = (REPO / "config" / "foxglove" / "panda_bench.json").read_text()
    used = set(re.findall(r'"(/[a-z_]+)[".\[]', layout))
    assert {"/robot_description", "/joint_states", "/rosout", "/disturbance_markers"} <= used <= set(advertised), used
    got = {t: [(s, ts.deserialize_cdr(d, TOPICS[t])) for s, d in msgs] for t, msgs in watched.messages.items()}

    description = bag["/robot_description"][0][2].data
    assert got["/robot_description"][0][1].data == description
    kin = Kinematics.from_string(description)
    recorded = {t: (raw, m) for t, raw, m in bag["/joint_states"]}

    # /tf at 50 Hz of sim time, each frame the forward kinematics of the recorded state at its stamp (the ideal
    # plant's joint_states are the truth); at pace 1 the client sees most of the 2.1 s run.
    frames = got["/tf"]
    stamps = np.array([s for s, _ in frames])
    # (one per 20 ms slot of sim time: the first sample at or after each multiple of the period)
    assert len(frames) >= (60 if engine == "inprocess" else 20), stamps  # the graph's may skip (see below)
    assert np.all(np.diff(stamps // 20_000_000) >= 1), stamps
    for stamp, msg in frames:
        assert all(t.header.stamp.sec * 10**9 + t.header.stamp.nanosec == stamp for t in msg.transforms)
        assert_chain_is_the_forward_kinematics(kin, {t.child_frame_id: t for t in msg.transforms},
                                               np.array(recorded[stamp][1].position), stamp)

    # joint states and commands: the recorded bytes, at most 100 Hz
    for topic in ("/joint_states", "/effort_command"):
        sent = watched.messages[topic]
        slots = np.array([s for s, _ in sent]) // 10_000_000
        assert len(sent) >= (120 if engine == "inprocess" else 40) and np.all(np.diff(slots) >= 1), (topic, slots)
        recorded_bytes = {t: raw for t, raw, _ in bag[topic]}
        assert all(recorded_bytes[s] == d for s, d in sent), topic

    # the push (0.8 s to 0.9 s): an arrow at each /tf frame within it, its tip on panda_link7's CoM, then deleted
    # at its end. In the graph the sim's events and its states come on two topics, in either order, and the
    # launcher's best-effort readers skip frames when it falls behind: a frame before the start event is drawn
    # without the arrow, one after the end but before the end event with it (deleted when the event comes).
    markers = got["/disturbance_markers"]
    shown = [(s, m) for s, m in markers if m.markers[0].action == 0]
    expected = [s for s in range(800_000_000, 900_000_000, 20_000_000) if s in dict(frames)]
    if engine == "inprocess":
        assert [s for s, _ in shown] == expected, [s for s, _ in markers]
    assert shown and all(s >= 800_000_000 for s, _ in shown), [s for s, _ in markers]
    for s, m in shown:
        tip = m.markers[0].points[1]
        np.testing.assert_allclose([tip.x, tip.y, tip.z], kin.com_position(np.array(recorded[s][1].position),
                                                                           "panda_link7"), atol=1e-12)
        assert m.markers[1].text == "push 1: 30 N on panda_link7"
    assert markers[-1][0] == 900_000_000 and markers[-1][1].markers[0].action == 2  # DELETE at the push's end
    lines = [m.msg for _, m in got["/rosout"]]
    assert any(line.startswith("run_finished") for line in lines), lines
    assert watched.times == sorted(watched.times) and watched.times[-1] >= 2_000_000_000


@pytest.mark.parametrize("engine", ["inprocess", "graph"])
def test_a_live_run_shows_the_recorded_run_in_a_foxglove_client(tmp_path, engine):
    watched, result = watch_run(tmp_path, engine, f"live-{engine}")
    assert result.returncode == 0, result.stdout + result.stderr
    rtf = float(re.search(r"([0-9.]+)x real time", result.stdout).group(1))
    assert rtf <= 1.05, result.stdout  # --pace 1: never faster than real time
    bag = bag_messages(tmp_path / "out" / f"live-{engine}")
    check_live_view(watched, bag, engine)
    # and the bag is the run's bag: the same messages as an unwatched in-process run
    plain = subprocess.run([sys.executable, "-m", "panda_bench_tasks.cli", "run", "--controller", "mrac", "--task",
                            str(tmp_path / "live.yaml"), "--engine", "inprocess", "--quiet", "--name", "plain",
                            "--out", str(tmp_path / "out")], cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
                           capture_output=True, text=True, timeout=300)
    assert plain.returncode == 0, plain.stdout + plain.stderr
    reference = bag_messages(tmp_path / "out" / "plain")
    for topic in ("/joint_states", "/effort_command", "/clock", "/disturbance", "/mrac/state"):
        assert [m[:2] for m in bag[topic]] == [m[:2] for m in reference[topic]], topic


def test_live_options_are_checked_with_one_line(tmp_path):
    cases = {("--live-port", "8765"): "--live-port: 8765: only with --live",
             ("--live", "--live-port", "70000"): "--live-port: 70000: expected a TCP port 0..65535",
             ("--pace", "-1"): "--pace: -1.0: must be a finite number >= 0",
             ("--pace", "1", "--mode", "free_run"): "--pace: 1.0: free_run already runs at the wall clock's rate"}
    for args, line in cases.items():
        r = subprocess.run([sys.executable, "-m", "panda_bench_tasks.cli", "run", "--controller", "aic", "--task",
                            "pick_and_place", "--out", str(tmp_path), *args], cwd=REPO, capture_output=True, text=True,
                           env=dict(os.environ, PYTHONPATH=str(REPO)), timeout=120)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and line in lines[0], (args, r.stderr)


def test_one_sample_at_a_time_sends_what_a_block_sends():
    """The graph's messages come one by one (_Due.due), an in-process run's in blocks (_Due.indices): for the
    same stamps, with samples missing, both send the same ones."""
    from panda_bench_tasks.live import _Due

    stamps = np.sort(np.random.default_rng(3).choice(np.arange(0, 3_000) * 1_000_000, 1_700, replace=False))
    single = _Due(50.0)
    one_by_one = [k for k, s in enumerate(stamps.tolist()) if single.due(s)]
    block = _Due(50.0)
    in_blocks = [k + lo for lo in range(0, stamps.size, 10) for k in block.indices(stamps[lo:lo + 10])]
    assert one_by_one == in_blocks and len(one_by_one) > 100
