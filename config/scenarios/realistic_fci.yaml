# The realistic plant (realistic.yaml) on Franka's torque interface, as a controller of a real Panda commands
# it through libfranka. To become `realistic` itself (the open real-robot issue); until then a scenario of its
# own, because the shipped gains were tuned on the raw interface and one of them does not survive the filter:
# the AIC (k_a 700) diverges on the light wrist joint 7 within 0.3 s behind the 100 Hz filter (without the
# filter it holds P1 within 1e-3 rad), a finding in itself.
# Sources and assumptions, item by item:
# - interface fci: Franka's torque interface (FCI). The controller commands the torque WITHOUT gravity and
#   friction ("desired joint-level torques without gravity and friction", libfranka's Torques); the plant adds
#   its internal model's gravity and friction, as the robot does. That internal model is the nominal one (the
#   preset's published parameters): this scenario's mismatch below then shows as a compensation error the
#   controller must reject, as on the robot. The arm starts held (gravity compensated, at rest).
# - command filter 100 Hz: libfranka's default (kDefaultCutoffFrequency, franka::lowpassFilter on the
#   command, before the rate limit).
# - torque-rate limit 1000 N·m/s on every joint, on the command without gravity: libfranka's limitRate with
#   kMaxTorqueRate (docs/reference.md, Panda data).
# - position noise σ 2e-5 rad: ASSUMPTION, a few LSB of a high-resolution link-side encoder
#   (Franka publishes no noise figure).
# - position quantization 2π / 2^19 ≈ 1.2e-5 rad: ASSUMPTION, a 19-bit absolute encoder per turn.
# - velocity estimated from the measured positions (finite difference, first-order low-pass at
#   200 Hz), as a robot driver does. Cut-off: ASSUMPTION. With 50 Hz (more filtering, more lag)
#   the AIC's gains (k_a = 700) go unstable on the light wrist joint 7 together with the rate
#   limit: a finding in itself (run it with a copy of this file), but not the plant to compare on.
# - small model mismatch: link masses ±5 %, CoM ±5 %, inertias ±10 % drawn from the seed;
#   friction +20 %. ASSUMPTION, sized on Gaz et al. 2019's reported torque-prediction error
#   (MSE 0.03–1.0 (N·m)² per joint, i.e. a few per cent of the gravity torques).
# - no command delay and no payload here (see delay.yaml and payload.yaml).
description: realistic on Franka's torque interface (gravity and friction by the robot, 100 Hz command filter,
  1000 N·m/s rate limit on the command)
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
