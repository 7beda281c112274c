# Search space of joint_velocity_controller (format: config/tuning/joint_position_controller.yaml).
controller: joint_velocity_controller
parameters:
  p: {low: 0.1, high: 10.0, log: true, scale: true, joints: [[1, 2, 3, 4], [5, 6, 7]]}
  i: {low: 0.01, high: 10.0, log: true, scale: true, joints: all}
  k_pos: {low: 0.5, high: 50.0, log: true, joints: all}
