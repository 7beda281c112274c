# The paper's study: every controller on the pick-and-place poses (smooth moves and goal switching), without
# and with pushes, on the ideal plant, one run each. `panda-bench suite` and `make bench` run this file.
#
# Study file format (panda_bench_tasks/study.py; unknown keys are errors, bad names stop before any run):
#   description: text
#   controllers: all (every built-in controller) or a list; an entry is a controller name or
#                {controller: name, gains: gain file, label: name in the runs' names}
#                gains: a file in config/controllers by name (e.g. joint_effort_controller.open_loop)
#                or a path relative to this file; default: the controller's shipped gains for the plant.
#                label: default the controller name, or the gain file's name when one is given.
#   tasks:       [task name (config/tasks/<name>.yaml) or path relative to this file, ...]
#   scenarios:   [scenario name (config/scenarios/<name>.yaml) or path relative to this file, ...]
#                (default [ideal])
#   seeds:       a count N (seeds 0 .. N-1) or a list of distinct integers >= 0   (default 1)
#   plant:       plant preset name or path                                      (default gaz2019)
#   physics:     an engine (pybullet or mujoco) or a list of them, e.g. [pybullet, mujoco]: every run on
#                each engine; --physics overrides it        (default: the plant preset's, PyBullet)
# One run per controller × task × scenario × seed (× engine), named
#   <label>-<task>[-<plant> unless gaz2019][-<scenario> unless ideal][-s<seed> unless the seeds are [0]]
#   [-mujoco on MuJoCo]. With two engines the report adds "Across simulators" (docs/design.md, Physics engines).
# `panda-bench study FILE --out DIR` skips the runs whose bags in DIR are complete, so rerunning an
# interrupted study finishes it.
description: the paper's benchmark - every baseline on pick and place with smooth moves and with the paper's goal switching, and with pushes
# The paper's five controllers, the two model-based baselines every control engineer expects, and the
# open-loop effort feedforward as a labelled NEGATIVE CONTROL (what feedback buys; never "the effort
# controller", which is joint_effort_controller with its PD).
controllers:
  - joint_position_controller
  - joint_velocity_controller
  - joint_effort_controller
  - {controller: joint_effort_controller, gains: joint_effort_controller.open_loop}   # label: joint_effort_controller.open_loop
  - computed_torque_controller
  - joint_impedance_controller
  - aic
  - mrac
# pick_and_place_step: the paper's goal switching (steps with a 1 ms ramp), so time to reach measures the
# controller and not the reference's move time.
tasks: [pick_and_place, pick_and_place_step, robustness]
scenarios: [ideal]
seeds: [0]
plant: gaz2019
