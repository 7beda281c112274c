"""ROS adapters shared by every node: QoS profiles, stamps, message building.

This is the only place that knows how a core's numpy arrays become messages, so
the nodes stay thin and the in-process engine can build identical payloads.
"""
from __future__ import annotations

from array import array

import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

NS_PER_S = 1_000_000_000

# Recorded streams must lose nothing: reliable, keep all (a slow reader back-pressures the writer).
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# Published once before the run starts, read by nodes that may join later (a latched topic).
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# A schedule of messages published ahead of time (disturbances, events): every one kept for late joiners.
LATCHED_ALL_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)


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


def reserve_domain_id(first: int = 1, last: int = 200):
    """A ROS_DOMAIN_ID no other panda bench run on this machine holds, and the lock that holds it.

    Locks live in the temp directory (``flock``), so parallel runs and parallel tests never share
    a domain; the lock is released when the returned file object is closed or the process ends.
    """
    import fcntl
    import os
    import random
    import tempfile

    directory = os.path.join(tempfile.gettempdir(), "panda_bench_domains")
    os.makedirs(directory, exist_ok=True)
    candidates = list(range(first, last + 1))
    random.shuffle(candidates)
    for domain in candidates:
        f = open(os.path.join(directory, f"{domain}.lock"), "w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        return domain, f
    raise RuntimeError(f"no free ROS_DOMAIN_ID in {first}..{last}: too many panda bench runs at once")


def isolated_env(domain_id: int, base=None) -> dict:
    """Environment for a child process: its own domain, discovery on this machine only."""
    import os

    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


# -- message conversions shared by the nodes and the in-process engine ---------------------------

def trajectory_to_msg(trajectory, stamp: int = 0):
    """A :class:`~panda_bench_controllers.trajectory.Trajectory` as trajectory_msgs/JointTrajectory.

    Point times become ``time_from_start`` in whole nanoseconds after ``stamp`` (ns); the receiver
    rebuilds absolute times as stamp + time_from_start, which is exact in integer nanoseconds.
    """
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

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


def trajectory_from_msg(msg):
    """trajectory_msgs/JointTrajectory → Trajectory (joint columns reordered by name)."""
    from panda_bench_controllers.trajectory import trajectory_from_msg as convert

    return convert(msg)


def wrench_msg(stamp: int, link: str, force, torque=(0.0, 0.0, 0.0)):
    """geometry_msgs/WrenchStamped for the ``disturbance`` topic (world frame, at the link's CoM)."""
    from geometry_msgs.msg import WrenchStamped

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
