"""An identified continuous-time model, and how it is reported (``identify --json``)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Identified", "fit_percent"]


@dataclass(frozen=True)
class Identified:
    """``num(s)/den(s)``, coefficients in descending powers of s (den monic), plus what was done."""

    kind: str                       # "time" | "frf"
    method: str
    num: np.ndarray
    den: np.ndarray
    fit_percent: float
    notes: tuple[str, ...] = ()
    extra: dict = field(default_factory=dict)

    @property
    def poles(self) -> np.ndarray:
        return np.roots(self.den) if len(self.den) > 1 else np.array([], complex)

    @property
    def zeros(self) -> np.ndarray:
        num = np.trim_zeros(self.num, "f")
        return np.roots(num) if len(num) > 1 else np.array([], complex)

    @property
    def gain(self) -> float:
        num = np.trim_zeros(self.num, "f")
        return float(num[0] / self.den[0]) if len(num) else 0.0

    def response(self, w: np.ndarray) -> np.ndarray:
        s = 1j * np.asarray(w, dtype=float)
        return np.polyval(self.num, s) / np.polyval(self.den, s)

    def as_json(self) -> dict:
        pairs = lambda r: [[float(x.real), float(x.imag)] for x in sorted(r, key=lambda x: (abs(x), x.imag))]
        return {"kind": self.kind, "method": self.method, "num": [float(v) for v in self.num],
                "den": [float(v) for v in self.den], "poles": pairs(self.poles), "zeros": pairs(self.zeros),
                "gain": self.gain, "fit_percent": self.fit_percent, "notes": list(self.notes), **self.extra}


def fit_percent(measured: np.ndarray, model: np.ndarray) -> float:
    """100 (1 - ||model - measured|| / ||measured - mean(measured)||), the usual NRMSE fit."""
    ref = np.linalg.norm(measured - np.mean(measured))
    return float(100.0 * (1.0 - np.linalg.norm(model - measured) / ref)) if ref > 0 else float("nan")
