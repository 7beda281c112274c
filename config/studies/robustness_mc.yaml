# Monte Carlo robustness: the paper's question ("which controller recovers best from a push?") answered
# with intervals. Every controller on the pick-and-place poses, on the realistic plant with four
# randomized pushes (config/scenarios/realistic_pushes.yaml), 20 seeds: each seed draws its own model
# mismatch, sensor noise and pushes, and every controller meets the same draws for the same seed, so the
# report compares them pairwise on the seeds (Wilcoxon, Holm) and judges the paper's claims on intervals.
# Format: the header of paper.yaml. Run it with the in-process engine (the same bags, no DDS):
#   panda-bench study robustness_mc --out results/mc --engine inprocess --jobs 2
description: every controller, pick and place on the realistic plant with randomized pushes, 20 seeds
controllers: all
tasks: [pick_and_place]
scenarios: [realistic_pushes]
seeds: 20
plant: gaz2019
