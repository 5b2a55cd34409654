"""A variant's linear checks: the VCM, PZT and dual loops with the designed feedback, delay included.

The same figures as :func:`codegen.design.loops.analyze_loop` (worst phase margin over the gain
crossovers, least gain margin over the phase crossovers where the gain may rise, closed-loop
stability of the whole interconnection by its eigenvalues) and ``|S(j100 rad/s)|`` of the dual
loop, at a sweep's cost: the controller's response on the grid is computed once per sweep
(:class:`LoopGrid`), each variant adds only its plants', and python-control's FRD margin search
(half of ``analyze_loop``'s time, there to cross-check the grid) is left to the nominal design.
Crossings are found on the grid's sign changes and polished on the exact response by
``brentq`` within their grid interval, as ``analyze_loop`` does; a test holds the two to 1e-9 on perturbed plants.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct
import numpy as np
from scipy.optimize import brentq

from ..design.blocks import DiscreteBlock
from ..design.loops import check_crossings, loop_grid, path_response, paths_ss
from ..plant import ConditionedPlant
from ..spec import PerActuator

__all__ = ["LoopGrid", "loop_grid_for", "linear_figures", "LOOPS"]

LOOPS = ("vcm", "pzt", "dual")

#: Grid points of a sweep's loop analysis (the design's is 24,000; a crossing is polished anyway).
SWEEP_GRID_POINTS = 3000


@dataclass(frozen=True)
class LoopGrid:
    """The feedback blocks and their responses on the grid, shared by every variant."""

    blocks: PerActuator[DiscreteBlock]
    w: np.ndarray
    response: PerActuator[np.ndarray]
    delay: int
    fs_hz: float


def loop_grid_for(blocks: PerActuator[DiscreteBlock], delay: int, fs_hz: float) -> LoopGrid:
    w = loop_grid(fs_hz, SWEEP_GRID_POINTS)
    return LoopGrid(blocks, w, PerActuator(*(blocks[a].response(w) for a in ("vcm", "pzt"))), delay, fs_hz)


def _crossings(fun, w: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The zero of ``fun`` within each grid interval ``[w[i], w[i + 1]]`` of ``at``, by ``brentq`` on
    the exact response (an interval whose ends do not bracket it exactly, a tangency at rounding
    level, has none)."""
    out = []
    for i in at:
        lo, hi = float(w[i]), float(w[i + 1])
        if fun(lo) * fun(hi) < 0:
            out.append(brentq(fun, lo, hi, xtol=1e-13 * lo, rtol=1e-15, maxiter=200))
    return np.array(out)


def _margins(paths, responses, grid: LoopGrid, delay: int) -> dict:
    w = grid.w
    rot = np.exp(-1j * w * delay / grid.fs_hz)
    resp = sum(r * p.dresponse(w) * rot for r, (_, p) in zip(responses, paths))

    def loop(x: float) -> complex:
        return sum(path_response(p, delay, np.atleast_1d(x))[0] for p in paths)

    mag = np.abs(resp) - 1.0
    wc = _crossings(lambda x: abs(loop(x)) - 1.0, w, np.flatnonzero(np.diff(np.sign(mag)) != 0))
    w180 = _crossings(lambda x: float(np.imag(loop(x))), w,
                      np.flatnonzero((np.diff(np.sign(np.imag(resp))) != 0) & (np.real(resp[:-1]) < 0)))
    w180 = np.array([x for x in w180 if np.real(loop(x)) < 0.0])
    check_crossings(lambda x: np.atleast_1d(loop(float(x))), wc, w180)
    pms = [float((np.degrees(np.angle(loop(x))) % 360.0) - 180.0) for x in wc]
    worst = int(np.argmin(np.abs(pms))) if pms else None
    gms = [1.0 / abs(loop(x)) for x in w180]
    upper = [g for g in gms if g > 1.0]
    cl = ct.feedback(paths_ss(paths, delay), 1)
    radius = float(np.max(np.abs(np.linalg.eigvals(np.asarray(cl.A))))) if cl.nstates else 0.0
    return {"gain_margin_db": 20 * math.log10(min(upper)) if upper else math.inf,
            "phase_margin_deg": abs(pms[worst]) if worst is not None else math.inf,
            "crossover_hz": float(wc[worst]) / (2 * math.pi) if worst is not None else 0.0,
            "max_sensitivity_db": float(20 * np.log10(np.max(1.0 / np.abs(1.0 + resp)))),
            "max_closed_loop_pole": radius, "stable": radius < 1.0}


def linear_figures(grid: LoopGrid, plants: PerActuator[ConditionedPlant], delay: int | None = None) -> dict:
    """``{"<loop>_<figure>": value}`` for the VCM, PZT and dual loops, and ``s100_db`` (module doc)."""
    d = grid.delay if delay is None else delay
    paths = {a: (grid.blocks[a], plants[a]) for a in ("vcm", "pzt")}
    sets = {"vcm": (("vcm",),), "pzt": (("pzt",),), "dual": (("vcm", "pzt"),)}
    out: dict = {}
    for name, (members,) in sets.items():
        figures = _margins([paths[a] for a in members], [grid.response[a] for a in members], grid, d)
        out.update({f"{name}_{k}": v for k, v in figures.items()})
    w100 = np.array([100.0])
    loop = sum(path_response(paths[a], d, w100)[0] for a in ("vcm", "pzt"))
    out["s100_db"] = 20 * math.log10(1.0 / abs(1.0 + loop))
    return out
