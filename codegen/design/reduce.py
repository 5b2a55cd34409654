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
real pole or pair (the balancing: :func:`codegen.balance.balance_40`).  Why 40
digits: the Hankel singular values span 1 to 1e-7 of the largest, and balanced coordinates computed in double carry errors of about
eps / sigma; balanced in double (:func:`codegen.balance.balance`) the reduced
controller moved the ZPET blocks downstream by 1.5e-9 (relative) when the plants
moved by 4 ulps on the wide example, 24 times what the full controller did
(6.3e-11); in 40 digits the shipped drive's worst is 2.3e-11 (what remains on
the wide example, 7.8e-10, is the ZPET's own double-precision balancing of the
loops it inverts: README).  The balancing of 17 states takes about 0.6 s here.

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

import numpy as np

from ..balance import balance_40
from ..errors import DesignError
from ..lti import exact_pole_residue
from ..numerics import decide
from ..plant import ConditionedPlant
from ..spec import ReductionSpec
from .blocks import Branch, DiscreteBlock, IntegratorChain
from .loops import path_response

__all__ = ["reduce_block", "unreduced", "closed_loop_change"]

Path = tuple[DiscreteBlock, ConditionedPlant]


def _stable_part(block: DiscreteBlock) -> tuple[np.ndarray, ...]:
    """(A, B, C, D) of the block's stable branches (its integrator chains left out)."""
    sys = dataclasses.replace(block, branches=tuple(b for b in block.branches if isinstance(b, Branch))).ss()
    return tuple(np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))


def closed_loop_change(full: DiscreteBlock, reduced: DiscreteBlock, plant: ConditionedPlant,
                       loops: Sequence[Sequence[Path]], delay: int, grid: np.ndarray) -> tuple[float, float]:
    """``max |(full - reduced) P z^-d / (1 + L)|`` over the grid and over ``loops`` (each the paths
    whose sum is that loop's L; ``full`` and ``reduced`` drive ``plant``), and where it peaks (Hz).
    For a feedback block, with the loops it closes (alone, dual), it is the loop-weighted error rho
    (module doc); for a feed-forward, with the loop it runs beside, the change of the reference
    response per unit of reference."""
    fs = plant.fs_hz
    change = (full.response(grid) - reduced.response(grid)) * plant.dresponse(grid) * np.exp(-1j * grid * delay / fs)
    worst, at = 0.0, 0.0
    for paths in loops:
        e = np.abs(change / (1.0 + sum(path_response(p, delay, grid) for p in paths)))
        i = int(np.argmax(e))
        if e[i] > worst:
            worst, at = float(e[i]), float(grid[i] / (2 * np.pi))
    return worst, at


def unreduced(block: DiscreteBlock, spec: ReductionSpec = ReductionSpec(order="full")) -> dict:
    """What :func:`reduce_block` reports of ``block`` left as it is: its states, before and after."""
    states = sum(len(b.poles()) for b in block.branches if isinstance(b, Branch))
    return {"order": spec.order, "tolerance": spec.tolerance, "states_before": states, "states_after": states,
            "integrators": sum(len(c.residues) for c in block.branches if isinstance(c, IntegratorChain)),
            "rho": 0.0, "rho_at_hz": None, "tried": []}


def reduce_block(block: DiscreteBlock, error: Callable[[DiscreteBlock], tuple[float, float]], spec: ReductionSpec,
                 field: str) -> tuple[DiscreteBlock, dict]:
    """``block`` with its stable branches reduced (module doc), and what was done.

    ``error(candidate)`` is the candidate's weighted error against ``block`` and the frequency
    (Hz) where it peaks (:func:`closed_loop_change`).

    Raises
    ------
    DesignError
        Naming ``field`` when an explicit order leaves an unstable or unrealisable block.
    """
    stable = [b for b in block.branches if isinstance(b, Branch)]
    chains = tuple(b for b in block.branches if isinstance(b, IntegratorChain))
    info = unreduced(block, spec)
    if spec.order == "full" or not stable:
        return block, info
    a, b, c, d = _stable_part(block)
    bal = balance_40(a, b, c, d)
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
