"""The base of every controller core: lifecycle, declared parameters, validation; no ROS imports.

Every controller maps a measurement ``(t, q, q̇)`` to a joint effort (docs/design.md,
"Controllers"); the ROS node and the in-process engine drive the same objects,
so the law is tested here without DDS.

Lifecycle (as a ros2_control ``ControllerInterface``)::

    unconfigured --configure()--> inactive --activate(t, q, q̇)--> active
                                  ^                                  |
                                  +-----------deactivate()-----------+

* :meth:`Controller.configure` validates a flat parameter dict against the
  class's :attr:`~Controller.PARAMETERS` (declared-parameter style: default,
  description, range) and raises :class:`~panda_bench_sim.contract.config.ConfigError`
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

Hot path: a law's arithmetic is one compiled kernel (numba, ``cache=True``) over
preallocated arrays, called from ``_compute``; the reference is sampled inside it
with :func:`~panda_bench_sim.contract.trajectory.sample_into` on
:meth:`Controller._reference_arrays`. The node and every engine call the same
kernel, so they compute the same bits. The returned effort is a new array the
caller may keep.
"""
from __future__ import annotations

import array
import math
from typing import Any, ClassVar, Mapping, NamedTuple

import numpy as np

from panda_bench_sim.contract.compiled import njit
from panda_bench_sim.contract.config import ConfigError, as_float, as_str, as_vector, check_keys
from panda_bench_sim.contract.panda import JOINT_NAMES, N_JOINTS
from panda_bench_sim.contract.trajectory import Trajectory, sample_into
from panda_bench_sim.dynamics import MODEL_ROWS

__all__ = ["Controller", "ParamSpec", "Range", "validate_parameters", "NONNEG", "POSITIVE", "ANY", "PERIOD",
           "joint_vector", "per_joint", "check_measurement", "check_order", "model_work", "goal_into",
           "law_work"]

INF = math.inf

UNCONFIGURED = "unconfigured"
INACTIVE = "inactive"
ACTIVE = "active"


# ---------------------------------------------------------------------------- parameters
class Range(NamedTuple):
    """Allowed numeric range of a parameter (inclusive unless ``lo_exclusive``); ``allow_inf`` admits ±inf."""

    lo: float = -INF
    hi: float = INF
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


def joint_vector(*values: float) -> tuple[float, ...]:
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


def check_order(values: dict, source: str, lo_key: str, hi_key: str) -> None:
    if lo_key in values and hi_key in values:
        bad = np.flatnonzero(np.asarray(values[lo_key]) > np.asarray(values[hi_key]))
        if bad.size:
            i = int(bad[0])
            raise ConfigError(source, f"{lo_key}[{i}]", f"must be <= {hi_key}[{i}]")



# ---------------------------------------------------------------------------- base class
class Controller:
    """Base of all controller cores: lifecycle, parameter validation, reference bookkeeping.

    Subclasses set :attr:`name`, :attr:`PARAMETERS`, :attr:`COMMAND_INTERFACE`
    (and :attr:`MODEL_METHODS` if they use the nominal model) and implement
    ``_on_configure``, ``_on_activate``, ``_compute`` and the diagnostics pair
    ``_labels`` / ``state_values``.
    """

    name: ClassVar[str] = ""
    PARAMETERS: ClassVar[dict[str, ParamSpec]] = {}
    #: What the values of ``<controller>/commands`` (:meth:`set_command`) mean.
    COMMAND_INTERFACE: ClassVar[str] = "position"
    #: Methods of the nominal model (``panda_bench_sim.core.PandaModel``) the law calls, e.g.
    #: ``("inverse_dynamics",)``; non-empty = the node and the engine hand the controller the nominal
    #: model of the plant preset (never the plant itself).
    MODEL_METHODS: ClassVar[tuple[str, ...]] = ()
    #: The model is needed only to follow a trajectory (the effort controller forwards commands without).
    MODEL_OPTIONAL: ClassVar[bool] = False
    #: The torque interfaces the law's effort means something on (panda_bench_sim.scenario.INTERFACES): "raw",
    #: the motor torque, and "fci", Franka's torque without gravity and friction. A law taking both gets, on
    #: fci, a nominal model without gravity and friction, so a model-based law drops those terms by itself;
    #: one that adds them from anywhere else declares ("raw",).
    INTERFACES: ClassVar[tuple[str, ...]] = ("raw", "fci")
    #: A plugin's own default gain file, relative to the directory of the class's module (built-ins
    #: use config/controllers/<name>[.<plant>].yaml); None = the declared defaults.
    GAINS_FILE: ClassVar[str | None] = None

    def __init__(self, model: Any = None):
        if model is not None:
            for method in self.MODEL_METHODS or ("inverse_dynamics",):
                if not callable(getattr(model, method, None)):
                    raise TypeError(f"{self.name}: model must provide {method}(...)")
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
        # (what the law follows: trajectory, command or hold pose; its _reference_arrays()): all three are
        # replaced, never mutated, so the object's identity says whether the arrays still apply.
        self._reference_cache: tuple[Any, tuple[np.ndarray, np.ndarray, bool]] | None = None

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
        if self.MODEL_METHODS and not self.MODEL_OPTIONAL and self.model is None:
            raise ConfigError(source, "model", f"{self.name} needs the nominal model "
                              f"({', '.join(self.MODEL_METHODS)}); build it with gains.build_controller")
        values = self.validate(params, source)
        self._source = source
        self.params = values
        self._on_configure(values)
        self._lifecycle = INACTIVE

    #: Attributes (numpy arrays) holding the run's state (beliefs, integrators, adaptive gains): a live
    #: parameter change keeps their values, as a ros2_control controller keeps its state on a gain update.
    RUN_STATE: ClassVar[tuple[str, ...]] = ()

    def set_parameters(self, changes: Mapping[str, Any], source: str = "<live parameters>") -> dict[str, tuple]:
        """Change parameters of a configured (possibly active) controller: validated as in :meth:`configure`
        (ConfigError naming the key, nothing changed), then the law is rebuilt with the new values while
        :attr:`RUN_STATE` keeps its values. Returns ``{name: (old, new)}`` for the values that changed."""
        if self._lifecycle == UNCONFIGURED:
            raise RuntimeError(f"{self.name}: configure() before set_parameters()")
        values = self.validate({**self.params, **changes}, source)
        changed = {k: (self.params[k], values[k]) for k in changes if not _same_value(self.params[k], values[k])}
        if not changed:
            return {}
        saved = {name: np.array(getattr(self, name), copy=True) for name in self.RUN_STATE}
        self._on_configure(values)
        for name, value in saved.items():
            np.copyto(getattr(self, name), value)  # in place: cores keep views into these buffers
        self.params = values
        return changed

    def activate(self, t: float, q: np.ndarray, qd: np.ndarray) -> None:
        """Reset all state from the first measurement and start holding ``q`` until a reference arrives."""
        if self._lifecycle == UNCONFIGURED:
            raise RuntimeError(f"{self.name}: configure() before activate()")
        q = check_measurement(q, "q")
        qd = check_measurement(qd, "qd")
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

    def _reference_arrays(self) -> tuple[np.ndarray, np.ndarray, bool]:
        """``(coef, ktimes, velocity_given)`` of what the law follows now, for ``sample_into`` in a
        compiled kernel: the trajectory, or the command / hold pose as a one-point trajectory (a bare
        position, so ``velocity_given`` is False), as :meth:`_position_goal` returns them."""
        traj = self._trajectory
        source = traj if traj is not None else self._hold_q if self._command is None else self._command
        cache = self._reference_cache
        if cache is not None and cache[0] is source:  # the 1 kHz path: one identity check
            return cache[1]
        if traj is not None:
            arrays = (*traj.kernel_arrays, traj.velocities is not None)
        else:
            arrays = (*Trajectory.hold(source).kernel_arrays, False)
        self._reference_cache = (source, arrays)
        return arrays

    def compiled_law(self) -> tuple[Any, tuple] | None:
        """``(law, args)`` when the law is one compiled function ``law(t, q, qd, coef, ktimes, work)`` (``args``
        = the last three: the reference as :meth:`_reference_arrays` gives it, and one 2-D float64 array
        with everything else the law keeps, a model's rows included) that does exactly what :meth:`update`
        does on the active controller while its reference stays as it is. The in-process engine calls it
        from its own compiled tick, the node through :meth:`update`: both compute the same bits. None: a
        Python law (plugins)."""
        return None

    def _goal(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q_d, q̇_d, q̈_d)`` for model-based laws: a positions-only reference is a setpoint.

        A step schedule's 1 ms ramp would give thousands of rad/s (and rad/s² at its ends) as
        velocity and acceleration feedforward; the paper's goal switching means "go there", so a
        positions-only trajectory, a command and the hold pose all have q̇_d = q̈_d = 0.
        """
        q_d, qd_d, qdd_d, velocity_given = self._position_goal(t)
        if not velocity_given:
            return q_d, self._zeros, self._zeros
        return q_d, qd_d, qdd_d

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

    def _compute(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _labels(self) -> list[str]:
        raise NotImplementedError


def _same_value(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b))
    return a == b


def check_measurement(x, what: str) -> np.ndarray:
    x = np.array(x, dtype=float).reshape(-1)
    if x.shape != (N_JOINTS,) or not np.isfinite(x).all():
        raise ValueError(f"{what}: expected {N_JOINTS} finite values, got {x!r}")
    return x


def per_joint(prefix: str) -> list[str]:
    return [f"{prefix}/{j}" for j in JOINT_NAMES]


def law_work(n_state_rows: int, parameter_rows: tuple[str, ...], values: Mapping[str, Any]
             ) -> tuple[np.ndarray, np.ndarray]:
    """``(work, state)``: a compiled law's float64 (n_state_rows + len(parameter_rows), 7) work array, its
    run-state rows zero and then one row per named parameter (a scalar repeated on every joint), and the
    view of the state rows (the law's RUN_STATE, which set_parameters restores in place)."""
    work = np.zeros((n_state_rows + len(parameter_rows), N_JOINTS))
    for row, key in enumerate(parameter_rows, n_state_rows):
        work[row] = values[key]
    return work, work[:n_state_rows]


def model_work(model: Any, law_rows: int) -> tuple[np.ndarray, bool]:
    """The work array of a model-based law and whether its compiled kernel applies.

    A nominal model with ``kernel_arrays`` (``panda_bench_sim.core.PandaModel``) has its rows copied to
    the top of one float64 (MODEL_ROWS + ``law_rows``, 7) array, so the kernel gets model, gains and
    state as one argument and calls ``inverse_dynamics_into`` on ``work[:MODEL_ROWS]`` itself. Any other
    model (a test's decoupled one, a user's own object with the methods of ``MODEL_METHODS``) has no such
    arrays: the law then runs its Python arithmetic on the same rows, calling the model's methods.
    """
    arrays = getattr(model, "kernel_arrays", None)
    work = np.zeros((MODEL_ROWS + law_rows, N_JOINTS))
    if arrays is None:
        return work, False
    work[:MODEL_ROWS] = arrays
    return work, True


@njit(cache=True)
def goal_into(coef, ktimes, t, velocity_given, ref):
    """:meth:`Controller._goal` for compiled laws: ``ref`` (3, n) = q_d, q̇_d, q̈_d at ``t`` from
    :meth:`Controller._reference_arrays`; without ``velocity_given`` (a step schedule, a command, the hold
    pose) the reference is a setpoint, q̇_d = q̈_d = 0."""
    n = ref.shape[1]
    sample_into(coef, ktimes, t, ref.reshape(3 * n))
    if not velocity_given:
        for j in range(n):
            ref[1, j] = 0.0
            ref[2, j] = 0.0
