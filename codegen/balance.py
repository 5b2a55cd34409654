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

Accuracy.  A Hankel singular value computed from the Gramians of a
realisation carries an error of about ``eps ||Wc|| ||Wo|| / sigma_1``
(relative): on the lifted closed loops of the ZPET feed-forward
``||Wc|| ||Wo||`` is 3e4 times ``sigma_1^2``, and one pass gave them to 1e-6
only (and to 1e-8 with a diagonal scaling first), so that another BLAS
kernel moved the reduced model's zeros by 1e-7.  The method is therefore run
twice: the first pass balances the realisation approximately and drops the
states whose singular value is rounding (below ``MINIMAL_TOL`` of the
largest: uncontrollable or unobservable modes, so any input is accepted);
the second pass starts from a realisation whose Gramians are already nearly
equal and diagonal, and resolves the singular values to ~1e-12 (measured
across kernels).  Any non-singular transformation leaves the transfer
function alone, so the first pass's own errors cost nothing.

Used by :mod:`codegen.identify.reduce` (the thesis' high-order fits, continuous)
and :mod:`codegen.design.zpetc` (the closed loops it inverts, discrete).

:func:`balance_40` does the same square-root method in 40 digits (mpmath), one
pass: the controller-order reduction (:mod:`codegen.design.reduce`) balances a
DOB controller whose singular values span 1 to 1e-7, and balanced in double its
reduced model moved the ZPET sections downstream by 1.5e-9 per 4-ulp change of
the plants.  It costs about 0.6 s for 17 states here: too slow for the ZPETC's
lifted loops.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import mpmath as mp
import numpy as np
import scipy.linalg as sla

from .numerics import exact

__all__ = ["Balanced", "balance", "Balanced40", "balance_40", "MINIMAL_TOL", "MINIMAL_40", "RESOLVED"]

#: Hankel singular values below this fraction of the largest are rounding: their states are dropped.
MINIMAL_TOL = 1e-14

#: States whose singular value is below this fraction of the largest are truncated, not residualised.
#: Their balanced coordinates carry errors of about eps / sigma (relative), and residualisation
#: takes their couplings at full weight: residualised over the states down to 1e-10 of the
#: largest, the full-rate VCM loop's model moved by 5e-7 between BLAS kernels, and the lifted
#: one's by 8e-11 over those down to 1e-8; truncating below 1e-6 first (an error of at most
#: 2 sum(sigma), 5e-7 of the largest on the shipped drive, against the reduction's own 1e-2)
#: brought them to 1e-9 and 1e-11.
RESOLVED = 1e-6


class _Float:
    """numpy / scipy (LAPACK): continuous time (the identification's reductions)."""

    matmul = staticmethod(np.matmul)
    solve = staticmethod(np.linalg.solve)
    svd = staticmethod(np.linalg.svd)
    eigvals = staticmethod(np.linalg.eigvals)

    @staticmethod
    def sqrt_psd(m: np.ndarray) -> np.ndarray:
        w, v = np.linalg.eigh((m + m.T) / 2)
        return v * np.sqrt(np.clip(w, 0, None))

    @staticmethod
    def scaling(a: np.ndarray) -> np.ndarray:
        return sla.matrix_balance(a, permute=False, separate=True)[1][0]

    @staticmethod
    def lyap(a: np.ndarray, q: np.ndarray) -> np.ndarray:
        return sla.solve_continuous_lyapunov(a, -q)


class _Exact:
    """:mod:`codegen.numerics.exact`: the same digits on every machine (discrete time: the
    ZPETC's closed loops, whose model reaches the generated C)."""

    matmul = staticmethod(exact.matmul)
    solve = staticmethod(exact.solve)
    svd = staticmethod(exact.svd)
    eigvals = staticmethod(exact.eigvals)
    sqrt_psd = staticmethod(exact.sqrt_psd)
    scaling = staticmethod(exact.power_of_two_scaling)
    lyap = staticmethod(exact.lyap_discrete)


def _frobenius2(m: np.ndarray) -> float:
    return math.fsum((np.asarray(m, dtype=float) ** 2).ravel().tolist())


@dataclass(frozen=True)
class Balanced:
    """A balanced realisation ``(a, b, c, d)`` and its Hankel singular values (descending).

    ``states_in`` is the order of the realisation given to :func:`balance`; the balanced one
    keeps the states whose singular value is above ``MINIMAL_TOL`` of the largest (its order
    is the system's minimal order, to rounding).  ``dropped_max`` is the largest singular value
    dropped, relative to the largest (0 if none).
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    hankel: np.ndarray
    discrete: bool
    states_in: int = 0
    dropped_max: float = 0.0

    @property
    def order(self) -> int:
        return int(self.a.shape[0])

    def bound(self, order: int) -> float:
        """The H-infinity error bound of keeping ``order`` states: 2 * sum of the others."""
        return float(2.0 * np.sum(self.hankel[order:]))

    def truncated(self, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        r = int(order)
        return self.a[:r, :r], self.b[:r], self.c[:, :r], self.d

    def resolved(self) -> int:
        """How many states have balanced coordinates that double precision resolves: those whose
        singular value is above ``RESOLVED`` of the largest (module doc)."""
        return int(np.sum(self.hankel > RESOLVED * self.hankel[0]))

    def residualised(self, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The first ``order`` states, the other resolved ones at their steady state (``x2 = A22 x2
        + ...`` with x2 constant in discrete time, ``dx2/dt = 0`` in continuous): the DC gain is kept
        to within ``2 sum`` of the unresolved singular values, which are truncated first."""
        ops = _Exact if self.discrete else _Float
        r, m = int(order), max(self.resolved(), int(order))
        a11, a12, a21, a22 = self.a[:r, :r], self.a[:r, r:m], self.a[r:m, :r], self.a[r:m, r:m]
        b1, b2, c1, c2 = self.b[:r], self.b[r:m], self.c[:, :r], self.c[:, r:m]
        if m == r:
            return a11, b1, c1, self.d
        m22 = (np.eye(len(a22)) - a22) if self.discrete else -a22
        x21, x2b = ops.solve(m22, a21), ops.solve(m22, b2)
        return (a11 + ops.matmul(a12, x21), b1 + ops.matmul(a12, x2b), c1 + ops.matmul(c2, x21),
                self.d + ops.matmul(c2, x2b))


def _square_root_pass(a, b, c, ops, tol: float,
                      floor_factor: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """One square-root balancing keeping the singular values above ``tol`` (relative to the
    largest): ``(T, Ti)``, every singular value, and the Gramians' resolution floor
    ``eps ||Wc|| ||Wo|| / sigma_1^2`` (Frobenius norms; below it the singular values are rounding)."""
    lc = ops.sqrt_psd(ops.lyap(a, ops.matmul(b, b.T)))
    lo = ops.sqrt_psd(ops.lyap(a.T, ops.matmul(c.T, c)))
    u, s, vt = ops.svd(ops.matmul(lo.T, lc))
    if s[0] <= 0.0:
        raise ValueError("the model has no controllable and observable state")
    floor = float(np.finfo(float).eps) * _frobenius2(lc) * _frobenius2(lo) / s[0] ** 2
    keep = s > s[0] * max(tol, floor_factor * floor)
    sr = 1.0 / np.sqrt(s[keep])          # correctly rounded (a power goes through the C library's pow)
    return ops.matmul(lc, vt[keep].T) * sr, ops.matmul(sr[:, None] * u[:, keep].T, lo.T), s, floor


def balance(a, b, c, d, discrete: bool, keep_above: float = MINIMAL_TOL, floor_factor: float = 1.0) -> Balanced:
    """The balanced realisation of a stable (A, B, C, D), its states with Hankel singular values
    below ``keep_above`` of the largest truncated (by default its uncontrollable and unobservable
    ones, to rounding): two square-root passes (module doc).  Discrete time runs on
    :mod:`codegen.numerics.exact`'s kernels (its result reaches the generated C), continuous on
    LAPACK.

    A ``keep_above`` well above rounding (the ZPETC's ``RESOLVED``) makes the result independent
    of the rounding: every state kept is resolved, and which are kept is a decision with margin
    (recorded for the two singular values around the cut).  ``floor_factor`` raises the cut to that
    many times the Gramians' resolution floor where that is higher (the whole-loop inverse: the
    floor of the full-rate loops, 4e-11 to 9e-11, lies above the 1e-10 that suits the lifted ones).

    Raises
    ------
    ValueError
        When the model is not stable (no Gramians).
    """
    ops = _Exact if discrete else _Float
    a, b, c, d = (np.atleast_2d(np.asarray(x, float)) for x in (a, b, c, d))
    b = b.reshape(a.shape[0], -1)
    c = c.reshape(-1, a.shape[0])
    n = a.shape[0]
    eig = np.linalg.eigvals(a)      # a check only: the kernels below fail on an unstable A anyway
    if (np.max(np.abs(eig)) >= 1.0) if discrete else (np.max(eig.real) >= 0):
        raise ValueError("balanced reduction needs a stable model: reflect the unstable modes first")
    # A diagonal (power-of-two, so exact) scaling first: the realisations given here mix states
    # of very different size (a plant in metres beside a controller's sections).
    scale = ops.scaling(a)
    a, b, c = a * scale[None, :] / scale[:, None], b / scale[:, None], c * scale[None, :]
    # Pass 1: states below what these Gramians resolve are dropped (their singular values, and
    # so their balanced coordinates, are rounding: kept, they can even come out unstable).
    t, ti, s1, floor = _square_root_pass(a, b, c, ops, keep_above, floor_factor)
    cut = max(keep_above, floor_factor * floor)
    if keep_above > MINIMAL_TOL:
        from .numerics import decide
        rel = s1 / s1[0]
        kept = int(np.sum(rel > cut))
        against = f"{keep_above:g}" if floor_factor == 1.0 else f"max({keep_above:g}, {floor_factor:g} x the floor)"
        for i in (kept - 1, kept):
            if 0 <= i < len(rel):
                decide(f"balanced truncation: Hankel singular value {i + 1}, relative to the largest, against "
                       f"{against}", "controller.zpetc", float(rel[i]), cut, scale=1.0)
    a, b, c = ops.matmul(ops.matmul(ti, a), t), ops.matmul(ti, b), ops.matmul(c, t)
    t, ti, s, _floor = _square_root_pass(a, b, c, ops, MINIMAL_TOL)
    keep = s > s[0] * MINIMAL_TOL
    dropped = [v for v in s1 / s1[0] if v <= cut] + [v for v in s[~keep] / s[0]]
    return Balanced(ops.matmul(ops.matmul(ti, a), t), ops.matmul(ti, b), ops.matmul(c, t), d, s[keep], discrete,
                    states_in=n, dropped_max=float(max(dropped, default=0.0)))


# --------------------------------------------------------------------------- in 40 digits
#: Hankel singular values below this fraction of the largest are the rounding of the given (double)
#: realisation: states uncontrollable or unobservable but for it (the shipped DOB's 12th is 3.5e-23,
#: its 11th 2.6e-7), dropped before anything is decided.
MINIMAL_40 = mp.mpf("1e-14")


def _lyap_mp(a, q):
    """``X = A X A' + Q`` by Smith's doubling, in the working precision."""
    x, ak = q.copy(), a.copy()
    for _ in range(200):
        term = ak * x * ak.T
        x += term
        if mp.mnorm(term, 1) <= mp.mpf(10) ** (-exact.DPS - 5) * mp.mnorm(x, 1):
            return (x + x.T) / 2
        ak = ak * ak
    raise ArithmeticError("the Gramian's doubling did not converge")


def _sqrt_psd_mp(w):
    """``L`` with ``L L' = W`` for a symmetric positive semi-definite W (its eigen-decomposition)."""
    e, q = mp.eigsy(w)
    n = w.rows
    return q * mp.diag([mp.sqrt(max(e[i], 0)) for i in range(n)])


@dataclass(frozen=True)
class Balanced40:
    """A balanced realisation in 40 digits (mpmath matrices) and its Hankel singular values,
    relative to the largest."""

    a: object
    b: object
    c: object
    d: object
    hankel: tuple

    @property
    def order(self) -> int:
        return self.a.rows

    def residualised(self, r: int) -> tuple[np.ndarray, ...]:
        """The first ``r`` states with the others at their steady state (DC gain kept), rounded once."""
        with mp.workdps(exact.DPS):
            n = self.order
            a11, a12 = self.a[:r, :r], self.a[:r, r:n]
            a21, a22 = self.a[r:n, :r], self.a[r:n, r:n]
            b1, b2, c1, c2 = self.b[:r, :], self.b[r:n, :], self.c[:, :r], self.c[:, r:n]
            if r < n:
                m22 = mp.inverse(mp.eye(n - r) - a22)
                x21, x2b = m22 * a21, m22 * b2
                a11, b1, d = a11 + a12 * x21, b1 + a12 * x2b, self.d + c2 * x2b
                c1 = c1 + c2 * x21
            else:
                d = self.d
            return tuple(np.array(m.tolist(), dtype=float) for m in (a11, b1, c1, d))


def balance_40(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> "Balanced40":
    """The square-root balanced realisation of a stable discrete (A, B, C, D) in 40 digits (Smith's
    doubling for the Gramians, symmetric eigen-decompositions for their square roots, mpmath's SVD),
    its states with singular values below ``MINIMAL_40`` of the largest dropped: one pass, no
    resolution floor to work around (module doc).  For the controller-order reduction
    (:mod:`codegen.design.reduce`): 17 states take about 0.6 s here, so not for the ZPETC's loops."""
    with mp.workdps(exact.DPS):
        am, bm, cm, dm = (mp.matrix(np.atleast_2d(x).tolist()) for x in (a, b, c, d))
        lc = _sqrt_psd_mp(_lyap_mp(am, bm * bm.T))
        lo = _sqrt_psd_mp(_lyap_mp(am.T, cm.T * cm))
        u, s, vt = mp.svd_r(lo.T * lc)
        order = sorted(range(len(s)), key=lambda i: -s[i])
        keep = [i for i in order if s[i] > MINIMAL_40 * s[order[0]]]
        n, k = am.rows, len(keep)
        t, ti = mp.zeros(n, k), mp.zeros(k, n)
        for j, i in enumerate(keep):
            scale = 1 / mp.sqrt(s[i])
            for row in range(n):
                t[row, j] = mp.fsum(lc[row, m] * vt[i, m] for m in range(n)) * scale
                ti[j, row] = mp.fsum(u[m, i] * lo[row, m] for m in range(n)) * scale
        return Balanced40(ti * am * t, ti * bm, cm * t, dm, tuple(float(s[i] / s[keep[0]]) for i in keep))
