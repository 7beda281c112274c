"""The physics engines a plant runs on: their names, the default, and how a run configuration names them.

Importing this loads neither engine. A plant preset's ``physics`` key, ``--physics`` and sim_node's
``physics`` parameter pick one of :data:`PHYSICS` (docs/design.md, Physics engines). PyBullet is the
default, and a PyBullet run's configuration carries no ``physics`` key, so its bag is the one it was
before MuJoCo came; a MuJoCo run's carries ``{"name": "mujoco", "version": ...}``.
"""
from __future__ import annotations

import importlib.metadata

from .config import ConfigError

__all__ = ["PHYSICS", "DEFAULT_PHYSICS", "MUJOCO", "check_physics", "physics_metadata", "physics_of"]

DEFAULT_PHYSICS = "pybullet"
MUJOCO = "mujoco"
PHYSICS = (DEFAULT_PHYSICS, MUJOCO)
CONFIG_KEY = "physics"  # the run configuration's key (absent: PyBullet)


def check_physics(value, source, key: str = "physics") -> str:
    """``value`` as one of :data:`PHYSICS`, or ConfigError naming ``source`` and ``key``; MuJoCo must be installed."""
    if not isinstance(value, str) or value not in PHYSICS:
        raise ConfigError(source, key, f"expected one of {', '.join(PHYSICS)}, got {value!r}")
    if value == MUJOCO:
        engine_version(value, source, key)
    return value


def engine_version(name: str, source="--physics", key: str = "physics") -> str:
    """The installed version of the engine's Python package (read from its metadata: nothing is imported)."""
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        raise ConfigError(source, key, f"{name} is not installed (pip install {name}, or make install)") from None


def physics_metadata(name: str) -> dict | None:
    """What the run configuration records under :data:`CONFIG_KEY` for ``name``: None for PyBullet (no key,
    the bag as before), else the engine's name and version."""
    if name == DEFAULT_PHYSICS:
        return None
    return {"name": name, "version": engine_version(name)}


def physics_of(config: dict) -> str:
    """The engine a run configuration (a bag's ``panda_bench`` metadata) ran on."""
    entry = config.get(CONFIG_KEY)
    return entry["name"] if isinstance(entry, dict) and "name" in entry else DEFAULT_PHYSICS
