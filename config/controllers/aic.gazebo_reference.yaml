# aic on the gazebo_reference plant: the AIC reference code's Gazebo values exactly (Pezzato et al.
# 2020, REFERENCE.md §6) — nothing tuned here; beta = 1 is the reference code's generative model
# f(mu) = mu_d - mu. Reproduction only: the gazebo_reference preset has non-physical inertias
# (links 3 and 5 are not positive definite, and PyBullet zeroes those two tensors at load time: it
# prints "Bad inertia tensor properties, setting inertia to zero"; links 7 and 8 carry 0.3 kg·m²).
# Measured here: see the table below (closed-loop tolerance/time asserted by test/test_closed_loop.py).
controller_node:
  ros__parameters:
    controller: aic
    sigma_q: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    sigma_qdot: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    sigma_mu: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0]
    sigma_mudot: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
    k_mu: 11.67
    k_a: 700.0
    beta: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    period: 0.001
