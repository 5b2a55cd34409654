"""The DOB's Q-filter g (thesis Eq. 4), designed against N's non-invertible part.

With ``x = z^-1``,

    g(x) = (1 + x)^r b(x) / (1 - p x)^m,      p = exp(-2 pi f_c T)

with m the order and r the relative degree.  Relative degree is meant as in
continuous time (the thesis' "at least that of N", so that g / N is proper
and rolls off): under the bilinear map a zero at s = infinity lands on
z = -1, so g gets r zeros at the Nyquist frequency, and with b of degree
k - 1 it is the discrete image of a g(s) with m poles and m - r finite
zeros; m >= r + k - 1.  The discrete relative degree of N (delay and ZOH) is
carried by N_r, so g N_r is causal whatever r is.  Without the Nyquist
zeros, Q = Y g / N_mp would keep the inverse plant's gain up to the Nyquist
frequency (1e9 V/m for the VCM: one ADC LSB would saturate the DAC).

The k coefficients of b are solved from the k linear conditions

    d^j/dx^j [ a(x) - (1 + x)^r b(x) n_r(x) ] at x = 1  = 0,    j = 0..k-1

so that ``1 - g N_r`` has k zeros at z = 1 (s = 0): g(1) = 1 (j = 0), and
the sensitivity ``S = D Y (1 - g N_r)`` falls as (omega T)^k at low
frequency (thesis Eq. 6, 13).  k = 1 is the plain low-pass DOB; k > 1 is
the binomial-type Q-filter of the discrete DOB literature (Kempf &
Kobayashi 1999), generalised to any N_r (delay and sampling zeros, Park et
al., arXiv 1901.08722).

``1 - g N_r = (1 - x)^k c_hat(x) / a(x)``: c_hat's roots become poles of the
DOB controller and must lie inside the unit circle.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import DesignError
from ..numerics import decide, exact
from ..lti import Zpk
from ..spec import QFilterSpec

__all__ = ["QFilter", "design_q_filter"]


@dataclass(frozen=True)
class QFilter:
    """g = b(x) / a(x), ascending powers of x = z^-1 (b includes the extra delay).

    ``b = (1 + x)^nyquist_zeros * b_solved``: the Nyquist zeros are kept as a count, so that
    they stay exactly at z = -1 in every zpk form (an r-fold root found numerically from the
    expanded polynomial is off by eps^(1/r), 5e-6 for r = 3).
    """

    b: np.ndarray
    a: np.ndarray
    zeros_at_dc: int
    c_hat: np.ndarray        #: (a - b n_r) / (1 - x)^k, ascending in x, c_hat(0) = 1
    cutoff_hz: float
    nyquist_zeros: int = 0
    b_solved: np.ndarray = field(default_factory=lambda: np.ones(1))

    def dob_ratio(self, dt: float) -> Zpk:
        """``g / (1 - g N_r) * (1 - z^-1)^k = b(x) / c_hat(x)`` as a zpk in z, with its
        ``nyquist_zeros`` at exactly z = -1 and its zeros or poles at z = 0 counted, not found."""
        b = np.trim_zeros(np.asarray(self.b_solved, dtype=float), "b")
        lead = int(np.flatnonzero(b)[0])
        core = b[lead:]                                     # descending in z once read backwards in x
        c = np.trim_zeros(np.asarray(self.c_hat, dtype=float), "b")
        # b(x) = (z + 1)^r btilde(z) / z^(r + len(b) - 1),   c_hat(x) = chat(z) / z^(len(c) - 1)
        at_zero = (len(c) - 1) - (self.nyquist_zeros + len(b) - 1)
        zeros = [-1.0] * self.nyquist_zeros + list(exact.roots(core) if len(core) > 1 else [])
        poles = list(exact.roots(c) if len(c) > 1 else [])
        zeros += [0.0] * max(at_zero, 0)
        poles += [0.0] * max(-at_zero, 0)
        return Zpk.of(zeros, poles, core[0] / c[0], dt)

    def at(self, z: np.ndarray) -> np.ndarray:
        x = 1.0 / np.asarray(z, dtype=complex)
        return np.polyval(self.b[::-1], x) / np.polyval(self.a[::-1], x)

    def c_hat_roots(self) -> np.ndarray:
        """Roots (in z) of c_hat: ascending in x is descending in z."""
        return exact.roots(self.c_hat) if len(self.c_hat) > 1 else np.zeros(0)


def _derivative_at_one(coefs: np.ndarray, j: int) -> float:
    return math.fsum(c * math.perm(i, j) for i, c in enumerate(coefs) if i >= j)


def design_q_filter(spec: QFilterSpec, nr: np.ndarray, n_relative_degree: int, fs_hz: float,
                    field: str) -> QFilter:
    """Solve the Q-filter for the loop filter g N_r.

    Parameters
    ----------
    spec : QFilterSpec
    nr : ndarray
        N_r in ascending powers of z^-1.
    n_relative_degree : int
        Relative degree of N in continuous time (the plant's: poles minus zeros).
    fs_hz : float
    field : str
        Config path of the Q-filter, for messages.

    Raises
    ------
    DesignError
        For a relative degree below N's, too low an order, or a ``1 - g N_r``
        with zeros outside the unit circle (the DOB controller would be unstable).
    """
    r = spec.relative_degree if spec.relative_degree is not None else n_relative_degree
    k = spec.zeros_at_dc
    if r < n_relative_degree:
        raise DesignError(f"{field}.relative_degree", f"{r} is below the relative degree of N, "
                          f"{n_relative_degree} (the plant's): g / N would not be proper")
    if spec.order < r + k - 1:
        raise DesignError(f"{field}.order", f"{spec.order} is too low: relative degree {r} and "
                          f"zeros_at_dc {k} need at least {r + k - 1} poles")
    nyquist = np.array([1.0])
    for _ in range(r):
        nyquist = exact.polymul(nyquist, [1.0, 1.0])
    nq = exact.polymul(nyquist, nr)                          # (1 + x)^r n_r
    p = math.exp(-2 * math.pi * spec.cutoff_hz / fs_hz)
    a = np.array([1.0])
    for _ in range(spec.order):
        a = exact.polymul(a, [1.0, -p])
    m = np.zeros((k, k))
    # d^j/dx^j (1 - p x)^order at x = 1, in closed form: summing a's
    # coefficients instead cancels 5 decades for a 1.5 kHz cutoff at 54 kHz
    # (a(1) = 1.2e-4 from coefficients near 10), and g(1) = 1 held only to 1e-9.
    rhs = np.array([math.perm(spec.order, j) * (-p) ** j * (1.0 - p) ** (spec.order - j) for j in range(k)])
    for i in range(k):
        unit = np.zeros(i + 1)
        unit[i] = 1.0
        prod = exact.polymul(unit, nq)
        for j in range(k):
            m[j, i] = _derivative_at_one(prod, j)
    b = exact.solve(m, rhs)
    b_full = exact.polymul(nyquist, b)
    bn = exact.polymul(b, nq)
    c = np.zeros(max(len(a), len(bn)))
    c[: len(a)] += a
    c[: len(bn)] -= bn
    c_hat = c
    for _ in range(k):
        quotient, rem = _divide_by_one_minus_x(c_hat)
        if abs(rem) > 1e-9 * np.max(np.abs(c)):
            raise ArithmeticError("1 - g N_r did not have the zeros at z = 1 it was solved for")
        c_hat = quotient
    q = QFilter(b=b_full, a=a, zeros_at_dc=k, c_hat=np.trim_zeros(c_hat, "b"), cutoff_hz=spec.cutoff_hz,
                nyquist_zeros=r, b_solved=b)
    roots = q.c_hat_roots()
    if len(roots) and not decide(f"{field}: largest root of c_hat (a DOB controller pole) against the unit circle",
                                 f"{field}.cutoff_hz", float(np.max(np.abs(roots))), 1.0, above=False):
        worst = roots[np.argmax(np.abs(roots))]
        raise DesignError(f"{field}.cutoff_hz", f"1 - g N_r has a zero at z = {worst:.6g} (|z| = {abs(worst):.4f}), "
                          "outside the unit circle: the DOB controller would be unstable; lower the "
                          "cutoff, the order or zeros_at_dc")
    return q


def _divide_by_one_minus_x(c: np.ndarray) -> tuple[np.ndarray, float]:
    """c(x) = (1 - x) q(x) + r: synthetic division in ascending powers."""
    # (1 - x) q = c  =>  q_0 = c_0, q_i = c_i + q_{i-1}; remainder = sum(c)
    q = np.cumsum(c)[:-1]
    return q, float(np.sum(c))
