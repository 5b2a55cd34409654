"""What a design stage produces: the controller the ISR runs, and its figures."""
from __future__ import annotations

from dataclasses import dataclass, field

from ..plant import ConditionedPlant
from ..spec import ACTUATORS, DriveSpec, PerActuator
from .blocks import ControllerBlock, DiscreteBlock
from .loops import LoopMargins

__all__ = ["Controller", "Design"]


@dataclass(frozen=True)
class Controller:
    """A discrete controller as a signal-flow graph, in ISR order.

    ``blocks`` each read one signal and add into another.  The ISR inputs are
    ``error`` and ``reference``; an actuator command is the sum of the blocks
    writing ``vcm`` / ``pzt``; any other signal is a sum: ``sums`` lists each
    with the ISR inputs passed into it unchanged (e.g. the 2DOF's
    model-following error ``fb_error = error + model(reference)``).
    """

    blocks: tuple[DiscreteBlock, ...]
    sums: tuple[tuple[str, tuple[str, ...]], ...] = ()

    @property
    def uses_reference(self) -> bool:
        return any(b.input == "reference" for b in self.blocks) or \
            any("reference" in p for _, p in self.sums)

    def block(self, name: str) -> DiscreteBlock:
        return next(b for b in self.blocks if b.name == name)

    def feedback(self, actuator: str) -> DiscreteBlock:
        """The block that closes the loop through ``actuator`` (reads the error or a sum)."""
        if actuator not in ACTUATORS:
            raise KeyError(actuator)
        return next(b for b in self.blocks if b.output == actuator and b.input != "reference")


@dataclass(frozen=True)
class Design:
    """A designed controller with its loop figures.

    ``loops`` holds the margins of the ``vcm``, ``pzt`` and ``dual`` open
    loops; ``handoff_hz`` is the highest frequency where ``|Cv Pv| = |Cm Pm|``.
    ``continuous`` keeps the continuous blocks a discretised design came from
    (the PID); ``robust`` the checks of thesis Eq. 8-13 and ``comparisons``
    the float controllers ``verify`` runs beside the fixed-point one.
    """

    drive: DriveSpec
    plants: PerActuator[ConditionedPlant]
    controller: Controller
    loops: dict[str, LoopMargins]
    handoff_hz: float
    sensitivity_db_at_100_rad_s: float
    continuous: tuple[ControllerBlock, ...] = ()
    robust: dict | None = None
    comparisons: dict[str, Controller] = field(default_factory=dict)
    thesis_table: tuple[tuple[str, str, str], ...] = ()
