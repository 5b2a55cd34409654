"""Order reduction of a robust feedback block, judged by the closed loops it sits in.

The DOB controller of Eq. 5, ``C1 = X/Y + H0 (z / (z - 1))^k``, carries the
central controller's poles (the plant's order plus the delay), H0's (the
Q-filter's, the placed feedback poles', N's inverted zeros) and k integrators:
19 states for the shipped 4th-order VCM, 10 sections and 2 accumulators, most of
the ISR.  Many of them are nearly cancelled: the stable part's Hankel singular
values fall by 1e-5 after 8 of its 17 states and the rest are nearly
uncontrollable or unobservable.

What is reduced, and how.  The block's stable branches (their sum, a stable
system) are balanced by the square-root method (Smith's doubling for the
Gramians, symmetric eigen-decompositions for their square roots, an SVD) in
40-digit arithmetic (mpmath), and *residualised* to ``r`` states: the discarded
states held at their steady state, which keeps the stable part's DC gain (its
low-frequency gain sets ``|S|`` below crossover together with the integrators).
The integrator chain is kept exactly as designed: ``1 - g N_r`` has its k zeros
at z = 1 only through those residues (Eq. 6), and the fixed-point stage gives
them exact accumulators.  The reduced stable part is realised in parallel form
(40-digit eigenvectors, :func:`codegen.lti.exact_pole_residue`), one section per
real pole or pair.  Why 40 digits: the Hankel singular values span 1 to 1e-7 of
the largest, and balanced coordinates computed in double carry errors of about
eps / sigma; balanced in double (:func:`codegen.balance.balance`) the reduced
controller moved the ZPET blocks downstream by 1.5e-9 (relative) when the plants
moved by 4 ulps on the wide example, 24 times what the full controller did
(6.3e-11); in 40 digits the shipped drive's worst is 2.3e-11 (what remains on
the wide example, 7.8e-10, is the ZPET's own double-precision balancing of the
loops it inverts: README).  The Gramians of 17 states take about 0.5 s.

Which order.  The error ``dC = C - C_r`` is stable (same integrators), so the
reduced loop is ``L + dC P z^-d`` and, by the small-gain theorem, stays stable
while ``|dC P z^-d / (1 + L)| < 1`` at every frequency.  The *loop-weighted
error*

    rho = max over w and over the loops the block closes (alone, dual) of |dC P z^-d / (1 + L)|

is how far the reduction moves each closed loop, relative (``S_r = S / (1 + dC P z^-d S)``):
``rho <= 0.1`` keeps every sensitivity within -0.8/+0.9 dB of the design's.  ``"auto"``
takes the lowest order with ``rho <= tolerance``; the full block when none has.
Unweighted balancing rather than a frequency-weighted (Enns) one: the weight
``P / (1 + L)`` of the dual loop has some 30 states, whose Gramians in
machine-independent arithmetic cost seconds a design, and the unweighted
reduction already reaches ``rho`` = 0.090 with 6 of 17 states on the shipped
drive (measured: 3, 4 and 5 states give 1.20, 1.21 and 1.18).  The design then checks
the reduced block like any other: margins, the robust sweep, |S(j100)|.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import control as ct
import mpmath as mp
import numpy as np

from ..errors import DesignError
from ..lti import exact_pole_residue
from ..numerics import decide, exact
from ..plant import ConditionedPlant
from ..spec import ReductionSpec
from .blocks import Branch, DiscreteBlock, IntegratorChain

__all__ = ["reduce_block", "loop_weighted_error", "tracking_error"]

Path = tuple[DiscreteBlock, ConditionedPlant]


def _stable_part(block: DiscreteBlock) -> tuple[np.ndarray, ...]:
    dt = 1.0 / block.fs_hz
    total = None
    for b in block.branches:
        if isinstance(b, Branch):
            sys = b.ss(dt)
            total = sys if total is None else ct.parallel(total, sys)
    assert total is not None
    return tuple(np.asarray(m, dtype=float) for m in (total.A, total.B, total.C, total.D))


def loop_weighted_error(full: DiscreteBlock, reduced: DiscreteBlock, plant: ConditionedPlant,
                        loops: Sequence[Sequence[Path]], delay: int, grid: np.ndarray) -> tuple[float, float]:
    """``rho`` (module doc) and the frequency (Hz) where it peaks: ``full`` and ``reduced`` drive
    ``plant``; each of ``loops`` lists the other paths closed with it (``[]`` for the block alone)."""
    fs = plant.fs_hz
    p = plant.dresponse(grid) * np.exp(-1j * grid * delay / fs)
    c = full.response(grid)
    dc = (c - reduced.response(grid)) * p
    worst, at = 0.0, 0.0
    for others in loops:
        loop = c * p + sum((b.response(grid) * q.dresponse(grid) * np.exp(-1j * grid * delay / fs)
                            for b, q in others), np.zeros(grid.shape, dtype=complex))
        e = np.abs(dc / (1.0 + loop))
        i = int(np.argmax(e))
        if e[i] > worst:
            worst, at = float(e[i]), float(grid[i] / (2 * np.pi))
    return worst, at


def tracking_error(full: DiscreteBlock, reduced: DiscreteBlock, plant: ConditionedPlant, loop: Sequence[Path],
                   delay: int, grid: np.ndarray) -> tuple[float, float]:
    """A feed-forward's reduction seen at the output: ``max |dF P z^-d / (1 + L)|`` (the change of
    the reference response, per unit of reference), ``L`` the sum of ``loop``'s paths, and where
    it peaks (Hz)."""
    fs = plant.fs_hz
    lag = np.exp(-1j * grid * delay / fs)
    loop_gain = sum((b.response(grid) * q.dresponse(grid) * lag for b, q in loop), np.zeros(grid.shape, dtype=complex))
    e = np.abs((full.response(grid) - reduced.response(grid)) * plant.dresponse(grid) * lag / (1.0 + loop_gain))
    i = int(np.argmax(e))
    return float(e[i]), float(grid[i] / (2 * np.pi))


#: Hankel singular values below this fraction of the largest are the rounding of the given (double)
#: realisation: states uncontrollable or unobservable but for it (the shipped DOB's 12th is 3.5e-23,
#: its 11th 2.6e-7), dropped before anything is decided.
MINIMAL = mp.mpf("1e-14")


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


@dataclasses.dataclass(frozen=True)
class _Balanced:
    """A balanced realisation in 40 digits (mpmath matrices) and its Hankel singular values."""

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


def _balanced(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> _Balanced:
    """The square-root balanced realisation of a stable discrete (A, B, C, D), its states with
    singular values below ``MINIMAL`` of the largest dropped (module doc)."""
    with mp.workdps(exact.DPS):
        am, bm, cm, dm = (mp.matrix(np.atleast_2d(x).tolist()) for x in (a, b, c, d))
        lc = _sqrt_psd_mp(_lyap_mp(am, bm * bm.T))
        lo = _sqrt_psd_mp(_lyap_mp(am.T, cm.T * cm))
        u, s, vt = mp.svd_r(lo.T * lc)
        order = sorted(range(len(s)), key=lambda i: -s[i])
        keep = [i for i in order if s[i] > MINIMAL * s[order[0]]]
        n, k = am.rows, len(keep)
        t, ti = mp.zeros(n, k), mp.zeros(k, n)
        for j, i in enumerate(keep):
            scale = 1 / mp.sqrt(s[i])
            for row in range(n):
                t[row, j] = mp.fsum(lc[row, m] * vt[i, m] for m in range(n)) * scale
                ti[j, row] = mp.fsum(u[m, i] * lo[row, m] for m in range(n)) * scale
        return _Balanced(ti * am * t, ti * bm, cm * t, dm, tuple(float(s[i] / s[keep[0]]) for i in keep))


def reduce_block(block: DiscreteBlock, error: Callable[[DiscreteBlock], tuple[float, float]], spec: ReductionSpec,
                 field: str) -> tuple[DiscreteBlock, dict]:
    """``block`` with its stable branches reduced (module doc), and what was done.

    ``error(candidate)`` is the candidate's weighted error against ``block`` and the frequency
    (Hz) where it peaks: :func:`loop_weighted_error` for a feedback block, :func:`tracking_error`
    for a feed-forward.

    Raises
    ------
    DesignError
        Naming ``field`` when an explicit order leaves an unstable or unrealisable block.
    """
    stable = [b for b in block.branches if isinstance(b, Branch)]
    chains = tuple(b for b in block.branches if isinstance(b, IntegratorChain))
    states = sum(len(b.poles()) for b in stable)
    info = {"order": spec.order, "tolerance": spec.tolerance, "states_before": states, "states_after": states,
            "integrators": sum(len(c.residues) for c in chains), "rho": 0.0, "rho_at_hz": None, "tried": []}
    if spec.order == "full" or not stable:
        return block, info
    a, b, c, d = _stable_part(block)
    bal = _balanced(a, b, c, d)
    info["hankel_relative"] = list(bal.hankel)
    dt = 1.0 / block.fs_hz
    orders = range(1, bal.order) if spec.order == "auto" else [min(int(spec.order), bal.order)]
    for r in orders:
        ar, br, cr, dr = bal.residualised(r)
        try:
            part = exact_pole_residue(ar, br, cr, dr, dt)
        except (ArithmeticError, ZeroDivisionError):
            info["tried"].append({"states": r, "rho": None, "why": "repeated poles: no parallel form"})
            continue
        radius = float(np.max(np.abs(part.all_poles())))
        if not decide(f"{block.name} reduced to {r} states: largest pole radius against 1", field, radius, 1.0,
                      above=False):
            info["tried"].append({"states": r, "rho": None, "why": f"unstable (pole at |z| = {radius:.6f})"})
            continue
        candidate = dataclasses.replace(block, branches=(Branch(part),) + chains)
        rho, at = error(candidate)
        info["tried"].append({"states": r, "rho": rho, "rho_at_hz": at})
        if spec.order != "auto" or decide(f"{block.name} reduced to {r} states: weighted error against the "
                                          "tolerance", field, rho, spec.tolerance, scale=max(rho, 1e-3),
                                          above=False):
            info.update(states_after=r, rho=rho, rho_at_hz=at, minimal_states=bal.order)
            return candidate, info
    if spec.order != "auto":
        raise DesignError(field, f"{block.name} cannot be reduced to {spec.order} states "
                          f"({info['tried'][-1]['why']}): choose another order or \"auto\"")
    info["minimal_states"] = bal.order
    return block, info
