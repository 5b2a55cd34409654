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

import control as ct
import numpy as np
import scipy.linalg as sla

from ..lti import Zpk, invariant_zeros, pole_residue_of_ss, zpk_ss
from .blocks import Branch, IntegratorChain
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


def split_integrators(h0: Zpk, k: int) -> tuple[tuple[float, ...], Zpk]:
    """``H0 (z/(z-1))^k = sum_m r_m / (z - 1)^m + rest(z)``, exactly, by a similarity transform.

    The series realisation of H0 and the k accumulator stages is brought to
    real Schur form with the k eigenvalues at 1 first, then block-diagonalised
    by solving a Sylvester equation (well conditioned: H0's poles stay away
    from 1).  The unit block is ``I + N`` with N nilpotent, so its transfer is
    ``sum_j C N^j B / (z - 1)^(j+1)`` and ``r_m = C N^(m-1) B``.  The other block is
    ``rest``; its zeros are its invariant zeros (:func:`codegen.lti.invariant_zeros`), its poles H0's own.
    """
    dt = h0.dt
    sys = zpk_ss(h0)
    for _ in range(k):
        sys = ct.series(sys, ct.ss([[1.0]], [[1.0]], [[1.0]], [[1.0]], dt=dt))
    a, b, c, d = (np.asarray(x, dtype=float) for x in (sys.A, sys.B, sys.C, sys.D))
    t, z, dim = sla.schur(a, output="real", sort=lambda re, im: abs(re - 1.0) < 1e-9 and abs(im) < 1e-9)
    if dim != k:
        raise ArithmeticError(f"expected {k} poles at z = 1, found {dim}")
    t11, t12, t22 = t[:k, :k], t[:k, k:], t[k:, k:]
    x = sla.solve_sylvester(t11, -t22, -t12)
    bz, cz = z.T @ b, c @ z
    b1, b2 = bz[:k] - x @ bz[k:], bz[k:]
    c1, c2 = cz[:, :k], cz[:, :k] @ x + cz[:, k:]
    nil = t11 - np.eye(k)
    residues = tuple(float((c1 @ np.linalg.matrix_power(nil, m - 1) @ b1)[0, 0]) for m in range(1, k + 1))
    if abs(d[0, 0]) > 1e-12 * np.linalg.norm(b2) * np.linalg.norm(c2):
        # Biproper: the zeros are the poles of the inverse, eig(A - B C / D).
        zeros = list(np.linalg.eigvals(t22 - b2 @ c2 / d[0, 0]).astype(complex))
    else:
        zeros = list(invariant_zeros(t22, b2, c2, np.asarray(d, dtype=float).reshape(1, 1)))
    poles = list(h0.p)
    check = np.exp(1j * np.linspace(0.01, 3.1, 200))
    want = np.array([(c2 @ np.linalg.solve(v * np.eye(t22.shape[0]) - t22, b2) + d)[0, 0] for v in check])

    def fitted(zs: list, ps: list) -> tuple[Zpk, float]:
        shape = Zpk.of(zs, ps, 1.0, dt).at(check)
        gain = float(np.real(np.vdot(shape, want) / np.vdot(shape, shape)))
        rest = Zpk.of(zs, ps, gain, dt)
        return rest, float(np.max(np.abs(rest.at(check) - want) / np.abs(want)))

    rest, err = fitted(zeros, poles)
    # H0's poles at z = 0 (N_r's delays) come back with zeros scattered ~1e-3 around
    # them (a multiple root): the same delays.  Cancel them when that leaves the
    # response unchanged.
    at_zero = [p for p in poles if abs(p) < 1e-9]
    near = sorted((zr for zr in zeros if abs(zr) < 1e-2), key=abs)
    m = min(len(at_zero), len(near))
    if m:
        zs = list(zeros)
        for zr in near[:m]:
            zs.remove(zr)
        ps = list(poles)
        for p in at_zero[:m]:
            ps.remove(p)
        trial, trial_err = fitted(zs, ps)
        if trial_err < max(1e-7, 10 * err):
            rest, err = trial, trial_err
    if err > 1e-6:
        raise ArithmeticError(f"the rest of the DOB term is not reproduced by its zpk ({err:.2e})")
    return residues, rest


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
    central = pole_residue_of_ss(cp.central.a, cp.central.b, cp.central.c, cp.central.d, dt)
    if q is None:
        return (Branch(central),)
    bc = _poly_ratio_zpk(q.b, q.c_hat, dt)
    n_mp = cp.n_mp()
    y_zeros = np.linalg.eigvals(cp.central.a)            # zeros of Y
    y_poles = np.linalg.eigvals(cp.plant.a + cp.l @ cp.plant.c)
    h0 = Zpk.of(np.concatenate([bc.z, n_mp.p, y_poles]), np.concatenate([bc.p, n_mp.z, y_zeros]),
                bc.gain / n_mp.gain, dt)
    residues, rest = split_integrators(h0, q.zeros_at_dc)
    return (Branch(central), Branch(rest), IntegratorChain(residues))


def youla_response(cp: Coprime, q: QFilter | None, z: np.ndarray) -> np.ndarray:
    """C1 from Eq. 4-5 evaluated directly, ``(X + Q D) / (Y - Q N)``, for checks."""
    x, y, n, d = cp.x.at(z), cp.y.at(z), cp.n.at(z), cp.d.at(z)
    if q is None:
        return x / y
    qq = y * q.at(z) / cp.n_mp().at(z)
    return (x + qq * d) / (y - qq * n)
