"""task_node on a private ROS domain: latched reference and disturbances, clock-driven events, bad files."""
import subprocess
import sys

import numpy as np
from geometry_msgs.msg import WrenchStamped
from rosgraph import REPO
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from panda_bench_sim.contract.events import make_event, parse_event
from panda_bench_sim.contract.messages import set_stamp, stamp_ns, trajectory_from_msg
from panda_bench_sim.contract.qos import DISTURBANCE_QOS, LATCHED_ALL_QOS, LATCHED_QOS, STREAM_QOS
from panda_bench_tasks.task import load_task, task_events


def _wait_for_publisher(graph, topic):
    graph.spin_until(lambda: graph.node.count_publishers(topic) > 0, what=f"task_node publishing {topic}")


def test_task_node_latches_schedule_and_follows_clock(graph):
    task = load_task("robustness")
    graph.spawn("panda_bench_tasks.task_node", "-p", "task:=robustness")
    for topic in ("reference_trajectory", "disturbance", "events"):
        _wait_for_publisher(graph, topic)

    # Subscribing only now: transient_local durability must still deliver the reference published at
    # start-up; the disturbances wait for a matched reader (required_disturbance_subscribers, default 1),
    # then task_ready says how many there were.
    trajs, wrenches, events, ready = [], [], [], []
    graph.node.create_subscription(JointTrajectory, "reference_trajectory", trajs.append, LATCHED_QOS)
    graph.node.create_subscription(WrenchStamped, "disturbance", wrenches.append, DISTURBANCE_QOS)
    graph.node.create_subscription(String, "events", lambda m: (ready if "task_ready" in m.data else events).append(
        m.data), LATCHED_ALL_QOS)
    graph.spin_until(lambda: trajs and len(wrenches) == len(task.disturbances) and ready,
                     what="latched trajectory, wrenches and task_ready")
    assert parse_event(ready[0])["disturbances"] == len(task.disturbances) == 4
    assert parse_event(ready[0])["source"] == "task_node"

    msg = trajs[0]
    assert len(msg.points) == task.trajectory.times.size == 12
    back = trajectory_from_msg(msg)
    np.testing.assert_array_equal(back.times, task.trajectory.times)
    np.testing.assert_array_equal(back.positions, task.trajectory.positions)
    assert back.interpolation == "quintic"
    got = [(stamp_ns(w.header.stamp), w.header.frame_id, (w.wrench.force.x, w.wrench.force.y, w.wrench.force.z))
           for w in wrenches]
    assert got == [(w.stamp_ns, w.link, w.force) for w in task.disturbances]
    assert got[0][0] == 4_000_000_000 and got[1][2] == (0.0, 0.0, 0.0)

    clock = graph.node.create_publisher(Clock, "clock", STREAM_QOS)
    graph.spin_until(lambda: clock.get_subscription_count() > 0, what="task_node subscribing to clock")

    def tick(ns):
        m = Clock()
        set_stamp(m.clock, ns)
        clock.publish(m)

    expected = [make_event("task", e.event, e.stamp_ns, **e.fields) for e in task_events(task)]
    # Clock times off the schedule: the events must carry the scheduled stamps, not the clock's.
    tick(0)
    graph.spin_until(lambda: len(events) >= 1, what="first segment_start")
    tick(4_000_500_000)  # past segment 1 (3 s) and the first push (4 s)
    graph.spin_until(lambda: len(events) >= 3, what="segment 1 and disturbance 0 start")
    assert events == expected[:3]
    first = [parse_event(e) for e in events]
    assert [(e["event"], e["stamp_ns"]) for e in first] == [("segment_start", 0), ("segment_start", 3_000_000_000),
                                                             ("disturbance_start", 4_000_000_000)]
    assert first[1]["pose"] == "right_shelf" and first[1]["kind"] == "move" and first[1]["index"] == 1
    assert first[2]["link"] == "panda_link7" and first[2]["source"] == "task"
    for ns in range(4_001_000_000, 28_000_000_001, 1_000_000_000 // 4):  # the rest of the run, 4 Hz
        tick(ns)
    tick(28_000_000_000)
    graph.spin_until(lambda: len(events) >= len(expected), what="task_finished")
    assert events == expected
    assert parse_event(events[-1])["event"] == "task_finished"
    assert parse_event(events[-1])["stamp_ns"] == 28_000_000_000
    tick(0)  # a sim ~/reset sends the clock back: the schedule replays from the start
    graph.spin_until(lambda: len(events) > len(expected), what="replayed segment_start")
    assert events[len(expected):] == expected[:1]


def test_bad_task_file_exits_2_with_one_line(graph, tmp_path):
    text = load_task("pick_and_place").text.replace("place: [0.0, 0.2, 0.0, -1.0,", "place: [0.0, 0.2, 0.0, 0.5,")
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    # stderr on its own: the error line is the whole of it (stdout may carry library banners).
    proc = subprocess.run([sys.executable, "-m", "panda_bench_tasks.task_node", "--ros-args", "-p", f"task:={bad}"],
                          env=graph.env, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [f"task_node: {bad}: poses.place[3]: panda_joint4 = 0.5 rad is outside its "
                                        "limits [-3.0718, -0.0698] (docs/reference.md, Panda data)"]
