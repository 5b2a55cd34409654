"""Whole scenarios in C: the closed loop, replay, and the plant alone.

One call per scenario runs every sample inside the extension; Python only
hands over arrays.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..plant import ConditionedPlant
from ..spec import DriveSpec
from .build import BuiltHarness

__all__ = ["LoopRecord", "ScenarioSignals", "run_closed_loop", "replay", "run_plant"]


@dataclass(frozen=True)
class ScenarioSignals:
    """The five channels of a scenario, float64 arrays of equal length."""

    target_m: np.ndarray
    command_m: np.ndarray
    vcm_input: np.ndarray
    pzt_input: np.ndarray
    sensor_m: np.ndarray

    @property
    def n(self) -> int:
        return len(self.target_m)


@dataclass(frozen=True)
class LoopRecord:
    isr_in: np.ndarray      #: int16 [n, 2] error, reference codes
    isr_out: np.ndarray     #: int16 [n, 2] vcm, pzt codes
    position_m: np.ndarray
    error_m: np.ndarray


class _Plant:
    """Keeps the arrays alive as long as the C struct points at them."""

    def __init__(self, ffi, plant: ConditionedPlant):
        self.arrays = [np.ascontiguousarray(m, dtype=np.float64).ravel() for m in (plant.ad, plant.bd, plant.cd)]
        self.struct = ffi.new("sg_plant_t *")
        self.struct.n = plant.ad.shape[0]
        self.struct.a, self.struct.b, self.struct.c = (ffi.cast("const double *", ffi.from_buffer(a))
                                                       for a in self.arrays)
        self.struct.d = float(plant.dd[0, 0])


def _ptr(ffi, ctype: str, arr: np.ndarray):
    return ffi.cast(ctype, ffi.from_buffer(arr))


def run_closed_loop(h: BuiltHarness, drive: DriveSpec, vcm: ConditionedPlant, pzt: ConditionedPlant,
                    sig: ScenarioSignals) -> LoopRecord:
    ffi, lib = h.ffi, h.lib
    pv, pp = _Plant(ffi, vcm), _Plant(ffi, pzt)
    conv = ffi.new("sg_converters_t *")
    conv.adc_lsb_m = drive.adc.lsb_m
    conv.adc_bits = drive.adc.bits
    conv.dac_lsb_vcm = drive.dac.vcm.lsb
    conv.dac_lsb_pzt = drive.dac.pzt.lsb
    conv.delay = drive.computation_delay
    chans = [np.ascontiguousarray(x, dtype=np.float64) for x in
             (sig.target_m, sig.command_m, sig.vcm_input, sig.pzt_input, sig.sensor_m)]
    s = ffi.new("sg_signals_t *")
    s.n = sig.n
    s.target_m, s.command_m, s.vcm_input, s.pzt_input, s.sensor_m = (_ptr(ffi, "const double *", c) for c in chans)
    isr_in = np.zeros((sig.n, 2), dtype=np.int16)
    isr_out = np.zeros((sig.n, 2), dtype=np.int16)
    pos = np.zeros(sig.n)
    err = np.zeros(sig.n)
    rc = lib.sg_closed_loop(pv.struct, pp.struct, conv, s, _ptr(ffi, "int16_t *", isr_in),
                            _ptr(ffi, "int16_t *", isr_out), _ptr(ffi, "double *", pos), _ptr(ffi, "double *", err))
    if rc != 0:
        raise ValueError("sg_closed_loop rejected its arguments (plant order or delay out of range)")
    return LoopRecord(isr_in=isr_in, isr_out=isr_out, position_m=pos, error_m=err)


def replay(h: BuiltHarness, isr_in: np.ndarray) -> np.ndarray:
    """The compiled ISR over recorded inputs, open loop, from reset."""
    ffi = h.ffi
    data = np.ascontiguousarray(isr_in, dtype=np.int16)
    out = np.zeros_like(data)
    h.lib.sg_replay(len(data), _ptr(ffi, "const int16_t *", data), _ptr(ffi, "int16_t *", out))
    return out


def run_plant(h: BuiltHarness, plant: ConditionedPlant, u: np.ndarray) -> np.ndarray:
    """The C reference plant alone, from rest."""
    ffi = h.ffi
    p = _Plant(ffi, plant)
    uu = np.ascontiguousarray(u, dtype=np.float64)
    y = np.zeros_like(uu)
    if h.lib.sg_plant_run(p.struct, len(uu), _ptr(ffi, "const double *", uu), _ptr(ffi, "double *", y)) != 0:
        raise ValueError("plant order out of range for the C harness")
    return y
