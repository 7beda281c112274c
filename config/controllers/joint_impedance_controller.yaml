# joint_impedance_controller on the default gaz2019 plant (franka_example_controllers' joint impedance):
# tau = K (q_d - q) + D (qd_d - qd) + c(q, qd) + g(q), Coriolis and gravity from the nominal model.
# stiffness, damping: Franka's published values (docs/reference.md, Published gains) — reference values, not tuned;
# `python tools/tune_check.py --controller joint_impedance_controller` reaches 0.01 rad on every pose
# pair: quintic at the move end, steps 0.74-1.43 s after the goal switch.
controller_node:
  ros__parameters:
    controller: joint_impedance_controller
    stiffness: [600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0]
    damping: [30.0, 30.0, 30.0, 30.0, 10.0, 10.0, 5.0]
