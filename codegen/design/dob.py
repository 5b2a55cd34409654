"""The robust feedback controller with a disturbance observer (thesis Eq. 4-5).

With ``Q = Y g / N_mp`` (Eq. 4, inverting only N's minimum-phase factor),

    C1 = (X + Q D) / (Y - Q N) = X/Y + g / (N_mp Y (1 - g N_r))       (Eq. 5)

and the sensitivity is ``S = D Y (1 - g N_r)`` (Eq. 6).  For N minimum phase
with no delay (N_r = 1) these are the thesis' formulas.  Because Q is stable,
C1 stabilises the nominal loop internally (Youla); the design still checks
every closed loop by its eigenvalues.

Realisation.  The controller is computed in closed form, not as the observer
structure:

    C1 = X/Y + H0(z) (z / (z - 1))^k,      H0 = b / (c_hat N_mp Y)

(from ``1 - g N_r = (1 - z^-1)^k c_hat / a``).  Every root of H0 is known
(its zeros: the placed poles of A + BF and A + LC, and the roots of b; its
poles: the roots of c_hat, N's zeros inside the unit circle, N_r's delays at
z = 0 and the central poles).  The DOB term is split exactly into
``sum_m r_m / (z - 1)^m`` and a stable rest (:func:`split_integrators`), so
the integrators are fed by the exact input codes: put after H0 they would
integrate its rounding k times and drift as n^k.  X/Y is the central
controller in pole-residue form (poles: the eigenvalues of A + LC + (B+LD)F).  Why closed form: its fixed-point realisation is
sections fed forward from the input, each rounded once, whose worst-case
bounds hold for every input; the observer structure feeds the quantised
command back into the observer states, which then have no input-independent
bound (and would break the proof's feed-forward structure).
"""
from __future__ import annotations

import math

import mpmath as mp
import numpy as np

from ..lti import Zpk, cancel_at_zero, exact_pole_residue, zpk_ss
from ..numerics import exact
from .blocks import Branch, IntegratorChain
from .coprime import Coprime
from .qfilter import QFilter

__all__ = ["dob_branches", "youla_response"]


def dob_h0(cp: Coprime, q: QFilter) -> Zpk:
    """``H0 = b / (c_hat N_mp Y)``, the DOB term without its k factors z / (z - 1) (Eq. 5).

    Every root is known: the Q-filter's (its Nyquist zeros at exactly -1), N's (N_mp's poles are
    the placed feedback poles, its zeros N's zeros inside the unit circle and the delays of N_r at
    z = 0) and Y's (its poles the placed observer poles, its zeros the central controller's poles).
    The placed delay poles at exactly z = 0 and N_r's delays cancel exactly, by count.
    """
    dt = cp.n.dt
    ratio = q.dob_ratio(dt)
    n_mp = cp.n_mp()
    y_zeros = exact.eigvals(cp.central.a)                 # zeros of Y: the central controller's poles
    y_poles = np.array(cp.observer_poles, dtype=complex) if cp.observer_poles else \
        exact.eigvals(cp.plant.a + np.outer(cp.l[:, 0], cp.plant.c[0]))
    zeros, poles = cancel_at_zero(list(ratio.z) + list(n_mp.p) + list(y_poles),
                                   list(ratio.p) + list(n_mp.z) + list(y_zeros))
    return Zpk.of(zeros, poles, ratio.gain / n_mp.gain, dt)


def _taylor_at_one(g: Zpk, count: int) -> list[float]:
    """The first ``count`` Taylor coefficients of ``g`` at z = 1, from its roots.

    ``g(1 + t) = g(1) exp(S(t))`` with ``S = sum_roots +-log(1 + t u)``, ``u = 1 / (1 - root)``
    (+ for zeros, - for poles): ``s_n = (-1)^(n+1) / n (sum_zeros u^n - sum_poles u^n)``, and the
    coefficients of the exponential by ``e_n = (1/n) sum_j j s_j e_(n-j)``.  Only products and
    sums of the roots, which are accurate: solving with ``I - A`` of a realisation was not (the
    poles within 0.013 of z = 1 of the DOB term put its residues 1e-10 off).
    """
    # in 40 digits (codegen.numerics.exact): numpy's complex powers and sums are CPU-dispatched
    with mp.workdps(exact.DPS):
        u_z = [1 / (1 - mp.mpc(r.real, r.imag)) for r in g.z]
        u_p = [1 / (1 - mp.mpc(r.real, r.imag)) for r in g.p]
        s = [mp.mpc(0)] + [mp.mpf((-1) ** (n + 1)) / n * (mp.fsum(u ** n for u in u_z) - mp.fsum(u ** n for u in u_p))
                           for n in range(1, count)]
        e = [mp.mpc(1)]
        for n in range(1, count):
            e.append(mp.fsum(j * s[j] * e[n - j] for j in range(1, n + 1)) / n)
        g1 = g.at_mp(mp.mpc(1))
        return [float((g1 * v).real) for v in e]


def split_integrators(h0: Zpk, k: int) -> tuple[tuple[float, ...], Zpk]:
    """``H0 (z/(z-1))^k = sum_m r_m / (z - 1)^m + rest(z)``, exactly, with no eigen-decomposition.

    With a realisation ``(A, B, C, D)`` of H0 (poles away from z = 1) and ``M = (I - A)^-1``,
    ``(G(z) - G(1)) / (z - 1) = (A, -M B, C, 0)`` for any such G, so the Taylor coefficients of
    H0 at z = 1 are ``h_0 = H0(1)``, ``h_j = C (-M)^j M B``, and writing ``(z/(z-1))^k = sum_i
    C(k, i) (z - 1)^-i``:

        r_m = sum_{i >= m} C(k, i) h_{i-m}          rest = (A, (I - M)^k B, C, D)

    The rest has H0's poles and realisation; only its input vector changes.  Its zeros are the
    eigenvalues of ``A - B C / D`` (H0 is biproper: g, N_mp and Y are), its gain D.
    """
    dt = h0.dt
    sys = zpk_ss(h0)
    a, b, c, d = (np.asarray(x, dtype=float) for x in (sys.A, sys.B, sys.C, sys.D))
    n = a.shape[0]
    m = exact.inv(np.eye(n) - a)
    h = _taylor_at_one(h0, k)
    residues = tuple(sum(math.comb(k, i) * h[i - mm] for i in range(mm, k + 1) if i - mm < len(h))
                     for mm in range(1, k + 1))
    b_rest = b
    for _ in range(k):
        b_rest = b_rest - exact.matmul(m, b_rest)
    if d[0, 0] == 0.0:
        raise ArithmeticError("the DOB term is strictly proper: its rest has no biproper zpk")
    zeros = exact.eigvals(a - np.outer(b_rest[:, 0], c[0]) / d[0, 0])
    return residues, Zpk.of(zeros, h0.poles, float(d[0, 0]), dt)


def dob_branches(cp: Coprime, q: QFilter | None) -> tuple:
    """C1 as branches: X/Y (pole-residue), the rest of the DOB term (zpk), and
    its integrators ``sum r_m / (z - 1)^m`` (an :class:`IntegratorChain`).

    Without a Q-filter the controller is the central one, X / Y.

    Raises
    ------
    ArithmeticError
        If the central controller has repeated poles (no parallel form).
    """
    dt = cp.n.dt
    central = exact_pole_residue(cp.central.a, cp.central.b, cp.central.c, cp.central.d, dt)
    if q is None:
        return (Branch(central),)
    residues, rest = split_integrators(dob_h0(cp, q), q.zeros_at_dc)
    return (Branch(central), Branch(rest), IntegratorChain(residues))


def youla_response(cp: Coprime, q: QFilter | None, z: np.ndarray) -> np.ndarray:
    """C1 from Eq. 4-5 evaluated directly, ``(X + Q D) / (Y - Q N)``, for checks."""
    x, y, n, d = cp.x.at(z), cp.y.at(z), cp.n.at(z), cp.d.at(z)
    if q is None:
        return x / y
    qq = y * q.at(z) / cp.n_mp().at(z)
    return (x + qq * d) / (y - qq * n)
