# computed_torque_controller on the default gaz2019 plant:
# tau = M(q) (qdd_d + kd (qd_d - qd) + kp (q_d - q)) + c(q, qd) + g(q)  on the nominal model.
# kp = omega^2, kd = 2 zeta omega with omega = 10 rad/s, zeta = 1 (critically damped error dynamics,
# 0.1 s time constant, the same on every joint). Tuned here with
# `python tools/tune_check.py --controller computed_torque_controller`: omega = 20 rad/s (kp 400, kd 40)
# diverges on the P1-P2, P1-P3 and P3-P2 steps (the clamped torques no longer decouple the joints and
# joint 3 runs away); omega = 8 leaves joint limits on P3-P1. omega = 10 reaches 0.01 rad on every pose
# pair: quintic at the move end, steps 0.73-0.92 s after the goal switch.
controller_node:
  ros__parameters:
    controller: computed_torque_controller
    kp: 100.0
    kd: 20.0
