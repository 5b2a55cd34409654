"""Stage 3, feed-forward at a lower rate: the closed loop as the learning sees it at fs / R.

Not yet in the ISR (the shipped learning runs at fs): the first step of
running the memory, its filters and the ZPET inverses R times slower, which
the disturbance (180-720 Hz) allows and the CPU budget needs (README, "On the
target").  ``examples/multirate_learning_study.py`` simulates the whole low-rate
learning with it.

The learning writes one feed-forward value per R samples and reads the
error once per R samples.  Between them is a full-rate path ``G`` (a closed
loop of :mod:`codegen.design.zpetc`).  With the low-rate value ``v[m]``
*linearly interpolated* to the full rate (held for R samples, then averaged
over the last R samples: ``u[mR + q] = ((q + 1) v[m] + (R - 1 - q) v[m - 1]) / R``)
and the error taken at the first sample of each hold, ``y[m] = e[mR]``, the
map ``v -> y`` is LTI at fs / R and exactly

    x[m + 1] = A^R x[m] + (sum_{j<R} A^(R-1-j)) B v[m],      y[m] = C x[m] + D v[m]

for ``(A, B, C, D)`` the realisation of ``G`` times the boxcar ``(1/R) sum_{j<R}
z^-j`` (its R - 1 past inputs as states): the "lifted" loop, with no
approximation.  Its frequency response folds in every image of ``G`` above
fs / 2R, so the ZPETC of it and the convergence check on it
(:mod:`codegen.design.learning`) are exact for the loop the ISR would run.

Why interpolate and not hold: a low-rate ramp, held, is a full-rate ramp
plus a sawtooth at fs / R, and the PZT path, whose closed loop has a double
zero at z = 1 (the VCM DOB's two integrators), answers the sawtooth: in the
lifted loop one of the two zeros leaves z = 1 (on the shipped drive by
1.5e-3 at R = 2, 0.09 at R = 10), and the VCM/PZT split (its ``1 - F`` has
exactly two) can no longer cancel them.  Linear interpolation reproduces a ramp exactly, so both zeros
stay.
"""
from __future__ import annotations

import control as ct
import numpy as np

from ..lti import Zpk, zpk_ss
from .zpetc import zpk_of_ss

__all__ = ["interpolating_boxcar", "held_lift", "lifted", "lifted_zpk"]


def interpolating_boxcar(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray,
                         r: int) -> tuple[np.ndarray, ...]:
    """``G(z) (1/r) sum_{j<r} z^-j`` (SISO), the input's last ``r - 1`` values as extra states."""
    n, m = a.shape[0], r - 1
    if m == 0:
        return a, b, c, d
    a2, b2 = np.zeros((n + m, n + m)), np.zeros((n + m, 1))
    a2[:n, :n] = a
    a2[:n, n:] = (b / r) @ np.ones((1, m))
    b2[:n] = b / r
    b2[n, 0] = 1.0
    for j in range(1, m):
        a2[n + j, n + j - 1] = 1.0
    c2 = np.zeros((1, n + m))
    c2[0, :n] = c[0]
    c2[0, n:] = d[0, 0] / r
    return a2, b2, c2, d / r


def held_lift(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, r: int,
              dt: float) -> ct.StateSpace:
    """A (SISO) full-rate system with its input held ``r`` samples and its output taken at the first of
    them: ``(A^r, sum_{j<r} A^(r-1-j) B, C, D)``, exact at sample time ``dt``."""
    return _lift(a, b, c, d, r, 0, dt)


def _lift(a, b, c, d, r: int, phase: int, dt: float) -> ct.StateSpace:
    powers = [np.eye(a.shape[0])]
    for _ in range(r):
        powers.append(powers[-1] @ a)
    b_r = sum(powers[r - 1 - j] @ b for j in range(r))
    if phase == 0:
        return ct.ss(powers[r], b_r, c, d, dt=dt)
    o = r - phase
    c_o = c @ powers[o]
    d_o = c @ sum(powers[o - 1 - j] @ b for j in range(o)) + d
    n = a.shape[0]
    a2 = np.zeros((n + 1, n + 1))
    a2[:n, :n], a2[n, :n] = powers[r], c_o[0]
    b2 = np.vstack([b_r, d_o])
    c2 = np.zeros((1, n + 1))
    c2[0, n] = 1.0
    return ct.ss(a2, b2, c2, np.zeros((1, 1)), dt=dt)


def lifted(g: Zpk, r: int, hold: bool = False, phase: int = 0) -> ct.StateSpace:
    """The loop ``v -> y`` at ``fs / r`` (module doc), as a state space with sample time ``r`` times ``g``'s.

    ``phase`` p: the low-rate value changes at calls ``jR + p`` (its memory is written
    there) while the error is still taken at calls ``jR``: the error sample ``y[m]``
    then falls ``R - p`` calls into the hold of ``v[m - 1]``,
    ``y[m] = C A^(R-p) s[m-1] + C sum_{j<R-p} A^(R-p-1-j) B v[m-1]``, one low-rate
    delay and an output offset (realised with the previous output as an extra state).
    ``hold=True`` lifts a plain zero-order hold instead of the interpolation (for comparison).
    """
    if r < 1 or not 0 <= phase < r:
        raise ValueError(f"the rate divisor must be at least 1 and the phase in 0..{r - 1}, not {r} and {phase}")
    s = zpk_ss(g)
    a, b, c, d = (np.asarray(x, dtype=float) for x in (s.A, s.B, s.C, s.D))
    if not hold:
        a, b, c, d = interpolating_boxcar(a, b, c, d, r)
    return _lift(a, b, c, d, r, phase, r * g.dt)


def lifted_zpk(g: Zpk, r: int, name: str, phase: int = 0) -> tuple[Zpk, float]:
    """:func:`lifted` as a zpk (poles, invariant zeros, cancellations, checked against the state
    space as the full-rate loops are), with its relative error."""
    return zpk_of_ss(lifted(g, r, phase=phase), r * g.dt, name)
