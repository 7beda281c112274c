"""Joint position and velocity controllers: ROS 1 effort_controllers' PID laws (docs/reference.md, PID)."""
from __future__ import annotations

import numpy as np

from panda_bench_sim.contract.compiled import njit
from panda_bench_sim.contract.panda import N_JOINTS, Q_MAX, Q_MIN
from panda_bench_sim.contract.trajectory import sample_into

from .base import ANY, INF, NONNEG, PERIOD, Controller, ParamSpec, check_order, joint_vector, per_joint
from .pid import ANTIWINDUP_STRATEGIES, BLOCK_ROWS, Pid, pid_update

__all__ = ["JointPositionController", "JointVelocityController"]

# Rows of the laws' work array: target (setpoint), error, error rate, the sampled reference
# (q_d, q̇_d, q̈_d: one contiguous block for sample_into), joint limits, the velocity law's k_pos,
# the previous update's time (column 0), the flags [period, reference carries velocities, velocity
# command given directly], then the PID's own block (pid.py): one array for the compiled call.
(W_TARGET, W_E, W_E_DOT, W_Q_D, W_QD_D, W_QDD_D, W_Q_MAX, W_Q_MIN, W_K_POS, W_T_PREV, W_FLAGS,
 W_PID) = range(12)


@njit(cache=True, inline="always")
def _period(t, work):
    """Measured period since the previous update; the nominal one when not positive (as Controller._dt)."""
    dt = t - work[W_T_PREV, 0]
    work[W_T_PREV, 0] = t
    return dt if dt > 0.0 else work[W_FLAGS, 0]


@njit(cache=True)
def position_law(t, q, qd, coef, ktimes, work):
    """τ = PID(clamp(q_d, limits) − q), derivative q̇_d − q̇ when the reference carries velocities."""
    n = q.shape[0]
    dt = _period(t, work)
    velocity_given = work[W_FLAGS, 1] != 0.0
    sample_into(coef, ktimes, t, work[3:6].reshape(3 * n))
    for j in range(n):
        x = work[3, j]
        x = work[6, j] if x > work[6, j] else x  # target clamped to the joint limits (np.minimum, np.maximum)
        x = work[7, j] if x < work[7, j] else x
        work[0, j] = x
        work[1, j] = x - q[j]
        if velocity_given:
            work[2, j] = work[4, j] - qd[j]
    out = np.empty(n)
    pid_update(work[W_PID:], work[1], dt, work[2], velocity_given, out)
    return out


@njit(cache=True)
def velocity_law(t, q, qd, coef, ktimes, work):
    """v_cmd = q̇_d + k_pos (clamp(q_d) − q) (or the commanded velocity, set in the target row, when given
    directly), τ = PID(v_cmd − q̇)."""
    n = q.shape[0]
    dt = _period(t, work)
    if work[W_FLAGS, 2] == 0.0:
        sample_into(coef, ktimes, t, work[3:6].reshape(3 * n))
        for j in range(n):
            x = work[3, j]
            x = work[6, j] if x > work[6, j] else x
            x = work[7, j] if x < work[7, j] else x
            work[0, j] = work[8, j] * (x - q[j]) + work[4, j]
    for j in range(n):
        work[1, j] = work[0, j] - qd[j]
    out = np.empty(n)
    pid_update(work[W_PID:], work[1], dt, work[2], False, out)
    return out


def _pid_parameters(p, d, description: str) -> dict[str, ParamSpec]:
    return {
        "p": ParamSpec(joint_vector(*p), f"proportional gain per joint ({description})", NONNEG),
        "i": ParamSpec(joint_vector(0.0), "integral gain per joint", NONNEG),
        "d": ParamSpec(joint_vector(*d), "derivative gain per joint", NONNEG),
        "i_clamp_min": ParamSpec(joint_vector(0.0), "lower bound of the integral contribution (legacy only); "
                                 "ROS 1 default 0 silently disables the integral: widen it to use i", ANY),
        "i_clamp_max": ParamSpec(joint_vector(0.0), "upper bound of the integral contribution (legacy only); "
                                 "ROS 1 default 0 silently disables the integral: widen it to use i", ANY),
        "u_clamp_min": ParamSpec(joint_vector(-INF), "lower output clamp of the PID (anti-windup; the plant "
                                 "clamps to the effort limits anyway)", ANY),
        "u_clamp_max": ParamSpec(joint_vector(INF), "upper output clamp of the PID", ANY),
        "antiwindup": ParamSpec("legacy", "integral strategy: legacy (ROS 1), none, back_calculation, "
                                "conditional_integration", ANTIWINDUP_STRATEGIES),
        "tracking_time_constant": ParamSpec(joint_vector(0.0), "T_t of back_calculation, s; 0 selects sqrt(d/i) "
                                            "(or p/i when d = 0)", NONNEG),
        "period": ParamSpec(0.001, "nominal control period, s, used when the measured period is not "
                            "positive (first update at the activation stamp)", PERIOD),
    }


class _PidController(Controller):
    """Shared configuration of the PID-based controllers."""

    @classmethod
    def _check_consistency(cls, values: dict, source: str) -> None:
        check_order(values, source, "i_clamp_min", "i_clamp_max")
        check_order(values, source, "u_clamp_min", "u_clamp_max")

    RUN_STATE = ("_e", "_e_dot", "_target", "_t_prev_row")

    def set_parameters(self, changes, source: str = "<live parameters>") -> dict[str, tuple]:
        old = self.pid
        changed = super().set_parameters(changes, source)
        if changed:
            self.pid.copy_state_from(old)
        return changed

    def _on_configure(self, v: dict) -> None:
        self._period = v["period"]
        self._work = np.zeros((W_PID + BLOCK_ROWS, N_JOINTS))
        self.pid = Pid(v["p"], v["i"], v["d"], i_clamp_min=v["i_clamp_min"], i_clamp_max=v["i_clamp_max"],
                       u_clamp_min=v["u_clamp_min"], u_clamp_max=v["u_clamp_max"],
                       antiwindup=v["antiwindup"], tracking_time_constant=v["tracking_time_constant"],
                       block=self._work[W_PID:])
        self._work[W_Q_MAX], self._work[W_Q_MIN] = Q_MAX, Q_MIN
        self._work[W_FLAGS, 0] = v["period"]
        self._target, self._e, self._e_dot = self._work[W_TARGET], self._work[W_E], self._work[W_E_DOT]
        self._t_prev_row = self._work[W_T_PREV]

    def _on_activate(self, t, q, qd) -> None:
        self.pid.reset()
        self._e.fill(0.0)
        self._target[:] = q
        self._work[W_T_PREV, 0] = t

    def compiled_law(self):
        coef, ktimes, velocity_given = self._reference_arrays()
        work = self._work
        work[W_FLAGS, 1] = velocity_given
        direct = self._command is not None and self._trajectory is None
        if direct:
            self._target[:] = self._command  # a velocity command is v_cmd itself (velocity law)
        work[W_FLAGS, 2] = direct
        return self._LAW, (coef, ktimes, work)

    def _compute(self, t, q, qd):
        law, (coef, ktimes, work) = self.compiled_law()
        return law(t, q, qd, coef, ktimes, work)

    def _labels(self) -> list[str]:
        return (per_joint("setpoint") + per_joint("error") + per_joint("p_term")
                + per_joint("i_term") + per_joint("d_term"))

    def state_values(self) -> np.ndarray:
        p, i, d = self.pid.terms()
        return np.concatenate((self._target, self._e, p, i, d))


class JointPositionController(_PidController):
    """ROS 1 ``effort_controllers/JointPositionController``: τ = PID(clamp(q_d, limits) − q), no gravity term.

    The derivative is ``q̇_d − q̇`` when the reference carries velocities (a
    trajectory with velocity points), else the finite difference of the error,
    so a position step or a new command gives ROS 1's one-tick derivative kick.
    ``set_command`` values are joint positions.
    """

    name = "joint_position_controller"
    COMMAND_INTERFACE = "position"
    PARAMETERS = _pid_parameters((600, 600, 600, 600, 250, 150, 50), (30, 30, 30, 30, 10, 10, 5),
                                 "N·m/rad; Franka move_to_start K")

    _LAW = staticmethod(position_law)


class JointVelocityController(_PidController):
    """Velocity PID with the outer position loop a velocity interface needs upstream.

    ``v_cmd = q̇_d + k_pos (q_d − q)``, ``τ = PID(v_cmd − q̇)`` with the finite
    difference of that error as derivative. ``k_pos = 0`` is the pure ROS 1
    ``effort_controllers/JointVelocityController``. ``set_command`` values are
    joint velocities, used as ``v_cmd`` directly (no position loop).
    """

    name = "joint_velocity_controller"
    COMMAND_INTERFACE = "velocity"
    PARAMETERS = {
        **_pid_parameters((30, 30, 30, 30, 10, 10, 5), (0.0,), "N·m·s/rad; Franka Gazebo velocity PID"),
        "k_pos": ParamSpec(joint_vector(10.0), "outer position-loop gain per joint, 1/s (placeholder; 0 = pure "
                           "velocity controller)", NONNEG),
    }

    def _on_configure(self, v: dict) -> None:
        super()._on_configure(v)
        self._k_pos = v["k_pos"]
        self._work[W_K_POS] = v["k_pos"]

    _LAW = staticmethod(velocity_law)
