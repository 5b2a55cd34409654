"""Linear algebra whose every result is the same on every machine: the coefficient path's kernels.

A BLAS kernel (or MKL, Accelerate, a numpy release) chooses the order of a dot
product's sum and whether to fuse a multiply and an add; LAPACK routines are
built on those sums.  What reaches the generated C is computed here instead,
from operations whose results IEEE 754 fixes exactly:

* a dot product is ``math.fsum`` of the products: every product rounded once
  (numpy's elementwise multiply), their sum correctly rounded, whatever the
  order (Shewchuk's algorithm);
* elementwise numpy arithmetic (+, -, *, /, sqrt) is correctly rounded;
* eigenvalues and polynomial roots are taken in 40-digit arithmetic
  (mpmath, pure Python integers) and rounded once.

The algorithms are the classical ones, chosen for being deterministic rather
than fast: Gaussian elimination with partial pivoting, Smith's doubling for the
discrete Lyapunov equation, Jacobi for symmetric eigenproblems and one-sided
(Hestenes) Jacobi for the SVD, both in parallel (round-robin) order (Golub and Van Loan, *Matrix
Computations*, 4th ed., §3.4, §7.6.2 for Smith, §8.5, §8.6.3).  At the
sizes of the design (up to 40 states) they take milliseconds to a second.
They are not a BLAS: nothing outside the coefficient path uses them.
"""
from __future__ import annotations

import math
import warnings

import mpmath as mp
import numpy as np

__all__ = ["matmul", "matmul_pairwise", "solve", "inv", "solve_complex", "lyap_discrete", "eigh", "sqrt_psd", "svd", "eigvals",
           "roots", "siso_zeros", "expm", "exp_complex", "exp", "log", "sin", "atan2", "cabs", "power_of_two_scaling",
           "polymul", "poly", "DPS"]

#: Digits of the extended-precision steps (eigenvalues, roots, matrix exponentials).
DPS = 40


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` with every entry a correctly rounded sum of rounded products (``math.fsum``)."""
    a, b = np.atleast_2d(np.asarray(a, dtype=float)), np.atleast_2d(np.asarray(b, dtype=float))
    if a.shape[1] != b.shape[0]:
        raise ValueError(f"matmul: shapes {a.shape} and {b.shape}")
    bt = b.T
    out = np.empty((a.shape[0], b.shape[1]))
    for i in range(a.shape[0]):
        row = a[i]
        for j in range(b.shape[1]):
            out[i, j] = math.fsum((row * bt[j]).tolist())
    return out


def matmul_pairwise(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` the same on every machine and vectorised: every product rounded once, each entry's
    sum a fixed binary tree of elementwise additions (not correctly rounded, as :func:`matmul` is,
    but every addition an IEEE one in an order no kernel chooses).  For the long products of the shock
    compensation's design (thousands of rows), where :func:`matmul`'s ``fsum`` per entry takes seconds."""
    a, b = np.atleast_2d(np.asarray(a, dtype=float)), np.atleast_2d(np.asarray(b, dtype=float))
    if a.shape[1] != b.shape[0]:
        raise ValueError(f"matmul_pairwise: shapes {a.shape} and {b.shape}")
    x = a[:, :, None] * b[None, :, :]
    while x.shape[1] > 1:
        if x.shape[1] % 2:
            x = np.concatenate([x, np.zeros_like(x[:, :1])], axis=1)
        x = x[:, 0::2] + x[:, 1::2]
    return x[:, 0]


def solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^-1 b`` by Gaussian elimination with partial pivoting (ties to the first row), row
    operations elementwise, back substitution with ``math.fsum``."""
    a = np.array(a, dtype=float)
    x = np.array(b, dtype=float)
    vector = x.ndim == 1
    if vector:
        x = x[:, None]
    n = a.shape[0]
    for k in range(n):
        p = k + int(np.argmax(np.abs(a[k:, k])))
        if a[p, k] == 0.0:
            raise np.linalg.LinAlgError("solve: singular matrix")
        if p != k:
            a[[k, p]] = a[[p, k]]
            x[[k, p]] = x[[p, k]]
        f = a[k + 1:, k] / a[k, k]
        a[k + 1:, k:] -= f[:, None] * a[k, k:][None, :]
        x[k + 1:] -= f[:, None] * x[k][None, :]
    out = np.empty_like(x)
    for k in range(n - 1, -1, -1):
        for j in range(x.shape[1]):
            out[k, j] = (x[k, j] - math.fsum((a[k, k + 1:] * out[k + 1:, j]).tolist())) / a[k, k]
    return out[:, 0] if vector else out


def inv(a: np.ndarray) -> np.ndarray:
    return solve(a, np.eye(np.asarray(a).shape[0]))


def lyap_discrete(a: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``X`` with ``A X A' - X + Q = 0`` for a stable A, by Smith's doubling: ``X = sum_k A^k Q A'^k``,
    ``X_(j+1) = X_j + A_j X_j A_j'``, ``A_(j+1) = A_j^2``, until the term is below the rounding of X."""
    x = np.array(q, dtype=float)
    ak = np.array(a, dtype=float)
    for _ in range(200):
        term = matmul(matmul(ak, x), ak.T)
        x = x + term
        if float(np.max(np.abs(term))) <= 1e-18 * float(np.max(np.abs(x))):
            return (x + x.T) / 2
        ak = matmul(ak, ak)
    raise np.linalg.LinAlgError("lyap_discrete: the doubling did not converge (is A stable?)")


def _round_robin(n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The rounds of a round-robin tournament on n indices (n - 1 rounds of n // 2 disjoint pairs,
    every pair once; a bye for odd n): one sweep of parallel-ordered Jacobi (Golub and Van Loan
    §8.5.5, Brent and Luk's ordering)."""
    m = n + (n % 2)
    players = list(range(m))
    rounds = []
    for _ in range(m - 1):
        pairs = [(min(players[k], players[m - 1 - k]), max(players[k], players[m - 1 - k])) for k in range(m // 2)]
        pairs = [(p, q) for p, q in pairs if q < n]
        rounds.append((np.array([p for p, _ in pairs], dtype=int), np.array([q for _, q in pairs], dtype=int)))
        players = [players[0], players[-1]] + players[1:-1]
    return rounds


def _rotation(tau: float) -> tuple[float, float]:
    """``(c, s)`` of the Jacobi rotation with ``cot 2 theta = tau`` (the smaller angle)."""
    t = (1.0 if tau >= 0 else -1.0) / (abs(tau) + math.hypot(1.0, tau))
    c = 1.0 / math.hypot(1.0, t)
    return c, t * c


def _rotations(off: list[float], left: list[float], right: list[float],
               tol: float) -> tuple[np.ndarray, np.ndarray, bool]:
    """One round's rotations, pair by pair: for the off-diagonal term ``off`` between diagonal
    terms ``left`` and ``right`` (of A, or of the columns' Gram matrix), none (c = 1, s = 0) where
    ``|off| <= tol sqrt(|left right|)``, else :func:`_rotation` of ``(right - left) / (2 off)``;
    and whether any pair was rotated."""
    cs, ss, rotated = [], [], False
    for x, xp, xq in zip(off, left, right):
        if x == 0.0 or abs(x) <= tol * math.sqrt(abs(xp * xq)):
            cs.append(1.0), ss.append(0.0)
        else:
            c, sn = _rotation((xq - xp) / (2.0 * x))
            cs.append(c), ss.append(sn)
            rotated = True
    return np.array(cs), np.array(ss), rotated


def _rotate_columns(m: np.ndarray, p: np.ndarray, q: np.ndarray, c: np.ndarray, sn: np.ndarray) -> None:
    """Columns p and q of ``m`` rotated in place, every pair at once (elementwise)."""
    cp, cq = m[:, p], m[:, q]
    m[:, p], m[:, q] = c * cp - sn * cq, sn * cp + c * cq


def eigh(s: np.ndarray, sweeps: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (descending) and eigenvectors of a symmetric matrix by Jacobi rotations in
    parallel order (:func:`_round_robin`): each round's n/2 rotations touch disjoint rows and
    columns, so they are applied at once, elementwise; a pair already below rounding is not
    rotated.  Converged when every off-diagonal entry is below 1e-18 of the geometric mean of
    its two diagonal entries."""
    a = np.array((np.asarray(s, dtype=float) + np.asarray(s, dtype=float).T) / 2)
    n = a.shape[0]
    v = np.eye(n)
    rounds = _round_robin(n)
    for _ in range(sweeps):
        rotated = False
        for p, q in rounds:
            if p.size == 0:
                continue
            c, sn, any_ = _rotations(a[p, q].tolist(), a[p, p].tolist(), a[q, q].tolist(), 1e-18)
            rotated |= any_
            rp, rq = a[p], a[q]
            a[p], a[q] = c[:, None] * rp - sn[:, None] * rq, sn[:, None] * rp + c[:, None] * rq
            _rotate_columns(a, p, q, c, sn)
            _rotate_columns(v, p, q, c, sn)
        if not rotated:
            break
    w = np.diag(a).copy()
    order = np.argsort(-w, kind="stable")
    return w[order], v[:, order]


def sqrt_psd(w: np.ndarray) -> np.ndarray:
    """``L`` with ``L L' = W`` for a positive semi-definite W (negative rounding clipped)."""
    vals, vecs = eigh(w)
    return vecs * np.sqrt(np.clip(vals, 0.0, None))


def svd(m: np.ndarray, sweeps: int = 60) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``U, s, V'`` (s descending) by one-sided Jacobi (Hestenes): columns rotated pairwise until
    orthogonal (Golub and Van Loan §8.6.3), in parallel order (:func:`_round_robin`, disjoint
    column pairs at once); the inner products by ``math.fsum``; s are the columns' norms.  A pair
    is orthogonal when ``|a_p' a_q| <= rows eps |a_p| |a_q|`` (Demmel and Veselic's tolerance:
    rounding leaves about eps of it after every rotation, so a tighter one never stops)."""
    a = np.array(m, dtype=float)
    n = a.shape[1]
    tol = a.shape[0] * float(np.finfo(float).eps)
    v = np.eye(n)
    rounds = _round_robin(n)
    for _ in range(sweeps):
        rotated = False
        for p, q in rounds:
            if p.size == 0:
                continue
            ap, aq = a[:, p], a[:, q]
            dots = [[math.fsum(col) for col in (x * y).T.tolist()] for x, y in ((ap, aq), (ap, ap), (aq, aq))]
            c, sn, any_ = _rotations(*dots, tol)
            rotated |= any_
            _rotate_columns(a, p, q, c, sn)
            _rotate_columns(v, p, q, c, sn)
        if not rotated:
            break
    s = np.array([math.sqrt(math.fsum((a[:, j] * a[:, j]).tolist())) for j in range(n)])
    order = np.argsort(-s, kind="stable")
    s, a, v = s[order], a[:, order], v[:, order]
    u = np.where(s > 0, a / np.where(s > 0, s, 1.0), 0.0)
    return u, s, v.T


def _mp_matrix(a: np.ndarray):
    return mp.matrix([[mp.mpf(float(x)) for x in row] for row in np.atleast_2d(np.asarray(a, dtype=float))])


def _ordered(values) -> np.ndarray:
    out = np.array([complex(v) for v in values], dtype=complex)
    return out[np.lexsort((out.real, -out.imag, np.abs(out)))]


def eigvals(a: np.ndarray) -> np.ndarray:
    """Eigenvalues of a real matrix in 40-digit arithmetic, rounded, conjugate pairs exact, in the
    order of magnitude (upper member of a pair first)."""
    a = np.atleast_2d(np.asarray(a, dtype=float))
    if a.size == 0:
        return np.zeros(0, dtype=complex)
    with mp.workdps(DPS):
        values = mp.eig(_mp_matrix(a), left=False, right=False)
    return _conjugate_exactly(values)


def roots(coefs) -> np.ndarray:
    """Roots of a real polynomial (descending powers), in 40-digit arithmetic, rounded, ordered as
    :func:`eigvals`; zero leading coefficients are dropped, zero trailing ones are exact roots at 0."""
    c = [float(x) for x in np.trim_zeros(np.asarray(coefs, dtype=float), "f")]
    if len(c) <= 1:
        return np.zeros(0, dtype=complex)
    at_zero = 0
    while c[-1] == 0.0:
        c.pop()
        at_zero += 1
    found: list = []
    if len(c) > 1:
        with mp.workdps(DPS), warnings.catch_warnings():
            # mpmath 1.4 deprecates the descending order that 1.3 (our lower bound) alone takes
            warnings.simplefilter("ignore", DeprecationWarning)
            found = list(mp.polyroots([mp.mpf(x) for x in c], maxsteps=500, extraprec=4 * DPS * len(c)))
    return _conjugate_exactly(found + [mp.mpf(0)] * at_zero)


def _conjugate_exactly(values) -> np.ndarray:
    """Rounded to complex128, near-real values real and pairs exact conjugates (they are found in
    40 digits: a real root's imaginary part is below 1e-30 of it)."""
    out = []
    for v in values:
        z = complex(v)
        if abs(z.imag) <= 1e-25 * max(abs(z), 1e-300):
            z = complex(z.real, 0.0)
        out.append(z)
    # a value without a partner (a multiple root at 0 splits into values 1e-35 across, whose
    # imaginary parts need not pair) is real: the least complex of the larger side, until they balance
    while (excess := sum(1 for z in out if z.imag > 0) - sum(1 for z in out if z.imag < 0)) != 0:
        side = [i for i, z in enumerate(out) if (z.imag > 0) == (excess > 0) and z.imag != 0]
        i = min(side, key=lambda i: (abs(out[i].imag) / abs(out[i]), i))
        out[i] = complex(out[i].real, 0.0)
    upper = sorted((z for z in out if z.imag > 0), key=lambda z: (abs(z), -z.imag, z.real))
    real = [z for z in out if z.imag == 0]
    result = real + [w for z in upper for w in (z, z.conjugate())]
    return _ordered(result)


def expm(a: np.ndarray) -> np.ndarray:
    """``e^A`` in 40-digit arithmetic, rounded."""
    with mp.workdps(DPS):
        e = mp.expm(_mp_matrix(a))
        return np.array([[float(e[i, j]) for j in range(e.cols)] for i in range(e.rows)])


def power_of_two_scaling(a: np.ndarray, sweeps: int = 40) -> np.ndarray:
    """A diagonal ``d`` (powers of two, so the similarity is exact) for which ``diag(d)^-1 A
    diag(d)`` (entries ``a_ij d_j / d_i``) has each state's row and column of similar size
    (Parlett and Reinsch 1969; LAPACK's dgebal without permutations), the sizes by ``math.fsum``."""
    a = np.abs(np.array(a, dtype=float))
    n = a.shape[0]
    np.fill_diagonal(a, 0.0)
    d = np.ones(n)
    for _ in range(sweeps):
        changed = False
        for i in range(n):
            c = math.fsum((a[:, i] * d[i] / d).tolist())      # column i of the scaled matrix
            r = math.fsum((a[i, :] * d / d[i]).tolist())      # row i
            if c == 0.0 or r == 0.0:
                continue
            f = 2.0 ** round(0.5 * math.log2(r / c))          # d_i * f: the column grows by f, the row shrinks
            if f != 1.0 and c * f + r / f < 0.95 * (c + r):
                d[i] *= f
                changed = True
        if not changed:
            break
    return d


def polymul(p, q) -> np.ndarray:
    """The product of two polynomials (coefficient lists, any consistent order), each coefficient a
    correctly rounded sum (``np.convolve`` is a BLAS dot product per coefficient)."""
    p, q = [float(x) for x in np.ravel(p)], [float(x) for x in np.ravel(q)]
    out = np.empty(len(p) + len(q) - 1)
    for k in range(len(out)):
        out[k] = math.fsum(p[i] * q[k - i] for i in range(max(0, k - len(q) + 1), min(k, len(p) - 1) + 1))
    return out


def poly(roots_) -> np.ndarray:
    """``prod (x - r)`` (descending coefficients, real for a real set of roots), expanded in 40 digits."""
    with mp.workdps(DPS):
        c = [mp.mpc(1)]
        for r in roots_:
            r = mp.mpc(complex(r).real, complex(r).imag)
            c = [a - r * b for a, b in zip(c + [mp.mpc(0)], [mp.mpc(0)] + c)]
        return np.array([float(x.real) for x in c])


def solve_complex(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^-1 b`` for complex a and b, as the real system ``[[Re, -Im], [Im, Re]]`` (:func:`solve`)."""
    a, b = np.asarray(a, dtype=complex), np.asarray(b, dtype=complex)
    vector = b.ndim == 1
    b2 = b[:, None] if vector else b
    big = np.block([[a.real, -a.imag], [a.imag, a.real]])
    x = solve(big, np.vstack([b2.real, b2.imag]))
    n = a.shape[0]
    out = x[:n] + 1j * x[n:]
    return out[:, 0] if vector else out


def siso_zeros(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Finite zeros of a SISO ``(A, B, C, D)`` in 40 digits: the eigenvalues of ``A - B C / D``, or,
    for ``D = 0``, the zero dynamics ``(I - B (C A^(r-1) B)^-1 C A^(r-1)) A`` of relative degree r
    (its first Markov parameter ``C A^(r-1) B`` nonzero in 40 digits), less its r structural zero
    eigenvalues (the r smallest in magnitude)."""
    a = np.atleast_2d(np.asarray(a, dtype=float))
    n = a.shape[0]
    with mp.workdps(DPS):
        A, B, C = _mp_matrix(a), _mp_matrix(np.reshape(b, (n, 1))), _mp_matrix(np.reshape(c, (1, n)))
        D = mp.mpf(float(np.ravel(d)[0]))
        if D != 0:
            m = A - B * C / D
            return _conjugate_exactly(mp.eig(m, left=False, right=False))
        ca = C
        for r in range(1, n + 1):
            markov = (ca * B)[0]
            if abs(markov) > mp.mpf(10) ** (-DPS // 2) * mp.mnorm(ca, 1) * mp.mnorm(B, 1):
                break
            ca = ca * A
        else:
            return np.zeros(0, dtype=complex)
        proj = mp.eye(n) - B * ca / markov
        values = sorted(mp.eig(proj * A, left=False, right=False), key=lambda v: abs(v))
        return _conjugate_exactly(values[r:])


def exp_complex(x: complex) -> complex:
    """``e^x`` in 40 digits, rounded (numpy's exp is vectorised differently on different CPUs)."""
    with mp.workdps(DPS):
        return complex(mp.exp(mp.mpc(complex(x).real, complex(x).imag)))


# Scalar functions: the C library's exp, log, sin, atan2 and hypot are not correctly rounded, and
# glibc picks an FMA variant of them where the CPU has FMA; these are computed in 40 digits and
# rounded, so they are the same everywhere.
def exp(x: float) -> float:
    with mp.workdps(DPS):
        return float(mp.exp(mp.mpf(float(x))))


def log(x: float) -> float:
    with mp.workdps(DPS):
        return float(mp.log(mp.mpf(float(x))))


def sin(x: float) -> float:
    with mp.workdps(DPS):
        return float(mp.sin(mp.mpf(float(x))))


def atan2(y: float, x: float) -> float:
    with mp.workdps(DPS):
        return float(mp.atan2(mp.mpf(float(y)), mp.mpf(float(x))))


def cabs(z: complex) -> float:
    """``|z|`` (Python's abs of a complex calls the C library's hypot)."""
    z = complex(z)
    with mp.workdps(DPS):
        return float(mp.sqrt(mp.mpf(z.real) ** 2 + mp.mpf(z.imag) ** 2))
