# joint_impedance_controller on the gazebo_reference plant (for reproduction only). Franka's damping
# D = 30 chatters on this preset's joint-1/joint-3 mode (see joint_effort_controller.gazebo_reference.yaml),
# so it is lowered here (tuned on P1-P2 with tools/tune_check.py --plant gazebo_reference): quintic
# within 0.01 rad at the move end; a step still leaves 0.047 rad after 4 s (the preset's 1.0 N·m·s/rad
# joint damping and oversized wrist inertia are not in c + g). stiffness: Franka's K (reference).
controller_node:
  ros__parameters:
    controller: joint_impedance_controller
    stiffness: [600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0]
    damping: [12.0, 12.0, 12.0, 12.0, 5.0, 5.0, 2.0]
