"""Computed-torque controller: feedback linearisation on the nominal model, a joint PD on the linearised arm."""
from __future__ import annotations

import numpy as np

from panda_bench_sim.panda import N_JOINTS

from .base import NONNEG, Controller, ParamSpec, joint_vector, per_joint

__all__ = ["ComputedTorqueController"]


class ComputedTorqueController(Controller):
    """τ = M(q)(q̈_d + K_d ė + K_p e) + c(q, q̇) + g(q) on the nominal model (e = q_d − q, ė = q̇_d − q̇).

    Evaluated as one inverse-dynamics call of the nominal model at the
    *measured* state with the commanded acceleration ``a = q̈_d + K_d ė + K_p e``:
    ``model.inverse_dynamics(q, q̇, a)`` = M(q) a + c(q, q̇) + g(q) plus the
    preset's joint damping and friction, which belong to the nominal model
    (DESIGN.md: the plant preset's published parameters). On a plant that
    matches the model the error obeys ë + K_d ė + K_p e = 0 per joint (until
    the effort limits clamp): with K_p = ω², K_d = 2ζω the gains are a
    natural frequency and a damping ratio, the same for every joint.
    A positions-only (step) reference is a setpoint (q̇_d = q̈_d = 0).
    """

    name = "computed_torque_controller"
    COMMAND_INTERFACE = "position"
    MODEL_METHODS = ("inverse_dynamics",)
    PARAMETERS = {
        "kp": ParamSpec(joint_vector(100.0), "position gain K_p per joint, 1/s² (ω² of the error dynamics)",
                        NONNEG),
        "kd": ParamSpec(joint_vector(20.0), "velocity gain K_d per joint, 1/s (2ζω of the error dynamics)",
                        NONNEG),
    }

    def _on_configure(self, v: dict) -> None:
        self._kp, self._kd = v["kp"], v["kd"]
        self._e = np.zeros(N_JOINTS)
        self._a = np.zeros(N_JOINTS)

    def _on_activate(self, t, q, qd) -> None:
        self._e.fill(0.0)
        self._a.fill(0.0)

    def _compute(self, t, q, qd):
        q_d, qd_d, qdd_d = self._goal(t)
        np.subtract(q_d, q, out=self._e)
        self._a = qdd_d + self._kd * (qd_d - qd) + self._kp * self._e
        return np.array(self.model.inverse_dynamics(q, qd, self._a), dtype=float)

    def _labels(self) -> list[str]:
        return per_joint("error") + per_joint("acceleration_command")

    def state_values(self) -> np.ndarray:
        return np.concatenate((self._e, self._a))
