"""Joint effort controller: forward command of an effort; in the benchmark, inverse dynamics of the reference
plus a joint PD."""
from __future__ import annotations

from typing import ClassVar

import numpy as np

from panda_bench_sim.contract.compiled import njit
from panda_bench_sim.contract.config import ConfigError
from panda_bench_sim.contract.trajectory import Trajectory, sample_into
from panda_bench_sim.dynamics import MODEL_ROWS, inverse_dynamics_into

from .base import NONNEG, PERIOD, Controller, ParamSpec, joint_vector, model_work, per_joint

__all__ = ["JointEffortController"]

# Rows of the law's work array below the model's: the PD gains, the last tick's effort, feedforward and
# error (state_values), the reference's velocity and acceleration as fed forward, and the reference
# sampled at t, t − h and t + h (three rows each: q_d, q̇_d, q̈_d, as sample_into writes them).
W_P, W_D, W_TAU, W_FF, W_E, W_QD_D, W_QDD_D = range(MODEL_ROWS, MODEL_ROWS + 7)
W_NOW, W_PREV, W_NEXT = MODEL_ROWS + 7, MODEL_ROWS + 10, MODEL_ROWS + 13
W_FLAGS = MODEL_ROWS + 16  # [h, mode, feedback] of the compiled law's signature
W_ROWS = 17
# What the law does this tick: forward the command; the inverse dynamics of a pose at rest (the hold
# pose, a step schedule's setpoint); of the reference with finite-difference or analytic derivatives.
FORWARD, SETPOINT, DISCRETE, CONTINUOUS = range(4)


@njit(cache=True)
def effort_law(t, q, qd, coef, ktimes, work):
    """τ = ID(q_d, q̇_d, q̈_d) (+ p ⊙ (q_d − q) + d ⊙ (q̇_d − q̇) with the PD on), or the command, in the
    signature of Controller.compiled_law (the model's rows and the flags [h, mode, PD on] in ``work``)."""
    n = q.shape[0]
    h = work[W_FLAGS, 0]
    mode = int(work[W_FLAGS, 1])
    feedback = work[W_FLAGS, 2] != 0.0
    now = work[W_NOW:W_NOW + 3].reshape(3 * n)
    sample_into(coef, ktimes, t, now)
    out = np.empty(n)
    if mode == FORWARD:  # the command, as a held one-point trajectory
        for j in range(n):
            work[W_FF, j] = now[j]
            work[W_TAU, j] = now[j]
            out[j] = now[j]
        return out
    q_d, qd_d, qdd_d = work[W_NOW], work[W_QD_D], work[W_QDD_D]
    if mode == SETPOINT:
        for j in range(n):
            qd_d[j] = 0.0
            qdd_d[j] = 0.0
    elif mode == DISCRETE:
        prev = work[W_PREV:W_PREV + 3].reshape(3 * n)
        nxt = work[W_NEXT:W_NEXT + 3].reshape(3 * n)
        sample_into(coef, ktimes, t - h, prev)
        sample_into(coef, ktimes, t + h, nxt)
        for j in range(n):
            qd_d[j] = (q_d[j] - prev[j]) / h
            qdd_d[j] = (nxt[j] - 2.0 * q_d[j] + prev[j]) / (h * h)
    else:
        for j in range(n):
            qd_d[j] = work[W_NOW + 1, j]
            qdd_d[j] = work[W_NOW + 2, j]
    ff = work[W_FF]
    inverse_dynamics_into(work[:MODEL_ROWS], q_d, qd_d, qdd_d, ff, True)
    for j in range(n):
        e = q_d[j] - q[j]
        work[W_E, j] = e
        tau = ff[j] + (work[W_P, j] * e + work[W_D, j] * (qd_d[j] - qd[j])) if feedback else ff[j]
        work[W_TAU, j] = tau
        out[j] = tau
    return out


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
    is a ConfigError. Two paths compute the law: with a PandaModel's compiled
    arrays one compiled call samples the reference, runs the inverse dynamics
    and the PD (:func:`effort_law`, the 1 kHz path of every engine); a model
    that has only the method (a test's decoupled arm, a user's own model) runs
    the same operations in Python, so both agree to the model's rounding.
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

    # The last tick's effort, feedforward and error (what state_values reports), kept across a gain change.
    RUN_STATE = ("_outputs",)

    def _on_configure(self, v: dict) -> None:
        self._require_model()
        self._discrete = v["feedforward"] == "discrete"
        self._h = v["period"]
        self._feedback = bool(np.any(v["p"]) or np.any(v["d"]))
        self._work, self._compiled = model_work(self.model, W_ROWS)
        w = self._work
        w[W_P], w[W_D] = v["p"], v["d"]
        self._p, self._d = w[W_P], w[W_D]
        self._outputs = w[W_TAU:W_E + 1]
        self._tau, self._ff, self._e = w[W_TAU], w[W_FF], w[W_E]
        w[W_FLAGS, 0], w[W_FLAGS, 2] = self._h, self._feedback

    def _on_activate(self, t, q, qd) -> None:
        self._require_model()
        self._outputs.fill(0.0)

    def set_reference(self, trajectory: Trajectory | None) -> None:
        if trajectory is not None and self.model is None:
            raise ConfigError(self._source, "model", f"{self.name} needs a dynamics model with "
                              "inverse_dynamics(q, qd, qdd) to follow a trajectory reference")
        super().set_reference(trajectory)

    def _mode(self) -> int:
        traj = self._trajectory
        if traj is None:
            return FORWARD if self._command is not None else SETPOINT
        if traj.velocities is None:  # a step schedule
            return SETPOINT
        return DISCRETE if self._discrete else CONTINUOUS

    def compiled_law(self):
        if not self._compiled:
            return None
        coef, ktimes, _ = self._reference_arrays()
        self._work[W_FLAGS, 1] = self._mode()
        return effort_law, (coef, ktimes, self._work)

    def _compute(self, t, q, qd):
        if self._compiled:  # the function the engine's compiled tick calls
            coef, ktimes, _ = self._reference_arrays()
            self._work[W_FLAGS, 1] = self._mode()
            return effort_law(t, q, qd, coef, ktimes, self._work)
        return self._compute_python(t, q, qd, self._mode())

    def _compute_python(self, t, q, qd, mode):
        """The law of :func:`effort_law` with the model's ``inverse_dynamics`` method, for a model without
        compiled arrays (same operations in the same order, so the same results to the model's rounding)."""
        if mode == FORWARD:
            self._ff[:] = self._command
            self._tau[:] = self._command
            return self._command.copy()
        zeros = self._zeros
        traj = self._trajectory
        if traj is None:
            q_d, qd_d, qdd_d = self._hold_q, zeros, zeros
        elif mode == SETPOINT:
            q_d, qd_d, qdd_d = traj.sample(t)[0], zeros, zeros
        elif mode == DISCRETE:
            h = self._h
            q_prev = traj.sample(t - h)[0]
            q_d = traj.sample(t)[0]
            q_next = traj.sample(t + h)[0]
            qd_d = (q_d - q_prev) / h
            qdd_d = (q_next - 2.0 * q_d + q_prev) / (h * h)
        else:
            q_d, qd_d, qdd_d = traj.sample(t)
        if self.model is None:  # holding without a model: nothing to feed forward
            self._ff.fill(0.0)
        else:
            self._ff[:] = self.model.inverse_dynamics(q_d, qd_d, qdd_d)
        np.subtract(q_d, q, out=self._e)
        if self._feedback:
            self._tau[:] = self._ff + (self._p * self._e + self._d * (qd_d - qd))
        else:
            self._tau[:] = self._ff
        return self._tau.copy()

    def _labels(self) -> list[str]:
        return per_joint("effort") + per_joint("feedforward") + per_joint("error")

    def state_values(self) -> np.ndarray:
        return self._outputs.reshape(-1).copy()  # effort, feedforward, error rows
