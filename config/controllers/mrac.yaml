# mrac on the default gaz2019 plant (decentralised MRAC of the AIC paper's reference code, docs/reference.md, MRAC).
# Reference code's values: omega, alpha2, k1_sum (the position-sum quirk), period, and every gain of
# joints 1-4 (alpha1, e01, e02, e11, e12, f01, f02).
# Tuned here: zeta 1.0 -> 2.5, and the joint 5-7 gains alpha1, e01, e02, e11, e12, f01, f02 scaled
# by 0.05 (alpha2 kept). How:
# * Speed. The law drives q_e = p2 (q_r - q) - p3 qdot to zero, which leaves the error decaying at
#   p2/p3 = 2 zeta omega / (omega^2 + 1): 0.8 /s with the reference model (a 2 rad step is still
#   0.08 rad off 4 s later). A faster omega makes this SLOWER (omega 4: 0.30 rad left; it peaks at
#   zeta for omega = 1, where p3 grows and the arm chatters), so zeta is the knob: zeta 2.5 gives
#   2.0 /s with p2 = 0.125 unchanged and p3 0.156 -> 0.0625 (less velocity gain). zeta 2.0 just
#   makes it (3.32 s on P1-P3 step), 3.0 adds effort variation for 0.2 s.
# * Jitter. The effective velocity gain on q_e grows with e01 |q|^2 + f01 |q_r|^2; with the reference
#   values the wrist (gaz2019 joint 5-7 inertia 0.005-0.03 kg·m², against ~0.6 in the Gazebo
#   model the gains were written for) is far beyond the 1 kHz stability limit and chatters
#   bang-bang at +-12 N·m (effort total variation ~76000 N·m/s on a P1-P3 step). Scaling those
#   joints' gains by about the inertia ratio removes it (0.2 still chatters at P1, 0.1 does not, so
#   0.05 keeps a 4x margin); scaling joints 1-4 down instead slows their adaptation into
#   oscillation (x0.5: P1-P3 step fails).
# Evidence, `.venv/bin/python tools/tune_check.py --controller mrac` (step = the reference code's goal
# switch; criterion: within 0.01 rad no later than 4 s after the move ends, no limit violation):
#   controller   pair   profile   reach after move end (s)  final err (rad) limits
#   mrac         P1-P2  quintic                      1.511          0.00007 ok
#   mrac         P1-P2  step                         2.620          0.00044 ok
#   mrac         P1-P3  quintic                      1.800          0.00013 ok
#   mrac         P1-P3  step                         2.638          0.00079 ok
#   mrac         P2-P1  quintic                      1.554          0.00007 ok
#   mrac         P2-P1  step                         2.419          0.00040 ok
#   mrac         P2-P3  quintic                      1.447          0.00006 ok
#   mrac         P2-P3  step                         2.264          0.00020 ok
#   mrac         P3-P1  quintic                      1.794          0.00012 ok
#   mrac         P3-P1  step                         2.653          0.00068 ok
#   mrac         P3-P2  quintic                      1.455          0.00007 ok
#   mrac         P3-P2  step                         2.633          0.00050 ok
# Also checked: stays inside 0.01 rad for another 4 s; the reference schedule (steps every 3 s,
# P1 P2 P3 P2 twice from the ready pose) ends every segment within 0.0051 rad.
# With the reference values the table fails 12 of 12 (0.019-0.082 rad).
# test/test_closed_loop.py asserts P1-P2 within 0.01 rad <= 3.5 s after the move end.
controller_node:
  ros__parameters:
    controller: mrac
    omega: 2.0
    zeta: 2.5
    alpha1: [40.0, 200.0, 40.0, 200.0, 10.0, 10.0, 2.0]
    alpha2: [4.0, 4.0, 4.0, 4.0, 4.0, 4.0, 4.0]
    e01: [20.0, 40.0, 20.0, 40.0, 1.0, 2.0, 1.0]
    e02: [2.0, 4.0, 2.0, 4.0, 0.1, 0.2, 0.1]
    e11: [10.0, 20.0, 10.0, 20.0, 0.5, 1.0, 0.5]
    e12: [1.0, 2.0, 1.0, 2.0, 0.05, 0.1, 0.05]
    f01: [10.0, 10.0, 10.0, 10.0, 2.5, 2.5, 2.5]
    f02: [1.0, 1.0, 1.0, 1.0, 0.05, 0.05, 0.05]
    k1_sum: position_quirk
    period: 0.001
