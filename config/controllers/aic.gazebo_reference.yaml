# aic on the gazebo_reference plant: the AIC reference code's Gazebo values exactly (Pezzato et al.
# 2020, docs/reference.md, AIC), nothing tuned; beta 1 is the reference code's generative model
# f(mu) = mu_d - mu. Reproduction only: the gazebo_reference preset has non-physical inertias
# (links 3 and 5 are not positive definite; PyBullet zeroes those two tensors at load time and
# prints "Bad inertia tensor properties, setting inertia to zero"; links 7 and 8 carry 0.3 kg·m²).
# What these values achieve here, `.venv/bin/python tools/tune_check.py --controller aic --plant
# gazebo_reference` (within 0.01 rad no later than 4 s after the move ends?):
#   controller   pair   profile   reach after move end (s)  final err (rad) limits
#   aic          P1-P2  quintic                      3.934          0.00927 ok
#   aic          P1-P2  step                           nan          0.02642 ok  FAIL
#   aic          P1-P3  quintic                        nan          0.01504 ok  FAIL
#   aic          P1-P3  step                           nan          0.04197 ok  FAIL
#   aic          P2-P1  quintic                      3.938          0.00931 ok
#   aic          P2-P1  step                           nan          0.02662 ok  FAIL
#   aic          P2-P3  quintic                      3.743          0.00749 ok
#   aic          P2-P3  step                           nan          0.02093 ok  FAIL
#   aic          P3-P1  quintic                        nan          0.01501 ok  FAIL
#   aic          P3-P1  step                           nan          0.04200 ok  FAIL
#   aic          P3-P2  quintic                      3.739          0.00744 ok
#   aic          P3-P2  step                           nan          0.02094 ok  FAIL
# Smooth, no chatter; slow for the same reason as on gaz2019 (the unit attractor rate, see aic.yaml).
# P1-P2 after the move end: quintic 0.02 rad at 3.33 s, 0.01 rad at 3.93 s; step 0.05 rad at
# 3.42 s. test/test_closed_loop.py asserts quintic within 0.02 rad <= 3.5 s, step within
# 0.05 rad <= 4 s.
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
