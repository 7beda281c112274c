"""Active Inference Controller (Pezzato, Ferrari, Hernández Corbato, RA-L 2020), REFERENCE.md §6."""
from __future__ import annotations

import numpy as np
from numba import njit
from numba.extending import register_jitable

from panda_bench_sim.panda import N_JOINTS

from .base import NO_MODEL, NONNEG, PERIOD, POSITIVE, Controller, ParamSpec, check_measurement, joint_vector, per_joint
from .trajectory import sample_into

__all__ = ["ActiveInferenceController", "aic_step", "aic_errors"]


@register_jitable
def aic_errors(mu, mu_p, mu_pp, q, qd, mu_d, beta=1.0):
    """``(q − μ, q̇ − μ', μ' + β(μ − μ_d), μ'' + β μ')``: the sensory and state prediction errors.

    Arrays or scalars (numpy in Python, scalars inside the compiled tick).
    """
    e_q = q - mu                      # sensory prediction error, position
    e_qd = qd - mu_p                  # sensory prediction error, velocity
    e_mu = mu_p + beta * (mu - mu_d)  # state prediction error, first order: μ' − f(μ)
    e_mud = mu_pp + beta * mu_p       # state prediction error, second order: μ'' − (∂f/∂μ) μ'
    return e_q, e_qd, e_mu, e_mud


@register_jitable
def aic_step(mu, mu_p, mu_pp, u, q, qd, mu_d, sigma_q, sigma_qdot, sigma_mu, sigma_mudot, k_mu, k_a, h,
             beta=1.0):
    """One AIC tick written literally from REFERENCE.md §6; returns the new ``(μ, μ', μ'', u)``.

    The single statement of the law: vectorised over joints when called from Python with arrays,
    and the per-joint arithmetic of the compiled tick (:func:`aic_tick`), which calls it with
    scalars. All right-hand sides use the old beliefs, then explicit Euler; the action uses the new
    μ, μ'.

    ``beta`` is the attractor rate of the generative model (see the class
    docstring); ``beta = 1`` is the reference code exactly.
    """
    e_q, e_qd, e_mu, e_mud = aic_errors(mu, mu_p, mu_pp, q, qd, mu_d, beta)
    d_mu = mu_p - k_mu * (-e_q / sigma_q + beta * e_mu / sigma_mu)
    d_mu_p = mu_pp - k_mu * (-e_qd / sigma_qdot + e_mu / sigma_mu + beta * e_mud / sigma_mudot)
    d_mu_pp = -k_mu * e_mud / sigma_mudot
    mu = mu + h * d_mu
    mu_p = mu_p + h * d_mu_p
    mu_pp = mu_pp + h * d_mu_pp
    u = u - h * k_a * ((qd - mu_p) / sigma_qdot + (q - mu) / sigma_q)
    return mu, mu_p, mu_pp, u


# One float64 buffer per controller: the run state (beliefs, action, diagnostics; RUN_STATE), then the
# parameter rows. One array argument for the compiled tick: numba's dispatch costs about 50 ns per array.
# [FREE_ENERGY, END_DIAGNOSTICS) is state_values() as it is; F and the prediction errors are those of
# the beliefs before the last step, μ, μ', μ'', u after it.
_N = N_JOINTS
FREE_ENERGY = 0
MU, MU_P, MU_PP, MU_D, E_Q, E_QDOT, U = (1 + k * _N for k in range(7))
END_DIAGNOSTICS = 1 + 7 * _N
E_MU, E_MUDOT = END_DIAGNOSTICS, END_DIAGNOSTICS + _N
REF = END_DIAGNOSTICS + 2 * _N  # scratch: [q_d | q̇_d | q̈_d] of the reference at this tick
N_STATE = REF + 3 * _N
# Parameter rows (per joint; scalars repeated on every joint), each at N_STATE + row·n.
PARAMETER_ROWS = ("sigma_q", "sigma_qdot", "sigma_mu", "sigma_mudot", "beta", "k_mu", "k_a", "period")
SIGMA_Q, SIGMA_QDOT, SIGMA_MU, SIGMA_MUDOT, BETA, K_MU, K_A, H = (N_STATE + k * _N for k in range(8))
N_BUFFER = N_STATE + len(PARAMETER_ROWS) * _N


@njit(cache=True)
def aic_tick(buf, coef, ktimes, t, q, qd):
    """One AIC tick: sample μ_d, record F and the errors of the old beliefs, step μ, μ', μ'', u in ``buf``.

    ``buf`` is the buffer laid out above; τ of this tick is ``buf[U:U + n]``.
    """
    n = q.shape[0]
    sample_into(coef, ktimes, t, buf[REF:REF + 3 * n])
    free_energy = 0.0
    for j in range(n):
        mu, mu_p, mu_pp, u = buf[MU + j], buf[MU_P + j], buf[MU_PP + j], buf[U + j]
        mu_d, beta = buf[REF + j], buf[BETA + j]
        s_q, s_qd, s_mu, s_mud = buf[SIGMA_Q + j], buf[SIGMA_QDOT + j], buf[SIGMA_MU + j], buf[SIGMA_MUDOT + j]
        e_q, e_qd, e_mu, e_mud = aic_errors(mu, mu_p, mu_pp, q[j], qd[j], mu_d, beta)
        free_energy += e_q * e_q / s_q + e_qd * e_qd / s_qd + e_mu * e_mu / s_mu + e_mud * e_mud / s_mud
        mu, mu_p, mu_pp, u = aic_step(mu, mu_p, mu_pp, u, q[j], qd[j], mu_d, s_q, s_qd, s_mu, s_mud,
                                      buf[K_MU + j], buf[K_A + j], buf[H + j], beta)
        buf[MU + j], buf[MU_P + j], buf[MU_PP + j], buf[U + j] = mu, mu_p, mu_pp, u
        buf[MU_D + j], buf[E_Q + j], buf[E_QDOT + j], buf[E_MU + j], buf[E_MUDOT + j] = mu_d, e_q, e_qd, e_mu, e_mud
    buf[FREE_ENERGY] = free_energy


@njit(cache=True)
def aic_law(t, q, qd, coef, ktimes, work, model):
    """:func:`aic_tick` in the signature of Controller.compiled_law: ``work`` is the buffer as one row."""
    buf = work[0]
    aic_tick(buf, coef, ktimes, t, q, qd)
    return buf[U:U + q.shape[0]].copy()


class ActiveInferenceController(Controller):
    """Active Inference Controller (Pezzato, Ferrari, Hernández Corbato, RA-L 2020), REFERENCE.md §6.

    Beliefs μ, μ', μ'' descend the free energy; the action descends it through
    the sensory errors. Per tick, with ``h = period`` (fixed, as in the
    reference code — the node and the engine guarantee the rate), all
    right-hand sides use the old beliefs, then explicit Euler::

        μ̇   = μ'  − k_μ [ −(q − μ)/σ_q + β e_μ/σ_μ ]
        μ̇'  = μ'' − k_μ [ −(q̇ − μ')/σ_q' + e_μ/σ_μ + β e_μ'/σ_μ' ]
        μ̇'' = −k_μ e_μ'/σ_μ'
        μ += h μ̇,  μ' += h μ̇',  μ'' += h μ̇''
        u  ← u − h k_a [ (q̇ − μ')/σ_q' + (q − μ)/σ_q ]      (new μ, μ')

    with the state prediction errors e_μ = μ' + β(μ − μ_d), e_μ' = μ'' + β μ'.
    τ = u; μ_d is the sampled reference position (or the command / hold pose).
    Activation sets μ = q, μ' = q̇, μ'' = 0, u = 0.

    Attractor rate β (``beta``, 1/s, per joint). The reference code's
    generative model is the attractor f(μ) = μ_d − μ, a fixed unit rate: with
    fast perception the loop approaches q̇ ≈ −(q − μ_d), a 1 s time constant
    whatever σ, k_μ, k_a (a 2 rad step is still 2·e⁻⁴ ≈ 0.037 rad away after
    4 s). ``beta`` generalises the prior to f(μ) = β(μ_d − μ). In generalised
    coordinates the model predicts μ' = f(μ) and μ'' = (∂f/∂μ) μ' = −β μ', so

        F = |q − μ|²/σ_q + |q̇ − μ'|²/σ_q' + |μ' + β(μ − μ_d)|²/σ_μ + |μ'' + β μ'|²/σ_μ'

    and (½ of) its gradient, which the updates above descend, is::

        ∂F/∂μ   = −(q − μ)/σ_q + β e_μ/σ_μ
        ∂F/∂μ'  = −(q̇ − μ')/σ_q' + e_μ/σ_μ + β e_μ'/σ_μ'
        ∂F/∂μ'' = e_μ'/σ_μ'

    The action's gradient (through the sensory errors only) does not involve
    β. ``beta = 1`` is the reference code exactly (REFERENCE.md §6).

    Hot path: one compiled call per tick (:func:`aic_tick`, numba) samples the reference, evaluates
    :func:`aic_step` joint by joint and keeps beliefs, action and diagnostics in one run-state vector
    (``RUN_STATE``), so a live gain change keeps the beliefs.

    Diagnostics: the free energy F (no ½, as published) and the prediction
    errors are those of the beliefs *before* this tick's step — the quantity
    this tick descends. The tick writes them, so :meth:`state_values` is a copy.
    """

    name = "aic"
    COMMAND_INTERFACE = "position"
    PARAMETERS = {
        "sigma_q": ParamSpec(joint_vector(1.0), "variance σ_q of the position sensory prediction error", POSITIVE),
        "sigma_qdot": ParamSpec(joint_vector(1.0), "variance σ_q' of the velocity sensory prediction error", POSITIVE),
        "sigma_mu": ParamSpec(joint_vector(5.0), "variance σ_μ of the first-order state prediction error", POSITIVE),
        "sigma_mudot": ParamSpec(joint_vector(10.0), "variance σ_μ' of the second-order state prediction error",
                                 POSITIVE),
        "k_mu": ParamSpec(11.67, "belief update (perception) learning rate k_μ", NONNEG),
        "k_a": ParamSpec(700.0, "action learning rate k_a (Gazebo reference code; real robot 200)", NONNEG),
        "period": ParamSpec(0.001, "integration step h, s (fixed, as in the reference code)", PERIOD),
        "beta": ParamSpec(joint_vector(1.0), "attractor rate β of the generative model f(μ) = β(μ_d − μ), 1/s "
                          "(1 = reference code)", POSITIVE),
    }

    RUN_STATE = ("_st",)

    def _on_configure(self, v: dict) -> None:
        self._period = v["period"]
        self._buf = np.zeros(N_BUFFER)
        self._st = self._buf[:N_STATE]  # RUN_STATE: a view, restored in place by set_parameters
        rows = self._buf[N_STATE:].reshape(len(PARAMETER_ROWS), N_JOINTS)
        for row, key in zip(rows, PARAMETER_ROWS):
            row[:] = v[key]
        self._tau = self._view(U)

    def _view(self, offset: int) -> np.ndarray:
        return self._st[offset:offset + N_JOINTS]

    # Copies of the current beliefs and action.
    mu = property(lambda self: self._view(MU).copy(), doc="belief μ")
    mu_p = property(lambda self: self._view(MU_P).copy(), doc="belief μ'")
    mu_pp = property(lambda self: self._view(MU_PP).copy(), doc="belief μ''")
    u = property(lambda self: self._view(U).copy(), doc="action u (= τ of the last tick)")

    def set_beliefs(self, mu=None, mu_p=None, mu_pp=None, u=None) -> None:
        """Overwrite beliefs and/or the action (warm start, tests); call after :meth:`activate`."""
        if not self.is_active:
            raise RuntimeError(f"{self.name}: set_beliefs() needs an active controller (activate() resets them)")
        for offset, value, what in ((MU, mu, "mu"), (MU_P, mu_p, "mu_p"), (MU_PP, mu_pp, "mu_pp"), (U, u, "u")):
            if value is not None:
                self._view(offset)[:] = check_measurement(value, what)

    def _on_activate(self, t, q, qd) -> None:
        st = self._st
        st.fill(0.0)       # μ'' = 0, u = 0, F and the prediction errors 0
        st[MU:MU + N_JOINTS] = q          # μ = q
        st[MU_P:MU_P + N_JOINTS] = qd     # μ' = q̇
        st[MU_D:MU_D + N_JOINTS] = q      # the hold pose

    def compiled_law(self):
        coef, ktimes, _ = self._reference_arrays()
        return aic_law, (coef, ktimes, self._buf.reshape(1, -1), NO_MODEL)

    def _compute(self, t, q, qd):
        coef, ktimes, _ = self._reference_arrays()
        aic_tick(self._buf, coef, ktimes, t, q, qd)
        return self._tau.copy()

    def prediction_errors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(q − μ, q̇ − μ', μ' + β(μ − μ_d), μ'' + β μ')`` of the last tick, before its step."""
        return tuple(self._view(k).copy() for k in (E_Q, E_QDOT, E_MU, E_MUDOT))

    def free_energy(self) -> float:
        """F = |q − μ|²/σ_q + |q̇ − μ'|²/σ_q' + |μ' + β(μ − μ_d)|²/σ_μ + |μ'' + β μ'|²/σ_μ'.

        Of the pre-step beliefs (no ½, as published); β = 1 is the reference code's F.
        """
        return float(self._st[FREE_ENERGY])

    def _labels(self) -> list[str]:
        # The order of the run-state vector's diagnostics block (FREE_ENERGY ... U).
        return (["free_energy"] + per_joint("mu") + per_joint("mu_p") + per_joint("mu_pp")
                + per_joint("mu_d") + per_joint("e_q") + per_joint("e_qdot") + per_joint("u"))

    def state_values(self) -> np.ndarray:
        return self._st[:END_DIAGNOSTICS].copy()
