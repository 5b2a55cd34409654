"""Plant models perturbed by a few units in the last place (the sensitivity measure's input).

A BLAS kernel, a thread count or a library release changes only the order of
floating-point operations: every intermediate result moves by an ulp or so.
Perturbing every number of the plant models by a few ulps and designing again
reproduces that on one machine; a design whose coefficients then move by more
than ~1e-10 (relative) amplifies rounding and is ill-conditioned.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..spec import DriveSpec, ModalModel, Mode, PlantModel, PlantSpec, SsModel, TfModel, ZpkModel

__all__ = ["perturbed_drive", "ULPS"]

#: Largest perturbation, in units of the last place (each number moves by a uniform draw in +-ULPS ulp).
ULPS = 4


def _nudge(x: float, rng: np.random.Generator) -> float:
    if x == 0.0:
        return 0.0
    return float(x * (1.0 + ULPS * np.finfo(float).eps * rng.uniform(-1.0, 1.0)))


def _nudge_complex(x: complex, rng: np.random.Generator) -> complex:
    return complex(_nudge(x.real, rng), _nudge(x.imag, rng))


def _model(model: PlantModel, rng: np.random.Generator) -> PlantModel:
    if isinstance(model, TfModel):
        return TfModel(tuple(_nudge(v, rng) for v in model.num), tuple(_nudge(v, rng) for v in model.den))
    if isinstance(model, ZpkModel):
        # conjugate pairs stay pairs: each upper member is nudged and mirrored
        def roots(values: tuple[complex, ...]) -> tuple[complex, ...]:
            out: dict[int, complex] = {}
            for i, v in enumerate(values):
                if i in out:
                    continue
                new = _nudge_complex(v, rng) if v.imag else complex(_nudge(v.real, rng), 0.0)
                out[i] = new
                if v.imag:
                    j = next(k for k, w in enumerate(values) if k not in out and w == v.conjugate())
                    out[j] = new.conjugate()
            return tuple(out[i] for i in range(len(values)))
        return ZpkModel(roots(model.zeros), roots(model.poles), _nudge(model.gain, rng))
    if isinstance(model, ModalModel):
        return ModalModel(tuple(Mode(_nudge(m.freq_hz, rng), _nudge(m.damping, rng), _nudge(m.gain, rng))
                                for m in model.modes), _nudge(model.gain, rng), _nudge(model.feedthrough, rng))
    return SsModel(tuple(tuple(_nudge(v, rng) for v in row) for row in model.a), tuple(_nudge(v, rng) for v in model.b),
                   tuple(_nudge(v, rng) for v in model.c), _nudge(model.d, rng))


def perturbed_drive(drive: DriveSpec, seed: int) -> DriveSpec:
    """``drive`` with every number of both plant models moved by at most ``ULPS`` ulps (seeded)."""
    rng = np.random.default_rng(seed)
    plants = {a: dataclasses.replace(p, model=_model(p.model, rng)) for a, p in drive.plants.items()}
    return dataclasses.replace(drive, plants=type(drive.plants)(plants["vcm"], plants["pzt"]))
