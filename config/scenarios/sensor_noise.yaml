# Sensor noise only: joint_states = truth + Gaussian noise, the simulator's velocity (plus noise).
# Sources and assumptions:
# - position σ 1e-4 rad: ASSUMPTION (Franka publishes no noise figure for its link-side encoders);
#   an order of magnitude where a PID's derivative term turns it into visible torque jitter, still
#   a hundredth of the 0.01 rad accuracy band.
# - velocity σ 5e-3 rad/s: ASSUMPTION, the noise of a 1 kHz velocity signal after a driver's
#   filtering (libfranka's dq is itself a filtered estimate).
description: Gaussian sensor noise on joint positions (1e-4 rad) and velocities (5e-3 rad/s)
sensors:
  position_noise_std: 1.0e-4      # rad, every joint
  velocity_noise_std: 5.0e-3      # rad/s, every joint
