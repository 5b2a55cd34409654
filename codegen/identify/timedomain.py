"""Time-domain identification from a ``t,u,y`` record (thesis ch. 3).

* ``arx``: least squares on the ARX regression (Eq. 29-39),
  ``y[k] = -a_1 y[k-1] - ... - a_n y[k-n] + b_0 u[k] + ... + b_n u[k-n]``;
* ``armax``: the extended (pseudo-linear) least squares of §3.6: the
  residuals of the previous pass are regressors for the noise polynomial C;
* ``rls``: recursive least squares with a forgetting factor (Eq. 41-49), whose
  parameter trajectory tracks a slowly drifting plant; the model reported is
  the last estimate.  The covariance is propagated in Bierman's UD factors,
  which keep it symmetric positive definite: Eq. 48 applied to P itself
  amplifies its rounding by 1/lambda a sample;
* ``oe`` (default): an ARX start refined to the *output error*, the simulated
  model against the measured output.  ARX is biased under output noise (its
  equation error is coloured by A(q)); the output error is not.

The discrete models are turned into continuous ones by their frequency
response (:func:`codegen.identify.frf.fit_frf` on the discrete model over its
reliable band).  The OE refinement is then done in continuous time, in
pole-residue form, with each mode's exact zero-order-hold discretisation
(``r (e^{pT} - 1) / p``, pole ``e^{pT}``) simulated by ``scipy.signal.lfilter``:
no polynomial in z with roots crowding z = 1 is ever formed, which is what
makes fast sampling (poles near z = 1) harmless there.  Its Jacobian is exact
(the same recursions differentiated) and the search runs to the rounding level
(:func:`codegen.identify.lsq.refine`).  For the equation-error
methods, the record is low-pass filtered and decimated first when the output's
power lies far below the Nyquist frequency, and the notes say by how much.
"""
from __future__ import annotations

import numpy as np
import scipy.signal as sig
from scipy.optimize import least_squares

from ..errors import ConfigError
from .data import FrfRecord, TimeRecord
from .frf import fit_frf
from .lsq import refine
from .model import Identified, fit_percent

__all__ = ["identify_time", "arx", "armax", "rls", "rls_recursion", "decimation_for", "whiteness", "supported_band",
           "simulate", "simulate_modes", "time_figures"]


def _regressors(y: np.ndarray, u: np.ndarray, n: int, e: np.ndarray | None = None, nc: int = 0):
    """Rows phi[k] = [-y[k-1..k-n], u[k..k-n], e[k-1..k-nc]] for k = n..N-1."""
    cols = [-y[n - i: len(y) - i] for i in range(1, n + 1)]
    cols += [u[n - j: len(u) - j] for j in range(0, n + 1)]
    if e is not None:
        cols += [e[n - i: len(e) - i] for i in range(1, nc + 1)]
    return np.column_stack(cols), y[n:]


def _solve(phi: np.ndarray, target: np.ndarray) -> np.ndarray:
    scale = np.linalg.norm(phi, axis=0)
    scale[scale == 0] = 1.0
    theta, *_ = np.linalg.lstsq(phi / scale, target, rcond=None)
    return theta / scale


def arx(y: np.ndarray, u: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) in powers of z^-1 (a[0] = 1)."""
    phi, target = _regressors(y, u, n)
    th = _solve(phi, target)
    return th[n:], np.concatenate([[1.0], th[:n]])


def armax(y: np.ndarray, u: np.ndarray, n: int, passes: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(b, a, c): extended least squares, C estimated from the residuals of the previous pass."""
    b, a = arx(y, u, n)
    e = y - sig.lfilter(b, a, u)
    c = np.array([1.0])
    for _ in range(passes):
        phi, target = _regressors(y, u, n, e, n)
        th = _solve(phi, target)
        a = np.concatenate([[1.0], th[:n]])
        b = th[n: 2 * n + 1]
        c = np.concatenate([[1.0], th[2 * n + 1:]])
        e = np.zeros_like(y)
        e[n:] = target - phi @ th
    return b, a, c


def _bierman_update(u: np.ndarray, d: np.ndarray, f: np.ndarray,
                    forgetting: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step of the covariance update of Eq. 48, on the factors ``P = U diag(d) U'``.

    Parameters
    ----------
    u : ndarray, shape (m, m)
        The unit upper triangular factor of ``P(n-1)``.
    d : ndarray, shape (m,)
        Its diagonal factor, all positive.
    f : ndarray, shape (m,)
        The regressor ``phi(n)``.
    forgetting : float
        The forgetting factor lambda of Eq. 47, in (0, 1].

    Returns
    -------
    u, d : ndarray
        The factors of ``P(n) = (P - P phi phi' P / (lambda + phi' P phi)) / lambda``.
    gain : ndarray, shape (m,)
        ``P(n-1) phi / (lambda + phi' P(n-1) phi)``, the gain ``K(n)`` of Eq. 49.

    Notes
    -----
    Bierman's UD measurement update (G. J. Bierman, *Factorization Methods for
    Discrete Sequential Estimation*, Academic Press 1977, ch. V) with the
    measurement variance lambda, then the division by lambda of Eq. 48 (L. Ljung
    and T. Söderström, *Theory and Practice of Recursive Identification*, MIT
    Press 1983, §6.2).  The denominator is lambda + phi' P phi, that of the
    minimiser of Eq. 47; the thesis prints 1 there.  Bierman's column sweep is
    written as prefix sums, in his order of operations: with ``g = U' phi`` and
    ``v = d g``, ``alpha_j = lambda + v_1 g_1 + ... + v_j g_j``, ``d_j`` is
    multiplied by ``alpha_{j-1} / alpha_j``, column j of U gains
    ``-(g_j / alpha_{j-1}) (U[:, 1] v_1 + ... + U[:, j-1] v_{j-1})``, and the
    gain is ``U v / alpha_m``.

    Every ``d_j`` stays positive, so ``P`` stays symmetric positive definite
    whatever the rounding.  The update of Eq. 48 on ``P`` itself does not: with
    lambda < 1 the part of its rounding error that is not symmetric grows by
    1/lambda a step (M. H. Verhaegen, "Round-off error propagation in four
    generally-applicable, recursive, least-squares estimation schemes",
    Automatica 25(3), 1989), e^200 over 40000 samples at lambda = 0.995.
    """
    g = u.T @ f
    v = d * g
    alpha = np.cumsum(np.concatenate([[forgetting], v * g]))     # alpha_0 = lambda, ..., alpha_m
    partial = np.cumsum(u * v, axis=1)                            # [:, j]: U[:, :j+1] @ v[:j+1]
    u_new = u.copy()
    u_new[:, 1:] -= partial[:, :-1] * (g[1:] / alpha[1:-1])       # zero on and below the diagonal
    d_new = d * (alpha[:-1] / alpha[1:]) / forgetting
    return u_new, d_new, partial[:, -1] / alpha[-1]


def rls_recursion(phi: np.ndarray, target: np.ndarray, forgetting: float,
                  p0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Recursive least squares with forgetting (Eq. 41-49) in UD-factored form.

    Parameters
    ----------
    phi : ndarray, shape (N, m)
        The regressors, one row a sample; columns of comparable scale.
    target : ndarray, shape (N,)
        The outputs ``y(n)``.
    forgetting : float
        lambda of Eq. 47, in (0, 1].
    p0 : float
        ``P(0) = p0 I``; ``theta(0) = 0``.

    Returns
    -------
    history : ndarray, shape (N, m)
        ``theta(n)`` after each sample; the last row minimises Eq. 47 plus the
        prior ``lambda^N |theta|^2 / p0``.
    u, d : ndarray
        The final covariance ``P(N) = U diag(d) U'`` (Bierman 1977).
    """
    m = phi.shape[1]
    theta = np.zeros(m)
    u, d = np.eye(m), np.full(m, float(p0))
    history = np.empty((len(phi), m))
    for k, f in enumerate(phi):
        u, d, gain = _bierman_update(u, d, f, forgetting)
        theta = theta + gain * (target[k] - f @ theta)     # Eq. 49
        history[k] = theta
    return history, u, d


def rls(y: np.ndarray, u: np.ndarray, n: int, forgetting: float = 0.999,
        p0: float = 1e6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ARX model by recursive least squares with forgetting (Eq. 41-49).

    Parameters
    ----------
    y, u : ndarray
        Output and input records.
    n : int
        The order: ``n`` coefficients of A, ``n + 1`` of B.
    forgetting : float
        lambda of Eq. 47; memory about ``1 / (1 - lambda)`` samples.
    p0 : float
        The initial covariance, ``p0 I`` on the scaled regressors.

    Returns
    -------
    b, a : ndarray
        The last estimate, in powers of z^-1 (``a[0] = 1``).
    history : ndarray, shape (N - n, 2 n + 1)
        ``theta(k)`` after each sample, ``[a_1..a_n, b_0..b_n]``.

    Notes
    -----
    Each regressor column is divided by its RMS, so that outputs of 1e-6 m and
    inputs of 1 V make a covariance of comparable entries; the recursion is
    :func:`rls_recursion`, whose UD factors keep ``P`` symmetric positive
    definite (Bierman 1977).
    """
    phi, target = _regressors(y, u, n)
    scale = np.sqrt(np.mean(phi ** 2, axis=0))
    scale[scale == 0] = 1.0
    history, _, _ = rls_recursion(phi / scale, target, forgetting, p0)
    history = history / scale
    th = history[-1]
    return th[n:], np.concatenate([[1.0], th[:n]]), history


def decimation_for(rec: TimeRecord) -> int:
    """A decimation factor that keeps 25 samples per period of the frequency holding 99% of y's power."""
    fs = 1.0 / rec.dt
    f, pyy = sig.welch(rec.y - np.mean(rec.y), fs=fs, nperseg=min(4096, len(rec.y)))
    cum = np.cumsum(pyy)
    f99 = float(f[np.searchsorted(cum, 0.99 * cum[-1])])
    return int(max(1, min(20, np.floor(fs / (25.0 * max(f99, fs / len(rec.y)))))))


def supported_band(rec: TimeRecord, threshold: float = 0.9) -> tuple[float, float]:
    """The frequencies where the input-output coherence of the record exceeds ``threshold``."""
    fs = 1.0 / rec.dt
    f, coh = sig.coherence(rec.u, rec.y, fs=fs, nperseg=min(1024, len(rec.y) // 4))
    good = np.flatnonzero((coh >= threshold) & (f > 0))
    if good.size == 0:
        raise ConfigError("DATA column y", "", "shows no coherence with u anywhere: nothing can be identified")
    return float(f[good[0]]), float(f[good[-1]])


def whiteness(e: np.ndarray, lags: int = 25) -> dict:
    """Normalised autocorrelation of the residuals at lags 1..``lags`` against the 99% band 2.58/sqrt(N)."""
    e = e - np.mean(e)
    n = len(e)
    r0 = float(e @ e)
    r = np.array([float(e[:-k] @ e[k:]) / r0 for k in range(1, lags + 1)])
    bound = 2.58 / np.sqrt(n)
    return {"lags": lags, "bound": bound, "max_abs_autocorrelation": float(np.max(np.abs(r))),
            "outside": int(np.sum(np.abs(r) > bound)), "white": bool(np.sum(np.abs(r) > bound) <= 1)}


def _discrete_to_continuous(b: np.ndarray, a: np.ndarray, dt: float, order: int, band: tuple[float, float]):
    """A continuous model of the discrete (b, a) by fitting its response over the band (below 0.4 fs)."""
    hi = min(band[1], 0.4 / dt)
    lo = max(band[0], hi * 1e-3)
    f = np.logspace(np.log10(lo), np.log10(hi), 200)
    _, h = sig.freqz(b, a, worN=2 * np.pi * f * dt)
    h = h * np.exp(1j * np.pi * f * dt)   # the ZOH's half-sample delay, which no rational model of order n holds
    return fit_frf(FrfRecord(f, h, None), order)


def _modes(model: Identified):
    """Continuous pole-residue form (poles with Im >= 0, residues, feedthrough)."""
    num, den = model.num, model.den
    d = 0.0
    if len(np.trim_zeros(num, "f")) == len(den):
        d = float(num[0] / den[0])
        num = np.polysub(num, d * den)
    r, p, _ = sig.residue(num, den)
    keep = p.imag >= -1e-9 * np.abs(p)
    return p[keep], r[keep], d


def simulate_modes(p: np.ndarray, r: np.ndarray, d: float, u: np.ndarray, dt: float) -> np.ndarray:
    """The output of ``d + sum r_i / (s - p_i)`` (conjugates implied) to the held input u, every dt.

    Each mode is discretised exactly (``r (e^{p dt} - 1) / p``, pole ``e^{p dt}``) and filtered alone, so no
    polynomial in z with roots crowding z = 1 is formed; ``p`` lists each complex pair once (Im > 0).
    """
    y = d * u
    for pi, ri in zip(p, r):
        z = np.exp(pi * dt)
        g = ri * (z - 1.0) / pi
        part = sig.lfilter([0.0, g], [1.0, -z], u)
        y = y + (2.0 * part.real if abs(pi.imag) > 0 else part.real)
    return y


def simulate(model: Identified, u: np.ndarray, dt: float) -> np.ndarray:
    """The continuous model's output for the zero-order-held input u, sampled every dt."""
    return simulate_modes(*_modes(model), u, dt)


def _pack(p, r, d):
    return np.concatenate([p.real, p.imag, r.real, r.imag, [d]])


def _unpack(x, n):
    p = x[:n] + 1j * x[n:2 * n]
    r = x[2 * n:3 * n] + 1j * x[3 * n:4 * n]
    return p, r, float(x[4 * n])


def _from_modes(p, r, d) -> tuple[np.ndarray, np.ndarray]:
    full_p, full_r = [], []
    for pi, ri in zip(p, r):
        full_p.append(pi)
        full_r.append(ri)
        if abs(pi.imag) > 0:
            full_p.append(np.conj(pi))
            full_r.append(np.conj(ri))
    num, den = sig.invres(full_r, full_p, [d] if d else [])
    return np.real(num), np.real(den)


def _mode_outputs(p: complex, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The sampled output of one mode ``1 / (s - p)`` to the held input, and its derivative in p.

    Parameters
    ----------
    p : complex
        The pole (rad/s).
    u, dt : ndarray, float
        The input, held over each sample period dt.

    Returns
    -------
    q, dq : ndarray of complex
        ``q[k] = z q[k-1] + c u[k-1]`` with ``z = e^{p dt}``, ``c = (z - 1) / p``
        (the exact ZOH), and ``dq/dp``, the same recursion differentiated:
        ``dq[k] = z dq[k-1] + dt z q[k-1] + (dt z - c) / p u[k-1]``.
    """
    z = np.exp(p * dt)
    c = (z - 1.0) / p
    q = sig.lfilter([0.0, c], [1.0, -z], u)
    dq = sig.lfilter([0.0, 1.0], [1.0, -z], dt * z * q + (dt * z - c) / p * u)
    return q, dq


def _simulate_jacobian(p: np.ndarray, r: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """d :func:`simulate_modes` / d ``[Re p, Im p, Re r, Im r, d]`` (the order of :func:`_pack`), one column each.

    A complex mode contributes ``2 Re(r q)``, a real one ``Re(r q)``; the
    derivative in ``Im x`` of ``Re(f(x))``, f analytic, is ``-Im(f'(x))``.
    """
    columns = [[], [], [], []]
    for pi, ri in zip(p, r):
        q, dq = _mode_outputs(pi, u, dt)
        k = 2.0 if abs(pi.imag) > 0 else 1.0
        for part, f in zip(columns, ((ri * dq).real, -(ri * dq).imag, q.real, -q.imag)):
            part.append(k * f)
    return np.column_stack([c for part in columns for c in part] + [u])


def _output_error(start: Identified, u: np.ndarray, y: np.ndarray, dt: float):
    """The output-error model in pole-residue form ``(p, r, d)``, started from ``start``.

    Parameters
    ----------
    start : Identified
        The equation-error model, converted to continuous time.
    u, y : ndarray
        Input and output, means removed, at the record's own rate.
    dt : float
        Its sample period.

    Returns
    -------
    p, r, d
        Poles (Im >= 0), residues and feedthrough minimising
        ``|simulate - y|^2``.

    Notes
    -----
    Trust-region least squares (``scipy.optimize.least_squares``), then
    Gauss-Newton to the rounding level (:func:`codegen.identify.lsq.refine`),
    with the exact Jacobian of :func:`_simulate_jacobian`.  With steps of
    sqrt(eps) for a finite-difference one, and the stop on the cost, the
    numerator of the VCM's model moved by 1e-5 (relative) with the BLAS
    kernel's rounding along the path.
    """
    p, r, d = _modes(start)
    n = len(p)
    sy = float(np.std(y))

    def residual(x):
        pp, rr, dd = _unpack(x, n)
        if np.any(pp.real >= 0):   # the search may step across the imaginary axis: refuse that step
            return np.full(len(y), 1e3)
        with np.errstate(over="ignore", invalid="ignore"):
            e = (simulate_modes(pp, rr, dd, u, dt) - y) / sy
        return np.where(np.isfinite(e), e, 1e3)

    def jacobian(x):
        pp, rr, _ = _unpack(x, n)
        if np.any(pp.real >= 0):
            return np.zeros((len(y), len(x)))
        with np.errstate(over="ignore", invalid="ignore"):
            jac = _simulate_jacobian(pp, rr, u, dt) / sy
        return np.where(np.isfinite(jac), jac, 0.0)

    x0 = _pack(p, r, d)
    sol = least_squares(residual, x0, jac=jacobian, x_scale=np.maximum(np.abs(x0), 1e-12 * np.max(np.abs(x0))),
                        max_nfev=400)
    return _unpack(refine(residual, jacobian, sol.x), n)


def identify_time(rec: TimeRecord, order: int, method: str = "oe", forgetting: float = 0.999) -> Identified:
    if not 1 <= order <= 20:
        raise ConfigError("--order", order, "must be between 1 and 20")
    if len(rec.y) < 20 * (2 * order + 2):
        raise ConfigError("--order", order, f"needs {2 * order + 1} parameters; {len(rec.y)} samples are too "
                          "few to determine them (at least 20 per parameter)")
    u = rec.u - np.mean(rec.u)
    y = rec.y - np.mean(rec.y)
    band = supported_band(rec)
    notes = [f"means removed (u {np.mean(rec.u):.4g}, y {np.mean(rec.y):.4g})",
             f"coherence above 0.9 from {band[0]:.4g} to {band[1]:.4g} Hz"]
    dec = decimation_for(rec)
    yd, ud, dt = y, u, rec.dt
    if dec > 1:
        yd = sig.decimate(y, dec, ftype="fir", zero_phase=True)
        ud = sig.decimate(u, dec, ftype="fir", zero_phase=True)
        dt = rec.dt * dec
        notes.append(f"fast sampling: low-pass filtered and decimated by {dec} (to {1 / dt:.4g} Hz) for the "
                     "equation-error estimate; 99% of the output's power lies below fs/25 there")
    extra: dict = {}
    if method == "armax":
        b, a, c = armax(yd, ud, order)
        extra["c"] = [float(v) for v in c]
    elif method == "rls":
        b, a, hist = rls(yd, ud, order, forgetting)
        extra["forgetting"] = forgetting
        extra["theta_drift"] = float(np.linalg.norm(hist[-1] - hist[len(hist) // 2]) / np.linalg.norm(hist[-1]))
    else:
        b, a = arx(yd, ud, order)
    band_dec = (band[0], min(band[1], 0.4 / dt))
    start = _discrete_to_continuous(b, a, dt, order, band_dec)
    name = {"arx": "arx_ls", "armax": "armax_els", "rls": "rls", "oe": "arx_ls+output_error"}[method]
    model = start
    if method == "oe":
        num, den = _from_modes(*_output_error(start, u, y, rec.dt))
        model = Identified("time", name, num / den[0], den / den[0], 0.0)
        notes.append("output-error refinement in continuous pole-residue form, exact ZOH per mode, at the "
                     f"record's own rate ({1 / rec.dt:.4g} Hz)")
    extra.update({"band_hz": list(band), "decimation": dec, "samples": int(len(y))})
    return time_figures(Identified("time", name, model.num, model.den, 0.0, tuple(notes), extra), rec)


def time_figures(model: Identified, rec: TimeRecord) -> Identified:
    """``model`` with its fit and residual whiteness against the record (both without their means)."""
    u, y = rec.u - np.mean(rec.u), rec.y - np.mean(rec.y)
    y_model = simulate(model, u, rec.dt)
    extra = dict(model.extra, residual_whiteness=whiteness(y - y_model))
    return Identified(model.kind, model.method, model.num, model.den, fit_percent(y, y_model), model.notes, extra)
