# Search space of joint_position_controller for `panda-bench tune` (panda_bench_tasks/tuning.py).
#
# Search-space file format (config/tuning/<controller>.yaml; a plugin may instead set a TUNING class
# attribute with the same `parameters` mapping, or pass a file with --space):
#   controller: the controller this space is for
#   parameters: {name: entry}, every name a declared parameter of the controller:
#     numeric:  {low: x, high: y, log: false, joints: each | all | [[1, 2, 3, 4], [5, 6, 7]], scale: false}
#               joints (vector parameters): which joints share one tuned value (default each joint its own);
#               low/high: one number or one per group; scale: true tunes a factor on the start gains
#               (the shipped gain file unless --start) instead of the value itself, keeping the per-joint
#               shape. low/high (× the start values when scaled) must lie inside the declared range.
#     choice:   {choices: [allowed values]}
#   Parameters not listed keep their start values.
controller: joint_position_controller
parameters:
  p: {low: 0.1, high: 10.0, log: true, scale: true, joints: [[1, 2, 3, 4], [5, 6, 7]]}
  d: {low: 0.1, high: 10.0, log: true, scale: true, joints: [[1, 2, 3, 4], [5, 6, 7]]}
  i: {low: 0.01, high: 10.0, log: true, scale: true, joints: all}
