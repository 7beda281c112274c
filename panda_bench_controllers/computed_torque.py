"""Computed-torque controller: feedback linearisation on the nominal model, a joint PD on the linearised arm."""
from __future__ import annotations

import numpy as np

from panda_bench_sim.contract.compiled import njit
from panda_bench_sim.dynamics import MODEL_ROWS, inverse_dynamics_into

from .base import NONNEG, Controller, ParamSpec, goal_into, joint_vector, model_work, per_joint

__all__ = ["ComputedTorqueController"]

# Rows of the law's work array below the model's: the gains, the last tick's error and commanded
# acceleration (state_values), the reference sampled at t (q_d, q̇_d, q̈_d).
W_KP, W_KD, W_E, W_A = range(MODEL_ROWS, MODEL_ROWS + 4)
W_REF = MODEL_ROWS + 4
W_FLAGS = MODEL_ROWS + 7  # [reference carries velocities]
W_ROWS = 8


@njit(cache=True)
def computed_torque_law(t, q, qd, coef, ktimes, work):
    """τ = ID(q, q̇, a), a = q̈_d + K_d (q̇_d − q̇) + K_p (q_d − q); a setpoint has q̇_d = q̈_d = 0.
    In the signature of Controller.compiled_law: the model's rows and the flags [reference carries
    velocities] are in ``work``."""
    n = q.shape[0]
    goal_into(coef, ktimes, t, work[W_FLAGS, 0] != 0.0, work[W_REF:W_REF + 3])
    for j in range(n):
        e = work[W_REF, j] - q[j]
        work[W_E, j] = e
        work[W_A, j] = (work[W_REF + 2, j] + work[W_KD, j] * (work[W_REF + 1, j] - qd[j])) + work[W_KP, j] * e
    out = np.empty(n)
    inverse_dynamics_into(work[:MODEL_ROWS], q, qd, work[W_A], out, True)
    return out


class ComputedTorqueController(Controller):
    """τ = M(q)(q̈_d + K_d ė + K_p e) + c(q, q̇) + g(q) on the nominal model (e = q_d − q, ė = q̇_d − q̇).

    Evaluated as one inverse-dynamics call of the nominal model at the
    *measured* state with the commanded acceleration ``a = q̈_d + K_d ė + K_p e``:
    ``model.inverse_dynamics(q, q̇, a)`` = M(q) a + c(q, q̇) + g(q) plus the
    preset's joint damping and friction, which belong to the nominal model
    (docs/design.md, Controllers: the plant preset's published parameters). On a plant that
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

    # The last tick's error and commanded acceleration (state_values), kept across a gain change.
    RUN_STATE = ("_outputs",)

    def _on_configure(self, v: dict) -> None:
        self._work, self._compiled = model_work(self.model, W_ROWS)
        w = self._work
        w[W_KP], w[W_KD] = v["kp"], v["kd"]
        self._kp, self._kd = w[W_KP], w[W_KD]
        self._outputs = w[W_E:W_A + 1]
        self._e, self._a = w[W_E], w[W_A]

    def _on_activate(self, t, q, qd) -> None:
        self._outputs.fill(0.0)

    def compiled_law(self):
        if not self._compiled:
            return None
        coef, ktimes, velocity_given = self._reference_arrays()
        self._work[W_FLAGS, 0] = velocity_given
        return computed_torque_law, (coef, ktimes, self._work)

    def _compute(self, t, q, qd):
        compiled = self.compiled_law()
        if compiled is not None:  # one compiled call: sampling, law, inverse dynamics
            law, args = compiled
            return law(t, q, qd, *args)
        # A model with only the method (a test's, a user's): the same operations in Python.
        q_d, qd_d, qdd_d = self._goal(t)
        np.subtract(q_d, q, out=self._e)
        self._a[:] = (qdd_d + self._kd * (qd_d - qd)) + self._kp * self._e
        return np.array(self.model.inverse_dynamics(q, qd, self._a), dtype=float)

    def _labels(self) -> list[str]:
        return per_joint("error") + per_joint("acceleration_command")

    def state_values(self) -> np.ndarray:
        return self._outputs.reshape(-1).copy()  # error, acceleration_command rows
