"""``task_node``: a task file on topics (a thin adapter around :func:`panda_bench_tasks.task.load_task`).

On start-up it publishes the whole reference on ``reference_trajectory``
(latched). Its disturbance messages (sim-time stamps) go out on ``disturbance``
once ``required_disturbance_subscribers`` readers are matched (sim and
recorder read that topic volatile, so a user's ``ros2 topic pub`` matches; a
volatile reader gets nothing published before it matched), then
``task_ready`` on ``events`` says how many there were, so the sim starts only
with the whole schedule and a lockstep run stays deterministic. It then follows ``clock`` and
publishes each ``events`` entry (segment starts, disturbance start/end, task
finished) once sim time reaches it, stamped with the *scheduled* time, not the
arrival time, so bags do not depend on the machine.
"""
from __future__ import annotations

import sys

from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from panda_bench_sim.contract import events as ev
from panda_bench_sim.contract.cdr import ros_to_cdr
from panda_bench_sim.contract.messages import NS_PER_S, trajectory_to_msg, wrench_msg
from panda_bench_sim.contract.qos import LATCHED_ALL_QOS, LATCHED_QOS, STREAM_QOS
from panda_bench_sim.ros_io import descriptor, run_node, wall_timer

from .task import check_task, load_task, task_events  # noqa: F401  (check_task: re-exported for the launcher)

__all__ = ["TaskNode", "check_task", "main"]


class TaskNode(Node):
    def __init__(self, **kwargs):
        super().__init__("task_node", **kwargs)
        self.declare_parameter("task", "pick_and_place", descriptor(
            "task name (config/tasks/<name>.yaml) or path to a task YAML file", read_only=True))
        self.required_disturbance_subscribers = self.declare_parameter(
            "required_disturbance_subscribers", 1, descriptor(
            "publish the disturbances once disturbance has this many matched readers (sim, recorder)",
            read_only=True)).value
        self.task = load_task(self.get_parameter("task").value)
        self.traj_pub = self.create_publisher(JointTrajectory, "reference_trajectory", LATCHED_QOS)
        # Transient local so a late `ros2 topic echo --qos-durability transient_local` still sees the schedule.
        self.dist_pub = self.create_publisher(WrenchStamped, "disturbance", LATCHED_ALL_QOS)
        self.events_pub = self.create_publisher(String, "events", LATCHED_ALL_QOS)
        # Serialized with zero padding (bag.ros_to_cdr), the bytes the in-process engine records.
        self.traj_pub.publish(ros_to_cdr(trajectory_to_msg(self.task.trajectory, 0),
                                         "trajectory_msgs/msg/JointTrajectory"))
        self._ready_timer = wall_timer(self, 0.05, self._publish_schedule_when_matched)
        # Pre-serialised, in stamp order: the 1 kHz clock callback only compares one integer.
        self._events = [(e.stamp_ns, ev.make_event("task", e.event, e.stamp_ns, **e.fields))
                        for e in task_events(self.task)]
        self._next = 0
        self._next_ns = self._events[0][0]
        self._last_ns = -1
        self._msg = String()
        self.create_subscription(Clock, "clock", self._on_clock, STREAM_QOS)
        self.get_logger().info(f"task '{self.task.name}' ({self.task.profile}, {self.task.duration_s:g} s, "
                               f"{len(self.task.segments)} segments, {len(self.task.pushes)} disturbances) published")

    def _publish_schedule_when_matched(self) -> None:
        if self.dist_pub.get_subscription_count() < self.required_disturbance_subscribers:
            return
        self._ready_timer.cancel()
        for w in self.task.disturbances:
            self.dist_pub.publish(ros_to_cdr(wrench_msg(w.stamp_ns, w.link, w.force, w.torque),
                                             "geometry_msgs/msg/WrenchStamped"))
        self._msg.data = ev.make_event(self.get_name(), "task_ready", 0, task=self.task.name,
                                       disturbances=len(self.task.disturbances), duration_s=self.task.duration_s)
        self.events_pub.publish(self._msg)

    def _on_clock(self, msg: Clock) -> None:
        now = msg.clock.sec * NS_PER_S + msg.clock.nanosec
        if now < self._last_ns:
            self._rewind()  # the sim was reset (~/reset): replay the schedule, as the sim replays its own
        self._last_ns = now
        if now < self._next_ns:
            return
        events, k, msg_out = self._events, self._next, self._msg
        while k < len(events) and events[k][0] <= now:
            msg_out.data = events[k][1]
            self.events_pub.publish(msg_out)
            k += 1
        self._next = k
        self._next_ns = events[k][0] if k < len(events) else sys.maxsize

    def _rewind(self) -> None:
        self._next = 0
        self._next_ns = self._events[0][0]


def main(args=None) -> None:
    sys.exit(run_node(TaskNode, "task_node", args))


if __name__ == "__main__":
    main()
