# realistic (Franka's torque interface as franka_ros2 commands it, rate limit on the command, realistic's
# sensors and mismatch; sources there) with the robot's reflexes on: the run ends at the first violation of a limit
# the robot enforces under torque control (config/robot/panda_limits.yaml: joint position and velocity, joint
# torque range, the rate of the command it receives, the flange's speeds), as a real Panda stops with a
# reflex error. The reason goes into the bag (run_finished, status failed). Acceleration and jerk limits bind
# motion generators only and are not checked here.
description: realistic with the robot's reflexes (the run stops at the first limit a real Panda enforces)
interface: fci
reflexes: stop
sensors:
  position_noise_std: 2.0e-5        # rad
  position_resolution: 1.1984224905356572e-05   # rad = 2π / 2^19
  velocity_estimate:
    cutoff_hz: 200.0                # first-order low-pass of the finite difference
actuation:
  torque_rate_limit: 1000.0         # N·m/s, on the command (fci: without gravity)
mismatch:
  mass_range: 0.05
  com_range: 0.05
  inertia_range: 0.10
  friction_scale: 1.2
