"""Messages of the run's topics, built and read the same way by the nodes, the in-process engine and the
analysis: stamps, the reference trajectory in both directions, pushes, joint states (docs/design.md)."""
from __future__ import annotations

from array import array

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import WrenchStamped
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from .cdr import NS_PER_S
from .trajectory import Trajectory


def stamp_ns(stamp) -> int:
    """builtin_interfaces/Time → integer nanoseconds."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def set_stamp(stamp, ns: int) -> None:
    stamp.sec, stamp.nanosec = divmod(int(ns), NS_PER_S)


def float_array(values: np.ndarray) -> array:
    """A float64[] field value; array('d') is rclpy's fast path (no per-element type checks)."""
    out = array("d")
    out.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return out


def trajectory_to_msg(trajectory, stamp: int = 0):
    """A :class:`~panda_bench_sim.contract.trajectory.Trajectory` as trajectory_msgs/JointTrajectory.

    Point times become ``time_from_start`` in whole nanoseconds after ``stamp`` (ns); the receiver
    rebuilds absolute times as stamp + time_from_start, which is exact in integer nanoseconds.
    """
    msg = JointTrajectory()
    set_stamp(msg.header.stamp, stamp)
    msg.joint_names = list(trajectory.joint_names)
    for k, t in enumerate(trajectory.times):
        point = JointTrajectoryPoint()
        point.positions = float_array(trajectory.positions[k])
        if trajectory.velocities is not None:
            point.velocities = float_array(trajectory.velocities[k])
        if trajectory.accelerations is not None:
            point.accelerations = float_array(trajectory.accelerations[k])
        sec, nanosec = divmod(int(round(t * NS_PER_S)) - stamp, NS_PER_S)
        point.time_from_start = Duration(sec=sec, nanosec=nanosec)
        msg.points.append(point)
    return msg


def wrench_msg(stamp: int, link: str, force, torque=(0.0, 0.0, 0.0)):
    """geometry_msgs/WrenchStamped for the ``disturbance`` topic (world frame, at the link's CoM)."""
    msg = WrenchStamped()
    set_stamp(msg.header.stamp, stamp)
    msg.header.frame_id = link
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = (float(v) for v in force)
    msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z = (float(v) for v in torque)
    return msg


def joint_state_msg(msg, stamp: int, q=None, qd=None, tau=None):
    """Fill a reusable sensor_msgs/JointState (names set once by the caller) for one tick."""
    set_stamp(msg.header.stamp, stamp)
    if q is not None:
        msg.position = float_array(q)
    if qd is not None:
        msg.velocity = float_array(qd)
    if tau is not None:
        msg.effort = float_array(tau)
    return msg


def trajectory_from_msg(msg) -> Trajectory:
    """A trajectory_msgs/JointTrajectory (rclpy or rosbags object, read by attribute) → Trajectory.

    Absolute point times are (header stamp + time_from_start) in integer nanoseconds, converted
    to seconds once, so a live node, the in-process engine and the analysis of a bag sample
    bit-identical references.
    """
    stamp = stamp_ns(msg.header.stamp)
    times = [(stamp + stamp_ns(p.time_from_start)) * 1e-9 for p in msg.points]

    def column(attr):
        rows = [list(getattr(p, attr)) for p in msg.points]
        return rows if rows and all(len(r) for r in rows) else None

    return Trajectory.from_points(list(msg.joint_names), 0.0, times, [list(p.positions) for p in msg.points],
                                  column("velocities"), column("accelerations"))

