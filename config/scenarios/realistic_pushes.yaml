# The realistic plant (realistic.yaml: Franka's torque interface as franka_ros2 commands it, its sensor
# model, torque-rate limit and model mismatch, with the sources and assumptions given there) plus randomized
# pushes: the plant of the Monte Carlo robustness study (config/studies/robustness_mc.yaml), where each seed
# draws its own mismatch, noise and pushes.
# Pushes (ASSUMPTION, sized on the robustness task's 40 N, 0.1 s pushes that deflect the flange by
# about 3 cm): four, one per 6 s slice of 2-26 s of the 28 s pick-and-place timeline, on the links
# whose position visibly changes (as in the paper: not joints 1-2), 20-60 N, 0.05-0.2 s, horizontal,
# direction uniform. Two pushes in neighbouring slices can come close together; the analysis then
# cuts the first one's recovery window at the second.
description: realistic plant (torque interface, sensor model, torque-rate limit, model mismatch) plus four randomized pushes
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
pushes:
  count: 4
  links: [panda_link4, panda_link5, panda_link6, panda_link7]
  force: [20.0, 60.0]               # N
  duration: [0.05, 0.2]             # s
  window: [2.0, 26.0]               # s
  direction: horizontal
