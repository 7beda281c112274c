controller_node:
  ros__parameters:
    controller: mrac
