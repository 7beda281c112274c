"""``panda-bench replay BAG``: republish a bag's messages on their topics, as ``ros2 bag play`` does.

Messages go out raw (the recorded CDR bytes) in log-time order at the recorded
timing scaled by ``--rate``; ``/clock`` is among the recorded topics, so nodes
with ``use_sim_time`` follow the replayed time. Latched topics (reference
trajectory, disturbances, events) are offered transient-local, as in the run.
"""
from __future__ import annotations

import importlib
import sys
import time
from pathlib import Path

from rosbags.highlevel import AnyReader

from panda_bench_sim.contract.qos import LATCHED_ALL_QOS, STREAM_QOS
from panda_bench_sim.contract.topics import LATCHED


def _message_class(msgtype: str):
    package, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


def replay(bag: str | Path, rate: float = 1.0, loop: bool = False, domain_id: int | None = None,
           topics=None, ready=None) -> int:
    """Play ``bag``; returns a process exit code. ``ready`` (callable) is told once publishers exist."""
    import rclpy  # lazy: the ROS runtime loads only to replay a bag

    bag = Path(bag)
    if not rate > 0:
        print(f"panda-bench replay: --rate must be positive, got {rate}", file=sys.stderr)
        return 2
    if not (bag / "metadata.yaml").exists() and not bag.suffix == ".mcap":
        print(f"panda-bench replay: {bag}: not a rosbag2 directory (no metadata.yaml)", file=sys.stderr)
        return 2
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node("panda_bench_replay", context=context)
    try:
        with AnyReader([bag]) as reader:
            connections = [c for c in reader.connections if topics is None or c.topic in topics]
            publishers = {}
            for c in connections:
                latched = c.topic.rsplit("/", 1)[-1] in LATCHED
                publishers[c.id] = node.create_publisher(_message_class(c.msgtype), c.topic,
                                                         LATCHED_ALL_QOS if latched else STREAM_QOS)
            if ready is not None:
                ready(node)
            while True:
                start_wall = time.monotonic()
                first = None
                for conn, log_time, raw in reader.messages(connections=connections):
                    if first is None:
                        first = log_time
                    due = start_wall + (log_time - first) * 1e-9 / rate
                    delay = due - time.monotonic()
                    if delay > 0.0005:
                        time.sleep(delay)
                    publishers[conn.id].publish(bytes(raw))
                if not loop:
                    break
        # Give reliable readers the last messages before the publishers disappear.
        time.sleep(0.5)
        return 0
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
