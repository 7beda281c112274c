# joint_effort_controller on the default gaz2019 plant: the effort command is inverse-dynamics
# feedforward of the reference from the nominal model plus a joint PD on the trajectory error,
# tau = ID(q_d, qd_d, qdd_d) + p (q_d - q) + d (qd_d - qd)  (the paper's JointEffortController was fed by
# a trajectory controller with PID gains; issue 11).
# p, d: Franka's published effort PD gains (move_to_start), docs/reference.md, Published gains — reference values, kept:
# `python tools/tune_check.py --controller joint_effort_controller` reaches 0.01 rad on every pose pair,
# quintic at the move end, steps 0.76-1.46 s after the goal switch, so nothing needed tuning.
# feedforward: discrete (finite differences at the control period, exact for the 1 kHz ZOH plant).
# The open-loop feedforward alone is joint_effort_controller.open_loop.yaml (negative control).
controller_node:
  ros__parameters:
    controller: joint_effort_controller
    feedforward: discrete
    p: [600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0]
    d: [30.0, 30.0, 30.0, 30.0, 10.0, 10.0, 5.0]
