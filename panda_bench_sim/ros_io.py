"""ROS adapters shared by every node: QoS profiles, stamps, message building.

This is the only place that knows how a core's numpy arrays become messages, so
the nodes stay thin and the in-process engine can build identical payloads.
"""
from __future__ import annotations

import sys
from array import array

import numpy as np
import rclpy
import rclpy.exceptions
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from panda_bench_controllers.trajectory import trajectory_from_msg  # noqa: F401  (re-exported beside trajectory_to_msg)

from .config import ConfigError

NS_PER_S = 1_000_000_000

# Recorded streams must lose nothing: reliable, keep all (a slow reader back-pressures the writer).
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# Published once before the run starts, read by nodes that may join later (a latched topic).
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# A schedule of messages published ahead of time (events): every one kept for late joiners.
LATCHED_ALL_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Readers of ``disturbance``: volatile, so the default QoS of ``ros2 topic pub`` (and any user's publisher)
# matches; reliable keep-all, so no push is lost. The task node publishes its schedule only once these
# readers are matched (a volatile reader gets no history), see task_node.
DISTURBANCE_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)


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


# -- node parameters and timers -------------------------------------------------------------------

def descriptor(description: str, lo: float | None = None, hi: float | None = None, *, read_only: bool = False,
               dynamic_typing: bool = False):
    """A ParameterDescriptor: ``read_only`` for what cannot change while the node runs (``ros2 param set``
    then answers so), a float range when ``lo`` is given."""
    from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor

    d = ParameterDescriptor(description=description, read_only=read_only, dynamic_typing=dynamic_typing)
    if lo is not None:
        d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    return d


def use_sim_time_by_default(node) -> None:
    """DESIGN.md: the nodes run with ``use_sim_time``. rclpy declares it false; unless the user set it
    (``-p use_sim_time:=false``, a parameter file), it becomes true. Nothing here depends on the node
    clock for timing (see :func:`wall_timer`), so the choice only affects log stamps and ``get_clock()``."""
    from rclpy.parameter import Parameter

    if "use_sim_time" not in node._parameter_overrides:  # the node's command-line and file overrides
        node.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, True)])


def wall_timer(node, period: float, callback):
    """A timer on the steady wall clock: with ``use_sim_time`` the node clock stands still while the sim
    waits (paused, or a lockstep tick without its command), and a watchdog must not stand still with it."""
    from rclpy.clock import Clock, ClockType

    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def parameter_error_line(exc) -> str:
    """One line for an rclpy ParameterException raised while a node declares its parameters."""
    import re

    text = str(exc)
    wrong_type = re.search(r"Trying to set parameter '(?P<name>[^']*)' to '(?P<value>.*)' of type '(?P<got>\w+)', "
                           r"expecting type '(?:Type\.)?(?P<expected>\w+)'", text)
    if wrong_type:
        expected = wrong_type["expected"].lower().replace("_", " ")
        hint = " (write it with a decimal point)" if expected == "double" and wrong_type["got"] == "INTEGER" else ""
        return f"parameter '{wrong_type['name']}': expected {expected}, got {wrong_type['value']!r}{hint}"
    bad_value = re.search(r"Invalid parameter value \((?P<value>.*)\) for parameter\. Reason: (?P<reason>.*): "
                          r"(?P<name>[\w.]+)$", text)
    if bad_value:
        return f"parameter '{bad_value['name']}': {bad_value['reason']}"
    return f"parameter: {text}"


# -- running a node -------------------------------------------------------------------------------

def make_executor(services: bool = False):
    """The fastest executor that works for a node.

    rclpy's EventsExecutor (Jazzy, experimental) runs callbacks several times faster than the
    SingleThreadedExecutor, but in rclpy 7.1.6 it never answers service requests; nodes that
    serve services use the SingleThreadedExecutor. ``PANDA_BENCH_EXECUTOR=single`` forces it.
    """
    import os

    if not services and os.environ.get("PANDA_BENCH_EXECUTOR", "events") == "events":
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor()
        except ImportError:  # pragma: no cover - rclpy without it
            pass
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor()


class Stop:
    """Set by SIGINT/SIGTERM; spin loops poll it. Our own Python handlers, because a blocking
    executor.spin() inside rclpy's C++ never returns to let rclpy's handlers act on some executors."""

    requested = False

    @classmethod
    def install(cls) -> None:
        import signal

        def handler(signum, frame):
            cls.requested = True

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)


def spin_until_stopped(executor, step=None, period: float = 0.05, batch: bool = True) -> None:
    """Spin in short slices until a signal arrives (or ``step`` returns False); ``step`` runs between slices.

    With the events executor (and ``batch``) a slice handles every event of its ``timeout`` in C++
    (spin_until_future_complete on a future that never completes) instead of returning to this loop
    after each one: at 1 kHz that is several Python round trips per tick fewer. ``batch=False`` (the
    free-running sim) returns after each event, so ``step`` runs as soon as possible.
    """
    batched = batch and hasattr(executor, "spin_until_future_complete") and type(executor).__name__ == "EventsExecutor"
    never = _never_done() if batched else None
    while not Stop.requested and rclpy.ok():
        timeout = period if step is None else step()
        if timeout is False:
            return
        if batched:
            executor.spin_until_future_complete(never, timeout_sec=period if timeout is None else timeout)
        else:
            executor.spin_once(timeout_sec=period if timeout is None else timeout)


def _never_done():
    from rclpy.task import Future

    return Future()


def run_node(factory, name: str, args=None) -> int:
    """Shared ``main`` of every node: one clear line and exit 2 on bad configuration, clean SIGINT/SIGTERM."""
    rclpy.init(args=args, signal_handler_options=rclpy.SignalHandlerOptions.NO)
    Stop.install()
    node = None
    try:
        node = factory()
        spin = getattr(node, "spin", None)
        if spin is not None:
            spin()
        else:
            executor = make_executor()
            executor.add_node(node)
            spin_until_stopped(executor)
        return 0
    except ConfigError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    except rclpy.exceptions.ParameterException as exc:  # a -p value of the wrong type or out of range
        print(f"{name}: {parameter_error_line(exc)}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001 - the context may already be shut down
                pass
        rclpy.try_shutdown()


