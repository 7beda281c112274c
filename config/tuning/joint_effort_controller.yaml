# Search space of joint_effort_controller (format: config/tuning/joint_position_controller.yaml).
# The PD on the trajectory error around the inverse-dynamics feedforward, as factors on the shipped
# (Franka's) gains per arm/wrist group, and how the reference is differentiated. The open-loop variant
# (joint_effort_controller.open_loop) is the negative control and is not tuned.
controller: joint_effort_controller
parameters:
  p: {low: 0.1, high: 10.0, log: true, scale: true, joints: [[1, 2, 3, 4], [5, 6, 7]]}
  d: {low: 0.1, high: 10.0, log: true, scale: true, joints: [[1, 2, 3, 4], [5, 6, 7]]}
  feedforward: {choices: [discrete, continuous]}
