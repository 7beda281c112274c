# The Panda's limits a run is checked against (panda_bench_analysis.admissibility), every number with its source.
# Datasheet: Franka Control Interface documentation, robot and interface specifications (docs/reference.md,
# Panda data). libfranka: include/franka/rate_limiting.h (values before its kLimitEps margin).
# in_torque_control: whether the robot acts on the limit when it is commanded torques (FCI torque control,
# the benchmark's case): joint position and velocity, the Cartesian velocity, the torque range and its rate,
# and the 1 ms slot are; the acceleration and jerk limits bind libfranka's motion generators (position and
# velocity interfaces), so here they are reported, not counted against admissibility.
joint_position:                 # rad, datasheet
  min: [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
  max: [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
  in_torque_control: true
joint_velocity:                 # rad/s, datasheet (libfranka kMaxJointVelocity)
  max: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]
  in_torque_control: true
joint_acceleration:             # rad/s², libfranka kMaxJointAcceleration
  max: [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
  in_torque_control: false
joint_jerk:                     # rad/s³, libfranka kMaxJointJerk
  max: [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0]
  in_torque_control: false
torque:                         # N·m, datasheet
  max: [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]
  in_torque_control: true
torque_rate:                    # N·m/s, libfranka kMaxTorqueRate
  max: [1000.0, 1000.0, 1000.0, 1000.0, 1000.0, 1000.0, 1000.0]
  in_torque_control: true
ee_translation_velocity:        # m/s, libfranka kMaxTranslationalVelocity (flange)
  max: 1.7
  in_torque_control: true
ee_rotation_velocity:           # rad/s, libfranka kMaxRotationalVelocity (flange)
  max: 2.5
  in_torque_control: true
