"""Controller design: one module per method, one entry point.

``design(drive, plants)`` dispatches on ``drive.controller.type``.
"""
from __future__ import annotations

from ..plant import ConditionedPlant
from ..spec import ControllerType, DriveSpec, PerActuator
from .dualstage import design_pid_dual
from .model import Controller, Design

__all__ = ["design", "Design", "Controller"]


def design(drive: DriveSpec, plants: PerActuator[ConditionedPlant]) -> Design:
    if drive.controller.type is ControllerType.PID:
        return design_pid_dual(drive, plants)
    from .robustdual import design_robust_dual
    return design_robust_dual(drive, plants)
