# joint_effort_controller.open_loop: the NEGATIVE CONTROL of the benchmark. Inverse-dynamics
# feedforward of the reference from the nominal model and nothing else (p = d = 0): no feedback, so
# it drifts wherever gravity makes the open-loop arm unstable and cannot recover from a push. It shows
# what feedback buys; it is never "the effort controller" (that is joint_effort_controller.yaml).
controller_node:
  ros__parameters:
    controller: joint_effort_controller
    feedforward: discrete
    p: 0.0
    d: 0.0
