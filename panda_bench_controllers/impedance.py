"""Joint impedance controller: Franka's joint impedance law with the nominal model's Coriolis (and gravity, on the
raw interface)."""
from __future__ import annotations

import numpy as np

from panda_bench_sim.contract.compiled import njit
from panda_bench_sim.dynamics import MODEL_ROWS, inverse_dynamics_into

from .base import NONNEG, Controller, ParamSpec, goal_into, joint_vector, model_work, per_joint

__all__ = ["JointImpedanceController"]

# Rows of the law's work array below the model's: stiffness, damping, the last tick's error, spring,
# damper and Coriolis + gravity torques (state_values), a zero row (q̈ of c + g), the reference at t.
W_K, W_D, W_E, W_SPRING, W_DAMPER, W_CG, W_ZERO = range(MODEL_ROWS, MODEL_ROWS + 7)
W_REF = MODEL_ROWS + 7
W_FLAGS = MODEL_ROWS + 10  # [reference carries velocities]
W_ROWS = 11


@njit(cache=True)
def impedance_law(t, q, qd, coef, ktimes, work):
    """τ = (K (q_d − q) + D (q̇_d − q̇)) + c(q, q̇) + g(q); a setpoint has q̇_d = 0. In the signature of
    Controller.compiled_law: the model's rows and the flags [reference carries velocities] are in ``work``."""
    n = q.shape[0]
    goal_into(coef, ktimes, t, work[W_FLAGS, 0] != 0.0, work[W_REF:W_REF + 3])
    inverse_dynamics_into(work[:MODEL_ROWS], q, qd, work[W_ZERO], work[W_CG], False)
    out = np.empty(n)
    for j in range(n):
        e = work[W_REF, j] - q[j]
        spring = work[W_K, j] * e
        damper = work[W_D, j] * (work[W_REF + 1, j] - qd[j])
        work[W_E, j] = e
        work[W_SPRING, j] = spring
        work[W_DAMPER, j] = damper
        out[j] = (spring + damper) + work[W_CG, j]
    return out


class JointImpedanceController(Controller):
    """τ = K (q_d − q) + D (q̇_d − q̇) + c(q, q̇) + g(q), as franka_example_controllers' joint impedance.

    ``c + g`` is ``model.rigid_body_inverse_dynamics(q, q̇, 0)`` of the nominal
    model at the measured state: Coriolis, centrifugal and gravity terms, no
    inertia feedforward and no friction compensation (the robot's own
    controller hides its friction; here the spring and damper absorb it), so
    the arm is a spring-damper around the reference. On the fci interface the model has no gravity (the robot
    adds it), so the term is Coriolis only: franka_example_controllers' law exactly. Defaults: Franka's
    published stiffness and damping (docs/reference.md, Published gains). A positions-only
    (step) reference is a setpoint (q̇_d = 0).
    """

    name = "joint_impedance_controller"
    COMMAND_INTERFACE = "position"
    MODEL_METHODS = ("rigid_body_inverse_dynamics",)
    PARAMETERS = {
        "stiffness": ParamSpec(joint_vector(600, 600, 600, 600, 250, 150, 50),
                               "joint stiffness K, N·m/rad (Franka's published values)", NONNEG),
        "damping": ParamSpec(joint_vector(30, 30, 30, 30, 10, 10, 5),
                             "joint damping D, N·m·s/rad (Franka's published values)", NONNEG),
    }

    # The last tick's error, spring, damper and c + g torques (state_values), kept across a gain change.
    RUN_STATE = ("_outputs",)

    def _on_configure(self, v: dict) -> None:
        self._work, self._compiled = model_work(self.model, W_ROWS)
        w = self._work
        w[W_K], w[W_D] = v["stiffness"], v["damping"]
        self._k, self._d = w[W_K], w[W_D]
        self._outputs = w[W_E:W_CG + 1]
        self._e, self._spring, self._damper, self._cg = w[W_E], w[W_SPRING], w[W_DAMPER], w[W_CG]

    def _on_activate(self, t, q, qd) -> None:
        self._outputs.fill(0.0)

    def compiled_law(self):
        if not self._compiled:
            return None
        coef, ktimes, velocity_given = self._reference_arrays()
        self._work[W_FLAGS, 0] = velocity_given
        return impedance_law, (coef, ktimes, self._work)

    def _compute(self, t, q, qd):
        compiled = self.compiled_law()
        if compiled is not None:  # one compiled call: sampling, law, Coriolis and gravity
            law, args = compiled
            return law(t, q, qd, *args)
        # A model with only the method (a test's, a user's): the same operations in Python.
        q_d, qd_d, _ = self._goal(t)
        np.subtract(q_d, q, out=self._e)
        np.multiply(self._k, self._e, out=self._spring)
        np.multiply(self._d, qd_d - qd, out=self._damper)
        self._cg[:] = self.model.rigid_body_inverse_dynamics(q, qd, self._zeros)
        return (self._spring + self._damper) + self._cg

    def _labels(self) -> list[str]:
        return per_joint("error") + per_joint("spring") + per_joint("damper") + per_joint("coriolis_gravity")

    def state_values(self) -> np.ndarray:
        return self._outputs.reshape(-1).copy()  # error, spring, damper, coriolis_gravity rows
