"""Model Reference Adaptive Controller, decentralised, as in the AIC paper's reference code (REFERENCE.md §7)."""
from __future__ import annotations

import numpy as np

from panda_bench_sim.panda import N_JOINTS

from .base import NONNEG, PERIOD, POSITIVE, Controller, ParamSpec, compile_linear, joint_vector, per_joint

__all__ = ["ModelReferenceAdaptiveController", "mrac_signals", "K1_SUMS"]


K1_SUMS = ("position_quirk", "velocity")


def mrac_signals(q, qd, q_r, x, *, p2, p3, alpha1, alpha2, h):
    """The linear part of an MRAC tick, literally: returns ``(q_e, f, x_new)``.

    ``q_e = p2 (q_r − q) + p3 (0 − q̇)``; ``f = α1 q_e + α2 x`` with the x of
    BEFORE this tick; ``x_new = x + h q_e``.
    """
    q_e = p2 * (q_r - q) + p3 * (0.0 - qd)
    f = alpha1 * q_e + alpha2 * x
    x_new = x + h * q_e
    return q_e, f, x_new


class ModelReferenceAdaptiveController(Controller):
    """Decentralised MRAC of the AIC paper's reference code, REFERENCE.md §7.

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

    The sums are plain sums over ticks (no h). E.., F.. are diagonal, applied
    as elementwise row scalings. How the hot path computes this:

    * ``(q_e, f, x_new)`` is linear in ``v = [q, q̇, q_r, x]``: :func:`mrac_signals`
      is compiled once into a (21, 28) matrix.
    * The three sums live side by side in one (7, 21) array
      ``U = [S_q | S_v | S_qr]`` (S_v = S_q̇, or a second copy of S_q for
      the quirk) and the signals in ``w = [q; q̇; q_r]``; τ is evaluated
      without forming K0/K1/Q0, using (q_e vᵀ) v = q_e (v·v)::

          τ = (G ⊙ U) w + q_e ⊙ (e01 |q|² + e11 |q̇|² + f01 |q_r|² [+ e12 (q·q̇)]) + f

      with G = [e02 | e12 | f02] the blocks' row scalings and the bracket
      the quirk's tick-k term of S_q⁺ q̇.

    :meth:`gains` forms K0, K1, Q0 explicitly (diagnostics, tests).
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

    RUN_STATE = ("_v", "_sig", "_w2", "_U", "_P")

    def _on_configure(self, v: dict) -> None:
        h, w, z = v["period"], v["omega"], v["zeta"]
        n = N_JOINTS
        self._period = h
        self.p2 = 1.0 / (2.0 * w**2)
        self.p3 = 1.0 / (4.0 * z * w) + 1.0 / (4.0 * z * w**3)
        self._quirk = v["k1_sum"] == "position_quirk"
        self._e01, self._e02, self._e11, self._e12 = v["e01"], v["e02"], v["e11"], v["e12"]
        self._f01, self._f02 = v["f01"], v["f02"]
        sig = dict(p2=self.p2, p3=self.p3, alpha1=v["alpha1"], alpha2=v["alpha2"], h=h)
        self._L = compile_linear(lambda *z: mrac_signals(*z, **sig), 4)
        ones = np.ones(n)
        # G (7, 21): row scalings E02, E12, F02 of the three sum blocks of U.
        self._G = np.hstack([np.outer(g, ones) for g in (self._e02, self._e12, self._f02)])
        # H (7, 28): H [w ⊙ w; q ⊙ q̇] = e01 |q|² + e11 |q̇|² + f01 |q_r|² (+ e12 q·q̇ for the quirk).
        blocks = [self._e01, self._e11, self._f01, self._e12 if self._quirk else 0.0 * ones]
        self._H = np.hstack([np.outer(g, ones) for g in blocks])
        self._v = np.zeros(4 * n)        # [q, q̇, q_r, x]; w = v[:21]
        self._sig = np.zeros(3 * n)      # [q_e, f, x_new]
        self._w2 = np.zeros(4 * n)       # [w ⊙ w, q ⊙ q̇]
        self._U = np.zeros((n, 3 * n))   # [S_q | S_v | S_qr], Σ_{j<k} on entry to a tick
        self._P = np.zeros((n, 3 * n))   # this tick's products q_e [q; v; q_r]ᵀ
        self._GU = np.zeros((n, 3 * n))
        self._tmp = np.zeros(n)
        # Persistent views into the buffers (creating a view costs as much as a small ufunc).
        vv, sg = self._v, self._sig
        self._vq, self._vqd, self._vqr, self._vx, self._w = vv[:n], vv[n:2 * n], vv[2 * n:3 * n], vv[3 * n:], vv[:3 * n]
        self._qe, self._f, self._x_new = sg[:n], sg[n:2 * n], sg[2 * n:]
        self._qe_col = sg[:n].reshape(n, 1)
        self._w2a, self._w2b = self._w2[:3 * n], self._w2[3 * n:]
        self._P_q, self._P_v = self._P[:, :n], self._P[:, n:2 * n]

    q_e = property(lambda self: self._sig[:N_JOINTS].copy(), doc="weighted error q_e of the last tick")
    f = property(lambda self: self._sig[N_JOINTS:2 * N_JOINTS].copy(), doc="auxiliary signal f of the last tick")
    x = property(lambda self: self._v[3 * N_JOINTS:].copy(), doc="integral x of q_e, after the last tick")

    def _on_activate(self, t, q, qd) -> None:
        for a in (self._v, self._sig, self._w2, self._U, self._P):
            a.fill(0.0)

    def _compute(self, t, q, qd):
        q_r, _, _, _ = self._position_goal(t)
        U, P, tmp, w = self._U, self._P, self._tmp, self._w
        self._vq[:] = q
        self._vqd[:] = qd
        self._vqr[:] = q_r
        # [q_e, f, x_new] = mrac_signals(q, q̇, q_r, x): f uses x BEFORE this tick's update ...
        self._L.dot(self._v, out=self._sig)
        # ... then x ← x + h q_e
        self._vx[:] = self._x_new
        # Summed parts with Σ_{j<k} (U not yet updated): e02 S_q q + e12 S_v q̇ + f02 S_qr q_r
        np.multiply(self._G, U, out=self._GU)
        tau = self._GU.dot(w)
        # Proportional parts: (E01 q_e qᵀ) q + (E11 q_e q̇ᵀ) q̇ + (F01 q_e q_rᵀ) q_r [+ quirk tick-k term]
        np.multiply(w, w, out=self._w2a)
        np.multiply(q, qd, out=self._w2b)
        self._H.dot(self._w2, out=tmp)
        tmp *= self._qe
        tau += tmp
        tau += self._f
        # Now include tick k in the sums: U += q_e [q; v; q_r]ᵀ with v = q (quirk) or q̇ (velocity).
        np.multiply(self._qe_col, w, out=P)
        if self._quirk:
            self._P_v[...] = self._P_q
        U += P
        return tau

    def gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(K0, K1, Q0)`` of the last update, formed explicitly (diagnostics, tests).

        After :meth:`update` the sums already include tick k, so the tick-k
        products ``P`` are subtracted to recover Σ_{j<k}.
        """
        n = N_JOINTS
        P, U, qe, w = self._P, self._U, self.q_e, self._v
        e01, e02, e11, e12 = (a[:, None] for a in (self._e01, self._e02, self._e11, self._e12))
        f01, f02 = self._f01[:, None], self._f02[:, None]
        P_q, P_qd, P_qr = np.outer(qe, w[:n]), np.outer(qe, w[n:2 * n]), np.outer(qe, w[2 * n:3 * n])
        K0 = e01 * P_q + e02 * (U[:, :n] - P[:, :n])
        if self._quirk:
            K1 = e11 * P_qd + e12 * U[:, :n]                      # Σ_{j≤k} q_e qᵀ
        else:
            K1 = e11 * P_qd + e12 * (U[:, n:2 * n] - P[:, n:2 * n])  # Σ_{j<k} q_e q̇ᵀ
        Q0 = f01 * P_qr + f02 * (U[:, 2 * n:] - P[:, 2 * n:])
        return K0, K1, Q0

    def _labels(self) -> list[str]:
        return (per_joint("q_e") + per_joint("f") + per_joint("x") + per_joint("K0_diag")
                + per_joint("K1_diag") + per_joint("Q0_diag") + ["K0_norm", "K1_norm", "Q0_norm"])

    def state_values(self) -> np.ndarray:
        K0, K1, Q0 = self.gains()
        return np.concatenate((self.q_e, self.f, self.x, np.diag(K0), np.diag(K1), np.diag(Q0),
                               [np.linalg.norm(K0), np.linalg.norm(K1), np.linalg.norm(Q0)]))
