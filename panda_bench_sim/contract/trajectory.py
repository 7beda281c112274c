"""The one reference-trajectory sampler: JointTrajectory points → q_d(t), q̇_d(t), q̈_d(t).

Controllers, the in-process engine and the offline analysis all sample through
:class:`Trajectory`, so "what the reference was at time t" has a single answer
(docs/design.md, Reference trajectory semantics).

Sampling follows joint_trajectory_controller's "splines" rule, chosen once per
trajectory from what its points carry:

* positions only → linear interpolation between points,
* positions + velocities → cubic Hermite,
* positions + velocities + accelerations → quintic,
* ``t < times[0]`` → hold the first point's position (zero velocity/acceleration),
* ``t >= times[-1]`` → hold the last point's position (zero velocity/acceleration).

At exactly ``times[0]`` the first segment is used, so a first point that carries
a velocity reports it; at exactly ``times[-1]`` the hold applies (the trajectory
is finished, like JTC, which stops reporting the last point's velocity).

Each segment's polynomial is turned into power-basis coefficients once, at
construction, laid out as one ``(6, 3·n)`` matrix per segment holding the
position, velocity and acceleration coefficients side by side. A sample is then
a cached segment lookup and a sum over the six powers, compiled
(:func:`sample_into`, numba): the controller laws call it from their own compiled
kernels and :meth:`Trajectory.sample` calls the same function, so every caller
gets the same bits.
Times are absolute sim time in seconds (header stamp + time_from_start).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from panda_bench_sim.contract.compiled import njit
from panda_bench_sim.contract.panda import JOINT_NAMES, joint_index

__all__ = ["Trajectory", "step_schedule", "quintic_schedule", "quintic_move", "sample_into"]

_N_COEF = 6  # quintic: powers 0..5


@njit(cache=True)
def sample_into(coef, ktimes, t, out):
    """Write ``[q_d | q̇_d | q̈_d]`` at time ``t`` into ``out`` (3n,): the one sampling arithmetic.

    ``coef`` (N+1, 6, 3n) are the stacked power-basis coefficients (index 0 = hold the first point,
    k = segment k−1, N = hold the last point); ``ktimes`` (N+1,) is the cached index of the last
    segment used (a float: increasing ``t`` finds its segment without a search) followed by the N
    point times. Two arrays, because a compiled call costs about 0.1 µs per array argument.
    """
    n_t = ktimes.shape[0] - 1
    times = ktimes[1:]
    k = int(ktimes[0])
    if not ((k == 0 or times[k - 1] <= t) and (k == n_t or t < times[k])):
        k = np.searchsorted(times, t, side="right")
        ktimes[0] = k
    m = out.shape[0]
    if k == 0 or k == n_t:  # holds: only the constant term
        for j in range(m):
            out[j] = coef[k, 0, j]
        return
    s = t - times[k - 1]
    s2 = s * s
    s3 = s2 * s
    s4 = s3 * s  # powers as sample_many forms them, so both give the same bits
    s5 = s4 * s
    for j in range(m):
        out[j] = (coef[k, 0, j] + coef[k, 1, j] * s + coef[k, 2, j] * s2 + coef[k, 3, j] * s3
                  + coef[k, 4, j] * s4 + coef[k, 5, j] * s5)


def _segment_coefficients(times: np.ndarray, pos: np.ndarray, vel: np.ndarray | None,
                          acc: np.ndarray | None) -> np.ndarray:
    """Power-basis coefficients ``C[k, p, j]`` of segment k (local time s = t − t_k), shape (N−1, 6, n)."""
    n_pts, n = pos.shape
    coef = np.zeros((max(n_pts - 1, 0), _N_COEF, n))
    if n_pts < 2:
        return coef
    T = np.diff(times)[:, None]
    p0, p1 = pos[:-1], pos[1:]
    dp = p1 - p0
    coef[:, 0] = p0
    if vel is None:  # linear
        coef[:, 1] = dp / T
        return coef
    v0, v1 = vel[:-1], vel[1:]
    coef[:, 1] = v0
    if acc is None:  # cubic Hermite
        coef[:, 2] = (3.0 * dp - (2.0 * v0 + v1) * T) / T**2
        coef[:, 3] = (-2.0 * dp + (v0 + v1) * T) / T**3
        return coef
    a0, a1 = acc[:-1], acc[1:]  # quintic: matches p, v, a at both ends
    coef[:, 2] = 0.5 * a0
    coef[:, 3] = (20.0 * dp - (8.0 * v1 + 12.0 * v0) * T - (3.0 * a0 - a1) * T**2) / (2.0 * T**3)
    coef[:, 4] = (-30.0 * dp + (14.0 * v1 + 16.0 * v0) * T + (3.0 * a0 - 2.0 * a1) * T**2) / (2.0 * T**4)
    coef[:, 5] = (12.0 * dp - 6.0 * (v1 + v0) * T + (a1 - a0) * T**2) / (2.0 * T**5)
    return coef


def _stacked(coef: np.ndarray) -> np.ndarray:
    """[position | velocity | acceleration] coefficients per power: (K, 6, n) → (K, 6, 3n)."""
    k, m, n = coef.shape
    out = np.zeros((k, m, 3 * n))
    out[:, :, :n] = coef
    powers = np.arange(1, m)
    out[:, :m - 1, n:2 * n] = coef[:, 1:] * powers[None, :, None]  # d/ds: (p+1) c_{p+1}
    out[:, :m - 2, 2 * n:] = coef[:, 2:] * (powers[:-1] * powers[1:])[None, :, None]  # (p+1)(p+2) c_{p+2}
    return out


def _as_points(values, n_pts: int, width: int, what: str) -> np.ndarray:
    """(N, width) float array from a sequence of per-point sequences, errors naming the point index."""
    if isinstance(values, np.ndarray) and values.ndim == 2:
        if values.shape != (n_pts, width):
            raise ValueError(f"trajectory: {what}: expected shape ({n_pts}, {width}), got {values.shape}")
        arr = np.array(values, dtype=float)
    else:
        if len(values) != n_pts:
            raise ValueError(f"trajectory: {what}: expected {n_pts} points, got {len(values)}")
        arr = np.empty((n_pts, width))
        for k, row in enumerate(values):
            row = np.asarray(row, dtype=float)
            if row.shape != (width,):
                raise ValueError(f"trajectory: point {k}: {what}: expected {width} values, got {row.size}")
            arr[k] = row
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise ValueError(f"trajectory: point {int(np.flatnonzero(bad)[0])}: {what}: non-finite value")
    return arr


def _optional_points(values, n_pts: int, width: int, what: str) -> np.ndarray | None:
    """Like :func:`_as_points`, but ``None``, an empty sequence or all-empty rows mean "not given" (ROS msgs)."""
    if values is None:
        return None
    if isinstance(values, np.ndarray):
        if values.size == 0:
            return None
        return _as_points(values, n_pts, width, what)
    if len(values) == 0 or all(len(r) == 0 for r in values):
        return None
    return _as_points(values, n_pts, width, what)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """An immutable joint trajectory in absolute time, sampled with JTC's spline rule.

    Arrays are read-only float64; columns are in ``joint_names`` order
    (:meth:`from_points` always produces panda ``JOINT_NAMES`` order).
    ``sample`` keeps a cached segment index and a scratch buffer, so one
    instance must not be sampled from two threads at once; ``sample_many`` is
    stateless.
    """

    joint_names: tuple[str, ...]
    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray | None = None
    accelerations: np.ndarray | None = None
    _d_all: np.ndarray = field(init=False, repr=False, compare=False)
    _ktimes: np.ndarray = field(init=False, repr=False, compare=False)  # [cached segment index, times...]

    def __post_init__(self):
        names = tuple(self.joint_names)
        n = len(names)
        times = np.array(self.times, dtype=float).reshape(-1)
        n_pts = times.size
        if n_pts == 0:
            raise ValueError("trajectory: no points")
        bad = ~np.isfinite(times)
        if bad.any():
            raise ValueError(f"trajectory: point {int(np.flatnonzero(bad)[0])}: non-finite time")
        steps = np.diff(times)
        if (steps <= 0).any():
            k = int(np.flatnonzero(steps <= 0)[0]) + 1
            raise ValueError(f"trajectory: point {k}: time {times[k]!r} is not after point {k - 1}'s {times[k - 1]!r}"
                             " (times must be strictly increasing)")
        pos = _as_points(self.positions, n_pts, n, "positions")
        vel = _optional_points(self.velocities, n_pts, n, "velocities")
        acc = _optional_points(self.accelerations, n_pts, n, "accelerations")
        if acc is not None and vel is None:
            raise ValueError("trajectory: accelerations given without velocities")
        for a in (times, pos, vel, acc):
            if a is not None:
                a.flags.writeable = False
        coef = _segment_coefficients(times, pos, vel, acc)
        # Index layout of the stacked coefficients: 0 = hold first point, k = segment k−1 (t in
        # [t_{k-1}, t_k)), N = hold last point. bisect_right(times, t) gives that index directly.
        hold_first = np.zeros((1, _N_COEF, n))
        hold_first[0, 0] = pos[0]
        hold_last = np.zeros((1, _N_COEF, n))
        hold_last[0, 0] = pos[-1]
        d_all = _stacked(np.concatenate([hold_first, coef, hold_last]))  # writeable: cheaper to pass to kernels
        set_ = object.__setattr__
        set_(self, "joint_names", names)
        set_(self, "times", times)
        set_(self, "positions", pos)
        set_(self, "velocities", vel)
        set_(self, "accelerations", acc)
        set_(self, "_d_all", d_all)
        set_(self, "_ktimes", np.concatenate([[0.0], times]))

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_points(cls, joint_names: Sequence[str], start_time: float, times_from_start: Sequence[float],
                    positions, velocities=None, accelerations=None) -> "Trajectory":
        """Build from JointTrajectory-like data, reordering columns to panda ``JOINT_NAMES``.

        ``start_time`` is the header stamp (s, sim time), ``times_from_start`` each
        point's offset. Empty velocity/acceleration lists mean "not given", as in
        a ROS message. Raises :class:`panda_bench_sim.contract.panda.JointNameError` for
        wrong joint names and ValueError naming the point for bad shapes,
        non-finite values or times that do not strictly increase.
        """
        names = tuple(joint_names)
        order = joint_index(names, where="trajectory")
        tfs = np.array(times_from_start, dtype=float).reshape(-1)
        n_pts = tfs.size
        width = len(names)
        pos = _as_points(positions, n_pts, width, "positions")
        vel = _optional_points(velocities, n_pts, width, "velocities")
        acc = _optional_points(accelerations, n_pts, width, "accelerations")
        if order is not None:
            pos = pos[:, order]
            vel = None if vel is None else vel[:, order]
            acc = None if acc is None else acc[:, order]
        return cls(JOINT_NAMES, float(start_time) + tfs, pos, vel, acc)

    @classmethod
    def hold(cls, q, t0: float = 0.0) -> "Trajectory":
        """A single point: hold ``q`` for all time."""
        return cls(JOINT_NAMES, np.array([float(t0)]), np.asarray(q, dtype=float).reshape(1, -1))

    # ------------------------------------------------------------------ queries
    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def start_time(self) -> float:
        return float(self.times[0])

    @property
    def end_time(self) -> float:
        return float(self.times[-1])

    @property
    def interpolation(self) -> str:
        """``"linear"``, ``"cubic"`` or ``"quintic"``: the spline rule this trajectory's points select."""
        if self.velocities is None:
            return "linear"
        return "cubic" if self.accelerations is None else "quintic"

    @property
    def has_velocities(self) -> bool:
        """True when the points carry velocities (then q̇_d is a commanded velocity, not a difference quotient)."""
        return self.velocities is not None

    def segment_starts(self, atol: float = 0.0) -> np.ndarray:
        """Times at which a new goal begins: the first point's time and the start of each run of motion.

        A segment "moves" when its end position differs from its start (by more
        than ``atol`` on some joint) or it has a non-zero boundary velocity.
        Consecutive moving segments (a multi-waypoint motion) count as one
        goal. For :func:`step_schedule` these are exactly its switch times.
        """
        pos = self.positions
        if len(self.times) < 2:
            return self.times.copy()
        moving = (np.abs(np.diff(pos, axis=0)) > atol).any(axis=1)
        if self.velocities is not None:
            v = self.velocities
            moving |= (v[:-1] != 0).any(axis=1) | (v[1:] != 0).any(axis=1)
        starts = [float(self.times[0])]
        prev = False
        for k, m in enumerate(moving):
            if m and not prev and self.times[k] != starts[-1]:
                starts.append(float(self.times[k]))
            prev = bool(m)
        return np.array(starts)

    # ------------------------------------------------------------------ sampling
    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q_d, q̇_d, q̈_d)`` at time ``t`` (s).

        Calls with increasing ``t`` hit the cached segment (or its successor)
        without a search; anything else falls back to a bisection. The three
        results are views of one freshly allocated array, owned by the caller.
        """
        n = len(self.joint_names)
        out = np.empty(3 * n)
        sample_into(self._d_all, self._ktimes, float(t), out)
        return out[:n], out[n:2 * n], out[2 * n:]

    @property
    def kernel_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(coef, ktimes)``: what a compiled law passes to :func:`sample_into` (private, writeable buffers)."""
        return self._d_all, self._ktimes

    def sample_many(self, ts) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Q, QD, QDD)``, each (len(ts), n): :meth:`sample` vectorised over an array of times."""
        ts = np.asarray(ts, dtype=float).reshape(-1)
        times = self.times
        idx = np.searchsorted(times, ts, side="right")
        inside = (idx > 0) & (idx < times.size)
        s = np.where(inside, ts - times[np.maximum(idx - 1, 0)], 0.0)
        d = self._d_all
        out = d[idx, 0].copy()
        sp = np.ones_like(s)
        for p in range(1, _N_COEF):
            sp = sp * s
            out += sp[:, None] * d[idx, p]
        n = len(self.joint_names)
        return out[:, :n], out[:, n:2 * n], out[:, 2 * n:]


# ---------------------------------------------------------------------- builders
def _pose_list(poses, what: str = "poses") -> list[np.ndarray]:
    out = []
    for k, p in enumerate(poses):
        p = np.asarray(p, dtype=float).reshape(-1)
        if p.shape != (len(JOINT_NAMES),) or not np.isfinite(p).all():
            raise ValueError(f"trajectory: {what}[{k}]: expected {len(JOINT_NAMES)} finite values")
        out.append(p)
    if not out:
        raise ValueError(f"trajectory: {what}: empty")
    return out


def _switch_points(t_switches, poses, transition: float, q_start, what: str):
    """Points of a goal-switching schedule: hold pose k−1 until t_k, reach pose k at t_k + transition."""
    ts = [float(t) for t in t_switches]
    goals = _pose_list(poses)
    if len(ts) != len(goals):
        raise ValueError(f"trajectory: {what}: {len(ts)} switch times for {len(goals)} poses")
    if not transition > 0:
        raise ValueError(f"trajectory: {what}: transition time must be > 0, got {transition}")
    for k in range(1, len(ts)):
        # The previous goal is reached at ts[k-1] + transition (or at ts[0] itself without q_start).
        reached = ts[k - 1] if (k == 1 and q_start is None) else ts[k - 1] + transition
        if not ts[k] > reached:
            raise ValueError(f"trajectory: {what}: switch {k} at {ts[k]} s is not after switch {k - 1}'s "
                             f"transition end {reached} s")
    times, points = [], []
    if q_start is not None:
        times += [ts[0], ts[0] + transition]
        points += [_pose_list([q_start], "q_start")[0], goals[0]]
    else:
        times.append(ts[0])
        points.append(goals[0])
    for k in range(1, len(ts)):
        times += [ts[k], ts[k] + transition]
        points += [goals[k - 1], goals[k]]
    return np.array(times), np.array(points)


def step_schedule(t_switches, poses, ramp: float = 0.001, q_start=None) -> Trajectory:
    """The paper's goal switching: pose k is the goal from ``t_switches[k]``, reached by a ``ramp``-long line.

    Positions only (linear rule). Before ``t_switches[0]`` the reference holds
    ``q_start`` if given (then the first switch ramps from it to ``poses[0]``),
    else ``poses[0]``. Switch times must be more than ``ramp`` apart.
    """
    times, pts = _switch_points(t_switches, poses, ramp, q_start, "step_schedule")
    return Trajectory(JOINT_NAMES, times, pts)


def quintic_schedule(t_switches, poses, duration: float, q_start=None) -> Trajectory:
    """Like :func:`step_schedule`, but each switch is a ``duration``-long minimum-jerk (quintic) move.

    Every point carries zero velocity and acceleration, so the quintic rule
    yields the min-jerk profile 10τ³ − 15τ⁴ + 6τ⁵ between goals and a constant
    between a goal's arrival and the next switch.
    """
    times, pts = _switch_points(t_switches, poses, duration, q_start, "quintic_schedule")
    zeros = np.zeros_like(pts)
    return Trajectory(JOINT_NAMES, times, pts, zeros, zeros.copy())


def quintic_move(t0: float, duration: float, q_from, q_to) -> Trajectory:
    """One minimum-jerk move from ``q_from`` at ``t0`` to ``q_to`` at ``t0 + duration`` (holds outside)."""
    return quintic_schedule([t0], [q_to], duration, q_start=q_from)
