"""Compiled joint-space arithmetic of the Panda shared by the plant and the model (numba, no ROS).

Joint losses: the Gaz et al. 2019 sigmoid friction and viscous damping, folded into one
``(5, n)`` array per plant or model (:func:`loss_terms`). The plant subtracts them on every physics
step and the nominal model adds them in its inverse dynamics, both through :func:`friction_at`, so a
feedforward from the model cancels the plant's friction with the same arithmetic.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np

from panda_bench_sim.contract.compiled import njit

from .contract.panda import JOINT_NAMES, N_JOINTS
from .kinematics import parse_floats, rpy_matrix

__all__ = ["loss_terms", "friction_at", "joint_losses_into", "net_torques", "rigid_body_model", "link_inertial",
           "inverse_dynamics_into", "rigid_body_into", "gravity_rows_into", "mass_matrix_into", "MODEL_ROWS"]

# Rows of the loss array.
PHI1, NEG_PHI2, SHIFT, OFFSET, DAMPING = range(5)


def loss_terms(phi: np.ndarray | None, damping: np.ndarray) -> np.ndarray:
    """``(5, n)`` float64: φ1, −φ2, −φ2 φ3, the offset φ1 / (1 + exp(−φ2 φ3)) and the damping per joint.

    ``phi`` None (no friction) leaves the first four rows zero: :func:`friction_at` is then exactly 0.
    """
    damping = np.asarray(damping, dtype=float)
    out = np.zeros((5, damping.size))
    out[DAMPING] = damping
    if phi is not None:
        out[PHI1] = phi[0]
        out[NEG_PHI2] = -phi[1]
        out[SHIFT] = -phi[1] * phi[2]
        # The offset with the same exp as the law itself, so τ_f(0) is exactly zero.
        for j in range(damping.size):
            out[OFFSET, j] = out[PHI1, j] / (1.0 + math.exp(out[SHIFT, j]))
    return out


@njit(cache=True, inline="always")
def friction_at(losses, j, v):
    """τ_f of joint ``j`` at velocity ``v``: φ1 / (1 + exp(−φ2 (v + φ3))) − φ1 / (1 + exp(−φ2 φ3))."""
    return losses[0, j] / (1.0 + math.exp(losses[1, j] * v + losses[2, j])) - losses[3, j]


@njit(cache=True)
def joint_losses_into(losses, qd, out):
    """``out[j]`` = friction(q̇_j) + damping_j q̇_j: the torque the joints lose, N·m."""
    for j in range(out.shape[0]):
        out[j] = friction_at(losses, j, qd[j]) + losses[4, j] * qd[j]


@njit(cache=True)
def net_torques(losses, applied, qd):
    """The torques PyBullet gets on a physics step: motor effort minus the joint losses, as a tuple of 7.

    Subtracted in the order (τ − friction) − damping·q̇, each joint on its own.
    """
    t0 = (applied[0] - friction_at(losses, 0, qd[0])) - losses[4, 0] * qd[0]
    t1 = (applied[1] - friction_at(losses, 1, qd[1])) - losses[4, 1] * qd[1]
    t2 = (applied[2] - friction_at(losses, 2, qd[2])) - losses[4, 2] * qd[2]
    t3 = (applied[3] - friction_at(losses, 3, qd[3])) - losses[4, 3] * qd[3]
    t4 = (applied[4] - friction_at(losses, 4, qd[4])) - losses[4, 4] * qd[4]
    t5 = (applied[5] - friction_at(losses, 5, qd[5])) - losses[4, 5] * qd[5]
    t6 = (applied[6] - friction_at(losses, 6, qd[6])) - losses[4, 6] * qd[6]
    return (t0, t1, t2, t3, t4, t5, t6)


# ------------------------------------------------------------------------------------------------
# Rigid-body dynamics of the arm: recursive Newton–Euler inverse dynamics and the composite-rigid-body
# mass matrix, on the model's URDF with fixed-joint children merged into their parents.
#
# The model is one (MODEL_ROWS, 7) float64 array, column i = body i (the child link of the i-th movable
# joint, parents before children), so a compiled law passes the whole model as one argument:
#   E (9, row-major): rotation of the joint frame at q = 0 in the parent body's frame; the joint turns
#       about that frame's z (an axis other than z is folded into the body's frame at parse time);
#   R_OFF (3): the joint frame's origin in the parent body's frame;  PARENT: parent body, −1 = base;
#   MASS, H (3: mass × CoM, body frame), I_O (6: xx yy zz xy xz yz about the body's origin);
#   the joint losses (5 rows, as loss_terms) and the base's acceleration (GRAVITY row, columns 0–2:
#   −g in the base frame, the usual trick that makes gravity an upward acceleration of the base).
# ------------------------------------------------------------------------------------------------
ROW_E, ROW_R, ROW_PARENT, ROW_MASS, ROW_H, ROW_I, ROW_LOSSES, ROW_GRAVITY = 0, 9, 12, 13, 14, 17, 23, 28
MODEL_ROWS = 29
GRAVITY = 9.81  # m/s² along −z of the world, as the plant's PyBullet world


@njit(cache=True, inline="always")
def _rotation(model, q, i, w):
    """``w[i, :9]`` = R = E · Rz(q_i), row-major: body i's orientation in its parent's frame."""
    c = math.cos(q[i])
    s = math.sin(q[i])
    for m in range(3):  # the first two columns of E mix, the third stays
        e0 = model[ROW_E + 3 * m, i]
        e1 = model[ROW_E + 3 * m + 1, i]
        w[i, 3 * m] = c * e0 + s * e1
        w[i, 3 * m + 1] = c * e1 - s * e0
        w[i, 3 * m + 2] = model[ROW_E + 3 * m + 2, i]


@njit(cache=True)
def _kinematics(model, q, qd, qdd, gravity_on, w):
    """Forward pass of RNEA: per body rotation (parent ← body), angular velocity, angular and linear
    acceleration of its origin, in body coordinates, into the scratch rows of ``w`` (n, 18)."""
    n = q.shape[0]
    for i in range(n):
        _rotation(model, q, i, w)
        p = int(model[ROW_PARENT, i])
        if p < 0:
            wx = wy = wz = 0.0
            dwx = dwy = dwz = 0.0
            if gravity_on:
                ax, ay, az = model[ROW_GRAVITY, 0], model[ROW_GRAVITY, 1], model[ROW_GRAVITY, 2]
            else:
                ax = ay = az = 0.0
        else:
            wx, wy, wz = w[p, 9], w[p, 10], w[p, 11]
            dwx, dwy, dwz = w[p, 12], w[p, 13], w[p, 14]
            rx, ry, rz = model[ROW_R, i], model[ROW_R + 1, i], model[ROW_R + 2, i]
            # a_p + ω̇_p × r + ω_p × (ω_p × r), parent coordinates
            vx = wy * rz - wz * ry
            vy = wz * rx - wx * rz
            vz = wx * ry - wy * rx
            ax = w[p, 15] + (dwy * rz - dwz * ry) + (wy * vz - wz * vy)
            ay = w[p, 16] + (dwz * rx - dwx * rz) + (wz * vx - wx * vz)
            az = w[p, 17] + (dwx * ry - dwy * rx) + (wx * vy - wy * vx)
        # into body coordinates: Rᵀ v
        R = w[i]
        owx = R[0] * wx + R[3] * wy + R[6] * wz
        owy = R[1] * wx + R[4] * wy + R[7] * wz
        owz = R[2] * wx + R[5] * wy + R[8] * wz
        w[i, 9] = owx
        w[i, 10] = owy
        w[i, 11] = owz + qd[i]
        # ω̇ = Rᵀ ω̇_p + z q̈ + (Rᵀ ω_p) × z q̇
        w[i, 12] = (R[0] * dwx + R[3] * dwy + R[6] * dwz) + owy * qd[i]
        w[i, 13] = (R[1] * dwx + R[4] * dwy + R[7] * dwz) - owx * qd[i]
        w[i, 14] = (R[2] * dwx + R[5] * dwy + R[8] * dwz) + qdd[i]
        w[i, 15] = R[0] * ax + R[3] * ay + R[6] * az
        w[i, 16] = R[1] * ax + R[4] * ay + R[7] * az
        w[i, 17] = R[2] * ax + R[5] * ay + R[8] * az


@njit(cache=True)
def rigid_body_into(model, q, qd, qdd, gravity_on, out):
    """``out`` = M(q) q̈ + c(q, q̇) (+ g(q) when ``gravity_on``), N·m: recursive Newton–Euler."""
    n = q.shape[0]
    w = np.empty((n, 18))
    _kinematics(model, q, qd, qdd, gravity_on, w)
    f = np.zeros((n, 6))  # force, moment about the body origin, body coordinates
    for i in range(n):
        wx, wy, wz = w[i, 9], w[i, 10], w[i, 11]
        dwx, dwy, dwz = w[i, 12], w[i, 13], w[i, 14]
        ax, ay, az = w[i, 15], w[i, 16], w[i, 17]
        m = model[ROW_MASS, i]
        hx, hy, hz = model[ROW_H, i], model[ROW_H + 1, i], model[ROW_H + 2, i]
        ixx, iyy, izz = model[ROW_I, i], model[ROW_I + 1, i], model[ROW_I + 2, i]
        ixy, ixz, iyz = model[ROW_I + 3, i], model[ROW_I + 4, i], model[ROW_I + 5, i]
        # F = m a + ω̇ × h + ω × (ω × h)
        whx = wy * hz - wz * hy
        why = wz * hx - wx * hz
        whz = wx * hy - wy * hx
        f[i, 0] += m * ax + (dwy * hz - dwz * hy) + (wy * whz - wz * why)
        f[i, 1] += m * ay + (dwz * hx - dwx * hz) + (wz * whx - wx * whz)
        f[i, 2] += m * az + (dwx * hy - dwy * hx) + (wx * why - wy * whx)
        # N = I ω̇ + ω × (I ω) + h × a
        lx = ixx * wx + ixy * wy + ixz * wz
        ly = ixy * wx + iyy * wy + iyz * wz
        lz = ixz * wx + iyz * wy + izz * wz
        f[i, 3] += (ixx * dwx + ixy * dwy + ixz * dwz) + (wy * lz - wz * ly) + (hy * az - hz * ay)
        f[i, 4] += (ixy * dwx + iyy * dwy + iyz * dwz) + (wz * lx - wx * lz) + (hz * ax - hx * az)
        f[i, 5] += (ixz * dwx + iyz * dwy + izz * dwz) + (wx * ly - wy * lx) + (hx * ay - hy * ax)
    for i in range(n - 1, -1, -1):
        out[i] = f[i, 5]  # the joint turns about the body's z
        p = int(model[ROW_PARENT, i])
        if p >= 0:
            _add_to_parent(model, w, i, f[i], f[p])


@njit(cache=True)
def gravity_rows_into(model, q, out):
    """``out[k]`` = g(``q[k]``) for every row of the (N, n) ``q``: :func:`rigid_body_into` with zero velocity and
    acceleration row by row (the same arithmetic as one call per row, without Python between the rows)."""
    zeros = np.zeros(q.shape[1])
    for k in range(q.shape[0]):
        rigid_body_into(model, q[k], zeros, zeros, True, out[k])


@njit(cache=True, inline="always")
def _add_to_parent(model, w, i, child, parent):
    """``parent`` += the wrench ``child`` of body i (force, moment about its origin) in the parent's frame."""
    R = w[i]
    fx = R[0] * child[0] + R[1] * child[1] + R[2] * child[2]
    fy = R[3] * child[0] + R[4] * child[1] + R[5] * child[2]
    fz = R[6] * child[0] + R[7] * child[1] + R[8] * child[2]
    rx, ry, rz = model[ROW_R, i], model[ROW_R + 1, i], model[ROW_R + 2, i]
    parent[0] += fx
    parent[1] += fy
    parent[2] += fz
    parent[3] += (R[0] * child[3] + R[1] * child[4] + R[2] * child[5]) + (ry * fz - rz * fy)
    parent[4] += (R[3] * child[3] + R[4] * child[4] + R[5] * child[5]) + (rz * fx - rx * fz)
    parent[5] += (R[6] * child[3] + R[7] * child[4] + R[8] * child[5]) + (rx * fy - ry * fx)


@njit(cache=True)
def inverse_dynamics_into(model, q, qd, qdd, out, with_losses):
    """``out`` = the motor torque that gives q̈ at (q, q̇), N·m: the rigid body with gravity, and with
    ``with_losses`` the joint losses added as (rigid body + damping·q̇) + friction(q̇), per joint: the
    order the plant takes them off again (:func:`net_torques`), so a feedforward cancels them."""
    rigid_body_into(model, q, qd, qdd, True, out)
    if with_losses:
        losses = model[ROW_LOSSES:ROW_LOSSES + 5]
        for j in range(out.shape[0]):
            out[j] = (out[j] + losses[4, j] * qd[j]) + friction_at(losses, j, qd[j])


@njit(cache=True)
def mass_matrix_into(model, q, out):
    """``out`` (n, n) = M(q), kg·m²: composite rigid bodies (each body's inertia plus its subtree's,
    about its origin), then each column's wrench carried down to the base."""
    n = q.shape[0]
    w = np.empty((n, 9))
    c = np.empty((n, 10))  # composite m, h (3), I_O (xx yy zz xy xz yz), body coordinates
    for i in range(n):
        _rotation(model, q, i, w)
        c[i, 0] = model[ROW_MASS, i]
        for k in range(3):
            c[i, 1 + k] = model[ROW_H + k, i]
        for k in range(6):
            c[i, 4 + k] = model[ROW_I + k, i]
    scratch = np.empty((3, 3, 3))
    for i in range(n - 1, -1, -1):
        p = int(model[ROW_PARENT, i])
        if p >= 0:
            _add_inertia_to_parent(model, w, i, c[i], c[p], scratch)
    for i in range(n):
        # the wrench that accelerates body i's subtree at unit q̈_i: moment I_c z, force z × h_c
        nx, ny, nz = c[i, 8], c[i, 9], c[i, 6]
        fx, fy, fz = -c[i, 2], c[i, 1], 0.0
        out[i, i] = nz
        j = i
        p = int(model[ROW_PARENT, j])
        while p >= 0:
            R = w[j]
            gx = R[0] * fx + R[1] * fy + R[2] * fz
            gy = R[3] * fx + R[4] * fy + R[5] * fz
            gz = R[6] * fx + R[7] * fy + R[8] * fz
            rx, ry, rz = model[ROW_R, j], model[ROW_R + 1, j], model[ROW_R + 2, j]
            mx = (R[0] * nx + R[1] * ny + R[2] * nz) + (ry * gz - rz * gy)
            my = (R[3] * nx + R[4] * ny + R[5] * nz) + (rz * gx - rx * gz)
            mz = (R[6] * nx + R[7] * ny + R[8] * nz) + (rx * gy - ry * gx)
            fx, fy, fz, nx, ny, nz = gx, gy, gz, mx, my, mz
            out[i, p] = nz
            out[p, i] = nz
            j = p
            p = int(model[ROW_PARENT, j])


@njit(cache=True, inline="always")
def _add_inertia_to_parent(model, w, i, child, parent, scratch):
    """``parent`` += body i's inertia ``child`` (m, h, I_O) expressed in the parent's frame about its origin
    (``scratch``: (3, 3, 3) work space)."""
    R = w[i]
    m = child[0]
    # h_R = R h ; I_rot = R I Rᵀ
    hx = R[0] * child[1] + R[1] * child[2] + R[2] * child[3]
    hy = R[3] * child[1] + R[4] * child[2] + R[5] * child[3]
    hz = R[6] * child[1] + R[7] * child[2] + R[8] * child[3]
    I, RI, Ir = scratch[0], scratch[1], scratch[2]
    I[0, 0], I[1, 1], I[2, 2] = child[4], child[5], child[6]
    I[0, 1] = I[1, 0] = child[7]
    I[0, 2] = I[2, 0] = child[8]
    I[1, 2] = I[2, 1] = child[9]
    for a in range(3):
        for b in range(3):
            RI[a, b] = R[3 * a] * I[0, b] + R[3 * a + 1] * I[1, b] + R[3 * a + 2] * I[2, b]
    for a in range(3):
        for b in range(3):
            Ir[a, b] = RI[a, 0] * R[3 * b] + RI[a, 1] * R[3 * b + 1] + RI[a, 2] * R[3 * b + 2]
    r = (model[ROW_R, i], model[ROW_R + 1, i], model[ROW_R + 2, i])
    h = (hx, hy, hz)
    rh = r[0] * hx + r[1] * hy + r[2] * hz
    rr = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
    # I_parent = R I Rᵀ − (h rᵀ + r hᵀ − 2 (r·h) E) − m (r rᵀ − |r|² E)
    pairs = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
    for k in range(6):
        a, b = pairs[k]
        v = Ir[a, b] - (h[a] * r[b] + r[a] * h[b]) - m * (r[a] * r[b])
        if a == b:
            v += 2.0 * rh + m * rr
        parent[4 + k] += v
    parent[0] += m
    parent[1] += hx + m * r[0]
    parent[2] += hy + m * r[1]
    parent[3] += hz + m * r[2]


# ------------------------------------------------------------------------------------------------ URDF → model
def _bullet_principal_axes(tensor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(principal moments, axes as columns) of an inertia tensor, exactly as PyBullet finds them.

    PyBullet (URDF_USE_INERTIA_FROM_FILE) diagonalises a tensor with off-diagonal terms by Bullet's
    Jacobi sweeps (btMatrix3x3::diagonalize, threshold 1e-6, 30 steps), keeps the diagonal and drops
    what is left off it. The plant simulates that body, so the model takes the same steps: it then
    agrees with PyBullet to rounding, not to the 1e-6-relative residual of the sweeps.
    """
    m = np.array(tensor, dtype=float)
    rot = np.eye(3)
    if m[0, 1] == 0.0 and m[0, 2] == 0.0 and m[1, 2] == 0.0:
        return np.diag(m).copy(), rot
    eps = np.finfo(float).eps
    step = 30
    while step > 0:
        p, q, r = 0, 1, 2
        largest = abs(m[0, 1])
        v = abs(m[0, 2])
        if v > largest:
            q, r, largest = 2, 1, v
        v = abs(m[1, 2])
        if v > largest:
            p, q, r, largest = 1, 2, 0, v
        t = 1e-6 * (abs(m[0, 0]) + abs(m[1, 1]) + abs(m[2, 2]))
        if largest <= t:
            if largest <= eps * t:
                break
            step = 1
        mpq = m[p, q]
        theta = (m[q, q] - m[p, p]) / (2 * mpq)
        theta2 = theta * theta
        if theta2 * theta2 < 10 / eps:
            t = 1 / (theta + math.sqrt(1 + theta2)) if theta >= 0 else 1 / (theta - math.sqrt(1 + theta2))
            cos = 1 / math.sqrt(1 + t * t)
            sin = cos * t
        else:  # nearly diagonal
            t = 1 / (theta * (2 + 0.5 / theta2))
            cos = 1 - 0.5 * t * t
            sin = cos * t
        m[p, q] = m[q, p] = 0.0
        m[p, p] -= t * mpq
        m[q, q] += t * mpq
        mrp, mrq = m[r, p], m[r, q]
        m[r, p] = m[p, r] = cos * mrp - sin * mrq
        m[r, q] = m[q, r] = cos * mrq + sin * mrp
        for i in range(3):
            rp, rq = rot[i, p], rot[i, q]
            rot[i, p] = cos * rp - sin * rq
            rot[i, q] = cos * rq + sin * rp
        step -= 1
    return np.diag(m).copy(), rot


def _link_inertial(link: ET.Element, where: str) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, CoM, 3×3 inertia about the CoM) of a URDF link in its own frame, as PyBullet holds it."""
    inertial = link.find("inertial")
    if inertial is None:
        # PyBullet gives a link without <inertial> mass 1 and unit inertia (with a warning): so does the model.
        return 1.0, np.zeros(3), np.eye(3)
    origin = inertial.find("origin")
    xyz = parse_floats(None if origin is None else origin.get("xyz"), (0, 0, 0), f"{where}: inertial origin xyz")
    rpy = parse_floats(None if origin is None else origin.get("rpy"), (0, 0, 0), f"{where}: inertial origin rpy")
    mass_el = inertial.find("mass")
    tensor_el = inertial.find("inertia")
    try:
        mass = float(mass_el.get("value"))
        i = {k: float(tensor_el.get(k, "0")) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
    except (AttributeError, TypeError, ValueError):
        raise ValueError(f"{where}: inertial needs <mass value=...> and <inertia ixx=... .../> numbers") from None
    tensor = np.array([[i["ixx"], i["ixy"], i["ixz"]], [i["ixy"], i["iyy"], i["iyz"]], [i["ixz"], i["iyz"], i["izz"]]])
    moments, axes = _bullet_principal_axes(tensor)
    x, y, z = moments
    if x < 0 or x > y + z or y < 0 or y > x + z or z < 0 or z > x + y:
        # PyBullet zeroes a tensor that is no rigid body's (urdf/README: gazebo_reference links 3 and 5).
        moments, axes = np.zeros(3), np.eye(3)
    frame = rpy_matrix(rpy) @ axes
    return mass, xyz, frame @ np.diag(moments) @ frame.T


def link_inertial(link: ET.Element, where: str) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, CoM, 3×3 inertia about the CoM) of a URDF link in its own frame, as PyBullet holds it (the
    model's bodies; the MuJoCo plant is given the same, so both engines simulate the same rigid bodies)."""
    return _link_inertial(link, where)


def _axis_frame(axis: np.ndarray) -> np.ndarray:
    """A rotation whose z column is the unit ``axis`` (identity for +z): the joint turns about its z."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(axis @ z)
    if c > 1.0 - 1e-15:
        return np.eye(3)
    if c < -1.0 + 1e-15:
        return np.diag([1.0, -1.0, -1.0])
    k = np.cross(z, axis)
    s = np.linalg.norm(k)
    k = k / s
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def rigid_body_model(root: ET.Element, losses: np.ndarray, source: str = "URDF",
                     gravity: float = GRAVITY) -> np.ndarray:
    """The (MODEL_ROWS, 7) model array of a Panda URDF root (see the layout above) with ``losses``
    (:func:`loss_terms`) and gravity along −z.

    Bodies are the child links of ``panda_joint1..7`` with every link below them through fixed joints
    merged in (mass, CoM, full inertia tensor); links fixed to the base carry no load. A revolute
    joint's axis may be any direction (its body frame is turned so it becomes z). Raises ValueError
    naming ``source`` and the joint or link for another movable joint, a joint outside the tree or
    malformed numbers.
    """
    links = {el.get("name"): el for el in root.iter("link")}
    children: dict[str, list[ET.Element]] = {}
    child_links = set()
    for el in root.iter("joint"):
        name = el.get("name", "")
        parent, child = el.find("parent"), el.find("child")
        if parent is None or child is None:
            raise ValueError(f"{source}: joint {name}: parent or child missing")
        if el.get("type") not in ("fixed", "revolute", "continuous"):
            raise ValueError(f"{source}: joint {name}: type {el.get('type')!r} is not modelled "
                             "(the Panda has 7 revolute joints and fixed ones)")
        if el.get("type") != "fixed" and name not in JOINT_NAMES:
            raise ValueError(f"{source}: joint {name}: a movable joint that is not one of {list(JOINT_NAMES)}")
        children.setdefault(parent.get("link"), []).append(el)
        child_links.add(child.get("link"))
    roots = [name for name in links if name not in child_links]
    if len(roots) != 1:
        raise ValueError(f"{source}: expected one root link, found {sorted(roots)}")
    # Walk the tree, parents first; each link gets (body, rotation, origin) = its frame in its body's frame.
    body_of: dict[str, tuple[int, np.ndarray, np.ndarray]] = {roots[0]: (-1, np.eye(3), np.zeros(3))}
    joint_body = {}  # joint index -> (parent body, E, r)
    order: list[str] = []  # body index -> its link
    stack = [roots[0]]
    while stack:
        link = stack.pop()
        b, R, p = body_of[link]
        for el in reversed(children.get(link, [])):
            name = el.get("name", "")
            child = el.find("child").get("link")
            if child not in links:
                raise ValueError(f"{source}: joint {name}: child link {child!r} is not defined")
            origin = el.find("origin")
            where = f"{source}: joint {name}: origin"
            xyz = parse_floats(None if origin is None else origin.get("xyz"), (0, 0, 0), where + " xyz")
            rpy = parse_floats(None if origin is None else origin.get("rpy"), (0, 0, 0), where + " rpy")
            R_joint, p_joint = R @ rpy_matrix(rpy), p + R @ xyz
            if el.get("type") == "fixed":
                body_of[child] = (b, R_joint, p_joint)
            else:
                ax = el.find("axis")
                axis = parse_floats(None if ax is None else ax.get("xyz"), (1, 0, 0), f"{source}: joint {name}: axis")
                if not np.linalg.norm(axis) > 0:
                    raise ValueError(f"{source}: joint {name}: axis is zero")
                A = _axis_frame(axis / np.linalg.norm(axis))
                joint_body[JOINT_NAMES.index(name)] = (b, R_joint @ A, p_joint, len(order))
                order.append(child)
                body_of[child] = (len(order) - 1, A.T, np.zeros(3))
            stack.append(child)
    missing = [JOINT_NAMES[j] for j in range(N_JOINTS) if j not in joint_body]
    if missing:
        raise ValueError(f"{source}: not a Panda URDF: revolute joints {missing} missing")
    # Body k in the walk order is joint column j: reorder so column j is panda_joint{j+1}'s body and
    # check that parents come first (a serial arm's joints are ordered by its chain).
    column_of_body = {walk: j for j, (_, _, _, walk) in joint_body.items()}
    out = np.zeros((MODEL_ROWS, N_JOINTS))
    for j in range(N_JOINTS):
        parent, E, r, _ = joint_body[j]
        parent_column = -1 if parent < 0 else column_of_body[parent]
        if parent_column >= j:
            raise ValueError(f"{source}: joint {JOINT_NAMES[j]} comes before its parent {JOINT_NAMES[parent_column]}")
        out[ROW_E:ROW_E + 9, j] = E.reshape(-1)
        out[ROW_R:ROW_R + 3, j] = r
        out[ROW_PARENT, j] = parent_column
    # Every link's inertial, merged into its body about the body's origin.
    for name, (b, R, p) in body_of.items():
        if b < 0:
            continue  # on the fixed base: carries no joint's load
        mass, com, inertia = _link_inertial(links[name], f"{source}: link {name}")
        j = column_of_body[b]
        c = p + R @ com
        I_o = R @ inertia @ R.T + mass * (float(c @ c) * np.eye(3) - np.outer(c, c))
        out[ROW_MASS, j] += mass
        out[ROW_H:ROW_H + 3, j] += mass * c
        out[ROW_I:ROW_I + 6, j] += [I_o[0, 0], I_o[1, 1], I_o[2, 2], I_o[0, 1], I_o[0, 2], I_o[1, 2]]
    out[ROW_LOSSES:ROW_LOSSES + 5] = losses
    out[ROW_GRAVITY, :3] = (0.0, 0.0, gravity)
    return out
