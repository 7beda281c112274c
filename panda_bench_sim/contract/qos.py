"""QoS profiles of the run's topics (docs/design.md, Topics): every publisher and reader uses these."""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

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
# /tf and /tf_static as tf2_ros sends them (DynamicBroadcasterQoS, StaticBroadcasterQoS), so every listener,
# RViz included, matches.
TF_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
TF_STATIC_QOS = LATCHED_QOS
