# Pick and place (Zhang & Liu 2021): initial → right shelf → place → left shelf → place → initial.
#
# Task file format (panda_bench_tasks/task.py; unknown keys are errors):
#   description: text
#   profile:     quintic | step                     (default quintic)
#     quintic: each move is a minimum-jerk quintic over move_time, zero velocity and acceleration at
#              both ends, so every controller (the open-loop effort one included) can follow it.
#     step:    the paper's goal switching: at the move's start the goal jumps to the next pose over a
#              1 ms ramp and is held for move_time + dwell; move_time is the time given to get there.
#   poses:       {name: [7 joint positions, rad, panda_joint1..7, inside the limits of docs/reference.md, Panda data]}
#   sequence:    [pose name, ...]; an entry may also be {pose: name, move_time: s, dwell: s}.
#                The robot starts at rest at the first pose (the sim's initial_pose; it has no move).
#   move_time:   s, default duration of each move segment            (default 2.0)
#   dwell:       s, default hold after each move (and at the start)  (default 1.0)
#   repetitions: how many times the entries after the first are run  (default 1)
#   disturbances: optional list, at most one at a time, start times strictly increasing:
#     {link: panda_link3..8, start: s, duration: s (>= 0.001), force: [fx, fy, fz] N world frame}
#     {link: ..., start: s, duration: s, magnitude: N, direction: opposite_motion}
#        opposite_motion: against the reference velocity of the link's CoM at `start` (must be moving).
#     optional torque: [tx, ty, tz] N·m, world frame.
# Timeline: hold the first pose for its dwell, then per entry a move segment (move_time) and a hold
# segment (dwell). This file: 3 + 5 × (2 + 3) = 28 s of sim time; the 3 s holds give the slow
# attractors (AIC, MRAC) time to settle, as the reference code's 3–6 s goal switching did.
description: pick and place through the four poses of the paper, smooth quintic moves
profile: quintic
poses:
  initial: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]  # Franka ready pose
  right_shelf: [-1.0, 0.5, 0.0, -1.2, 0.0, 1.6, 0.0]   # P3 of the reference code
  place: [0.0, 0.2, 0.0, -1.0, 0.0, 1.2, 0.0]          # P2
  left_shelf: [1.0, 0.5, 0.0, -2.0, 0.0, 2.5, 0.0]     # P1
sequence: [initial, right_shelf, place, left_shelf, place, initial]
move_time: 2.0
dwell: 3.0
repetitions: 1
