"""Scenarios: how the simulated plant departs from the ideal arm, and the seeded draws (no ROS import).

A scenario (``config/scenarios/<name>.yaml`` or a YAML path) perturbs the plant
core the same way in every engine: the sensor model (what ``joint_states``
carries), actuation (command delay, torque-rate limit, torque noise), model
mismatch (the plant differs from the nominal model the controllers use), a
payload at the flange, randomized pushes and an initial-pose offset. ``ideal``
(every section absent) is the unperturbed plant and costs nothing per tick.

Seeds. Every random draw comes from its own generator, one per purpose
(:data:`STREAMS`): ``SeedSequence(seed, spawn_key=(STREAMS[purpose],))``. The
keys are fixed forever, so a new perturbation (a new purpose) never shifts the
draws of another, and switching one perturbation on or off leaves the others'
numbers alone. Per-tick noise is drawn in blocks of :data:`NOISE_BLOCK` ticks
(a deterministic function of the seed, cheaper than one call per tick).

File format (unknown keys are errors; every section optional):

    description: text
    sensors:
      position_noise_std: rad, scalar or 7 values (Gaussian, per joint, per control tick)
      velocity_noise_std: rad/s, scalar or 7 values (on the simulator's velocity; 0 with velocity_estimate)
      position_resolution: rad (quantization of the measured position; 0 = none)
      velocity_estimate: {cutoff_hz: Hz}   measured velocity = finite difference of the measured
                                            positions through a first-order low-pass at cutoff_hz
    actuation:
      delay_ticks: whole number of control ticks (command stamped k applied at tick k + d)
      torque_rate_limit: N·m/s (|Δτ| ≤ limit · control period on every tick) or null
      torque_noise_std: N·m, scalar or 7 values (added to the command before the limits)
    mismatch:                 plant parameters relative to the nominal model (links 1..7)
      mass_scale / com_scale / inertia_scale: factor, scalar or 7 values   (default 1)
      mass_range / com_range / inertia_range: fraction, scalar or 7 values: each link's factor is
                                              multiplied by 1 + U(−range, +range), drawn from the seed
      friction_scale: factor on the friction magnitude phi1 (scalar or 7)   (default 1)
      damping_scale:  factor on the viscous joint damping (scalar or 7)     (default 1)
    payload:                  a rigid body fixed to the flange (panda_link8)
      mass: kg (> 0)
      com: [x, y, z] m in the flange frame
      inertia: {ixx, iyy, izz, ixy, ixz, iyz} kg·m² about the CoM (physically valid: positive
               definite, principal moments satisfy the triangle inequality)
      known: true puts the payload into the controllers' model too (default false)
    pushes:                   randomized pushes, one per equal slice of the window
      count: how many
      links: [link names]     drawn uniformly
      force: [min, max] N     magnitude, uniform
      duration: [min, max] s  uniform, at most one window slice
      window: [start, end] s  sim time; each push starts uniformly inside its slice and ends in it
                              (start and duration rounded to whole milliseconds)
      direction: sphere | horizontal   uniform on the unit sphere / in the world xy-plane
    initial_offset: rad, scalar or 7 values: the start pose is the task's plus U(−x, +x) per joint
                    (kept 0.01 rad inside the joint limits)
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field

import numpy as np

from .contract.compiled import njit
from .contract.config import ConfigError, as_bool, as_float, as_str, as_vector, check_keys, load_yaml, resolve_named
from .contract.panda import LINK_NAMES, N_JOINTS, Q_MAX, Q_MIN

# Purpose → spawn key of its generator. Never renumber; append new purposes with new keys.
STREAMS: dict[str, int] = {
    "position_noise": 1,
    "velocity_noise": 2,
    "torque_noise": 3,
    "mismatch": 4,
    "pushes": 5,
    "initial_offset": 6,
}
NOISE_BLOCK = 1024  # ticks of noise drawn per generator call
PUSH_DIRECTIONS = ("sphere", "horizontal")
PUSH_STAMP_NS = 1_000_000  # drawn push times are whole milliseconds
OFFSET_MARGIN = 0.01  # rad inside the joint limits for an offset start pose
PUSHABLE_LINKS = LINK_NAMES[1:]

_TOP_KEYS = {"description", "interface", "reflexes", "sensors", "actuation", "mismatch", "payload", "pushes",
             "initial_offset"}
# What the controller's effort_command means (docs/design.md, Torque interface): raw = the motor torque;
# fci = Franka's torque interface, the torque without gravity and friction (the plant adds its internal model's).
INTERFACES = ("raw", "fci")
# What the plant does at the first violation of a limit the robot enforces (config/robot/panda_limits.yaml):
# off = nothing (the analysis still judges the run), stop = end the run there, as the robot's reflexes do.
REFLEXES = ("off", "stop")
_SENSOR_KEYS = {"position_noise_std", "velocity_noise_std", "position_resolution", "velocity_estimate"}
_ACTUATION_KEYS = {"delay_ticks", "torque_rate_limit", "torque_noise_std", "command_filter_hz"}
_MISMATCH_KEYS = {"mass_scale", "com_scale", "inertia_scale", "mass_range", "com_range", "inertia_range",
                  "friction_scale", "damping_scale"}
_PAYLOAD_KEYS = {"mass", "com", "inertia", "known"}
_INERTIA_KEYS = ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")
_PUSH_KEYS = {"count", "links", "force", "duration", "window", "direction"}


def stream(seed: int, purpose: str) -> np.random.Generator:
    """The generator of one purpose for ``seed`` (independent of every other purpose's)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(STREAMS[purpose],))))


def _zeros() -> np.ndarray:
    return np.zeros(N_JOINTS)


def _ones() -> np.ndarray:
    return np.ones(N_JOINTS)


@dataclass(frozen=True)
class SensorModel:
    """What ``joint_states`` carries: truth + noise, quantized, optionally an estimated velocity."""

    position_noise_std: np.ndarray = field(default_factory=_zeros)
    velocity_noise_std: np.ndarray = field(default_factory=_zeros)
    position_resolution: float = 0.0
    velocity_cutoff_hz: float | None = None  # None: the simulator's velocity

    @property
    def exact(self) -> bool:
        """The measurement is the truth (nothing to add, no ground-truth topic needed)."""
        return (not self.position_noise_std.any() and not self.velocity_noise_std.any()
                and self.position_resolution == 0.0 and self.velocity_cutoff_hz is None)


@dataclass(frozen=True)
class Actuation:
    """Between the controller's command and the motors: delay, additive noise, libfranka's low-pass filter,
    effort and torque-rate limits."""

    delay_ticks: int = 0
    torque_rate_limit: float | None = None  # N·m/s
    torque_noise_std: np.ndarray = field(default_factory=_zeros)
    command_filter_hz: float | None = None  # libfranka's first-order low-pass of the command (its default: 100)

    @property
    def exact(self) -> bool:
        return (self.delay_ticks == 0 and self.torque_rate_limit is None and not self.torque_noise_std.any()
                and self.command_filter_hz is None)


@dataclass(frozen=True)
class Mismatch:
    """Plant parameters relative to the nominal model: per-link factors and their draw ranges."""

    mass_scale: np.ndarray = field(default_factory=_ones)
    com_scale: np.ndarray = field(default_factory=_ones)
    inertia_scale: np.ndarray = field(default_factory=_ones)
    mass_range: np.ndarray = field(default_factory=_zeros)
    com_range: np.ndarray = field(default_factory=_zeros)
    inertia_range: np.ndarray = field(default_factory=_zeros)
    friction_scale: np.ndarray = field(default_factory=_ones)
    damping_scale: np.ndarray = field(default_factory=_ones)

    @property
    def links_changed(self) -> bool:
        return any(np.any(v != 1.0) for v in (self.mass_scale, self.com_scale, self.inertia_scale)) or any(
            v.any() for v in (self.mass_range, self.com_range, self.inertia_range))

    @property
    def exact(self) -> bool:
        return not self.links_changed and not np.any(self.friction_scale != 1.0) and not np.any(
            self.damping_scale != 1.0)


@dataclass(frozen=True)
class Payload:
    """A rigid body fixed to the flange; ``known`` puts it into the controllers' model."""

    mass: float
    com: np.ndarray
    inertia: np.ndarray  # 3×3 about the CoM, flange axes
    known: bool = False

    def as_dict(self) -> dict:
        return {"mass": self.mass, "com": self.com.tolist(), "inertia": self.inertia.tolist(), "known": self.known}


@dataclass(frozen=True)
class PushDistribution:
    count: int
    links: tuple[str, ...]
    force: tuple[float, float]
    duration: tuple[float, float]
    window: tuple[float, float]
    direction: str = "sphere"


@dataclass(frozen=True)
class Scenario:
    name: str
    source: str
    text: str
    description: str = ""
    interface: str = "raw"  # INTERFACES
    reflexes: str = "off"  # REFLEXES
    sensors: SensorModel = field(default_factory=SensorModel)
    actuation: Actuation = field(default_factory=Actuation)
    mismatch: Mismatch = field(default_factory=Mismatch)
    payload: Payload | None = None
    pushes: PushDistribution | None = None
    initial_offset: np.ndarray = field(default_factory=_zeros)

    @property
    def publishes_ground_truth(self) -> bool:
        """The sim publishes ``ground_truth/joint_states`` only when the measurement differs from it."""
        return not self.sensors.exact

    @property
    def changes_plant_urdf(self) -> bool:
        return self.mismatch.links_changed or self.payload is not None


@dataclass(frozen=True)
class ScheduledPush:
    """One drawn push: a constant world-frame force on ``link``'s CoM over [start_ns, end_ns)."""

    link: str
    start_ns: int
    end_ns: int
    force: tuple[float, float, float]

    def as_dict(self) -> dict:
        return {"link": self.link, "start_ns": self.start_ns, "end_ns": self.end_ns, "force": list(self.force)}


@dataclass(frozen=True)
class Draws:
    """Every value drawn from the seed for one run (what goes into the bag's metadata)."""

    mass_scale: np.ndarray
    com_scale: np.ndarray
    inertia_scale: np.ndarray
    pushes: tuple[ScheduledPush, ...]
    initial_offset: np.ndarray

    def as_dict(self) -> dict:
        return {"link_mass_scale": self.mass_scale.tolist(), "link_com_scale": self.com_scale.tolist(),
                "link_inertia_scale": self.inertia_scale.tolist(), "pushes": [p.as_dict() for p in self.pushes],
                "initial_offset": self.initial_offset.tolist()}


# ---------------------------------------------------------------------------------------- loading
def _section(data: dict, key: str, allowed, path) -> dict:
    value = data.get(key)
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(path, key, f"expected a mapping, got {value!r}")
    check_keys(value, allowed, path, f"{key}.")
    return value


def _pair(value, path, key: str, min_value: float = 0.0) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ConfigError(path, key, f"expected [min, max], got {value!r}")
    lo = as_float(value[0], path, f"{key}[0]", min_value=min_value)
    hi = as_float(value[1], path, f"{key}[1]", min_value=min_value)
    if hi < lo:
        raise ConfigError(path, key, f"max {hi} is below min {lo}")
    return lo, hi


def _whole(value, path, key: str, min_value: int = 0, what: str = "a whole number") -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(path, key, f"must be {what}, got {value!r}")
    if value < min_value:
        raise ConfigError(path, key, f"must be >= {min_value}, got {value!r}")
    return int(value)


def check_inertia(tensor: np.ndarray, path, key: str) -> None:
    """A physically valid inertia tensor: symmetric positive definite, principal moments obey the triangle
    inequality (each at most the sum of the other two)."""
    eig = np.linalg.eigvalsh(tensor)
    if not eig.min() > 0.0:
        raise ConfigError(path, key, f"not positive definite (principal moments {np.round(eig, 9).tolist()})")
    if eig[2] > eig[0] + eig[1] + 1e-12:
        raise ConfigError(path, key, f"principal moments {np.round(eig, 9).tolist()} violate the triangle "
                          "inequality (no rigid body has them)")


def load_scenario(name_or_path: str) -> Scenario:
    """Load ``config/scenarios/<name>.yaml`` (or a YAML path), validating every key."""
    path = resolve_named("scenarios", name_or_path)
    data = load_yaml(path)
    check_keys(data, _TOP_KEYS, path)
    text = path.read_text()

    s = _section(data, "sensors", _SENSOR_KEYS, path)
    estimate = s.get("velocity_estimate")
    cutoff = None
    if estimate is not None:
        if not isinstance(estimate, dict):
            raise ConfigError(path, "sensors.velocity_estimate",
                              f"expected {{cutoff_hz: Hz}} or null, got {estimate!r}")
        check_keys(estimate, {"cutoff_hz"}, path, "sensors.velocity_estimate.")
        if "cutoff_hz" not in estimate:
            raise ConfigError(path, "sensors.velocity_estimate.cutoff_hz", "missing")
        cutoff = as_float(estimate["cutoff_hz"], path, "sensors.velocity_estimate.cutoff_hz", min_value=0.0,
                          exclusive_min=True)
    sensors = SensorModel(
        position_noise_std=as_vector(s.get("position_noise_std", 0.0), path, "sensors.position_noise_std", N_JOINTS,
                                     min_value=0.0),
        velocity_noise_std=as_vector(s.get("velocity_noise_std", 0.0), path, "sensors.velocity_noise_std", N_JOINTS,
                                     min_value=0.0),
        position_resolution=as_float(s.get("position_resolution", 0.0), path, "sensors.position_resolution",
                                     min_value=0.0),
        velocity_cutoff_hz=cutoff)
    if cutoff is not None and sensors.velocity_noise_std.any():
        raise ConfigError(path, "sensors.velocity_noise_std", "must be 0 with velocity_estimate (the estimate's "
                          "noise comes from the measured positions)")

    a = _section(data, "actuation", _ACTUATION_KEYS, path)
    rate = a.get("torque_rate_limit")
    cutoff_cmd = a.get("command_filter_hz")
    actuation = Actuation(
        command_filter_hz=None if cutoff_cmd is None else as_float(cutoff_cmd, path, "actuation.command_filter_hz",
                                                                   min_value=0.0, exclusive_min=True),
        delay_ticks=_whole(a.get("delay_ticks", 0), path, "actuation.delay_ticks",
                           what="a whole number of control ticks"),
        torque_rate_limit=None if rate is None else as_float(rate, path, "actuation.torque_rate_limit",
                                                              min_value=0.0, exclusive_min=True),
        torque_noise_std=as_vector(a.get("torque_noise_std", 0.0), path, "actuation.torque_noise_std", N_JOINTS,
                                   min_value=0.0))

    m = _section(data, "mismatch", _MISMATCH_KEYS, path)

    def vec(key, default, positive=False):
        return as_vector(m.get(key, default), path, f"mismatch.{key}", N_JOINTS, min_value=0.0,
                         exclusive_min=positive)

    mismatch = Mismatch(mass_scale=vec("mass_scale", 1.0, True), com_scale=vec("com_scale", 1.0),
                        inertia_scale=vec("inertia_scale", 1.0, True), mass_range=vec("mass_range", 0.0),
                        com_range=vec("com_range", 0.0), inertia_range=vec("inertia_range", 0.0),
                        friction_scale=vec("friction_scale", 1.0), damping_scale=vec("damping_scale", 1.0))
    for key in ("mass_range", "inertia_range"):
        if np.any(getattr(mismatch, key) >= 1.0):
            raise ConfigError(path, f"mismatch.{key}", "must be < 1 (a factor 1 ± range must stay positive)")

    payload = None
    p = _section(data, "payload", _PAYLOAD_KEYS, path)
    if p:
        for key in ("mass", "com", "inertia"):
            if key not in p:
                raise ConfigError(path, f"payload.{key}", "missing")
        inertia = p["inertia"]
        if not isinstance(inertia, dict):
            raise ConfigError(path, "payload.inertia", f"expected a mapping {{{', '.join(_INERTIA_KEYS)}}}")
        check_keys(inertia, set(_INERTIA_KEYS), path, "payload.inertia.")
        vals = {k: as_float(inertia.get(k, 0.0), path, f"payload.inertia.{k}") for k in _INERTIA_KEYS}
        tensor = np.array([[vals["ixx"], vals["ixy"], vals["ixz"]], [vals["ixy"], vals["iyy"], vals["iyz"]],
                           [vals["ixz"], vals["iyz"], vals["izz"]]])
        check_inertia(tensor, path, "payload.inertia")
        payload = Payload(mass=as_float(p["mass"], path, "payload.mass", min_value=0.0, exclusive_min=True),
                          com=as_vector(p["com"], path, "payload.com", 3), inertia=tensor,
                          known=as_bool(p.get("known", False), path, "payload.known"))

    pushes = None
    u = _section(data, "pushes", _PUSH_KEYS, path)
    if u:
        for key in ("count", "links", "force", "duration", "window"):
            if key not in u:
                raise ConfigError(path, f"pushes.{key}", "missing")
        count = _whole(u["count"], path, "pushes.count", 1)
        links = u["links"]
        if not isinstance(links, list) or not links:
            raise ConfigError(path, "pushes.links", f"expected a non-empty list of link names, got {links!r}")
        for i, link in enumerate(links):
            if link not in PUSHABLE_LINKS:
                raise ConfigError(path, f"pushes.links[{i}]",
                                  f"unknown link {link!r}; known: {', '.join(PUSHABLE_LINKS)}")
        window = _pair(u["window"], path, "pushes.window")
        duration = _pair(u["duration"], path, "pushes.duration")
        if not duration[0] >= 0.001:
            raise ConfigError(path, "pushes.duration", "min must be >= 0.001 s (one physics step)")
        if duration[1] > (window[1] - window[0]) / count:
            raise ConfigError(path, "pushes.duration", f"max {duration[1]} s is longer than one window slice "
                              f"({(window[1] - window[0]) / count:g} s = window / count): pushes would overlap")
        pushes = PushDistribution(count=count, links=tuple(links), force=_pair(u["force"], path, "pushes.force"),
                                  duration=duration, window=window,
                                  direction=as_str(u.get("direction", "sphere"), path, "pushes.direction",
                                                   PUSH_DIRECTIONS))

    return Scenario(name=path.stem, source=str(path), text=text,
                    description=as_str(data.get("description", ""), path, "description"),
                    interface=as_str(data.get("interface", "raw"), path, "interface", INTERFACES),
                    reflexes=as_str(data.get("reflexes", "off"), path, "reflexes", REFLEXES),
                    sensors=sensors, actuation=actuation, mismatch=mismatch, payload=payload, pushes=pushes,
                    initial_offset=as_vector(data.get("initial_offset", 0.0), path, "initial_offset", N_JOINTS,
                                             min_value=0.0))


def check_seed(seed, source: str = "--seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(source, str(seed), "seed must be a whole number >= 0")
    return seed


# ---------------------------------------------------------------------------------------- draws
def draw(scenario: Scenario, seed: int) -> Draws:
    """Every per-run random value (mismatch factors, pushes, start offset), from the seed's streams.

    Each purpose reads a fixed layout from its own stream whatever the ranges are (a zero range
    scales its draw to nothing), so changing one value never moves another's draw.
    """
    mm = scenario.mismatch
    u = stream(seed, "mismatch").uniform(-1.0, 1.0, size=(3, N_JOINTS))
    mass = mm.mass_scale * (1.0 + mm.mass_range * u[0])
    com = mm.com_scale * (1.0 + mm.com_range * u[1])
    inertia = mm.inertia_scale * (1.0 + mm.inertia_range * u[2])

    pushes: list[ScheduledPush] = []
    dist = scenario.pushes
    if dist is not None:
        rng = stream(seed, "pushes")
        slice_s = (dist.window[1] - dist.window[0]) / dist.count
        for i in range(dist.count):
            r = rng.uniform(0.0, 1.0, size=3)
            link = dist.links[int(rng.integers(len(dist.links)))]
            d = rng.standard_normal(3)
            if dist.direction == "horizontal":
                d[2] = 0.0
            d = d / np.linalg.norm(d)
            magnitude = dist.force[0] + r[0] * (dist.force[1] - dist.force[0])
            duration = dist.duration[0] + r[1] * (dist.duration[1] - dist.duration[0])
            slice_start = dist.window[0] + i * slice_s
            start = slice_start + r[2] * (slice_s - duration)
            # Whole milliseconds (the default physics step), so the recorded draw is when the sim applies it.
            start_ns = int(round(start * 1e3)) * PUSH_STAMP_NS
            end_ns = start_ns + max(1, int(round(duration * 1e3))) * PUSH_STAMP_NS
            pushes.append(ScheduledPush(link, start_ns, end_ns, tuple(float(v) for v in magnitude * d)))

    offset = stream(seed, "initial_offset").uniform(-1.0, 1.0, size=N_JOINTS) * scenario.initial_offset
    return Draws(mass, com, inertia, tuple(pushes), offset)


def initial_pose(q0, draws: Draws) -> np.ndarray:
    """The run's start pose: the task's plus the drawn offset, kept inside the joint limits."""
    q0 = np.asarray(q0, dtype=float)
    if not draws.initial_offset.any():
        return q0
    return np.clip(q0 + draws.initial_offset, Q_MIN + OFFSET_MARGIN, Q_MAX - OFFSET_MARGIN)


def metadata(scenario: Scenario, seed: int, draws: Draws | None = None) -> dict:
    """The scenario's entry in a run's configuration (bag metadata): name, file, content and draws."""
    draws = draw(scenario, seed) if draws is None else draws
    return {"name": scenario.name, "source": scenario.source, "text": scenario.text,
            "ground_truth_topic": scenario.publishes_ground_truth, "draws": draws.as_dict()}


def resolve_scenario(value) -> Scenario:
    """A Scenario from a Scenario, a name or a path (``None`` = ideal)."""
    if isinstance(value, Scenario):
        return value
    return load_scenario("ideal" if value is None else str(value))


# ---------------------------------------------------------------------------------------- runtime
# The runtimes as the in-process engine's compiled tick reads and writes them (``to_compiled`` /
# ``adopt_compiled`` below, :func:`measure_into`, :func:`actuate_into`): three arrays,
#   runtime (RT_DELAY + delay_ticks, 7) float: the parameters, the estimate's state and the delay line;
#   counts (CT_COUNT,) int64: what is on, the noise blocks' next rows, the delay line's oldest entry;
#   noise (3, NOISE_BLOCK, 7) float: the current blocks of position, velocity and torque noise, as drawn
#   (the runtimes draw them; a compiled segment ends where a block does, so the draws are the general loop's).
RT_PARAMS = 0      # [resolution, 1 / resolution, a / h, 1 − a (the estimate), filter gain, rate step, 0]
RT_Q_PREV = 1      # the previous measured position (the estimate's finite difference)
RT_V_FILTERED = 2  # the estimated velocity
RT_DELAY = 3       # the delay line's delay_ticks rows: a ring, counts[CT_DELAY_HEAD] the oldest command
(CT_SENSORS, CT_POSITION_NOISE, CT_VELOCITY_NOISE, CT_QUANTIZE, CT_ESTIMATE, CT_Q_PREV, CT_SENSOR_K,
 CT_ACTUATION, CT_DELAY, CT_DELAY_HEAD, CT_TORQUE_NOISE, CT_ACTUATION_K, CT_FILTER, CT_RATE_LIMIT,
 CT_FCI, CT_COUNT) = range(16)
NOISE_POSITION, NOISE_VELOCITY, NOISE_TORQUE = 0, 1, 2


def compiled_arrays(delay_ticks: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(runtime, counts, noise) for the compiled tick, all off (see the layout above)."""
    return (np.zeros((RT_DELAY + delay_ticks, N_JOINTS)), np.zeros(CT_COUNT, dtype=np.int64),
            np.zeros((3, NOISE_BLOCK, N_JOINTS)))


@njit(cache=True)
def measure_into(q, qd, runtime, counts, noise, qm, qdm):
    """:meth:`SensorRuntime.measure` compiled: ``qm``, ``qdm`` = the measurement of the true ``q``, ``qd``,
    with the same operations in the same order (so the same bits); the caller ensures the noise block
    has a row left (``SensorRuntime.to_compiled``)."""
    n = q.shape[0]
    k = counts[CT_SENSOR_K]
    counts[CT_SENSOR_K] = k + 1
    for j in range(n):
        qm[j] = q[j] + noise[NOISE_POSITION, k, j] if counts[CT_POSITION_NOISE] else q[j]
    if counts[CT_QUANTIZE]:
        resolution, inverse = runtime[RT_PARAMS, 0], runtime[RT_PARAMS, 1]
        for j in range(n):
            qm[j] = np.rint(qm[j] * inverse) * resolution
    if counts[CT_ESTIMATE]:
        alpha_over_h, one_minus_alpha = runtime[RT_PARAMS, 2], runtime[RT_PARAMS, 3]
        previous, v = runtime[RT_Q_PREV], runtime[RT_V_FILTERED]
        if counts[CT_Q_PREV]:
            for j in range(n):
                v[j] = v[j] * one_minus_alpha + (qm[j] - previous[j]) * alpha_over_h
        counts[CT_Q_PREV] = 1
        for j in range(n):
            previous[j] = qm[j]
            qdm[j] = v[j]
    else:
        for j in range(n):
            qdm[j] = qd[j] + noise[NOISE_VELOCITY, k, j] if counts[CT_VELOCITY_NOISE] else qd[j]


@njit(cache=True)
def actuate_into(tau, previous, limit, runtime, counts, noise, out):
    """:meth:`ActuationRuntime.apply` compiled: ``out`` = the torque to hold for the command ``tau`` given the
    one sent last tick (``previous``) and the effort limit, with the same operations in the same order."""
    n = tau.shape[0]
    d = counts[CT_DELAY]
    if d > 0:  # the ring's oldest entry goes out, the new command takes its row
        row = RT_DELAY + counts[CT_DELAY_HEAD]
        for j in range(n):
            out[j] = runtime[row, j]
            runtime[row, j] = tau[j]
        counts[CT_DELAY_HEAD] = (counts[CT_DELAY_HEAD] + 1) % d
    else:
        for j in range(n):
            out[j] = tau[j]
    if counts[CT_TORQUE_NOISE]:
        k = counts[CT_ACTUATION_K]
        counts[CT_ACTUATION_K] = k + 1
        for j in range(n):
            out[j] = out[j] + noise[NOISE_TORQUE, k, j]
    if counts[CT_FILTER]:
        gain = runtime[RT_PARAMS, 4]
        rest = 1.0 - gain
        for j in range(n):
            out[j] = gain * out[j] + rest * previous[j]
    if counts[CT_RATE_LIMIT]:
        step = runtime[RT_PARAMS, 5]
        for j in range(n):  # numpy's maximum and minimum (finite values): the limit, then the rate
            lo = -limit[j]
            x = out[j]
            x = x if x >= lo else lo
            x = x if x <= limit[j] else limit[j]
            dx = x - previous[j]
            dx = dx if dx >= -step else -step
            dx = dx if dx <= step else step
            out[j] = previous[j] + dx


class SensorRuntime:
    """The per-tick sensor model: one call of :meth:`measure` per control tick (the published sample)."""

    def __init__(self, model: SensorModel, seed: int, control_period: float):
        self.model = model
        self._pos_std = model.position_noise_std if model.position_noise_std.any() else None
        self._vel_std = model.velocity_noise_std if model.velocity_noise_std.any() else None
        self._resolution = model.position_resolution or None
        self._estimate = model.velocity_cutoff_hz is not None
        if self._estimate:
            # First-order low-pass, exact discretisation: y += a (x − y), a = 1 − exp(−2π f_c h).
            alpha = 1.0 - math.exp(-2.0 * math.pi * model.velocity_cutoff_hz * control_period)
            self._alpha_over_h = alpha / control_period
            self._one_minus_alpha = 1.0 - alpha
        if self._resolution is not None:
            self._inv_resolution = 1.0 / self._resolution
        self._pos_rng = stream(seed, "position_noise")
        self._vel_rng = stream(seed, "velocity_noise")
        self._pos_block = self._vel_block = None
        self._k = NOISE_BLOCK
        self._q_prev: np.ndarray | None = None
        self._v_filtered = np.zeros(N_JOINTS)

    def _refill(self) -> None:
        if self._pos_std is not None:
            self._pos_block = self._pos_rng.standard_normal((NOISE_BLOCK, N_JOINTS)) * self._pos_std
        if self._vel_std is not None:
            self._vel_block = self._vel_rng.standard_normal((NOISE_BLOCK, N_JOINTS)) * self._vel_std
        self._k = 0

    def measure(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(measured q, measured q̇) for the true state; new arrays."""
        if self._k == NOISE_BLOCK:
            self._refill()
        # In-place numpy on 7-vectors: each operation costs about a microsecond, so they are few.
        k = self._k
        self._k = k + 1
        qm = q + self._pos_block[k] if self._pos_std is not None else q.copy()
        if self._resolution is not None:
            np.rint(qm * self._inv_resolution, out=qm)
            qm *= self._resolution
        if self._estimate:
            if self._q_prev is not None:  # the first sample has no predecessor: the arm starts at rest
                # v ← v + a (Δq / h − v) = (1 − a) v + (a / h) Δq
                step = qm - self._q_prev
                step *= self._alpha_over_h
                self._v_filtered *= self._one_minus_alpha
                self._v_filtered += step
            self._q_prev = qm
            qdm = self._v_filtered.copy()
        else:
            qdm = qd + self._vel_block[k] if self._vel_std is not None else qd.copy()
        return qm, qdm

    def to_compiled(self, runtime: np.ndarray, counts: np.ndarray, noise: np.ndarray) -> int:
        """Write this runtime into the compiled tick's arrays (the next noise block drawn first if it is due,
        as :meth:`measure` would draw it); returns how many ticks its noise block still covers."""
        if self._k == NOISE_BLOCK:
            self._refill()
        k = self._k
        counts[CT_SENSORS] = 1
        counts[CT_SENSOR_K] = k
        counts[CT_POSITION_NOISE] = self._pos_std is not None
        counts[CT_VELOCITY_NOISE] = self._vel_std is not None
        counts[CT_QUANTIZE] = self._resolution is not None
        counts[CT_ESTIMATE] = self._estimate
        counts[CT_Q_PREV] = self._q_prev is not None
        if self._resolution is not None:
            runtime[RT_PARAMS, 0:2] = self._resolution, self._inv_resolution
        if self._estimate:
            runtime[RT_PARAMS, 2:4] = self._alpha_over_h, self._one_minus_alpha
            runtime[RT_Q_PREV] = 0.0 if self._q_prev is None else self._q_prev
            runtime[RT_V_FILTERED] = self._v_filtered
        if self._pos_std is not None:
            noise[NOISE_POSITION, k:] = self._pos_block[k:]
        if self._vel_std is not None:
            noise[NOISE_VELOCITY, k:] = self._vel_block[k:]
        return NOISE_BLOCK - k

    def adopt_compiled(self, runtime: np.ndarray, counts: np.ndarray) -> None:
        """Take the state compiled ticks left in the arrays: this runtime goes on from there."""
        self._k = int(counts[CT_SENSOR_K])
        if self._estimate:
            self._q_prev = runtime[RT_Q_PREV].copy() if counts[CT_Q_PREV] else None
            self._v_filtered = runtime[RT_V_FILTERED].copy()


class ActuationRuntime:
    """Command → torque at the motors, once per control tick: delay, noise, libfranka's low-pass filter, effort
    limits, rate limit (the filter and the limit in libfranka's order: ``franka::lowpassFilter`` on the command
    and the last one sent, then ``franka::limitRate``)."""

    def __init__(self, model: Actuation, seed: int, control_period: float, tau_limit: np.ndarray):
        self.model = model
        self._queue = [np.zeros(N_JOINTS) for _ in range(model.delay_ticks)]  # commands k−d … k−1
        self._noise_std = model.torque_noise_std if model.torque_noise_std.any() else None
        self._rng = stream(seed, "torque_noise")
        self._block = None
        self._k = NOISE_BLOCK
        self._max_step = None if model.torque_rate_limit is None else model.torque_rate_limit * control_period
        self._lim = tau_limit
        self._neg_lim = -tau_limit
        # libfranka's lowpassFilter: y = a·x + (1 − a)·y_last, a = Δt / (Δt + 1 / (2π f_c)).
        cutoff = model.command_filter_hz
        self.filter_gain = None if cutoff is None else control_period / (control_period + 1.0 / (2 * math.pi * cutoff))

    def apply(self, tau: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """The torque to hold for this tick given the command stamped now and the one sent last tick
        (``previous``: on the raw interface the torque applied, on fci the command without gravity)."""
        if self._queue:
            self._queue.append(tau)
            tau = self._queue.pop(0)
        if self._noise_std is not None:
            if self._k == NOISE_BLOCK:
                self._refill()
            tau = tau + self._block[self._k]
            self._k += 1
        if self.filter_gain is not None:
            tau = self.filter_gain * tau + (1.0 - self.filter_gain) * previous
        if self._max_step is not None:
            # Limit first, then the rate: both hold on every tick (previous is within the limits).
            tau = np.minimum(np.maximum(tau, self._neg_lim), self._lim)
            tau = previous + np.minimum(np.maximum(tau - previous, -self._max_step), self._max_step)
        return tau

    def _refill(self) -> None:
        self._block = self._rng.standard_normal((NOISE_BLOCK, N_JOINTS)) * self._noise_std
        self._k = 0

    def to_compiled(self, runtime: np.ndarray, counts: np.ndarray, noise: np.ndarray) -> int:
        """Write this runtime into the compiled tick's arrays (``runtime`` has a row per delayed tick; the next
        noise block drawn first if it is due, as :meth:`apply` would); returns how many ticks its noise
        block still covers (no limit without noise)."""
        d = len(self._queue)
        counts[CT_ACTUATION] = 1
        counts[CT_DELAY] = d
        counts[CT_DELAY_HEAD] = 0
        for m, tau in enumerate(self._queue):  # oldest first
            runtime[RT_DELAY + m] = tau
        counts[CT_FILTER] = self.filter_gain is not None
        if self.filter_gain is not None:
            runtime[RT_PARAMS, 4] = self.filter_gain
        counts[CT_RATE_LIMIT] = self._max_step is not None
        if self._max_step is not None:
            runtime[RT_PARAMS, 5] = self._max_step
        counts[CT_TORQUE_NOISE] = self._noise_std is not None
        if self._noise_std is None:
            return sys.maxsize
        if self._k == NOISE_BLOCK:
            self._refill()
        counts[CT_ACTUATION_K] = self._k
        noise[NOISE_TORQUE, self._k:] = self._block[self._k:]
        return NOISE_BLOCK - self._k

    def adopt_compiled(self, runtime: np.ndarray, counts: np.ndarray) -> None:
        """Take the state compiled ticks left in the arrays: this runtime goes on from there."""
        d = len(self._queue)
        head = int(counts[CT_DELAY_HEAD])
        self._queue = [runtime[RT_DELAY + (head + m) % d].copy() for m in range(d)]
        if self._noise_std is not None:
            self._k = int(counts[CT_ACTUATION_K])


def scaled_losses(joint_damping: np.ndarray, friction_phi: np.ndarray | None, mismatch: Mismatch):
    """(joint damping, friction phi) of the plant under ``mismatch`` (friction scales phi1, the magnitude)."""
    damping = joint_damping * mismatch.damping_scale
    if friction_phi is None:
        return damping, None
    phi = friction_phi.copy()
    phi[0] = phi[0] * mismatch.friction_scale
    return damping, phi
