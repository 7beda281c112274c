"""The plant's MuJoCo backend: the Panda URDF in MuJoCo, stepped as :class:`~panda_bench_sim.core.PandaPlant`
steps PyBullet (no ROS import; imported only for a MuJoCo plant, MuJoCo's import costs a third of a second).

The model is the URDF as MuJoCo's compiler reads it (``MjSpec.from_file``) with every link a body of its own
(``fusestatic`` off, so a push acts on the link it names, at that link's centre of mass) and each link's
inertial replaced by the one PyBullet and the nominal model hold (:func:`~panda_bench_sim.dynamics.link_inertial`:
Bullet's diagonalisation of the file's tensor), so the two engines simulate the same rigid bodies. MuJoCo adds
nothing of its own: contacts, joint damping, armature, friction loss, springs and its automatic reset on
instability are off; the joint losses are the plant's (``dynamics.net_torques``, as on PyBullet), handed to
MuJoCo with the motor torque as ``qfrc_applied``. The joint limits stay on (MuJoCo's soft limit constraint,
PyBullet's its own: one of the places the engines differ, docs/design.md, Physics engines). The integrator is
semi-implicit Euler (``mjINT_EULER``: q̇ += q̈ Δt, then q += q̇ Δt), PyBullet's scheme; the time step is the
plant's physics step.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET

import mujoco
import numpy as np

from .contract.config import ConfigError
from .contract.panda import JOINT_NAMES, N_JOINTS
from .dynamics import GRAVITY, link_inertial

__all__ = ["MujocoArm", "VERSION"]

VERSION = mujoco.__version__
_DISABLED = (mujoco.mjtDisableBit.mjDSBL_CONTACT, mujoco.mjtDisableBit.mjDSBL_FRICTIONLOSS,
             mujoco.mjtDisableBit.mjDSBL_SPRING, mujoco.mjtDisableBit.mjDSBL_DAMPER,
             mujoco.mjtDisableBit.mjDSBL_EULERDAMP, mujoco.mjtDisableBit.mjDSBL_AUTORESET)


class MujocoArm:
    """One MuJoCo model and data of the Panda URDF at ``path`` (its XML ``root``), the plant's physics
    backend: the same methods :class:`~panda_bench_sim.core.PandaPlant` calls on its PyBullet one."""

    def __init__(self, path: str, root: ET.Element, physics_step: float, source):
        try:
            spec = mujoco.MjSpec.from_file(path)
        except Exception as exc:  # MuJoCo raises a plain ValueError with its parser's message
            raise ConfigError(source, "", f"MuJoCo cannot load the URDF: {str(exc).strip().splitlines()[0]}") from None
        spec.compiler.fusestatic = False
        spec.compiler.discardvisual = True
        spec.option.timestep = physics_step
        spec.option.gravity = (0.0, 0.0, -GRAVITY)
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
        for bit in _DISABLED:
            spec.option.disableflags |= int(bit)
        for link in root.iter("link"):
            body = spec.body(link.get("name"))
            mass, com, tensor = link_inertial(link, f"{source}: link {link.get('name')}")
            body.explicitinertial = True
            body.mass = mass
            body.ipos = com
            body.iquat = (1.0, 0.0, 0.0, 0.0)
            if tensor[0, 1] == 0.0 and tensor[0, 2] == 0.0 and tensor[1, 2] == 0.0:  # diagonal (also all zero)
                body.fullinertia = (np.nan,) * 6
                body.inertia = np.diag(tensor)
            else:
                body.fullinertia = (tensor[0, 0], tensor[1, 1], tensor[2, 2], tensor[0, 1], tensor[0, 2],
                                    tensor[1, 2])
        for joint in spec.joints:
            joint.damping = np.zeros_like(joint.damping)
            joint.armature = 0.0
            joint.frictionloss = 0.0
        try:
            self.model = spec.compile()
        except Exception as exc:
            raise ConfigError(source, "", f"MuJoCo cannot compile the URDF: {str(exc).strip().splitlines()[0]}") \
                from None
        m = self.model
        if m.nv != N_JOINTS:
            raise ConfigError(source, "", f"MuJoCo finds {m.nv} degrees of freedom, not the Panda's {N_JOINTS}")
        ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name) for name in JOINT_NAMES]
        if min(ids) < 0 or list(m.jnt_dofadr[ids]) != list(range(N_JOINTS)) \
                or list(m.jnt_qposadr[ids]) != list(range(N_JOINTS)):
            raise ConfigError(source, "", f"MuJoCo's joints are not {list(JOINT_NAMES)} in that order")
        self.data = mujoco.MjData(m)
        self._query = mujoco.MjData(m)  # model queries, never the plant's own state
        self.link_index = {m.body(b).name: b for b in range(1, m.nbody)}
        limits = {j.get("name"): j.find("limit") for j in root.iter("joint")}
        # The limits PyBullet reads from the same file (getJointInfo: effort, lower, upper).
        self.tau_limit = np.array([float(limits[n].get("effort", 0.0)) for n in JOINT_NAMES])
        self.q_lower = np.array([float(limits[n].get("lower", 0.0)) for n in JOINT_NAMES])
        self.q_upper = np.array([float(limits[n].get("upper", -1.0)) for n in JOINT_NAMES])
        self.qpos, self.qvel = self.data.qpos, self.data.qvel  # views into MuJoCo's state (mj_step writes them)

    # -- the plant's state and steps -------------------------------------------------------
    def joint_limits(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(effort limit, lower, upper position limits) of panda_joint1..7, from the file as PyBullet reads them."""
        return self.tau_limit.copy(), self.q_lower.copy(), self.q_upper.copy()

    def reset_joints(self, q, qd) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = q
        self.data.qvel[:] = qd
        mujoco.mj_forward(self.model, self.data)

    def joint_states(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.qpos, self.data.qvel

    def step(self, tau, link, force, torque) -> None:
        """One physics step with the net joint torques ``tau`` and (``link`` not None) the wrench at that body's
        centre of mass in the world frame (``xfrc_applied`` acts at ``xipos``, the CoM, as PyBullet's push)."""
        d = self.data
        d.qfrc_applied[:] = tau
        xfrc = d.xfrc_applied
        if link is not None:
            xfrc[link, :3] = force
            xfrc[link, 3:] = torque
            mujoco.mj_step(self.model, d)
            xfrc[link] = 0.0
        else:
            mujoco.mj_step(self.model, d)

    def link_position(self, link: int) -> np.ndarray:
        return self.data.xpos[link].copy()

    # -- model queries on a data of their own ----------------------------------------------
    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        d = self._query
        d.qpos[:], d.qvel[:], d.qacc[:] = q, qd, qdd
        mujoco.mj_inverse(self.model, d)
        return d.qfrc_inverse.copy()

    def mass_matrix(self, q) -> np.ndarray:
        d = self._query
        d.qpos[:] = q
        mujoco.mj_forward(self.model, d)
        out = np.zeros((N_JOINTS, N_JOINTS))
        mujoco.mj_fullM(self.model, d, out)
        return out

    def dynamics(self, link: str) -> tuple[float, np.ndarray]:
        b = self.link_index[link]
        return float(self.model.body_mass[b]), self.model.body_inertia[b].copy()

    def close(self) -> None:
        self.model = self.data = self._query = None
