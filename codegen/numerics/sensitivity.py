"""Stage 5c, numerics: how far the design moves when rounding moves, and how close each decision is.

The design is redone on the plant models perturbed by a few ulps
(:mod:`codegen.numerics.perturb`: what another CPU's BLAS kernel does to every
intermediate result), ``PERTURBATIONS`` times with fixed seeds, through the
realisation and the quantisation.  Then:

* **coefficient sensitivity**: for every op of the network, the largest change
  of its coefficients, relative to the largest of them (its input taps and its
  recursion taps, the latter with the implicit leading 1 of ``1 - sum a z^-d``,
  taken apart: a coefficient is as accurate as its polynomial, not as itself;
  a parallel branch's sections against the branch's largest numerator,
  ``Op.coef_ref``, the size they are quantised against);
  the largest over the ops is ``max_coefficient_sensitivity`` (target on the
  shipped drive: 1e-10);
* **decisions** (:mod:`codegen.numerics.decisions`): each design decision's
  measured error is the largest change of its value over the perturbed runs
  (at least the floor of 64 ulps of its scale), its margin its distance from
  its threshold in units of that error.  A margin below ``MARGIN_FACTOR`` (1e3)
  is refused by :func:`check`, naming the config field and both numbers; a
  decision taken in one run and not in another (a branch that flipped) is
  refused too;
* **quantisation**: each coefficient's distance from its rounding boundary
  against its measured spread, both in LSB; the closest is reported.  It is
  a conditioning figure, not a machine risk: every value that reaches a
  coefficient is computed by the deterministic route (IEEE-754 elementwise
  operations, ``math.fsum`` and 40-digit mpmath, :mod:`codegen.numerics.exact`;
  no BLAS or LAPACK), so the same config rounds the same way on every CPU and
  library (``make kernels`` checks it).  A ratio below 1 says that a change of
  the plant in its last digits would change the C (the full-rate learning's
  ZPETC coefficients move by LSBs), not that two machines would.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import DesignError
from ..fixedpoint.network import Network
from ..spec import DriveSpec
from .decisions import ERROR_FLOOR, MARGIN_FACTOR, Decision, DecisionLog
from .perturb import ULPS, perturbed_drive

__all__ = ["Numerics", "DecisionReport", "measure", "perturbed_drives", "coefficient_groups", "PERTURBATIONS"]

#: Perturbed designs the figures are measured over (seeds 0, 1, 2).
PERTURBATIONS = 3

@dataclass(frozen=True)
class DecisionReport:
    """One decision with its measured numerical error and margin."""

    what: str
    field: str
    kind: str
    value: float
    threshold: float
    error: float
    margin: float

    def as_json(self) -> dict:
        return {"what": self.what, "field": self.field, "value": self.value, "threshold": self.threshold,
                "error": self.error, "margin": _finite(self.margin)}


@dataclass(frozen=True)
class Numerics:
    """The measured figures (module doc)."""

    ulps: int
    perturbations: int
    max_coefficient_sensitivity: float
    worst_op: str
    sensitivity_by_op: dict[str, float]
    decisions: tuple[DecisionReport, ...]
    quantisation: tuple[DecisionReport, ...]
    flipped: tuple[str, ...]

    @property
    def closest(self) -> DecisionReport | None:
        return min(self.decisions, key=lambda d: d.margin, default=None)

    @property
    def closest_rounding(self) -> DecisionReport | None:
        return min(self.quantisation, key=lambda d: d.margin, default=None)

    def check(self) -> None:
        """Refuse a design whose decisions could flip on another machine.

        Raises
        ------
        DesignError
            Naming the decision's config field, its value, its threshold and its measured error.
        """
        if self.flipped:
            what = self.flipped[0]
            raise DesignError("controller", f"{what}: this decision is taken differently when the plant moves by "
                              f"{self.ulps} ulps; the design would differ between machines")
        worst = self.closest
        if worst is not None and worst.margin < MARGIN_FACTOR:
            raise DesignError(worst.field, f"{worst.what}: the value {worst.value:.12g} is {worst.margin:.3g} times its "
                              f"numerical error ({worst.error:.3g}) from the threshold {worst.threshold:.12g}, less than "
                              f"{MARGIN_FACTOR:g}: the design would differ between machines; change this setting")

    def as_json(self) -> dict:
        closest, rounding = self.closest, self.closest_rounding
        return {
            "ulps": self.ulps, "perturbations": self.perturbations,
            "max_coefficient_sensitivity": self.max_coefficient_sensitivity,
            "worst_op": self.worst_op,
            "sensitivity_by_op": {k: v for k, v in sorted(self.sensitivity_by_op.items())},
            "margin_factor": MARGIN_FACTOR,
            "closest_decision": closest.as_json() if closest else None,
            "decisions": [d.as_json() for d in self.decisions],
            "closest_rounding": None if rounding is None else {
                "what": rounding.what, "distance_lsb": abs(rounding.value - rounding.threshold),
                "spread_lsb": rounding.error, "ratio": _finite(rounding.margin)},
        }


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def coefficient_groups(net: Network) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """Each op's input taps, its recursion taps (with the leading 1 of its denominator), and the
    size its input taps are accurate relative to (``Op.coef_ref``, or their largest)."""
    out = {}
    for op in net.ops:
        own = [c for t, c in zip(op.taps, op.coefs) if t.signal == op.name]
        ins = np.array([c for t, c in zip(op.taps, op.coefs) if t.signal != op.name], dtype=float)
        ref = max(op.coef_ref, float(np.max(np.abs(ins))) if ins.size else 0.0)
        out[op.name] = (ins, np.array(([1.0] + own) if own else [], dtype=float), ref)
    return out


def _op_change(a: tuple[np.ndarray, np.ndarray, float], b: tuple[np.ndarray, np.ndarray, float]) -> float:
    worst = 0.0
    for x, y, ref in ((a[0], b[0], a[2]), (a[1], b[1], 1.0)):
        if x.shape != y.shape:
            return math.inf
        if x.size and ref > 0:
            worst = max(worst, float(np.max(np.abs(x - y)) / ref))
    return worst


def perturbed_drives(drive: DriveSpec) -> tuple[DriveSpec, ...]:
    """The ``PERTURBATIONS`` drives the design is redone on (seeds 0, 1, ...)."""
    return tuple(perturbed_drive(drive, seed) for seed in range(PERTURBATIONS))


def measure(network: Network, log: DecisionLog, runs: Sequence[tuple[Network, DecisionLog]]) -> Numerics:
    """The figures of the module doc for the design ``network`` (with its decision ``log``), from
    ``runs``: the network and the decisions of the design redone on each of
    :func:`perturbed_drives`."""
    nominal = coefficient_groups(network)
    keyed = log.keyed()
    change = {name: 0.0 for name in nominal}
    errors = {key: 0.0 for key in keyed}
    flipped: list[str] = []
    for net, other_log in runs:
        groups = coefficient_groups(net)
        for name, g in nominal.items():
            change[name] = max(change[name], _op_change(g, groups[name]) if name in groups else math.inf)
        other = other_log.keyed()
        for key, d in keyed.items():
            if key not in other:
                if d.kind == "design":
                    flipped.append(key)
                continue
            errors[key] = max(errors[key], abs(other[key].value - d.value))
        flipped += [key for key, d in other.items() if key not in keyed and d.kind == "design"]
    reports = [_report(d, errors[key]) for key, d in keyed.items()]
    worst_op = max(change, key=lambda k: change[k]) if change else ""
    return Numerics(ulps=ULPS, perturbations=len(runs),
                    max_coefficient_sensitivity=change.get(worst_op, 0.0), worst_op=worst_op,
                    sensitivity_by_op={k: v for k, v in change.items() if v > 0.0},
                    decisions=tuple(r for r in reports if r.kind == "design"),
                    quantisation=tuple(r for r in reports if r.kind == "quantisation"),
                    flipped=tuple(dict.fromkeys(flipped)))


def _report(d: Decision, measured: float) -> DecisionReport:
    error = max(measured, ERROR_FLOOR * d.scale) if d.kind == "design" else measured
    distance = abs(d.value - d.threshold)
    margin = distance / error if error > 0 else math.inf
    return DecisionReport(d.what, d.field, d.kind, d.value, d.threshold, error, margin)
