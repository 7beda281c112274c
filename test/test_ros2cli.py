"""The nodes as a ROS 2 user drives them, with the real ``ros2`` CLI: launch, param, topic pub, run.

The CLI comes from ``build/ros2cli-venv`` (``.ci/run`` builds it with ``../shared/ros2cli/build.sh``)
or from a ROS 2 installation (``ros2`` on PATH); this project's install prefix (the venv running
the tests, a regular install) is put on ``AMENT_PREFIX_PATH`` so ``ros2`` finds its packages and the
launch files under ``share/panda_bench_tasks/launch``. Without either CLI these tests say so and do
not run. Runs are short: a few seconds of sim time each.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from frames import SHORT_TASK, assert_chain_is_the_forward_kinematics
from rosbags.highlevel import AnyReader
from std_msgs.msg import String

from panda_bench_sim.contract import events as ev
from panda_bench_sim.contract.bag_format import parse_metadata_json
from panda_bench_sim.contract.qos import LATCHED_ALL_QOS

REPO = Path(__file__).resolve().parent.parent
CLI_VENV = REPO / "build" / "ros2cli-venv"


def _find_ros2() -> tuple[str | None, str]:
    if (CLI_VENV / "bin" / "ros2").is_file():
        return str(CLI_VENV / "bin" / "ros2"), ""
    found = shutil.which("ros2")
    if found:
        return found, ""
    return None, (f"no ros2 CLI: neither {CLI_VENV}/bin/ros2 (bash ../shared/ros2cli/build.sh {CLI_VENV}, as "
                  ".ci/run does) nor a ROS 2 installation's ros2 on PATH")


def _tf2_msgs_missing() -> str:
    """Where tf2_msgs (for /tf) is missing: the nodes' interpreter (this one) or the CLI's."""
    venvs = [sys.prefix] + ([str(CLI_VENV)] if ROS2 and ROS2.startswith(str(CLI_VENV)) else [])
    missing = [v for v in venvs if subprocess.run([str(Path(v) / "bin" / "python"), "-c", "import tf2_msgs.msg"],
                                                  capture_output=True).returncode != 0]
    return (f"no tf2_msgs in {', '.join(missing)} (bash tools/build_tf2_msgs.sh VENV, as .ci/run does)"
            if missing else "")


ROS2, WHY_NOT = _find_ros2()
WHY_NOT = WHY_NOT or _tf2_msgs_missing()
pytestmark = pytest.mark.skipif(bool(WHY_NOT), reason=WHY_NOT)

SHORT_TICKS = 2100


def _long_task(dwell: float) -> str:
    return SHORT_TASK.replace("dwell: 0.3", f"dwell: {dwell}")


@pytest.fixture
def cli(graph):
    """The graph fixture's private domain, with the CLI on PATH and this install on AMENT_PREFIX_PATH."""
    env = dict(graph.env)
    env.pop("PYTHONPATH", None)  # the CLI's own interpreter; our nodes run from the install prefix
    bin_dir = str(Path(ROS2).parent)
    env["PATH"] = bin_dir + os.pathsep + env.get("PATH", "")
    prefixes = [sys.prefix] + ([str(CLI_VENV)] if ROS2.startswith(str(CLI_VENV)) else [])
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(prefixes + [p for p in env.get("AMENT_PREFIX_PATH", "").split(
        os.pathsep) if p])
    env.setdefault("ROS_DISTRO", "jazzy")
    graph.cli_env = env
    yield graph
    ros2(graph, "daemon", "stop")  # in case a verb started one on this domain
    for proc in getattr(graph, "launches", []):
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


_NOT_DISCOVERED = ("Node not found", "Wait for service timed out")


def ros2(graph, *args, timeout: float = 60) -> subprocess.CompletedProcess:
    """One CLI call; a node verb that runs before discovery has seen the node is retried, as a user would."""
    deadline = time.monotonic() + 30
    while True:
        result = subprocess.run([ROS2, *args], env=graph.cli_env, capture_output=True, text=True, timeout=timeout)
        if not any(w in result.stderr for w in _NOT_DISCOVERED) or time.monotonic() > deadline:
            return result
        time.sleep(0.5)


def launch(graph, log: Path, *args) -> subprocess.Popen:
    out = open(log, "w")
    proc = subprocess.Popen([ROS2, "launch", "panda_bench_tasks", "bench.launch.py", *args], env=graph.cli_env,
                            stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
    out.close()
    graph.__dict__.setdefault("launches", []).append(proc)
    return proc


def listen(graph, topic: str) -> list[dict]:
    events: list[dict] = []
    graph.node.create_subscription(String, topic, lambda m: events.append(ev.parse_event(m.data)), LATCHED_ALL_QOS)
    return events


def seen(events, kind: str, source: str = "sim") -> list[dict]:
    return [e for e in events if e.get("event") == kind and e.get("source") == source]


def read_bag(path: Path) -> tuple[dict, dict]:
    """(topic → [(log time, raw bytes, message)], metadata) of a closed bag."""
    out: dict[str, list] = {}
    with AnyReader([path]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, bytes(raw), reader.deserialize(raw, conn.msgtype)))
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return out, meta


def bag_events(topics: dict, ns: str = "") -> list[dict]:
    return [ev.parse_event(m.data) for _, _, m in topics[f"{ns}/events"]]


def wait_exit(proc: subprocess.Popen, log: Path, timeout: float) -> None:
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"ros2 launch still running after {timeout} s: {log.read_text()[-3000:]}") from None


def test_launch_file_runs_to_completion_with_the_bag_of_panda_bench_run(cli, tmp_path):
    task = tmp_path / "short.yaml"
    task.write_text(SHORT_TASK)
    log = tmp_path / "launch.log"
    proc = launch(cli, log, "controller:=mrac", f"task:={task}", f"output:={tmp_path / 'launched'}")
    # and the same configuration through the launcher, meanwhile
    pb = subprocess.run([sys.executable, "-m", "panda_bench_tasks.cli", "run", "--controller", "mrac", "--task",
                         str(task), "--out", str(tmp_path / "pb"), "--quiet"], cwd=REPO, env=dict(
                             os.environ, PYTHONPATH=str(REPO)), capture_output=True, text=True, timeout=300)
    assert pb.returncode == 0, pb.stdout + pb.stderr
    wait_exit(proc, log, 240)  # no ~/start call: autostart once wired; the launch ends with the recorder
    text = log.read_text()
    assert "run completed at t = 2.100 s" in text, text[-3000:]
    launched, meta = read_bag(tmp_path / "launched")
    reference, _ = read_bag(tmp_path / "pb" / "mrac-short")
    assert len(launched["/joint_states"]) == SHORT_TICKS
    assert "/tf" not in launched and "/tf_static" not in launched  # sent (tf_rate 50), recorded only when asked
    assert [r[:2] for r in launched["/joint_states"]] == [r[:2] for r in reference["/joint_states"]]  # byte-identical
    assert [r[:2] for r in launched["/disturbance"]] == [r[:2] for r in reference["/disturbance"]]
    status = parse_metadata_json(meta["custom_data"]["panda_bench_status"])
    assert status["status"] == "completed"
    assert meta["ros_distro"] == "jazzy"
    config = parse_metadata_json(meta["custom_data"]["panda_bench"])  # gathered from the nodes' parameters
    assert config["controller"]["name"] == "mrac" and config["task"]["name"] == "short"
    assert config["plant"]["name"] == "gaz2019" and config["stop_time"] == pytest.approx(2.1)
    assert {"/sim_node", "/controller_node", "/task_node"} <= set(config["nodes"])
    assert config["nodes"]["/controller_node"]["controller"] == "mrac"
    # docs/design.md, Time semantics: the nodes run with use_sim_time
    assert config["nodes"]["/sim_node"]["use_sim_time"] is True


def test_param_set_topic_pub_and_a_stranger_command_on_a_running_launch(cli, tmp_path):
    task = tmp_path / "long.yaml"
    task.write_text(_long_task(300.0))  # longer than the CLI calls take (minutes under load); ended by Ctrl-C
    events = listen(cli, "events")
    log = tmp_path / "launch.log"
    proc = launch(cli, log, "controller:=joint_position_controller", f"task:={task}", f"output:={tmp_path / 'bag'}",
                  "record_tf:=true")
    cli.spin_until(lambda: seen(events, ev.RUN_STARTED), 120, "run_started")
    # /tf during the run, as RViz reads it: every moving link of the arm (fixed ones are on /tf_static)
    tf = ros2(cli, "topic", "echo", "--once", "/tf", "tf2_msgs/msg/TFMessage", timeout=60)
    assert tf.returncode == 0, tf.stdout + tf.stderr
    shown = yaml.safe_load(tf.stdout.split("\n---")[0])["transforms"]
    assert [t["child_frame_id"] for t in shown] == [f"panda_link{k}" for k in range(1, 8)], shown
    assert [t["header"]["frame_id"] for t in shown] == [f"panda_link{k}" for k in range(7)]
    # latched, as a tf listener reads it (an echo left to guess the QoS may start volatile: the one message is
    # then never delivered)
    static = ros2(cli, "topic", "echo", "--once", "--qos-durability", "transient_local", "--qos-reliability",
                  "reliable", "/tf_static", "tf2_msgs/msg/TFMessage", timeout=60)
    assert static.returncode == 0 and "child_frame_id: panda_link8" in static.stdout, static.stdout + static.stderr
    # /diagnostics at 1 Hz of wall clock from the sim and the controller, as the controller manager reports
    statuses: dict[str, dict] = {}
    cli.node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: statuses.update(
        {s.name: {kv.key: kv.value for kv in s.values} for s in m.status}), 10)
    cli.spin_until(lambda: len(statuses) >= 2, 30, "both nodes' diagnostics")
    sim_status, ctl_status = statuses["/sim_node: simulation"], statuses["/controller_node: controller"]
    assert sim_status["state"] == "running" and int(sim_status["tick"]) > 0 and sim_status["rejected_commands"] == "0"
    assert float(sim_status["answer_wait_p99_us"]) >= float(sim_status["answer_wait_mean_us"]) > 0
    assert ctl_status["controller"] == "joint_position_controller" and int(ctl_status["answers"]) > 0
    assert float(ctl_status["update_max_us"]) >= float(ctl_status["update_p99_us"]) >= float(
        ctl_status["update_mean_us"]) > 0
    echoed = ros2(cli, "topic", "echo", "--once", "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", timeout=60)
    assert echoed.returncode == 0 and "hardware_id: panda" in echoed.stdout, echoed.stdout + echoed.stderr

    half = "[300.0, 300.0, 300.0, 300.0, 125.0, 75.0, 25.0]"
    applied = ros2(cli, "param", "set", "/controller_node", "p", half)
    assert "Set parameter successful" in applied.stdout, applied.stdout + applied.stderr
    bad = ros2(cli, "param", "set", "/controller_node", "d", "abc")
    assert "Wrong parameter type, expected 'Type.DOUBLE_ARRAY' got 'Type.STRING'" in bad.stderr, bad.stderr
    strings = ros2(cli, "param", "set", "/controller_node", "p", "['a', 'b', 'c', 'd', 'e', 'f', 'g']")
    assert "Wrong parameter type" in strings.stderr and "STRING_ARRAY" in strings.stderr, strings.stderr
    integers = ros2(cli, "param", "set", "/controller_node", "p", "[600, 600, 600, 600, 250, 150, 50]")
    assert "Wrong parameter type" in integers.stderr and "INTEGER_ARRAY" in integers.stderr, integers.stderr
    still = ros2(cli, "param", "get", "/controller_node", "p")
    assert "Double values" in still.stdout, still.stdout + still.stderr  # the node is alive, p a double array
    described = ros2(cli, "param", "describe", "/controller_node", "p")
    assert "each in [0.0, inf]" in described.stdout, described.stdout
    short = ros2(cli, "param", "set", "/controller_node", "d", "[1.0, 2.0]")
    assert "Setting parameter failed: d: expected a list of 7 numbers, got 2" in short.stderr, short.stderr
    for node, name, value in (("/controller_node", "controller", "aic"), ("/sim_node", "physics_step", "0.002"),
                              ("/task_node", "task", "robustness")):
        fixed = ros2(cli, "param", "set", node, name, value)
        assert f"Setting parameter failed: Trying to set a read-only parameter: {name}" in fixed.stderr, fixed.stderr
    once = ("topic", "pub", "--once", "-w", "2", "--keep-alive", "2")
    push = ros2(cli, *once, "/disturbance", "geometry_msgs/msg/WrenchStamped",
                "{header: {frame_id: panda_link7}, wrench: {force: {y: 5.0}}}")  # default QoS; kept alive for
    # the reliable handshake (--once with its default 0.1 s can end before a loaded reader acknowledged)
    assert push.returncode == 0, push.stdout + push.stderr
    unknown = ros2(cli, *once, "/disturbance", "geometry_msgs/msg/WrenchStamped",
                   "{header: {frame_id: panda_link9}, wrench: {force: {y: 5.0}}}")
    assert unknown.returncode == 0, unknown.stdout + unknown.stderr
    stray = ros2(cli, *once, "/effort_command", "sensor_msgs/msg/JointState", "{effort: [1.0, 2.0]}")
    assert stray.returncode == 0, stray.stdout + stray.stderr
    expected = ["/controller_node", "/recorder_node", "/sim_node", "/task_node", "/test_probe"]
    deadline = time.monotonic() + 20  # a daemon the CLI just started may not have discovered every node yet
    while sorted(nodes := ros2(cli, "node", "list").stdout.split()) != expected and time.monotonic() < deadline:
        time.sleep(1.0)
    assert sorted(nodes) == expected, nodes
    cli.spin_until(lambda: seen(events, "parameter_changed", "controller_node") and seen(events, "command_rejected")
                   and [e for e in seen(events, ev.DISTURBANCE_START) if e["force"] == [0.0, 5.0, 0.0]], 30,
                   "the gain change, the rejected command and the user's push")
    assert not seen(events, ev.RUN_FINISHED), "the run went on: nothing ended it"
    time.sleep(1.0)
    os.killpg(proc.pid, signal.SIGINT)
    wait_exit(proc, log, 60)

    topics, meta = read_bag(tmp_path / "bag")
    events = bag_events(topics)
    changed = [e for e in events if e["event"] == "parameter_changed"]
    assert [(e["name"], e["new"]) for e in changed] == [("p", json.loads(half))]
    assert changed[0]["old"] == [600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0]
    t_change = changed[0]["stamp_ns"]
    labels = [d.label for d in topics["/joint_position_controller/state"][0][2].layout.dim]
    p2, e2 = labels.index("p_term/panda_joint2"), labels.index("error/panda_joint2")
    states = [(t, m.data) for t, _, m in topics["/joint_position_controller/state"]]
    before = [d[p2] / d[e2] for t, d in states if t < t_change and abs(d[e2]) > 1e-9]
    after = [d[p2] / d[e2] for t, d in states if t >= t_change and abs(d[e2]) > 1e-9]
    assert before and after
    np.testing.assert_allclose(before, 600.0)
    np.testing.assert_allclose(after, 300.0)  # applied at the tick of the event, and from then on
    # the task's two (scheduled before the start), the user's and the one on an unknown link
    assert len(topics["/disturbance"]) == 4
    user = [e for e in events if e["event"] == ev.DISTURBANCE_START and e["force"] == [0.0, 5.0, 0.0]]
    assert len(user) == 1 and user[0]["source"] == "sim"
    # Stamp 0 means "now": the bag logs each push at the time the sim applies it (or rejected it), and the
    # log line says the same time as the event.
    scheduled = [e for e in events if e["event"] == "disturbance_scheduled" and e["force"] == [0.0, 5.0, 0.0]]
    rejected_push = [e for e in events if e["event"] == ev.ERROR and e.get("link") == "panda_link9"]
    assert len(scheduled) == 1 and len(rejected_push) == 1
    logged = {m.header.frame_id: t for t, _, m in topics["/disturbance"] if m.header.stamp.sec == 0
              and m.header.stamp.nanosec == 0}
    assert logged["panda_link7"] == scheduled[0]["scheduled_ns"] == user[0]["stamp_ns"] > 0
    assert logged["panda_link9"] == rejected_push[0]["scheduled_ns"] > 0
    assert f"at t = {rejected_push[0]['scheduled_ns'] * 1e-9:.3f} s: unknown link 'panda_link9'" in \
        rejected_push[0]["message"]
    rejected = [e for e in events if e["event"] == "command_rejected"]
    assert len(rejected) == 1 and "2 effort values" in rejected[0]["message"]
    assert rejected[0]["stamp_ns"] > 0 and f"at t = {rejected[0]['t']:.3f} s" in rejected[0]["message"]
    # the CLI's node, by name once discovery has it (rmw says _NODE_NAME_UNKNOWN_ before), and the controller
    assert "/controller_node" in rejected[0]["publishers"] and len(rejected[0]["publishers"]) >= 2
    assert not [e for e in events if e["event"] == ev.ERROR and e.get("link") != "panda_link9"]
    stamps = [t for t, _, _ in topics["/joint_states"]]
    assert stamps == [k * 1_000_000 for k in range(len(stamps))]  # the run went on past the stray command
    assert_tf_is_the_forward_kinematics(topics, stamps)


def assert_tf_is_the_forward_kinematics(topics: dict, state_stamps: list[int]) -> None:
    """The recorded /tf: one message every 20 ticks (tf_rate 50 Hz) from tick 0, each the URDF's joint transforms
    at the recorded state of its stamp (the ideal plant's sensors are exact); chained with /tf_static, every
    link's world frame equals the forward kinematics of that state."""
    from panda_bench_sim.kinematics import Kinematics

    kin = Kinematics.from_string(topics["/robot_description"][0][2].data)
    q_at = {t: np.array(m.position) for t, _, m in topics["/joint_states"]}
    tf_stamps = [t for t, _, _ in topics["/tf"]]
    assert tf_stamps == [t for t in state_stamps if t % 20_000_000 == 0]
    assert len(topics["/tf_static"]) == 1
    static = {t.child_frame_id: t for t in topics["/tf_static"][0][2].transforms}
    for t, _, msg in topics["/tf"][:: max(1, len(tf_stamps) // 25)]:
        assert all(tr.header.stamp.sec * 10**9 + tr.header.stamp.nanosec == t for tr in msg.transforms)
        assert_chain_is_the_forward_kinematics(kin, {tr.child_frame_id: tr for tr in msg.transforms} | static,
                                               q_at[t], t)


def test_sigint_leaves_a_failed_closed_bag_and_namespaces_keep_runs_apart(cli, tmp_path):
    task = tmp_path / "long.yaml"
    task.write_text(_long_task(10.0))
    runs = {}
    for ns in ("a", "b"):
        events = listen(cli, f"/{ns}/events")
        log = tmp_path / f"{ns}.log"
        args = ("controller:=aic", f"task:={task}", f"output:={tmp_path / ns}", f"namespace:={ns}")
        runs[ns] = (launch(cli, log, *args), events, log)
    cli.spin_until(lambda: all(seen(e, ev.RUN_STARTED) for _, e, _ in runs.values()), 180, "both runs started")
    time.sleep(1.0)
    for proc, _, log in runs.values():
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C of the terminal: the launch and its nodes
    for proc, _, log in runs.values():
        wait_exit(proc, log, 60)
    for ns in ("a", "b"):
        topics, meta = read_bag(tmp_path / ns)
        status = parse_metadata_json(meta["custom_data"]["panda_bench_status"])
        assert status["status"] == "failed", status
        assert all(topic.startswith(f"/{ns}/") for topic in topics), sorted(topics)
        stamps = [t for t, _, _ in topics[f"/{ns}/joint_states"]]
        assert stamps == [k * 1_000_000 for k in range(len(stamps))] and len(stamps) > 100  # one sim, no other's


def test_ros2_run_startup_type_errors_are_one_line(cli):
    cases = {("stop_time:=abc",): "parameter 'stop_time': expected double, got 'abc'",
             ("physics_step:=1",): "parameter 'physics_step': expected double, got '1' (write it with a decimal point)",
             ("physics_step:=5.0",): "parameter 'physics_step': Parameter physics_step out of range"}
    for params, expected in cases.items():
        args = ["run", "panda_bench_sim", "sim_node", "--ros-args"] + [a for p in params for a in ("-p", p)]
        result = ros2(cli, *args)
        lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
        assert result.returncode == 2 and len(lines) == 1, (result.returncode, result.stderr)
        assert lines[0].startswith("sim_node: " + expected), lines


def test_topic_echo_shows_a_paused_sims_state(cli):
    """`ros2 run` a sim and nothing else: it stays paused and `ros2 topic echo --once /joint_states` shows
    the pose it stands in at sim time 0 (repeated at paused_state_rate, 10 Hz by default)."""
    from panda_bench_sim.contract.panda import JOINT_NAMES, READY_POSE

    sim = subprocess.Popen([ROS2, "run", "panda_bench_sim", "sim_node"], env=cli.cli_env, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, start_new_session=True)
    cli.__dict__.setdefault("launches", []).append(sim)  # the fixture stops it
    echo = ros2(cli, "topic", "echo", "--once", "/joint_states", "sensor_msgs/msg/JointState", timeout=90)
    assert echo.returncode == 0, echo.stdout + echo.stderr
    msg = yaml.safe_load(echo.stdout.split("\n---")[0])
    assert msg["header"]["stamp"] == {"sec": 0, "nanosec": 0} and msg["name"] == list(JOINT_NAMES)
    np.testing.assert_allclose(msg["position"], READY_POSE, atol=1e-12)
    assert msg["velocity"] == [0.0] * 7 and msg["effort"] == [0.0] * 7
    clock = ros2(cli, "topic", "echo", "--once", "/clock", "rosgraph_msgs/msg/Clock", timeout=90)
    assert clock.returncode == 0, clock.stdout + clock.stderr
    assert yaml.safe_load(clock.stdout.split("\n---")[0])["clock"] == {"sec": 0, "nanosec": 0}
    rate = ros2(cli, "param", "get", "/sim_node", "paused_state_rate")
    assert "Double value is: 10.0" in rate.stdout, rate.stdout + rate.stderr
    fixed = ros2(cli, "param", "set", "/sim_node", "paused_state_rate", "1.0")
    assert "Trying to set a read-only parameter: paused_state_rate" in fixed.stderr, fixed.stderr


def test_a_running_daemon_does_not_delay_the_end_of_a_root_namespace_launch(cli, tmp_path):
    """The recorder asks only the run's own nodes for parameters, never the CLI daemon's hidden node."""
    started = ros2(cli, "daemon", "start")
    assert started.returncode == 0, started.stdout + started.stderr
    assert ros2(cli, "node", "list").returncode == 0  # the daemon is up and has seen the graph
    task = tmp_path / "short.yaml"
    task.write_text(SHORT_TASK)
    log = tmp_path / "launch.log"
    proc = launch(cli, log, "controller:=aic", f"task:={task}", f"output:={tmp_path / 'bag'}")
    # The sim's own line as it sends run_finished: a listener of ours may match the sim only after its short run
    # (discovery under load), and the launch's end is measured from there.
    cli.spin_until(lambda: log.exists() and re.search(r"\[sim_node\]: run \w+ at t = ", log.read_text()), 240,
                   "run_finished")
    finished = time.monotonic()
    wait_exit(proc, log, 60)
    assert time.monotonic() - finished < 5.0, log.read_text()[-3000:]
    assert proc.returncode == 0 and "no parameters from" not in log.read_text(), log.read_text()[-3000:]
    topics, meta = read_bag(tmp_path / "bag")
    assert [e["status"] for e in bag_events(topics) if e["event"] == ev.RUN_FINISHED] == ["completed"]
    config = parse_metadata_json(meta["custom_data"]["panda_bench"])
    assert set(config["nodes"]) == {"/sim_node", "/controller_node", "/task_node"}


@pytest.mark.parametrize("argument, line", [("controller:=nope", "controller: 'nope': unknown controller"),
                                            ("seed:=abc", "sim_node: parameter 'seed': expected integer")])
def test_a_launch_with_a_bad_argument_exits_non_zero_and_leaves_no_bag(cli, tmp_path, argument, line):
    log = tmp_path / "launch.log"
    out = tmp_path / "bag"
    proc = launch(cli, log, argument, "task:=pick_and_place", f"output:={out}")
    wait_exit(proc, log, 120)
    text = log.read_text()
    assert proc.returncode != 0, text[-3000:]
    assert line in text, text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    assert not out.exists()  # the corrected command can use the same output


def test_the_launch_file_offers_every_built_in_controller(cli):
    from panda_bench_controllers.registry import CONTROLLERS

    shown = ros2(cli, "launch", "panda_bench_tasks", "bench.launch.py", "--show-args")
    assert shown.returncode == 0, shown.stdout + shown.stderr
    text = " ".join(shown.stdout.split())
    assert all(name in text for name in CONTROLLERS), text


def test_autostart_without_required_ready_waits_for_a_controller(cli, tmp_path):
    events = listen(cli, "events")
    sim = subprocess.Popen([ROS2, "run", "panda_bench_sim", "sim_node", "--ros-args", "-p", "autostart:=true",
                            "-p", "stop_time:=0.5"], env=cli.cli_env, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, start_new_session=True)
    cli.__dict__.setdefault("launches", []).append(sim)
    time.sleep(8.0)  # longer than the 5 s lockstep timeout: a sim that had started would have failed by now
    assert not seen(events, ev.RUN_STARTED) and not seen(events, ev.RUN_FINISHED)
    ctl = subprocess.Popen([ROS2, "run", "panda_bench_controllers", "controller_node"], env=cli.cli_env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
                           start_new_session=True)
    cli.launches.append(ctl)
    cli.spin_until(lambda: seen(events, ev.RUN_FINISHED), 120, "run_finished")
    assert seen(events, ev.RUN_FINISHED)[0]["status"] == "completed", seen(events, ev.RUN_FINISHED)
