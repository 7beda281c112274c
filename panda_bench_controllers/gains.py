"""Gain files and configured controllers: the one path from a name to a ready controller core.

Gain files are ROS 2 parameter files, ``config/controllers/<controller>.yaml``
(tuned for the default ``gaz2019`` plant) and
``config/controllers/<controller>.<plant>.yaml`` where a plant needs its own set
(the reference code's values for ``gazebo_reference``). The node and the
in-process engine both build controllers here, so they cannot drift apart.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from panda_bench_sim.config import ConfigError, data_dir, load_yaml, ros_parameters

from .base import Controller
from .registry import CONTROLLERS, make_controller

NODE_NAME = "controller_node"


def default_gains_file(controller: str, plant: str = "gaz2019") -> Path:
    """The shipped gain file for a controller on a plant preset (plant-specific file first)."""
    if controller not in CONTROLLERS:
        raise ConfigError("controller", controller, f"unknown controller; known: {', '.join(CONTROLLERS)}")
    directory = data_dir("config") / "controllers"
    specific = directory / f"{controller}.{Path(plant).stem}.yaml"
    return specific if specific.exists() else directory / f"{controller}.yaml"


def load_gains(path: str | Path, controller: str) -> dict[str, Any]:
    """The ``ros__parameters`` of a gain file, checked against the controller's declared parameters."""
    path = Path(path)
    params = dict(ros_parameters(load_yaml(path), path, NODE_NAME))
    named = params.pop("controller", controller)
    if named != controller:
        raise ConfigError(path, "controller", f"file is for '{named}', not '{controller}'")
    CONTROLLERS[controller].validate(params, str(path))
    return params


def build_controller(controller: str, plant: str = "gaz2019", gains_file: str | Path | None = None,
                     overrides: Mapping[str, Any] | None = None, model=None,
                     scenario=None) -> tuple[Controller, dict, str]:
    """A configured controller core plus the parameter values it was configured with and their source.

    ``overrides`` (e.g. ``--ros-args -p`` values) win over the gain file. The effort controller gets
    the nominal model of ``plant`` (built here unless ``model`` is given): a scenario's mismatch never
    enters it, its payload only when the scenario says ``known: true`` (``scenario``: a Scenario,
    a name or a path; None = ideal).
    """
    if controller not in CONTROLLERS:
        raise ConfigError("controller", controller, f"unknown controller; known: {', '.join(CONTROLLERS)}")
    path = Path(gains_file) if gains_file else default_gains_file(controller, plant)
    params = load_gains(path, controller)
    source = str(path)
    if overrides:
        params.update(overrides)
        source = f"{path} + overrides"
    if model is None and controller == "joint_effort_controller":
        from panda_bench_sim.core import nominal_model

        model = nominal_model(plant, scenario)
    core = make_controller(controller, model=model)
    core.configure(params, source)
    return core, params, source
