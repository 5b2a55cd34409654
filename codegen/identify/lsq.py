"""Nonlinear least squares solved to the rounding level.

``scipy.optimize.least_squares`` stops on the *cost*: when a step reduces the
sum of squares by less than ``ftol`` relative.  Near a minimum the cost moves
with the square of the distance to it, and along a flat direction not at
all: at the default ``ftol = 1e-8`` the continuous model of the decimated
VCM's ARX estimate stopped 1e-4 (relative, in its coefficients) from the
minimiser, and even at a few eps a few 1e-9 from it, at a point that moved
with the rounding of every step, i.e. with the BLAS kernel.  :func:`refine`
continues with plain Gauss-Newton steps and stops on the *step* instead (the
relative-step test of J. E. Dennis and R. B. Schnabel, *Numerical Methods for
Unconstrained Optimization and Nonlinear Equations*, Prentice-Hall 1983,
§7.2), taking steps only while each is shorter than the one before, which
ends at the rounding level of the linearised problem, as in iterative
refinement (N. J. Higham, *Accuracy and Stability of Numerical Algorithms*,
2nd ed., SIAM 2002, ch. 12).  The result is then the stationary point of the
computed residual, a function of the data alone, to about eps times the
condition number of the column-scaled Jacobian.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["refine"]


def _gauss_newton_step(r: np.ndarray, jac: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The step ``-J^+ r`` (columns scaled to unit norm) and the scale."""
    scale = np.linalg.norm(jac, axis=0)
    scale[scale == 0] = 1.0
    step, *_ = np.linalg.lstsq(jac / scale, -r, rcond=None)
    return step / scale, scale


def refine(residual: Callable[[np.ndarray], np.ndarray], jacobian: Callable[[np.ndarray], np.ndarray],
           x: np.ndarray, max_steps: int = 30, converged: float = 1e-6) -> np.ndarray:
    """Gauss-Newton steps from a converged ``x`` while they keep shrinking.

    Parameters
    ----------
    residual : callable
        ``x -> r(x)``, real, one entry per equation.
    jacobian : callable
        ``x -> dr/dx``, the exact Jacobian (a finite-difference one would move
        the stationary point by its own error, about sqrt(eps)).
    x : ndarray
        A converged estimate (from Levenberg-Marquardt).
    max_steps : int
        At most this many steps (near a minimum with a small residual
        Gauss-Newton gains a factor of 10 or more a step).
    converged : float
        ``x`` is refined only if the first step, measured as ``|J dx|``, is
        below this fraction of ``|J| |x|`` (column by column); a longer one
        means that ``x`` is not at a minimum, and it is returned as it came.

    Returns
    -------
    ndarray
        The iterate after the last step that was shorter than the one before.

    Notes
    -----
    Steps are compared in the Jacobian's column scaling, ``|diag(|J_j|) dx|``.
    The cost is no test here: with a small residual its rounding (eps times
    the size of the terms that cancel in it) exceeds what the last steps
    gain, which is why a stop on the cost is early.  Where Gauss-Newton does
    not converge the steps stop shrinking, and so does the refinement.
    """
    x = np.array(x, dtype=float)
    eps = np.finfo(float).eps
    previous = np.inf
    for k in range(max_steps):
        step, scale = _gauss_newton_step(residual(x), jacobian(x))
        size = float(np.linalg.norm(step * scale))
        reference = float(np.linalg.norm(x * scale))
        if (k == 0 and not size <= converged * reference) or not size < previous:
            break
        x, previous = x + step, size
        if size <= eps * reference:
            break
    return x
