"""Balanced realisations, for model reduction (continuous and discrete time).

Square-root method: with Gramians ``Wc = Lc Lc'`` and ``Wo = Lo Lo'`` (the
continuous or discrete Lyapunov equations), the SVD ``Lo' Lc = U S V'``
gives the Hankel singular values S and the balancing transformation
``T = Lc V S^-1/2``, ``Ti = S^-1/2 U' Lo'`` (``Ti A T`` balanced).  Keeping
the first r states of the balanced realisation, either by truncation or by
residualisation (singular perturbation: the discarded states at their steady
state), leaves an H-infinity error of at most ``2 * sum(S[r:])`` (Enns;
Glover; Al-Saggaf and Franklin for discrete time).  Residualisation also
keeps the DC gain exactly, which the ZPET inverse needs (its ``DC gain 1``,
Eq. 21).

Used by :mod:`codegen.identify.reduce` (the thesis' high-order fits, continuous)
and :mod:`codegen.design.zpetc` (the closed loops it inverts, discrete).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

__all__ = ["Balanced", "balance"]


def _sqrt_psd(m: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh((m + m.T) / 2)
    return v * np.sqrt(np.clip(w, 0, None))


@dataclass(frozen=True)
class Balanced:
    """A balanced realisation ``(a, b, c, d)`` and its Hankel singular values (descending)."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    hankel: np.ndarray
    discrete: bool

    def bound(self, order: int) -> float:
        """The H-infinity error bound of keeping ``order`` states: 2 * sum of the others."""
        return float(2.0 * np.sum(self.hankel[order:]))

    def truncated(self, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        r = int(order)
        return self.a[:r, :r], self.b[:r], self.c[:, :r], self.d

    def residualised(self, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The first ``order`` states, the others at their steady state (``x2 = A22 x2 + ...`` with
        x2 constant in discrete time, ``dx2/dt = 0`` in continuous): the DC gain is kept exactly."""
        r = int(order)
        a11, a12, a21, a22 = self.a[:r, :r], self.a[:r, r:], self.a[r:, :r], self.a[r:, r:]
        b1, b2, c1, c2 = self.b[:r], self.b[r:], self.c[:, :r], self.c[:, r:]
        m = (np.eye(len(a22)) - a22) if self.discrete else -a22
        x21, x2b = np.linalg.solve(m, a21), np.linalg.solve(m, b2)
        return a11 + a12 @ x21, b1 + a12 @ x2b, c1 + c2 @ x21, self.d + c2 @ x2b


def balance(a, b, c, d, discrete: bool) -> Balanced:
    """The balanced realisation of a stable (A, B, C, D).

    Raises
    ------
    ValueError
        When the model is not stable (no Gramians).
    """
    a, b, c, d = (np.atleast_2d(np.asarray(x, float)) for x in (a, b, c, d))
    b = b.reshape(a.shape[0], -1)
    c = c.reshape(-1, a.shape[0])
    eig = np.linalg.eigvals(a)
    if (np.max(np.abs(eig)) >= 1.0) if discrete else (np.max(eig.real) >= 0):
        raise ValueError("balanced reduction needs a stable model: reflect the unstable modes first")
    lyap = sla.solve_discrete_lyapunov if discrete else (lambda m, q: sla.solve_continuous_lyapunov(m, -q))
    # A cascade of sections with poles near z = 1 has Gramians of condition 1e22 or more, and their
    # Hankel singular values come out 0.1% wrong.  A diagonal state scaling that equalises the two
    # Gramians' diagonals (which leaves the singular values alone) brings that to 1e17 and 8 digits.
    for _ in range(2):
        dc, do = np.abs(np.diag(lyap(a, b @ b.T))), np.abs(np.diag(lyap(a.T, c.T @ c)))
        scale = np.where((dc > 0) & (do > 0), (do / np.where(dc > 0, dc, 1.0)) ** 0.25, 1.0)
        a, b, c = scale[:, None] * a / scale[None, :], scale[:, None] * b, c / scale[None, :]
    lc, lo = _sqrt_psd(lyap(a, b @ b.T)), _sqrt_psd(lyap(a.T, c.T @ c))
    u, s, vt = np.linalg.svd(lo.T @ lc)
    keep = s > s[0] * 1e-14            # the rest are unobservable or uncontrollable to rounding
    sr = s[keep] ** -0.5
    t = lc @ vt[keep].T * sr
    ti = (sr[:, None] * u[:, keep].T) @ lo.T
    return Balanced(ti @ a @ t, ti @ b, c @ t, d, s, discrete)
