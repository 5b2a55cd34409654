"""The robust feedback controller with a disturbance observer (thesis Eq. 4-5).

With ``Q = Y g / N_mp`` (Eq. 4, inverting only N's minimum-phase factor),

    C1 = (X + Q D) / (Y - Q N) = X/Y + g / (N_mp Y (1 - g N_r))       (Eq. 5)

and the sensitivity is ``S = D Y (1 - g N_r)`` (Eq. 6).  For N minimum phase
with no delay (N_r = 1) these are the thesis' formulas.  Because Q is stable,
C1 stabilises the nominal loop internally (Youla); the design still checks
every closed loop by its eigenvalues.

Realisation.  The controller is computed in closed form, not as the observer
structure, and split exactly into integrators and a stable parallel part:

    C1 = X/Y + H0(z) z^k / (z - 1)^k,      H0 = b / (c_hat N_mp Y)

(from ``1 - g N_r = (1 - z^-1)^k c_hat / a``).  The k poles at z = 1 are put
there analytically; their residues come from the Taylor coefficients of
``H0(z) z^k`` at z = 1, and every other pole keeps its residue scaled by
``p^k / (p - 1)^k``.  Why closed form: its fixed-point realisation is a bank of
independent parallel sections, each rounded once, whose worst-case bounds
hold for every input; the observer structure feeds the quantised command back
into the observer states, which then have no input-independent bound (and
would break the proof's feed-forward structure).
"""
from __future__ import annotations

import math

import numpy as np

from ..lti import PoleResidue, Zpk, pole_residue_of_ss
from .coprime import Coprime, Ss
from .qfilter import QFilter

__all__ = ["dob_controller", "youla_response"]


def _zpk_ss(z: Zpk) -> Ss:
    from ..lti import zpk_ss
    sys = zpk_ss(z)
    return Ss(np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C), np.asarray(sys.D), z.dt)


def _series(*systems: Ss) -> Ss:
    """Cascade (SISO, commuting) of state spaces, block lower-triangular."""
    out = systems[0]
    for s in systems[1:]:
        n1, n2 = out.n, s.n
        a = np.block([[out.a, np.zeros((n1, n2))], [s.b @ out.c, s.a]])
        b = np.vstack([out.b, s.b @ out.d])
        c = np.hstack([s.d @ out.c, s.c])
        out = Ss(a, b, c, s.d @ out.d, out.dt)
    return out


def _fir_over(num: np.ndarray, den: np.ndarray, dt: float) -> Ss:
    """num(x)/den(x) (ascending in x = z^-1, den[0] != 0) as a state space."""
    import scipy.signal as sig
    length = max(len(num), len(den))
    n = np.pad(num, (0, length - len(num)))
    d = np.pad(den, (0, length - len(den)))
    a, b, c, dd = sig.tf2ss(n, d)   # descending in z with equal length: proper
    return Ss(a, b, c, dd, dt)


def _merge(terms: list[tuple[complex, complex]], tol: float = 1e-9) -> list[tuple[complex, complex]]:
    """Add the residues of poles that are the same (computed from the same matrix twice)."""
    out: list[list] = []
    for p, r in terms:
        for item in out:
            if abs(item[0] - p) <= tol * max(1.0, abs(p)):
                item[1] += r
                break
        else:
            out.append([p, r])
    return [(p, r) for p, r in out]


def dob_controller(cp: Coprime, q: QFilter | None) -> tuple[tuple[float, ...], PoleResidue]:
    """C1 as ``(integrator residues r_1..r_k, stable pole-residue part)``.

    Without a Q-filter the controller is the central one, X / Y.

    Raises
    ------
    ArithmeticError
        If two poles of the controller coincide (no parallel form).
    """
    dt = cp.n.dt
    central = pole_residue_of_ss(cp.central.a, cp.central.b, cp.central.c, cp.central.d, dt)
    if q is None:
        return (), central
    y_inv = Ss(cp.central.a, -(cp.plant.b + cp.l @ cp.plant.d), -cp.f, np.eye(1), dt)  # 1/Y
    n_mp_inv = _zpk_ss(cp.n_mp()).inverse()
    h0 = _series(_fir_over(q.b, q.c_hat, dt), n_mp_inv, y_inv)
    h0_pr = pole_residue_of_ss(h0.a, h0.b, h0.c, h0.d, dt)
    k = q.zeros_at_dc
    # Taylor coefficients at z = 1 of G(z) = z^k H0(z), H0 = d + sum r/(z-p) (+ conj).
    def h_derivative(m: int) -> float:
        total = complex(h0_pr.direct) if m == 0 else 0j
        for p, r in zip(h0_pr.poles, h0_pr.residues):
            term = r * (-1) ** m * math.factorial(m) / (1.0 - p) ** (m + 1)
            total += term + (np.conj(term) if p.imag != 0 else 0)
        return float(np.real(total))

    def g_coefficient(j: int) -> float:
        value = sum(math.comb(j, i) * (math.perm(k, i)) * h_derivative(j - i) for i in range(min(j, k) + 1))
        return value / math.factorial(j)

    integrators = tuple(g_coefficient(k - m) for m in range(1, k + 1))   # r_m multiplies 1/(z-1)^m
    rest_h = [(p, r * p ** k / (p - 1.0) ** k) for p, r in zip(h0_pr.poles, h0_pr.residues)]
    terms = _merge(list(zip(central.poles, central.residues)) + rest_h)
    rest = PoleResidue(central.direct + h0_pr.direct, tuple(p for p, _ in terms),
                       tuple(r for _, r in terms), dt)
    return integrators, rest


def youla_response(cp: Coprime, q: QFilter | None, z: np.ndarray) -> np.ndarray:
    """C1 from Eq. 4-5 evaluated directly, ``(X + Q D) / (Y - Q N)``, for checks."""
    x, y, n, d = cp.x.at(z), cp.y.at(z), cp.n.at(z), cp.d.at(z)
    if q is None:
        return x / y
    qq = y * q.at(z) / cp.n_mp().at(z)
    return (x + qq * d) / (y - qq * n)
