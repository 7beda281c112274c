"""Franka Emika Panda facts shared by every package: joint names, order and limits.

Values are docs/reference.md, Panda data. Joint order everywhere in panda bench is
``panda_joint1..7``; :func:`joint_index` maps any message's name list onto it.
"""
from __future__ import annotations

import numpy as np

N_JOINTS = 7
JOINT_NAMES: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, N_JOINTS + 1))
LINK_NAMES: tuple[str, ...] = tuple(f"panda_link{i}" for i in range(0, 9))

Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
QD_MAX = np.array([2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100])
TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
TAU_RATE_MAX = 1000.0  # N·m/s, real robot, every joint

READY_POSE = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
# Joint-space goals of the AIC/MRAC reference code (docs/reference.md, Poses and schedule).
P1_LEFT_BIN = np.array([1.0, 0.5, 0.0, -2.0, 0.0, 2.5, 0.0])
P2_PLACE = np.array([0.0, 0.2, 0.0, -1.0, 0.0, 1.2, 0.0])
P3_RIGHT_BIN = np.array([-1.0, 0.5, 0.0, -1.2, 0.0, 1.6, 0.0])


class JointNameError(ValueError):
    """A message's joint names do not cover the Panda's seven joints."""


def joint_index(names, where: str = "message") -> np.ndarray | None:
    """Indices that reorder a message's arrays into ``JOINT_NAMES`` order.

    Returns ``None`` when ``names`` is already in canonical order (the common
    case, so callers skip the fancy indexing on the hot path). Raises
    :class:`JointNameError` naming the missing or unexpected joints.
    """
    names = tuple(names)
    if names == JOINT_NAMES:
        return None
    missing = [n for n in JOINT_NAMES if n not in names]
    if missing or len(names) != len(set(names)):
        extra = [n for n in names if n not in JOINT_NAMES]
        detail = f"missing {missing}" if missing else "duplicate names"
        if extra:
            detail += f", unexpected {extra}"
        raise JointNameError(f"{where}: joint names {list(names)}: {detail}; expected {list(JOINT_NAMES)}")
    extra = [n for n in names if n not in JOINT_NAMES]
    if extra:
        raise JointNameError(f"{where}: unexpected joints {extra}; expected {list(JOINT_NAMES)}")
    return np.array([names.index(n) for n in JOINT_NAMES])


def outside_limits(q: np.ndarray, margin: float = 0.0) -> list[str]:
    """Names of the joints whose position lies outside [Q_MIN - margin, Q_MAX + margin]."""
    q = np.asarray(q, dtype=float)
    bad = (q < Q_MIN - margin) | (q > Q_MAX + margin)
    return [JOINT_NAMES[i] for i in np.flatnonzero(bad)]
