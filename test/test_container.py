"""The composed engine's container: four nodes in one process, real topics another process can see and echo."""
from __future__ import annotations

import time
from pathlib import Path

from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from panda_bench_sim.contract.config import parameter_file, parameters_from_command
from panda_bench_sim.contract.qos import STREAM_QOS


def test_parameters_from_a_command_line_are_typed_as_ros_parses_them():
    cmd = ["python", "-m", "x", "--ros-args", "-p", "plant:=gaz2019", "-p", "stop_time:=0.5", "-p",
           "initial_pose:=[0.0, -0.5]", "-p", "wait_for_task:=false", "-p", "required_state_subscribers:=2"]
    assert parameters_from_command(cmd) == {"plant": "gaz2019", "stop_time": 0.5, "initial_pose": [0.0, -0.5],
                                            "wait_for_task": False, "required_state_subscribers": 2}


def test_container_nodes_are_real_nodes_with_real_topics(graph, tmp_path):
    bag = tmp_path / "bag"
    params = tmp_path / "params.yaml"
    params.write_text(parameter_file({
        "sim_node": {"stop_time": 0.05, "required_state_subscribers": 3, "clock_rate": 100.0},
        "controller_node": {"controller": "aic", "required_command_subscribers": 2},
        "task_node": {"task": "pick_and_place"},
        "recorder_node": {"output": str(bag), "controller": "aic", "wait_for_task": False},
    }))
    proc = graph.spawn("panda_bench_tasks.container", "--params-file", str(params))
    names = {"sim_node", "controller_node", "task_node", "recorder_node"}
    graph.spin_until(lambda: names <= set(graph.node.get_node_names()), 30.0, "the container's nodes")
    topics = dict(graph.node.get_topic_names_and_types())
    assert topics["/joint_states"] == ["sensor_msgs/msg/JointState"]
    assert topics["/effort_command"] == ["sensor_msgs/msg/JointState"]
    # A subscriber in another process (as `ros2 topic echo /joint_states` would be) gets the 1 kHz stream.
    echoed = []
    graph.node.create_subscription(JointState, "/joint_states", echoed.append, STREAM_QOS)
    graph.spin_until(lambda: graph.node.count_subscribers("/joint_states") >= 3, 20.0, "joint_states subscribers")
    graph.spin_until(lambda: graph.node.count_subscribers("/effort_command") >= 2, 20.0, "effort_command readers")
    answer = None
    for _ in range(50):
        answer = graph.call(Trigger, "/sim_node/start")
        if answer.success:
            break
        settle = time.monotonic() + 0.1
        graph.spin_until(lambda: time.monotonic() > settle, 1.0)
    assert answer.success, answer.message
    graph.spin_until(lambda: proc.poll() is not None and len(echoed) >= 50, 60.0, "the run and the container's exit")
    assert proc.returncode == 0
    # Before the start the paused sim repeats tick 0's state (paused_state_rate); the run is one message a tick.
    repeats = len(echoed) - 50
    assert [m.header.stamp.nanosec for m in echoed] == [0] * repeats + [k * 1_000_000 for k in range(50)]
    assert all(list(m.position) == list(echoed[repeats].position) for m in echoed[:repeats])
    assert list(echoed[0].name)[0] == "panda_joint1"
    with AnyReader([Path(bag)]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/joint_states"] == 50 and counts["/effort_command"] == 50 and counts["/clock"] == 6
