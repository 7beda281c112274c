# Search space of joint_effort_controller (format: config/tuning/joint_position_controller.yaml).
# The inverse-dynamics feedforward has no gains; the only choice is how the reference is differentiated.
controller: joint_effort_controller
parameters:
  feedforward: {choices: [discrete, continuous]}
