# Gains of the example_pd plugin: a ROS 2 parameter file, like config/controllers/*.yaml.
# Below Franka's published K/D (docs/reference.md, Published gains), by hand: softer, so a push shows.
controller_node:
  ros__parameters:
    controller: example_pd
    kp: [400.0, 400.0, 400.0, 400.0, 150.0, 100.0, 30.0]
    kd: [25.0, 25.0, 25.0, 25.0, 8.0, 8.0, 4.0]
