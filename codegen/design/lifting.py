"""Stage 3, feed-forward at a lower rate: the closed loop as the learning sees it at fs / R.

The learning (``controller.zpetc.decimation`` = R) writes one feed-forward
value per R samples and reads the error once per R samples.  Between them is
a full-rate path ``G`` (a closed loop of :mod:`codegen.design.zpetc`).  With
the low-rate value ``v[m]`` *linearly interpolated* to the full rate (held for
R samples, then averaged over the last R samples: ``u[mR + q] = ((q + 1) v[m]
+ (R - 1 - q) v[m - 1]) / R``) and the error taken at the first sample of each
hold, ``y[m] = e[mR]``, the map ``v -> y`` is LTI at fs / R and exactly, with
``w[m] = v[m - 1]`` the one extra state,

    x[m + 1] = A^R x[m] + B_v v[m] + B_w w[m],      y[m] = C x[m] + D (v[m] + (R - 1) w[m]) / R
    B_v = sum_q A^(R-1-q) B (q + 1) / R,            B_w = sum_q A^(R-1-q) B (R - 1 - q) / R

for ``(A, B, C, D)`` the realisation of ``G``: the "lifted" loop, with no
approximation.  Its frequency response folds in every image of ``G`` above
fs / 2R, so the ZPETC of it and the convergence check on it
(:mod:`codegen.design.learning`) are exact for the loop the ISR runs.  The
realisation is lifted as it is (A^R of a balanced realisation does not grow:
:mod:`codegen.design.zpetc` balances the full-rate loop first), never
through a zpk.

Why interpolate and not hold: a low-rate ramp, held, is a full-rate ramp
plus a sawtooth at fs / R, and the PZT path, whose closed loop has a double
zero at z = 1 (the VCM DOB's two integrators), answers the sawtooth: in the
lifted loop one of the two zeros leaves z = 1 (on the shipped drive by
1.5e-3 at R = 2, 0.09 at R = 10), and the VCM/PZT split (its ``1 - F`` has
exactly two) can no longer cancel them.  Linear interpolation reproduces a
ramp exactly, so both zeros stay.
"""
from __future__ import annotations

import math

import numpy as np

from ..lti import Ss
from ..numerics import exact

__all__ = ["lifted", "interpolating_boxcar"]


def interpolating_boxcar(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray,
                         r: int) -> tuple[np.ndarray, ...]:
    """``G(z) (1/r) sum_{j<r} z^-j`` (SISO) at the full rate, the input's last ``r - 1`` values as
    extra states: the interpolation as a full-rate filter of the held input (for simulations,
    ``examples/multirate_learning_study.py``; :func:`lifted` needs only one extra state)."""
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


def _weighted_sum(powers: list[np.ndarray], b: np.ndarray, last: int, weights) -> np.ndarray:
    """``sum_{q < last} A^(last - 1 - q) B weights[q]``, each term's entries summed with ``math.fsum``."""
    terms = [exact.matmul(powers[last - 1 - q], b) * w for q, w in zip(range(last), weights)]
    out = np.zeros_like(b)
    for i in range(b.shape[0]):
        for j in range(b.shape[1]):
            out[i, j] = math.fsum(t[i, j] for t in terms)
    return out


def _scaled(g: Ss) -> Ss:
    """``g`` after a power-of-two (exact) diagonal state scaling: A^R and the sums B_v, B_w put the
    plant's and the controller's states in very different sizes (on the shipped drive cond(I - A)
    goes from 1.3e10 to 7.8e4, and the PZT path's model's spread between BLAS kernels 5x down)."""
    scale = exact.power_of_two_scaling(g.a)
    return Ss(g.a * scale[None, :] / scale[:, None], g.b / scale[:, None], g.c * scale[None, :], g.d, g.dt)


def lifted(g: Ss, r: int, hold: bool = False, phase: int = 0) -> Ss:
    """The loop ``v -> y`` at ``fs / r`` (module doc), sample time ``r`` times ``g``'s.

    ``phase`` p: the low-rate value changes at calls ``jR + p`` (its memory is written
    there) while the error is still taken at calls ``jR``: the error sample ``y[m + 1]``
    then falls ``R - p`` calls into the hold of ``v[m]``, one low-rate delay and an output
    offset, realised with the next output as one more state.
    ``hold=True`` lifts a plain zero-order hold instead of the interpolation (for comparison).
    """
    if r < 1 or not 0 <= phase < r:
        raise ValueError(f"the rate divisor must be at least 1 and the phase in 0..{r - 1}, not {r} and {phase}")
    a, b, c, d = g.a, g.b, g.c, g.d
    n = a.shape[0]
    powers = [np.eye(n)]
    for _ in range(r):
        powers.append(exact.matmul(powers[-1], a))
    now = [1.0] * r if hold else [(q + 1) / r for q in range(r)]      # weight of v[m] at call q of its hold
    before = [0.0] * r if hold else [(r - 1 - q) / r for q in range(r)]   # ... and of v[m - 1]
    bv, bw = _weighted_sum(powers, b, r, now), _weighted_sum(powers, b, r, before)
    if phase == 0:
        al = np.block([[powers[r], bw], [np.zeros((1, n + 1))]])
        return _scaled(Ss(al, np.vstack([bv, [[1.0]]]), np.hstack([c, d * before[0]]), d * now[0], r * g.dt))
    o = r - phase                     # the error sample, o calls into the hold of v[m]
    co = exact.matmul(c, powers[o])
    dv = exact.matmul(c, _weighted_sum(powers, b, o, now)) + d * now[o]
    dw = exact.matmul(c, _weighted_sum(powers, b, o, before)) + d * before[o]
    al = np.zeros((n + 2, n + 2))
    al[:n, :n], al[:n, n:n + 1] = powers[r], bw
    al[n + 1, :n], al[n + 1, n] = co[0], dw[0, 0]
    cl = np.zeros((1, n + 2))
    cl[0, n + 1] = 1.0
    return _scaled(Ss(al, np.vstack([bv, [[1.0]], dv]), cl, np.zeros((1, 1)), r * g.dt))
