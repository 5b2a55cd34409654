"""Small, well-conditioned LTI building blocks shared by the design stages.

Transfer functions are carried as zeros/poles/gain (:class:`Zpk`), never as
polynomial coefficients of high degree: the poles of these loops sit within
1e-3 of z = 1, where polynomial coefficients lose every significant digit.
State spaces are assembled from first- and second-order sections in series.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct
import mpmath as mp
import numpy as np
import scipy.linalg as sla
import scipy.signal as ss

__all__ = ["cancel_at_zero", "ss_response", "Zpk", "Ss", "PoleResidue", "pole_residue_of_ss", "exact_pole_residue", "zpk_ss", "integrator_ss", "sections_of",
           "section_groups", "match_roots", "pencil_zeros", "invariant_zeros", "cancel_common", "zpk_matching"]


def _as_roots(values) -> tuple[complex, ...]:
    return tuple(complex(v) for v in np.atleast_1d(np.asarray(values, dtype=complex)))


@dataclass(frozen=True)
class Zpk:
    """k * prod(x - z) / prod(x - p), x = s (``dt is None``) or z (``dt = T``)."""

    zeros: tuple[complex, ...]
    poles: tuple[complex, ...]
    gain: float
    dt: float | None = None

    @staticmethod
    def of(zeros, poles, gain: float, dt: float | None = None) -> "Zpk":
        return Zpk(_as_roots(zeros), _as_roots(poles), float(gain), dt)

    @property
    def z(self) -> np.ndarray:
        return np.array(self.zeros, dtype=complex)

    @property
    def p(self) -> np.ndarray:
        return np.array(self.poles, dtype=complex)

    def at(self, x: np.ndarray) -> np.ndarray:
        """Evaluate at complex points x (s or z)."""
        x = np.asarray(x, dtype=complex)
        out = np.full(x.shape, self.gain, dtype=complex)
        for zr in self.zeros:
            out = out * (x - zr)
        for pr in self.poles:
            out = out / (x - pr)
        return out

    def at_mp(self, x):
        """:meth:`at` at one point in mpmath (``x`` an ``mp.mpc``, in the caller's precision): pure
        Python arithmetic, the same digits on every machine (numpy's complex multiply uses FMA where
        the CPU has it)."""
        out = mp.mpc(self.gain)
        for zr in self.zeros:
            out *= x - mp.mpc(zr.real, zr.imag)
        for pr in self.poles:
            out /= x - mp.mpc(pr.real, pr.imag)
        return out

    def response(self, w: np.ndarray) -> np.ndarray:
        """Frequency response at w (rad/s)."""
        w = np.asarray(w, dtype=float)
        return self.at(1j * w if self.dt is None else np.exp(1j * w * self.dt))

    def dc_gain(self) -> float:
        return self.at_exact(0.0 if self.dt is None else 1.0).real

    def at_exact(self, x: complex) -> complex:
        """:meth:`at` at one point in 40 digits, rounded once (:meth:`at_mp`)."""
        from .numerics.exact import DPS
        x = complex(x)
        with mp.workdps(DPS):
            return complex(self.at_mp(mp.mpc(x.real, x.imag)))


def cancel_common(poles, zeros, tol: float) -> tuple[list[complex], list[complex]]:
    """Poles and zeros with each zero that lies within ``tol`` (relative, floor 1) of a pole removed with it."""
    p, z = [complex(x) for x in poles], []
    for zr in zeros:
        j = next((i for i, pr in enumerate(p) if abs(pr - zr) <= tol * max(1.0, abs(pr))), None)
        if j is None:
            z.append(complex(zr))
        else:
            p.pop(j)
    return p, z


def zpk_matching(zeros, poles, value: complex, probe: complex, dt: float | None) -> Zpk:
    """The zpk with these roots whose (real) gain makes it equal ``value`` at ``probe``."""
    shape = Zpk.of(zeros, poles, 1.0, dt).at(np.array([probe]))[0]
    return Zpk.of(zeros, poles, float(np.real(value / shape)), dt)


def match_roots(roots: np.ndarray) -> list[tuple[complex, ...]]:
    """Group roots into conjugate pairs (upper half plane first) and real roots."""
    rest = list(np.asarray(roots, dtype=complex))
    groups: list[tuple[complex, ...]] = []
    while rest:
        r = rest.pop(0)
        if abs(r.imag) <= 1e-12 * max(abs(r), 1.0):
            groups.append((complex(r.real, 0.0),))
            continue
        j = int(np.argmin([abs(q - np.conj(r)) for q in rest]))
        q = rest.pop(j)
        top = r if r.imag > 0 else q
        groups.append((top, np.conj(top)))
    return groups


#: Real roots closer than this (on the unit-disc scale) go into one section together.
CLUSTER_GAP = 1e-3


def _clustered(groups: list[tuple[complex, ...]], what: str) -> list[tuple[complex, ...]]:
    """Real roots within ``CLUSTER_GAP`` of each other paired into one group, like a conjugate pair.

    Two real roots a distance g apart are each found with an error of about eps / g, their sum and
    product with about eps: kept in one section, its coefficients are as accurate as the
    transfer function (the DOB term has zeros at 4.8e-7 and -6.8e-7, each 4e-4 uncertain).
    Exactly equal roots (repeated by construction) need no grouping.
    """
    from .numerics import decide
    reals = sorted(g[0].real for g in groups if len(g) == 1)
    out = [g for g in groups if len(g) == 2]
    i = 0
    while i < len(reals):
        if i + 1 < len(reals) and reals[i + 1] != reals[i] and not decide(
                f"{what}: real roots {i + 1} and {i + 2} of {len(reals)}, gap against the cluster gap",
                "controller", reals[i + 1] - reals[i], CLUSTER_GAP, scale=1.0):
            out.append((complex(reals[i]), complex(reals[i + 1])))
            i += 2
        else:
            out.append((complex(reals[i]),))
            i += 1
    return out


def _nearest(values: list[complex], centre: complex, what: str) -> int:
    """Index of the value nearest ``centre``; a near tie with a different value is a decision
    (an exact tie, a repeated root, is not: either gives the same section)."""
    from .numerics import decide
    dist = [abs(v - centre) for v in values]
    order = sorted(range(len(values)), key=lambda i: (dist[i], values[i].real, values[i].imag))
    if len(order) > 1 and values[order[1]] != values[order[0]]:
        decide(f"{what}: nearest against second nearest", "controller", dist[order[1]] - dist[order[0]], 0.0)
    return order[0]


def section_groups(zpk: Zpk) -> list[tuple[tuple[complex, ...], list[complex]]]:
    """Poles and zeros grouped into first- and second-order sections.

    One section per real pole or complex pole pair; zeros go to the nearest
    poles, from the pole closest to the unit circle down; complex zero pairs
    left over are carried by two real poles merged into one section, the
    fastest first.  Returned in increasing pole radius (scipy's ``zpk2sos``
    order), except that an exact zero at z = 1 with a pole at z = 0 (a pure
    difference) comes last.  Complex zeros always stay with their conjugates.
    """
    rest = zpk
    # An exact zero at z = 1 with a pole at z = 0 is a pure difference x[n] - x[n-1]:
    # kept apart, it is placed last (see codegen.fixedpoint.network).
    if 1.0 in rest.zeros and 0j in rest.poles:
        zeros = list(rest.zeros)
        zeros.remove(1.0)
        poles = list(rest.poles)
        poles.remove(0j)
        inner = Zpk(tuple(zeros), tuple(poles), rest.gain, rest.dt)
        return section_groups(inner) + [((0j,), [1.0 + 0j])]
    pole_groups = sorted(_clustered(match_roots(rest.p), "sections: poles"), key=lambda g: max(abs(v) for v in g))
    zero_groups = _clustered(match_roots(rest.z), "sections: zeros")
    complex_zeros = [g for g in zero_groups if len(g) == 2]
    real_zeros = [g[0] for g in zero_groups if len(g) == 1]
    # Pair from the pole closest to the unit circle down (it matters most).
    assigned: dict[int, list[complex]] = {}
    order = sorted(range(len(pole_groups)), key=lambda i: (-max(abs(v) for v in pole_groups[i]),
                                                          -pole_groups[i][0].imag, pole_groups[i][0].real))
    merged: set[int] = set()
    for rank, i in enumerate(order):
        group = pole_groups[i]
        centre = group[0]
        what = f"sections: pole group {rank + 1} of {len(order)}"
        if len(group) == 2:
            if complex_zeros:
                j = _nearest([g[0] for g in complex_zeros], centre, f"{what}, its zero pair")
                assigned[i] = list(complex_zeros.pop(j))
            else:
                take = []
                for _ in range(min(2, len(real_zeros))):
                    j = _nearest(real_zeros, centre, f"{what}, its real zero {len(take) + 1}")
                    take.append(real_zeros.pop(j))
                assigned[i] = take
        elif real_zeros:
            j = _nearest(real_zeros, centre, f"{what}, its real zero")
            assigned[i] = [real_zeros.pop(j)]
        else:
            assigned[i] = []
    if complex_zeros:
        # Complex zero pairs left over but only real poles to carry them: put
        # two real poles into one second-order section per pair, the fastest
        # first (poles at z = 0 give a section with no recursion, hence no
        # noise gain; two slow poles would amplify its rounding ~1/(1-p)^2).
        singles = sorted((i for i in order if len(pole_groups[i]) == 1 and not assigned[i]),
                         key=lambda i: abs(pole_groups[i][0]))
        for pair in sorted(complex_zeros, key=lambda g: max(abs(v) for v in g)):   # the smallest with the fastest
            if len(singles) < 2:
                raise ValueError("cannot section the zeros: improper transfer function")
            i, k = singles.pop(0), singles.pop(0)
            pole_groups[i] = (pole_groups[i][0], pole_groups[k][0])
            assigned[i] = list(pair)
            merged.add(k)
    groups = [(pole_groups[i], assigned.get(i, [])) for i in range(len(pole_groups)) if i not in merged]
    groups = [(pole_groups[i], assigned.get(i, [])) for i in range(len(pole_groups)) if i not in merged]
    # Real zeros still left go to the nearest section with room for them.
    for z in sorted(real_zeros, key=lambda v: -abs(v)):
        room = [g for g in groups if len(g[1]) < len(g[0])]
        if not room:
            raise ValueError("cannot section the zeros: improper transfer function")
        min(room, key=lambda g: min(abs(p - z) for p in g[0]))[1].append(z)
    groups.sort(key=lambda g: max(abs(p) for p in g[0]))
    return groups


def sections_of(zpk: Zpk) -> np.ndarray:
    """Second-order sections ``[b0, b1, b2, a0, a1, a2]`` (scipy layout)."""
    analog = zpk.dt is None
    return ss.zpk2sos(zpk.z, zpk.p, zpk.gain, pairing=None if analog else "nearest",
                      analog=analog) if zpk.poles or zpk.zeros else np.array([[zpk.gain, 0, 0, 1, 0, 0]])


def _section_ss(poles: tuple[complex, ...], zeros: list[complex]) -> tuple[np.ndarray, ...]:
    """``prod(x - z) / prod(x - p)`` (one or two poles, no more zeros than poles) in a well-conditioned form.

    A complex pair ``sigma +- j w`` is the rotation block ``[[sigma, w], [-w, sigma]]`` (a normal
    matrix: its eigenvalues are as well conditioned as eigenvalues get); real poles are a
    lower-triangular chain (well defined even for a repeated pole).  The strictly proper part's
    numerator is formed from the roots' sums and products, and B and C are balanced in size.
    """
    d = 1.0 if len(zeros) == len(poles) else 0.0
    if len(poles) == 1:
        p = poles[0].real
        r = (p - zeros[0].real) if zeros else 1.0
        beta = math.sqrt(abs(r)) or 1.0
        return np.array([[p]]), np.array([[beta]]), np.array([[r / beta]]), np.array([[d]])
    s1, s2 = (poles[0] + poles[1]).real, (poles[0] * poles[1]).real
    if len(zeros) == 2:
        n1, n0 = s1 - (zeros[0] + zeros[1]).real, (zeros[0] * zeros[1]).real - s2
    elif len(zeros) == 1:
        n1, n0 = 1.0, -zeros[0].real
    else:
        n1, n0 = 0.0, 1.0
    top = poles[0] if poles[0].imag >= 0 else poles[1]
    if top.imag != 0.0:
        sigma, w = top.real, top.imag
        a = np.array([[sigma, w], [-w, sigma]])
        c = np.array([n1, -(n0 + n1 * sigma) / w])
    else:
        p1, p2 = poles[0].real, poles[1].real
        a = np.array([[p1, 0.0], [1.0, p2]])
        c = np.array([n1, n0 + n1 * p2])
    beta = math.sqrt(float(np.max(np.abs(c)))) or 1.0
    return a, np.array([[beta], [0.0]]), (c / beta).reshape(1, 2), np.array([[d]])


def zpk_ss(zpk: Zpk) -> ct.StateSpace:
    """A python-control state space of ``zpk`` built as a series of sections.

    Each section (:func:`section_groups`) is realised on its own (at most 2
    states, :func:`_section_ss`), so no polynomial of degree above two is ever
    formed; the gain is applied at the output.
    """
    dt = 0 if zpk.dt is None else zpk.dt
    a, b, c, d = np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[1.0]])
    for poles, zeros in section_groups(zpk):
        a2, b2, c2, d2 = _section_ss(tuple(poles), list(zeros))
        n, m = a.shape[0], a2.shape[0]
        a = np.block([[a, np.zeros((n, m))], [b2 @ c, a2]])
        b = np.vstack([b, b2 @ d])
        c = np.hstack([d2 @ c, c2])
        d = d2 @ d
    return ct.ss(a, b, zpk.gain * c, zpk.gain * d, dt=dt)


def integrator_ss(residue: float, dt: float | None) -> ct.StateSpace:
    """r/s (continuous) or r/(z - 1) (discrete) as a one-state system."""
    if dt is None:
        return ct.ss([[0.0]], [[1.0]], [[residue]], [[0.0]])
    return ct.ss([[1.0]], [[1.0]], [[residue]], [[0.0]], dt=dt)


def pencil_zeros(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, rtol: float = 1e-6) -> np.ndarray:
    """Finite invariant zeros of a SISO (a, b, c, d): eigenvalues of the Rosenbrock pencil.

    The pencil also has as many infinite eigenvalues as the relative degree.
    QZ returns them as pairs (alpha, beta) with beta = 0, or nearly so under
    rounding; a zero is kept when ``|beta| > rtol |alpha|``, i.e. within ``1 / rtol`` (1e6) of the
    pencil's scale (its poles near the unit disc): rounding put the infinite eigenvalues of a
    relative-degree-3 plant's pencil at 1.4e-8 (a zero at 7e7, and 8e10 rad/s once unscaled), where
    a threshold of 1e-8 took them for zeros.  Counting the
    finite zeros from the Markov parameters instead (the first non-negligible
    c a^k b) fails on the coprime factors: their A is far from normal
    (||A|| = 1900 with every eigenvalue inside the unit circle) and the ZOH
    sampling zeros rest on c a b = 5e-9.  Expects b and c of unit norm and
    eigenvalues of a near the unit disc (or scaled to it).
    """
    n = a.shape[0]
    m = np.block([[a, b], [c, d]])
    e = np.zeros_like(m)
    e[:n, :n] = np.eye(n)
    alpha, beta = sla.eigvals(m, e, homogeneous_eigvals=True)
    from .numerics import decide
    ratio = np.abs(beta) / np.maximum(np.abs(alpha), np.finfo(float).tiny)
    order = np.argsort(-ratio, kind="stable")
    finite = np.zeros(len(alpha), dtype=bool)
    for rank, i in enumerate(order):
        # |beta| / |alpha| is 1/|zero| for a finite zero and rounding for an infinite one
        finite[i] = decide(f"invariant zeros: pencil eigenvalue {rank + 1} of {len(alpha)}, |beta| / |alpha| against "
                           f"{rtol:g} (a finite zero or one at infinity)", "controller", min(ratio[i], 1e300), rtol)
    vals = alpha[finite] / beta[finite]
    return vals[np.argsort(np.abs(vals))]


def invariant_zeros(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """:func:`pencil_zeros` with input and output scaled to unit norm first.

    Zeros do not depend on that scaling; the pencil's conditioning does.
    scipy's QZ on this pencil is what servogen uses everywhere: on the
    mini-ODD VCM's coprime factor N (ZOH sampling zeros near -3.716 and
    -0.267) it agrees with a 60-digit root of N(z) to 1e-12, where
    python-control's zeros() (SLICOT AB08ND) was off by 6e-6.
    """
    if a.shape[0] == 0:
        return np.zeros(0, dtype=complex)
    sb = float(np.linalg.norm(b)) or 1.0
    sc = max(float(np.linalg.norm(c)), abs(float(d[0, 0]))) or 1.0
    return pencil_zeros(a, b / sb, c / sc, d / (sb * sc)).astype(complex)


def ss_response(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, points: np.ndarray,
                chunk: int = 2048) -> np.ndarray:
    """``C (x I - A)^-1 B + D`` of a SISO state space at complex points ``x``: A reduced once to
    upper Hessenberg form ``H = Q' A Q`` (LAPACK), then every ``(x I - H) y = Q' B`` solved by
    Gaussian elimination with partial pivoting (the only candidate a row below), vectorised over
    the points: O(n^2) a point instead of a dense solve's O(n^3), and as backward stable.  For
    responses that are checked or reported; the coefficient path has its own
    (:mod:`codegen.numerics.exact`)."""
    pts = np.atleast_1d(np.asarray(points, dtype=complex))
    n = a.shape[0]
    d0 = complex(np.asarray(d).reshape(-1)[0])
    if n == 0:
        return np.full(pts.shape, d0, dtype=complex)
    # a diagonal (power-of-two) balancing first: an orthogonal reduction of a matrix whose states
    # differ in size by decades would lose the small ones (the coprime factors' Bezout check went
    # from 6e-15 to 1.5e-11 without it)
    ab, (scale, _perm) = sla.matrix_balance(np.asarray(a, dtype=float), permute=False, separate=True)
    h, q = sla.hessenberg(ab, calc_q=True)
    bh = q.T @ (np.asarray(b, dtype=float).reshape(n) / scale)
    ch = (np.asarray(c, dtype=float).reshape(n) * scale) @ q
    out = np.empty(pts.shape, dtype=complex)
    for lo in range(0, len(pts), chunk):
        x = pts[lo:lo + chunk]
        # rows of the augmented system [x I - H | Q'B], the points along the last (contiguous) axis
        u = np.empty((n, n + 1, len(x)), dtype=complex)
        u[:, :n, :] = -h[:, :, None]
        u[np.arange(n), np.arange(n), :] += x[None, :]
        u[:, n, :] = bh[:, None]
        for k in range(n - 1):
            swap = np.abs(u[k + 1, k]) > np.abs(u[k, k])
            if np.any(swap):
                top = np.where(swap, u[k + 1, k:], u[k, k:])
                u[k + 1, k:] = np.where(swap, u[k, k:], u[k + 1, k:])
                u[k, k:] = top
            piv = u[k, k]
            ratio = np.divide(u[k + 1, k], piv, out=np.zeros(len(x), dtype=complex), where=piv != 0)
            u[k + 1, k:] -= ratio[None, :] * u[k, k:]
        y = np.empty((n, len(x)), dtype=complex)
        for k in range(n - 1, -1, -1):
            y[k] = (u[k, n] - np.einsum("ij,ij->j", u[k, k + 1:n], y[k + 1:])) / u[k, k]
        out[lo:lo + chunk] = ch @ y + d0
    return out


@dataclass(frozen=True)
class Ss:
    """A discrete SISO state space (a, b, c, d) with sample time dt."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    dt: float

    @property
    def n(self) -> int:
        return self.a.shape[0]

    def at(self, z: np.ndarray) -> np.ndarray:
        return ss_response(self.a, self.b, self.c, self.d, z)

    def response(self, w: np.ndarray) -> np.ndarray:
        return self.at(np.exp(1j * np.asarray(w, dtype=float) * self.dt))

    def ct(self) -> ct.StateSpace:
        return ct.ss(self.a, self.b, self.c, self.d, dt=self.dt)

    def inverse(self) -> "Ss":
        """1 / self for a biproper system (d != 0)."""
        di = 1.0 / self.d[0, 0]
        return Ss(self.a - self.b @ self.c * di, self.b * di, -self.c * di, np.array([[di]]), self.dt)

    def zeros(self) -> np.ndarray:
        """Invariant zeros (:func:`invariant_zeros`): the ZOH sampling zeros of a
        relative-degree-3 plant at 54 kHz rest on Markov parameters 1e-9 of the
        state scale, so the pencil is scaled first."""
        return invariant_zeros(self.a, self.b, self.c, self.d)

    def dc_gain(self) -> float:
        """G(1), from the state space (the poles must stay away from z = 1), with the
        machine-independent kernels of :mod:`codegen.numerics.exact`."""
        from .numerics import exact
        if self.n == 0:
            return float(self.d[0, 0])
        return float((self.d + exact.matmul(self.c, exact.solve(np.eye(self.n) - self.a, self.b)))[0, 0])


@dataclass(frozen=True)
class PoleResidue:
    """The parallel form of a stable transfer function: ``direct`` plus one term per real pole
    or complex pole pair (only the upper-half-plane member of a pair is stored).

    ``numerators[i]`` is ``(r,)`` for a real pole, the term ``r / (x - p)``, and ``(n1, n0)``
    for a pair, the term ``(n1 x + n0) / ((x - p)(x - conj p))``.  A pair is kept as its
    numerator, not as a residue ``r = (n1 p + n0) / (p - conj p)``: for a pair close to the real
    axis that division loses ``|p| / Im p`` of the numerator's accuracy (the central controller's
    pair at 0.9354 +- 0.0036j: 260 times), and the sections the ISR runs need the numerator.
    """

    direct: float
    poles: tuple[complex, ...]
    numerators: tuple[tuple[float, ...], ...]
    dt: float | None = None

    @property
    def residues(self) -> tuple[complex, ...]:
        """The residue of each stored pole (for reports)."""
        out = []
        for p, n in zip(self.poles, self.numerators):
            out.append(complex(n[0]) if p.imag == 0.0 else (n[0] * p + n[1]) / (p - np.conj(p)))
        return tuple(out)

    def at(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=complex)
        out = np.full(x.shape, self.direct, dtype=complex)
        for p, n in zip(self.poles, self.numerators):
            if p.imag == 0.0:
                out = out + n[0] / (x - p.real)
            else:
                out = out + (n[0] * x + n[1]) / ((x - p) * (x - np.conj(p)))
        return out

    def at_mp(self, x):
        """:meth:`at` at one point in mpmath (as :meth:`Zpk.at_mp`)."""
        out = mp.mpc(self.direct)
        for p, n in zip(self.poles, self.numerators):
            if p.imag == 0.0:
                out += mp.mpf(float(n[0])) / (x - mp.mpf(p.real))
            else:
                pm = mp.mpc(p.real, p.imag)
                out += (mp.mpf(float(n[0])) * x + mp.mpf(float(n[1]))) / ((x - pm) * (x - mp.conj(pm)))
        return out

    def response(self, w: np.ndarray) -> np.ndarray:
        w = np.asarray(w, dtype=float)
        return self.at(1j * w if self.dt is None else np.exp(1j * w * self.dt))

    def all_poles(self) -> np.ndarray:
        out = []
        for p in self.poles:
            out.append(p)
            if p.imag != 0.0:
                out.append(np.conj(p))
        return np.array(out, dtype=complex)

    def ss(self) -> ct.StateSpace:
        """Block-diagonal real realisation: one state per real pole, two per pair (a rotation block)."""
        dt = 0 if self.dt is None else self.dt
        a, b, c = np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0))
        for p, n in zip(self.poles, self.numerators):
            if p.imag == 0.0:
                ai, bi, ci, _ = _section_ss((p,), [])
                ci = ci * n[0]
            else:
                # (n1 x + n0) / ((x - p)(x - conj p)) = n1 (x - z0) / (...) with z0 = -n0 / n1, or n0 / (...)
                ai, bi, ci, _ = _section_ss((p, np.conj(p)), [complex(-n[1] / n[0])] if n[0] else [])
                ci = ci * (n[0] if n[0] else n[1])
            k, m = a.shape[0], ai.shape[0]
            a = np.block([[a, np.zeros((k, m))], [np.zeros((m, k)), ai]])
            b, c = np.vstack([b, bi]), np.hstack([c, ci])
        return ct.ss(a, b, c, [[self.direct]], dt=dt)


def _block_diagonalised(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> list[tuple[np.ndarray, ...]]:
    """``(A_i, B_i, C_i)`` of the 1x1 and 2x2 diagonal blocks after real Schur form and Sylvester
    decoupling (Bavely and Stewart 1979): each block's transfer function is its term of the
    parallel form, found through its invariant subspace, not through eigenvectors (the central
    controllers' are conditioned 3.5e4)."""
    # power-of-two state scaling first (exact): the central controllers' realisations span 1e-7..1e3
    _, (scale, _perm) = sla.matrix_balance(a, permute=False, separate=True)
    a, b, c = a * scale[None, :] / scale[:, None], b / scale[:, None], c * scale[None, :]
    t, z = sla.schur(a, output="real")
    bt, ct_ = z.T @ b, c @ z
    n = t.shape[0]
    sizes, i = [], 0
    while i < n:
        size = 2 if i + 1 < n and t[i + 1, i] != 0.0 else 1
        sizes.append(size)
        i += size
    blocks = []
    start = 0
    for size in sizes:
        end = start + size
        t11, t12, t22 = t[start:end, start:end], t[start:end, end:], t[end:, end:]
        if t22.size:
            # [[I, -X], [0, I]] T [[I, X], [0, I]] with T11 X - X T22 = -T12 decouples the first block
            x = sla.solve_sylvester(t11, -t22, -t12)
            b1 = bt[start:end] - x @ bt[end:]
            c_rest = ct_[:, end:] + ct_[:, start:end] @ x
        else:
            b1, c_rest = bt[start:end], ct_[:, end:]
        blocks.append((t11, b1, ct_[:, start:end]))
        ct_ = np.hstack([ct_[:, :end], c_rest])
        start = end
    return blocks


def exact_pole_residue(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, dt: float | None) -> PoleResidue:
    """Parallel form of a small SISO state space with simple poles, in 40-digit arithmetic
    (mpmath's eigenvectors: the residues ``(C v)(w B) / (w v)``, each pair's numerator
    ``(2 Re r, -2 Re(r conj p))``), rounded once: the same on every machine (the central
    controller X/Y of the shipped drive, 5 states, eigenvectors conditioned 3.5e4)."""
    import mpmath as mp
    from .numerics import exact
    n = a.shape[0]
    with mp.workdps(exact.DPS):
        A = mp.matrix([[mp.mpf(float(x)) for x in row] for row in a])
        B = mp.matrix([[mp.mpf(float(x))] for x in np.ravel(b)])
        C = mp.matrix([[mp.mpf(float(x)) for x in np.ravel(c)]])
        vals, left, right = mp.eig(A, left=True, right=True)
        terms = []
        for i in range(n):
            v, w = right[:, i], left[i, :]
            r = (C * v)[0] * (w * B)[0] / (w * v)[0]
            terms.append((vals[i], r))
        poles, numerators = [], []
        for p, r in terms:
            pc = complex(p)
            if abs(pc.imag) <= 1e-25 * max(abs(pc), 1e-300):
                poles.append(complex(pc.real, 0.0))
                numerators.append((float(mp.re(r)),))
            elif pc.imag > 0:
                poles.append(pc)
                numerators.append((float(2 * mp.re(r)), float(-2 * mp.re(r * mp.conj(p)))))
    order = sorted(range(len(poles)), key=lambda k: (abs(poles[k]), -poles[k].imag))
    return PoleResidue(float(np.real(d[0, 0])), tuple(poles[k] for k in order), tuple(numerators[k] for k in order), dt)


def pole_residue_of_ss(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray,
                       dt: float | None, min_gap: float = 1e-7) -> PoleResidue:
    """Parallel form of a SISO state space with simple poles (:func:`_block_diagonalised`).

    Raises
    ------
    ArithmeticError
        If two poles are closer than ``min_gap`` (relative): the decoupling would be meaningless.
    """
    vals = np.linalg.eigvals(a)
    n = len(vals)
    scale = max(1.0, float(np.max(np.abs(vals)))) if n else 1.0
    for i in range(n):
        for j in range(i + 1, n):
            if abs(vals[i] - vals[j]) < min_gap * scale:
                raise ArithmeticError(f"repeated pole {vals[i]:.9g}: no parallel (residue) form")
    poles, numerators = [], []
    for ai, bi, ci in _block_diagonalised(np.asarray(a, float), np.asarray(b, float), np.asarray(c, float)):
        if ai.shape[0] == 1:
            poles.append(complex(ai[0, 0], 0.0))
            numerators.append((float((ci @ bi)[0, 0]),))
        else:
            w = np.linalg.eigvals(ai)
            top = w[0] if w[0].imag > 0 else w[1]
            # C adj(xI - A) B = C B x + C (A - tr(A) I) B
            n1 = float((ci @ bi)[0, 0])
            n0 = float((ci @ (ai - np.trace(ai) * np.eye(2)) @ bi)[0, 0])
            poles.append(complex(top))
            numerators.append((n1, n0))
    order = sorted(range(len(poles)), key=lambda k: (abs(poles[k]), -poles[k].imag))
    return PoleResidue(float(np.real(d[0, 0])), tuple(poles[k] for k in order),
                       tuple(numerators[k] for k in order), dt)


def cancel_at_zero(zeros: list[complex], poles: list[complex]) -> tuple[list[complex], list[complex]]:
    """Roots at exactly z = 0 cancelled in pairs (counted structurally, never by a tolerance)."""
    nz, npl = sum(1 for v in zeros if v == 0), sum(1 for v in poles if v == 0)
    m = min(nz, npl)
    zs = [v for v in zeros if v != 0] + [0j] * (nz - m)
    ps = [v for v in poles if v != 0] + [0j] * (npl - m)
    return zs, ps
