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
