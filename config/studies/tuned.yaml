# The fair comparison (README, "Tuning: the fair comparison"): every controller with its shipped
# (hand-tuned) gains and with the gains `panda-bench tune` found for it with the same budget against
# config/tuning/fair.yaml, on the robustness task and the realistic plant, on seeds no trial ran.
# The tuned gain files are read from results/tuned/ in the folder the command runs in, where
#   panda-bench tune --controller <name> --objective fair --trials <N> --out results/tuned
# writes them; until they exist this study stops with one line naming the first missing file.
# Format: see config/studies/paper.yaml. The report's "Hand-tuned vs tuned gains" table compares them.
# 12 seeds (200-211, disjoint from fair.yaml's training seeds 0-1 and held-out seeds 100-101): section 4.2
# compares every pair of the 14 labels on the seeds (Wilcoxon signed-rank, two-sided, Holm over the 91 pairs of
# one metric); 12 is the fewest seeds at which that family's smallest attainable adjusted p (91 × 2/2^12 = 0.044)
# is below 0.05, so a shipped-vs-tuned difference can be decided at all (with 3 seeds the smallest attainable
# p of one test was 0.25; panda_bench_analysis.stats.pairs_needed).
description: shipped vs tuned gains of every controller (same tuning budget and objective), robustness on the realistic plant
controllers:
  - {controller: joint_position_controller, label: joint_position_controller}
  - {controller: joint_position_controller, gains: results/tuned/joint_position_controller.tuned.yaml, label: joint_position_controller-tuned}
  - {controller: joint_velocity_controller, label: joint_velocity_controller}
  - {controller: joint_velocity_controller, gains: results/tuned/joint_velocity_controller.tuned.yaml, label: joint_velocity_controller-tuned}
  - {controller: joint_effort_controller, label: joint_effort_controller}
  - {controller: joint_effort_controller, gains: results/tuned/joint_effort_controller.tuned.yaml, label: joint_effort_controller-tuned}
  - {controller: computed_torque_controller, label: computed_torque_controller}
  - {controller: computed_torque_controller, gains: results/tuned/computed_torque_controller.tuned.yaml, label: computed_torque_controller-tuned}
  - {controller: joint_impedance_controller, label: joint_impedance_controller}
  - {controller: joint_impedance_controller, gains: results/tuned/joint_impedance_controller.tuned.yaml, label: joint_impedance_controller-tuned}
  - {controller: aic, label: aic}
  - {controller: aic, gains: results/tuned/aic.tuned.yaml, label: aic-tuned}
  - {controller: mrac, label: mrac}
  - {controller: mrac, gains: results/tuned/mrac.tuned.yaml, label: mrac-tuned}
tasks: [robustness]
scenarios: [realistic]
seeds: [200, 201, 202, 203, 204, 205, 206, 207, 208, 209, 210, 211]
plant: gaz2019
