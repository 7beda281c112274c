"""Would a real Panda accept this run? Every sample against the robot's limits, as functions of arrays.

The limits come from ``config/robot/panda_limits.yaml`` (every number with its source): joint position,
velocity, acceleration and jerk, torque and torque rate, and the flange's translational and rotational
speed. :func:`first_violations` returns, per limit, the first sample beyond it; :func:`verdict` the
earliest of those the robot acts on under torque control (``in_torque_control``). A run with no such
violation is admissible. Acceleration and jerk bind libfranka's motion generators, so they are reported and
do not count. A value counts as beyond its limit past a relative 1e-9 (a limiter's output sits on it).

Conventions are those of :mod:`panda_bench_analysis.metrics`: ``t`` strictly increasing seconds, signals
``(N, 7)`` in joint order, ValueError naming the argument for malformed input. Derivatives are finite
differences of the given samples (acceleration at ``t[1:]``, jerk at ``t[2:]``, torque rate at ``t[1:]``);
use the truth, not a noisy measurement.
"""
from __future__ import annotations

import numpy as np

from panda_bench_sim.contract.panda import N_JOINTS
from panda_bench_sim.limits import UNITS, Limit, Violation, first_beyond, load_limits

__all__ = ["Limit", "Violation", "UNITS", "load_limits", "first_violations", "verdict"]


def _joint_signal(x, n: int, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.shape != (n, N_JOINTS):
        raise ValueError(f"{name}: expected shape ({n}, {N_JOINTS}), got {x.shape}")
    return x


def first_violations(t, q, qd, tau, limits: dict[str, Limit], tau_sent=None, ee_v=None, ee_w=None,
                     check_rate: bool = True) -> dict[str, Violation | None]:
    """Per limit, the first sample beyond it (or None). ``tau``: the joint torque (its range is checked);
    ``tau_sent``: the command as the robot receives it, whose rate is checked (default ``tau``; on Franka's
    torque interface the command without gravity); ``check_rate`` False: the rate is compliant by construction
    (libfranka's limitRate) and not checked; ``ee_v``, ``ee_w`` (optional, (N, 3)): the flange's linear and
    angular velocity (``Kinematics.velocities_many`` / ``angular_velocities_many``)."""
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 3 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("t: expected at least 3 finite, strictly increasing times")
    n = t.size
    q, qd, tau = (_joint_signal(x, n, name) for x, name in ((q, "q"), (qd, "qd"), (tau, "tau")))
    sent = tau if tau_sent is None else _joint_signal(tau_sent, n, "tau_sent")
    dt = np.diff(t)[:, None]
    acc = np.diff(qd, axis=0) / dt
    jerk = np.diff(acc, axis=0) / dt[1:]
    candidates: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {
        "joint_position": [(t, q)], "joint_velocity": [(t, qd)], "joint_acceleration": [(t[1:], acc)],
        "joint_jerk": [(t[2:], jerk)], "torque": [(t, tau)]}
    if check_rate:
        candidates["torque_rate"] = [(t[1:], np.diff(sent, axis=0) / dt)]
    for name, v in (("ee_translation_velocity", ee_v), ("ee_rotation_velocity", ee_w)):
        if v is not None:
            v = np.asarray(v, dtype=float)
            if v.shape != (n, 3):
                raise ValueError(f"{name}: expected shape ({n}, 3), got {v.shape}")
            candidates[name] = [(t, np.linalg.norm(v, axis=1)[:, None])]
    out: dict[str, Violation | None] = {}
    for name, limit in limits.items():
        found = [first_beyond(name, limit, ts, x) for ts, x in candidates.get(name, [])]
        found = [v for v in found if v is not None]
        out[name] = min(found, key=lambda v: v.t) if found else None
    return out


def verdict(violations: dict[str, Violation | None], limits: dict[str, Limit]) -> Violation | None:
    """The earliest violation of a limit the robot acts on under torque control; None = admissible."""
    counted = [v for name, v in violations.items() if v is not None and limits[name].in_torque_control]
    return min(counted, key=lambda v: v.t) if counted else None
