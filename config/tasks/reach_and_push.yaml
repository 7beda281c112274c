# A short task for tuning (config/tuning/fair.yaml): two moves of the pick-and-place poses, a push against
# the first move at its peak speed, holds long enough to judge reaching and steady state. 8.5 s.
# Format: see config/tasks/robustness.yaml.
description: reach the right shelf against a push, then the place pose (short, for gain tuning)
profile: quintic
poses:
  initial: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]  # Franka ready pose
  right_shelf: [-1.0, 0.5, 0.0, -1.2, 0.0, 1.6, 0.0]   # P3 of the reference code
  place: [0.0, 0.2, 0.0, -1.0, 0.0, 1.2, 0.0]          # P2
sequence: [initial, right_shelf, place]
move_time: 2.0
dwell: 1.5
repetitions: 1
disturbances:
  - {link: panda_link7, start: 2.5, duration: 0.1, magnitude: 40.0, direction: opposite_motion}
