"""Loop analysis on the exact discrete loop: margins, crossovers, stability.

Every loop is ``L(z) = sum_i C_i(z) z^-d P_i,zoh(z)``: the discrete
controller blocks, the computation delay of ``d`` samples and the ZOH plant,
so the delay is part of every figure.

* Margins come from python-control's ``stability_margins`` on frequency
  response data (FRD) evaluated from the well-conditioned factors (its
  polynomial method is not used: these loops have poles within 1e-3 of
  z = 1, where it is inaccurate).  Its crossings are united with the sign
  changes on a dense grid (24,000 log-spaced points), each is refined with
  ``scipy.optimize.brentq`` on the exact response, and checked: ``|L| = 1``
  at a gain crossover, ``L`` real and negative at a phase crossover.
* Stability is decided by the eigenvalues of the closed-loop state matrix,
  assembled with python-control from section-wise state spaces; it covers
  every closed-loop map (internal stability), not only one transfer function.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Callable, Sequence

import control as ct
import numpy as np
from scipy.optimize import brentq

from ..numerics import decide
from ..plant import ConditionedPlant
from .blocks import DiscreteBlock

__all__ = ["LoopMargins", "analyze_loop", "block_ss", "check_crossings", "delayed_plant_ss", "loop_grid", "Path"]

#: One parallel path of a loop: a controller block driving a plant.
Path = tuple[DiscreteBlock, ConditionedPlant]


@dataclass(frozen=True)
class LoopMargins:
    """Margins of one open loop, all taken on the discrete loop with delay.

    ``phase_margin_deg`` is, over all gain crossovers, the one closest to
    -180 deg (python-control's convention: signed, (phase mod 360) - 180), and
    ``gain_margin_db`` the smallest over the phase crossovers where the gain
    may rise; ``gain_reduction_margin_db`` is how far the gain may fall before
    a conditionally stable loop goes unstable (``None`` if no such crossing).
    ``crossover_hz`` is the gain crossover of that worst phase margin; all
    crossovers are listed in ``crossovers_hz``.
    """

    gain_margin_db: float
    gain_reduction_margin_db: float | None
    phase_margin_deg: float
    crossover_hz: float
    crossovers_hz: tuple[float, ...]
    phase_margins_deg: tuple[float, ...]
    phase_crossovers_hz: tuple[float, ...]
    max_sensitivity_db: float
    closed_loop_stable: bool
    max_closed_loop_pole: float

    def as_json(self) -> dict:
        def num(x: float | None) -> float | None:
            return None if x is None or not math.isfinite(x) else round(float(x), 6)
        return {
            "gain_margin_db": num(self.gain_margin_db),
            "phase_margin_deg": num(self.phase_margin_deg),
            "crossover_hz": num(self.crossover_hz),
            "gain_reduction_margin_db": num(self.gain_reduction_margin_db),
            "crossovers_hz": [num(f) for f in self.crossovers_hz],
            "phase_margins_deg": [num(p) for p in self.phase_margins_deg],
            "phase_crossovers_hz": [num(f) for f in self.phase_crossovers_hz],
            "max_sensitivity_db": num(self.max_sensitivity_db),
            "closed_loop_stable": self.closed_loop_stable,
            "max_closed_loop_pole": num(self.max_closed_loop_pole),
        }


def loop_grid(fs_hz: float, points: int = 24000) -> np.ndarray:
    """Log-spaced analysis grid (rad/s) from 0.5 Hz to just below Nyquist."""
    return 2 * math.pi * np.logspace(math.log10(0.5), math.log10(0.49995 * fs_hz), points)


def block_ss(block: DiscreteBlock) -> ct.StateSpace:
    return block.ss()


def delayed_plant_ss(plant: ConditionedPlant, delay: int) -> ct.StateSpace:
    t = 1.0 / plant.fs_hz
    sys = ct.ss(plant.ad, plant.bd, plant.cd, plant.dd, dt=t)
    if delay == 0:
        return sys
    a = np.diag(np.ones(delay - 1), -1) if delay > 1 else np.zeros((1, 1))
    b = np.zeros((delay, 1))
    b[0, 0] = 1.0
    c = np.zeros((1, delay))
    c[0, -1] = 1.0
    return ct.series(ct.ss(a, b, c, [[0.0]], dt=t), sys)


def path_response(path: Path, delay: int, w: np.ndarray) -> np.ndarray:
    block, plant = path
    return block.response(w) * plant.dresponse(w) * np.exp(-1j * w * delay / plant.fs_hz)


def path_response_exact(path: Path, delay: int, w: float) -> complex:
    """:func:`path_response` at one frequency, machine-independent (a design is tuned on it)."""
    from ..numerics import exact
    block, plant = path
    return block.response_exact(w) * plant.dresponse_exact(w) * \
        exact.exp_complex(-1j * w * delay / plant.fs_hz)


def analyze_loop(paths: Sequence[Path], delay: int, fs_hz: float,
                 grid: np.ndarray | None = None) -> LoopMargins:
    """Margins and closed-loop stability of ``L = sum over paths`` (negative feedback)."""
    w = loop_grid(fs_hz) if grid is None else grid

    def loop(x: np.ndarray) -> np.ndarray:
        return sum(path_response(p, delay, np.atleast_1d(x)) for p in paths)

    resp = loop(w)
    # python-control's FRD margins (its spline evaluation is slow, so on a
    # coarser grid), united with the sign changes of the dense grid, then
    # every crossing polished on the exact response.
    coarse = w[:: max(1, len(w) // 3000)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        frd = ct.frd(loop(coarse), coarse, dt=1.0 / fs_hz)
        _gm, _pm, _sm, w180_pc, wc_pc, _ws = ct.stability_margins(frd, returnall=True)
    mag = np.abs(resp) - 1.0
    im = np.imag(resp)
    wc_grid = w[:-1][np.diff(np.sign(mag)) != 0]
    w180_grid = w[:-1][(np.diff(np.sign(im)) != 0) & (np.real(resp[:-1]) < 0)]
    wc = _refine(lambda x: abs(loop(x)[0]) - 1.0, np.concatenate([np.atleast_1d(wc_pc), wc_grid]), w)
    w180 = _refine(lambda x: float(np.imag(loop(x)[0])), np.concatenate([np.atleast_1d(w180_pc), w180_grid]), w)
    w180 = np.array([x for x in w180 if np.real(loop(x)[0]) < 0.0])
    check_crossings(loop, wc, w180)

    pms = tuple(float((np.degrees(np.angle(loop(x)[0])) % 360.0) - 180.0) for x in wc)
    worst = int(np.argmin(np.abs(pms))) if pms else None
    gms = [1.0 / abs(loop(x)[0]) for x in w180]
    upper = [g for g in gms if g > 1.0]
    lower = [g for g in gms if g < 1.0]
    sens = 1.0 / np.abs(1.0 + resp)

    ol = paths_ss(paths, delay)
    cl = ct.feedback(ol, 1)
    radius = float(np.max(np.abs(np.linalg.eigvals(np.asarray(cl.A))))) if cl.nstates else 0.0
    stable = decide("loop: largest closed-loop pole radius against 1", "controller", radius, 1.0, above=False)
    return LoopMargins(
        gain_margin_db=20 * math.log10(min(upper)) if upper else math.inf,
        gain_reduction_margin_db=-20 * math.log10(max(lower)) if lower else None,
        phase_margin_deg=pms[worst] if worst is not None else math.inf,
        crossover_hz=float(wc[worst]) / (2 * math.pi) if worst is not None else 0.0,
        crossovers_hz=tuple(float(x) / (2 * math.pi) for x in wc),
        phase_margins_deg=pms,
        phase_crossovers_hz=tuple(float(x) / (2 * math.pi) for x in w180),
        max_sensitivity_db=float(20 * np.log10(np.max(sens))),
        closed_loop_stable=stable,
        max_closed_loop_pole=radius,
    )


def paths_ss(paths: Sequence[Path], delay: int) -> ct.StateSpace:
    systems = [ct.series(block_ss(b), delayed_plant_ss(p, delay)) for b, p in paths]
    total = systems[0]
    for sys in systems[1:]:
        total = ct.parallel(total, sys)
    return total


def _refine(fun: Callable[[float], float], guesses: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Polish candidate crossings on the exact response; drop duplicates."""
    out: list[float] = []
    for g in sorted(float(x) for x in guesses if np.isfinite(x) and x > 0):
        i = int(np.clip(np.searchsorted(grid, g), 1, len(grid) - 1))
        lo, hi = grid[max(i - 2, 0)], grid[min(i + 1, len(grid) - 1)]
        if fun(lo) * fun(hi) < 0:
            g = brentq(fun, lo, hi, xtol=1e-13 * g, rtol=1e-15, maxiter=200)
        if not out or abs(g - out[-1]) > 1e-7 * g:
            out.append(g)
    return np.array(out)


def check_crossings(loop: Callable[[np.ndarray], np.ndarray], wc: np.ndarray, w180: np.ndarray) -> None:
    """The crossings' defining equations, to 1e-6: ``|L| = 1`` at each gain crossover in ``wc``,
    ``L`` real at each phase crossover in ``w180`` (rad/s); ArithmeticError naming the first that fails."""
    for x in wc:
        mag = abs(loop(x)[0])
        if abs(mag - 1.0) > 1e-6:
            raise ArithmeticError(f"gain crossover at {x / 2 / math.pi:.3f} Hz has |L| = {mag}")
    for x in w180:
        val = loop(x)[0]
        if abs(val.imag) > 1e-6 * max(abs(val), 1e-300):
            raise ArithmeticError(f"phase crossover at {x / 2 / math.pi:.3f} Hz has L = {val}")
