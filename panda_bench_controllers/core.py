"""The five controller cores: plain Python objects with a ros2_control-like lifecycle, no ROS imports.

Every controller maps a measurement ``(t, q, q̇)`` to a joint effort (DESIGN.md,
"Controllers"); the ROS node and the in-process engine drive the same objects,
so the law is tested here without DDS.

Lifecycle (as a ros2_control ``ControllerInterface``)::

    unconfigured --configure()--> inactive --activate(t, q, q̇)--> active
                                  ^                                  |
                                  +-----------deactivate()-----------+

* :meth:`Controller.configure` validates a flat parameter dict against the
  class's :attr:`~Controller.PARAMETERS` (declared-parameter style: default,
  description, range) and raises :class:`~panda_bench_sim.config.ConfigError`
  naming the key. Allowed whenever the controller is not active.
* :meth:`Controller.activate` resets all internal state from the first
  measurement. Until a reference arrives the controller holds the position
  measured at activation, as joint_trajectory_controller does.
* :meth:`Controller.update` returns a fresh float64 (7,) effort, all zeros
  while not active.

References. :meth:`Controller.set_reference` installs a :class:`Trajectory`
(sampled with the shared JTC spline rule) and :meth:`Controller.set_command`
installs a constant ``<controller>/commands`` vector, whose meaning is the
controller's command interface (:attr:`Controller.COMMAND_INTERFACE`); the
latest call wins, as with forward_command_controller. Both are accepted in
any lifecycle state and survive activation, so a latched reference that
arrives before activation is followed from the first active tick.
``set_reference(None)`` returns to holding the last measured position.

Efforts are never clamped here: the plant applies the Panda's limits (the
PID's own optional ``u_clamp`` is the one exception, because it is part of the
PID's anti-windup).

Hot path: update() is numpy over the 7 joints with preallocated buffers; the
returned effort is a new array the caller may keep.
"""
from __future__ import annotations

import array
import math
from typing import Any, ClassVar, Mapping, NamedTuple

import numpy as np

from panda_bench_sim.config import ConfigError, as_float, as_str, as_vector, check_keys
from panda_bench_sim.panda import JOINT_NAMES, N_JOINTS, Q_MAX, Q_MIN

from .pid import ANTIWINDUP_STRATEGIES, Pid
from .trajectory import Trajectory

__all__ = ["Controller", "JointPositionController", "JointVelocityController", "JointEffortController",
           "ActiveInferenceController", "ModelReferenceAdaptiveController", "CONTROLLERS", "make_controller",
           "ParamSpec", "Range", "validate_parameters", "aic_step", "mrac_signals"]

_INF = math.inf

UNCONFIGURED = "unconfigured"
INACTIVE = "inactive"
ACTIVE = "active"


# ---------------------------------------------------------------------------- parameters
class Range(NamedTuple):
    """Allowed numeric range of a parameter (inclusive unless ``lo_exclusive``); ``allow_inf`` admits ±inf."""

    lo: float = -_INF
    hi: float = _INF
    lo_exclusive: bool = False
    allow_inf: bool = False

    def describe(self) -> str:
        lo = "(" if self.lo_exclusive else "["
        return f"{lo}{self.lo}, {self.hi}]"


class ParamSpec(NamedTuple):
    """A declared parameter: ``default``, ``description``, ``range``.

    The default's type fixes the kind: a tuple of 7 floats is a per-joint
    vector (a scalar is accepted and broadcast), a float a scalar, a str a
    choice whose ``range`` is the tuple of allowed strings.
    """

    default: Any
    description: str
    range: Any

    @property
    def kind(self) -> str:
        if isinstance(self.default, str):
            return "choice"
        if isinstance(self.default, tuple):
            return "vector"
        return "scalar"


NONNEG = Range(0.0)
POSITIVE = Range(0.0, lo_exclusive=True)
ANY = Range(allow_inf=True)
PERIOD = Range(0.0, 1.0, lo_exclusive=True)


def _vec(*values: float) -> tuple[float, ...]:
    """A per-joint default; one value is repeated for all joints."""
    if len(values) == 1:
        values = values * N_JOINTS
    assert len(values) == N_JOINTS
    return tuple(float(v) for v in values)


def _check_number(value: Any, source: str, key: str, rng: Range) -> float:
    """One number within ``rng``; ±inf only where the range allows it (clamps)."""
    if rng.allow_inf and isinstance(value, (int, float)) and not isinstance(value, bool) and math.isinf(value):
        return float(value)
    return as_float(value, source, key, min_value=None if math.isinf(rng.lo) else rng.lo,
                    max_value=None if math.isinf(rng.hi) else rng.hi, exclusive_min=rng.lo_exclusive)


def _check_vector(value: Any, source: str, key: str, rng: Range) -> np.ndarray:
    """A scalar or a list of 7 numbers within ``rng`` (→ float64 (7,)), or a ConfigError naming the key."""
    if isinstance(value, (np.ndarray, array.array)):  # rclpy returns double arrays as array.array
        value = value.tolist()
    if rng.allow_inf:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value] * N_JOINTS
        if not isinstance(value, (list, tuple)) or len(value) != N_JOINTS:
            got = len(value) if isinstance(value, (list, tuple)) else repr(value)
            raise ConfigError(source, key, f"expected a number or a list of {N_JOINTS} numbers, got {got}")
        return np.array([_check_number(v, source, f"{key}[{i}]", rng) for i, v in enumerate(value)])
    out = as_vector(value, source, key, N_JOINTS, min_value=None if math.isinf(rng.lo) else rng.lo,
                    exclusive_min=rng.lo_exclusive)
    if not math.isinf(rng.hi):
        for i, v in enumerate(out):
            if v > rng.hi:
                raise ConfigError(source, f"{key}[{i}]", f"must be <= {rng.hi}, got {v}")
    return out


def validate_parameters(specs: Mapping[str, ParamSpec], params: Mapping[str, Any] | None,
                        source: str = "<params>") -> dict[str, Any]:
    """Defaults overlaid with ``params``, every value checked and typed (vectors → float64 (7,))."""
    if params is not None and not isinstance(params, Mapping):
        raise ConfigError(source, "", f"expected a mapping of parameters, got {type(params).__name__}")
    params = dict(params or {})
    check_keys(params, specs, source)
    out: dict[str, Any] = {}
    for key, spec in specs.items():
        value = params.get(key, spec.default)
        kind = spec.kind
        if kind == "choice":
            out[key] = as_str(value, source, key, choices=spec.range)
        elif kind == "vector":
            out[key] = _check_vector(value, source, key, spec.range)
        else:
            out[key] = _check_number(value, source, key, spec.range)
    return out


def _check_order(values: dict, source: str, lo_key: str, hi_key: str) -> None:
    if lo_key in values and hi_key in values:
        bad = np.flatnonzero(np.asarray(values[lo_key]) > np.asarray(values[hi_key]))
        if bad.size:
            i = int(bad[0])
            raise ConfigError(source, f"{lo_key}[{i}]", f"must be <= {hi_key}[{i}]")


# ---------------------------------------------------------------------------- base class
class Controller:
    """Base of all controller cores: lifecycle, parameter validation, reference bookkeeping.

    Subclasses set :attr:`name`, :attr:`PARAMETERS`, :attr:`COMMAND_INTERFACE`
    and implement ``_on_configure``, ``_on_activate``, ``_compute`` and the
    diagnostics pair ``_labels`` / ``state_values``.
    """

    name: ClassVar[str] = ""
    PARAMETERS: ClassVar[dict[str, ParamSpec]] = {}
    #: What the values of ``<controller>/commands`` (:meth:`set_command`) mean.
    COMMAND_INTERFACE: ClassVar[str] = "position"

    def __init__(self, model: Any = None):
        if model is not None and not callable(getattr(model, "inverse_dynamics", None)):
            raise TypeError(f"{self.name}: model must provide inverse_dynamics(q, qd, qdd)")
        self.model = model
        self._lifecycle = UNCONFIGURED
        self._source = "<params>"
        self.params: dict[str, Any] = {}
        self._trajectory: Trajectory | None = None
        self._command: np.ndarray | None = None
        self._hold_q = np.zeros(N_JOINTS)
        self._last_q: np.ndarray | None = None
        self._t_prev = 0.0
        self._zeros = np.zeros(N_JOINTS)  # read-only stand-in for "no velocity / acceleration"
        self._zeros.flags.writeable = False
        self._labels_cache: tuple[str, ...] | None = None

    # ------------------------------------------------------------------ lifecycle
    @property
    def lifecycle_state(self) -> str:
        """``"unconfigured"``, ``"inactive"`` or ``"active"``."""
        return self._lifecycle

    @property
    def is_active(self) -> bool:
        return self._lifecycle == ACTIVE

    @classmethod
    def validate(cls, params: Mapping[str, Any] | None = None, source: str = "<params>") -> dict[str, Any]:
        """Check ``params`` without building a controller; returns the typed, defaulted values."""
        values = validate_parameters(cls.PARAMETERS, params, source)
        cls._check_consistency(values, source)
        return values

    @classmethod
    def _check_consistency(cls, values: dict, source: str) -> None:
        """Cross-parameter checks (e.g. clamp order); per-key checks are in :func:`validate_parameters`."""

    def configure(self, params: Mapping[str, Any] | None = None, source: str = "<params>") -> None:
        """Validate ``params`` (flat, unknown keys rejected) and build the law; → inactive."""
        if self._lifecycle == ACTIVE:
            raise RuntimeError(f"{self.name}: cannot configure while active; deactivate first")
        values = self.validate(params, source)
        self._source = source
        self.params = values
        self._on_configure(values)
        self._lifecycle = INACTIVE

    def activate(self, t: float, q: np.ndarray, qd: np.ndarray) -> None:
        """Reset all state from the first measurement and start holding ``q`` until a reference arrives."""
        if self._lifecycle == UNCONFIGURED:
            raise RuntimeError(f"{self.name}: configure() before activate()")
        q = _measurement(q, "q")
        qd = _measurement(qd, "qd")
        self._hold_q = q.copy()
        self._last_q = q.copy()
        self._t_prev = float(t)
        self._on_activate(float(t), q, qd)
        self._lifecycle = ACTIVE

    def deactivate(self) -> None:
        """Stop commanding: → inactive, zero effort from now on."""
        if self._lifecycle == ACTIVE:
            self._lifecycle = INACTIVE

    # ------------------------------------------------------------------ references
    def set_reference(self, trajectory: Trajectory | None) -> None:
        """Follow ``trajectory`` (absolute sim time); ``None`` holds the last measured position."""
        if trajectory is None:
            self._trajectory = None
            self._command = None
            if self._last_q is not None:
                self._hold_q = self._last_q.copy()
            self._on_hold_changed()
            return
        if tuple(trajectory.joint_names) != JOINT_NAMES:
            raise ValueError(f"{self.name}: trajectory joints {list(trajectory.joint_names)} are not in "
                             f"{list(JOINT_NAMES)} order; build it with Trajectory.from_points")
        self._trajectory = trajectory
        self._command = None

    def set_command(self, values) -> None:
        """``<controller>/commands``: a constant 7-vector in the :attr:`COMMAND_INTERFACE`; replaces the trajectory."""
        values = np.array(values, dtype=float).reshape(-1)
        if values.shape != (N_JOINTS,):
            raise ValueError(f"{self.name}: command needs {N_JOINTS} values, got {values.size}")
        if not np.isfinite(values).all():
            raise ValueError(f"{self.name}: command contains non-finite values")
        self._command = values
        self._trajectory = None

    @property
    def reference_mode(self) -> str:
        """``"trajectory"``, ``"command"`` or ``"hold"`` (the activation / last measured pose)."""
        if self._trajectory is not None:
            return "trajectory"
        return "command" if self._command is not None else "hold"

    @property
    def trajectory(self) -> Trajectory | None:
        return self._trajectory

    def _position_goal(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """``(q_d, q̇_d, q̈_d, velocity_given)`` for controllers whose command is a position.

        ``velocity_given`` is True only for a trajectory whose points carry
        velocities; a command or the hold pose is a bare position.
        """
        traj = self._trajectory
        if traj is not None:
            q_d, qd_d, qdd_d = traj.sample(t)
            return q_d, qd_d, qdd_d, traj.velocities is not None
        cmd = self._command
        z = self._zeros
        return (self._hold_q if cmd is None else cmd), z, z, False

    # ------------------------------------------------------------------ update
    def update(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Effort (7,) for the measurement at time ``t``; zeros unless active.

        ``q`` and ``qd`` are float arrays in ``JOINT_NAMES`` order (not
        re-validated here: this is the 1 kHz path).
        """
        if self._lifecycle != ACTIVE:
            return np.zeros(N_JOINTS)
        tau = self._compute(t, q, qd)
        self._last_q = q
        return tau

    def _dt(self, t: float) -> float:
        """Measured period since the previous update; ``period`` when not positive (first tick, repeated stamp)."""
        dt = t - self._t_prev
        self._t_prev = t
        return dt if dt > 0.0 else self._period

    # ------------------------------------------------------------------ diagnostics
    def state_labels(self) -> tuple[str, ...]:
        """Labels of :meth:`state_values`, e.g. ``"p_term/panda_joint1"``; fixed per class."""
        if self._labels_cache is None:
            self._labels_cache = tuple(self._labels())
        return self._labels_cache

    def state_values(self) -> np.ndarray:
        """Internals of the last update as a 1-D float array matching :meth:`state_labels`."""
        raise NotImplementedError

    # ------------------------------------------------------------------ subclass hooks
    _period = 0.001

    def _on_configure(self, values: dict) -> None:
        raise NotImplementedError

    def _on_activate(self, t: float, q: np.ndarray, qd: np.ndarray) -> None:
        raise NotImplementedError

    def _on_hold_changed(self) -> None:
        """Hook: the hold pose changed (effort controller caches its hold torque)."""

    def _compute(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _labels(self) -> list[str]:
        raise NotImplementedError


def _measurement(x, what: str) -> np.ndarray:
    x = np.array(x, dtype=float).reshape(-1)
    if x.shape != (N_JOINTS,) or not np.isfinite(x).all():
        raise ValueError(f"{what}: expected {N_JOINTS} finite values, got {x!r}")
    return x


def _per_joint(prefix: str) -> list[str]:
    return [f"{prefix}/{j}" for j in JOINT_NAMES]


# ---------------------------------------------------------------------------- PID controllers
def _pid_parameters(p, d, description: str) -> dict[str, ParamSpec]:
    return {
        "p": ParamSpec(_vec(*p), f"proportional gain per joint ({description})", NONNEG),
        "i": ParamSpec(_vec(0.0), "integral gain per joint", NONNEG),
        "d": ParamSpec(_vec(*d), "derivative gain per joint", NONNEG),
        "i_clamp_min": ParamSpec(_vec(0.0), "lower bound of the integral contribution (legacy only); "
                                 "ROS 1 default 0 silently disables the integral: widen it to use i", ANY),
        "i_clamp_max": ParamSpec(_vec(0.0), "upper bound of the integral contribution (legacy only); "
                                 "ROS 1 default 0 silently disables the integral: widen it to use i", ANY),
        "u_clamp_min": ParamSpec(_vec(-_INF), "lower output clamp of the PID (anti-windup; the plant "
                                 "clamps to the effort limits anyway)", ANY),
        "u_clamp_max": ParamSpec(_vec(_INF), "upper output clamp of the PID", ANY),
        "antiwindup": ParamSpec("legacy", "integral strategy: legacy (ROS 1), none, back_calculation, "
                                "conditional_integration", ANTIWINDUP_STRATEGIES),
        "tracking_time_constant": ParamSpec(_vec(0.0), "T_t of back_calculation, s; 0 selects sqrt(d/i) "
                                            "(or p/i when d = 0)", NONNEG),
        "period": ParamSpec(0.001, "nominal control period, s, used when the measured period is not "
                            "positive (first update at the activation stamp)", PERIOD),
    }


class _PidController(Controller):
    """Shared configuration of the PID-based controllers."""

    @classmethod
    def _check_consistency(cls, values: dict, source: str) -> None:
        _check_order(values, source, "i_clamp_min", "i_clamp_max")
        _check_order(values, source, "u_clamp_min", "u_clamp_max")

    def _on_configure(self, v: dict) -> None:
        self._period = v["period"]
        self.pid = Pid(v["p"], v["i"], v["d"], i_clamp_min=v["i_clamp_min"], i_clamp_max=v["i_clamp_max"],
                       u_clamp_min=v["u_clamp_min"], u_clamp_max=v["u_clamp_max"],
                       antiwindup=v["antiwindup"], tracking_time_constant=v["tracking_time_constant"])
        self._e = np.zeros(N_JOINTS)
        self._e_dot = np.zeros(N_JOINTS)
        self._target = np.zeros(N_JOINTS)

    def _on_activate(self, t, q, qd) -> None:
        self.pid.reset()
        self._e.fill(0.0)
        self._target[:] = q

    def _labels(self) -> list[str]:
        return (_per_joint("setpoint") + _per_joint("error") + _per_joint("p_term")
                + _per_joint("i_term") + _per_joint("d_term"))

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

    def _compute(self, t, q, qd):
        dt = self._dt(t)
        q_d, qd_d, _, velocity_given = self._position_goal(t)
        target, e = self._target, self._e
        # Target clamped to the joint limits, as ROS 1 enforceJointLimits does.
        np.minimum(q_d, Q_MAX, out=target)
        np.maximum(target, Q_MIN, out=target)
        np.subtract(target, q, out=e)
        if velocity_given:
            np.subtract(qd_d, qd, out=self._e_dot)
            return self.pid.compute(e, dt, self._e_dot)
        return self.pid.compute(e, dt)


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
        "k_pos": ParamSpec(_vec(10.0), "outer position-loop gain per joint, 1/s (placeholder; 0 = pure "
                           "velocity controller)", NONNEG),
    }

    def _on_configure(self, v: dict) -> None:
        super()._on_configure(v)
        self._k_pos = v["k_pos"]

    def _compute(self, t, q, qd):
        dt = self._dt(t)
        target, e = self._target, self._e
        if self._command is not None and self._trajectory is None:
            target[:] = self._command  # v_cmd given directly
        else:
            q_d, qd_d, _, _ = self._position_goal(t)
            np.minimum(q_d, Q_MAX, out=e)
            np.maximum(e, Q_MIN, out=e)
            e -= q
            np.multiply(self._k_pos, e, out=target)
            target += qd_d
        np.subtract(target, qd, out=e)
        return self.pid.compute(e, dt)


# ---------------------------------------------------------------------------- effort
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
        return _per_joint("effort")

    def state_values(self) -> np.ndarray:
        return self._tau.copy()


# ---------------------------------------------------------------------------- AIC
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


def _compile_linear(step, n_in: int, n: int = N_JOINTS) -> np.ndarray:
    """Matrix A with ``concat(step(*blocks(z))) == A @ z`` for a step that is linear in its inputs.

    ``z`` is ``n_in`` blocks of ``n`` joints; column c of A is the step's
    response to the unit vector e_c. Only valid for steps without constant
    terms (checked: the response to z = 0 must be 0).
    """
    z = np.zeros(n_in * n)
    if any(np.any(b != 0) for b in step(*z.reshape(n_in, n))):
        raise ValueError("step is not linear (non-zero response to zero input)")
    cols = []
    for c in range(n_in * n):
        z[:] = 0.0
        z[c] = 1.0
        cols.append(np.concatenate([np.broadcast_to(b, (n,)) for b in step(*z.reshape(n_in, n))]))
    return np.ascontiguousarray(np.array(cols).T)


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
        "sigma_q": ParamSpec(_vec(1.0), "variance σ_q of the position sensory prediction error", POSITIVE),
        "sigma_qdot": ParamSpec(_vec(1.0), "variance σ_q' of the velocity sensory prediction error", POSITIVE),
        "sigma_mu": ParamSpec(_vec(5.0), "variance σ_μ of the first-order state prediction error", POSITIVE),
        "sigma_mudot": ParamSpec(_vec(10.0), "variance σ_μ' of the second-order state prediction error", POSITIVE),
        "k_mu": ParamSpec(11.67, "belief update (perception) learning rate k_μ", NONNEG),
        "k_a": ParamSpec(700.0, "action learning rate k_a (Gazebo reference code; real robot 200)", NONNEG),
        "period": ParamSpec(0.001, "integration step h, s (fixed, as in the reference code)", PERIOD),
        "beta": ParamSpec(_vec(1.0), "attractor rate β of the generative model f(μ) = β(μ_d − μ), 1/s "
                          "(1 = reference code)", POSITIVE),
    }

    def _on_configure(self, v: dict) -> None:
        self._period = v["period"]
        self._beta = v["beta"]
        self._sig = np.stack((v["sigma_q"], v["sigma_qdot"], v["sigma_mu"], v["sigma_mudot"]))
        gains = dict(sigma_q=v["sigma_q"], sigma_qdot=v["sigma_qdot"], sigma_mu=v["sigma_mu"],
                     sigma_mudot=v["sigma_mudot"], k_mu=v["k_mu"], k_a=v["k_a"], h=v["period"], beta=v["beta"])
        self._A = _compile_linear(lambda *z: aic_step(*z, **gains), 7)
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
                self._z[k * n:(k + 1) * n] = _measurement(value, ("mu", "mu_p", "mu_pp", "u")[k])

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
        return (["free_energy"] + _per_joint("mu") + _per_joint("mu_p") + _per_joint("mu_pp")
                + _per_joint("mu_d") + _per_joint("e_q") + _per_joint("e_qdot") + _per_joint("u"))

    def state_values(self) -> np.ndarray:
        e_q, e_qd, _, _ = self.prediction_errors()
        z = self._z
        return np.concatenate(([self.free_energy()], z[0:21], self._z_prev[42:49], e_q, e_qd, z[21:28]))


# ---------------------------------------------------------------------------- MRAC
K1_SUMS = ("position_quirk", "velocity")


def mrac_signals(q, qd, q_r, x, *, p2, p3, alpha1, alpha2, h):
    """The linear part of an MRAC tick, literally: returns ``(q_e, f, x_new)``.

    ``q_e = p2 (q_r − q) + p3 (0 − q̇)``; ``f = α1 q_e + α2 x`` with the x of
    BEFORE this tick; ``x_new = x + h q_e``.
    """
    q_e = p2 * (q_r - q) + p3 * (0.0 - qd)
    f = alpha1 * q_e + alpha2 * x
    x_new = x + h * q_e
    return q_e, f, x_new


class ModelReferenceAdaptiveController(Controller):
    """Decentralised MRAC of the AIC paper's reference code, REFERENCE.md §7.

    Reference model q̈_m + 2ζω q̇_m + ω² q_m = ω² q_r enters only through
    p2 = 1/(2ω²) and p3 = 1/(4ζω) + 1/(4ζω³). q_r = reference position, q̇_r = 0.
    Tick k, in this order (x, S_q, S_q̇, S_qr hold ticks 0…k−1 on entry)::

        q_e = p2 (q_r − q) + p3 (0 − q̇)
        f   = α1 q_e + α2 x                     # x before this tick's update
        x  ← x + h q_e
        K0  = E01 (q_e qᵀ)  + E02 S_q           # S_q = Σ_{j<k} q_e qᵀ
        K1  = E11 (q_e q̇ᵀ) + E12 S_q⁺           # "position_quirk": S_q⁺ = S_q + q_e qᵀ, INCLUDING tick k
            = E11 (q_e q̇ᵀ) + E12 S_q̇            # "velocity": S_q̇ = Σ_{j<k} q_e q̇ᵀ (excluding, like S_q)
        Q0  = F01 (q_e q_rᵀ) + F02 S_qr          # S_qr = Σ_{j<k} q_e q_rᵀ
        τ   = K0 q + K1 q̇ + Q0 q_r + f
        S_q ← S_q + q_e qᵀ,  S_q̇ ← S_q̇ + q_e q̇ᵀ,  S_qr ← S_qr + q_e q_rᵀ   # now Σ_{j≤k}

    The sums are plain sums over ticks (no h). E.., F.. are diagonal, applied
    as elementwise row scalings. How the hot path computes this:

    * ``(q_e, f, x_new)`` is linear in ``v = [q, q̇, q_r, x]``: :func:`mrac_signals`
      is compiled once into a (21, 28) matrix.
    * The three sums live side by side in one (7, 21) array
      ``U = [S_q | S_v | S_qr]`` (S_v = S_q̇, or a second copy of S_q for
      the quirk) and the signals in ``w = [q; q̇; q_r]``; τ is evaluated
      without forming K0/K1/Q0, using (q_e vᵀ) v = q_e (v·v)::

          τ = (G ⊙ U) w + q_e ⊙ (e01 |q|² + e11 |q̇|² + f01 |q_r|² [+ e12 (q·q̇)]) + f

      with G = [e02 | e12 | f02] the blocks' row scalings and the bracket
      the quirk's tick-k term of S_q⁺ q̇.

    :meth:`gains` forms K0, K1, Q0 explicitly (diagnostics, tests).
    """

    name = "mrac"
    COMMAND_INTERFACE = "position"
    PARAMETERS = {
        "alpha1": ParamSpec(_vec(40, 200, 40, 200, 200, 200, 40), "α1: weight of q_e in the auxiliary signal f",
                            NONNEG),
        "alpha2": ParamSpec(_vec(4.0), "α2: weight of the integral x of q_e in f", NONNEG),
        "e01": ParamSpec(_vec(20, 40, 20, 40, 20, 40, 20), "proportional adaptation rate of K0", NONNEG),
        "e02": ParamSpec(_vec(2, 4, 2, 4, 2, 4, 2), "summed adaptation rate of K0", NONNEG),
        "e11": ParamSpec(_vec(10, 20, 10, 20, 10, 20, 10), "proportional adaptation rate of K1", NONNEG),
        "e12": ParamSpec(_vec(1, 2, 1, 2, 1, 2, 1), "summed adaptation rate of K1", NONNEG),
        "f01": ParamSpec(_vec(10, 10, 10, 10, 50, 50, 50), "proportional adaptation rate of Q0", NONNEG),
        "f02": ParamSpec(_vec(1.0), "summed adaptation rate of Q0", NONNEG),
        "omega": ParamSpec(2.0, "reference model natural frequency ω, rad/s", POSITIVE),
        "zeta": ParamSpec(1.0, "reference model damping ratio ζ", POSITIVE),
        "period": ParamSpec(0.001, "integration step h of x, s (fixed, as in the reference code)", PERIOD),
        "k1_sum": ParamSpec("position_quirk", "sum in K1: position_quirk (reference code: Σ q_e qᵀ including "
                            "this tick) or velocity (textbook: Σ_{j<k} q_e q̇ᵀ)", K1_SUMS),
    }

    def _on_configure(self, v: dict) -> None:
        h, w, z = v["period"], v["omega"], v["zeta"]
        n = N_JOINTS
        self._period = h
        self.p2 = 1.0 / (2.0 * w**2)
        self.p3 = 1.0 / (4.0 * z * w) + 1.0 / (4.0 * z * w**3)
        self._quirk = v["k1_sum"] == "position_quirk"
        self._e01, self._e02, self._e11, self._e12 = v["e01"], v["e02"], v["e11"], v["e12"]
        self._f01, self._f02 = v["f01"], v["f02"]
        sig = dict(p2=self.p2, p3=self.p3, alpha1=v["alpha1"], alpha2=v["alpha2"], h=h)
        self._L = _compile_linear(lambda *z: mrac_signals(*z, **sig), 4)
        ones = np.ones(n)
        # G (7, 21): row scalings E02, E12, F02 of the three sum blocks of U.
        self._G = np.hstack([np.outer(g, ones) for g in (self._e02, self._e12, self._f02)])
        # H (7, 28): H [w ⊙ w; q ⊙ q̇] = e01 |q|² + e11 |q̇|² + f01 |q_r|² (+ e12 q·q̇ for the quirk).
        blocks = [self._e01, self._e11, self._f01, self._e12 if self._quirk else 0.0 * ones]
        self._H = np.hstack([np.outer(g, ones) for g in blocks])
        self._v = np.zeros(4 * n)        # [q, q̇, q_r, x]; w = v[:21]
        self._sig = np.zeros(3 * n)      # [q_e, f, x_new]
        self._w2 = np.zeros(4 * n)       # [w ⊙ w, q ⊙ q̇]
        self._U = np.zeros((n, 3 * n))   # [S_q | S_v | S_qr], Σ_{j<k} on entry to a tick
        self._P = np.zeros((n, 3 * n))   # this tick's products q_e [q; v; q_r]ᵀ
        self._GU = np.zeros((n, 3 * n))
        self._tmp = np.zeros(n)
        # Persistent views into the buffers (creating a view costs as much as a small ufunc).
        vv, sg = self._v, self._sig
        self._vq, self._vqd, self._vqr, self._vx, self._w = vv[:n], vv[n:2 * n], vv[2 * n:3 * n], vv[3 * n:], vv[:3 * n]
        self._qe, self._f, self._x_new = sg[:n], sg[n:2 * n], sg[2 * n:]
        self._qe_col = sg[:n].reshape(n, 1)
        self._w2a, self._w2b = self._w2[:3 * n], self._w2[3 * n:]
        self._P_q, self._P_v = self._P[:, :n], self._P[:, n:2 * n]

    q_e = property(lambda self: self._sig[:N_JOINTS].copy(), doc="weighted error q_e of the last tick")
    f = property(lambda self: self._sig[N_JOINTS:2 * N_JOINTS].copy(), doc="auxiliary signal f of the last tick")
    x = property(lambda self: self._v[3 * N_JOINTS:].copy(), doc="integral x of q_e, after the last tick")

    def _on_activate(self, t, q, qd) -> None:
        for a in (self._v, self._sig, self._w2, self._U, self._P):
            a.fill(0.0)

    def _compute(self, t, q, qd):
        q_r, _, _, _ = self._position_goal(t)
        U, P, tmp, w = self._U, self._P, self._tmp, self._w
        self._vq[:] = q
        self._vqd[:] = qd
        self._vqr[:] = q_r
        # [q_e, f, x_new] = mrac_signals(q, q̇, q_r, x): f uses x BEFORE this tick's update ...
        self._L.dot(self._v, out=self._sig)
        # ... then x ← x + h q_e
        self._vx[:] = self._x_new
        # Summed parts with Σ_{j<k} (U not yet updated): e02 S_q q + e12 S_v q̇ + f02 S_qr q_r
        np.multiply(self._G, U, out=self._GU)
        tau = self._GU.dot(w)
        # Proportional parts: (E01 q_e qᵀ) q + (E11 q_e q̇ᵀ) q̇ + (F01 q_e q_rᵀ) q_r [+ quirk tick-k term]
        np.multiply(w, w, out=self._w2a)
        np.multiply(q, qd, out=self._w2b)
        self._H.dot(self._w2, out=tmp)
        tmp *= self._qe
        tau += tmp
        tau += self._f
        # Now include tick k in the sums: U += q_e [q; v; q_r]ᵀ with v = q (quirk) or q̇ (velocity).
        np.multiply(self._qe_col, w, out=P)
        if self._quirk:
            self._P_v[...] = self._P_q
        U += P
        return tau

    def gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(K0, K1, Q0)`` of the last update, formed explicitly (diagnostics, tests).

        After :meth:`update` the sums already include tick k, so the tick-k
        products ``P`` are subtracted to recover Σ_{j<k}.
        """
        n = N_JOINTS
        P, U, qe, w = self._P, self._U, self.q_e, self._v
        e01, e02, e11, e12 = (a[:, None] for a in (self._e01, self._e02, self._e11, self._e12))
        f01, f02 = self._f01[:, None], self._f02[:, None]
        P_q, P_qd, P_qr = np.outer(qe, w[:n]), np.outer(qe, w[n:2 * n]), np.outer(qe, w[2 * n:3 * n])
        K0 = e01 * P_q + e02 * (U[:, :n] - P[:, :n])
        if self._quirk:
            K1 = e11 * P_qd + e12 * U[:, :n]                      # Σ_{j≤k} q_e qᵀ
        else:
            K1 = e11 * P_qd + e12 * (U[:, n:2 * n] - P[:, n:2 * n])  # Σ_{j<k} q_e q̇ᵀ
        Q0 = f01 * P_qr + f02 * (U[:, 2 * n:] - P[:, 2 * n:])
        return K0, K1, Q0

    def _labels(self) -> list[str]:
        return (_per_joint("q_e") + _per_joint("f") + _per_joint("x") + _per_joint("K0_diag")
                + _per_joint("K1_diag") + _per_joint("Q0_diag") + ["K0_norm", "K1_norm", "Q0_norm"])

    def state_values(self) -> np.ndarray:
        K0, K1, Q0 = self.gains()
        return np.concatenate((self.q_e, self.f, self.x, np.diag(K0), np.diag(K1), np.diag(Q0),
                               [np.linalg.norm(K0), np.linalg.norm(K1), np.linalg.norm(Q0)]))


# ---------------------------------------------------------------------------- registry
CONTROLLERS: dict[str, type[Controller]] = {
    JointPositionController.name: JointPositionController,
    JointVelocityController.name: JointVelocityController,
    JointEffortController.name: JointEffortController,
    ActiveInferenceController.name: ActiveInferenceController,
    ModelReferenceAdaptiveController.name: ModelReferenceAdaptiveController,
}


def make_controller(name: str, model: Any = None) -> Controller:
    """An unconfigured controller by registry name; ``model`` is used by the effort controller."""
    cls = CONTROLLERS.get(name)
    if cls is None:
        raise ConfigError("controller", name, f"unknown controller; known: {', '.join(CONTROLLERS)}")
    return cls(model=model)
