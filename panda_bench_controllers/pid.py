"""One vectorised PID for all joints, with the integral semantics of ROS 1 and ros2 control_toolbox.

The three PID-based controllers (position, velocity and — through the benchmark
engine — any user PID) share this class so that "what the integral does when the
output saturates" is written once. Each gain may be a scalar or a per-joint
vector; every operation is a numpy ufunc over the joints, so one ``compute`` at
1 kHz costs a handful of microseconds and there is no per-joint Python loop.

Anti-windup strategies (REFERENCE.md §5), ``i_term`` being the integral
*contribution* to the output (gain already applied, as control_toolbox stores it):

``legacy``
    ROS 1 ``control_toolbox::Pid`` (antiwindup=false). The accumulator grows
    by ``i e dt`` *before* the output is formed and is never bounded itself;
    its contribution to the output is clamped to ``[i_clamp_min, i_clamp_max]``.
    With the ROS 1 default clamp of 0 the integral is silently disabled (see
    :meth:`Pid.ros1`). Because the hidden accumulator keeps winding up, a
    clamped legacy integral takes as long to come back as it spent beyond the
    clamp — faithful to ROS 1, and one reason the strategies below exist.
``none``
    No clamp at all. As in control_toolbox ≥ 5 the command uses the integral
    accumulated up to the previous tick and this tick's error is integrated
    *after* the command is formed (so ``none`` lags ``legacy`` with infinite
    clamps by one tick of ``i e dt``).
``back_calculation``
    After the command: ``i_term += dt (i e + (u_sat − u)/T_t)``; the difference
    between the clamped and the raw output bleeds the integral off while
    saturated. Inert unless a ``u_clamp`` is set.
``conditional_integration``
    After the command: integrate only if not (saturated and ``e·u > 0``), i.e.
    stop integrating while the integral would push further into saturation.

The i_clamp bounds only apply to ``legacy``; the other strategies rely on the
output clamp ``u_clamp_min/max`` (default ±inf), as control_toolbox does.
"""
from __future__ import annotations

import math

import numpy as np

from panda_bench_sim.panda import N_JOINTS

__all__ = ["Pid", "ANTIWINDUP_STRATEGIES"]

ANTIWINDUP_STRATEGIES: tuple[str, ...] = ("none", "legacy", "back_calculation", "conditional_integration")

_INF = math.inf


def _gain_vector(value, n: int, name: str) -> np.ndarray:
    """Broadcast a scalar or n-vector gain to a fresh float64 (n,) array, rejecting NaN/other shapes."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    elif arr.shape != (n,):
        raise ValueError(f"Pid: {name} must be a scalar or a {n}-vector, got shape {arr.shape}")
    else:
        arr = arr.copy()
    if np.isnan(arr).any():
        raise ValueError(f"Pid: {name} contains NaN")
    return arr


class Pid:
    """Vectorised PID ``u = clamp(p e + i_term + d ė, u_clamp)`` over ``n`` joints.

    Parameters are scalars or n-vectors. ``tracking_time_constant`` (T_t, only
    used by ``back_calculation``) defaults, per joint, to control_toolbox's
    rule: ``sqrt(d/i)`` when d ≠ 0 (Åström's ``sqrt(T_i T_d)``), else ``p/i``;
    joints with i = 0 never integrate, so their T_t is irrelevant.

    The returned command is a fresh array owned by the caller; the object's own
    state lives in preallocated buffers updated in place.
    """

    __slots__ = ("n", "p", "i", "d", "i_clamp_min", "i_clamp_max", "u_clamp_min", "u_clamp_max",
                 "antiwindup", "tracking_time_constant", "_inv_tt", "_has_i", "_clamp_u",
                 "_i_acc", "_e_prev", "_have_prev", "_p_term", "_i_term", "_d_term", "_u",
                 "_u_unsat", "_tmp", "_any_i")

    def __init__(self, p=0.0, i=0.0, d=0.0, *, n: int = N_JOINTS,
                 i_clamp_min=-_INF, i_clamp_max=_INF, u_clamp_min=-_INF, u_clamp_max=_INF,
                 antiwindup: str = "legacy", tracking_time_constant=0.0):
        if antiwindup not in ANTIWINDUP_STRATEGIES:
            raise ValueError(f"Pid: antiwindup must be one of {', '.join(ANTIWINDUP_STRATEGIES)}, got {antiwindup!r}")
        self.n = int(n)
        self.p = _gain_vector(p, n, "p")
        self.i = _gain_vector(i, n, "i")
        self.d = _gain_vector(d, n, "d")
        self.i_clamp_min = _gain_vector(i_clamp_min, n, "i_clamp_min")
        self.i_clamp_max = _gain_vector(i_clamp_max, n, "i_clamp_max")
        self.u_clamp_min = _gain_vector(u_clamp_min, n, "u_clamp_min")
        self.u_clamp_max = _gain_vector(u_clamp_max, n, "u_clamp_max")
        if (self.i_clamp_min > self.i_clamp_max).any():
            raise ValueError("Pid: i_clamp_min > i_clamp_max")
        if (self.u_clamp_min > self.u_clamp_max).any():
            raise ValueError("Pid: u_clamp_min > u_clamp_max")
        self.antiwindup = antiwindup
        self._has_i = self.i != 0.0
        self._any_i = bool(self._has_i.any())
        tt = _gain_vector(tracking_time_constant, n, "tracking_time_constant")
        if (tt < 0).any():
            raise ValueError("Pid: tracking_time_constant must be >= 0 (0 selects the default)")
        with np.errstate(divide="ignore", invalid="ignore"):
            default_tt = np.where(self.d != 0.0, np.sqrt(np.abs(self.d / self.i)), np.abs(self.p / self.i))
            tt = np.where(tt > 0.0, tt, default_tt)
            inv_tt = np.where(self._has_i & np.isfinite(tt) & (tt > 0), 1.0 / tt, 0.0)
        self.tracking_time_constant = tt
        self._inv_tt = inv_tt
        self._clamp_u = bool(np.isfinite(self.u_clamp_min).any() or np.isfinite(self.u_clamp_max).any())
        self._i_acc = np.zeros(n)
        self._e_prev = np.zeros(n)
        self._have_prev = False
        self._p_term = np.zeros(n)
        self._i_term = np.zeros(n)
        self._d_term = np.zeros(n)
        self._u = np.zeros(n)
        self._u_unsat = np.zeros(n)
        self._tmp = np.zeros(n)

    @classmethod
    def ros1(cls, p=0.0, i=0.0, d=0.0, *, i_clamp_min=0.0, i_clamp_max=0.0, n: int = N_JOINTS) -> "Pid":
        """A PID with ROS 1 ``control_toolbox::Pid`` defaults: legacy integral, i_clamp = 0, no output clamp.

        Exists so a faithful reproduction of ROS 1 effort_controllers is one
        call, including its trap: with the default clamp of 0 any ``i`` gain
        has no effect.
        """
        return cls(p, i, d, n=n, i_clamp_min=i_clamp_min, i_clamp_max=i_clamp_max, antiwindup="legacy")

    def reset(self) -> None:
        """Forget the integral, the previous error and the last terms (as on controller activation)."""
        self._i_acc.fill(0.0)
        self._e_prev.fill(0.0)
        self._have_prev = False
        self._p_term.fill(0.0)
        self._i_term.fill(0.0)
        self._d_term.fill(0.0)
        self._u.fill(0.0)
        self._u_unsat.fill(0.0)

    def copy_state_from(self, other: "Pid") -> None:
        """Take over ``other``'s integral, previous error and last terms: a re-tuned PID carries on
        where the old one was (control_toolbox's setGains keeps the integrator too)."""
        for name in ("_i_acc", "_e_prev", "_p_term", "_i_term", "_d_term", "_u", "_u_unsat"):
            np.copyto(getattr(self, name), getattr(other, name))
        self._have_prev = other._have_prev

    def compute(self, e: np.ndarray, dt: float, e_dot: np.ndarray | None = None) -> np.ndarray:
        """Command for error ``e`` after a period ``dt`` (s); ``e_dot`` if known, else a finite difference.

        The finite difference ``(e − e_prev)/dt`` is 0 on the first call after
        :meth:`reset` (there is no previous error to difference against); a step
        in ``e`` afterwards gives the one-tick derivative kick of ROS 1.
        ``dt == 0`` returns the previous command unchanged (control_toolbox);
        a negative ``dt`` is an error.
        """
        if not dt > 0.0:
            if dt == 0.0:
                return self._u.copy()
            raise ValueError(f"Pid.compute: dt must be positive, got {dt}")
        e = np.asarray(e, dtype=float)
        p_term, i_term, d_term, u, tmp = self._p_term, self._i_term, self._d_term, self._u, self._tmp

        np.multiply(self.p, e, out=p_term)
        if e_dot is not None:
            np.multiply(self.d, e_dot, out=d_term)
        elif self._have_prev:
            # ė ≈ (e − e_prev)/dt, then d_term = d ė
            np.subtract(e, self._e_prev, out=tmp)
            tmp *= self.d
            np.divide(tmp, dt, out=d_term)
        else:
            d_term.fill(0.0)
        self._e_prev[:] = e
        self._have_prev = True

        if not self._any_i:
            # No integral gain on any joint: the accumulator stays 0 whatever the strategy.
            np.add(p_term, d_term, out=u)
            if self._clamp_u:
                np.minimum(u, self.u_clamp_max, out=u)
                np.maximum(u, self.u_clamp_min, out=u)
            return u.copy()

        mode = self.antiwindup
        acc = self._i_acc
        if mode == "legacy":
            # ROS 1: integrate first, clamp only the contribution to the output.
            np.multiply(self.i, e, out=tmp)
            tmp *= dt
            acc += tmp
            np.minimum(acc, self.i_clamp_max, out=i_term)
            np.maximum(i_term, self.i_clamp_min, out=i_term)
        else:
            # control_toolbox >= 5: the command uses the integral up to the previous tick.
            i_term[:] = acc

        np.add(p_term, i_term, out=u)
        u += d_term
        u_unsat = self._u_unsat
        if self._clamp_u:
            u_unsat[:] = u
            np.minimum(u, self.u_clamp_max, out=u)
            np.maximum(u, self.u_clamp_min, out=u)
        elif mode != "legacy":
            mode = "none"  # never saturated: back_calculation and conditional_integration reduce to none

        if mode == "none":
            np.multiply(self.i, e, out=tmp)
            tmp *= dt
            acc += tmp
        elif mode == "back_calculation":
            # i_term += dt (i e + (u_sat − u_unsat)/T_t); _inv_tt is 0 where i == 0.
            np.subtract(u, u_unsat, out=tmp)
            tmp *= self._inv_tt
            tmp += self.i * e
            tmp *= dt
            acc += tmp
        elif mode == "conditional_integration":
            # Integrate unless saturated AND the error pushes the raw output further out.
            saturated = (u != u_unsat) & (e * u_unsat > 0.0)
            np.multiply(self.i, e, out=tmp)
            tmp *= dt
            tmp[saturated] = 0.0
            acc += tmp
        return u.copy()

    def terms(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of ``(p_term, i_term, d_term)`` that formed the last command (diagnostics)."""
        return self._p_term.copy(), self._i_term.copy(), self._d_term.copy()

    @property
    def command(self) -> np.ndarray:
        """Copy of the last (clamped) command."""
        return self._u.copy()

    @property
    def integral(self) -> np.ndarray:
        """Copy of the integral accumulator (gain applied; unclamped for ``legacy``)."""
        return self._i_acc.copy()
