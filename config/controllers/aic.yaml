# aic on the default gaz2019 plant (Active Inference Controller, Pezzato et al. 2020, docs/reference.md, AIC).
# Reference code's values: sigma_q, sigma_qdot, sigma_mu, sigma_mudot, k_a, period.
# Tuned here: k_a 700 -> 300 (see the end), beta (attractor rate of the generative model
# f(mu) = beta (mu_d - mu), a parameter this project adds; 1.0 = the reference code) 1.0 -> 1.3, and
# k_mu 11.67 -> 15.
# Why: with the reference model's unit rate the loop tends to qdot ~ -(q - mu_d), a 1 s time
# constant whatever sigma, k_mu, k_a: a 2 rad step is still ~0.04 rad off 4 s later (measured:
# k_a 700 -> 3000, k_mu -> 50, sigma_mu -> 1 or sigma_q -> 0.2 all leave P1-P3 at 0.013-0.042 rad).
# beta speeds the attractor up, but a slow mode then overshoots: its peak on P1-P3 (k_mu 15) is
# 0.0062 rad at beta 1.3, 0.0087 at 1.35, 0.0115 at 1.4 (fails), while beta 1.25 takes 3.52 s.
# Grid over beta 1.2-2, k_mu 11.67-25, sigma_q 0.25-1, sigma_mudot 2-10: beta 1.3 with k_mu 15 is
# the least aggressive set meeting the criterion with margin (<= 3.5 s, peak < 0.007 rad); faster
# perception (k_mu 15) buys ~0.2 s. At k_a 700, effort total variation on the P1-P3 step: 53 N·m/s with the
# reference values, 74 with these (smaller sigma_q or larger beta reach sooner but 100-400).
# Evidence, `.venv/bin/python tools/tune_check.py --controller aic` (step = the reference code's goal
# switch; criterion: within 0.01 rad no later than 4 s after the move ends, no limit violation):
#   controller   pair   profile   reach after move end (s)  final err (rad) limits
#   aic          P1-P2  quintic                      2.275          0.00379 ok
#   aic          P1-P2  step                         3.229          0.00744 ok
#   aic          P1-P3  quintic                      2.476          0.00485 ok
#   aic          P1-P3  step                         3.466          0.00459 ok
#   aic          P2-P1  quintic                      2.458          0.00392 ok
#   aic          P2-P1  step                         3.302          0.00374 ok
#   aic          P2-P3  quintic                      2.260          0.00253 ok
#   aic          P2-P3  step                         3.248          0.00179 ok
#   aic          P3-P1  quintic                      2.466          0.00479 ok
#   aic          P3-P1  step                         3.403          0.00435 ok
#   aic          P3-P2  quintic                      2.579          0.00259 ok
#   aic          P3-P2  step                         3.564          0.00680 ok
# Checked for another 4 s (at k_a 700): the slow overshoot peaks at 0.0062 rad (P1-P3 step), inside the band.
# With the reference values (beta 1, k_mu 11.67) the same table fails 8 of 12 (0.015-0.042 rad).
# test/test_closed_loop.py asserts P1-P2 within 0.01 rad <= 3.5 s after the move end.
# k_a 700 -> 300: on Franka's torque interface (realistic, fci) the robot cancels the joint friction that
# damped the light wrist joint 7 at 700: there it diverges on pick_and_place at 4.4 s (500: 5.0 s), 400 and
# 300 complete (seed 0). On the raw ideal plant the action must carry the gravity torques itself: 200 fails 10 of
# the 12 cases above, 300 passes them all. 300 is the geometric middle of the window (1.5x to the raw edge,
# 1.7x to the fci edge), one gain set for both interfaces. With k_a 700 the table above was 0.0-0.16 s
# faster (k_a 700: P1-P2 quintic 2.287 s, step 3.160; P3-P2 step 3.100).
controller_node:
  ros__parameters:
    controller: aic
    sigma_q: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    sigma_qdot: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    sigma_mu: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0]
    sigma_mudot: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
    k_mu: 15.0
    k_a: 300.0
    beta: [1.3, 1.3, 1.3, 1.3, 1.3, 1.3, 1.3]
    period: 0.001
