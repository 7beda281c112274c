# mrac on the gazebo_reference plant: the Gazebo values of the AIC paper's reference MRAC exactly
# (docs/reference.md, MRAC), nothing tuned, including the reference code's K1 position-sum quirk.
# Reproduction only: the gazebo_reference preset has non-physical inertias (links 3 and 5 are not
# positive definite; PyBullet zeroes those two tensors at load time and prints "Bad inertia tensor
# properties, setting inertia to zero"; links 7 and 8 carry 0.3 kg·m²).
# What these values achieve here, `.venv/bin/python tools/tune_check.py --controller mrac --plant
# gazebo_reference` (within 0.01 rad no later than 4 s after the move ends?):
#   controller   pair   profile   reach after move end (s)  final err (rad) limits
#   mrac         P1-P2  quintic                        nan          0.06420 ok  FAIL
#   mrac         P1-P2  step                           nan          0.06862 ok  FAIL
#   mrac         P1-P3  quintic                        nan          0.03840 ok  FAIL
#   mrac         P1-P3  step                           nan          0.08153 ok  FAIL
#   mrac         P2-P1  quintic                        nan          0.02473 ok  FAIL
#   mrac         P2-P1  step                           nan          0.05281 ok  FAIL
#   mrac         P2-P3  quintic                        nan          0.01934 ok  FAIL
#   mrac         P2-P3  step                           nan          0.03780 ok  FAIL
#   mrac         P3-P1  quintic                        nan          0.03785 ok  FAIL
#   mrac         P3-P1  step                           nan          0.08150 ok  FAIL
#   mrac         P3-P2  quintic                        nan          0.05516 ok  FAIL
#   mrac         P3-P2  step                           nan          0.06009 ok  FAIL
# Slow (error decays at p2/p3 = 0.8 /s, see mrac.yaml) and chattering: joints 5 and 7 sit
# bang-bang at +-12 N·m from the start, and after ~3.5 s of a move joints 1 and 3 break into
# +-87 N·m chatter: near P2 the antiphase joint-1/joint-3 mode is very light on this preset (link 3's
# tensor zeroed), and the growing adaptive sums push its velocity gain past the 1 kHz stability
# limit (for comparison the PID's D = 30 already gives max eig(h M^-1 D) = 3.2 > 2 at P2 here,
# 1.7 on gaz2019).
# P1-P2 after the move end: quintic 0.1 rad at 2.63 s (0.064 rad at 4 s); step 0.1 rad at 3.58 s
# (0.069 rad at 4 s). test/test_closed_loop.py asserts quintic within 0.1 rad <= 3 s, step within
# 0.1 rad <= 4 s.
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
