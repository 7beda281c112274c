# The objective of the fair comparison: every controller is tuned against this file with the same
# --trials budget (README, "Tuning: the fair comparison"), then config/studies/tuned.yaml runs them.
#
# Objective file format (panda_bench_tasks/tuning.py; unknown keys and names stop before any trial):
#   description:     text
#   tasks:           [task name (config/tasks/<name>.yaml) or path relative to this file, ...]
#   scenarios:       [scenario name (config/scenarios/<name>.yaml), ...]              (default [ideal])
#   plant:           plant preset name or path                                        (default gaz2019)
#   training_seeds:  a count N (seeds 0..N-1) or a list: the seeds every trial runs
#   held_out_seeds:  a count N (the N seeds after the training ones) or a list, disjoint from the
#                    training seeds: only the validation of the start and the best gains runs them
#   duration:        optional: cut every run after this many seconds of sim time
#   cost:            {metric: weight}: a run's cost is the weighted sum of these per-run metrics of
#                    panda_bench_analysis (analysis.SUMMARY_METRICS, computed from the run's bag);
#                    a trial's cost is the mean over its runs (tasks × scenarios × training seeds)
#   penalty:         failed: cost of a run that failed or diverged (replaces the sum)       (default 1000)
#                    limit_violation: added when a joint leaves its position limits by more
#                      than limit_tolerance_rad                                              (default 1000)
#                    undefined_metric: added per weighted metric that is undefined for the run
#                      (NaN, e.g. time_to_reach_max_s when a move never reached its target)  (default 100)
#   limit_tolerance_rad: default 0.001
# The plant is `realistic` (sensor noise and quantization, estimated velocity, torque-rate limit, model
# mismatch drawn from the seed), so training and held-out seeds are different plants.
description: accuracy, speed, jitter and push rejection on a short reach-and-push task
tasks: [reach_and_push]
scenarios: [realistic]
plant: gaz2019
training_seeds: [0, 1]
held_out_seeds: [100, 101]
cost:
  itae_rad_s2: 10.0            # tracking error, time-weighted within each goal segment (rad·s², all joints)
  time_to_reach_max_s: 0.5     # slowest move to reach its target band (s); undefined if a move never does
  steady_state_error_max_rad: 50.0
  hf_ratio: 1.0                # share of applied-torque power above the jitter cut-off (worst joint)
  tv_rate_Nm_s: 0.001          # torque total variation per second (N·m/s, sum over joints)
  peak_deviation_max_rad: 10.0 # push: peak deviation from the reference (rad)
penalty:
  failed: 1000.0
  limit_violation: 1000.0
  undefined_metric: 10.0
limit_tolerance_rad: 0.001
