#!/usr/bin/env python3
"""Writes the Panda URDFs of this project from the tables of docs/reference.md, Panda data, Gaz 2019 dynamics
and Gazebo reference model.

Run from the repository root: ``python urdf/make_urdf.py``. The generated files
are committed; this script is how they were written and how to regenerate them.
Kinematics (docs/reference.md, Panda data) are shared; the inertials differ per plant preset:
``panda.urdf`` / ``panda_hand.urdf`` carry Gaz et al. 2019 (docs/reference.md, Gaz 2019 dynamics),
``panda_gazebo_reference.urdf`` the original Gazebo model (docs/reference.md, Gazebo reference model).
"""
from itertools import product
from math import pi
from pathlib import Path

import numpy as np

JOINTS = [  # xyz, rpy of joint j (parent link j-1 -> child link j)
    ((0, 0, 0.333), (0, 0, 0)),
    ((0, 0, 0), (-pi / 2, 0, 0)),
    ((0, -0.316, 0), (pi / 2, 0, 0)),
    ((0.0825, 0, 0), (pi / 2, 0, 0)),
    ((-0.0825, 0.384, 0), (-pi / 2, 0, 0)),
    ((0, 0, 0), (pi / 2, 0, 0)),
    ((0.088, 0, 0), (pi / 2, 0, 0)),
]
FLANGE = ((0, 0, 0.107), (0, 0, 0))
Q_MIN = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
Q_MAX = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
QD_MAX = [2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100]
TAU_MAX = [87, 87, 87, 87, 12, 12, 12]

# (mass, com xyz, (ixx, ixy, ixz, iyy, iyz, izz)) per link 0..8
GAZ2019 = [
    (0.629769, (-0.041018, -0.00014, 0.049974), (0.00315, 0, 0, 0.00388, 0, 0.004285)),
    (4.970684, (3.875e-3, 2.081e-3, -0.04762), (0.70337, -1.39e-4, 6.772e-3, 0.70661, 1.9169e-2, 9.117e-3)),
    (0.646926, (-3.141e-3, -2.872e-2, 3.495e-3), (7.962e-3, -3.925e-3, 1.0254e-2, 2.811e-2, 7.04e-4, 2.5995e-2)),
    (3.228604, (2.7518e-2, 3.9252e-2, -6.6502e-2), (3.7242e-2, -4.761e-3, -1.1396e-2, 3.6155e-2, -1.2805e-2, 1.083e-2)),
    (3.587895, (-5.317e-2, 0.104419, 2.7454e-2), (2.5853e-2, 7.796e-3, -1.332e-3, 1.9552e-2, 8.641e-3, 2.8323e-2)),
    (1.225946, (-1.1953e-2, 4.1065e-2, -3.8437e-2), (3.5549e-2, -2.117e-3, -4.037e-3, 2.9474e-2, 2.29e-4, 8.627e-3)),
    (1.666555, (6.0149e-2, -1.4117e-2, -1.0517e-2), (1.964e-3, 1.09e-4, -1.158e-3, 4.354e-3, 3.41e-4, 5.433e-3)),
    (0.735522, (1.0517e-2, -4.252e-3, 6.1597e-2), (1.2516e-2, -4.28e-4, -1.196e-3, 1.0027e-2, -7.41e-4, 4.815e-3)),
    (0.0, (0, 0, 0), (0, 0, 0, 0, 0, 0)),  # flange: a massless frame
]
# Original Gazebo inertials as published; links 3 and 5 are not positive definite. The URDF gets the
# nearest physically valid tensors instead (VALID_INERTIA_LINKS, nearest_valid_inertia).
GAZEBO_REFERENCE = [
    (3.06357, (-0.029190, -0.000879, 0.056603), (0.009, 0, -0.0001, 0.0122, 0, 0.0122)),
    (2.34471, (0.000011, -0.031266, -0.069373), (0.01418, 0, 0, 0.01181, 0.00236, 0.005515)),
    (2.36414, (-0.000013, -0.070322, 0.031178), (0.014, 0, 0, 0.0055, -0.0023, 0.01259)),
    (2.38050, (0.044348, 0.024928, -0.038130), (0.00716, -0.00102, -0.0204, 0.0092, -0.00102, 0.007159)),
    (2.42754, (-0.038550, 0.039526, 0.024716), (0.008164, 0.003061, 0.00102, 0.008165, 0.00102, 0.009185)),
    (3.49611, (-0.000064, 0.038412, -0.109970), (0.0307, 0, 0, 0.02761, -0.0613, 0.00818)),
    (1.46736, (0.051002, 0.006933, 0.006169), (0.00205, 0, 0, 0.004089, 0, 0.0049)),
    (0.45606, (0, 0, 0), (0.3, 0, 0, 0.3, 0, 0.3)),
    (0.001, (0, 0, 0), (0.3, 0, 0, 0.3, 0, 0.3)),
]
# Links whose published tensor no rigid body has; PyBullet zeroes such a tensor at load.
VALID_INERTIA_LINKS = (3, 5)
MIN_PRINCIPAL = 1e-4  # kg·m², smallest principal moment allowed (a thin rod's about its axis)
TRIANGLE_MARGIN = 1e-6  # kg·m², slack in I3 <= I1 + I2, so rounding keeps the tensor valid


def _tensor(ixx, ixy, ixz, iyy, iyz, izz):
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def nearest_valid_inertia(values, floor=MIN_PRINCIPAL, margin=TRIANGLE_MARGIN):
    """The physically valid inertia tensor nearest (Frobenius norm) to ``values`` = (ixx, ixy, ixz, iyy, iyz, izz).

    Valid: principal moments >= ``floor`` and the largest at most the sum of the other two. The
    constraint set depends on the eigenvalues only, so the nearest tensor keeps the eigenvectors and
    projects the sorted eigenvalues onto {mu_i >= floor, mu_3 <= mu_1 + mu_2 - margin}: an exact
    least-squares projection, found by trying every set of active constraints.
    Returns (the six values, relative Frobenius distance).
    """
    published = _tensor(*values)
    lam, vec = np.linalg.eigh(published)
    rows = [np.eye(3)[i] for i in range(3)] + [np.array([1.0, 1.0, -1.0])]
    rhs = [floor, floor, floor, margin]  # row · mu >= rhs
    best = None
    for active in product((False, True), repeat=4):
        a = np.array([r for r, on in zip(rows, active) if on]).reshape(-1, 3)
        b = np.array([v for v, on in zip(rhs, active) if on])
        if a.shape[0]:  # minimise |mu - lam|² subject to a·mu = b (KKT system)
            kkt = np.block([[np.eye(3), a.T], [a, np.zeros((a.shape[0], a.shape[0]))]])
            try:
                mu = np.linalg.solve(kkt, np.concatenate([lam, b]))[:3]
            except np.linalg.LinAlgError:
                continue
        else:
            mu = lam
        if all(r @ mu >= v - 1e-15 for r, v in zip(rows, rhs)):
            dist = np.sum((mu - lam) ** 2)
            if best is None or dist < best[0]:
                best = (dist, mu)
    valid = vec @ np.diag(best[1]) @ vec.T
    six = tuple(float(f"{valid[i, j]:.8g}") for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)))
    return six, float(np.linalg.norm(_tensor(*six) - published) / np.linalg.norm(published))


HAND = (0.73, (-0.01, 0, 0.03), (0.001, 0, 0, 0.0025, 0, 0.0017))
# Simple collision/visual cylinders (radius, length, z offset) per link; meshes are not needed.
SHAPES = [(0.06, 0.2, 0.1), (0.06, 0.28, -0.15), (0.06, 0.12, 0.0), (0.06, 0.24, -0.1), (0.055, 0.12, 0.0),
          (0.055, 0.3, -0.12), (0.05, 0.1, 0.0), (0.045, 0.08, 0.04), (0.04, 0.01, 0.0)]


def fmt(v):
    return " ".join(f"{x:.10g}" for x in v)


def link(name, inertial, shape):
    lines = [f'  <link name="{name}">']
    if inertial is not None:
        m, com, (ixx, ixy, ixz, iyy, iyz, izz) = inertial
        lines += [
            "    <inertial>",
            f'      <origin xyz="{fmt(com)}" rpy="0 0 0"/>',
            f'      <mass value="{m:.10g}"/>',
            f'      <inertia ixx="{ixx:.10g}" ixy="{ixy:.10g}" ixz="{ixz:.10g}" '
            f'iyy="{iyy:.10g}" iyz="{iyz:.10g}" izz="{izz:.10g}"/>',
            "    </inertial>",
        ]
    if shape is not None:
        r, length, z = shape
        geom = f'<cylinder radius="{r}" length="{length}"/>'
        for tag in ("visual", "collision"):
            lines += [f"    <{tag}>", f'      <origin xyz="0 0 {z}" rpy="0 0 0"/>',
                      f"      <geometry>{geom}</geometry>", f"    </{tag}>"]
    lines.append("  </link>")
    return lines


def urdf(robot, inertials, damping, hand):
    out = ['<?xml version="1.0"?>', f"<!-- Generated by urdf/make_urdf.py for panda bench: {robot} -->",
           '<robot name="panda">']
    out += link("panda_link0", inertials[0], SHAPES[0])
    for j, (xyz, rpy) in enumerate(JOINTS, start=1):
        out += link(f"panda_link{j}", inertials[j], SHAPES[j])
        out += [
            f'  <joint name="panda_joint{j}" type="revolute">',
            f'    <parent link="panda_link{j - 1}"/>',
            f'    <child link="panda_link{j}"/>',
            f'    <origin xyz="{fmt(xyz)}" rpy="{fmt(rpy)}"/>',
            '    <axis xyz="0 0 1"/>',
            f'    <limit lower="{Q_MIN[j - 1]}" upper="{Q_MAX[j - 1]}" velocity="{QD_MAX[j - 1]}" '
            f'effort="{TAU_MAX[j - 1]}"/>',
            f'    <dynamics damping="{damping}" friction="0.0"/>',
            "  </joint>",
        ]
    out += link("panda_link8", inertials[8], None)
    out += ['  <joint name="panda_joint8" type="fixed">', '    <parent link="panda_link7"/>',
            '    <child link="panda_link8"/>', f'    <origin xyz="{fmt(FLANGE[0])}" rpy="0 0 0"/>', "  </joint>"]
    if hand:
        out += link("panda_hand", HAND, (0.04, 0.1, 0.05))
        out += ['  <joint name="panda_hand_joint" type="fixed">', '    <parent link="panda_link8"/>',
                '    <child link="panda_hand"/>', f'    <origin xyz="0 0 0" rpy="0 0 {-pi / 4:.10g}"/>', "  </joint>"]
    out.append("</robot>")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    here = Path(__file__).resolve().parent
    (here / "panda.urdf").write_text(urdf("Gaz et al. 2019 identified inertials", GAZ2019, 0.0, hand=False))
    (here / "panda_hand.urdf").write_text(urdf("Gaz et al. 2019 identified inertials, with hand", GAZ2019, 0.0,
                                               hand=True))
    reference = list(GAZEBO_REFERENCE)
    for i in VALID_INERTIA_LINKS:
        m, com, published = reference[i]
        valid, rel = nearest_valid_inertia(published)
        reference[i] = (m, com, valid)
        print(f"panda_link{i}: published {published} -> nearest valid {valid} (relative Frobenius distance {rel:.3f})")
    (here / "panda_gazebo_reference.urdf").write_text(
        urdf("original Gazebo inertials (reproduction only; links 3 and 5: the nearest physically valid tensors "
             "to the published, non-positive-definite ones)", reference, 1.0, hand=False))
