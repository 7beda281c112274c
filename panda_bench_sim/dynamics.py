"""Compiled joint-space arithmetic of the Panda shared by the plant and the model (numba, no ROS).

Joint losses: the Gaz et al. 2019 sigmoid friction and viscous damping, folded into one
``(5, n)`` array per plant or model (:func:`loss_terms`). The plant subtracts them on every physics
step and the nominal model adds them in its inverse dynamics, both through :func:`friction_at`, so a
feedforward from the model cancels the plant's friction with the same arithmetic.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["loss_terms", "friction_at", "joint_losses_into"]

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
