"""Model Reference Adaptive Controller, decentralised, as in the AIC paper's reference code
(docs/reference.md, MRAC)."""
from __future__ import annotations

import math

import numpy as np
from numba.extending import register_jitable

from panda_bench_sim.contract.compiled import njit
from panda_bench_sim.contract.panda import N_JOINTS
from panda_bench_sim.contract.trajectory import sample_into

from .base import NONNEG, PERIOD, POSITIVE, Controller, ParamSpec, joint_vector, law_work, per_joint

__all__ = ["ModelReferenceAdaptiveController", "mrac_signals", "mrac_law", "K1_SUMS"]


K1_SUMS = ("position_quirk", "velocity")


@register_jitable
def mrac_signals(q, qd, q_r, x, p2, p3, alpha1, alpha2, h):
    """The linear part of an MRAC tick, literally: returns ``(q_e, f, x_new)``.

    ``q_e = p2 (q_r − q) + p3 (0 − q̇)``; ``f = α1 q_e + α2 x`` with the x of
    BEFORE this tick; ``x_new = x + h q_e``. Arrays or scalars (numpy in Python,
    one joint at a time inside :func:`mrac_tick`).
    """
    q_e = p2 * (q_r - q) + p3 * (0.0 - qd)
    f = alpha1 * q_e + alpha2 * x
    x_new = x + h * q_e
    return q_e, f, x_new


# The work array (rows of n joints, one argument of the compiled calls; base.Controller.compiled_law):
# the run state (RUN_STATE), then the parameter rows. Flattened, the diagnostics are one contiguous
# run, state_values() as it is: the rows Q_E ... Q0_DIAG and the three norms. Matrices are n rows each.
_N = N_JOINTS
Q_E, F, X, K0_DIAG, K1_DIAG, Q0_DIAG, NORMS = range(7)  # NORMS: ‖K0‖, ‖K1‖, ‖Q0‖ (Frobenius) in columns 0-2
DIAGNOSTICS = slice(0, NORMS * _N + 3)                   # of the flattened work array
S_Q, S_QD, S_QR = (7 + k * _N for k in range(3))         # Σ_{j<k} on entry to tick k, Σ_{j≤k} after it
K0, K1, Q0 = (7 + k * _N for k in range(3, 6))           # the gains of the last tick
TAU = 7 + 6 * _N
REF = TAU + 1                                            # rows REF..REF+2: q_r, q̇_d, q̈_d (scratch)
N_STATE_ROWS = REF + 3
# Parameter rows (per joint; scalars repeated on every joint). quirk: 1.0 for k1_sum = position_quirk,
# 0.0 for velocity.
PARAMETER_ROWS = ("alpha1", "alpha2", "e01", "e02", "e11", "e12", "f01", "f02", "p2", "p3", "period", "quirk")
ALPHA1, ALPHA2, E01, E02, E11, E12, F01, F02, P2, P3, H, QUIRK = range(N_STATE_ROWS, N_STATE_ROWS + 12)


@njit(cache=True)
def mrac_tick(t, q, qd, coef, ktimes, work):
    """One MRAC tick on ``work`` (laid out above): the class docstring's steps, element by element.

    τ of this tick is ``work[TAU]``.
    """
    n = q.shape[0]
    sample_into(coef, ktimes, t, work[REF:REF + 3].reshape(3 * n))
    quirk = work[QUIRK, 0] != 0.0
    for i in range(n):
        q_e, f, x_new = mrac_signals(q[i], qd[i], work[REF, i], work[X, i], work[P2, i], work[P3, i],
                                     work[ALPHA1, i], work[ALPHA2, i], work[H, i])
        work[Q_E, i], work[F, i], work[X, i] = q_e, f, x_new
    sq0 = sq1 = sq2 = 0.0
    for i in range(n):
        q_e = work[Q_E, i]
        e01, e02, e11, e12 = work[E01, i], work[E02, i], work[E11, i], work[E12, i]
        f01, f02 = work[F01, i], work[F02, i]
        acc = 0.0
        for j in range(n):
            q_j, qd_j, qr_j = q[j], qd[j], work[REF, j]
            s_q = work[S_Q + i, j]
            s_q_new = s_q + q_e * q_j
            k0 = e01 * q_e * q_j + e02 * s_q
            if quirk:
                k1 = e11 * q_e * qd_j + e12 * s_q_new   # Σ_{j≤k} q_e qᵀ: the reference code's sum
            else:
                k1 = e11 * q_e * qd_j + e12 * work[S_QD + i, j]
            k0r = f01 * q_e * qr_j + f02 * work[S_QR + i, j]
            acc += k0 * q_j + k1 * qd_j + k0r * qr_j
            work[K0 + i, j], work[K1 + i, j], work[Q0 + i, j] = k0, k1, k0r
            sq0 += k0 * k0
            sq1 += k1 * k1
            sq2 += k0r * k0r
            work[S_Q + i, j] = s_q_new
            work[S_QD + i, j] += q_e * qd_j
            work[S_QR + i, j] += q_e * qr_j
        work[TAU, i] = acc + work[F, i]
        work[K0_DIAG, i], work[K1_DIAG, i], work[Q0_DIAG, i] = work[K0 + i, i], work[K1 + i, i], work[Q0 + i, i]
    work[NORMS, 0], work[NORMS, 1], work[NORMS, 2] = math.sqrt(sq0), math.sqrt(sq1), math.sqrt(sq2)


@njit(cache=True)
def mrac_law(t, q, qd, coef, ktimes, work):
    """The compiled law (:meth:`Controller.compiled_law`): :func:`mrac_tick`, τ as a fresh array."""
    mrac_tick(t, q, qd, coef, ktimes, work)
    return work[TAU].copy()


class ModelReferenceAdaptiveController(Controller):
    """Decentralised MRAC of the AIC paper's reference code, docs/reference.md, MRAC.

    Reference model q̈_m + 2ζω q̇_m + ω² q_m = ω² q_r enters only through
    p2 = 1/(2ω²) and p3 = 1/(4ζω) + 1/(4ζω³). q_r = reference position, q̇_r = 0.
    Tick k, in this order (x, S_q, S_q̇, S_qr hold ticks 0…k−1 on entry)::

        q_e = p2 (q_r − q) + p3 (0 − q̇)
        f   = α1 q_e + α2 x                     # x before this tick's update
        x  ← x + h q_e
        K0  = E01 (q_e qᵀ)  + E02 S_q           # S_q = Σ_{j<k} q_e qᵀ
        K1  = E11 (q_e q̇ᵀ) + E12 S_q⁺           # "position_quirk": S_q⁺ = S_q + q_e qᵀ, INCLUDING tick k
            = E11 (q_e q̇ᵀ) + E12 S_q̇            # "velocity": S_q̇ = Σ_{j<k} q_e q̇ᵀ (excluding, like S_q)
        Q0  = F01 (q_e q_rᵀ) + F02 S_qr          # S_qr = Σ_{j<k} q_e q_rᵀ
        τ   = K0 q + K1 q̇ + Q0 q_r + f
        S_q ← S_q + q_e qᵀ,  S_q̇ ← S_q̇ + q_e q̇ᵀ,  S_qr ← S_qr + q_e q_rᵀ   # now Σ_{j≤k}

    The sums are plain sums over ticks (no h). E.., F.. are diagonal: row i of
    K0 is e01_i q_e,i qᵀ + e02_i (S_q)_i, and so on; τ_i = Σ_j (K0_ij q_j +
    K1_ij q̇_j + Q0_ij q_r,j) + f_i, summed over j in order.

    Hot path: one compiled call per tick (:func:`mrac_tick`, numba; :func:`mrac_law`
    for the engine's compiled tick) samples the reference and evaluates these
    steps element by element (:func:`mrac_signals` for the linear part) in the
    rows of one work array (``RUN_STATE`` is its state part: x, the three sums,
    the last gains and the diagnostics, so a live gain change keeps the
    adaptation). The tick also writes the diagnostics (q_e, f, x, the diagonals
    and Frobenius norms of K0, K1, Q0), so :meth:`state_values` is a copy and
    :meth:`gains` returns the matrices the tick used.
    """

    name = "mrac"
    COMMAND_INTERFACE = "position"
    PARAMETERS = {
        "alpha1": ParamSpec(joint_vector(40, 200, 40, 200, 200, 200, 40),
                            "α1: weight of q_e in the auxiliary signal f", NONNEG),
        "alpha2": ParamSpec(joint_vector(4.0), "α2: weight of the integral x of q_e in f", NONNEG),
        "e01": ParamSpec(joint_vector(20, 40, 20, 40, 20, 40, 20), "proportional adaptation rate of K0", NONNEG),
        "e02": ParamSpec(joint_vector(2, 4, 2, 4, 2, 4, 2), "summed adaptation rate of K0", NONNEG),
        "e11": ParamSpec(joint_vector(10, 20, 10, 20, 10, 20, 10), "proportional adaptation rate of K1", NONNEG),
        "e12": ParamSpec(joint_vector(1, 2, 1, 2, 1, 2, 1), "summed adaptation rate of K1", NONNEG),
        "f01": ParamSpec(joint_vector(10, 10, 10, 10, 50, 50, 50), "proportional adaptation rate of Q0", NONNEG),
        "f02": ParamSpec(joint_vector(1.0), "summed adaptation rate of Q0", NONNEG),
        "omega": ParamSpec(2.0, "reference model natural frequency ω, rad/s", POSITIVE),
        "zeta": ParamSpec(1.0, "reference model damping ratio ζ", POSITIVE),
        "period": ParamSpec(0.001, "integration step h of x, s (fixed, as in the reference code)", PERIOD),
        "k1_sum": ParamSpec("position_quirk", "sum in K1: position_quirk (reference code: Σ q_e qᵀ including "
                            "this tick) or velocity (textbook: Σ_{j<k} q_e q̇ᵀ)", K1_SUMS),
    }

    RUN_STATE = ("_state",)

    def _on_configure(self, v: dict) -> None:
        w, z = v["omega"], v["zeta"]
        self._period = v["period"]
        self.p2 = 1.0 / (2.0 * w**2)
        self.p3 = 1.0 / (4.0 * z * w) + 1.0 / (4.0 * z * w**3)
        values = dict(v, p2=self.p2, p3=self.p3, quirk=1.0 if v["k1_sum"] == "position_quirk" else 0.0)
        work, self._state = law_work(N_STATE_ROWS, PARAMETER_ROWS, values)
        self._work = work
        self._diagnostics = work.reshape(-1)[DIAGNOSTICS]
        self._tau = work[TAU]

    q_e = property(lambda self: self._work[Q_E].copy(), doc="weighted error q_e of the last tick")
    f = property(lambda self: self._work[F].copy(), doc="auxiliary signal f of the last tick")
    x = property(lambda self: self._work[X].copy(), doc="integral x of q_e, after the last tick")

    def _on_activate(self, t, q, qd) -> None:
        self._state.fill(0.0)

    def compiled_law(self):
        coef, ktimes, _ = self._reference_arrays()
        return mrac_law, (coef, ktimes, self._work)

    def _compute(self, t, q, qd):
        # mrac_law's arithmetic; from Python, the copy is cheaper outside the compiled call.
        coef, ktimes, _ = self._reference_arrays()
        mrac_tick(t, q, qd, coef, ktimes, self._work)
        return self._tau.copy()

    def gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(K0, K1, Q0)`` of the last update: the matrices its τ was computed with (diagnostics, tests)."""
        return tuple(self._work[row:row + N_JOINTS].copy() for row in (K0, K1, Q0))

    def _labels(self) -> list[str]:
        # The order of the work array's diagnostics run (rows Q_E ... Q0_DIAG, then the norms).
        return (per_joint("q_e") + per_joint("f") + per_joint("x") + per_joint("K0_diag")
                + per_joint("K1_diag") + per_joint("Q0_diag") + ["K0_norm", "K1_norm", "Q0_norm"])

    def state_values(self) -> np.ndarray:
        return self._diagnostics.copy()
