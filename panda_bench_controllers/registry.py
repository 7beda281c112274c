"""The controller registry: the name a user gives (``-p controller:=aic``) → a core class."""
from __future__ import annotations

from typing import Any

from panda_bench_sim.config import ConfigError

from .aic import ActiveInferenceController
from .base import Controller
from .effort import JointEffortController
from .mrac import ModelReferenceAdaptiveController
from .pid_controllers import JointPositionController, JointVelocityController

__all__ = ["CONTROLLERS", "make_controller"]

CONTROLLERS: dict[str, type[Controller]] = {
    JointPositionController.name: JointPositionController,
    JointVelocityController.name: JointVelocityController,
    JointEffortController.name: JointEffortController,
    ActiveInferenceController.name: ActiveInferenceController,
    ModelReferenceAdaptiveController.name: ModelReferenceAdaptiveController,
}


def make_controller(name: str, model: Any = None) -> Controller:
    """An unconfigured controller by registry name; ``model`` is used by the effort controller."""
    cls = CONTROLLERS.get(name)
    if cls is None:
        raise ConfigError("controller", name, f"unknown controller; known: {', '.join(CONTROLLERS)}")
    return cls(model=model)
