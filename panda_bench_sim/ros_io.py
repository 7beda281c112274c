"""ROS plumbing shared by every node: domains and environments for child processes, parameter
descriptors, wall timers, executors, signal handling and the nodes' common ``main``. Messages and QoS
are the contract's (``contract.messages``, ``contract.qos``)."""
from __future__ import annotations

import fcntl
import os
import random
import re
import signal
import sys
import tempfile
import threading
import time

import numpy as np
import rclpy
import rclpy.exceptions
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.task import Future

from .contract.config import ConfigError
from .contract.messages import set_stamp

try:
    from rclpy.experimental import EventsExecutor
except ImportError:  # an rclpy without it: the single-threaded executor
    EventsExecutor = None


def reserve_domain_id(first: int = 1, last: int = 200):
    """A ROS_DOMAIN_ID no other panda bench run on this machine holds, and the lock that holds it.

    Locks live in the temp directory (``flock``), so parallel runs and parallel tests never share
    a domain; the lock is released when the returned file object is closed or the process ends.
    """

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
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


# -- node parameters and timers -------------------------------------------------------------------

def descriptor(description: str, lo: float | None = None, hi: float | None = None, *, read_only: bool = False,
               dynamic_typing: bool = False):
    """A ParameterDescriptor: ``read_only`` for what cannot change while the node runs (``ros2 param set``
    then answers so), a float range when ``lo`` is given."""
    d = ParameterDescriptor(description=description, read_only=read_only, dynamic_typing=dynamic_typing)
    if lo is not None:
        d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    return d


# docs/design.md, Time semantics: the nodes run with ``use_sim_time``. rclpy declares it false; this block of
# ROS arguments, put before the user's own, makes it true unless the user sets it (a ``-p use_sim_time:=false``
# or a parameter file later on the command line wins). Nothing here depends on the node clock for timing
# (see :func:`wall_timer`), so the choice only affects log stamps and ``get_clock()``.
SIM_TIME_DEFAULT_ARGS = ("--ros-args", "-p", "use_sim_time:=true", "--")


def with_sim_time_default(args=None) -> list[str]:
    """``args`` (default ``sys.argv``) for ``rclpy.init`` with :data:`SIM_TIME_DEFAULT_ARGS` after the program name."""
    argv = list(sys.argv if args is None else args)
    return argv[:1] + list(SIM_TIME_DEFAULT_ARGS) + argv[1:]


def wall_timer(node, period: float, callback):
    """A timer on the steady wall clock: with ``use_sim_time`` the node clock stands still while the sim
    waits (paused, or a lockstep tick without its command), and a watchdog must not stand still with it."""
    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def parameter_error_line(exc) -> str:
    """One line for an rclpy ParameterException raised while a node declares its parameters."""
    text = str(exc)
    wrong_type = re.search(r"Trying to set parameter '(?P<name>[^']*)' to '(?P<value>.*)' of type '(?P<got>\w+)', "
                           r"expecting type '(?:Type\.)?(?P<expected>\w+)'", text)
    if wrong_type:
        expected = wrong_type["expected"].lower().replace("_", " ")
        integers = (expected, wrong_type["got"]) in (("double", "INTEGER"), ("double array", "INTEGER_ARRAY"))
        hint = " (write it with a decimal point)" if integers else ""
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
    if not services and os.environ.get("PANDA_BENCH_EXECUTOR", "events") == "events":
        if EventsExecutor is not None:
            return EventsExecutor()
    return SingleThreadedExecutor()


class Stop:
    """Set by SIGINT/SIGTERM; spin loops poll it. Our own Python handlers, because a blocking
    executor.spin() inside rclpy's C++ never returns to let rclpy's handlers act on some executors."""

    requested = False

    @classmethod
    def install(cls) -> None:
        def handler(signum, frame):
            cls.requested = True

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)


#: Set by panda-bench's launcher for the nodes it starts: its pid (see :func:`stop_with_launcher`).
LAUNCHER_PID_ENV = "PANDA_BENCH_LAUNCHER_PID"
LAUNCHER_POLL_S = 0.5  # how often such a node checks that its launcher is alive
LAUNCHER_GONE_GRACE_S = 10.0  # after its launcher died, how long such a node may take to close (a bag)


def stop_with_launcher() -> bool:
    """A node started by panda-bench's launcher (its parent's pid in ``PANDA_BENCH_LAUNCHER_PID``) stops as on
    SIGTERM once that launcher is gone, even killed by SIGKILL, which tells no one: reparented, it would wait
    for ever for a run no one drives (each node has a session of its own, so no signal reaches it). A node a
    user starts (``ros2 run``, ``ros2 launch``) has no such variable and never stops by itself. Returns whether
    it watches."""
    launcher = os.environ.get(LAUNCHER_PID_ENV, "")
    if not launcher.isdigit() or int(launcher) != os.getppid():
        return False

    def watch() -> None:
        while os.getppid() == int(launcher):
            time.sleep(LAUNCHER_POLL_S)
        Stop.requested = True
        # A main thread held inside the executor's C++ never looks at Stop (seen with its peers gone): go anyway.
        time.sleep(LAUNCHER_GONE_GRACE_S)
        os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=watch, name="panda-bench launcher watch", daemon=True).start()
    return True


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
    return Future()


def run_node(factory, name: str, args=None) -> int:
    """Shared ``main`` of every node: one clear line and exit 2 on bad configuration, clean SIGINT/SIGTERM."""
    rclpy.init(args=with_sim_time_default(args), signal_handler_options=rclpy.SignalHandlerOptions.NO)
    Stop.install()
    stop_with_launcher()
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


# -- /diagnostics (the nodes' status; not part of the run's contract, never recorded) ------------------

DIAGNOSTICS_TOPIC = "/diagnostics"  # absolute, where diagnostic_aggregator and rqt_robot_monitor look


def durations_us(samples) -> dict[str, float]:
    """mean, p99 and max of wall-clock durations in seconds, as µs (zeros when there are none)."""
    if not len(samples):
        return {"mean_us": 0.0, "p99_us": 0.0, "max_us": 0.0}
    x = np.asarray(samples, dtype=float) * 1e6
    return {"mean_us": float(x.mean()), "p99_us": float(np.percentile(x, 99)), "max_us": float(x.max())}


def diagnostic_array(stamp_ns_: int, name: str, level: int, message: str, values: dict) -> DiagnosticArray:
    """diagnostic_msgs/DiagnosticArray with one status of ``name`` (level 0 OK, 1 WARN, 2 ERROR)."""
    msg = DiagnosticArray()
    set_stamp(msg.header.stamp, stamp_ns_)
    status = DiagnosticStatus(level=bytes([level]), name=name, message=message, hardware_id="panda")
    status.values = [KeyValue(key=str(k), value=f"{v:.6g}" if isinstance(v, float) else str(v))
                     for k, v in values.items()]
    msg.status = [status]
    return msg
