"""Doubly coprime factorisation of the discrete plant (thesis Eq. 4-7, Fig. 2.2).

The design is done in discrete time, on the plant the ISR actually controls:
the ZOH plant with the computation delay in front, ``P(z) = z^-d P_zoh(z)``,
so the delay and the sampling zeros are part of every factor.  With a state
feedback ``u = F x_hat`` and an observer gain L (both stabilising),

    N = (A + BF, B, C + DF, D)        D = (A + BF, B, F, 1)
    X = (A + LC, L, F, 0)             Y = (A + LC, -(B + LD), F, 1)

satisfy P = N / D and the Bezout identity X N + Y D = 1 (Zhou, Doyle &
Glover, Thm. 5.9, with the thesis' names: its D is Zhou's M).  The central
controller X / Y is the observer-based controller ``(A + LC + (B+LD)F, L, F, 0)``
in negative feedback.

N's zeros are the plant's zeros: the thesis' PZT has a right-half-plane pair
near 4.87 kHz, and ZOH sampling adds zeros outside the unit circle (one near
-3.7 for the VCM, whose relative degree is 3; Park et al., arXiv 1901.08722).
N^-1 would be unstable, so N is split as ``N = N_mp N_r``: N_mp holds the
zeros strictly inside the unit circle and is inverted by the DOB; N_r is the
non-invertible rest, ``z^-rd prod (1 - z_u z^-1)/(1 - z_u)`` over the zeros
z_u on or outside the unit circle and rd the relative degree, with N_r(1) = 1.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct
import mpmath as mp
import numpy as np

from ..errors import DesignError
from ..numerics import decide, exact
from ..lti import Ss, Zpk
from ..plant import ConditionedPlant
from ..spec import GainMethod, GainSpec

__all__ = ["Ss", "Coprime", "delayed_plant", "feedback_gain", "observer_gain", "factorize"]


def delayed_plant(plant: ConditionedPlant, delay: int) -> Ss:
    """``z^-delay`` times the ZOH plant: the plant states, then a chain of delay states."""
    n = plant.ad.shape[0]
    a = np.zeros((n + delay, n + delay))
    a[:n, :n] = plant.ad
    a[:n, n + delay - 1] = plant.bd[:, 0]
    for i in range(1, delay):
        a[n + i, n + i - 1] = 1.0
    b = np.zeros((n + delay, 1))
    b[n, 0] = 1.0
    c = np.zeros((1, n + delay))
    c[0, :n] = plant.cd[0]
    c[0, n + delay - 1] = plant.dd[0, 0]
    return Ss(a, b, c, np.zeros((1, 1)), 1.0 / plant.fs_hz)


def _z_poles(spec: GainSpec, n_plant: int, delay: int, dt: float, field: str) -> np.ndarray:
    count = sum(1 if p.damping is None else 2 for p in spec.poles)
    if count != n_plant:
        raise DesignError(field, f"needs {n_plant} pole targets (the plant's order; a pair with a damping "
                          f"counts as two, a target without one is a real pole), got {count}")
    out = []
    for p in spec.poles:
        w = 2 * math.pi * p.freq_hz
        if p.damping is None:
            out.append(exact.exp_complex(-w * dt))
        else:
            s = complex(-p.damping * w, w * math.sqrt(1.0 - p.damping ** 2))
            top = exact.exp_complex(s * dt)
            out.extend([top, top.conjugate()])
    out = np.array(out + [0.0] * delay, dtype=complex)
    # the delay states' targets are one root at z = 0 of multiplicity ``delay`` (a dead-beat delay
    # chain), which Ackermann's formula places like any other: only the plant's must be distinct
    for i in range(len(out) - delay):
        for j in range(i + 1, len(out)):
            if out[i] == out[j] or not decide(f"{field}: targets {i + 1} and {j + 1}, distance against 1e-9", field,
                                              abs(out[i] - out[j]), 1e-9):
                raise DesignError(field, f"two pole targets coincide (z = {complex(out[i]):.6g}); the plant's "
                                  "targets must be distinct: the controller's parallel sections need simple poles")
    return out


def _placement_miss(got: np.ndarray, poles: np.ndarray, delay: int) -> float:
    """How far the eigenvalues ``got`` of the placed loop are from the targets ``poles`` (the plant's,
    then the ``delay`` states' at z = 0): the largest distance, each distinct target to its own
    eigenvalue, and for the delay states' ``delay``-fold root at 0 the largest ``|lambda|^delay`` of
    the ``delay`` eigenvalues nearest 0.  A ``d``-fold root is a Jordan block, whose computed
    eigenvalues scatter by the ``d``-th root of the rounding (1e-5 for three delay states in
    double), so their distance would refuse a placement that is right; its ``d``-th power is
    the rounding itself, as a simple root's distance is.  The plant's targets and the other
    eigenvalues are paired by distance both ways (each to the nearest of the other set), not by
    sorting, which pairs a conjugate pair crosswise when their real parts differ in the last digit."""
    by_size = np.argsort(np.abs(got), kind="stable")
    cluster, rest = got[by_size[:delay]], got[by_size[delay:]]
    plant_targets = np.asarray(poles[:len(poles) - delay], dtype=complex)
    simple = 0.0
    if len(rest):
        gap = np.abs(rest[:, None] - plant_targets[None, :])
        simple = float(max(gap.min(axis=0).max(), gap.min(axis=1).max()))
    return float(max(simple, np.max(np.abs(cluster) ** delay, initial=0.0)))


def _uncontrollable(a: np.ndarray, b: np.ndarray) -> list[complex]:
    """Eigenvalues failing the PBH rank test [lambda I - A, B]."""
    bad = []
    b = b / np.linalg.norm(b)   # the test must not depend on the output's unit (m vs mm)
    scale = max(np.linalg.norm(a, 2), 1.0)
    eig = sorted((complex(v) for v in np.linalg.eigvals(a)), key=lambda v: (abs(v), -v.imag))
    for i, lam in enumerate(eig):
        m = np.hstack([lam * np.eye(a.shape[0]) - a, b])
        if not decide(f"coprime: mode {i + 1} of {len(eig)}, PBH rank test against 1e-10 of ||A||", "controller.robust",
                      np.linalg.svd(m, compute_uv=False)[-1] / scale, 1e-10):
            bad.append(complex(lam))
    return bad


def _gain(a: np.ndarray, b: np.ndarray, spec: GainSpec, n_plant: int, delay: int, dt: float,
          weight: np.ndarray, field: str, what: str) -> tuple[np.ndarray, np.ndarray]:
    """K with a - b K stable (pole placement or LQR), and the poles of a - b K: the targets
    themselves for pole placement (exact, the delay states' at exactly z = 0), the eigenvalues
    for LQR."""
    bad = _uncontrollable(a, b)
    if bad:
        lam = bad[0]
        f_hz = abs(np.log(lam) * (1.0 / dt)) / (2 * math.pi) if lam != 0 else float("inf")
        raise DesignError(field, f"the plant mode at z = {lam:.6g} ({f_hz:.1f} Hz) is {what}: "
                          "no gain can move it (a pole the model's zeros cancel: remove the pair from the model)")
    if spec.method is GainMethod.POLES:
        poles = _z_poles(spec, n_plant, delay, dt, field)
        k = _ackermann(a, b, poles)
        if not decide(f"{field}: pole placement's largest miss against 1e-6", field,
                      _placement_miss(np.linalg.eigvals(a - np.outer(b[:, 0], k[0])), poles, delay), 1e-6,
                      above=False):
            raise DesignError(field, "pole placement could not reach the targets accurately")
        return k, poles
    try:
        k, _s, _e = ct.dlqr(a, b, spec.q * weight, np.array([[spec.r]]), method="scipy")
    except Exception as exc:  # scipy raises several types (LinAlgError, ValueError)
        raise DesignError(field, f"the LQR problem has no stabilising solution ({exc})") from None
    k = np.asarray(k)
    return k, np.linalg.eigvals(a - b @ k)


def _ackermann(a: np.ndarray, b: np.ndarray, poles: np.ndarray) -> np.ndarray:
    """The single-input K with eig(A - B K) = ``poles``: Ackermann's formula ``K = e_n'
    [B, AB, ..., A^(n-1) B]^-1 phi(A)``, ``phi`` the target polynomial, in 60-digit arithmetic (the
    controllability matrix of a plant sampled at 54 kHz has a condition number near 1e20, and in
    double precision the formula is hopeless; in 60 digits it is exact to double, and the same
    on every machine, which a QR-based placement on LAPACK is not)."""
    import mpmath as mp
    n = a.shape[0]
    with mp.workdps(60):
        A = mp.matrix([[mp.mpf(float(x)) for x in row] for row in a])
        col = mp.matrix([[mp.mpf(float(x))] for x in b[:, 0]])
        ctrb = mp.matrix(n, n)
        for j in range(n):
            for i in range(n):
                ctrb[i, j] = col[i]
            col = A * col
        phi = mp.eye(n)
        for p in poles:
            phi = phi * (A - mp.mpc(complex(p).real, complex(p).imag) * mp.eye(n))
        last = mp.matrix(1, n)
        last[0, n - 1] = 1
        k = last * mp.inverse(ctrb) * phi
        return np.array([[float(mp.re(k[0, j])) for j in range(n)]])


def feedback_gain(p: Ss, spec: GainSpec, n_plant: int, delay: int, field: str) -> tuple[np.ndarray, np.ndarray]:
    """F (1 x n) with A + B F stable, and the poles of A + B F (see :func:`_gain`)."""
    k, poles = _gain(p.a, p.b, spec, n_plant, delay, p.dt, p.c.T @ p.c, field, "uncontrollable")
    return -k, poles


def observer_gain(p: Ss, spec: GainSpec, n_plant: int, delay: int, field: str) -> tuple[np.ndarray, np.ndarray]:
    """L (n x 1) with A + L C stable (the dual problem), and the poles of A + L C."""
    k, poles = _gain(p.a.T, p.c.T, spec, n_plant, delay, p.dt, p.b @ p.b.T, field, "unobservable")
    return -k.T, poles


@dataclass(frozen=True)
class Coprime:
    """The factorisation and its split ``N = N_mp N_r``."""

    plant: Ss
    f: np.ndarray
    l: np.ndarray
    n: Ss
    d: Ss
    x: Ss
    y: Ss
    central: Ss            #: X / Y, the observer-based controller (negative feedback)
    relative_degree: int   #: of N, in samples
    zeros_inside: tuple[complex, ...]
    zeros_outside: tuple[complex, ...]
    nr: np.ndarray         #: N_r in ascending powers of z^-1
    #: Poles of A + B F (those of N and D) and of A + L C (of X and Y): the placed targets, exactly
    #: (the delay states' at z = 0), or the eigenvalues for an LQR gain.
    feedback_poles: tuple[complex, ...] = ()
    observer_poles: tuple[complex, ...] = ()

    def nr_at(self, z: np.ndarray) -> np.ndarray:
        return np.polyval(self.nr[::-1], 1.0 / np.asarray(z, dtype=complex))

    def nr_at_exact(self, z: complex) -> complex:
        """:meth:`nr_at` at one point in 40 digits, rounded once."""
        with mp.workdps(exact.DPS):
            return complex(self._nr_mp(mp.mpc(complex(z).real, complex(z).imag)))

    def _nr_mp(self, z):
        """N_r at ``z`` (an ``mp.mpc``) in the caller's precision: Horner in 1 / z."""
        x = 1 / z
        nr = mp.mpc(0)
        for coef in self.nr[::-1]:
            nr = nr * x + mp.mpf(float(coef))
        return nr

    def n_mp(self) -> Zpk:
        """N / N_r: biproper, stable and minimum phase.

        Its zeros are N's zeros inside the unit circle and, from 1 / N_r,
        ``relative_degree + len(zeros_outside)`` zeros at z = 0.
        """
        poles = np.array(self.feedback_poles, dtype=complex) if self.feedback_poles else np.linalg.eigvals(self.n.a)
        zeros = self.zeros_inside + (0j,) * (self.relative_degree + len(self.zeros_outside))
        shape = Zpk.of(zeros, poles, 1.0, self.n.dt)
        probe = exact.exp_complex(0.37j)
        x = exact.solve_complex(probe * np.eye(self.n.n) - self.n.a, self.n.b)
        n_at = complex((exact.matmul(self.n.c, x.real) + 1j * exact.matmul(self.n.c, x.imag))[0, 0]) + self.n.d[0, 0]
        with mp.workdps(exact.DPS):
            at = mp.mpc(probe.real, probe.imag)
            gain = complex(mp.mpc(n_at.real, n_at.imag) / self._nr_mp(at) / shape.at_mp(at))
        return Zpk.of(zeros, poles, float(np.real(gain)), self.n.dt)

    def bezout_error(self, z: np.ndarray) -> float:
        return float(np.max(np.abs(self.x.at(z) * self.n.at(z) + self.y.at(z) * self.d.at(z) - 1.0)))


#: How far inside the unit circle a zero of N must be for the DOB to invert it.
ON_CIRCLE = 1e-9


def _nr(rd: int, outside: tuple[complex, ...]) -> np.ndarray:
    """``N_r = x^rd prod (1 - z_u x) / (1 - z_u)`` in ascending powers of ``x = z^-1``, expanded in
    40 digits (a complex pair's product is real)."""
    import mpmath as mp
    with mp.workdps(40):
        c = [mp.mpc(0)] * rd + [mp.mpc(1)]
        for zu in outside:
            u = mp.mpc(zu.real, zu.imag)
            c = [(a - u * b) / (1 - u) for a, b in zip(c + [mp.mpc(0)], [mp.mpc(0)] + c)]
        return np.array([float(x.real) for x in c])


def factorize(p: Ss, f: np.ndarray, l: np.ndarray, feedback_poles=(), observer_poles=()) -> Coprime:
    """The doubly coprime factors for stabilising F and L, and the split of N.

    ``feedback_poles`` and ``observer_poles``: the poles F and L place (:func:`feedback_gain`), kept
    exactly for the factors' zpk forms (default: the eigenvalues)."""
    a, b, c, d = p.a, p.b, p.c, p.d
    one = np.eye(1)
    # rank-one products elementwise (np.outer): one rounded product per entry, on every machine
    bf, lc = np.outer(b[:, 0], f[0]), np.outer(l[:, 0], c[0])
    n_ss = Ss(a + bf, b, c + d @ f, d, p.dt)
    d_ss = Ss(a + bf, b, f, one, p.dt)
    x_ss = Ss(a + lc, l, f, np.zeros((1, 1)), p.dt)
    y_ss = Ss(a + lc, -(b + l * d[0, 0]), f, one, p.dt)
    central = Ss(a + lc + np.outer((b + l * d[0, 0])[:, 0], f[0]), l, f, np.zeros((1, 1)), p.dt)
    # N's zeros are the plant's (F moves none): found on the plant itself, in 40 digits
    zeros = sorted((complex(z) for z in exact.siso_zeros(a, b, c, d)), key=lambda z: (abs(z), -z.imag))
    rd = p.n - len(zeros)
    # inverted only if inside the circle by more than ON_CIRCLE: a zero closer to it (a double
    # integrator's ZOH zero, exactly at z = -1, computed 1e-16 off it) is on it, and its inverse
    # would be a pole the 32-bit coefficients cannot tell from a marginally stable one
    inside = tuple(z for i, z in enumerate(zeros) if decide(
        f"coprime: zero {i + 1} of {len(zeros)} of N, |z| against the unit circle (inverted by the DOB or not)",
        "controller.robust", abs(z), 1.0 - ON_CIRCLE, scale=abs(z), above=False))
    outside = tuple(z for z in zeros if z not in inside)
    nr = _nr(rd, outside)
    return Coprime(plant=p, f=f, l=l, n=n_ss, d=d_ss, x=x_ss, y=y_ss, central=central,
                   relative_degree=rd, zeros_inside=inside, zeros_outside=outside, nr=np.real(nr),
                   feedback_poles=tuple(complex(v) for v in feedback_poles),
                   observer_poles=tuple(complex(v) for v in observer_poles))
