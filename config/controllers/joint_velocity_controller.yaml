# joint_velocity_controller on the default gaz2019 plant: v_cmd = qd_d + k_pos (q_d - q), then
# effort = PID(v_cmd - qd) (ROS 1 effort_controllers/JointVelocityController semantics for the PID).
# p: Franka's Gazebo velocity PID gains (docs/reference.md, Published gains) — reference values.
# k_pos, i, i_clamp_*, antiwindup, u_clamp_*: tuned here. A proportional-only velocity loop leaves
# ~0.1 rad of gravity sag; the velocity integral (which integrates position error through k_pos)
# removes it, clamped to the largest gravity torque, with conditional integration against wind-up
# on steps. Tuned by hand with `python tools/tune_check.py --controller joint_velocity_controller`.
controller_node:
  ros__parameters:
    controller: joint_velocity_controller
    p: [30.0, 30.0, 30.0, 30.0, 10.0, 10.0, 5.0]
    d: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    k_pos: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
    i: [300.0, 300.0, 300.0, 300.0, 100.0, 100.0, 50.0]
    i_clamp_min: [-60.0, -60.0, -60.0, -60.0, -10.0, -10.0, -10.0]
    i_clamp_max: [60.0, 60.0, 60.0, 60.0, 10.0, 10.0, 10.0]
    antiwindup: conditional_integration
    u_clamp_min: [-87.0, -87.0, -87.0, -87.0, -12.0, -12.0, -12.0]
    u_clamp_max: [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]
