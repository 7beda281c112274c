"""Shared by the tests that watch a run's /tf (test_ros2cli, test_live): the short task they run, and the
check that a set of parent → child transforms chains to the forward kinematics of a recorded state."""
from __future__ import annotations

import numpy as np

# hold 0.3 s, a 1.5 s move with a push in it (0.8 s to 0.9 s, 30 N on panda_link7), hold 0.3 s: 2.1 s of sim time
SHORT_TASK = """
description: a short test task
profile: quintic
poses:
  initial: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
  place: [0.2, -0.5, 0.0, -2.2, 0.0, 1.7, 0.7853981633974483]
sequence: [initial, place]
move_time: 1.5
dwell: 0.3
disturbances:
  - {link: panda_link7, start: 0.8, duration: 0.1, force: [0.0, 30.0, 0.0]}
"""


def transform_matrix(transform) -> np.ndarray:
    """4×4 of a geometry_msgs/Transform (translation, unit quaternion x, y, z, w), written out independently
    of the project's kinematics."""
    x, y, z, w = (transform.rotation.x, transform.rotation.y, transform.rotation.z, transform.rotation.w)
    T = np.eye(4)
    T[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    T[:3, 3] = [transform.translation.x, transform.translation.y, transform.translation.z]
    return T


def assert_chain_is_the_forward_kinematics(kin, transforms: dict, q, stamp_ns: int) -> None:
    """``transforms`` (child frame → TransformStamped), chained from the root, give every link's world frame of
    ``kin`` at positions ``q``, to 1e-12; each names its URDF parent and (if not static) carries ``stamp_ns``."""
    world = {kin.root: np.eye(4)}
    assert set(transforms) == set(kin.parent_links())
    for child, parent in kin.parent_links().items():
        t = transforms[child]
        assert t.header.frame_id == parent
        stamp = t.header.stamp.sec * 10**9 + t.header.stamp.nanosec
        assert stamp in (stamp_ns, 0), (child, stamp)  # 0: a /tf_static transform
        world[child] = world[parent] @ transform_matrix(t.transform)
    for link, frame in kin.link_frames(q).items():
        np.testing.assert_allclose(world[link], frame, atol=1e-12, err_msg=f"{link} at {stamp_ns} ns")
