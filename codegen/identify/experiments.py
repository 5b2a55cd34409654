"""Simulated identification experiments on a known model, and how far an identified model is from it.

For checking an identification set-up before the bench: the tests and
``examples/identify_thesis.py`` use them on the thesis' models.

* :func:`frf_experiment`: the model's response on log-spaced frequencies with
  complex relative noise ``H (1 + e (n1 + j n2) / sqrt(2))``;
* :func:`time_experiment`: a random-binary input (held ``hold`` samples),
  the model's exact ZOH response, an optional gain drift halfway, and white
  output noise of ``noise`` times the output's standard deviation; the
  response is simulated mode by mode (poles and residues of the printed
  polynomials, found after frequency scaling), never through a polynomial in
  z with its roots crowding z = 1;
* :func:`errors_against`: the worst magnitude (dB) and phase (deg) errors over
  a band, and the worst relative error of the lightly damped resonances;
* :func:`thesis_high_order`: the printed 9th-order VCM and 14th-order PZT of
  §6.3 in a modal realisation (unstable modes optionally mirrored).
"""
from __future__ import annotations

import numpy as np

from ..plant import model_poles_zeros, model_response
from ..spec import PlantModel, TfModel
from .data import FrfRecord, TimeRecord
from .model import Identified
from .reduce import Reduced, modal_ss, reflect_unstable
from .timedomain import simulate_modes

__all__ = ["VCM9", "PZT14", "frf_experiment", "time_experiment", "resonances_hz", "errors_against",
           "modal_of"]

# The thesis' high-order fits (§6.3), exactly as printed.
VCM9 = TfModel((9.159e-014, 8.132e-012),
               (1.788e-048, 8.236e-044, 2.493e-037, 9.52e-033, 8.076e-027, 2.537e-022, 3.715e-018, 6.76e-016,
                1.835e-012, 1.766e-010))
PZT14 = TfModel((9.87e-080, 2.15e-075, 1.24e-068, 4.651e-064, 5.459e-058, 2.46e-053, 9.866e-048, 4.794e-043,
                 8.265e-038, 3.628e-033, 2.888e-028, 8.843e-024, 3.849e-019, 3.523e-015, 1.97e-010),
                (1.235e-074, 6.026e-070, 1.704e-063, 5.648e-059, 7.804e-053, 1.622e-048, 1.449e-042, 1.71e-038,
                 1.145e-032, 7.346e-029, 3.902e-023, 1.222e-019, 4.767e-014, 2.868e-011, 2.98e-006))


def frf_experiment(model: PlantModel, f_lo: float, f_hi: float, points: int = 300, noise=0.01, seed: int = 0,
                   coherence: np.ndarray | None = None) -> FrfRecord:
    """``noise``: a relative level, or one per point."""
    rng = np.random.default_rng(seed)
    f = np.geomspace(f_lo, f_hi, points)
    h = model_response(model, 2 * np.pi * f)
    noisy = h * (1 + noise * (rng.normal(size=points) + 1j * rng.normal(size=points)) / np.sqrt(2))
    return FrfRecord(f, noisy, coherence)


def _modes_of(model: TfModel) -> tuple[np.ndarray, np.ndarray, float]:
    """Poles (Im >= 0), residues and feedthrough of a printed transfer function with distinct poles.

    Parameters
    ----------
    model : TfModel
        ``num(s) / den(s)``, descending powers.

    Returns
    -------
    p, r : ndarray of complex
        ``r_i = k prod(p_i - z) / prod_{j != i}(p_i - p_j)``, ``k`` the ratio of
        the leading coefficients.
    d : float
        ``k`` if the model is biproper, else 0.
    """
    poles, zeros = model_poles_zeros(model)
    k = float(np.trim_zeros(np.asarray(model.num, dtype=float), "f")[0] / model.den[0])
    keep = np.flatnonzero(poles.imag >= 0)
    r = np.array([k * np.prod(poles[i] - zeros) / np.prod(poles[i] - np.delete(poles, i)) for i in keep])
    return poles[keep], r, k if len(zeros) == len(poles) else 0.0


def time_experiment(model: TfModel, fs: float, n: int, seed: int, noise: float = 0.02, hold: int = 1,
                    drift: float | None = None) -> TimeRecord:
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.choice([-1.0, 1.0], n // hold + 1), hold)[:n]
    y = simulate_modes(*_modes_of(model), u, 1 / fs)
    if drift is not None:
        y = y * np.where(np.arange(n) < n // 2, 1.0, drift)
    y = y + noise * np.std(y) * rng.normal(size=n)
    return TimeRecord(np.arange(n) / fs, u, y)


def resonances_hz(poles: np.ndarray, damping_below: float = 0.2) -> np.ndarray:
    p = [x for x in poles if x.imag > 0 and -x.real / abs(x) < damping_below]
    return np.sort(np.abs(p)) / (2 * np.pi)


def errors_against(identified: Identified, truth: PlantModel, f_lo: float, f_hi: float,
                   points: int = 400) -> tuple[float, float, float]:
    """(worst |dB|, worst |deg| over [f_lo, f_hi], worst relative resonance error; inf if their counts differ)."""
    f = np.geomspace(f_lo, f_hi, points)
    ratio = identified.response(2 * np.pi * f) / model_response(truth, 2 * np.pi * f)
    want = resonances_hz(model_poles_zeros(truth)[0])
    got = resonances_hz(identified.poles)
    res = float(np.max(np.abs(got / want - 1))) if len(got) == len(want) and len(want) else float("inf")
    return (float(np.max(np.abs(20 * np.log10(np.abs(ratio))))), float(np.max(np.abs(np.rad2deg(np.angle(ratio))))),
            res)


def modal_of(model: TfModel, reflect: bool):
    """((A, B, C, D), reflected poles) of a printed model, its gain matched to the print at 1 Hz."""
    p, z = model_poles_zeros(model)
    changed = []
    if reflect:
        p, changed = reflect_unstable(p)
    a, b, c, d = modal_ss(z, p, 1.0)
    w0 = np.array([2 * np.pi * 1.0])
    g = (model_response(model, w0)[0] / Reduced(a, b, c, d, np.array([]), 0.0).response(w0)[0]).real
    return modal_ss(z, p, float(g)), changed
