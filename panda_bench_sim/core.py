"""The PyBullet Panda plant and its model queries, with no ROS import.

:class:`PandaPlant` is the simulated arm: effort in (clamped as the preset
says), friction and damping applied, external wrenches, 1 ms steps, state out.
:class:`PandaModel` answers the model queries controllers need (gravity, mass
matrix, inverse dynamics including the preset's friction) from the same URDF,
on a PyBullet client of its own so queries never disturb a running plant.
"""
from __future__ import annotations

import dataclasses
import math
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from panda_bench_sim.contract.compiled import njit

from .contract.config import ConfigError, as_float, as_str, as_vector, check_keys, data_dir, load_yaml, resolve_named
from .contract.panda import JOINT_NAMES, N_JOINTS, QD_MAX
from .contract.physics import DEFAULT_PHYSICS, MUJOCO, check_physics
from .dynamics import (
    GRAVITY,
    MODEL_ROWS,
    gravity_rows_into,
    inverse_dynamics_into,
    joint_losses_into,
    loss_terms,
    mass_matrix_into,
    net_torques,
    rigid_body_into,
    rigid_body_model,
)
from .kinematics import Kinematics
from .limits import ReflexMonitor, load_limits
from .scenario import (
    CT_ACTUATION,
    CT_FCI,
    ActuationRuntime,
    Draws,
    Scenario,
    SensorRuntime,
    actuate_into,
    compiled_arrays,
    draw,
    resolve_scenario,
    scaled_losses,
)


def _import_pybullet():
    # PyBullet's C extension prints a build banner on stderr at import; silence that one line so a
    # node's start-up error stays the single line the user sees.
    fd = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            import pybullet as module  # lazy: imported once, below, with its banner silenced
    finally:
        os.dup2(fd, 2)
        os.close(fd)
    return module


pybullet = _import_pybullet()


EFFORT_LIMITS = ("hard", "gazebo_soft")

# The plant as the in-process engine's compiled tick reads and writes it: the rows of one
# (FAST_TICK_ROWS, 7) float array (PandaPlant.fast_tick_rows / adopt_fast_tick).
ROW_APPLIED = 0      # the applied (clamped) effort, N·m
ROW_LIMIT = 1        # the effort limit, N·m
ROW_LOSSES = 2       # the first of the five rows of the joint losses (dynamics.loss_terms) ...
ROW_LOSSES_END = 7   # ... and the row after them
ROW_Q = 7            # joint positions, rad
ROW_QD = 8           # joint velocities, rad/s
ROW_QD_DIVERGED = 9  # the divergence bound on |q̇|, rad/s
ROW_COMMAND = 10     # the controller's last command, N·m
FAST_TICK_ROWS = 11  # the rows of the plain tick; a scenario's tick reads these too, and:
ROW_SENT = 11        # fci: the last command the robot took (before its gravity and friction), N·m
ROW_INTERNAL_LOSSES = 12  # fci: the five rows of the internal model's joint losses ...
ROW_INTERNAL_MODEL = 17   # ... and its rigid-body model (dynamics.MODEL_ROWS rows)
SCENARIO_TICK_ROWS = ROW_INTERNAL_MODEL + MODEL_ROWS


@njit(cache=True)
def read_state(q_read, qd_read, q, qd, qd_diverged, check):
    """Copy PyBullet's joint positions and velocities (two 7-tuples) into ``q``, ``qd``; False when
    ``check`` and the state diverged: a non-finite position (the sum, formed as Python's sum forms it,
    is not finite) or a velocity not below its divergence bound (NaN fails ``<``)."""
    total = 0.0
    ok = True
    for j in range(q.shape[0]):
        q[j] = q_read[j]
        qd[j] = qd_read[j]
        total += q_read[j]
        if not abs(qd_read[j]) < qd_diverged[j]:
            ok = False
    return not check or (ok and np.isfinite(total))


@njit(cache=True)
def read_joint_states(states, q, qd, qd_diverged):
    """:func:`read_state` (checked) of PyBullet's ``getJointStates`` result as it is: the same copy and test,
    without building the two tuples in Python first."""
    total = 0.0
    ok = True
    for j in range(q.shape[0]):
        s = states[j]
        q[j] = s[0]
        qd[j] = s[1]
        total += s[0]
        if not abs(s[1]) < qd_diverged[j]:
            ok = False
    return ok and np.isfinite(total)


@njit(cache=True)
def clamp_hard_into(tau, limit, out):
    """``out`` = τ clipped to ±limit per joint (np.minimum(np.maximum(τ, −limit), limit)); False if τ has a
    NaN or infinite value (then ``out`` is not written)."""
    for j in range(tau.shape[0]):
        if not np.isfinite(tau[j]):
            return False
    for j in range(tau.shape[0]):
        x = tau[j]
        lo = -limit[j]
        x = lo if x < lo else x
        out[j] = limit[j] if x > limit[j] else x
    return True


@njit(cache=True)
def scenario_effort_into(tau, plant_rows, runtime, counts, noise):
    """:meth:`PandaPlant.set_effort` of a finite command ``tau`` on a plant with the hard clamp and no reflexes,
    compiled, on the compiled tick's rows (``ROW_*``) and the scenario runtime's arrays
    (:mod:`~panda_bench_sim.scenario`): the actuation (delay, noise, filter, rate limit), on fci the internal
    model's gravity and friction at the true state, the clamp; the same operations in the same order."""
    n = tau.shape[0]
    fci = counts[CT_FCI] != 0
    x = np.empty(n)
    if counts[CT_ACTUATION]:
        previous = plant_rows[ROW_SENT] if fci else plant_rows[ROW_APPLIED]
        actuate_into(tau, previous, plant_rows[ROW_LIMIT], runtime, counts, noise, x)
    else:
        for j in range(n):
            x[j] = tau[j]
    if fci:  # the robot adds its model's g(q) + friction(q̇) to the command it took (PandaPlant._compensation)
        q, qd = plant_rows[ROW_Q], plant_rows[ROW_QD]
        gravity = np.empty(n)
        zeros = np.zeros(n)
        rigid_body_into(plant_rows[ROW_INTERNAL_MODEL:ROW_INTERNAL_MODEL + MODEL_ROWS], q, zeros, zeros, True,
                        gravity)
        losses = np.empty(n)
        joint_losses_into(plant_rows[ROW_INTERNAL_LOSSES:ROW_INTERNAL_MODEL], qd, losses)
        for j in range(n):
            plant_rows[ROW_SENT, j] = x[j]
            x[j] = x[j] + (gravity[j] + losses[j])
    for j in range(n):
        plant_rows[ROW_COMMAND, j] = x[j]
    clamp_hard_into(x, plant_rows[ROW_LIMIT], plant_rows[ROW_APPLIED])


class RunStopped(RuntimeError):
    """The plant ended the run: the physics diverged, or the robot's reflexes stopped the arm."""


class SimulationDiverged(RunStopped):
    """The physics produced a non-finite state or a velocity far beyond the joint limits."""


class ReflexStop(RunStopped):
    """A limit the robot enforces was broken (scenario ``reflexes: stop``); the message names it."""


@dataclass(frozen=True)
class PlantPreset:
    """A plant configuration: which URDF, which joint losses, which effort clamp."""

    name: str
    source: str
    description: str
    urdf_path: Path
    joint_damping: np.ndarray
    friction_phi: np.ndarray | None  # (3, 7): phi1, phi2, phi3 rows; None = no friction
    effort_limit: str = "hard"
    k_position: float = 100.0
    k_velocity: float = 40.0
    payload_mass: float = 0.0
    payload_com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    physics: str = DEFAULT_PHYSICS  # the physics engine (contract.physics.PHYSICS); the run's key, not as_dict's

    def as_dict(self) -> dict:
        """JSON-friendly description written into every bag's metadata."""
        return {
            "name": self.name, "description": self.description, "urdf": str(self.urdf_path),
            "joint_damping": self.joint_damping.tolist(),
            "friction_phi": None if self.friction_phi is None else self.friction_phi.tolist(),
            "effort_limit": self.effort_limit, "k_position": self.k_position, "k_velocity": self.k_velocity,
            "payload_mass": self.payload_mass, "payload_com": self.payload_com.tolist(),
        }


_PRESET_KEYS = {"description", "urdf", "joint_damping", "friction", "effort_limit", "soft_limits", "payload", "physics"}


def load_preset(name_or_path: str) -> PlantPreset:
    """Load ``config/plant/<name>.yaml`` (or a YAML path), validating every key."""
    path = resolve_named("plant", name_or_path)
    data = load_yaml(path)
    check_keys(data, _PRESET_KEYS, path)
    if "urdf" not in data:
        raise ConfigError(path, "urdf", "missing")
    urdf = Path(as_str(data["urdf"], path, "urdf"))
    if not urdf.is_absolute():
        urdf = data_dir("urdf") / urdf
    if not urdf.is_file():
        raise ConfigError(path, "urdf", f"URDF file not found: {urdf}")
    friction = data.get("friction")
    phi = None
    if friction is not None:
        if not isinstance(friction, dict):
            raise ConfigError(path, "friction", "expected a mapping with phi1, phi2, phi3 or null")
        check_keys(friction, {"phi1", "phi2", "phi3"}, path, "friction.")
        for key in ("phi1", "phi2", "phi3"):
            if key not in friction:
                raise ConfigError(path, f"friction.{key}", "missing")
        phi = np.vstack([as_vector(friction[k], path, f"friction.{k}", N_JOINTS) for k in ("phi1", "phi2", "phi3")])
    soft = data.get("soft_limits") or {}
    if not isinstance(soft, dict):
        raise ConfigError(path, "soft_limits", "expected a mapping")
    check_keys(soft, {"k_position", "k_velocity"}, path, "soft_limits.")
    payload = data.get("payload") or {}
    if not isinstance(payload, dict):
        raise ConfigError(path, "payload", "expected a mapping with mass and com")
    check_keys(payload, {"mass", "com"}, path, "payload.")
    return PlantPreset(
        name=path.stem,
        source=str(path),
        description=as_str(data.get("description", ""), path, "description"),
        urdf_path=urdf,
        joint_damping=as_vector(data.get("joint_damping", 0.0), path, "joint_damping", N_JOINTS, min_value=0.0),
        friction_phi=phi,
        effort_limit=as_str(data.get("effort_limit", "hard"), path, "effort_limit", EFFORT_LIMITS),
        k_position=as_float(soft.get("k_position", 100.0), path, "soft_limits.k_position", min_value=0.0),
        k_velocity=as_float(soft.get("k_velocity", 40.0), path, "soft_limits.k_velocity", min_value=0.0),
        payload_mass=as_float(payload.get("mass", 0.0), path, "payload.mass", min_value=0.0),
        payload_com=as_vector(payload.get("com", [0.0, 0.0, 0.0]), path, "payload.com", 3),
        physics=check_physics(data.get("physics", DEFAULT_PHYSICS), path, "physics"),
    )


def friction_torque(phi: np.ndarray | None, qd: np.ndarray) -> np.ndarray:
    """Gaz et al. 2019 sigmoid friction τ_f(q̇), zero at rest; the plant subtracts it (it opposes motion).

    τ_f(q̇) = φ1 / (1 + exp(−φ2 (q̇ + φ3))) − φ1 / (1 + exp(−φ2 φ3)), per joint.
    """
    qd = np.asarray(qd, dtype=float)
    if phi is None:
        return np.zeros_like(qd)
    return _Friction(phi)(qd)


class _Friction:
    """The friction law with its constants folded (:func:`~panda_bench_sim.dynamics.loss_terms`): the one
    arithmetic the plant, the model and friction_torque share, so a model-based feedforward cancels the
    plant's friction."""

    def __init__(self, phi: np.ndarray | None):
        self.enabled = phi is not None
        self.terms = loss_terms(phi, np.zeros(N_JOINTS))

    def __call__(self, qd: np.ndarray) -> np.ndarray:
        out = np.empty(N_JOINTS)
        joint_losses_into(self.terms, np.asarray(qd, dtype=float), out)  # damping row is zero here
        return out


def urdf_for_preset(preset: PlantPreset, link_scales=None, payloads=()) -> tuple[str, ET.Element]:
    """The URDF file to load for ``preset`` and its XML root: the preset's own file, or a temporary
    copy when the plant differs from it (preset payload, a scenario's link scale factors or payloads).

    ``link_scales`` = (mass, CoM, inertia) factors for panda_link1..7 (7 values each); ``payloads``
    are :class:`~panda_bench_sim.scenario.Payload` bodies fixed to the flange. The caller deletes
    a temporary copy (its path differs from ``preset.urdf_path``).
    """
    try:
        root = ET.parse(preset.urdf_path).getroot()
    except ET.ParseError as exc:
        raise ConfigError(preset.urdf_path, "", f"malformed URDF: {exc}") from None
    joints = {j.get("name") for j in root.iter("joint")}
    missing = [n for n in JOINT_NAMES if n not in joints]
    if missing:
        raise ConfigError(preset.urdf_path, "", f"not a Panda URDF: joints {missing} missing")
    modified = False
    if preset.payload_mass > 0.0:
        # The preset's payload is a small sphere fixed to the flange; its inertia is that of a 2 cm solid sphere.
        m = preset.payload_mass
        inertia = 0.4 * m * 0.02 ** 2
        _add_flange_body(root, "panda_payload", m, preset.payload_com, np.diag([inertia] * 3), "%.10g")
        modified = True
    if link_scales is not None:
        _scale_links(root, *link_scales)
        modified = True
    for k, payload in enumerate(payloads):
        _add_flange_body(root, "panda_scenario_payload" + (f"{k}" if k else ""), payload.mass, payload.com,
                         payload.inertia, "%r")
        modified = True
    if not modified:
        return str(preset.urdf_path), root
    fd, tmp = tempfile.mkstemp(prefix="panda_bench_plant_", suffix=".urdf")
    with os.fdopen(fd, "w") as f:
        f.write(ET.tostring(root, encoding="unicode"))
    return tmp, root


def robot_description(preset: PlantPreset, link_scales=None, payloads=()) -> str:
    """The URDF of the plant in use (the preset's file, plus the payload link if it has one, and a scenario's
    scaled links and payload, see :func:`urdf_for_preset`): what sim_node publishes on ``robot_description``
    and the bag records, so Foxglove and RViz draw the arm it simulated."""
    path, _ = urdf_for_preset(preset, link_scales, payloads)
    try:
        return Path(path).read_text()
    finally:
        if path != str(preset.urdf_path):
            os.unlink(path)


def _add_flange_body(root: ET.Element, name: str, mass: float, com, inertia: np.ndarray, fmt: str) -> None:
    """A rigid body fixed to panda_link8 (the flange) with its inertial; ``fmt`` formats the numbers."""
    num = lambda v: fmt % float(v)  # noqa: E731
    link = ET.SubElement(root, "link", name=name)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=" ".join(num(c) for c in com), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=num(mass))
    ET.SubElement(inertial, "inertia", ixx=num(inertia[0, 0]), iyy=num(inertia[1, 1]), izz=num(inertia[2, 2]),
                  ixy=num(inertia[0, 1]) if inertia[0, 1] else "0", ixz=num(inertia[0, 2]) if inertia[0, 2] else "0",
                  iyz=num(inertia[1, 2]) if inertia[1, 2] else "0")
    joint = ET.SubElement(root, "joint", name=f"{name}_joint", type="fixed")
    ET.SubElement(joint, "parent", link="panda_link8")
    ET.SubElement(joint, "child", link=name)
    ET.SubElement(joint, "origin", xyz="0 0 0", rpy="0 0 0")


def _scale_links(root: ET.Element, mass_scale, com_scale, inertia_scale) -> None:
    """Multiply panda_link1..7's mass, CoM vector and inertia tensor by their factors, in place."""
    links = {link.get("name"): link for link in root.iter("link")}
    for i in range(N_JOINTS):
        inertial = links[f"panda_link{i + 1}"].find("inertial")
        if inertial is None:
            continue
        mass = inertial.find("mass")
        mass.set("value", repr(float(mass.get("value")) * float(mass_scale[i])))
        origin = inertial.find("origin")
        if origin is not None and origin.get("xyz"):
            origin.set("xyz", " ".join(repr(float(c) * float(com_scale[i])) for c in origin.get("xyz").split()))
        tensor = inertial.find("inertia")
        for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
            tensor.set(key, repr(float(tensor.get(key, "0")) * float(inertia_scale[i])))


# Closed DIRECT clients, emptied and kept for the next plant or model of this process: connecting costs
# 2-40 ms, emptying one (resetSimulation deletes the world and builds a new one) a fraction of that, and a
# warm worker builds two per run. A run on a recycled client gives the bag of a fresh process (test_study).
_IDLE_CLIENTS: list[int] = []
_MAX_IDLE_CLIENTS = 4


def _client() -> int:
    while _IDLE_CLIENTS:
        c = _IDLE_CLIENTS.pop()
        if pybullet.isConnected(c):
            return c
    return pybullet.connect(pybullet.DIRECT)


class _Bullet:
    """One PyBullet DIRECT client with the Panda loaded and its default motors disabled."""

    def __init__(self, preset: PlantPreset, physics_step: float, link_scales=None, payloads=()):
        self.client = _client()
        c = self.client
        pybullet.setGravity(0, 0, -GRAVITY, physicsClientId=c)
        pybullet.setTimeStep(physics_step, physicsClientId=c)
        path, self.root = urdf_for_preset(preset, link_scales, payloads)  # root: the XML PyBullet loaded
        try:
            self.body = pybullet.loadURDF(path, useFixedBase=True, flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
                                          physicsClientId=c)
        except pybullet.error as exc:
            self.close()
            raise ConfigError(preset.urdf_path, "", f"PyBullet cannot load the URDF: {exc}") from None
        finally:
            if path != str(preset.urdf_path):
                os.unlink(path)
        names = {}
        self.link_index = {pybullet.getBodyInfo(self.body, physicsClientId=c)[0].decode(): -1}
        for j in range(pybullet.getNumJoints(self.body, physicsClientId=c)):
            info = pybullet.getJointInfo(self.body, j, physicsClientId=c)
            names[info[1].decode()] = j
            self.link_index[info[12].decode()] = j
        self.joints = [names[n] for n in JOINT_NAMES]
        # Joint-space queries (inverse dynamics, mass matrix) take every movable DOF: the Panda has 7.
        n_movable = sum(1 for j in range(pybullet.getNumJoints(self.body, physicsClientId=c))
                        if pybullet.getJointInfo(self.body, j, physicsClientId=c)[2] != pybullet.JOINT_FIXED)
        assert n_movable == N_JOINTS, "the Panda URDF must have exactly 7 movable joints"
        for link in range(-1, pybullet.getNumJoints(self.body, physicsClientId=c)):
            # PyBullet's default link damping (0.04) and joint damping would be unmodelled losses.
            pybullet.changeDynamics(self.body, link, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                                    physicsClientId=c)
        # Every joint starts with a velocity motor that holds it: zero force disables it.
        pybullet.setJointMotorControlArray(self.body, self.joints, pybullet.VELOCITY_CONTROL,
                                           forces=[0.0] * N_JOINTS, physicsClientId=c)

    # -- the plant's backend interface (MujocoArm has the same methods) ---------------------
    def joint_limits(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(effort limit, lower, upper position limits) of panda_joint1..7, as PyBullet read them."""
        info = [pybullet.getJointInfo(self.body, j, physicsClientId=self.client) for j in self.joints]
        return np.array([i[10] for i in info]), np.array([i[8] for i in info]), np.array([i[9] for i in info])

    def reset_joints(self, q, qd) -> None:
        for i, j in enumerate(self.joints):
            pybullet.resetJointState(self.body, j, float(q[i]), float(qd[i]), physicsClientId=self.client)

    def joint_states(self) -> tuple[tuple, tuple]:
        states = pybullet.getJointStates(self.body, self.joints, physicsClientId=self.client)
        return tuple([s[0] for s in states]), tuple([s[1] for s in states])

    def step(self, tau, link, force, torque) -> None:
        """One physics step with the joint torques ``tau`` and (``link`` not None) the wrench at the link's CoM."""
        c, body = self.client, self.body
        pybullet.setJointMotorControlArray(body, self.joints, pybullet.TORQUE_CONTROL, forces=tau, physicsClientId=c)
        if link is not None:
            com = (pybullet.getLinkState(body, link, computeForwardKinematics=1, physicsClientId=c)[0]
                   if link >= 0 else pybullet.getBasePositionAndOrientation(body, physicsClientId=c)[0])
            pybullet.applyExternalForce(body, link, force, com, pybullet.WORLD_FRAME, physicsClientId=c)
            if any(torque):
                pybullet.applyExternalTorque(body, link, torque, pybullet.WORLD_FRAME, physicsClientId=c)
        pybullet.stepSimulation(physicsClientId=c)

    def link_position(self, link: int) -> np.ndarray:
        if link < 0:
            return np.array(pybullet.getBasePositionAndOrientation(self.body, physicsClientId=self.client)[0])
        return np.array(pybullet.getLinkState(self.body, link, computeForwardKinematics=1,
                                              physicsClientId=self.client)[4])

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        return np.array(pybullet.calculateInverseDynamics(self.body, list(map(float, q)), list(map(float, qd)),
                                                          list(map(float, qdd)), physicsClientId=self.client))

    def mass_matrix(self, q) -> np.ndarray:
        return np.array(pybullet.calculateMassMatrix(self.body, list(map(float, q)), physicsClientId=self.client))

    def dynamics(self, link: str) -> tuple[float, np.ndarray]:
        """(mass kg, principal moments of inertia kg·m²) PyBullet holds for ``link``."""
        info = pybullet.getDynamicsInfo(self.body, self.link_index[link], physicsClientId=self.client)
        return info[0], np.array(info[2])

    def close(self):
        c, self.client = self.client, None
        if c is not None and pybullet.isConnected(c):
            if len(_IDLE_CLIENTS) < _MAX_IDLE_CLIENTS:
                pybullet.resetSimulation(physicsClientId=c)
                _IDLE_CLIENTS.append(c)
            else:
                pybullet.disconnect(c)


def _mujoco_arm(preset: PlantPreset, physics_step: float, link_scales=None, payloads=()):
    """The MuJoCo backend of a plant (:class:`~panda_bench_sim.physics_mujoco.MujocoArm`) on the URDF the
    PyBullet one would load (:func:`urdf_for_preset`)."""
    from . import physics_mujoco  # lazy: MuJoCo (a third of a second to import) only for a MuJoCo plant

    path, root = urdf_for_preset(preset, link_scales, payloads)
    try:
        return physics_mujoco.MujocoArm(path, root, physics_step, preset.urdf_path)
    finally:
        if path != str(preset.urdf_path):
            os.unlink(path)


class _ModelQueries:
    """Model queries answered by PyBullet from the loaded URDF: the plant's (the model answers the
    joint-space ones with its compiled dynamics instead)."""

    preset: PlantPreset
    _physics: _Bullet  # or the MuJoCo plant's MujocoArm: the same query methods
    _friction: _Friction

    def gravity(self, q) -> np.ndarray:
        """g(q), N·m."""
        zeros = [0.0] * N_JOINTS
        return self._physics.inverse_dynamics(q, zeros, zeros)

    def mass_matrix(self, q) -> np.ndarray:
        """M(q), 7×7 kg·m²."""
        return self._physics.mass_matrix(q)

    def link_dynamics(self, link: str) -> tuple[float, np.ndarray]:
        """(mass kg, principal moments of inertia kg·m²) of ``link`` as the physics engine holds them."""
        return self._physics.dynamics(link)

    def rigid_body_inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """M(q) q̈ + c(q, q̇) + g(q), without joint losses."""
        return self._physics.inverse_dynamics(q, qd, qdd)

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """Motor torque that produces q̈ at (q, q̇) on this plant: rigid body + damping + friction.

        Friction is evaluated with the plant's own arithmetic (:class:`_Friction`), so a feedforward
        from this model cancels the plant's friction to the last bit.
        """
        qd = np.asarray(qd, dtype=float)
        tau = self._physics.inverse_dynamics(q, qd, qdd) + self.preset.joint_damping * qd
        if self._friction.enabled:
            tau = tau + self._friction(qd)
        return tau


class PandaModel(_ModelQueries):
    """Nominal model of a plant preset: what a model-based controller knows about the arm.

    ``inverse_dynamics`` includes the preset's joint damping and friction, so an
    open-loop feedforward from it reproduces the plant exactly in the absence of
    disturbances. ``payload`` (a scenario's payload with ``known: true``) is part of what the
    controller knows; a scenario's mismatch never is.

    The joint-space queries are compiled rigid-body dynamics (:mod:`~panda_bench_sim.dynamics`:
    Newton–Euler, composite rigid bodies) of the very URDF a PyBullet client of its own loads, with
    PyBullet's own reading of the inertia tensors: they agree with PyBullet's calculateInverseDynamics
    and calculateMassMatrix to about 1e-14 relative (test_dynamics) at a fifth of their cost, and
    controller kernels call :func:`~panda_bench_sim.dynamics.inverse_dynamics_into` on
    :attr:`kernel_arrays` from their own compiled code. ``link_dynamics`` stays PyBullet's.
    """

    def __init__(self, preset: PlantPreset, payload=None, interface: str = "raw"):
        self.preset = preset
        self.interface = interface
        self._bullet = self._physics = _Bullet(preset, 0.001, payloads=() if payload is None else (payload,))
        source = str(preset.urdf_path)
        # On Franka's torque interface the robot adds gravity and friction itself: the dynamics a controller
        # commands there are the rigid body's without either (docs/design.md, Torque interface).
        fci = interface == "fci"
        losses = loss_terms(None, np.zeros(N_JOINTS)) if fci else loss_terms(preset.friction_phi,
                                                                              preset.joint_damping)
        try:
            model = rigid_body_model(self._bullet.root, losses, source, 0.0 if fci else GRAVITY)
        except ValueError as exc:  # names the URDF, the joint or link: one line for the user
            self._bullet.close()
            raise ConfigError(source, "", str(exc).removeprefix(f"{source}: ")) from None
        model.flags.writeable = False
        self._model = model
        self._zeros = np.zeros(N_JOINTS)
        self._zeros.flags.writeable = False

    @property
    def kernel_arrays(self) -> np.ndarray:
        """The model as one read-only (MODEL_ROWS, 7) float64 array (layout in panda_bench_sim.dynamics),
        what a compiled law passes to ``inverse_dynamics_into``."""
        return self._model

    @staticmethod
    def _joint_vector(x, what: str) -> np.ndarray:
        # The kernels index 7 values without bounds checks: a wrong length must fail here, by name.
        x = np.asarray(x, dtype=float)
        if x.shape != (N_JOINTS,):
            raise ValueError(f"{what}: expected {N_JOINTS} joint values, got shape {x.shape}")
        return x if x.flags.c_contiguous else np.ascontiguousarray(x)

    def gravity(self, q) -> np.ndarray:
        """g(q), N·m."""
        out = np.empty(N_JOINTS)
        rigid_body_into(self._model, self._joint_vector(q, "q"), self._zeros, self._zeros, True, out)
        return out

    def gravity_many(self, Q) -> np.ndarray:
        """g(q) of every row of the (N, 7) ``Q``, N·m: the values of :meth:`gravity` row by row, in one
        compiled loop."""
        Q = np.ascontiguousarray(Q, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != N_JOINTS:
            raise ValueError(f"Q: expected shape (N, {N_JOINTS}), got {Q.shape}")
        out = np.empty(Q.shape)
        gravity_rows_into(self._model, Q, out)
        return out

    def mass_matrix(self, q) -> np.ndarray:
        """M(q), 7×7 kg·m²."""
        out = np.empty((N_JOINTS, N_JOINTS))
        mass_matrix_into(self._model, self._joint_vector(q, "q"), out)
        return out

    def rigid_body_inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """M(q) q̈ + c(q, q̇) + g(q), without joint losses."""
        out = np.empty(N_JOINTS)
        inverse_dynamics_into(self._model, self._joint_vector(q, "q"), self._joint_vector(qd, "qd"),
                              self._joint_vector(qdd, "qdd"), out, False)
        return out

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """Motor torque that produces q̈ at (q, q̇) on this plant: (rigid body + damping·q̇) + friction(q̇),
        the friction with the plant's own arithmetic, so a feedforward cancels it to the last bit."""
        out = np.empty(N_JOINTS)
        inverse_dynamics_into(self._model, self._joint_vector(q, "q"), self._joint_vector(qd, "qd"),
                              self._joint_vector(qdd, "qdd"), out, True)
        return out

    def close(self):
        self._bullet.close()


def nominal_model(plant: str, scenario=None) -> PandaModel:
    """The controllers' model of a run: the preset's published parameters, plus the scenario's payload
    when it is ``known`` (``scenario``: a Scenario, a name or a path; None = ideal); on the scenario's fci
    interface without gravity and friction, which the robot adds (:class:`PandaModel`)."""
    resolved = None if scenario is None else resolve_scenario(scenario)
    payload = None if resolved is None else resolved.payload
    return PandaModel(load_preset(plant), payload if payload is not None and payload.known else None,
                      "raw" if resolved is None else resolved.interface)


class PandaPlant(_ModelQueries):
    """The simulated Panda: zero-order-hold effort in, 1 ms physics steps, state out.

    Effort commands are clamped (hard limits or Gazebo's soft clamp) and the
    clamped value is what :meth:`state` reports as effort, the torque actually
    applied by the motors. Friction, damping, optional gravity compensation and
    the held external wrench are added on every physics step, because PyBullet
    forgets torques and external forces after one ``stepSimulation``.
    """

    def __init__(self, preset: PlantPreset, physics_step: float = 0.001, gravity_compensation: bool = False,
                 divergence_velocity_factor: float = 25.0, scenario: Scenario | None = None, seed: int = 0,
                 control_period: float | None = None, physics: str | None = None):
        if not (physics_step > 0 and math.isfinite(physics_step)):
            raise ValueError(f"physics_step must be a positive number of seconds, got {physics_step}")
        # The engine: the argument (--physics, sim_node's parameter) or the preset's (PyBullet by default).
        self.physics = (check_physics(physics, "PandaPlant", "physics") if physics
                        else check_physics(preset.physics, preset.source, "physics"))
        self.nominal_preset = preset
        self.scenario = scenario
        self.seed = seed
        self.control_period = physics_step if control_period is None else control_period
        # The scenario's per-run draws (mismatch factors, pushes, start offset); None on the ideal plant.
        self.draws: Draws | None = None
        link_scales, payloads = None, ()
        if scenario is not None:
            self.draws = draw(scenario, seed)
            if scenario.mismatch.links_changed:
                link_scales = (self.draws.mass_scale, self.draws.com_scale, self.draws.inertia_scale)
            if not scenario.mismatch.exact:
                damping, phi = scaled_losses(preset.joint_damping, preset.friction_phi, scenario.mismatch)
                preset = dataclasses.replace(preset, joint_damping=damping, friction_phi=phi)
            payloads = () if scenario.payload is None else (scenario.payload,)
        self.preset = preset  # the plant's own parameters (nominal_preset: what the controllers are told)
        self.physics_step = physics_step
        self.gravity_compensation = gravity_compensation
        self.interface = "raw" if scenario is None else scenario.interface
        self._internal = None  # fci: the robot's internal model (gravity, friction), the nominal one
        if self.interface == "fci":
            if gravity_compensation:
                raise ValueError("gravity_compensation and the fci interface would both add gravity: choose one")
            known = scenario.payload if scenario.payload is not None and scenario.payload.known else None
            self._internal = PandaModel(self.nominal_preset, known)
            self._internal_losses = loss_terms(self.nominal_preset.friction_phi, self.nominal_preset.joint_damping)
        if self.physics == MUJOCO:
            self._physics = _mujoco_arm(preset, physics_step, link_scales, payloads)
            self._bullet = None
        else:
            self._bullet = self._physics = _Bullet(preset, physics_step, link_scales, payloads)
        self._urdf_changes = (link_scales, payloads)
        self._reflexes = None  # reflexes: stop: the robot's check of its limits every control tick
        if scenario is not None and scenario.reflexes == "stop":
            self._reflexes = ReflexMonitor(load_limits(), Kinematics.from_string(self.robot_description(),
                                                                                 "the plant's URDF"),
                                           self.control_period, scenario.interface == "fci",
                                           scenario.actuation.torque_rate_limit is not None)
        if self._bullet is not None:  # what the compiled tick's PyBullet calls take (bullet_ids)
            self._client, self._body, self._joints = self._bullet.client, self._bullet.body, self._bullet.joints
        self.link_names = tuple(self._physics.link_index)
        self.tau_limit, self.q_lower, self.q_upper = self._physics.joint_limits()
        self._qd_diverged = divergence_velocity_factor * QD_MAX
        self._friction = _Friction(preset.friction_phi)
        self._losses = loss_terms(preset.friction_phi, preset.joint_damping)
        self._zeros = [0.0] * N_JOINTS
        self._command = np.zeros(N_JOINTS)
        self._applied = np.zeros(N_JOINTS)
        self._wrench_link: int | None = None
        self._force = [0.0, 0.0, 0.0]
        self._torque = [0.0, 0.0, 0.0]
        self.steps = 0
        self.reset(np.zeros(N_JOINTS))

    # -- state -------------------------------------------------------------------------------
    def reset(self, q, qd=None) -> None:
        """Put the arm at rest (or at ``qd``) at ``q``; clears the command and any wrench."""
        q = np.asarray(q, dtype=float)
        qd = np.zeros(N_JOINTS) if qd is None else np.asarray(qd, dtype=float)
        self._physics.reset_joints(q, qd)
        self._command[:] = 0.0
        self.clear_wrench()
        self.steps = 0
        self._read(check=False)  # a state set on purpose is not a divergence; stepping from it may be
        self._sent = np.zeros(N_JOINTS)  # fci: the last command as the robot took it (libfranka's τ_J_d)
        if self._reflexes is not None:
            self._reflexes.reset()
        if self._internal is not None:  # held: the robot compensates gravity from the start
            self._command = self._compensation()
        self._applied = self._clamp(self._command)
        # A reset restarts the scenario's noise streams and delay line: a reset run repeats a fresh one.
        sc = self.scenario
        self._sensors = (None if sc is None or sc.sensors.exact
                         else SensorRuntime(sc.sensors, self.seed, self.control_period))
        self._actuation = (None if sc is None or sc.actuation.exact
                           else ActuationRuntime(sc.actuation, self.seed, self.control_period, self.tau_limit))

    def _read(self, check: bool = True) -> None:
        q_read, qd_read = self._physics.joint_states()
        # Fresh arrays every step: callers may keep the ones they were given.
        self._q, self._qd = np.empty(N_JOINTS), np.empty(N_JOINTS)
        if not read_state(q_read, qd_read, self._q, self._qd, self._qd_diverged, check):
            self._diverged()

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The truth: (q, q̇, applied motor effort) as copies, joint order ``panda_joint1..7``."""
        return self._q.copy(), self._qd.copy(), self._applied.copy()

    def robot_description(self) -> str:
        """The URDF this plant loaded: the preset's, with a scenario's scaled links and payload."""
        return robot_description(self.preset, *self._urdf_changes)

    def measure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The measurement of this control tick (the scenario's sensor model applied to the truth):
        (q, q̇, applied effort). Call once per published ``joint_states``: noise and the velocity
        estimate advance with every call. With exact sensors it is :meth:`state`."""
        if self._sensors is None:
            return self.state()
        q, qd = self._sensors.measure(self._q, self._qd)
        return q, qd, self._applied.copy()

    # -- inputs ------------------------------------------------------------------------------
    def set_effort(self, tau) -> np.ndarray:
        """Hold a new effort command (zero-order hold until the next call); returns the clamped value."""
        tau = np.array(tau, dtype=float)  # a copy: the caller may reuse its array
        if tau.shape != (N_JOINTS,):
            raise ValueError(f"effort command must have {N_JOINTS} values, got shape {tau.shape}")
        if (self._actuation is None and self.preset.effort_limit == "hard" and self._internal is None
                and self._reflexes is None):
            applied = np.empty(N_JOINTS)
            if not clamp_hard_into(tau, self.tau_limit, applied):  # the in-process engine's fast path clamps so too
                raise ValueError("effort command contains NaN or infinite values")
            self._command, self._applied = tau, applied
            return applied
        if not np.isfinite(tau).all():
            raise ValueError("effort command contains NaN or infinite values")
        fci = self._internal is not None
        if self._actuation is not None:  # delay, noise, command filter, rate limit (once per control tick)
            tau = self._actuation.apply(tau, self._sent if fci else self._applied)
        if fci:  # the robot adds its model's gravity and friction to the command it took
            self._sent = tau
            tau = tau + self._compensation()
        self._command = tau
        self._applied = self._clamp(tau)
        if self._reflexes is not None:
            found = self._reflexes.check(self.steps * self.physics_step, self._q, self._qd, self._applied,
                                         self._sent if fci else self._applied)
            if found is not None:
                raise ReflexStop(f"reflex: {found}")
        return self._applied

    def _compensation(self) -> np.ndarray:
        """fci: what the robot adds to the command, its internal (nominal) model's g(q) + friction(q̇) at the
        state of this tick (a mismatched plant's difference to it is left for the controller)."""
        losses = np.empty(N_JOINTS)
        joint_losses_into(self._internal_losses, self._qd, losses)
        return self._internal.gravity(self._q) + losses

    def _clamp(self, tau: np.ndarray) -> np.ndarray:
        lim = self.tau_limit
        if self.preset.effort_limit == "hard":
            out = np.empty(N_JOINTS)
            clamp_hard_into(tau, lim, out)  # finite here (set_effort checked), as the fast path clamps
            return out
        # Gazebo's soft limits (docs/reference.md, Gazebo reference model): the allowed effort range shrinks
        # near the position limits.
        kp, kv = self.preset.k_position, self.preset.k_velocity
        v_lo = np.clip(-kp * (self._q - self.q_lower), -QD_MAX, QD_MAX)
        v_hi = np.clip(-kp * (self._q - self.q_upper), -QD_MAX, QD_MAX)
        lo = np.clip(-kv * (self._qd - v_lo), -lim, lim)
        hi = np.clip(-kv * (self._qd - v_hi), -lim, lim)
        return np.clip(tau, lo, hi)

    def set_wrench(self, link: str, force, torque=(0.0, 0.0, 0.0)) -> None:
        """Hold an external wrench (world frame, at the link's centre of mass) until replaced or cleared."""
        if link not in self._physics.link_index:
            raise KeyError(f"unknown link '{link}'; known: {', '.join(self.link_names)}")
        force = [float(f) for f in force]
        torque = [float(t) for t in torque]
        if not all(math.isfinite(v) for v in force + torque):
            raise ValueError("wrench contains NaN or infinite values")
        if not any(force) and not any(torque):
            self.clear_wrench()
            return
        self._wrench_link = self._physics.link_index[link]
        self._force, self._torque = force, torque

    def clear_wrench(self) -> None:
        self._wrench_link = None
        self._force = [0.0, 0.0, 0.0]
        self._torque = [0.0, 0.0, 0.0]

    # -- stepping ----------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps with the held command; raises SimulationDiverged on blow-up."""
        physics = self._physics
        for _ in range(n):
            if self.preset.effort_limit != "hard":
                self._applied = self._clamp(self._command)  # the soft clamp depends on the state
            # Motor torque minus the joint losses (compiled; the model adds them with the same arithmetic).
            tau = net_torques(self._losses, self._applied, self._qd)
            if self.gravity_compensation:
                tau = (np.array(tau) + physics.inverse_dynamics(self._q, self._zeros, self._zeros)).tolist()
            physics.step(tau, self._wrench_link, self._force, self._torque)  # the held wrench, at the link's CoM
            self.steps += 1
            self._read()

    # -- the compiled tick's interface (panda_bench_tasks.engine) ---------------------------
    def steps_plainly(self) -> bool:
        """Whether a control tick is exactly the plain compiled tick's arithmetic: exact sensors and actuation
        (no noise, delay, filter or rate limit), the hard effort clamp, no gravity compensation (the option's
        or the fci interface's), no held wrench."""
        return (self._sensors is None and self._actuation is None and self._internal is None
                and self.compiles_ticks())

    def compiles_ticks(self) -> bool:
        """Whether a control tick is a compiled tick's arithmetic, the plain one (:meth:`steps_plainly`) or the
        scenario's (the sensor model, actuation, the fci interface: :meth:`fast_tick_scenario`): the hard
        effort clamp, no gravity compensation option, no reflexes, no held wrench; on either engine (the
        compiled tick sits between the engine's state read and its step: :attr:`bullet_ids`, :attr:`mujoco_ids`)."""
        return (self.preset.effort_limit == "hard" and not self.gravity_compensation and self._reflexes is None
                and self._wrench_link is None)

    def fast_tick_scenario(self, arrays=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """The scenario runtimes' state as the compiled tick's arrays (runtime, counts, noise; in ``arrays``
        from an earlier call, or new ones; layout in :mod:`~panda_bench_sim.scenario`), and how many ticks
        they cover: a compiled segment ends where a noise block does (the runtimes draw the next)."""
        delay = 0 if self._actuation is None else self._actuation.model.delay_ticks
        runtime, counts, noise = compiled_arrays(delay) if arrays is None else arrays
        counts[:] = 0
        counts[CT_FCI] = self._internal is not None
        ticks = sys.maxsize
        if self._sensors is not None:
            ticks = min(ticks, self._sensors.to_compiled(runtime, counts, noise))
        if self._actuation is not None:
            ticks = min(ticks, self._actuation.to_compiled(runtime, counts, noise))
        return runtime, counts, noise, ticks

    def adopt_fast_tick_scenario(self, runtime: np.ndarray, counts: np.ndarray) -> None:
        """Take the runtimes' state compiled ticks left in the arrays of :meth:`fast_tick_scenario`."""
        if self._sensors is not None:
            self._sensors.adopt_compiled(runtime, counts)
        if self._actuation is not None:
            self._actuation.adopt_compiled(runtime, counts)

    @property
    def bullet_ids(self) -> tuple[int, int, list[int]]:
        """(physics client, body, joint indices): what PyBullet's per-tick calls take (a PyBullet plant)."""
        return self._client, self._body, self._joints

    @property
    def mujoco_ids(self):
        """(MjModel, MjData) of a MuJoCo plant: what ``mj_step`` takes (None on PyBullet)."""
        return None if self.physics != MUJOCO else (self._physics.model, self._physics.data)

    def fast_tick_rows(self, out: np.ndarray | None = None) -> np.ndarray:
        """The plant's state as the compiled tick's rows (``ROW_*``), in ``out`` or a new array."""
        rows = np.zeros((SCENARIO_TICK_ROWS, N_JOINTS)) if out is None else out
        rows[ROW_APPLIED] = self._applied
        rows[ROW_LIMIT] = self.tau_limit
        rows[ROW_LOSSES:ROW_LOSSES_END] = self._losses
        rows[ROW_Q] = self._q
        rows[ROW_QD] = self._qd
        rows[ROW_QD_DIVERGED] = self._qd_diverged
        rows[ROW_COMMAND] = self._command
        if self._internal is not None:
            rows[ROW_SENT] = self._sent
            rows[ROW_INTERNAL_LOSSES:ROW_INTERNAL_MODEL] = self._internal_losses
            rows[ROW_INTERNAL_MODEL:] = self._internal.kernel_arrays
        return rows

    def adopt_fast_tick(self, rows: np.ndarray, steps: int, commanded: bool) -> None:
        """Take the state compiled ticks left in ``rows`` after ``steps`` physics steps in all (the command
        row too when a tick ran); the plant then goes on from there as if it had stepped itself."""
        self._q, self._qd = rows[ROW_Q].copy(), rows[ROW_QD].copy()
        self._applied = rows[ROW_APPLIED].copy()
        if commanded:
            self._command = rows[ROW_COMMAND].copy()
            if self._internal is not None:
                self._sent = rows[ROW_SENT].copy()
        self.steps = steps

    def raise_diverged(self) -> None:
        """Raise :class:`SimulationDiverged` for the current state, naming the first joint that diverged."""
        self._diverged()

    def _diverged(self) -> None:
        bad = ~np.isfinite(self._q) | ~(np.abs(self._qd) < self._qd_diverged)
        j = int(np.flatnonzero(bad)[0])
        raise SimulationDiverged(
            f"simulation diverged at physics step {self.steps} (t = {self.steps * self.physics_step:.3f} s): "
            f"{JOINT_NAMES[j]} q = {self._q[j]:.4g} rad, qd = {self._qd[j]:.4g} rad/s")

    # -- queries -----------------------------------------------------------------------------
    def link_position(self, link: str) -> np.ndarray:
        """World position of a link frame's origin (URDF frame), m."""
        return self._physics.link_position(self._physics.link_index[link])

    def close(self) -> None:
        self._physics.close()
        if self._internal is not None:
            self._internal.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
