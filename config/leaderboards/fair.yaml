# The fair leaderboard: which controller is better on a plant like the real one when every controller gets
# the same tuning effort, and how sure is that. `panda-bench leaderboard fair --out results/leaderboard`
# (docs/leaderboard.md is this file's result; README, "The leaderboard").
#
# Leaderboard file format (panda_bench_tasks/leaderboard.py; unknown keys and names stop before any run):
#   description:        text
#   controllers:        [name, ...]: built-ins, NAME.VARIANT, entry points or package.module:ClassName; each is
#                       tuned (search space config/tuning/<name>.yaml, else the class's TUNING mapping) and
#                       ranked with its shipped or its tuned gains, whichever did better on the held-out runs
#   negative_controls:  [name, ...]: run on the held-out runs with their shipped gains, listed, never ranked
#   plant:              plant preset name or path                                       (default gaz2019)
#   physics:            optional: pybullet or mujoco for every run (default: the preset's)
#   budget:
#     trials:           every controller's tuning budget: the same number of trials, each trial every
#                       training run (no pruning), so every controller gets the same model evaluations
#     min_trials_per_dimension: the rule for search dimensions: the file is refused when trials is below
#                       this × the largest search space's dimensions
#     sampler:          tpe, cmaes or random                                           (default tpe)
#     seed:             the sampler's seed                                             (default 0)
#   training:           {tasks, scenarios, seeds}: the runs of every trial
#   objective:
#     cost:             {metric: relative weight}: per-run metrics of panda_bench_analysis (SUMMARY_METRICS);
#                       each weight is divided by the term's scale, the median over the controllers of its
#                       mean on the training runs at the shipped gains (calibration.json), so at the shipped
#                       gains each term is about its relative weight; a push metric counts only on runs with
#                       pushes
#     penalty:          failed (replaces the sum, default 10000), limit_violation (default 1000),
#                       undefined_metric (per undefined metric, default 100), in those calibrated units
#     limit_tolerance_rad: default 0.001
#   evaluation:         {tasks, scenarios, seeds}: the held-out runs. Seeds must differ from the training
#                       seeds; at least one task must not be a training task. Pushed runs get their
#                       undisturbed twins; push metrics are measured against them.
#
# This file: tuned on the short reach-and-push task and the long pick-and-place task on the realistic plant
# (Franka's torque interface, sensor model, torque-rate limit, model mismatch drawn per seed), two seeds.
# Held out: seeds 300-303 (other mismatch, noise and start draws), the step task and the robustness task
# (never tuned on), the randomized pushes of realistic_pushes (other links, directions, magnitudes and times
# drawn per seed) and three more plants (command delay, unknown payload, ±20 % model mismatch).
# Seeds: section comparisons pair the 7 ranked controllers over task × seed (12 settings per scenario, 60
# overall); Holm over their 21 pairs reaches 21 × 2/2^12 = 0.01 at 12 pairs, so every pair can be decided
# (panda_bench_analysis.stats.pairs_needed(21) = 10).
# Budget: 36 trials = 6 per dimension of the largest space (mrac, 6 dimensions; computed torque has 2: 18
# per dimension). Estimated on 2 cores (AMD EPYC): tuning 7 × 36 trials × 4 runs ≈ 12 min, evaluation 900
# runs + 420 twins ≈ 25 min, push effects ≈ 5 min: about 45 minutes in all. Measured (AMD EPYC, 2 cores,
# idle, docs/leaderboard.md): 24.2 min for 2356 runs (tuning 7.6 min; evaluation 900 runs + 420 twins; 334
# push effects), faster than estimated because diverging runs end early. Disk: every evaluation run keeps its
# bag, about 23 MB per 28 s run: about 30 GB in --out.
description: equal tuning effort, held-out seeds, tasks, pushes and plants — the seven controllers on a plant like the real Panda
controllers: [joint_position_controller, joint_velocity_controller, joint_effort_controller,
              computed_torque_controller, joint_impedance_controller, aic, mrac]
negative_controls: [joint_effort_controller.open_loop]
plant: gaz2019
budget:
  trials: 36
  min_trials_per_dimension: 6
  sampler: tpe
  seed: 0
training:
  tasks: [reach_and_push, pick_and_place]
  scenarios: [realistic]
  seeds: [0, 1]
objective:
  cost:
    rmse_rad: 1.0                       # accuracy: tracking RMSE against the reference (rad, all joints)
    time_to_reach_charged_mean_s: 1.0   # speed: mean time to reach the targets, a missed move charged its segment
    steady_state_error_max_rad: 1.0     # precision: worst steady-state error of a segment
    hp_rms_Nm: 1.0                      # jitter: RMS of the high-passed applied torque (worst joint)
    peak_deviation_max_rad: 1.0         # push rejection: peak deviation after a push (runs with pushes)
  penalty:                              # in calibrated units: a term is about 1 at the median shipped gains
    failed: 10000.0                     # a diverged run costs more than any completed one (a poor completed
                                        # run costs 100-1000: AIC's shipped gains on this plant cost ~200)
    limit_violation: 1000.0
    undefined_metric: 100.0
  limit_tolerance_rad: 0.001
evaluation:
  tasks: [pick_and_place, pick_and_place_step, robustness]
  scenarios: [realistic, realistic_pushes, delay, payload, mismatch]
  seeds: [300, 301, 302, 303]
