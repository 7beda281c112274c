# mrac on the gazebo_reference plant: the Gazebo values of the AIC paper's reference MRAC exactly
# (REFERENCE.md §7) — nothing tuned here, including the reference code's K1 sum quirk.
# Reproduction only: the gazebo_reference preset has non-physical inertias (links 3 and 5 are not
# positive definite, and PyBullet zeroes those two tensors at load time: it prints "Bad inertia
# tensor properties, setting inertia to zero"; links 7 and 8 carry 0.3 kg·m²).
controller_node:
  ros__parameters:
    controller: mrac
    omega: 2.0
    zeta: 1.0
    alpha1: [40.0, 200.0, 40.0, 200.0, 200.0, 200.0, 40.0]
    alpha2: [4.0, 4.0, 4.0, 4.0, 4.0, 4.0, 4.0]
    e01: [20.0, 40.0, 20.0, 40.0, 20.0, 40.0, 20.0]
    e02: [2.0, 4.0, 2.0, 4.0, 2.0, 4.0, 2.0]
    e11: [10.0, 20.0, 10.0, 20.0, 10.0, 20.0, 10.0]
    e12: [1.0, 2.0, 1.0, 2.0, 1.0, 2.0, 1.0]
    f01: [10.0, 10.0, 10.0, 10.0, 50.0, 50.0, 50.0]
    f02: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    k1_sum: position_quirk
    period: 0.001
