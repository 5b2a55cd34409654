"""What a design stage produces: the controller the ISR runs, and its figures."""
from __future__ import annotations

import warnings
from typing import TYPE_CHECKING
from dataclasses import dataclass, field

import control as ct
import numpy as np

from ..plant import ConditionedPlant
from ..spec import ACTUATORS, DriveSpec, PerActuator
from .blocks import ControllerBlock, DiscreteBlock
from .loops import LoopMargins

if TYPE_CHECKING:
    from .learning import Memory

__all__ = ["Controller", "Design"]


@dataclass(frozen=True)
class Controller:
    """A discrete controller as a signal-flow graph, in ISR order.

    ``blocks`` each read one signal and add into another.  The ISR inputs are
    ``error`` and ``reference``; an actuator command is the sum of the blocks
    writing ``vcm`` / ``pzt``; any other signal is a sum: ``sums`` lists each
    with the ISR inputs passed into it unchanged, or negated (``-name``: the
    2DOF's model-following error ``fb_error = error + model(reference)``, at the
    learning's rate ``error + model(reference) - reference``).
    ``memories`` are the one-revolution memories of the repetitive ZPET
    feed-forward (:mod:`codegen.design.learning`): each reads a block's output
    and adds into a sum; they are not linear time-invariant blocks (their
    clamp is part of them), so :meth:`mimo_ss` refuses a controller with one.
    """

    blocks: tuple[DiscreteBlock, ...]
    sums: tuple[tuple[str, tuple[str, ...]], ...] = ()
    memories: tuple["Memory", ...] = ()

    @property
    def uses_reference(self) -> bool:
        return any(b.input == "reference" for b in self.blocks) or \
            any(q.lstrip("-") == "reference" for _, p in self.sums for q in p)

    def block(self, name: str) -> DiscreteBlock:
        return next(b for b in self.blocks if b.name == name)

    def mimo_ss(self) -> ct.StateSpace:
        """The whole controller as one state space, inputs (error, reference) in m,
        outputs (vcm, pzt) in actuator units (python-control ``interconnect``)."""
        if self.memories:
            raise ValueError("a controller with a one-revolution memory has no finite LTI state space")
        if any(b.read_phase is not None for b in self.blocks):
            raise ValueError("a controller with a block at a lower rate, read interpolated, is not LTI")
        dt = 1.0 / self.blocks[0].fs_hz
        systems = []
        writers: dict[str, list[str]] = {a: [] for a in ACTUATORS}
        for name, passthrough in self.sums:
            writers[name] = list(passthrough)
        for b in self.blocks:
            sys = b.ss()
            systems.append(ct.ss(sys.A, sys.B, sys.C, sys.D, dt=dt, inputs=[b.input], outputs=[f"{b.name}_out"],
                                 name=b.name))
            writers[b.output].append(f"{b.name}_out")
        for signal, terms in writers.items():
            if terms:
                systems.append(ct.summing_junction(inputs=terms, output=signal, dt=dt, name=f"sum_{signal}"))
        inputs = ["error"] + (["reference"] if self.uses_reference else [])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            total = ct.interconnect(systems, inplist=inputs, outlist=list(ACTUATORS), dt=dt)
        a, b_, c, d = (np.asarray(x, dtype=float) for x in (total.A, total.B, total.C, total.D))
        if not self.uses_reference:
            b_ = np.hstack([b_, np.zeros((b_.shape[0], 1))])
            d = np.hstack([d, np.zeros((d.shape[0], 1))])
        return ct.ss(a, b_, c, d, dt=dt)

    def feedback(self, actuator: str) -> DiscreteBlock:
        """The block that closes the loop through ``actuator`` (reads the error or a sum)."""
        if actuator not in ACTUATORS:
            raise KeyError(actuator)
        return next(b for b in self.blocks if b.output == actuator and b.input != "reference")


@dataclass(frozen=True)
class Design:
    """A designed controller with its loop figures.

    ``loops`` holds the margins of the ``vcm``, ``pzt`` and ``dual`` open
    loops; ``handoff_hz`` is the highest frequency where ``|Cv Pv| = |Cm Pm|``
    (``handoff_crossings_hz`` every one: a resonant PZT path can cross more than once).
    ``continuous`` keeps the continuous blocks a discretised design came from
    (the PID); ``robust`` the checks of thesis Eq. 8-13 and ``comparisons``
    the float controllers ``verify`` runs beside the fixed-point one;
    ``zpetc`` the feed-forward's figures (paths, preview, convergence); ``notches`` per actuator
    the notches of its feedback, as placed (:mod:`codegen.design.notch`); ``cases`` the loops on
    each ``[robustness] cases`` plant (:mod:`codegen.design.cases`).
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
    handoff_crossings_hz: tuple[float, ...] = ()
    zpetc: dict | None = None
    notches: dict = field(default_factory=dict)
    cases: tuple[dict, ...] = ()
