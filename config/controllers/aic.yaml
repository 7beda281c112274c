controller_node:
  ros__parameters:
    controller: aic
    sigma_q: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    sigma_qdot: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    sigma_mu: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0]
    sigma_mudot: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
    k_mu: 15.0
    k_a: 700.0
    beta: [1.3, 1.3, 1.3, 1.3, 1.3, 1.3, 1.3]
    period: 0.001
