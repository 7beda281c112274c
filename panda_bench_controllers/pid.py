"""One vectorised PID for all joints, with the integral semantics of ROS 1 and ros2 control_toolbox.

The three PID-based controllers (position, velocity and — through the benchmark
engine — any user PID) share this class so that "what the integral does when the
output saturates" is written once. Each gain may be a scalar or a per-joint
vector. The arithmetic is one compiled function, :func:`pid_update` (numba), over
the gains and state packed in two arrays (:attr:`Pid.gains`, :attr:`Pid.state`):
:meth:`Pid.compute` calls it, and so do the controllers' own compiled laws, so
both give the same bits.

Anti-windup strategies (docs/reference.md, Anti-windup), ``i_term`` being the integral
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

from panda_bench_sim.contract.compiled import njit
from panda_bench_sim.contract.panda import N_JOINTS

__all__ = ["Pid", "ANTIWINDUP_STRATEGIES", "pid_update"]

ANTIWINDUP_STRATEGIES: tuple[str, ...] = ("none", "legacy", "back_calculation", "conditional_integration")

_INF = math.inf

# Rows of Pid.block: the gains, the state, and one row of flags (as floats: one array to pass).
G_P, G_I, G_D, G_I_MIN, G_I_MAX, G_U_MIN, G_U_MAX, G_INV_TT = range(8)
S_I_ACC, S_E_PREV, S_P_TERM, S_I_TERM, S_D_TERM, S_U, S_U_UNSAT = range(8, 15)
FLAGS = 15  # [strategy code, output clamp set, any integral gain, previous error valid, 0, ...]
F_MODE, F_CLAMP_U, F_ANY_I, F_HAVE_PREV = range(4)
BLOCK_ROWS = 16
_MODE_CODE = {"none": 0, "legacy": 1, "back_calculation": 2, "conditional_integration": 3}


@njit(cache=True)
def pid_update(block, e, dt, e_dot, use_e_dot, out):
    """One PID step for every joint (``dt`` > 0): ``out`` = the clamped command; the state rows updated.

    ``block`` (16, n) rows: 0–7 the gains p, i, d, i_clamp_min, i_clamp_max, u_clamp_min, u_clamp_max,
    1/T_t; 8–14 the state: integral accumulator, previous error, p_term, i_term, d_term, command,
    unclamped command; 15 the flags: strategy code (none 0, legacy 1, back_calculation 2,
    conditional_integration 3), output clamp set, any integral gain, previous error valid. ``e_dot`` is
    used when ``use_e_dot``, else the finite difference of the error. Clamps keep NaN (as
    np.minimum/np.maximum do).
    """
    gains = block[0:8]
    state = block[8:15]
    mode = int(block[15, 0])
    clamp_u = block[15, 1] != 0.0
    any_i = block[15, 2] != 0.0
    have_prev = block[15, 3] != 0.0
    for j in range(e.shape[0]):
        ej = e[j]
        state[2, j] = gains[0, j] * ej
        if use_e_dot:
            state[4, j] = gains[2, j] * e_dot[j]
        elif have_prev:
            state[4, j] = ((ej - state[1, j]) * gains[2, j]) / dt  # d ė with ė ≈ (e − e_prev)/dt
        else:
            state[4, j] = 0.0
        state[1, j] = ej
        if not any_i:
            # No integral gain on any joint: the accumulator stays 0 whatever the strategy.
            u = state[2, j] + state[4, j]
            if clamp_u:
                u = gains[6, j] if u > gains[6, j] else u
                u = gains[5, j] if u < gains[5, j] else u
            state[5, j] = u
            out[j] = u
            continue
        if mode == 1:
            # ROS 1: integrate first, clamp only the contribution to the output.
            state[0, j] += (gains[1, j] * ej) * dt
            it = state[0, j]
            it = gains[4, j] if it > gains[4, j] else it
            it = gains[3, j] if it < gains[3, j] else it
        else:
            # control_toolbox >= 5: the command uses the integral up to the previous tick.
            it = state[0, j]
        state[3, j] = it
        u = (state[2, j] + it) + state[4, j]
        m = mode
        if clamp_u:
            state[6, j] = u
            u = gains[6, j] if u > gains[6, j] else u
            u = gains[5, j] if u < gains[5, j] else u
        elif m != 1:
            m = 0  # never saturated: back_calculation and conditional_integration reduce to none
        state[5, j] = u
        if m == 0:
            state[0, j] += (gains[1, j] * ej) * dt
        elif m == 2:
            # i_term += dt (i e + (u_sat − u_unsat)/T_t); 1/T_t is 0 where i == 0.
            state[0, j] += ((u - state[6, j]) * gains[7, j] + gains[1, j] * ej) * dt
        elif m == 3:
            # Integrate unless saturated AND the error pushes the raw output further out.
            if not (u != state[6, j] and ej * state[6, j] > 0.0):
                state[0, j] += (gains[1, j] * ej) * dt
        out[j] = u
    block[15, 3] = 1.0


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
    state lives in one preallocated array updated in place, :attr:`block` (rows documented
    at :func:`pid_update`; ``block=`` gives it a caller's buffer of shape (16, n)); the named
    attributes (``p``, ``_i_acc``, ...) are views of its rows.
    """

    __slots__ = ("n", "p", "i", "d", "i_clamp_min", "i_clamp_max", "u_clamp_min", "u_clamp_max",
                 "antiwindup", "tracking_time_constant", "_inv_tt", "_has_i", "_clamp_u",
                 "_i_acc", "_e_prev", "_p_term", "_i_term", "_d_term", "_u",
                 "_u_unsat", "_any_i", "block", "_no_e_dot")

    def __init__(self, p=0.0, i=0.0, d=0.0, *, n: int = N_JOINTS,
                 i_clamp_min=-_INF, i_clamp_max=_INF, u_clamp_min=-_INF, u_clamp_max=_INF,
                 antiwindup: str = "legacy", tracking_time_constant=0.0, block: np.ndarray | None = None):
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
        if block is None:
            block = np.zeros((BLOCK_ROWS, n))
        elif block.shape != (BLOCK_ROWS, n) or block.dtype != np.float64 or not block.flags.c_contiguous:
            raise ValueError(f"Pid: block must be a C-contiguous float64 array of shape ({BLOCK_ROWS}, {n})")
        self.block = g = block
        g[:S_I_ACC] = (self.p, self.i, self.d, self.i_clamp_min, self.i_clamp_max, self.u_clamp_min,
                       self.u_clamp_max, inv_tt)
        self.p, self.i, self.d = g[G_P], g[G_I], g[G_D]
        self.i_clamp_min, self.i_clamp_max, self.u_clamp_min, self.u_clamp_max = g[G_I_MIN:G_U_MAX + 1]
        self._inv_tt = g[G_INV_TT]
        (self._i_acc, self._e_prev, self._p_term, self._i_term, self._d_term, self._u,
         self._u_unsat) = g[S_I_ACC:FLAGS]
        g[S_I_ACC:] = 0.0
        g[FLAGS, :4] = (_MODE_CODE[antiwindup], self._clamp_u, self._any_i, 0.0)
        self._no_e_dot = np.zeros(n)

    @classmethod
    def ros1(cls, p=0.0, i=0.0, d=0.0, *, i_clamp_min=0.0, i_clamp_max=0.0, n: int = N_JOINTS) -> "Pid":
        """A PID with ROS 1 ``control_toolbox::Pid`` defaults: legacy integral, i_clamp = 0, no output clamp.

        Exists so a faithful reproduction of ROS 1 effort_controllers is one
        call, including its trap: with the default clamp of 0 any ``i`` gain
        has no effect.
        """
        return cls(p, i, d, n=n, i_clamp_min=i_clamp_min, i_clamp_max=i_clamp_max, antiwindup="legacy")

    @property
    def _have_prev(self) -> bool:
        """A previous error exists (the finite-difference derivative is defined)."""
        return bool(self.block[FLAGS, F_HAVE_PREV])

    def reset(self) -> None:
        """Forget the integral, the previous error and the last terms (as on controller activation)."""
        self.block[S_I_ACC:FLAGS] = 0.0
        self.block[FLAGS, F_HAVE_PREV] = 0.0

    def copy_state_from(self, other: "Pid") -> None:
        """Take over ``other``'s integral, previous error and last terms: a re-tuned PID carries on
        where the old one was (control_toolbox's setGains keeps the integrator too)."""
        self.block[S_I_ACC:FLAGS] = other.block[S_I_ACC:FLAGS]
        self.block[FLAGS, F_HAVE_PREV] = other.block[FLAGS, F_HAVE_PREV]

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
        out = np.empty(self.n)
        if e_dot is None:
            pid_update(self.block, e, float(dt), self._no_e_dot, False, out)
        else:
            pid_update(self.block, e, float(dt), np.asarray(e_dot, dtype=float), True, out)
        return out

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
