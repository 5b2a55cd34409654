"""Measurement CSV files, validated once: a time record or a frequency response.

* time: header ``t,u,y`` (seconds, input, output), uniformly sampled;
* FRF: ``f_hz,mag_db,phase_deg`` or ``f_hz,re,im``, optionally with a last
  column ``coherence`` (0..1], which weights the fit.

Anything else is refused with exit 2 and one line naming the column (or the
row) and the value.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError

__all__ = ["TimeRecord", "FrfRecord", "read_csv", "TIME_HEADER", "FRF_HEADERS"]

TIME_HEADER = ("t", "u", "y")
FRF_HEADERS = (("f_hz", "mag_db", "phase_deg"), ("f_hz", "re", "im"))


@dataclass(frozen=True)
class TimeRecord:
    t: np.ndarray
    u: np.ndarray
    y: np.ndarray

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])


@dataclass(frozen=True)
class FrfRecord:
    f_hz: np.ndarray
    h: np.ndarray                    # complex response
    coherence: np.ndarray | None


def read_csv(path: str | Path) -> TimeRecord | FrfRecord:
    path = Path(path)
    where = path.name
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError("DATA", str(path), f"cannot be read ({exc})") from None
    if not rows:
        raise ConfigError("DATA", str(path), "is empty; expected a header t,u,y or f_hz,mag_db,phase_deg or f_hz,re,im")
    header = tuple(c.strip() for c in rows[0])
    coherence = header[-1] == "coherence" and len(header) == 4
    base = header[:3] if coherence else header
    if base == TIME_HEADER and not coherence:
        kind = "time"
    elif base in FRF_HEADERS:
        kind = "frf"
    else:
        raise ConfigError(f"{where} header", ",".join(header),
                          "must be t,u,y (time) or f_hz,mag_db,phase_deg / f_hz,re,im (FRF, optionally ,coherence)")
    data = np.empty((len(rows) - 1, len(header)))
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise ConfigError(f"{where} row {i}", ",".join(row), f"has {len(row)} values; the header has {len(header)}")
        for j, cell in enumerate(row):
            try:
                v = float(cell)
            except ValueError:
                raise ConfigError(f"{where} column {header[j]}, row {i}", cell.strip(), "is not a number") from None
            if not math.isfinite(v):
                raise ConfigError(f"{where} column {header[j]}, row {i}", cell.strip(), "is not finite")
            data[i - 2, j] = v
    if kind == "time":
        return _time(data, where)
    return _frf(data, header, coherence, where)


def _monotonic(x: np.ndarray, where: str, column: str) -> None:
    bad = np.flatnonzero(np.diff(x) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise ConfigError(f"{where} column {column}, row {i + 2}", float(x[i]),
                          f"is not above the row before ({float(x[i - 1])!r}): {column} must increase")


def _time(data: np.ndarray, where: str) -> TimeRecord:
    if len(data) < 16:
        raise ConfigError(f"{where} rows", len(data), "are too few for identification (at least 16 samples)")
    t = data[:, 0]
    _monotonic(t, where, "t")
    dt = np.diff(t)
    step = float(np.median(dt))
    off = np.flatnonzero(np.abs(dt - step) > 1e-6 * step)
    if off.size:
        i = int(off[0]) + 1
        raise ConfigError(f"{where} column t, row {i + 2}", float(t[i]),
                          f"breaks the uniform sampling (step {step:g} s)")
    if np.ptp(data[:, 1]) == 0:
        raise ConfigError(f"{where} column u", float(data[0, 1]), "is constant: the record excites nothing")
    return TimeRecord(t=t, u=data[:, 1].copy(), y=data[:, 2].copy())


def _frf(data: np.ndarray, header: tuple[str, ...], coherence: bool, where: str) -> FrfRecord:
    if len(data) < 4:
        raise ConfigError(f"{where} rows", len(data), "are too few for a fit (at least 4 frequencies)")
    f = data[:, 0]
    if f[0] <= 0:
        raise ConfigError(f"{where} column f_hz, row 2", float(f[0]), "must be positive")
    _monotonic(f, where, "f_hz")
    if header[1] == "mag_db":
        h = 10.0 ** (data[:, 1] / 20.0) * np.exp(1j * np.deg2rad(data[:, 2]))
    else:
        h = data[:, 1] + 1j * data[:, 2]
        zero = np.flatnonzero(h == 0)
        if zero.size:
            raise ConfigError(f"{where} columns re,im, row {int(zero[0]) + 2}", 0.0, "a response of exactly 0")
    coh = None
    if coherence:
        coh = data[:, 3]
        bad = np.flatnonzero((coh <= 0) | (coh > 1))
        if bad.size:
            raise ConfigError(f"{where} column coherence, row {int(bad[0]) + 2}", float(coh[bad[0]]),
                              "must be in (0, 1]")
    return FrfRecord(f_hz=f, h=h, coherence=coh)
