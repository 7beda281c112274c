"""The Panda's limits (``config/robot/panda_limits.yaml``) and the robot's reflexes on them.

:func:`load_limits` reads the file (every number with its source); :func:`first_beyond` finds the first
sample of a signal beyond a limit. The analysis uses both to judge a whole run
(:mod:`panda_bench_analysis.admissibility`); :class:`ReflexMonitor` checks each control tick as the robot
does, for a scenario with ``reflexes: stop``: the plant then ends the run at the first violation of a
limit torque control enforces, with the same semantics the analysis uses.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .contract.config import ConfigError, as_bool, check_keys, data_dir, load_yaml
from .contract.panda import JOINT_NAMES, N_JOINTS

__all__ = ["Limit", "Violation", "load_limits", "first_beyond", "ReflexMonitor", "answer_latency", "LIMITS_FILE",
           "UNITS"]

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


# A limit held exactly by a limiter (the plant's 1000 N·m/s rate limit) must not trip on its last bit.
RELATIVE_TOLERANCE = 1e-9


def first_beyond(name: str, limit: Limit, ts: np.ndarray, x: np.ndarray) -> Violation | None:
    """The first sample of ``x`` ((N, 7) or (N, 1), at times ``ts``) beyond ``limit``, or None."""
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


class ReflexMonitor:
    """The robot's reflexes, once per control tick: the first violation of a limit torque control enforces
    (``in_torque_control``) at the tick's true state, the torque it applies and the command it receives.

    As :mod:`panda_bench_analysis.admissibility` judges a run: the torque rate is that of what the robot
    receives (raw: the applied torque, from the second tick on, the raw plant starting from τ = 0; fci: the
    command, unless it is rate-limited as by libfranka), the flange speeds from ``kinematics``.
    """

    def __init__(self, limits: dict[str, Limit], kinematics, control_period: float, fci: bool, rate_limited: bool):
        self.limits = {name: lim for name, lim in limits.items() if lim.in_torque_control}
        self.kin = kinematics
        self.dt = control_period
        self.check_rate = not (fci and rate_limited)
        self.reset()

    def reset(self) -> None:
        self._last_sent: np.ndarray | None = None

    def check(self, t: float, q, qd, tau_applied, tau_sent) -> Violation | None:
        ts = np.array([t])
        rows = {"joint_position": q, "joint_velocity": qd, "torque": tau_applied}
        for name, x in rows.items():
            found = first_beyond(name, self.limits[name], ts, np.asarray(x, dtype=float).reshape(1, -1)) \
                if name in self.limits else None
            if found is not None:
                return found
        if self.check_rate and "torque_rate" in self.limits:
            sent = np.asarray(tau_sent, dtype=float)
            last, self._last_sent = self._last_sent, sent.copy()
            if last is not None:
                found = first_beyond("torque_rate", self.limits["torque_rate"], ts, ((sent - last) / self.dt)[None])
                if found is not None:
                    return found
        v, w = self.kin.twists_many(np.asarray(q, dtype=float)[None], np.asarray(qd, dtype=float)[None])
        for name, speed in (("ee_translation_velocity", v), ("ee_rotation_velocity", w)):
            if name in self.limits:
                found = first_beyond(name, self.limits[name], ts, np.linalg.norm(speed, axis=1)[:, None])
                if found is not None:
                    return found
        return None


def answer_latency(waits_s, slot_s: float) -> dict:
    """Each controller answer's wall-clock latency (s, from its ``joint_states`` going out to the command
    coming in) against the robot's slot (``slot_s``, the control period: libfranka expects the command of a
    1 kHz cycle within that cycle). The percentiles (``numpy.percentile``, linear) and the extreme in µs, the
    count of answers later than the slot (``misses``) and the longest run of consecutive ones."""
    w = np.asarray(waits_s, dtype=float)
    if w.ndim != 1 or w.size == 0:
        raise ValueError(f"answer latencies must be a non-empty 1-D array, got shape {w.shape}")
    late = w > slot_s
    longest = run = 0
    for miss in late:
        run = run + 1 if miss else 0
        longest = max(longest, run)
    p50, p99 = np.percentile(w, [50.0, 99.0]) * 1e6
    return {"answers": int(w.size), "slot_us": slot_s * 1e6, "p50_us": float(p50), "p99_us": float(p99),
            "max_us": float(w.max() * 1e6), "mean_us": float(w.mean() * 1e6), "misses": int(late.sum()),
            "longest_miss_run": int(longest)}
