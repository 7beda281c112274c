# Search space of mrac (format: config/tuning/joint_position_controller.yaml).
controller: mrac
parameters:
  alpha1: {low: 0.1, high: 10.0, log: true, scale: true, joints: [[1, 2, 3, 4], [5, 6, 7]]}
  e01: {low: 0.1, high: 10.0, log: true, scale: true, joints: all}
  e11: {low: 0.1, high: 10.0, log: true, scale: true, joints: all}
  f01: {low: 0.1, high: 10.0, log: true, scale: true, joints: all}
  zeta: {low: 0.5, high: 5.0, log: true}
