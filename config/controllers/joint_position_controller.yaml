# joint_position_controller on the default gaz2019 plant (ROS 1 effort_controllers/JointPositionController
# semantics: effort = PID(q_d - q), no gravity compensation).
# p, d: Franka's published effort PD gains (move_to_start), docs/reference.md, Published gains — reference values.
# i, i_clamp_*, antiwindup, u_clamp_*: tuned here. Without an integral the PD leaves ~0.05 rad of
# gravity sag on joint 2 (ROS 1's default i_clamp of 0 silently disables the integral), so the
# integral is enabled with a clamp that covers the largest gravity torque, and conditional
# integration stops wind-up while a step saturates the motors. Tuned by hand with
# `python tools/tune_check.py --controller joint_position_controller` (every pose pair, quintic and step).
controller_node:
  ros__parameters:
    controller: joint_position_controller
    p: [600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0]
    d: [30.0, 30.0, 30.0, 30.0, 10.0, 10.0, 5.0]
    i: [1500.0, 1500.0, 1500.0, 1500.0, 600.0, 400.0, 100.0]
    i_clamp_min: [-60.0, -60.0, -60.0, -60.0, -10.0, -10.0, -10.0]
    i_clamp_max: [60.0, 60.0, 60.0, 60.0, 10.0, 10.0, 10.0]
    antiwindup: conditional_integration
    u_clamp_min: [-87.0, -87.0, -87.0, -87.0, -12.0, -12.0, -12.0]
    u_clamp_max: [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]
