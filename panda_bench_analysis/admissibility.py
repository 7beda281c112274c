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

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from panda_bench_sim.contract.config import ConfigError, as_bool, check_keys, data_dir, load_yaml
from panda_bench_sim.contract.panda import JOINT_NAMES, N_JOINTS

__all__ = ["Limit", "Violation", "load_limits", "first_violations", "verdict", "LIMITS_FILE"]

LIMITS_FILE = Path("robot") / "panda_limits.yaml"
JOINT_LIMITS = ("joint_position", "joint_velocity", "joint_acceleration", "joint_jerk", "torque", "torque_rate")
FLANGE_LIMITS = ("ee_translation_velocity", "ee_rotation_velocity")
UNITS = {"joint_position": "rad", "joint_velocity": "rad/s", "joint_acceleration": "rad/s²", "joint_jerk": "rad/s³",
         "torque": "N·m", "torque_rate": "N·m/s", "ee_translation_velocity": "m/s", "ee_rotation_velocity": "rad/s"}


@dataclass(frozen=True)
class Limit:
    """One limit: ``upper`` per joint (7) or for the flange (1); ``lower`` for joint positions only (else
    −upper, a magnitude bound)."""

    name: str
    upper: np.ndarray
    lower: np.ndarray | None
    in_torque_control: bool

    @property
    def unit(self) -> str:
        return UNITS[self.name]


@dataclass(frozen=True)
class Violation:
    """The first sample of a run beyond one limit."""

    limit: str
    where: str  # a joint name, or "flange"
    value: float
    bound: float
    t: float

    def __str__(self) -> str:
        return (f"{self.limit} on {self.where}: {self.value:.4g} {UNITS[self.limit]} beyond {self.bound:g} at "
                f"t = {self.t:.3f} s")


def load_limits(path: str | Path | None = None) -> dict[str, Limit]:
    """The limits file (default ``config/robot/panda_limits.yaml``), every key checked (ConfigError naming it)."""
    path = Path(path) if path is not None else data_dir("config") / LIMITS_FILE
    data = load_yaml(path)
    check_keys(data, set(JOINT_LIMITS + FLANGE_LIMITS), path)
    out = {}
    for name in JOINT_LIMITS + FLANGE_LIMITS:
        if name not in data:
            raise ConfigError(path, name, "missing")
        entry = data[name]
        if not isinstance(entry, dict):
            raise ConfigError(path, name, f"expected a mapping with max (and min) and in_torque_control, got {entry!r}")
        allowed = {"min", "max", "in_torque_control"} if name == "joint_position" else {"max", "in_torque_control"}
        check_keys(entry, allowed, path, f"{name}.")
        n = N_JOINTS if name in JOINT_LIMITS else 1
        upper = _values(entry.get("max"), n, path, f"{name}.max")
        lower = _values(entry.get("min"), n, path, f"{name}.min") if name == "joint_position" else None
        if lower is None and name == "joint_position":
            raise ConfigError(path, f"{name}.min", "missing")
        if lower is None and np.any(upper <= 0):
            raise ConfigError(path, f"{name}.max", "must be > 0 (a magnitude bound)")
        if lower is not None and np.any(lower >= upper):
            raise ConfigError(path, f"{name}.min", "must be below max on every joint")
        out[name] = Limit(name, upper, lower, as_bool(entry.get("in_torque_control", True), path,
                                                        f"{name}.in_torque_control"))
    return out


def _values(value, n: int, path, key: str) -> np.ndarray | None:
    if value is None:
        return None
    arr = np.atleast_1d(np.asarray(value, dtype=float)) if not isinstance(value, (str, bool)) else None
    if arr is None or arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ConfigError(path, key, f"expected {n} finite number{'s' if n > 1 else ''}, got {value!r}")
    return arr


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
        found = [_first(name, limit, ts, x) for ts, x in candidates.get(name, [])]
        found = [v for v in found if v is not None]
        out[name] = min(found, key=lambda v: v.t) if found else None
    return out


# A limit held exactly by a limiter (the plant's 1000 N·m/s rate limit) must not trip on its last bit.
RELATIVE_TOLERANCE = 1e-9


def _first(name: str, limit: Limit, ts: np.ndarray, x: np.ndarray) -> Violation | None:
    upper = limit.upper
    lower = limit.lower if limit.lower is not None else -upper
    slack = RELATIVE_TOLERANCE * np.maximum(np.abs(upper), np.abs(lower))
    beyond = (x > upper + slack) | (x < lower - slack) | ~np.isfinite(x)
    if not beyond.any():
        return None
    k, j = _first_index(beyond)
    value = float(x[k, j])
    if upper.size > 1:
        bound = float(lower[j]) if value < lower[j] else float(upper[j])
    else:
        bound = float(upper[0])
    where = JOINT_NAMES[j] if upper.size > 1 else "flange"
    return Violation(name, where, value, bound, float(ts[k]))


def _first_index(beyond: np.ndarray) -> tuple[int, int]:
    """(sample, column) of the first True, the lowest column at the earliest sample."""
    k = int(np.flatnonzero(beyond.any(axis=1))[0])
    return k, int(np.flatnonzero(beyond[k])[0])


def verdict(violations: dict[str, Violation | None], limits: dict[str, Limit]) -> Violation | None:
    """The earliest violation of a limit the robot acts on under torque control; None = admissible."""
    counted = [v for name, v in violations.items() if v is not None and limits[name].in_torque_control]
    return min(counted, key=lambda v: v.t) if counted else None
