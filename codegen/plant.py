"""Stage 2: plant conditioning.

The thesis prints its actuator models as polynomials whose coefficients run
from 1e-80 to 1e-6 (§6.3).  A state space built from those coefficients
(companion form) has a condition number beyond 1e30 and its frequency response
is noise.  servogen never builds one.  Instead:

1. the polynomials are *frequency-scaled* (s = w0 * sigma, with w0 the
   geometric mean of the root magnitudes), which brings every coefficient
   near 1, and their roots are taken there;
2. the poles, zeros and gain define a real *modal* realisation: one 2x2
   block ``[[sigma, w], [-w, sigma]]`` per complex pair and one scalar per real
   pole, with input and output gains balanced per mode (repeated poles fall
   back to a cascade of sections, balanced by the square-root method);
3. the realisation's frequency response is checked against the model as
   given, and the condition numbers of both routes are recorded;
4. the reference plant is the exact zero-order-hold discretisation of that
   realisation at the sample rate, in float64.

Outputs are converted to metres with ``output_unit_m`` here, once; every
later stage works in SI units (m, and the plant's input unit).
"""
from __future__ import annotations

from dataclasses import dataclass

import math

import mpmath as mp
import numpy as np
import scipy.linalg as sla
import scipy.signal as ss

from .errors import DesignError
from .numerics import decide, exact
from .lti import invariant_zeros, ss_response
from .spec import ModalModel, PlantModel, PlantSpec, SsModel, TfModel, ZpkModel

__all__ = ["ConditionedPlant", "condition", "model_poles_zeros", "model_response", "ss_zeros"]


@dataclass(frozen=True)
class ConditionedPlant:
    """A plant in a well-conditioned real realisation, plus its ZOH reference.

    Attributes
    ----------
    name : str
        ``"vcm"`` or ``"pzt"``.
    zeros, poles : ndarray of complex
        In rad/s, conjugate pairs complete.
    gain : float
        zpk gain, in metres per input unit.
    a, b, c, d : ndarray
        Continuous realisation (time in s, output in m).
    ad, bd, cd, dd : ndarray
        Exact ZOH discretisation at ``fs_hz``.
    form : str
        ``"modal"`` or ``"balanced"``.
    conditioning : dict
        ``raw_companion``: condition number of the companion matrix built
        from the printed polynomial (what is avoided); ``eigenvectors``:
        condition number of the realisation's eigenvector matrix;
        ``response_error``: largest relative difference between the
        realisation's and the model's frequency responses.
    """

    name: str
    zeros: np.ndarray
    poles: np.ndarray
    gain: float
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    ad: np.ndarray
    bd: np.ndarray
    cd: np.ndarray
    dd: np.ndarray
    fs_hz: float
    form: str
    conditioning: dict

    @property
    def order(self) -> int:
        return self.a.shape[0]

    @property
    def rigid_body(self) -> int:
        """Poles at s = 0 (1 or 2 for a rigid body; the first states of the realisation)."""
        return int(np.sum(self.poles == 0))

    @property
    def rigid_gain(self) -> float:
        """``lim s^m P(s)`` at s = 0 for ``m = rigid_body`` poles there (m/unit/s^m): a mass's
        force constant over its mass; 0 for a plant without a rigid body."""
        m = self.rigid_body
        if not m:
            return 0.0
        return float(self.c[0, 0] * self.b[m - 1, 0] * (self.a[0, 1] if m == 2 else 1.0))

    @property
    def dc_gain(self) -> float:
        """P(0); infinite (signed) for a rigid body."""
        if self.rigid_body:
            return math.copysign(math.inf, self.rigid_gain)
        return float((self.d - exact.matmul(self.c, exact.solve(self.a, self.b)))[0, 0])

    def response(self, w: np.ndarray) -> np.ndarray:
        """Continuous frequency response at w (rad/s), in m per input unit."""
        return _ss_response(self.a, self.b, self.c, self.d, 1j * np.asarray(w, dtype=float))

    def dresponse(self, w: np.ndarray) -> np.ndarray:
        """Frequency response of the ZOH reference plant at w (rad/s)."""
        z = np.exp(1j * np.asarray(w, dtype=float) / self.fs_hz)
        return _ss_response(self.ad, self.bd, self.cd, self.dd, z)

    def dresponse_exact(self, w: float) -> complex:
        """:meth:`dresponse` at one frequency with the machine-independent kernels
        (:mod:`codegen.numerics.exact`): what a design tuned at that frequency is computed from."""
        z = exact.exp_complex(1j * float(w) / self.fs_hz)
        x = exact.solve_complex(z * np.eye(self.order) - self.ad, self.bd)
        return complex((exact.matmul(self.cd, x.real) + 1j * exact.matmul(self.cd, x.imag))[0, 0]) + self.dd[0, 0]


# --------------------------------------------------------------------------- roots
def _log_w0(coefs: tuple[float, ...]) -> float:
    """log of the frequency scale: the geometric mean of the root magnitudes."""
    c = np.trim_zeros(np.asarray(coefs, dtype=float), "f")
    core = np.trim_zeros(c, "b")
    m = len(core) - 1
    if m <= 0:
        return 0.0
    return (exact.log(abs(core[-1])) - exact.log(abs(core[0]))) / m


def _scaled(coefs: tuple[float, ...], log_w0: float) -> tuple[np.ndarray, float]:
    """Coefficients of p(w0 sigma) divided by their largest magnitude, and log of that divisor.

    Computed in the log domain, so coefficients spanning hundreds of decades
    (the thesis prints 1e-80 to 1e-6) neither overflow nor underflow.
    """
    c = np.trim_zeros(np.asarray(coefs, dtype=float), "f")
    n = len(c) - 1
    nz = c != 0.0
    logs = np.full(len(c), -np.inf)
    logs[nz] = np.array([exact.log(abs(v)) for v in c[nz]]) + np.arange(n, -1, -1)[nz] * log_w0
    top = float(np.max(logs))
    return np.sign(c) * np.array([exact.exp(v) if v > -np.inf else 0.0 for v in logs - top]), top


def _scaled_roots(coefs: tuple[float, ...]) -> tuple[np.ndarray, float]:
    """Roots of a polynomial (descending powers) found after frequency scaling."""
    c = np.trim_zeros(np.asarray(coefs, dtype=float), "f")
    if len(c) <= 1:
        return np.zeros(0, dtype=complex), 1.0
    nz = len(c) - len(np.trim_zeros(c, "b"))   # trailing zeros are roots at s = 0
    core = c[: len(c) - nz]
    log_w0 = _log_w0(tuple(core))
    scaled, _ = _scaled(tuple(core), log_w0)
    roots = exact.roots(scaled) * exact.exp(log_w0) if len(core) > 1 else np.zeros(0)
    return np.concatenate([np.asarray(roots, dtype=complex), np.zeros(nz, dtype=complex)]), exact.exp(log_w0)


def _pair_conjugates(roots: np.ndarray) -> np.ndarray:
    """Make numerically conjugate roots exact conjugates (and real roots real)."""
    out = []
    rest = sorted((complex(v) for v in np.asarray(roots, dtype=complex)), key=lambda v: (abs(v), -v.imag))
    count = len(rest)
    while rest:
        r = rest.pop(0)
        if r.imag == 0.0 or not decide(f"plant roots: root {count - len(rest)} of {count}, |imaginary part| against "
                                       "1e-9 of its magnitude (a real root or a pair)", "plants",
                                       abs(r.imag) / max(abs(r), 1e-300), 1e-9):
            out.append(complex(r.real, 0.0))
            continue
        j = int(np.argmin([abs(q - np.conj(r)) for q in rest]))
        q = rest.pop(j)
        mean = 0.5 * (r + np.conj(q))
        if mean.imag < 0:
            mean = np.conj(mean)
        out.extend([mean, np.conj(mean)])
    return np.array(out, dtype=complex)


def ss_zeros(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Finite transmission zeros (rad/s) of a continuous SISO state space.

    Time is scaled to the spectral radius of ``a`` first, so the pencil is
    well balanced.
    """
    rho = float(np.max(np.abs(np.linalg.eigvals(a)))) or 1.0      # a pure rigid body: no time scale
    return _pair_conjugates(invariant_zeros(a / rho, b / rho, c, d) * rho)


def model_poles(model: PlantModel) -> np.ndarray:
    """Poles (rad/s) alone: a modal model's from its modes, without the zeros' pencil (each mode's
    from its own quadratic: a rigid-body mode's two exactly at 0, where the eigenvalues of its
    Jordan block would be 1e-20 off in 40 digits)."""
    if isinstance(model, ModalModel):
        return _pair_conjugates(np.array([p for mode in model.modes for p in _mode_poles(mode)], dtype=complex))
    return model_poles_zeros(model)[0]


def has_rigid_body(model: PlantModel) -> bool:
    """Whether the model has a pole at s = 0 (a rigid body: no suspension brings it back to rest)."""
    poles = model_poles(model)
    return bool(len(poles)) and bool(np.any(np.abs(poles) <= 1e-12 * max(1.0, float(np.max(np.abs(poles))))))


def model_poles_zeros(model: PlantModel) -> tuple[np.ndarray, np.ndarray]:
    """Poles and zeros (rad/s) of a plant model in any of the four forms."""
    if isinstance(model, TfModel):
        return _pair_conjugates(_scaled_roots(model.den)[0]), _pair_conjugates(_scaled_roots(model.num)[0])
    if isinstance(model, ZpkModel):
        return np.array(model.poles, dtype=complex), np.array(model.zeros, dtype=complex)
    a, b, c, d = _given_ss(model)
    blocks = _diagonal_blocks(a) if isinstance(model, SsModel) else None
    if blocks is not None and (block_poles := _block_poles(a, blocks)) is not None:
        return _pair_conjugates(block_poles), ss_zeros(a, b, c, d)
    if isinstance(model, ModalModel):
        return model_poles(model), ss_zeros(a, b, c, d)
    return _pair_conjugates(exact.eigvals(a)), ss_zeros(a, b, c, d)


def _given_ss(model: ModalModel | SsModel) -> tuple[np.ndarray, ...]:
    if isinstance(model, SsModel):
        a = np.array(model.a, dtype=float)
        return a, np.array(model.b, dtype=float).reshape(-1, 1), \
            np.array(model.c, dtype=float).reshape(1, -1), np.array([[model.d]])
    blocks, bs, cs = [], [], []
    for mode in model.modes:
        w = 2 * np.pi * mode.freq_hz
        if w == 0.0:
            # g / s^2: a double integrator
            blocks.append(np.array([[0.0, 1.0], [0.0, 0.0]]))
            bs.append(np.array([0.0, 1.0]))
            cs.append(np.array([model.gain * mode.gain, 0.0]))
            continue
        # g w^2 / (s^2 + 2 zeta w s + w^2): companion form scaled by w (entries ~ w).
        blocks.append(np.array([[0.0, w], [-w, -2 * mode.damping * w]]))
        bs.append(np.array([0.0, 1.0]))
        cs.append(np.array([model.gain * mode.gain * w, 0.0]))
    return sla.block_diag(*blocks), np.concatenate(bs).reshape(-1, 1), \
        np.concatenate(cs).reshape(1, -1), np.array([[model.feedthrough]])


# --------------------------------------------------------------------------- responses
def _ss_response(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray,
                 points: np.ndarray) -> np.ndarray:
    return ss_response(a, b, c, d, points)


def model_response(model: PlantModel, w: np.ndarray) -> np.ndarray:
    """Frequency response of the model exactly as given (model output units)."""
    s = 1j * np.asarray(w, dtype=float)
    if isinstance(model, TfModel):
        # Horner in the scaled variable s / w0, with log-domain scaled coefficients.
        log_w0 = _log_w0(model.den)
        sig = s / np.exp(log_w0)
        num, lnum = _scaled(model.num, log_w0)
        den, lden = _scaled(model.den, log_w0)
        return np.polyval(num, sig) / np.polyval(den, sig) * np.exp(lnum - lden)
    if isinstance(model, ZpkModel):
        out = np.full(s.shape, model.gain, dtype=complex)
        for z in model.zeros:
            out *= s - z
        for p in model.poles:
            out /= s - p
        return out
    if isinstance(model, ModalModel):
        out = np.full(s.shape, model.feedthrough, dtype=complex)
        for mode in model.modes:
            wn = 2 * np.pi * mode.freq_hz
            if wn == 0.0:        # the rigid-body mode: gain / s^2
                out += model.gain * mode.gain / s**2
            else:
                out += model.gain * mode.gain * wn**2 / (s**2 + 2 * mode.damping * wn * s + wn**2)
        return out
    a, b, c, d = _given_ss(model)
    return _ss_response(a, b, c, d, s)


# --------------------------------------------------------------------------- realisation
def _zpk_of(model: PlantModel) -> tuple[np.ndarray, np.ndarray, float]:
    poles, zeros = model_poles_zeros(model)
    if isinstance(model, TfModel):
        num = np.trim_zeros(np.asarray(model.num, dtype=float), "f")
        gain = float(num[0] / model.den[0])
    elif isinstance(model, ZpkModel):
        gain = model.gain
    else:
        # Gain from the response at a frequency well away from every root.
        w = 0.37 * (np.max(np.abs(np.concatenate([poles, zeros, [1.0]])))) + 1.0
        h = model_response(model, np.array([w]))[0]
        rest = np.prod(1j * w - zeros) / np.prod(1j * w - poles)
        gain = float(np.real(h / rest))
    return zeros, poles, gain


def _rigid_block(zeros: np.ndarray, poles: np.ndarray, gain: float, scale: float) -> tuple[np.ndarray, ...]:
    """The rigid-body part ``c_m / s^m + ... + c_1 / s`` (m = 1 or 2 poles at s = 0) of the partial
    fractions, from the Laurent coefficients at 0 in 40 digits: ``c_m = k prod(-z) / prod(-p)``
    over the other poles, and for m = 2 ``c_1 = c_2 (sum 1/p - sum 1/z)`` (the log-derivative).
    Realised as :func:`_rigid_chain`, w the plant's frequency scale."""
    others = [p for p in poles if p != 0]
    m = len(poles) - len(others)
    with mp.workdps(exact.DPS):
        mz = [mp.mpc(z.real, z.imag) for z in zeros]
        mo = [mp.mpc(p.real, p.imag) for p in others]
        top = mp.mpf(float(gain)) * mp.fprod(-z for z in mz) / mp.fprod(-p for p in mo)
        slope = top * (mp.fsum(1 / p for p in mo) - mp.fsum(1 / z for z in mz)) if m == 2 else mp.mpf(0)
        c_top, c_one = float(mp.re(top)), float(mp.re(slope))
    return _rigid_chain(m, c_top, c_one, scale)


def _rigid_chain(m: int, top: float, one: float, w: float) -> tuple[np.ndarray, ...]:
    """``top / s^m + one / s`` (m = 2; for m = 1 just ``top / s``) as the chain ``x1' = w x2,
    x2' = g u``, ``y = top / (w g) x1 + one / g x2`` (position and velocity states, g balancing
    them), or ``x' = g u``, ``y = top / g x``."""
    if m == 1:
        g = math.sqrt(abs(top)) or 1.0
        return np.array([[0.0]]), np.array([g]), np.array([top / g])
    g = math.sqrt(abs(top) / w) or 1.0
    return np.array([[0.0, w], [0.0, 0.0]]), np.array([0.0, g]), np.array([top / (w * g), one / g])


def _modal_realisation(zeros: np.ndarray, poles: np.ndarray, gain: float) -> tuple[np.ndarray, ...]:
    """Real modal form from distinct poles via partial fractions (a rigid body's poles at s = 0
    first, :func:`_rigid_block`)."""
    n, m = len(poles), len(zeros)
    d = gain if m == n else 0.0
    blocks, bs, cs = [], [], []
    if np.any(poles == 0):
        ar, br, cr = _rigid_block(zeros, poles, gain, _frequency_scale(poles))
        blocks.append(ar), bs.append(br), cs.append(cr)
    terms = []
    for i, p in enumerate(poles):
        if p.imag < 0 or p == 0:
            continue
        others = np.delete(poles, i)
        with mp.workdps(exact.DPS):    # 40 digits: numpy's complex products are CPU-dispatched (FMA)
            pm = mp.mpc(p.real, p.imag)
            r = complex(mp.mpf(float(gain)) * mp.fprod(pm - mp.mpc(z.real, z.imag) for z in zeros)
                        / mp.fprod(pm - mp.mpc(o.real, o.imag) for o in others))
        terms.append((complex(p), r))
    return _assembled(blocks, bs, cs, terms, d)


def _frequency_scale(poles) -> float:
    """The power of two nearest the largest non-zero pole magnitude (exact, machine-free)."""
    moving = [exact.cabs(complex(p)) for p in poles if p != 0]
    return math.ldexp(1.0, math.frexp(max(moving))[1]) if moving else 1.0


def _assembled(blocks: list, bs: list, cs: list, terms: list[tuple[complex, complex]],
               d: float) -> tuple[np.ndarray, ...]:
    """The modal form: ``blocks`` (a rigid body's, if any) then one block per term ``(p, r)``, a
    real pole or the upper member of a pair with its residue: ``[[Re p, Im p], [-Im p, Re p]]``,
    ``b = (g, 0)``, ``c = (2 Re r, 2 Im r) / g`` with ``g = sqrt(2 |r|)`` balancing b and c."""
    for p, r in terms:
        if p.imag == 0.0:
            g = math.sqrt(abs(r.real)) or 1.0
            blocks.append(np.array([[p.real]]))
            bs.append(np.array([g]))
            cs.append(np.array([r.real / g]))
        else:
            g = math.sqrt(2 * exact.cabs(r)) or 1.0
            blocks.append(np.array([[p.real, p.imag], [-p.imag, p.real]]))
            bs.append(np.array([g, 0.0]))
            cs.append(np.array([2 * r.real / g, 2 * r.imag / g]))
    return sla.block_diag(*blocks), np.concatenate(bs).reshape(-1, 1), \
        np.concatenate(cs).reshape(1, -1), np.array([[d]])


def _mode_poles(mode) -> list[complex]:
    """The two poles of a mode in closed form (``-zeta w +- j w sqrt(1 - zeta^2)``, or the real
    pair when overdamped; a rigid-body mode's two at 0), with no squaring of w to underflow."""
    w = 2 * math.pi * mode.freq_hz
    zeta = mode.damping
    if w == 0.0:
        return [0j, 0j]
    if zeta < 1.0:
        p = complex(-zeta * w, w * math.sqrt((1.0 - zeta) * (1.0 + zeta)))
        return [p, p.conjugate()]
    root = math.sqrt((zeta - 1.0) * (zeta + 1.0))
    return [complex(-zeta * w + w * root), complex(-zeta * w - w * root)]


def _modal_of_modes(model: ModalModel) -> tuple[np.ndarray, ...]:
    """A modal model realised from its modes, which are its partial fractions: each mode's poles
    and residue in closed form (``G w^2 / (s^2 + 2 zeta w s + w^2)`` has the residue
    ``-j G w / (2 sqrt(1 - zeta^2))`` at ``-zeta w + j w sqrt(1 - zeta^2)``), the rigid-body mode
    as :func:`_rigid_block`'s chain.  No zeros are computed: a 32-state plant's zeros are as
    ill-conditioned as its residues are not.  Returns ``(a, b, c, d, poles)``."""
    blocks, bs, cs, terms, poles = [], [], [], [], []
    modes = sorted(model.modes, key=lambda m: m.freq_hz != 0.0)     # the rigid body's states first
    ws = [2 * math.pi * m.freq_hz for m in modes]
    scale = _frequency_scale([w for w in ws if w > 0]) if any(w > 0 for w in ws) else 1.0
    for mode, w in zip(modes, ws):
        gain = model.gain * mode.gain
        if w == 0.0:
            ar, br, cr = _rigid_chain(2, gain, 0.0, scale)
            blocks.append(ar), bs.append(br), cs.append(cr)
            poles += [0j, 0j]
            continue
        zeta = mode.damping
        if zeta < 1.0:
            p, _ = _mode_poles(mode)
            terms.append((p, complex(0.0, -gain * w / (2.0 * math.sqrt((1.0 - zeta) * (1.0 + zeta))))))
            poles += [p, p.conjugate()]
        elif zeta > 1.0:
            p1, p2 = _mode_poles(mode)
            r1 = gain * w * w / (p1.real - p2.real)
            terms += [(p1, complex(r1)), (p2, complex(-r1))]
            poles += [p1, p2]
        else:
            raise DesignError("plants", f"a mode at {mode.freq_hz:g} Hz with damping exactly 1 is a repeated real pole; "
                              "give 0.999 or 1.001")
    a, b, c, d = _assembled(blocks, bs, cs, terms, model.feedthrough)
    return a, b, c, d, np.array(poles, dtype=complex)


def _diagonal_blocks(a: np.ndarray) -> list[tuple[int, int]] | None:
    """The 1x1 and 2x2 diagonal blocks of a block-diagonal A (every other entry exactly 0), as
    ``(start, size)``; None if A is not of that form."""
    n = a.shape[0]
    blocks, i = [], 0
    while i < n:
        size = 2 if i + 1 < n and (a[i, i + 1] != 0.0 or a[i + 1, i] != 0.0) else 1
        blocks.append((i, size))
        i += size
    mask = np.ones_like(a, dtype=bool)
    for start, size in blocks:
        mask[start:start + size, start:start + size] = False
    return blocks if not np.any(a[mask] != 0.0) else None


def _block_poles(a: np.ndarray, blocks: list[tuple[int, int]]) -> np.ndarray | None:
    """The eigenvalues of a block-diagonal A, block by block in closed form (40 digits): a
    nilpotent block's exactly 0 (mp's eigenvalues of a Jordan block would be 1e-20 off).  None
    where a 2x2 block has a repeated non-zero eigenvalue."""
    out = []
    with mp.workdps(exact.DPS):
        for start, size in blocks:
            if size == 1:
                out.append(complex(float(a[start, start])))
                continue
            m11, m12, m21, m22 = (mp.mpf(float(a[start + i, start + j])) for i, j in ((0, 0), (0, 1), (1, 0), (1, 1)))
            half, disc = (m11 + m22) / 2, (m11 - m22) ** 2 / 4 + m12 * m21
            if disc == 0:
                if half != 0:
                    return None
                out += [0j, 0j]
            elif disc < 0:
                top = complex(mp.mpc(half, mp.sqrt(-disc)))
                out += [top, top.conjugate()]
            else:
                out += [complex(float(half + mp.sqrt(disc))), complex(float(half - mp.sqrt(disc)))]
    return np.array(out, dtype=complex)


def _modal_of_blocks(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray,
                     blocks: list[tuple[int, int]]) -> tuple[np.ndarray, ...] | None:
    """A block-diagonal state space taken as the modal form it is: each block's poles and
    residues in closed form (``c adj(p I - M) b / (p - p')`` for a 2x2 block M), in 40 digits, then
    the same balanced blocks as any modal realisation (:func:`_assembled`).  A rigid body is a
    zero 1x1 block (``c b / s``) or a nilpotent 2x2 one (``c b / s + c M b / s^2``), realised as
    :func:`_rigid_block`'s chain.  None where a block has a repeated non-zero eigenvalue (the
    general route takes it).  Returns ``(a, b, c, d, poles)``."""
    terms, poles = [], []
    laurent = [mp.mpf(0), mp.mpf(0)]      # coefficients of 1/s and 1/s^2
    rigid = 0
    with mp.workdps(exact.DPS):
        for start, size in blocks:
            bb = [mp.mpf(float(x)) for x in b[start:start + size, 0]]
            cc = [mp.mpf(float(x)) for x in c[0, start:start + size]]
            if size == 1:
                p = float(a[start, start])
                if p == 0.0:
                    laurent[0] += cc[0] * bb[0]
                    rigid += 1
                    continue
                terms.append((complex(p), complex(float(cc[0] * bb[0]))))
                poles.append(complex(p))
                continue
            m = [[mp.mpf(float(a[start + i, start + j])) for j in range(2)] for i in range(2)]
            half = (m[0][0] + m[1][1]) / 2
            disc = (m[0][0] - m[1][1]) ** 2 / 4 + m[0][1] * m[1][0]
            if disc == 0:
                if half != 0:
                    return None
                laurent[0] += mp.fsum(cc[i] * bb[i] for i in range(2))
                laurent[1] += mp.fsum(cc[i] * m[i][j] * bb[j] for i in range(2) for j in range(2))
                rigid += 2
                continue

            def residue(pp, other):
                adj = ((pp - m[1][1], m[0][1]), (m[1][0], pp - m[0][0]))
                num = mp.fsum(cc[i] * adj[i][j] * bb[j] for i in range(2) for j in range(2))
                return num / (pp - other)

            if disc < 0:
                pp = mp.mpc(half, mp.sqrt(-disc))
                pc = complex(pp)
                terms.append((pc, complex(residue(pp, mp.conj(pp)))))
                poles += [pc, pc.conjugate()]
            else:
                p1, p2 = half + mp.sqrt(disc), half - mp.sqrt(disc)
                terms += [(complex(float(p1)), complex(residue(p1, p2))), (complex(float(p2)), complex(residue(p2, p1)))]
                poles += [complex(float(p1)), complex(float(p2))]
        l1, l2 = float(laurent[0]), float(laurent[1])
    if rigid > 2:
        return None
    blocks_out, bs, cs = [], [], []
    if rigid:
        ar, br, cr = _rigid_chain(rigid, l1 if rigid == 1 else l2, l1, _frequency_scale(poles) if poles else 1.0)
        blocks_out, bs, cs = [ar], [br], [cr]
    aa, ab, ac, ad = _assembled(blocks_out, bs, cs, terms, float(d[0, 0]))
    return aa, ab, ac, ad, np.array([0j] * rigid + poles, dtype=complex)


def _balanced_realisation(zeros: np.ndarray, poles: np.ndarray, gain: float) -> tuple[np.ndarray, ...]:
    """Cascade of first/second-order sections, then square-root balancing."""
    sys = ss.zpk2ss(zeros, poles, gain) if len(poles) <= 2 else None
    if sys is None:
        sections = ss.zpk2sos(zeros, poles, gain, analog=True)
        a, b, c, d = ss.tf2ss(np.trim_zeros(sections[0, :3], "f"), np.trim_zeros(sections[0, 3:], "f"))
        for sec in sections[1:]:
            a2, b2, c2, d2 = ss.tf2ss(np.trim_zeros(sec[:3], "f"), np.trim_zeros(sec[3:], "f"))
            a = np.block([[a, np.zeros((a.shape[0], a2.shape[1]))], [b2 @ c, a2]])
            b = np.vstack([b, b2 @ d])
            c = np.hstack([d2 @ c, c2])
            d = d2 @ d
    else:
        a, b, c, d = sys
    wc = sla.solve_continuous_lyapunov(a, -b @ b.T)
    wo = sla.solve_continuous_lyapunov(a.T, -c.T @ c)
    lc = np.linalg.cholesky(0.5 * (wc + wc.T))
    lo = np.linalg.cholesky(0.5 * (wo + wo.T))
    u, s, vt = np.linalg.svd(lo.T @ lc)
    t = lc @ vt.T / np.sqrt(s)
    ti = (u / np.sqrt(s)).T @ lo.T
    return ti @ a @ t, ti @ b, c @ t, d


def condition(spec: PlantSpec, fs_hz: float, exact_zoh: bool = True) -> ConditionedPlant:
    """Build the well-conditioned realisation and ZOH reference of one plant.

    Parameters
    ----------
    spec : PlantSpec
        Validated model (stable, proper, real).
    fs_hz : float
        Sample rate of the drive.
    exact_zoh : bool
        The ZOH in 40 digits (the default: every plant a coefficient is designed on), or by
        LAPACK's ``expm`` (a plant that is only checked against, such as the robust sweep's).

    Returns
    -------
    ConditionedPlant

    Raises
    ------
    DesignError
        If the realisation's response deviates from the model by more than
        1e-6 relative (a model too ill-posed to realise faithfully).
    """
    zeros, poles, gain = _zpk_of(spec.model)
    unit = spec.output_unit_m
    rigid = int(np.sum(poles == 0))
    moving = poles[poles != 0]
    scale = float(np.max(np.abs(moving))) if len(moving) else 1.0
    gaps = np.abs(moving[:, None] - moving[None, :]) + np.eye(len(moving)) * scale
    gap = float(np.min(gaps)) / scale if len(moving) > 1 else 1.0
    # exactly repeated poles (as given) need no decision; distinct ones get the modal form
    distinct = gap > 0.0 and (len(moving) < 2 or decide(
        f"plants.{spec.name}: closest two poles, relative gap against 1e-7 (modal form or balanced cascade)",
        f"plants.{spec.name}", gap, 1e-7))
    given = _given_ss(spec.model) if isinstance(spec.model, SsModel) else None
    blocks = _diagonal_blocks(given[0]) if given is not None else None
    as_blocks = _modal_of_blocks(*given, blocks) if blocks is not None else None
    if isinstance(spec.model, ModalModel):
        a, b, c, d, poles = _modal_of_modes(spec.model)
        form = "modal, as given" if not rigid else "rigid body + modal, as given"
    elif as_blocks is not None:
        a, b, c, d, poles = as_blocks
        form = "block-diagonal, as given"
    elif distinct:
        a, b, c, d = _modal_realisation(zeros, poles, gain)
        form = "modal" if not rigid else "rigid body + modal"
    elif rigid:
        raise DesignError(f"plants.{spec.name}", "a rigid body with repeated modes: give the modes distinct "
                          "(a relative gap of at least 1e-7)")
    else:
        a, b, c, d = _balanced_realisation(zeros, poles, gain)
        form = "balanced"
    c, d = c * unit, d * unit

    lo_w = 1e-2 * (float(np.min(np.abs(moving))) if len(moving) else 2 * np.pi * 1.0)
    top = float(np.max(np.abs(np.concatenate([poles, zeros]))))
    hi_w = 1e2 * top if top > 0.0 else 1e4 * lo_w          # a pure rigid body: no pole off s = 0
    w = np.logspace(np.log10(lo_w), np.log10(hi_w), 1500)
    given = model_response(spec.model, w) * unit
    real = _ss_response(a, b, c, d, 1j * w)
    floor = 1e-12 * np.max(np.abs(given))
    error = float(np.max(np.abs(real - given) / (np.abs(given) + floor)))
    if not decide(f"plants.{spec.name}: realisation against the given model, relative", f"plants.{spec.name}",
                  error, 1e-6, above=False):
        raise DesignError(f"plants.{spec.name}",
                          f"the conditioned realisation departs from the given model by {error:.2e} "
                          "(relative) in frequency response; the model is too ill-posed to realise")

    # (of the modal part: a rigid body's Jordan block has no eigenvector basis)
    evals, evecs = np.linalg.eig(a[rigid:, rigid:]) if a.shape[0] > rigid else (None, np.eye(1))
    cond = {
        "raw_companion": _companion_condition(spec.model),
        "eigenvectors": float(np.linalg.cond(evecs)),
        "response_error": error,
    }
    ad, bd, cd, dd = _zoh(a, b, c, d, 1.0 / fs_hz, exact.expm if exact_zoh else sla.expm)
    arrays = [np.array(x, dtype=float) for x in (a, b, c, d, ad, bd, cd, dd)]
    for arr in arrays:
        arr.setflags(write=False)
    zeros = zeros.copy()
    poles = poles.copy()
    zeros.setflags(write=False)
    poles.setflags(write=False)
    return ConditionedPlant(spec.name, zeros, poles, gain * unit, *arrays, fs_hz=fs_hz,
                            form=form, conditioning=cond)


def _zoh(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, t: float,
         expm=exact.expm) -> tuple[np.ndarray, ...]:
    """The exact zero-order-hold discretisation, ``[[Ad, Bd], [0, I]] = exp([[A, B], [0, 0]] T)``, in
    40 digits (:func:`codegen.numerics.exact.expm`): the reference plant and every factor designed
    on it are then the same to the last bit on every machine.  (``expm = scipy.linalg.expm`` for a
    plant that is only checked against.)"""
    n = a.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n], aug[:n, n:] = a * t, b * t
    e = expm(aug)
    return e[:n, :n], e[:n, n:], np.array(c, dtype=float), np.array(d, dtype=float)


def _companion_condition(model: PlantModel) -> float | None:
    if not isinstance(model, TfModel):
        return None
    den = np.asarray(model.den, dtype=float)
    comp = np.diag(np.ones(len(den) - 2), -1)
    comp[0, :] = -den[1:] / den[0]
    with np.errstate(all="ignore"):
        value = float(np.linalg.cond(comp))
    return value if np.isfinite(value) else float("inf")
