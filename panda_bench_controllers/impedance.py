"""Joint impedance controller: Franka's joint impedance law with the nominal model's Coriolis and gravity."""
from __future__ import annotations

import numpy as np

from panda_bench_sim.panda import N_JOINTS

from .base import NONNEG, Controller, ParamSpec, joint_vector, per_joint

__all__ = ["JointImpedanceController"]


class JointImpedanceController(Controller):
    """τ = K (q_d − q) + D (q̇_d − q̇) + c(q, q̇) + g(q), as franka_example_controllers' joint impedance.

    ``c + g`` is ``model.rigid_body_inverse_dynamics(q, q̇, 0)`` of the nominal
    model at the measured state: Coriolis, centrifugal and gravity terms, no
    inertia feedforward and no friction compensation (the robot's own
    controller hides its friction; here the spring and damper absorb it), so
    the arm is a spring-damper around the reference. Defaults: Franka's
    published stiffness and damping (REFERENCE.md §5). A positions-only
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

    def _on_configure(self, v: dict) -> None:
        self._k, self._d = v["stiffness"], v["damping"]
        self._e = np.zeros(N_JOINTS)
        self._spring = np.zeros(N_JOINTS)
        self._damper = np.zeros(N_JOINTS)
        self._cg = np.zeros(N_JOINTS)

    def _on_activate(self, t, q, qd) -> None:
        for a in (self._e, self._spring, self._damper, self._cg):
            a.fill(0.0)

    def _compute(self, t, q, qd):
        q_d, qd_d, _ = self._goal(t)
        np.subtract(q_d, q, out=self._e)
        self._spring = self._k * self._e
        self._damper = self._d * (qd_d - qd)
        self._cg = np.array(self.model.rigid_body_inverse_dynamics(q, qd, self._zeros), dtype=float)
        return self._spring + self._damper + self._cg

    def _labels(self) -> list[str]:
        return per_joint("error") + per_joint("spring") + per_joint("damper") + per_joint("coriolis_gravity")

    def state_values(self) -> np.ndarray:
        return np.concatenate((self._e, self._spring, self._damper, self._cg))
