controller_node:
  ros__parameters:
    controller: aic
