"""JSON documents of the CLI (the contracts are in the README)."""
from __future__ import annotations

import math

import numpy as np

from . import __version__
from .lti import Zpk, sections_of
from .numerics.sensitivity import Numerics
from .design.transient import linear_shock
from .pipeline import Build

__all__ = ["design_json", "roots_json"]


def roots_json(roots) -> list[list[float]]:
    return [[float(np.real(r)), float(np.imag(r))] for r in roots]


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _zpk_json(z: Zpk) -> dict:
    return {"z": roots_json(z.zeros), "p": roots_json(z.poles), "k": float(z.gain)}


def design_json(b: Build, numerics: Numerics | None = None) -> dict:
    """``servogen design --json`` (``numerics``: the numerics stage's figures, when measured)."""
    d = b.design
    blocks = {}
    for disc in d.controller.blocks:
        total = disc.total()
        blocks[disc.name] = {
            "kind": disc.kind,
            "fs_hz": disc.fs_hz,
            "input": disc.input,
            "output": disc.output,
            "discretization": disc.method.value if disc.method else "designed in discrete time",
            "zpk": _zpk_json(total),
            "sos": [[float(v) for v in row] for row in sections_of(total)],
            "integrators": disc.integrators,
            "anti_windup": float(disc.clamp),
            "parameters": disc.params,
        }
        if disc.prefilter:
            blocks[disc.name]["prefilter_taps"] = [float(v) for v in disc.prefilter]
        if "preview_steps" in disc.params:
            blocks[disc.name]["preview_steps"] = int(disc.params["preview_steps"])
            blocks[disc.name]["unacceptable_zeros"] = disc.params["unacceptable_zeros"]
    plants = {}
    for name, p in b.plants.items():
        plants[name] = {"form": p.form, "order": p.order, "dc_gain_m_per_unit": _num(p.dc_gain),
                        "rigid_body_poles": p.rigid_body, "rigid_body_gain": p.rigid_gain,
                        "poles": roots_json(p.poles), "zeros": roots_json(p.zeros),
                        "conditioning": {k: (_num(v) if v is not None else None) for k, v in p.conditioning.items()}}
    fixed = b.fixed
    doc = {
        "generator": f"servogen {__version__}",
        "drive": b.drive.name,
        "fs_hz": b.drive.sample_rate_hz,
        "computation_delay_samples": b.drive.computation_delay,
        "controller": b.drive.controller.type.value,
        "loops": {k: v.as_json() for k, v in d.loops.items()},
        "handoff_hz": d.handoff_hz,
        "handoff_crossings_hz": list(d.handoff_crossings_hz),
        "sensitivity_db_at_100_rad_s": d.sensitivity_db_at_100_rad_s,
        "shock_linear": _plain(linear_shock(d)),
        "blocks": blocks,
        "notches": _plain(d.notches),
        "cases": _plain(list(d.cases)),
        "plants": plants,
        "fixed_point": {
            "coef_bits": fixed.spec.coef_bits, "state_bits": fixed.spec.state_bits,
            "acc_bits": fixed.spec.acc_bits, "rounding": fixed.spec.rounding.value,
            "state_bytes": b.program.state_bytes,
            "error_bound_lsb": fixed.error_bound_lsb,
            "coefficient_response_error": fixed.response_error,
            "nodes": {f["name"]: {"ctype": f["ctype"], "q": f["q"], "bound": f["bound"], "unit": f["unit"]}
                      for f in b.program.formats},
        },
    }
    if d.robust is not None:
        doc["robust"] = _plain(d.robust)
    if d.zpetc is not None:
        doc["zpetc"] = _plain(d.zpetc)
    if b.program.shock is not None:
        doc["shock_compensation"] = b.program.shock.as_json()
    if numerics is not None:
        doc["numerics"] = _plain(numerics.as_json())
    if d.thesis_table:
        doc["thesis_comparison"] = [{"quantity": q, "thesis": t, "servogen": s} for q, t, s in d.thesis_table]
    return doc


def _plain(value):
    """numpy scalars and tuples to JSON-ready Python values."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return _num(float(value))
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value
