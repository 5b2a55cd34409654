"""The robust feedback controller with a disturbance observer (thesis Eq. 4-5).

With ``Q = Y g / N_mp`` (Eq. 4, inverting only N's minimum-phase factor),

    C1 = (X + Q D) / (Y - Q N) = X/Y + g / (N_mp Y (1 - g N_r))       (Eq. 5)

and the sensitivity is ``S = D Y (1 - g N_r)`` (Eq. 6).  For N minimum phase
with no delay (N_r = 1) these are the thesis' formulas.  Because Q is stable,
C1 stabilises the nominal loop internally (Youla); the design still checks
every closed loop by its eigenvalues.

Realisation.  The controller is computed in closed form, not as the observer
structure, as two branches whose every root is known analytically:

    C1 = X/Y + H0(z) (z / (z - 1))^k,      H0 = b / (c_hat N_mp Y)

(from ``1 - g N_r = (1 - z^-1)^k c_hat / a``).  X/Y is the central
controller in pole-residue form (its poles are the eigenvalues of
A + LC + (B+LD)F); H0's zeros are the placed poles (of A + BF and A + LC) and
the roots of b, its poles the roots of c_hat, N's zeros inside the unit circle,
N_r's delays (z = 0) and the central poles.  The k accumulators carry the
poles at exactly z = 1.  Why closed form: its fixed-point realisation is
sections fed forward from the input, each rounded once, whose worst-case
bounds hold for every input; the observer structure feeds the quantised
command back into the observer states, which then have no input-independent
bound (and would break the proof's feed-forward structure).
"""
from __future__ import annotations

import numpy as np

from ..lti import Zpk, pole_residue_of_ss
from .blocks import Branch
from .coprime import Coprime
from .qfilter import QFilter

__all__ = ["dob_branches", "youla_response"]


def _poly_ratio_zpk(num: np.ndarray, den: np.ndarray, dt: float) -> Zpk:
    """num(x)/den(x) (ascending in x = z^-1, den[0] != 0) as a zpk in z."""
    length = max(len(num), len(den))
    n = np.pad(np.asarray(num, dtype=float), (0, length - len(num)))
    d = np.pad(np.asarray(den, dtype=float), (0, length - len(den)))
    lead = np.flatnonzero(n)[0]
    return Zpk.of(np.roots(n[lead:]) if length - lead > 1 else [], np.roots(d) if length > 1 else [],
                  n[lead] / d[0], dt)


def dob_branches(cp: Coprime, q: QFilter | None) -> tuple[Branch, ...]:
    """C1 as branches: X/Y (pole-residue), and H0 (zpk) into k accumulators.

    Without a Q-filter the controller is the central one, X / Y.

    Raises
    ------
    ArithmeticError
        If the central controller has repeated poles (no parallel form).
    """
    dt = cp.n.dt
    central = pole_residue_of_ss(cp.central.a, cp.central.b, cp.central.c, cp.central.d, dt)
    if q is None:
        return (Branch(central),)
    bc = _poly_ratio_zpk(q.b, q.c_hat, dt)
    n_mp = cp.n_mp()
    y_zeros = np.linalg.eigvals(cp.central.a)            # zeros of Y
    y_poles = np.linalg.eigvals(cp.plant.a + cp.l @ cp.plant.c)
    h0 = Zpk.of(np.concatenate([bc.z, n_mp.p, y_poles]), np.concatenate([bc.p, n_mp.z, y_zeros]),
                bc.gain / n_mp.gain, dt)
    return (Branch(central), Branch(h0, q.zeros_at_dc))


def youla_response(cp: Coprime, q: QFilter | None, z: np.ndarray) -> np.ndarray:
    """C1 from Eq. 4-5 evaluated directly, ``(X + Q D) / (Y - Q N)``, for checks."""
    x, y, n, d = cp.x.at(z), cp.y.at(z), cp.n.at(z), cp.d.at(z)
    if q is None:
        return x / y
    qq = y * q.at(z) / cp.n_mp().at(z)
    return (x + qq * d) / (y - qq * n)
