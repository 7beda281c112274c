"""The command line's fixed choices, shared with the modules that implement them.

Importing this loads nothing, so ``panda-bench --help`` and an argument error answer without ROS, PyBullet or
numba: :mod:`.cli` builds its parser from these names and imports an engine only to run a command.
"""
from __future__ import annotations

__all__ = ["EXTERNAL", "ENGINES", "EXECUTORS", "DEFAULT_PORT"]

EXTERNAL = "external"  # --controller external: a node the user started answers joint_states
ENGINES = ("graph", "composed", "inprocess")
EXECUTORS = ("local", "ray")
DEFAULT_PORT = 8765  # --live: the Foxglove WebSocket port
