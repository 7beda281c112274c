"""controller_node on topics: one effort_command per joint_states with the same stamp, names matched, bad input."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from rosgraph import REPO
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from panda_bench_sim.contract.messages import joint_state_msg
from panda_bench_sim.contract.panda import JOINT_NAMES, READY_POSE
from panda_bench_sim.contract.qos import LATCHED_ALL_QOS, STREAM_QOS


@pytest.fixture
def controller(graph):
    """A joint_position_controller node plus the probe's publisher and collectors."""
    graph.spawn("panda_bench_controllers.node", "-p", "controller:=joint_position_controller")
    pub = graph.node.create_publisher(JointState, "joint_states", STREAM_QOS)
    got = {"commands": [], "events": [], "state": []}
    graph.node.create_subscription(JointState, "effort_command", got["commands"].append, STREAM_QOS)
    graph.node.create_subscription(String, "events", lambda m: got["events"].append(json.loads(m.data)),
                                   LATCHED_ALL_QOS)
    graph.node.create_subscription(Float64MultiArray, "joint_position_controller/state", got["state"].append,
                                   STREAM_QOS)
    graph.spin_until(lambda: pub.get_subscription_count() >= 1 and graph.node.count_publishers("effort_command") >= 1
                     and graph.node.count_publishers("joint_position_controller/state") >= 1, what="controller_node")
    # Our readers are seen from here; give the controller's writers a moment to match them too.
    deadline = time.monotonic() + 0.5
    graph.spin_until(lambda: time.monotonic() > deadline, what="matching")
    return graph, pub, got


def _state(stamp_ns, q, names=JOINT_NAMES, qd=None):
    msg = JointState()
    msg.name = list(names)
    return joint_state_msg(msg, stamp_ns, q, np.zeros(len(q)) if qd is None else qd, np.zeros(len(q)))


def test_every_state_answered_with_its_stamp(controller):
    graph, pub, got = controller
    for k in range(20):
        pub.publish(_state(k * 1_000_000, READY_POSE))
    graph.spin_until(lambda: len(got["commands"]) >= 20, what="20 commands")
    stamps = [c.header.stamp.sec * 10**9 + c.header.stamp.nanosec for c in got["commands"]]
    assert stamps == [k * 1_000_000 for k in range(20)]
    assert all(list(c.name) == list(JOINT_NAMES) and len(c.effort) == 7 for c in got["commands"])
    # Holding the activation pose: at that pose the PID output is zero.
    assert np.allclose(got["commands"][-1].effort, 0.0)
    graph.spin_until(lambda: len(got["state"]) >= 2, what="state diagnostics")
    labels = [d.label for d in got["state"][0].layout.dim]
    assert labels[0] == "stamp" and len(labels) == len(got["state"][0].data)


def test_reordered_names_are_matched_by_name(controller):
    graph, pub, got = controller
    pub.publish(_state(0, READY_POSE))
    pushed = READY_POSE.copy()
    pushed[3] += 0.1  # panda_joint4 displaced: the restoring effort acts on joint 4 only
    order = [3, 0, 6, 1, 5, 2, 4]
    pub.publish(_state(1_000_000, pushed[order], [JOINT_NAMES[i] for i in order]))
    graph.spin_until(lambda: len(got["commands"]) >= 2, what="2 commands")
    effort = np.array(got["commands"][1].effort)
    assert effort[3] < -10.0 and np.allclose(np.delete(effort, 3), 0.0)


def test_missing_joint_gives_an_error_and_no_command(controller):
    graph, pub, got = controller
    pub.publish(_state(0, READY_POSE[:6], JOINT_NAMES[:6]))
    graph.spin_until(lambda: any(e["event"] == "error" for e in got["events"]), what="error event")
    error = next(e for e in got["events"] if e["event"] == "error")
    assert "panda_joint7" in error["message"] and "no command sent" in error["message"]
    pub.publish(_state(1_000_000, READY_POSE))
    graph.spin_until(lambda: len(got["commands"]) >= 1, what="next command")
    assert [c.header.stamp.nanosec for c in got["commands"]] == [1_000_000]


def test_nan_measurement_gives_zero_effort_and_an_error(controller):
    graph, pub, got = controller
    pub.publish(_state(0, READY_POSE))
    bad = READY_POSE.copy()
    bad[2] = np.nan
    pub.publish(_state(1_000_000, bad))
    graph.spin_until(lambda: len(got["commands"]) >= 2 and any(e["event"] == "error" for e in got["events"]),
                     what="command and error")
    assert np.array_equal(got["commands"][1].effort, np.zeros(7))
    error = next(e for e in got["events"] if e["event"] == "error")
    assert "panda_joint3" in error["message"] and "zero effort" in error["message"]


@pytest.mark.parametrize("args, words", [
    (["-p", "controller:=lqr"], ["controller", "lqr", "known"]),
    (["-p", "controller:=aic", "-p", "sigma_q:=[-1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]"], ["sigma_q", ">"]),
    # a per-joint gain is a double array, statically typed: a scalar, an integer or a string array is refused
    (["-p", "controller:=aic", "-p", "sigma_q:=1.0"], ["sigma_q", "expected double array"]),
    (["-p", "controller:=aic", "-p", "sigma_q:=[1, 1, 1, 1, 1, 1, 1]"], ["sigma_q", "decimal point"]),
    (["-p", "controller:=aic", "-p", "sigma_q:=[a, b, c, d, e, f, g]"], ["sigma_q", "expected double array"]),
    (["-p", "controller:=mrac", "-p", "alpha1:=[1.0, 2.0]"], ["alpha1", "7"]),
])
def test_bad_configuration_fails_at_start_up_with_one_line(graph, args, words):
    result = subprocess.run([sys.executable, "-m", "panda_bench_controllers.node", "--ros-args", *args], cwd=REPO,
                            env=graph.env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("controller_node: ")
    assert all(w in lines[0] for w in words), lines[0]


def test_commands_topic_drives_the_controller_like_forward_command_controller(controller):
    graph, pub, got = controller
    commands = graph.node.create_publisher(Float64MultiArray, "joint_position_controller/commands", 10)
    graph.spin_until(lambda: commands.get_subscription_count() >= 1, what="commands subscription")
    pub.publish(_state(0, READY_POSE))
    graph.spin_until(lambda: len(got["commands"]) >= 1, what="first command")
    target = READY_POSE.copy()
    target[0] += 0.2  # a position setpoint for panda_joint1 only
    msg = Float64MultiArray()
    msg.data = target.tolist()
    commands.publish(msg)
    deadline = time.monotonic() + 1.0
    graph.spin_until(lambda: time.monotonic() > deadline, what="command delivery")
    pub.publish(_state(1_000_000, READY_POSE))
    graph.spin_until(lambda: len(got["commands"]) >= 2, what="second command")
    effort = np.array(got["commands"][1].effort)
    assert effort[0] > 10.0 and np.allclose(effort[1:], 0.0)


def test_repeated_states_are_answered_again_and_change_no_state(graph):
    """A paused sim repeats its state, stamp 0; the controller answers each repeat with the same bytes and its
    state (AIC's beliefs and their integration) is that of a controller that saw the run's first tick only. A
    different state or a reference arriving while the sim stands at the stamp of activation re-activates it."""
    from trajectory_msgs.msg import JointTrajectory

    from panda_bench_sim.contract.cdr import JointStateEncoder
    from panda_bench_sim.contract.messages import trajectory_to_msg
    from panda_bench_sim.contract.qos import LATCHED_QOS
    from panda_bench_sim.contract.trajectory import Trajectory

    start = READY_POSE + 0.05  # the sim's start pose, not the ready pose; the reference starts off it
    reference = trajectory_to_msg(Trajectory.from_points(JOINT_NAMES, 0.0, [0.0, 0.5], [start + 0.02, start + 0.3]))
    encode = JointStateEncoder(JOINT_NAMES).encode  # the sim's canonical bytes, as it publishes them
    nodes = {}
    for ns in ("/fresh", "/paused"):
        graph.spawn("panda_bench_controllers.node", "-r", f"__ns:={ns}", "-p", "controller:=aic",
                    "-p", "state_decimation:=1")
        got = {"commands": [], "state": [], "events": []}
        node = graph.node
        nodes[ns] = {
            "states": node.create_publisher(JointState, f"{ns}/joint_states", STREAM_QOS),
            "reference": node.create_publisher(JointTrajectory, f"{ns}/reference_trajectory", LATCHED_QOS),
            "got": got,
            "subs": [node.create_subscription(JointState, f"{ns}/effort_command", got["commands"].append, STREAM_QOS,
                                              raw=True),
                     node.create_subscription(Float64MultiArray, f"{ns}/aic/state", got["state"].append, STREAM_QOS,
                                              raw=True),
                     node.create_subscription(String, f"{ns}/events", lambda m, got=got: got["events"].append(
                         json.loads(m.data)), LATCHED_ALL_QOS)]}
    graph.spin_until(lambda: all(n["states"].get_subscription_count() >= 1 and n["reference"].get_subscription_count()
                                 >= 1 and all(s.get_publisher_count() >= 1 for s in n["subs"][:2])
                                 for n in nodes.values()), 60.0, what="two controller nodes")
    deadline = time.monotonic() + 0.5  # their writers match our readers too
    graph.spin_until(lambda: time.monotonic() > deadline, what="matching")
    paused = nodes["/paused"]

    def send(node, msg: bytes, answers: int) -> None:
        node["states"].publish(msg)
        graph.spin_until(lambda: len(node["got"]["commands"]) >= answers, what="an answer")

    # Paused at the ready pose, no reference yet: answered (the controller activates) and re-answered.
    for k in range(3):
        send(paused, encode(0, READY_POSE, np.zeros(7), np.zeros(7)), k + 1)
    graph.spin_until(lambda: len(paused["got"]["state"]) >= 3, what="state diagnostics")
    assert len(set(paused["got"]["commands"])) == 1 and len(set(paused["got"]["state"])) == 1
    for node in nodes.values():
        node["reference"].publish(reference)
    graph.spin_until(lambda: all(any(e["event"] == "reference_received" for e in n["got"]["events"])
                                 for n in nodes.values()), what="the reference")
    # The sim takes the start pose from the reference: still paused at stamp 0, another state.
    for k in range(3):
        send(paused, encode(0, start, np.zeros(7), np.zeros(7)), 4 + k)
    # The run: tick 0 (the repeated bytes) and 30 ticks of a moving arm, to both controllers.
    run = [encode(0, start, np.zeros(7), np.zeros(7))]
    for k in range(1, 31):
        run.append(encode(k * 1_000_000, start + 1e-3 * k * np.arange(1, 8), 0.01 * k * np.ones(7), np.zeros(7)))
    for i, msg in enumerate(run):
        send(nodes["/fresh"], msg, i + 1)
        send(paused, msg, 7 + i)
    graph.spin_until(lambda: len(nodes["/fresh"]["got"]["state"]) >= 31 and len(paused["got"]["state"]) >= 37,
                     what="state diagnostics")

    fresh_cmd, paused_cmd = nodes["/fresh"]["got"]["commands"], paused["got"]["commands"]
    assert len(fresh_cmd) == 31 and len(paused_cmd) == 37
    # The answer at the start pose, given once, repeated for its two repeats and the run's tick 0.
    assert paused_cmd[3:7] == [fresh_cmd[0]] * 4
    assert paused_cmd[6:] == fresh_cmd  # bit for bit: the repeats and the ready pose changed nothing
    # <controller>/state: with every answer, the repeated ones too (the recorder keeps one per stamp).
    fresh_state, paused_state = nodes["/fresh"]["got"]["state"], paused["got"]["state"]
    assert len(fresh_state) == 31 and len(paused_state) == 37
    assert paused_state[6:] == fresh_state and paused_state[3:7] == [fresh_state[0]] * 4
    # ~/reset: the sim stands at stamp 0 again and repeats it. The controller (active, it has stepped) answers
    # the first and re-sends that answer for the repeats, its state untouched by them.
    for k in range(3):
        send(paused, run[0], 38 + k)
    assert paused_cmd[37] == paused_cmd[38] == paused_cmd[39] != paused_cmd[6]


def test_the_node_compiles_the_law_before_the_first_tick(tmp_path):
    """compile_law leaves the law's kernels compiled (here from an empty numba cache), for the very types a
    tick then passes: the first update compiles nothing more."""
    code = """
import numpy as np
from panda_bench_controllers.aic import aic_tick
from panda_bench_controllers.gains import build_controller
from panda_bench_controllers.node import compile_law
from panda_bench_sim.contract.trajectory import quintic_move
from panda_bench_sim.contract.panda import P2_PLACE, READY_POSE
before = len(aic_tick.signatures)
compile_law(lambda: build_controller("aic")[0])
after = len(aic_tick.signatures)
core = build_controller("aic")[0]
core.set_reference(quintic_move(0.0, 1.0, READY_POSE, P2_PLACE))
q = np.frombuffer(READY_POSE.tobytes()).copy()  # as the node decodes joint_states
core.activate(0.0, q, np.zeros(7))
core.update(0.5, q, np.zeros(7))
print(before, after, len(aic_tick.signatures))
"""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=REPO,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["0", "1", "1"]
