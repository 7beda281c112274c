"""Active Inference Controller (Pezzato, Ferrari, Hernández Corbato, RA-L 2020), REFERENCE.md §6."""
from __future__ import annotations

import numpy as np

from panda_bench_sim.panda import N_JOINTS

from .base import (NONNEG, PERIOD, POSITIVE, Controller, ParamSpec, check_measurement, compile_linear, joint_vector,
                   per_joint)

__all__ = ["ActiveInferenceController", "aic_step"]


def aic_step(mu, mu_p, mu_pp, u, q, qd, mu_d, *, sigma_q, sigma_qdot, sigma_mu, sigma_mudot, k_mu, k_a, h,
             beta=1.0):
    """One AIC tick written literally from REFERENCE.md §6; returns the new ``(μ, μ', μ'', u)``.

    Vectorised over joints (arguments are arrays or scalars). All right-hand
    sides use the old beliefs, then explicit Euler; the action uses the new
    μ, μ'. :class:`ActiveInferenceController` compiles this function into a
    matrix once, so this is the single statement of the law.

    ``beta`` is the attractor rate of the generative model (see the class
    docstring); ``beta = 1`` is the reference code exactly.
    """
    e_q = q - mu                      # sensory prediction error, position
    e_qd = qd - mu_p                  # sensory prediction error, velocity
    e_mu = mu_p + beta * (mu - mu_d)  # state prediction error, first order: μ' − f(μ)
    e_mud = mu_pp + beta * mu_p       # state prediction error, second order: μ'' − (∂f/∂μ) μ'
    d_mu = mu_p - k_mu * (-e_q / sigma_q + beta * e_mu / sigma_mu)
    d_mu_p = mu_pp - k_mu * (-e_qd / sigma_qdot + e_mu / sigma_mu + beta * e_mud / sigma_mudot)
    d_mu_pp = -k_mu * e_mud / sigma_mudot
    mu = mu + h * d_mu
    mu_p = mu_p + h * d_mu_p
    mu_pp = mu_pp + h * d_mu_pp
    u = u - h * k_a * ((qd - mu_p) / sigma_qdot + (q - mu) / sigma_q)
    return mu, mu_p, mu_pp, u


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

    Why a matrix: the tick is linear in ``z = [μ, μ', μ'', u, q, q̇, μ_d]``
    (49 numbers), so :func:`aic_step` — the literal equations — is compiled at
    configure time into one (28, 49) matrix and a tick is a single
    matrix-vector product (same arithmetic up to rounding; ~20 numpy calls
    fewer on the 1 kHz path).

    Diagnostics: the free energy F (no ½, as published) and the prediction
    errors are those of the beliefs *before* this tick's step — the quantity
    this tick descends.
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

    RUN_STATE = ("_z", "_z_prev")

    def _on_configure(self, v: dict) -> None:
        self._period = v["period"]
        self._beta = v["beta"]
        self._sig = np.stack((v["sigma_q"], v["sigma_qdot"], v["sigma_mu"], v["sigma_mudot"]))
        gains = dict(sigma_q=v["sigma_q"], sigma_qdot=v["sigma_qdot"], sigma_mu=v["sigma_mu"],
                     sigma_mudot=v["sigma_mudot"], k_mu=v["k_mu"], k_a=v["k_a"], h=v["period"], beta=v["beta"])
        self._A = compile_linear(lambda *z: aic_step(*z, **gains), 7)
        n = N_JOINTS
        # z = [μ, μ', μ'', u, q, q̇, μ_d]; two buffers: the current one and the previous tick's
        # (pre-step beliefs + inputs), kept for the diagnostics.
        self._z = np.zeros(7 * n)
        self._z_prev = np.zeros(7 * n)

    # Copies of the current beliefs and action.
    mu = property(lambda self: self._z[0:N_JOINTS].copy(), doc="belief μ")
    mu_p = property(lambda self: self._z[N_JOINTS:2 * N_JOINTS].copy(), doc="belief μ'")
    mu_pp = property(lambda self: self._z[2 * N_JOINTS:3 * N_JOINTS].copy(), doc="belief μ''")
    u = property(lambda self: self._z[3 * N_JOINTS:4 * N_JOINTS].copy(), doc="action u (= τ of the last tick)")

    def set_beliefs(self, mu=None, mu_p=None, mu_pp=None, u=None) -> None:
        """Overwrite beliefs and/or the action (warm start, tests); call after :meth:`activate`."""
        if not self.is_active:
            raise RuntimeError(f"{self.name}: set_beliefs() needs an active controller (activate() resets them)")
        n = N_JOINTS
        for k, value in enumerate((mu, mu_p, mu_pp, u)):
            if value is not None:
                self._z[k * n:(k + 1) * n] = check_measurement(value, ("mu", "mu_p", "mu_pp", "u")[k])

    def _on_activate(self, t, q, qd) -> None:
        n = N_JOINTS
        for z in (self._z, self._z_prev):
            z.fill(0.0)
            z[0:n] = q          # μ = q
            z[n:2 * n] = qd     # μ' = q̇ (μ'' = 0, u = 0)
            z[4 * n:5 * n] = q
            z[5 * n:6 * n] = qd
            z[6 * n:] = q

    def _compute(self, t, q, qd):
        mu_d, _, _, _ = self._position_goal(t)
        z, z_next = self._z, self._z_prev
        z[28:35] = q
        z[35:42] = qd
        z[42:49] = mu_d
        # [μ, μ', μ'', u] ← A z  (aic_step on the old beliefs); written into the other buffer.
        self._A.dot(z, out=z_next[:28])
        self._z, self._z_prev = z_next, z
        return z_next[21:28].copy()

    def prediction_errors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(q − μ, q̇ − μ', μ' + β(μ − μ_d), μ'' + β μ')`` of the last tick, before its step."""
        mu, mu_p, mu_pp, _, q, qd, mu_d = self._z_prev.reshape(7, N_JOINTS)
        beta = self._beta
        return q - mu, qd - mu_p, mu_p + beta * (mu - mu_d), mu_pp + beta * mu_p

    def free_energy(self) -> float:
        """F = |q − μ|²/σ_q + |q̇ − μ'|²/σ_q' + |μ' + β(μ − μ_d)|²/σ_μ + |μ'' + β μ'|²/σ_μ'.

        Of the pre-step beliefs (no ½, as published); β = 1 is the reference code's F.
        """
        e = np.stack(self.prediction_errors())
        return float(np.sum(e * e / self._sig))

    def _labels(self) -> list[str]:
        return (["free_energy"] + per_joint("mu") + per_joint("mu_p") + per_joint("mu_pp")
                + per_joint("mu_d") + per_joint("e_q") + per_joint("e_qdot") + per_joint("u"))

    def state_values(self) -> np.ndarray:
        e_q, e_qd, _, _ = self.prediction_errors()
        z = self._z
        return np.concatenate(([self.free_energy()], z[0:21], self._z_prev[42:49], e_q, e_qd, z[21:28]))
