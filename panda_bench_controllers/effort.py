"""Joint effort controller: forward command of an effort; in the benchmark, inverse dynamics of the reference."""
from __future__ import annotations

from typing import ClassVar

import numpy as np

from panda_bench_sim.config import ConfigError
from panda_bench_sim.panda import N_JOINTS

from .base import PERIOD, Controller, ParamSpec, per_joint
from .trajectory import Trajectory

__all__ = ["JointEffortController"]


class JointEffortController(Controller):
    """Forward command of an effort; in the benchmark, open-loop inverse dynamics of the reference.

    * trajectory reference: ``τ = model.inverse_dynamics(q_d, q̇_d, q̈_d)`` of
      the reference sample (never of the measurement), so this is feed-forward
      only. With ``feedforward: discrete`` (default) q̇_d and q̈_d are the
      backward / central differences of the reference sampled at the control
      period h, (q_d(t) − q_d(t−h))/h and (q_d(t+h) − 2 q_d(t) + q_d(t−h))/h²:
      exactly the velocity and acceleration a zero-order-hold effort produces
      in a semi-implicit Euler plant, so the nominal plant follows the
      reference to round-off. ``continuous`` uses the analytic derivatives;
      its O(h) mismatch grows quickly wherever gravity makes the open-loop arm
      unstable. A positions-only (step) trajectory gives huge ramp
      velocities: give this controller a smooth (quintic) reference.
    * ``set_command``: ``τ`` = the last command (ROS 1 JointEffortController).
    * holding: gravity (and friction at rest) of the activation pose from the
      model, or zero without a model.

    ``model`` is any object with ``inverse_dynamics(q, qd, qdd) -> (7,)``
    including gravity, Coriolis and joint friction of the nominal plant
    (``panda_bench_sim.core.PandaModel``). Following a trajectory without one
    is a ConfigError.
    """

    name = "joint_effort_controller"
    COMMAND_INTERFACE = "effort"
    PARAMETERS: ClassVar[dict[str, ParamSpec]] = {
        "feedforward": ParamSpec("discrete", "derivatives of the reference for inverse dynamics: discrete "
                                 "(finite differences at the control period, exact for a ZOH plant) or "
                                 "continuous (analytic spline derivatives)", ("discrete", "continuous")),
        "period": ParamSpec(0.001, "control period h of the discrete feedforward, s", PERIOD),
    }

    def _require_model(self) -> None:
        if self.model is None and self._trajectory is not None:
            raise ConfigError(self._source, "model", f"{self.name} needs a dynamics model with "
                              "inverse_dynamics(q, qd, qdd) to follow a trajectory reference")

    RUN_STATE = ("_tau", "_hold_tau")

    def _on_configure(self, v: dict) -> None:
        self._require_model()
        self._tau = np.zeros(N_JOINTS)
        self._hold_tau = np.zeros(N_JOINTS)
        self._discrete = v["feedforward"] == "discrete"
        self._h = v["period"]

    def _on_activate(self, t, q, qd) -> None:
        self._require_model()
        self._on_hold_changed()
        self._tau = np.zeros(N_JOINTS)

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
        if traj is not None:
            if self._discrete:
                h = self._h
                q_prev = traj.sample(t - h)[0]
                q_d = traj.sample(t)[0]
                q_next = traj.sample(t + h)[0]
                qd_d = (q_d - q_prev) / h
                qdd_d = (q_next - 2.0 * q_d + q_prev) / (h * h)
            else:
                q_d, qd_d, qdd_d = traj.sample(t)
            tau = np.array(self.model.inverse_dynamics(q_d, qd_d, qdd_d), dtype=float)
        elif self._command is not None:
            tau = self._command.copy()
        else:
            tau = self._hold_tau.copy()
        self._tau = tau
        return tau.copy()

    def _labels(self) -> list[str]:
        return per_joint("effort")

    def state_values(self) -> np.ndarray:
        return self._tau.copy()
