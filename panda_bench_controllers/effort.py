"""Joint effort controller: forward command of an effort; in the benchmark, inverse dynamics of the reference plus a joint PD."""
from __future__ import annotations

from typing import ClassVar

import numpy as np

from panda_bench_sim.config import ConfigError
from panda_bench_sim.panda import N_JOINTS

from .base import NONNEG, PERIOD, Controller, ParamSpec, joint_vector, per_joint
from .trajectory import Trajectory

__all__ = ["JointEffortController"]


class JointEffortController(Controller):
    """Forward command of an effort; in the benchmark, inverse dynamics of the reference plus a joint PD.

    The paper's JointEffortController was fed by a trajectory controller with
    PID gains (the Panda Gazebo setup of the time); here that command is
    computed in the same core::

        τ = ID(q_d, q̇_d, q̈_d) + p ⊙ (q_d − q) + d ⊙ (q̇_d − q̇)

    * ``ID`` is ``model.inverse_dynamics`` of the *reference* (nominal model of
      the plant preset: rigid body, damping, friction). With ``feedforward:
      discrete`` (default) q̇_d and q̈_d are the backward / central differences
      of the reference sampled at the control period h, (q_d(t) − q_d(t−h))/h
      and (q_d(t+h) − 2 q_d(t) + q_d(t−h))/h²: exactly the velocity and
      acceleration a zero-order-hold effort produces in a semi-implicit Euler
      plant, so the nominal plant follows the reference to round-off.
      ``continuous`` uses the analytic derivatives.
    * A positions-only (step) trajectory is a setpoint: ID(q_d, 0, 0) and
      ė = −q̇ (its 1 ms ramp would otherwise feed forward thousands of N·m).
    * ``p = d = 0`` (the class default, and the shipped
      ``joint_effort_controller.open_loop`` gains) is the open-loop
      feedforward alone: the benchmark's negative control, which drifts under
      gravity wherever the arm is open-loop unstable and cannot recover from a push.
    * ``set_command``: ``τ`` = the last command, nothing else (ROS 1 JointEffortController).
    * holding: ID of the hold pose at rest plus the PD towards it (zero without a model).

    ``model`` is any object with ``inverse_dynamics(q, qd, qdd) -> (7,)``
    (``panda_bench_sim.core.PandaModel``). Following a trajectory without one
    is a ConfigError.
    """

    name = "joint_effort_controller"
    COMMAND_INTERFACE = "effort"
    MODEL_METHODS = ("inverse_dynamics",)
    MODEL_OPTIONAL = True  # forwarding commands needs no model
    PARAMETERS: ClassVar[dict[str, ParamSpec]] = {
        "feedforward": ParamSpec("discrete", "derivatives of the reference for inverse dynamics: discrete "
                                 "(finite differences at the control period, exact for a ZOH plant) or "
                                 "continuous (analytic spline derivatives)", ("discrete", "continuous")),
        "period": ParamSpec(0.001, "control period h of the discrete feedforward, s", PERIOD),
        "p": ParamSpec(joint_vector(0.0), "proportional gain of the joint PD on the trajectory error, N·m/rad "
                       "(0 = open-loop feedforward)", NONNEG),
        "d": ParamSpec(joint_vector(0.0), "derivative gain of the joint PD on the trajectory velocity error, "
                       "N·m·s/rad", NONNEG),
    }

    def _require_model(self) -> None:
        if self.model is None and self._trajectory is not None:
            raise ConfigError(self._source, "model", f"{self.name} needs a dynamics model with "
                              "inverse_dynamics(q, qd, qdd) to follow a trajectory reference")

    RUN_STATE = ("_tau", "_hold_tau")

    def _on_configure(self, v: dict) -> None:
        self._require_model()
        self._hold_tau = np.zeros(N_JOINTS)
        self._discrete = v["feedforward"] == "discrete"
        self._h = v["period"]
        self._p, self._d = v["p"], v["d"]
        self._feedback = bool(np.any(self._p) or np.any(self._d))
        self._ff = np.zeros(N_JOINTS)
        self._fb = np.zeros(N_JOINTS)
        self._e = np.zeros(N_JOINTS)

    def _on_activate(self, t, q, qd) -> None:
        self._require_model()
        self._on_hold_changed()
        for a in (self._ff, self._fb, self._e):
            a.fill(0.0)

    def _on_hold_changed(self) -> None:
        if self.model is not None and hasattr(self, "_hold_tau"):
            self._hold_tau = np.array(self.model.inverse_dynamics(self._hold_q, self._zeros, self._zeros),
                                      dtype=float)

    def set_reference(self, trajectory: Trajectory | None) -> None:
        if trajectory is not None and self.model is None:
            raise ConfigError(self._source, "model", f"{self.name} needs a dynamics model with "
                              "inverse_dynamics(q, qd, qdd) to follow a trajectory reference")
        super().set_reference(trajectory)

    def _compute(self, t, q, qd):
        traj = self._trajectory
        if traj is None and self._command is not None:
            self._ff = self._command.copy()
            self._fb.fill(0.0)
            return self._ff.copy()
        if traj is None:
            q_d, qd_d = self._hold_q, self._zeros
            self._ff = self._hold_tau.copy()
        elif traj.velocities is None:  # a setpoint schedule
            q_d, qd_d = traj.sample(t)[0], self._zeros
            self._ff = np.array(self.model.inverse_dynamics(q_d, self._zeros, self._zeros), dtype=float)
        else:
            if self._discrete:
                h = self._h
                q_prev = traj.sample(t - h)[0]
                q_d = traj.sample(t)[0]
                q_next = traj.sample(t + h)[0]
                qd_d = (q_d - q_prev) / h
                qdd_d = (q_next - 2.0 * q_d + q_prev) / (h * h)
            else:
                q_d, qd_d, qdd_d = traj.sample(t)
            self._ff = np.array(self.model.inverse_dynamics(q_d, qd_d, qdd_d), dtype=float)
        np.subtract(q_d, q, out=self._e)
        if self._feedback:
            self._fb = self._p * self._e + self._d * (qd_d - qd)
            return self._ff + self._fb
        return self._ff.copy()

    def _labels(self) -> list[str]:
        return per_joint("effort") + per_joint("feedforward") + per_joint("error")

    def state_values(self) -> np.ndarray:
        return np.concatenate((self._ff + self._fb, self._ff, self._e))
