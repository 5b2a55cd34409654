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
        try:
            return _design(drive, plants)
        except DesignError:
            if NOTCHES_IF_NEEDED not in drive.controller.defaults:
                raise
        notched = dataclasses.replace(drive.controller, notches=PerActuator(AUTO_NOTCHES, AUTO_NOTCHES),
                                      defaults=tuple('controller.notches: "auto" on both paths (the loops miss '
                                                     'their floors without notches)' if why == NOTCHES_IF_NEEDED
                                                     else why for why in drive.controller.defaults))
        return _design(dataclasses.replace(drive, controller=notched), plants)
    except DesignError as err:
        raise _derived(err, drive) from None


def _derived(err: DesignError, drive: DriveSpec) -> DesignError:
    """``err``, saying so when the field it names is in a table the config left out: a newcomer
    never wrote ``controller.robust.vcm.observer_poles``, and needs to know that it came from
    ``controller.bandwidth_hz``, where the rule is listed, and what to change."""
    tables = [why.split(":", 1)[0] for why in drive.controller.defaults if why != NOTCHES_IF_NEEDED]
    table = next((t for t in tables if err.field == t or err.field.startswith(t + ".")), None)
    if table is None or drive.controller.bandwidth_hz is None:
        return err
    return DesignError(err.field, f"{err.reason} (from [{table}], which the config leaves out: derived "
                                  f"from controller.bandwidth_hz = {drive.controller.bandwidth_hz:g}, the rules "
                                  f"in README \"A newcomer's config\"; give the table to choose it, or another "
                                  "bandwidth_hz)")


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
