"""Gain files and configured controllers: the one path from a name to a ready controller core.

Gain files are ROS 2 parameter files, ``config/controllers/<controller>.yaml``
(tuned for the default ``gaz2019`` plant) and
``config/controllers/<controller>.<plant>.yaml`` where a plant needs its own set
(the reference code's values for ``gazebo_reference``). A named gain set
``<controller>.<variant>`` (``joint_effort_controller.open_loop``) is
``config/controllers/<controller>.<variant>[.<plant>].yaml``. A plugin
controller (registry) brings its own file (``GAINS_FILE`` of its class) or runs
its declared defaults. The node and the in-process engine both build
controllers here, so they cannot drift apart.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Mapping

from panda_bench_sim.contract.config import ConfigError, data_dir, load_yaml, ros_parameters
from panda_bench_sim.core import nominal_model
from panda_bench_sim.scenario import resolve_scenario

from .base import Controller
from .registry import ControllerRef, resolve_controller

NODE_NAME = "controller_node"


def default_gains_file(controller: str, plant: str = "gaz2019") -> Path | None:
    """The shipped gain file for a controller (name[.variant]) on a plant preset; None = declared defaults."""
    ref = resolve_controller(controller)
    stem = Path(plant).stem
    if ref.plugin:
        own = ref.cls.GAINS_FILE
        if own is None:
            if ref.variant:
                raise ConfigError("controller", controller, f"{ref.cls.__qualname__} ships no gain file, "
                                  f"so it has no variant '{ref.variant}'; pass --gains-file")
            return None
        path = Path(sys.modules[ref.cls.__module__].__file__).parent / own
        if ref.variant:
            path = path.with_name(f"{path.stem}.{ref.variant}{path.suffix}")
        if not path.exists():
            raise ConfigError("controller", controller, f"gain file {path} of the plugin does not exist")
        return path
    directory = data_dir("config") / "controllers"
    base = ref.label
    specific = directory / f"{base}.{stem}.yaml"
    if specific.exists():
        return specific
    path = directory / f"{base}.yaml"
    if ref.variant and not path.exists():
        known = sorted(p.stem.split(".", 1)[1] for p in directory.glob(f"{ref.name}.*.yaml"))
        raise ConfigError("controller", controller, f"no gain set '{ref.variant}' ({path}); "
                          f"known: {', '.join(known) or 'none'}")
    return path


def load_gains(path: str | Path | None, controller: str) -> dict[str, Any]:
    """The ``ros__parameters`` of a gain file, checked against the controller's declared parameters."""
    ref = resolve_controller(controller)
    if path is None or str(path) == "":
        return {}
    path = Path(path)
    params = dict(ros_parameters(load_yaml(path), path, NODE_NAME))
    named = params.pop("controller", ref.name)
    if named not in (ref.name, ref.spec, ref.label, ref.spec.partition(".")[0]):
        raise ConfigError(path, "controller", f"file is for '{named}', not '{ref.name}'")
    ref.cls.validate(params, str(path))
    return params


def _nominal_model_for(cls: type[Controller], plant: str, scenario=None):
    """The nominal model of ``plant`` (and a known payload) if the law uses one (MODEL_METHODS), else None."""
    if not cls.MODEL_METHODS:
        return None

    return nominal_model(plant, scenario)


def check_interface(ref: ControllerRef, scenario=None, key: str = "scenario") -> None:
    """ConfigError (naming ``key`` and the scenario) when the scenario's torque interface is not one the law
    declares (``Controller.INTERFACES``)."""
    resolved = None if scenario is None else resolve_scenario(scenario)
    interface = "raw" if resolved is None else resolved.interface
    if interface not in ref.cls.INTERFACES:
        raise ConfigError(key, resolved.name, f"its torque interface is {interface}, but {ref.name} expects "
                          f"{' or '.join(ref.cls.INTERFACES)} (the class's INTERFACES)")


def build_controller(controller: str, plant: str = "gaz2019", gains_file: str | Path | None = None,
                     overrides: Mapping[str, Any] | None = None, model=None,
                     scenario=None) -> tuple[Controller, dict, str]:
    """A configured controller core plus the parameter values it was configured with and their source.

    ``overrides`` (e.g. ``--ros-args -p`` values) win over the gain file. A law with ``MODEL_METHODS``
    gets the nominal model of ``plant`` (built here unless ``model`` is given): a scenario's mismatch never
    enters it, its payload only when the scenario says ``known: true`` (``scenario``: a Scenario, a name or
    a path; None = ideal).
    """
    ref: ControllerRef = resolve_controller(controller)
    check_interface(ref, scenario)
    path = Path(gains_file) if gains_file else default_gains_file(controller, plant)
    params = load_gains(path, controller)
    source = str(path) if path is not None else f"{ref.cls.__qualname__} defaults"
    if overrides:
        params.update(overrides)
        source = f"{source} + overrides"
    if model is None:
        model = _nominal_model_for(ref.cls, plant, scenario)
    core = ref.cls(model=model)
    core.configure(params, source)
    return core, params, source
