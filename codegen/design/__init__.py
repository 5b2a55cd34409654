"""Controller design: one module per method, one entry point.

``design(drive, plants)`` dispatches on ``drive.controller.type``, checks the feedback on the
``[robustness] cases`` (:mod:`.cases`) and adds the ZPET feed-forward of ``[controller.zpetc]``.
A newcomer's config (no ``[controller.notches]``, a ``bandwidth_hz``) is designed without notches
first, and with ``"auto"`` on both paths only if that design misses a floor.
"""
from __future__ import annotations

import dataclasses

from ..plant import ConditionedPlant
from ..errors import DesignError
from ..spec import AUTO_NOTCHES, NOTCHES_IF_NEEDED, ControllerType, DriveSpec, PerActuator
from .dualstage import design_pid_dual
from .model import Controller, Design

__all__ = ["design", "Design", "Controller"]


def design(drive: DriveSpec, plants: PerActuator[ConditionedPlant]) -> Design:
    """The feedback of ``controller.type``, then the ZPET feed-forward if configured (module doc)."""
    try:
        return _design(drive, plants)
    except DesignError:
        if NOTCHES_IF_NEEDED not in drive.controller.defaults:
            raise
    notched = dataclasses.replace(drive.controller, notches=PerActuator(AUTO_NOTCHES, AUTO_NOTCHES),
                                  defaults=tuple('controller.notches: "auto" on both paths (the loops miss their '
                                                 'floors without notches)' if why == NOTCHES_IF_NEEDED else why
                                                 for why in drive.controller.defaults))
    return _design(dataclasses.replace(drive, controller=notched), plants)


def _design(drive: DriveSpec, plants: PerActuator[ConditionedPlant]) -> Design:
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
