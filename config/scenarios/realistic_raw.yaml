# realistic as it was before it moved to Franka's torque interface (realistic.yaml): the same sensors, rate
# limit and mismatch on the raw interface, where the command is the motor torque (gravity and friction are
# the controller's), the run starts from τ = 0 and the rate limit acts on the total torque. Kept for
# comparison with earlier results and to show the start-up sag the torque interface removes.
# Sources and assumptions, item by item:
# - position noise σ 2e-5 rad: ASSUMPTION, a few LSB of a high-resolution link-side encoder
#   (Franka publishes no noise figure).
# - position quantization 2π / 2^19 ≈ 1.2e-5 rad: ASSUMPTION, a 19-bit absolute encoder per turn.
# - velocity estimated from the measured positions (finite difference, first-order low-pass at
#   200 Hz), as a robot driver does. Cut-off: ASSUMPTION. With 50 Hz (more filtering, more lag)
#   the AIC's gains (k_a = 700) go unstable on the light wrist joint 7 together with the rate
#   limit: a finding in itself (run it with a copy of this file), but not the plant to compare on.
# - torque-rate limit 1000 N·m/s on every joint: the Panda's datasheet (docs/reference.md, Panda data).
# - small model mismatch: link masses ±5 %, CoM ±5 %, inertias ±10 % drawn from the seed;
#   friction +20 %. ASSUMPTION, sized on Gaz et al. 2019's reported torque-prediction error
#   (MSE 0.03–1.0 (N·m)² per joint, i.e. a few per cent of the gravity torques).
# - no command delay and no payload here (see delay.yaml and payload.yaml).
description: realistic on the raw interface (the motor torque, gravity by the controller), sensor noise, quantization, estimated velocity, torque-rate limit, small model mismatch
sensors:
  position_noise_std: 2.0e-5        # rad
  position_resolution: 1.1984224905356572e-05   # rad = 2π / 2^19
  velocity_estimate:
    cutoff_hz: 200.0                # first-order low-pass of the finite difference
actuation:
  torque_rate_limit: 1000.0         # N·m/s
mismatch:
  mass_range: 0.05
  com_range: 0.05
  inertia_range: 0.10
  friction_scale: 1.2
