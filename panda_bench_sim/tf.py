"""The arm's link frames on ``/tf`` and ``/tf_static``, as robot_state_publisher sends them.

Every joint of the URDF is one transform, parent link → child link, from the project's own forward
kinematics (:meth:`Kinematics.joint_transforms_many`, the transforms ``panda-bench export`` writes):
the moving ones on ``/tf`` at each :meth:`TfBroadcaster.publish`, the constant ones (fixed joints,
and the joints the seven never drive) once on the latched ``/tf_static``. RViz with RobotModel and TF
then draws the arm live.

tf2_msgs is not among the ROS 2 Jazzy wheels on PyPI; :func:`tf_message_type` says whether it is here
(a Jazzy installation has it; ``tools/build_tf2_msgs.sh VENV`` builds it into a wheel-made venv).
"""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import TransformStamped

from .contract.messages import set_stamp
from .contract.panda import N_JOINTS
from .contract.qos import TF_QOS, TF_STATIC_QOS
from .contract.topics import TF, TF_STATIC
from .kinematics import Kinematics

MISSING_TF2_MSGS = ("tf2_msgs is not installed here, so no /tf (a ROS 2 Jazzy installation has it; "
                    "tools/build_tf2_msgs.sh VENV builds it into a venv of the PyPI wheels)")


def tf_message_type():
    """tf2_msgs/msg/TFMessage, or None where tf2_msgs is not installed."""
    try:
        from tf2_msgs.msg import TFMessage  # lazy: optional (the PyPI wheels lack tf2_msgs)
    except ImportError:
        return None
    return TFMessage


class TfBroadcaster:
    """Publishes a node's ``/tf`` (moving joints) and ``/tf_static`` (constant joints) for joint positions.

    One message of each is built once and only its moving fields are rewritten per call, so a
    publication costs a forward-kinematics step and a serialisation, not a message build.
    """

    def __init__(self, node, kinematics: Kinematics, tf_message_class):
        self.kinematics = kinematics
        fixed = kinematics.fixed_links()
        local = kinematics.joint_transforms_many(np.zeros((1, N_JOINTS)))
        self.moving = [child for child in local if child not in fixed]
        self._tf = tf_message_class(transforms=[self._transform(child, *local[child]) for child in self.moving])
        static = tf_message_class(transforms=[self._transform(child, *local[child]) for child in local
                                              if child in fixed])
        self._tf_pub = node.create_publisher(tf_message_class, TF, TF_QOS)
        self._static_pub = node.create_publisher(tf_message_class, TF_STATIC, TF_STATIC_QOS)
        for t in static.transforms:  # constant: stamp 0, valid at every time
            set_stamp(t.header.stamp, 0)
        self._static_pub.publish(static)
        self.published = 0

    @staticmethod
    def _transform(child: str, parent: str, p: np.ndarray, quat: np.ndarray) -> TransformStamped:
        t = TransformStamped()
        t.header.frame_id = parent
        t.child_frame_id = child
        _fill(t, p[0], quat[0])
        return t

    def publish(self, stamp_ns: int, q) -> None:
        """``/tf`` of the moving joints at positions ``q`` (7), stamped ``stamp_ns``."""
        local = self.kinematics.joint_transforms_many(np.asarray(q, dtype=float).reshape(1, -1))
        for t, child in zip(self._tf.transforms, self.moving):
            _, p, quat = local[child]
            set_stamp(t.header.stamp, stamp_ns)
            _fill(t, p[0], quat[0])
        self._tf_pub.publish(self._tf)
        self.published += 1


def _fill(t: TransformStamped, p, quat) -> None:
    tr, rot = t.transform.translation, t.transform.rotation
    tr.x, tr.y, tr.z = float(p[0]), float(p[1]), float(p[2])
    rot.x, rot.y, rot.z, rot.w = float(quat[0]), float(quat[1]), float(quat[2]), float(quat[3])
