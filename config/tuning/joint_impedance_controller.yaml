# Search space of joint_impedance_controller (format: config/tuning/joint_position_controller.yaml).
# Factors on Franka's published stiffness and damping, per arm/wrist group.
controller: joint_impedance_controller
parameters:
  stiffness: {low: 0.1, high: 10.0, log: true, scale: true, joints: [[1, 2, 3, 4], [5, 6, 7]]}
  damping: {low: 0.1, high: 10.0, log: true, scale: true, joints: [[1, 2, 3, 4], [5, 6, 7]]}
