controller_node:
  ros__parameters:
    controller: joint_effort_controller
