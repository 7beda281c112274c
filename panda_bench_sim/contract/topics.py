"""The run's topics: relative names, message types, which are latched (docs/design.md, Topics).

Names are relative, as the nodes use them, so a graph can run in a namespace; :func:`absolute` gives
the name recorded in a bag of a graph in ``namespace``.
"""
from __future__ import annotations

CLOCK = "clock"
JOINT_STATES = "joint_states"
GROUND_TRUTH = "ground_truth/joint_states"  # only in runs whose scenario's sensors are not exact
EFFORT_COMMAND = "effort_command"
REFERENCE = "reference_trajectory"
DISTURBANCE = "disturbance"
EVENTS = "events"
ROBOT_DESCRIPTION = "robot_description"
# recorder → sim: the stamp up to which the recorder holds every lockstep stream (flow control, backlog.py);
# latched keep-last-1, so it never holds its writer back; not recorded.
RECORDER_PROGRESS = "recorder_progress"
# Absolute, as tf2_ros broadcasts them: RViz and every tf listener look there. Not in RUN_TOPICS: sent only
# when sim_node's tf_rate > 0 and recorded only when the recorder's record_tf is set.
TF = "/tf"
TF_STATIC = "/tf_static"
TF_TYPE = "tf2_msgs/msg/TFMessage"

CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
TRAJECTORY_TYPE = "trajectory_msgs/msg/JointTrajectory"
WRENCH_TYPE = "geometry_msgs/msg/WrenchStamped"
STRING_TYPE = "std_msgs/msg/String"
STATE_TYPE = "std_msgs/msg/Float64MultiArray"  # <controller>/state

# Topic → message type of every run (``ground_truth/joint_states`` and ``<controller>/state`` besides).
RUN_TOPICS: dict[str, str] = {
    CLOCK: CLOCK_TYPE,
    JOINT_STATES: JOINT_STATE_TYPE,
    EFFORT_COMMAND: JOINT_STATE_TYPE,
    REFERENCE: TRAJECTORY_TYPE,
    DISTURBANCE: WRENCH_TYPE,
    EVENTS: STRING_TYPE,
    ROBOT_DESCRIPTION: STRING_TYPE,
}
# Latched (transient local) in the graph; recorded so, so that `ros2 bag play` offers them so.
LATCHED = frozenset({REFERENCE, DISTURBANCE, EVENTS, ROBOT_DESCRIPTION})
# Types whose CDR payload starts with a builtin_interfaces/Time (header.stamp or clock) right after
# the 4-byte encapsulation header: a log time is read from bytes 4..12 without deserialising.
STAMP_FIRST_TYPES = frozenset({CLOCK_TYPE, JOINT_STATE_TYPE, TRAJECTORY_TYPE, WRENCH_TYPE})


def state_topic(controller: str) -> str:
    """The controller's diagnostics topic, ``<controller>/state`` (Float64MultiArray, decimated)."""
    return f"{controller}/state"


def absolute(topic: str, namespace: str = "/") -> str:
    """``topic`` as recorded from a graph in ``namespace`` (``/joint_states`` in the root namespace)."""
    return namespace.rstrip("/") + "/" + topic
