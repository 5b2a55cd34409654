"""Controller design: one module per method, one entry point.

``design(drive, plants)`` dispatches on ``drive.controller.type``, checks the feedback on the
``[robustness] cases`` (:mod:`.cases`) and adds the ZPET feed-forward of ``[controller.zpetc]``.
"""
from __future__ import annotations

import dataclasses

from ..plant import ConditionedPlant
from ..spec import ControllerType, DriveSpec, PerActuator
from .dualstage import design_pid_dual
from .model import Controller, Design

__all__ = ["design", "Design", "Controller"]


def design(drive: DriveSpec, plants: PerActuator[ConditionedPlant]) -> Design:
    """The feedback of ``controller.type``, then the ZPET feed-forward if configured."""
    if drive.controller.type is ControllerType.PID:
        base = design_pid_dual(drive, plants)
    else:
        from .robustdual import design_robust_dual
        base = design_robust_dual(drive, plants)
    if drive.cases:
        from .cases import check_cases
        base = dataclasses.replace(base, cases=check_cases(base))
    if drive.controller.zpetc is None:
        return base
    from .feedforward import add_zpetc
    return add_zpetc(base, drive)
