"""Model reduction by balanced truncation, and the unstable-mode check (thesis §6.3).

The thesis fits a 9th-order VCM and a 14th-order PZT and then controls with
4th-order models.  Their printed polynomials (coefficients 1e-80 to 1e-6)
never become a state space here: poles and zeros are taken in the
frequency-scaled variable and realised in modal form (``codegen.plant``), and
the Gramians are those of that realisation.

Balanced truncation (square-root method, :mod:`codegen.balance`): the first r
states of the balanced realisation.  The H-infinity error of the truncation
is at most ``2 * sum(S[r:])`` (Enns, Glover): the bound is reported and a
test checks it.

A fitted model can have unstable poles (the thesis' 14th-order PZT has a pair
near 10.45 kHz, a fitting artefact).  :func:`reflect_unstable` mirrors them
into the left half plane, which keeps the magnitude response, and reports
what it changed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..balance import balance
from ..plant import _modal_realisation, _pair_conjugates
from .model import Identified

__all__ = ["Reduced", "balanced_truncation", "reflect_unstable", "modal_ss", "reduced_identified"]


@dataclass(frozen=True)
class Reduced:
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    hankel: np.ndarray       # every Hankel singular value of the full model
    bound: float             # 2 * sum of the discarded ones

    def response(self, w: np.ndarray) -> np.ndarray:
        n = self.a.shape[0]
        return np.array([(self.c @ np.linalg.solve(1j * wk * np.eye(n) - self.a, self.b)).item() + self.d.item()
                         for wk in np.asarray(w, float)])


def modal_ss(zeros: np.ndarray, poles: np.ndarray, gain: float):
    """A well-conditioned real (A, B, C, D) of gain * prod(s - z) / prod(s - p)."""
    return _modal_realisation(np.asarray(zeros, complex), _pair_conjugates(np.asarray(poles, complex)), gain)


def balanced_truncation(a, b, c, d, order: int) -> Reduced:
    bal = balance(a, b, c, d, discrete=False)
    ar, br, cr, dr = bal.truncated(order)
    return Reduced(ar, br, cr, dr, bal.hankel, bal.bound(order))


def reflect_unstable(poles: np.ndarray) -> tuple[np.ndarray, list[dict]]:
    """Poles with Re > 0 mirrored to -Re (same magnitude response up to an all-pass); what changed."""
    out = np.array(poles, complex)
    changed = []
    for i, p in enumerate(out):
        if p.real > 0:
            out[i] = complex(-p.real, p.imag)
            if p.imag >= 0:
                changed.append({"pole": [float(p.real), float(p.imag)], "frequency_hz": float(abs(p) / (2 * np.pi)),
                                "reflected_to": [float(-p.real), float(p.imag)]})
    return out, changed


def reduced_identified(red: Reduced, base: Identified, method: str) -> Identified:
    """The reduced state space as num/den (descending s), from its poles, zeros and high-frequency gain."""
    from ..lti import invariant_zeros
    poles = np.linalg.eigvals(red.a)
    zeros = invariant_zeros(red.a, red.b, red.c, red.d)
    w = np.abs(poles).min() * 0.1
    probe = red.response(np.array([w]))[0]
    shape = np.prod(1j * w - zeros) / np.prod(1j * w - poles)
    k = float((probe / shape).real)
    num, den = k * np.real(np.poly(zeros)), np.real(np.poly(poles))
    return Identified(base.kind, method, num, den, base.fit_percent, base.notes, dict(base.extra))
