"""Design decisions taken on computed values, each with the margin that keeps it from flipping.

A design chooses at thresholds: a zero is outside the unit circle or not, a
loop is stable or not, a model order is resolvable or not, a phase margin
meets its floor or not.  Taken on a value computed in floating point, such a
choice is only as reliable as the value's distance from its threshold,
measured against the value's numerical error: another CPU's BLAS kernel moves
every intermediate by an ulp, and a value within its error of a threshold
picks another design there.

Every such choice is made through :func:`decide`, which returns the verdict
and records a :class:`Decision` in the log of the design being recorded
(:func:`recording`; outside one, nothing is recorded).  ``scale`` is the size
the value's error is relative to; the error is taken as ``ERROR_FLOOR *
scale`` until the sensitivity stage (:mod:`codegen.numerics.sensitivity`)
measures it, and a value closer to its threshold than ``MARGIN_FACTOR``
times that error is refused at once (:class:`~codegen.errors.DesignError`
naming the config field, the value and the threshold): servogen says so
rather than pick a design another machine would not.

The log is per design run (a context variable, set by :func:`recording` and
reset when it exits): it records, it never changes what a design does.
"""
from __future__ import annotations

import contextlib
import contextvars
import math
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from ..errors import DesignError

__all__ = ["Decision", "DecisionLog", "decide", "note", "recording", "ERROR_FLOOR", "MARGIN_FACTOR"]

#: The smallest numerical error assumed of any computed value, relative to its scale (64 ulps).
ERROR_FLOOR = 64 * float(np.finfo(float).eps)

#: How many times its numerical error a value must stay away from its threshold.
MARGIN_FACTOR = 1e3


@dataclass(frozen=True)
class Decision:
    """One threshold comparison: ``value`` against ``threshold`` for ``what`` (a stable key: the
    same decision has the same ``what`` in every run of the same design)."""

    what: str
    field: str
    value: float
    threshold: float
    scale: float
    #: ``"design"`` (a threshold that chooses the design: checked against MARGIN_FACTOR), or
    #: ``"quantisation"`` (a coefficient's rounding or a format's exponent: reported, item 3)
    kind: str = "design"

    @property
    def distance(self) -> float:
        return abs(self.value - self.threshold)

    def margin(self, error: float | None = None) -> float:
        """Distance to the threshold in units of the value's numerical error (``error``: measured,
        else the floor ``ERROR_FLOOR * scale``)."""
        err = max(error or 0.0, ERROR_FLOOR * self.scale)
        return self.distance / err if err > 0 else math.inf


@dataclass
class DecisionLog:
    """The decisions of one design run, in the order they were taken."""

    items: list[Decision] = field(default_factory=list)

    def keyed(self) -> dict[str, Decision]:
        """By ``what``, a repeated key numbered (``what #2``) in order of occurrence."""
        out: dict[str, Decision] = {}
        for d in self.items:
            key, n = d.what, 2
            while key in out:
                key, n = f"{d.what} #{n}", n + 1
            out[key] = d
        return out


_LOG: contextvars.ContextVar[DecisionLog | None] = contextvars.ContextVar("servogen_decisions", default=None)


@contextlib.contextmanager
def recording() -> Iterator[DecisionLog]:
    """Record the decisions taken inside the ``with`` block."""
    log = DecisionLog()
    token = _LOG.set(log)
    try:
        yield log
    finally:
        _LOG.reset(token)


def note(what: str, field: str, value: float, threshold: float, scale: float = 1.0) -> None:
    """Record a quantisation decision (a rounding, an exponent) without the margin check: its
    threshold is a rounding boundary, which some coefficient always lies near
    (:mod:`codegen.numerics.sensitivity` reports the closest against its measured spread)."""
    log = _LOG.get()
    if log is not None:
        log.items.append(Decision(what, field, float(value), float(threshold), abs(float(scale)), "quantisation"))


def decide(what: str, field: str, value: float, threshold: float, scale: float = 1.0,
           above: bool = True) -> bool:
    """``value > threshold`` (``above``) or ``value < threshold``, recorded, and refused when the
    value lies within ``MARGIN_FACTOR`` times its error floor of the threshold.

    Raises
    ------
    DesignError
        Naming ``field``, the value and the threshold, when the verdict could flip on rounding.
    """
    value, threshold, scale = float(value), float(threshold), abs(float(scale))
    d = Decision(what, field, value, threshold, scale)
    log = _LOG.get()
    if log is not None:
        log.items.append(d)
    if d.margin() < MARGIN_FACTOR:
        raise DesignError(field, f"{what}: the value {value:.17g} lies within {MARGIN_FACTOR:g} times its "
                          f"rounding error of the threshold {threshold:.17g}; the design would differ "
                          "between machines: change this setting")
    return value > threshold if above else value < threshold
