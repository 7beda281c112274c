"""panda bench's simulator package: the PyBullet plant, its scenarios, sim_node, and (``contract``) the
topic, message, bag and configuration contract every other package builds on. Importing it does nothing."""
