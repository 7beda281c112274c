# Default plant: Gaz et al. 2019 identified inertials (urdf/panda.urdf) plus their sigmoid joint
# friction, hard effort clamp at the Panda's torque limits. docs/reference.md, Gaz 2019 dynamics.
description: Panda with Gaz et al. 2019 identified dynamics and friction
urdf: panda.urdf              # relative to urdf/, or an absolute path
joint_damping: 0.0            # viscous, N·m·s/rad (scalar or 7 values)
friction:                     # tau_f(qd) = phi1/(1+exp(-phi2 (qd+phi3))) - phi1/(1+exp(-phi2 phi3))
  phi1: [0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489]
  phi2: [5.1181, 9.0657, 10.136, 5.5903, 8.3469, 17.133, 10.336]
  phi3: [0.039533, 0.025882, -0.04607, 0.036194, 0.026226, -0.021047, 0.0035526]
effort_limit: hard            # hard: clip to the URDF effort limits; gazebo_soft: Gazebo's soft clamp
payload:                      # extra point-ish mass fixed to the flange (panda_link8)
  mass: 0.0                   # kg
  com: [0.0, 0.0, 0.0]        # m, in the flange frame
