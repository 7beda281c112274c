# The plant a user should benchmark on: a real Panda as a ROS 2 controller commands it, through
# franka_ros2's hardware interface (franka_hardware) and libfranka.
# Sources and assumptions, item by item:
# - interface fci: Franka's torque interface (FCI). The controller commands the torque WITHOUT gravity and
#   friction ("desired joint-level torques without gravity and friction", libfranka's Torques); the plant adds
#   its internal model's gravity and friction, as the robot does. That internal model is the nominal one (the
#   preset's published parameters): this scenario's mismatch below then shows as a compensation error the
#   controller must reject, as on the robot. The arm starts held (gravity compensated, at rest), so no
#   model-based law sags at the start as on the raw interface (realistic_raw.yaml, this file before).
# - torque-rate limit 1000 N·m/s on every joint, on the command without gravity: libfranka's limitRate with
#   kMaxTorqueRate (docs/reference.md, Panda data).
# - no command filter: franka_ros2 starts torque control as robot_->control(callback, true,
#   franka::kMaxCutoffFrequency) (franka_hardware/src/robot.cpp, Robot::initializeTorqueControl): rate
#   limit on, libfranka's low-pass off. libfranka's own default (100 Hz, kDefaultCutoffFrequency, also
#   franka_ros 1's franka_control) is realistic_libfranka.yaml; the AIC diverges behind it.
# - position noise σ 2e-5 rad: ASSUMPTION, a few LSB of a high-resolution link-side encoder
#   (Franka publishes no noise figure).
# - position quantization 2π / 2^19 ≈ 1.2e-5 rad: ASSUMPTION, a 19-bit absolute encoder per turn.
# - velocity estimated from the measured positions (finite difference, first-order low-pass at
#   200 Hz), as a robot driver does. Cut-off: ASSUMPTION. With 50 Hz (more filtering, more lag)
#   the AIC's reference gains (k_a = 700) went unstable on the light wrist joint 7 on the raw interface:
#   a finding in itself, but not the plant to compare on.
# - small model mismatch: link masses ±5 %, CoM ±5 %, inertias ±10 % drawn from the seed;
#   friction +20 %. ASSUMPTION, sized on Gaz et al. 2019's reported torque-prediction error
#   (MSE 0.03–1.0 (N·m)² per joint, i.e. a few per cent of the gravity torques).
# - no command delay and no payload here (see delay.yaml and payload.yaml).
description: the plant to benchmark on, a Panda as franka_ros2 commands it (torque interface with the robot's
  gravity and friction, 1000 N·m/s rate limit on the command, no filter), sensor noise, quantization, estimated
  velocity, small model mismatch
interface: fci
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
