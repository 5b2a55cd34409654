"""``servogen excite``: excitation signals for an identification experiment (thesis §3.4, Fig. 3.9).

* ``step``: 0 for the first tenth of the record, then the amplitude;
* ``noise``: white Gaussian noise through a first-order ARMA low-pass
  (corner ``--band-hz``), scaled to the amplitude's RMS;
* ``binary``: a random binary signal, +-amplitude, switching at most every sample
  (flat spectrum to the Nyquist frequency, the best crest factor);
* ``sines``: a sum of ``--lines`` log-spaced sinusoids up to ``--band-hz`` with
  Schroeder phases (a low crest factor), each on a whole number of periods.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.signal as sig

from ..errors import ConfigError
from ..output import commit_files

__all__ = ["excitation", "excite_command"]


def excitation(kind: str, fs: float, duration: float, amplitude: float = 1.0, seed: int = 0,
               band_hz: float | None = None, lines: int = 32) -> tuple[np.ndarray, np.ndarray]:
    if not 0 < fs <= 1e8:
        raise ConfigError("--fs", fs, "must be a positive sample rate")
    n = int(round(duration * fs))
    if not 16 <= n <= 50_000_000:
        raise ConfigError("--duration", duration, f"gives {n} samples; between 16 and 5e7 are accepted")
    if band_hz is not None and not 0 < band_hz < fs / 2:
        raise ConfigError("--band-hz", band_hz, f"must be between 0 and the Nyquist frequency {fs / 2:g}")
    t = np.arange(n) / fs
    rng = np.random.default_rng(seed)
    if kind == "step":
        u = np.where(t >= t[-1] * 0.1, amplitude, 0.0)
    elif kind == "binary":
        u = amplitude * rng.choice([-1.0, 1.0], n)
    elif kind == "noise":
        e = rng.normal(size=n)
        if band_hz is not None:
            pole = np.exp(-2 * np.pi * band_hz / fs)
            e = sig.lfilter([1 - pole], [1, -pole], e)
        u = amplitude * e / np.std(e)
    else:
        if lines < 1:
            raise ConfigError("--lines", lines, "must be at least 1")
        top = band_hz if band_hz is not None else fs / 4
        base = fs / n
        f = np.unique(np.round(np.geomspace(max(base, top / 1e3), top, lines) / base)) * base
        k = np.arange(1, len(f) + 1)
        phase = -np.pi * k * (k - 1) / len(f)   # Schroeder
        u = np.sum(np.cos(2 * np.pi * f[:, None] * t[None, :] + phase[:, None]), axis=0)
        u = amplitude * u / np.max(np.abs(u))
    return t, u


def excite_command(args) -> int:
    t, u = excitation(args.kind, args.fs, args.duration, args.amplitude, args.seed, args.band_hz, args.lines)
    text = "t,u\n" + "".join(f"{a!r},{b!r}\n" for a, b in zip(t.tolist(), u.tolist()))
    commit_files({Path(args.output): text})
    print(f"servogen excite: {args.kind}, {len(t)} samples at {args.fs:g} Hz -> {args.output}")
    return 0
