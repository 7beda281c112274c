# realistic (realistic.yaml: Franka's torque interface, its sensors and mismatch) with libfranka's own default
# command path: franka::Robot::control's cutoff_frequency = kDefaultCutoffFrequency (100 Hz) low-pass on the
# command before the rate limit, as a plain libfranka program or franka_ros 1 (franka_control's
# cutoff_frequency: 100) runs it. franka_ros2, the ROS 2 path and realistic's, turns the filter off.
# A finding: behind this filter the AIC diverges on the light wrist joint 7 (k_a 300 within 0.6 s, 150
# within 5 s; `python tools/fci_start.py --controllers aic`), every other built-in runs.
# - command filter 100 Hz: franka::lowpassFilter on the command, before the rate limit, against the last
#   command the robot took.
# Every other item and its source: realistic.yaml.
description: realistic with libfranka's default 100 Hz command filter (before the 1000 N·m/s rate limit)
interface: fci
sensors:
  position_noise_std: 2.0e-5        # rad
  position_resolution: 1.1984224905356572e-05   # rad = 2π / 2^19
  velocity_estimate:
    cutoff_hz: 200.0                # first-order low-pass of the finite difference
actuation:
  command_filter_hz: 100.0          # libfranka's low-pass of the command
  torque_rate_limit: 1000.0         # N·m/s, on the command (fci: without gravity)
mismatch:
  mass_range: 0.05
  com_range: 0.05
  inertia_range: 0.10
  friction_scale: 1.2
