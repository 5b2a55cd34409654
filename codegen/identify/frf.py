"""Fitting a measured frequency response to a continuous-time rational model.

1. Levy's linear least squares, ``N(s_k) - H_k D(s_k) ~ 0``, then
   Sanathanan-Koerner iterations, which divide each equation by the previous
   ``|D(s_k)|`` so that the error minimised tends to the true ``N/D - H``.
   Every equation is also weighted by ``1/|H_k|`` (a relative error: the
   response spans decades) and, when the data has a coherence column, by
   ``sqrt(gamma^2 / (1 - gamma^2))``, the inverse of the estimate's relative
   standard deviation (Bendat and Piersol, ch. 9).
2. A Gauss-Newton polish of the same weighted complex error in the
   coefficients, started from SK: Levenberg-Marquardt
   (``scipy.optimize.least_squares``), then Gauss-Newton steps to the
   rounding level (:func:`codegen.identify.lsq.refine`), both with the exact
   Jacobian, so that the model is the minimiser itself and not wherever a
   stop on the cost left it (which moved with the BLAS kernel).

The polynomials are fitted in the scaled variable ``s / w0``, with ``w0`` the
geometric mean of the measured band, so that no power of s spans more than a
few decades (the thesis' own coefficients, 1e-80 to 1e-6, show what happens
otherwise); the columns of each least-squares problem are normalised too.
The denominator is monic in the scaled variable.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from ..errors import ConfigError
from .data import FrfRecord
from .lsq import refine
from .model import Identified, fit_percent

__all__ = ["fit_frf", "frf_figures"]


def _weights(rec: FrfRecord) -> np.ndarray:
    w = 1.0 / np.abs(rec.h)
    if rec.coherence is not None:
        g = np.minimum(rec.coherence, 1.0 - 1e-9)
        w = w * np.sqrt(g / (1.0 - g))
    return w / np.max(w)


def _lstsq(rows: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    a = np.vstack([rows.real, rows.imag])
    b = np.concatenate([rhs.real, rhs.imag])
    scale = np.linalg.norm(a, axis=0)
    scale[scale == 0] = 1.0
    x, *_ = np.linalg.lstsq(a / scale, b, rcond=None)
    return x / scale


def _split(x: np.ndarray, m: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Unknowns -> (num ascending, den ascending with the monic s^n)."""
    return x[: m + 1], np.concatenate([x[m + 1:], [1.0]])


def _polish(x0: np.ndarray, sp_num: np.ndarray, sp_den: np.ndarray, h: np.ndarray, weight: np.ndarray,
            m: int, n: int):
    """The minimiser of the weighted error ``(N(s) / D(s) - H) w``, from the SK estimate ``x0``.

    Parameters
    ----------
    x0 : ndarray
        The unknowns (numerator ascending, then the denominator's but its monic
        top coefficient), in the scaled variable.
    sp_num, sp_den : ndarray
        Powers of the scaled ``s`` at the measured frequencies, ascending.
    h, weight : ndarray
        The measured response and the weight of each point.
    m, n : int
        Numerator and denominator orders.

    Returns
    -------
    ndarray
        The unknowns at the stationary point of the weighted error.

    Notes
    -----
    Levenberg-Marquardt (MINPACK's ``lmder``; J. J. Moré, "The
    Levenberg-Marquardt algorithm: implementation and theory", Lecture Notes in
    Mathematics 630, 1978) to tolerances of a few eps, then Gauss-Newton to the
    rounding level (:func:`codegen.identify.lsq.refine`), both with the
    exact Jacobian ``dE/db_i = s^i w / D``, ``dE/da_i = -N s^i w / D^2``.
    A finite-difference Jacobian (steps of sqrt(eps)) and a stop on the cost
    left the model where that approximate gradient happened to vanish, 1e-8
    (relative) from the minimiser and, with it, dependent on the BLAS kernel;
    the model is now the stationary point itself, a function of the data
    alone.
    """
    def parts(p: np.ndarray):
        b, a = _split(p, m, n)
        return sp_num @ b, sp_den @ a

    def residual(p: np.ndarray) -> np.ndarray:
        num, den = parts(p)
        e = (num / den - h) * weight
        return np.concatenate([e.real, e.imag])

    def jacobian(p: np.ndarray) -> np.ndarray:
        num, den = parts(p)
        jac = np.hstack([sp_num * (weight / den)[:, None], sp_den[:, :n] * (-num * weight / den ** 2)[:, None]])
        return np.vstack([jac.real, jac.imag])

    tol = 16 * np.finfo(float).eps
    sol = least_squares(residual, x0, jac=jacobian, method="lm", x_scale="jac", ftol=tol, xtol=tol, gtol=tol,
                        max_nfev=200 * (len(x0) + 1))
    return refine(residual, jacobian, sol.x)


def fit_frf(rec: FrfRecord, order: int, num_order: int | None = None, iterations: int = 30) -> Identified:
    n = order
    m = n if num_order is None else num_order
    if not 1 <= n <= 30:
        raise ConfigError("--order", n, "must be between 1 and 30")
    if not 0 <= m <= n:
        raise ConfigError("--num-order", m, f"must be between 0 and the order {n} (a proper model)")
    unknowns = m + 1 + n
    if 2 * len(rec.f_hz) < 2 * unknowns:
        raise ConfigError("--order", n, f"needs {unknowns} coefficients; {len(rec.f_hz)} frequencies cannot "
                          "determine them (the data supports a lower order)")
    w = 2 * np.pi * rec.f_hz
    w0 = float(np.exp(np.mean(np.log(w))))
    s = 1j * w / w0
    h = rec.h
    weight = _weights(rec)
    sp_num = np.vander(s, m + 1, increasing=True)
    sp_den = np.vander(s, n + 1, increasing=True)
    denom = np.ones_like(s)
    x = None
    for _ in range(iterations):
        wk = weight / np.abs(denom)
        rows = np.hstack([sp_num, -h[:, None] * sp_den[:, :n]]) * wk[:, None]
        rhs = h * sp_den[:, n] * wk
        new = _lstsq(rows, rhs)
        if x is not None and np.linalg.norm(new - x) <= 1e-10 * np.linalg.norm(new):
            x = new
            break
        x = new
        denom = sp_den @ _split(x, m, n)[1]

    b, a = _split(_polish(x, sp_num, sp_den, h, weight, m, n), m, n)
    # Back to s: coefficient i of the scaled variable is divided by w0^i; descending order.
    num = (b / w0 ** np.arange(m + 1))[::-1]
    den = (a / w0 ** np.arange(n + 1))[::-1]
    lead = den[0]
    num, den = num / lead, den / lead
    notes = (f"fitted in s/w0 with w0 = {w0:.6g} rad/s (geometric mean of the band)",
             "weights: 1/|H|" + (" x sqrt(coh/(1-coh))" if rec.coherence is not None else ""))
    model = Identified("frf", "levy+sk+gauss_newton", num, den, 0.0, notes,
                       {"band_hz": [float(rec.f_hz[0]), float(rec.f_hz[-1])], "points": int(len(h))})
    return frf_figures(model, rec)


def frf_figures(model: Identified, rec: FrfRecord) -> Identified:
    """``model`` with its fit and worst magnitude and phase errors against the measured response."""
    h = rec.h
    fitted = model.response(2 * np.pi * rec.f_hz)
    extra = dict(model.extra, max_mag_error_db=float(np.max(np.abs(20 * np.log10(np.abs(fitted) / np.abs(h))))),
                 max_phase_error_deg=float(np.max(np.abs(np.rad2deg(np.angle(fitted / h))))))
    return Identified(model.kind, model.method, model.num, model.den, fit_percent(h, fitted), model.notes, extra)
