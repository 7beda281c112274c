# joint_effort_controller on the gazebo_reference plant (for reproduction only): inverse-dynamics
# feedforward of the reference from that preset's model plus a joint PD. Franka's D = 30 is beyond the
# 1 kHz limit of this preset's antiphase joint-1/joint-3 mode (link 3's tensor zeroed by PyBullet,
# max eig h M^-1 D = 3.2 > 2) and chatters, so d is lowered here (tuned, P1-P2 with
# `python tools/tune_check.py --plant gazebo_reference --controller joint_effort_controller`):
# quintic within 0.01 rad at the move end, step 2.35 s after the goal switch. p: Franka's K (reference).
controller_node:
  ros__parameters:
    controller: joint_effort_controller
    feedforward: discrete
    p: [600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0]
    d: [12.0, 12.0, 12.0, 12.0, 5.0, 5.0, 2.0]
