"""Active Inference Controller (Pezzato, Ferrari, Hernández Corbato, RA-L 2020), docs/reference.md, AIC."""
from __future__ import annotations

import numpy as np
from numba.extending import register_jitable

from panda_bench_sim.contract.compiled import njit
from panda_bench_sim.contract.panda import N_JOINTS
from panda_bench_sim.contract.trajectory import sample_into

from .base import NONNEG, PERIOD, POSITIVE, Controller, ParamSpec, check_measurement, joint_vector, law_work, per_joint

__all__ = ["ActiveInferenceController", "aic_step", "aic_errors", "aic_law"]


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
    """One AIC tick written literally from docs/reference.md, AIC; returns the new ``(μ, μ', μ'', u)``.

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


# The work array (rows of n joints, one argument of the compiled calls; base.Controller.compiled_law):
# the run state (RUN_STATE: beliefs, action, diagnostics), then the parameter rows. Flattened, the
# diagnostics are one contiguous run, state_values() as it is: F in the last column of row 0, then
# the rows MU ... U. F and the prediction errors are those of the beliefs before the last step,
# μ, μ', μ'', u after it.
_N = N_JOINTS
F_ROW, F_COL = 0, _N - 1
MU, MU_P, MU_PP, MU_D, E_Q, E_QDOT, U, E_MU, E_MUDOT = range(1, 10)
DIAGNOSTICS = slice(F_COL, (U + 1) * _N)  # of the flattened work array
REF = 10                                  # rows REF..REF+2: q_d, q̇_d, q̈_d of this tick (scratch)
N_STATE_ROWS = REF + 3
# Parameter rows (per joint; scalars repeated on every joint).
PARAMETER_ROWS = ("sigma_q", "sigma_qdot", "sigma_mu", "sigma_mudot", "beta", "k_mu", "k_a", "period")
SIGMA_Q, SIGMA_QDOT, SIGMA_MU, SIGMA_MUDOT, BETA, K_MU, K_A, H = range(N_STATE_ROWS, N_STATE_ROWS + 8)


@njit(cache=True)
def aic_tick(t, q, qd, coef, ktimes, work):
    """One AIC tick: sample μ_d, record F and the errors of the old beliefs, step μ, μ', μ'', u in ``work``.

    ``work`` is the array laid out above; τ of this tick is ``work[U]``.
    """
    n = q.shape[0]
    sample_into(coef, ktimes, t, work[REF:REF + 3].reshape(3 * n))
    free_energy = 0.0
    for j in range(n):
        mu, mu_p, mu_pp, u = work[MU, j], work[MU_P, j], work[MU_PP, j], work[U, j]
        mu_d, beta = work[REF, j], work[BETA, j]
        s_q, s_qd, s_mu, s_mud = work[SIGMA_Q, j], work[SIGMA_QDOT, j], work[SIGMA_MU, j], work[SIGMA_MUDOT, j]
        e_q, e_qd, e_mu, e_mud = aic_errors(mu, mu_p, mu_pp, q[j], qd[j], mu_d, beta)
        free_energy += e_q * e_q / s_q + e_qd * e_qd / s_qd + e_mu * e_mu / s_mu + e_mud * e_mud / s_mud
        mu, mu_p, mu_pp, u = aic_step(mu, mu_p, mu_pp, u, q[j], qd[j], mu_d, s_q, s_qd, s_mu, s_mud,
                                      work[K_MU, j], work[K_A, j], work[H, j], beta)
        work[MU, j], work[MU_P, j], work[MU_PP, j], work[U, j] = mu, mu_p, mu_pp, u
        work[MU_D, j], work[E_Q, j], work[E_QDOT, j], work[E_MU, j], work[E_MUDOT, j] = mu_d, e_q, e_qd, e_mu, e_mud
    work[F_ROW, F_COL] = free_energy


@njit(cache=True)
def aic_law(t, q, qd, coef, ktimes, work):
    """The compiled law (:meth:`Controller.compiled_law`): :func:`aic_tick`, τ as a fresh array."""
    aic_tick(t, q, qd, coef, ktimes, work)
    return work[U].copy()


class ActiveInferenceController(Controller):
    """Active Inference Controller (Pezzato, Ferrari, Hernández Corbato, RA-L 2020), docs/reference.md, AIC.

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
    β. ``beta = 1`` is the reference code exactly (docs/reference.md, AIC).

    Hot path: one compiled call per tick (:func:`aic_tick`, numba; :func:`aic_law` for the engine's
    compiled tick) samples the reference, evaluates :func:`aic_step` joint by joint and keeps beliefs,
    action and diagnostics in the rows of one work array (``RUN_STATE`` is its state part), so a live
    gain change keeps the beliefs.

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

    RUN_STATE = ("_state",)

    def _on_configure(self, v: dict) -> None:
        self._period = v["period"]
        work, self._state = law_work(N_STATE_ROWS, PARAMETER_ROWS, v)
        self._work = work
        self._diagnostics = work.reshape(-1)[DIAGNOSTICS]
        self._tau = work[U]

    # Copies of the current beliefs and action.
    mu = property(lambda self: self._work[MU].copy(), doc="belief μ")
    mu_p = property(lambda self: self._work[MU_P].copy(), doc="belief μ'")
    mu_pp = property(lambda self: self._work[MU_PP].copy(), doc="belief μ''")
    u = property(lambda self: self._work[U].copy(), doc="action u (= τ of the last tick)")

    def set_beliefs(self, mu=None, mu_p=None, mu_pp=None, u=None) -> None:
        """Overwrite beliefs and/or the action (warm start, tests); call after :meth:`activate`."""
        if not self.is_active:
            raise RuntimeError(f"{self.name}: set_beliefs() needs an active controller (activate() resets them)")
        for row, value, what in ((MU, mu, "mu"), (MU_P, mu_p, "mu_p"), (MU_PP, mu_pp, "mu_pp"), (U, u, "u")):
            if value is not None:
                self._work[row] = check_measurement(value, what)

    def _on_activate(self, t, q, qd) -> None:
        work = self._work
        self._state.fill(0.0)  # μ'' = 0, u = 0, F and the prediction errors 0
        work[MU] = q           # μ = q
        work[MU_P] = qd        # μ' = q̇
        work[MU_D] = q         # the hold pose

    def compiled_law(self):
        coef, ktimes, _ = self._reference_arrays()
        return aic_law, (coef, ktimes, self._work)

    def _compute(self, t, q, qd):
        # aic_law's arithmetic; from Python, the copy is cheaper outside the compiled call.
        coef, ktimes, _ = self._reference_arrays()
        aic_tick(t, q, qd, coef, ktimes, self._work)
        return self._tau.copy()

    def prediction_errors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(q − μ, q̇ − μ', μ' + β(μ − μ_d), μ'' + β μ')`` of the last tick, before its step."""
        return tuple(self._work[row].copy() for row in (E_Q, E_QDOT, E_MU, E_MUDOT))

    def free_energy(self) -> float:
        """F = |q − μ|²/σ_q + |q̇ − μ'|²/σ_q' + |μ' + β(μ − μ_d)|²/σ_μ + |μ'' + β μ'|²/σ_μ'.

        Of the pre-step beliefs (no ½, as published); β = 1 is the reference code's F.
        """
        return float(self._work[F_ROW, F_COL])

    def _labels(self) -> list[str]:
        # The order of the work array's diagnostics run (F, then the rows MU ... U).
        return (["free_energy"] + per_joint("mu") + per_joint("mu_p") + per_joint("mu_pp")
                + per_joint("mu_d") + per_joint("e_q") + per_joint("e_qdot") + per_joint("u"))

    def state_values(self) -> np.ndarray:
        return self._diagnostics.copy()
