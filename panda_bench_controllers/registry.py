"""The controller registry: the name a user gives (``-p controller:=aic``) → a core class.

A name is one of

* a built-in controller (:data:`CONTROLLERS`);
* an entry point of the group ``panda_bench.controllers`` that an installed
  package declares (``[project.entry-points."panda_bench.controllers"]
  my_pd = "my_pkg.pd:MyPd"``);
* ``package.module:ClassName``, imported directly.

Each resolves to a :class:`~panda_bench_controllers.base.Controller` subclass
whose ``name`` attribute (a ROS name: letters, digits, underscores) is what
topics (``<name>/state``) and bags call it. A suffix ``.variant`` after a
built-in or entry-point name picks a gain set, ``config/controllers/<name>.<variant>.yaml``
(see :mod:`.gains`), e.g. ``joint_effort_controller.open_loop``.
"""
from __future__ import annotations

import importlib
import re
from importlib.metadata import entry_points
from typing import Any, NamedTuple

from panda_bench_sim.contract.config import ConfigError

from .aic import ActiveInferenceController
from .base import Controller
from .computed_torque import ComputedTorqueController
from .effort import JointEffortController
from .impedance import JointImpedanceController
from .mrac import ModelReferenceAdaptiveController
from .pid_controllers import JointPositionController, JointVelocityController

__all__ = ["CONTROLLERS", "ENTRY_POINT_GROUP", "ControllerRef", "resolve_controller", "controller_class",
           "available_controllers", "make_controller"]

ENTRY_POINT_GROUP = "panda_bench.controllers"

CONTROLLERS: dict[str, type[Controller]] = {
    JointPositionController.name: JointPositionController,
    JointVelocityController.name: JointVelocityController,
    JointEffortController.name: JointEffortController,
    ComputedTorqueController.name: ComputedTorqueController,
    JointImpedanceController.name: JointImpedanceController,
    ActiveInferenceController.name: ActiveInferenceController,
    ModelReferenceAdaptiveController.name: ModelReferenceAdaptiveController,
}

_ROS_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
_CLASS_PATH = re.compile(r"[A-Za-z_][\w.]*:[A-Za-z_]\w*")


class ControllerRef(NamedTuple):
    """What a controller name resolved to."""

    spec: str                    # as the user gave it
    cls: type[Controller]
    variant: str | None          # gain set after the dot, e.g. "open_loop"
    plugin: bool                 # not a built-in

    @property
    def name(self) -> str:
        """The law's ROS name (topics ``<name>/state``)."""
        return self.cls.name

    @property
    def label(self) -> str:
        """What runs, bags and the report call it: ``name[.variant]``."""
        return f"{self.cls.name}.{self.variant}" if self.variant else self.cls.name


def _plugin_entry_points() -> dict:
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def available_controllers() -> list[str]:
    """Built-ins, then installed entry points (sorted)."""
    return list(CONTROLLERS) + sorted(n for n in _plugin_entry_points() if n not in CONTROLLERS)


def _unknown(spec: str, problem: str | None = None) -> ConfigError:
    return ConfigError("controller", spec, problem or (
        f"unknown controller; known: {', '.join(available_controllers())} "
        f"(or an entry point of '{ENTRY_POINT_GROUP}', or package.module:ClassName)"))


def _checked(spec: str, obj: Any) -> type[Controller]:
    if not (isinstance(obj, type) and issubclass(obj, Controller)):
        raise _unknown(spec, f"{obj!r} is not a subclass of panda_bench_controllers.base.Controller")
    if not isinstance(obj.name, str) or not _ROS_NAME.fullmatch(obj.name):
        raise _unknown(spec, f"{obj.__qualname__}.name must be a ROS name (letters, digits, '_'), "
                             f"got {obj.name!r}")
    return obj


def _import_class(spec: str) -> type[Controller]:
    module_name, _, attr = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise _unknown(spec, f"cannot import module '{module_name}': {exc}") from None
    if not hasattr(module, attr):
        raise _unknown(spec, f"module '{module_name}' has no attribute '{attr}'")
    return _checked(spec, getattr(module, attr))


def resolve_controller(spec: str) -> ControllerRef:
    """The class (and gain variant) a controller name stands for, or a ConfigError naming it."""
    if not isinstance(spec, str) or not spec:
        raise _unknown(str(spec), "expected a controller name")
    if ":" in spec:
        if not _CLASS_PATH.fullmatch(spec):
            raise _unknown(spec, "expected package.module:ClassName")
        return ControllerRef(spec, _import_class(spec), None, True)
    base, _, variant = spec.partition(".")
    if variant and not _ROS_NAME.fullmatch(variant):
        raise _unknown(spec, f"gain variant '{variant}' must be letters, digits and '_'")
    if base in CONTROLLERS:
        return ControllerRef(spec, CONTROLLERS[base], variant or None, False)
    ep = _plugin_entry_points().get(base)
    if ep is None:
        raise _unknown(spec)
    try:
        obj = ep.load()
    except Exception as exc:  # a broken plugin is the user's error: say which entry point
        raise _unknown(spec, f"entry point '{ep.value}' of '{ENTRY_POINT_GROUP}' failed to load: "
                             f"{type(exc).__name__}: {exc}") from None
    return ControllerRef(spec, _checked(spec, obj), variant or None, True)


def controller_class(spec: str) -> type[Controller]:
    return resolve_controller(spec).cls


def make_controller(name: str, model: Any = None) -> Controller:
    """An unconfigured controller by name (built-in, entry point or package.module:ClassName)."""
    return controller_class(name)(model=model)
