# Reproduction only: the original Gazebo Panda the AIC/MRAC reference code was tuned on
# (REFERENCE.md §4). Links 3 and 5 have inertia tensors that are not positive definite and the
# wrist inertia (0.3 kg·m² on links 7 and 8) is unrealistically large; do not use this preset to
# judge controllers on a realistic arm.
description: original Gazebo Panda inertials (reproduction only; non-physical inertia on links 3, 5, 7, 8)
urdf: panda_gazebo_reference.urdf
joint_damping: 1.0
friction: null
effort_limit: gazebo_soft
soft_limits:
  k_position: 100.0
  k_velocity: 40.0
payload:
  mass: 0.0
  com: [0.0, 0.0, 0.0]
