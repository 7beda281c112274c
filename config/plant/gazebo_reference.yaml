# Reproduction only: the original Gazebo Panda the AIC/MRAC reference code was tuned on
# (docs/reference.md, Gazebo reference model). The wrist inertia (0.3 kg·m² on links 7 and 8) is unrealistically large; do not
# use this preset to judge controllers on a realistic arm.
#
# Links 3 and 5: the published tensors are not positive definite (principal moments
# −0.01333, 0.00929, 0.02756 and −0.04417, 0.0307, 0.07996 kg·m²); PyBullet zeroed them at load,
# so those links had no rotational inertia at all. urdf/make_urdf.py writes instead the nearest
# physically valid tensor in the Frobenius norm (same principal axes, smallest principal moment
# 1e-4 kg·m², the largest at most the sum of the other two):
#   link 3: ixx 0.0093252, iyy 0.0183018, izz 0.0093248, ixy −0.0008239, ixz −0.0091504, iyz −0.0008240
#           (published 0.00716, 0.0092, 0.007159, −0.00102, −0.0204, −0.00102)
#   link 5: ixx 0.0552805, iyy 0.0320662, izz 0.0234133, ixy 0, ixz 0, iyz −0.0272991
#           (published 0.0307, 0.02761, 0.00818, 0, 0, −0.0613)
# How close: the difference is 58 % (link 3) and 58 % (link 5) of the published tensor's Frobenius
# norm. No physically valid tensor is closer: the published ones are far from any rigid body, so
# treat these two links' rotational inertia as unknown. test_scenario checks PyBullet keeps them.
description: original Gazebo Panda inertials (reproduction only; wrist inertia non-physical, links 3 and 5 repaired)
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
