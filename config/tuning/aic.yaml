# Search space of aic (format: config/tuning/joint_position_controller.yaml).
controller: aic
parameters:
  k_mu: {low: 1.0, high: 100.0, log: true}
  k_a: {low: 50.0, high: 5000.0, log: true}
  beta: {low: 0.2, high: 5.0, log: true, joints: all}
  sigma_q: {low: 0.1, high: 10.0, log: true, joints: all}
  sigma_mu: {low: 0.1, high: 10.0, log: true, scale: true, joints: all}
