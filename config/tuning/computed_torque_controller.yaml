# Search space of computed_torque_controller (format: config/tuning/joint_position_controller.yaml).
# kp = omega^2 and kd = 2 zeta omega of the linearised error dynamics, one value for all joints; omega above
# about 12 rad/s diverges on the step schedule (the clamped torques no longer decouple the joints).
controller: computed_torque_controller
parameters:
  kp: {low: 25.0, high: 400.0, log: true, joints: all}
  kd: {low: 5.0, high: 60.0, log: true, joints: all}
