"""Forward kinematics of the Panda from its URDF, in plain numpy (no ROS, no PyBullet).

The analysis needs end-effector and link positions for whole runs (60 s at
1 kHz), and the task layer needs link CoM velocities along a reference, so
everything here is vectorised over samples: ``*_many`` methods take an
``(N, 7)`` array of joint positions and never loop over N in Python.

Conventions are the URDF's (and PyBullet's): a joint's child frame is
``parent · Trans(xyz) · RPY(rpy) · Rot(axis, q)`` with RPY = Rz(y) Ry(p) Rx(r);
``link_position`` is the link frame's origin, ``com_position`` the origin of its
``<inertial>`` frame. Movable joints outside ``panda_joint1..7`` (fingers) are
held at zero.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .contract.panda import JOINT_NAMES, N_JOINTS, Q_MAX, Q_MIN

__all__ = ["Kinematics", "FLANGE_LINK"]

FLANGE_LINK = "panda_link8"
_MOVABLE = ("revolute", "continuous")


def parse_floats(text: str | None, default, where: str) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=float)
    try:
        values = np.array([float(v) for v in text.split()])
    except ValueError:
        raise ValueError(f"{where}: expected 3 numbers, got {text!r}") from None
    if values.shape != (3,):
        raise ValueError(f"{where}: expected 3 numbers, got {text!r}")
    return values


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


@dataclass(frozen=True)
class _Joint:
    name: str
    parent: str
    child: str
    xyz: np.ndarray
    rot: np.ndarray  # 3×3 from the origin's rpy
    axis: np.ndarray | None  # unit axis in the child frame; None = fixed (or a held non-arm joint)
    q_index: int | None  # column of q driving this joint


class Kinematics:
    """Link frames of a URDF tree as functions of the seven Panda joint positions."""

    def __init__(self, root: str, joints: list[_Joint], coms: dict[str, np.ndarray], source: str = ""):
        self.root = root
        self.source = source
        self._by_child = {j.child: j for j in joints}
        self._coms = coms
        # Root-to-link joint chains, so a query computes only the joints its link depends on.
        self._chains: dict[str, tuple[_Joint, ...]] = {root: ()}
        for link in self._topological(joints):
            j = self._by_child[link]
            self._chains[link] = self._chains[j.parent] + (j,)
        self.link_names: tuple[str, ...] = tuple(self._chains)

    @staticmethod
    def _topological(joints: list[_Joint]) -> list[str]:
        children: dict[str, list[str]] = {}
        for j in joints:
            children.setdefault(j.parent, []).append(j.child)
        parents = {j.child for j in joints}
        roots = [p for p in children if p not in parents]
        order, stack = [], list(reversed(roots))
        while stack:
            link = stack.pop()
            if link not in roots:
                order.append(link)
            stack.extend(reversed(children.get(link, [])))
        return order

    @classmethod
    def from_urdf(cls, path: str | Path) -> "Kinematics":
        """Parse joints (origin, axis) and link CoMs (``<inertial><origin>``) of a URDF file."""
        path = Path(path)
        try:
            robot = ET.parse(path).getroot()
        except (ET.ParseError, OSError) as exc:
            raise ValueError(f"{path}: cannot read URDF: {exc}") from None
        return cls._from_robot(robot, path)

    @classmethod
    def from_string(cls, text: str, source: str = "robot_description") -> "Kinematics":
        """As :meth:`from_urdf`, from URDF text (a recorded ``robot_description``); ``source`` names it in errors."""
        try:
            robot = ET.fromstring(text)
        except ET.ParseError as exc:
            raise ValueError(f"{source}: cannot read URDF: {exc}") from None
        return cls._from_robot(robot, source)

    @classmethod
    def _from_robot(cls, robot: ET.Element, path) -> "Kinematics":
        joints = []
        for el in robot.iter("joint"):
            name = el.get("name", "")
            parent, child = el.find("parent"), el.find("child")
            if parent is None or child is None:
                raise ValueError(f"{path}: joint {name}: parent or child missing")
            origin = el.find("origin")
            where = f"{path}: joint {name}: origin"
            xyz = parse_floats(None if origin is None else origin.get("xyz"), (0, 0, 0), where + " xyz")
            rpy = parse_floats(None if origin is None else origin.get("rpy"), (0, 0, 0), where + " rpy")
            axis = q_index = None
            if el.get("type") in _MOVABLE and name in JOINT_NAMES:
                ax = el.find("axis")
                axis = parse_floats(None if ax is None else ax.get("xyz"), (1, 0, 0), f"{path}: joint {name}: axis")
                axis = axis / np.linalg.norm(axis)
                q_index = JOINT_NAMES.index(name)
            joints.append(_Joint(name, parent.get("link"), child.get("link"), xyz, rpy_matrix(rpy), axis, q_index))
        missing = [n for n in JOINT_NAMES if not any(j.name == n and j.q_index is not None for j in joints)]
        if missing:
            raise ValueError(f"{path}: not a Panda URDF: revolute joints {missing} missing")
        coms = {}
        for el in robot.iter("link"):
            origin = el.find("inertial/origin")
            coms[el.get("name")] = parse_floats(None if origin is None else origin.get("xyz"), (0, 0, 0),
                                           f"{path}: link {el.get('name')}: inertial origin")
        parents = {j.parent for j in joints} - {j.child for j in joints}
        if len(parents) != 1:
            raise ValueError(f"{path}: expected one root link, found {sorted(parents)}")
        return cls(parents.pop(), joints, coms, str(path))

    # ------------------------------------------------------------------ core (vectorised)
    def _check_link(self, link: str) -> None:
        if link not in self._chains:
            raise KeyError(f"unknown link '{link}'; known: {', '.join(self.link_names)}")

    @staticmethod
    def _as_samples(Q) -> np.ndarray:
        Q = np.asarray(Q, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != N_JOINTS:
            raise ValueError(f"expected joint positions of shape (N, {N_JOINTS}), got {Q.shape}")
        return Q

    def _frames(self, Q: np.ndarray, link: str, joint_frames: list | None = None):
        """World rotation (N,3,3) and origin (N,3) of ``link``; optionally collects (axis_world, origin) per joint."""
        n = Q.shape[0]
        R = np.broadcast_to(np.eye(3), (n, 3, 3))
        p = np.zeros((n, 3))
        for j in self._chains[link]:
            p = p + R @ j.xyz
            # (N,3,3)·(3,3) as one (3N,3)·(3,3) BLAS product: much faster than a batched matmul.
            R = (R.reshape(-1, 3) @ j.rot).reshape(n, 3, 3)
            if j.axis is not None:
                if joint_frames is not None:
                    joint_frames.append((R @ j.axis, p, j.q_index))
                R = _rotate_about_axis(R, j.axis, Q[:, j.q_index])
        return R, p

    def positions_many(self, Q, link: str = FLANGE_LINK, offset=None) -> np.ndarray:
        """(N, 3) world positions of ``link``'s origin (plus ``offset``, a point in the link frame)."""
        self._check_link(link)
        R, p = self._frames(self._as_samples(Q), link)
        if offset is not None:
            p = p + R @ np.asarray(offset, dtype=float)
        return p

    def com_positions_many(self, Q, link: str) -> np.ndarray:
        """(N, 3) world positions of ``link``'s centre of mass."""
        self._check_link(link)
        return self.positions_many(Q, link, self._coms.get(link, np.zeros(3)))

    def twists_many(self, Q, QD, link: str = FLANGE_LINK, offset=None) -> tuple[np.ndarray, np.ndarray]:
        """((N, 3) linear velocity of a point fixed in ``link`` (its origin, or ``offset`` / ``"com"``), (N, 3)
        angular velocity of ``link``), world frame, from one pass over the joints above it.

        Exact (geometric Jacobian): v = Σ_j q̇_j a_j × (p − o_j), ω = Σ_j q̇_j a_j (a_j the joint axes in the
        world frame).
        """
        self._check_link(link)
        Q = self._as_samples(Q)
        QD = self._as_samples(QD)
        if isinstance(offset, str):
            if offset != "com":
                raise ValueError(f"offset must be a 3-vector or 'com', got {offset!r}")
            offset = self._coms.get(link, np.zeros(3))
        frames: list = []
        R, p = self._frames(Q, link, frames)
        if offset is not None:
            p = p + R @ np.asarray(offset, dtype=float)
        v, w = np.zeros_like(p), np.zeros_like(p)
        for axis, origin, qi in frames:
            qd = QD[:, qi:qi + 1]
            v += np.cross(axis, p - origin) * qd
            w += axis * qd
        return v, w

    def velocities_many(self, Q, QD, link: str = FLANGE_LINK, offset=None) -> np.ndarray:
        """(N, 3) world linear velocities of a point fixed in ``link`` (:meth:`twists_many`)."""
        return self.twists_many(Q, QD, link, offset)[0]

    def angular_velocities_many(self, Q, QD, link: str = FLANGE_LINK) -> np.ndarray:
        """(N, 3) world angular velocities of ``link`` (:meth:`twists_many`)."""
        return self.twists_many(Q, QD, link)[1]

    def link_frames_many(self, Q) -> dict[str, np.ndarray]:
        """``{link: (N, 4, 4)}`` world transforms of every link."""
        Q = self._as_samples(Q)
        out = {}
        for link in self.link_names:
            R, p = self._frames(Q, link)
            T = np.zeros((Q.shape[0], 4, 4))
            T[:, :3, :3] = R
            T[:, :3, 3] = p
            T[:, 3, 3] = 1.0
            out[link] = T
        return out

    def joint_transforms_many(self, Q) -> dict[str, tuple[str, np.ndarray, np.ndarray]]:
        """``{child link: (parent link, (N, 3) translation, (N, 4) quaternion x, y, z, w)}`` for every joint: the
        child's frame in its parent's, as robot_state_publisher sends them on /tf (tree order)."""
        Q = self._as_samples(Q)
        n = Q.shape[0]
        links = [link for link in self.link_names if link != self.root]
        R = np.empty((len(links), n, 3, 3))
        for k, link in enumerate(links):
            j = self._by_child[link]
            R[k] = _rotate_about_axis(np.broadcast_to(j.rot, (n, 3, 3)), j.axis, Q[:, j.q_index]) \
                if j.axis is not None else j.rot
        quats = quaternions(R.reshape(-1, 3, 3)).reshape(len(links), n, 4)  # one call: it costs per call, not row
        return {link: (self._by_child[link].parent, np.broadcast_to(self._by_child[link].xyz, (n, 3)).copy(), quats[k])
                for k, link in enumerate(links)}

    def fixed_links(self) -> frozenset[str]:
        """Links whose joint to their parent does not move (fixed joints, and joints the seven never drive):
        their transform is constant, the /tf_static part."""
        return frozenset(link for link, j in self._by_child.items() if j.axis is None)

    def parent_links(self) -> dict[str, str]:
        """``{link: parent link}`` for every link but the root, in tree order (a parent before its children)."""
        return {link: self._by_child[link].parent for link in self.link_names if link != self.root}

    # ------------------------------------------------------------------ single configuration
    def link_frames(self, q) -> dict[str, np.ndarray]:
        """``{link: 4×4}`` world transform of every link at one configuration."""
        return {k: v[0] for k, v in self.link_frames_many(np.asarray(q, dtype=float).reshape(1, -1)).items()}

    def link_position(self, q, link: str) -> np.ndarray:
        return self.positions_many(np.asarray(q, dtype=float).reshape(1, -1), link)[0]

    def com_position(self, q, link: str) -> np.ndarray:
        return self.com_positions_many(np.asarray(q, dtype=float).reshape(1, -1), link)[0]

    def flange_position(self, q) -> np.ndarray:
        """World position of the flange (``panda_link8`` origin), m."""
        return self.link_position(q, FLANGE_LINK)

    def com_offset(self, link: str) -> np.ndarray:
        """CoM of ``link`` in its own frame (the URDF's inertial origin)."""
        self._check_link(link)
        return self._coms.get(link, np.zeros(3)).copy()

    def moving_links(self) -> tuple[str, ...]:
        """Links whose frame origin moves with the joints (panda_link0..2 origins never do)."""
        # Deterministic sample of in-limit configurations; a fixed origin has zero spread over all of them.
        Q = np.random.default_rng(0).uniform(Q_MIN, Q_MAX, size=(8, N_JOINTS))
        return tuple(link for link in self.link_names if np.ptp(self.positions_many(Q, link), axis=0).max() > 1e-9)


def _rotate_about_axis(R: np.ndarray, axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``R · Rot(axis, angle)`` for (N,3,3) ``R`` and (N,) angles about a fixed unit ``axis`` (Rodrigues)."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    x, y, z = axis
    if x == 0.0 and y == 0.0:  # the Panda's case, local ±z: mix the first two columns, keep the third
        s = s * z
        out = np.empty_like(R)
        out[:, :, 0] = c * R[:, :, 0] + s * R[:, :, 1]
        out[:, :, 1] = c * R[:, :, 1] - s * R[:, :, 0]
        out[:, :, 2] = R[:, :, 2]
        return out
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    rot = np.eye(3) + s[:, :, None] * K + (1.0 - c)[:, :, None] * (K @ K)
    return R @ rot


def quaternions(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices → (N, 4) unit quaternions x, y, z, w with w ≥ 0 (Shepperd's method: the
    largest of the four squared components is taken from the diagonal, the others from it, so no branch
    divides by a small number)."""
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    diag = np.stack([1.0 + m00 - m11 - m22, 1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22, 1.0 + m00 + m11 + m22], 1)
    k = np.argmax(diag, axis=1)
    q = np.empty((R.shape[0], 4))
    s = 0.5 / np.sqrt(diag[np.arange(R.shape[0]), k])
    a, b, c = R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]
    xy, xz, yz = R[:, 0, 1] + R[:, 1, 0], R[:, 0, 2] + R[:, 2, 0], R[:, 1, 2] + R[:, 2, 1]
    big = 0.25 / s  # the largest component: ½·sqrt(diag[k])
    cases = {0: (big, xy * s, xz * s, a * s), 1: (xy * s, big, yz * s, b * s),
             2: (xz * s, yz * s, big, c * s), 3: (a * s, b * s, c * s, big)}
    for case, comps in cases.items():
        sel = k == case
        for i in range(4):
            q[sel, i] = comps[i][sel]
    q[q[:, 3] < 0] *= -1.0
    return q
