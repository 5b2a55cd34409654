"""Stage 9: verification of the compiled ISR.

For every scenario:

1. the closed loop runs in C: generated fixed-point ISR against the float64
   ZOH reference plants, with ADC/DAC quantisation and the computation delay;
2. the recorded ADC codes are replayed through the Python integer model and
   every output sample is compared with the C outputs, bit for bit;
3. the same codes go through the float64 controller (same network,
   unquantised, same DAC rounding) and the fixed-vs-float difference is
   measured in DAC LSB;
4. the scenario's metrics are computed from the record.

The C reference plant is also cross-checked against a numpy simulation of
the same matrices.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import intmodel
from ..floatmodel import run_float
from ..harness.build import BuiltHarness
from ..harness.loop import LoopRecord, replay, run_closed_loop, run_plant
from ..pipeline import Build
from ..spec import ACTUATORS
from .metrics import MetricInput, compute
from .scenarios import sample

__all__ = ["ScenarioResult", "VerifyReport", "verify", "plant_crosscheck"]

#: Largest allowed |fixed - float| in DAC LSB for a passing verification.
MAX_LSB = 1


@dataclass(frozen=True)
class ScenarioResult:
    name: str
    samples: int
    mismatches: int
    first_mismatch: int | None
    dac_error_lsb: dict[str, dict[str, float]]
    metrics: dict
    record: LoopRecord = field(repr=False)


@dataclass(frozen=True)
class VerifyReport:
    drive: str
    fs_hz: float
    scenarios: tuple[ScenarioResult, ...]
    plant_check: dict[str, float]

    @property
    def total_samples(self) -> int:
        return sum(s.samples for s in self.scenarios)

    @property
    def total_mismatches(self) -> int:
        return sum(s.mismatches for s in self.scenarios)

    @property
    def max_lsb(self) -> float:
        return max(v["max"] for s in self.scenarios for v in s.dac_error_lsb.values())

    @property
    def wrapped(self) -> int:
        return sum(int(s.metrics.get("wrapped_samples", 0)) for s in self.scenarios)

    @property
    def passed(self) -> bool:
        return self.total_mismatches == 0 and self.max_lsb <= MAX_LSB and self.wrapped == 0

    def as_json(self) -> dict:
        return {
            "drive": self.drive,
            "fs_hz": self.fs_hz,
            "passed": self.passed,
            "total_samples": self.total_samples,
            "total_mismatches": self.total_mismatches,
            "max_dac_error_lsb": self.max_lsb,
            "reference_plant_check": self.plant_check,
            "scenarios": {s.name: {"samples": s.samples, "mismatches": s.mismatches,
                                   "first_mismatch": s.first_mismatch, "dac_error_lsb": s.dac_error_lsb,
                                   "metrics": s.metrics} for s in self.scenarios},
        }


def plant_crosscheck(h: BuiltHarness, build: Build, samples: int = 4000) -> dict[str, float]:
    """Largest |y_C - y_numpy| / max|y| of each reference plant on a random input."""
    out = {}
    rng = np.random.default_rng(12345)
    for name, plant in build.plants.items():
        u = rng.standard_normal(samples)
        y_c = run_plant(h, plant, u)
        x = np.zeros(plant.ad.shape[0])
        y_np = np.empty(samples)
        for k in range(samples):
            y_np[k] = (plant.cd @ x)[0] + plant.dd[0, 0] * u[k]
            x = plant.ad @ x + plant.bd[:, 0] * u[k]
        out[name] = float(np.max(np.abs(y_c - y_np)) / np.max(np.abs(y_np)))
    return out


def _mismatch(a: np.ndarray, b: np.ndarray) -> tuple[int, int | None]:
    bad = np.flatnonzero(np.any(a != b, axis=1))
    return int(len(bad)), (int(bad[0]) if len(bad) else None)


def verify(build: Build, harness: BuiltHarness, dump_dir: Path | None = None) -> VerifyReport:
    drive = build.drive
    results = []
    for scenario in drive.scenarios:
        sig = sample(scenario, drive.sample_rate_hz)
        rec = run_closed_loop(harness, drive, build.plants.vcm, build.plants.pzt, sig)
        model = intmodel.run(build.program, rec.isr_in)
        count, first = _mismatch(model.outputs, rec.isr_out)
        # The compiled ISR replayed open loop must reproduce itself too.
        again, first_again = _mismatch(replay(harness, rec.isr_in), rec.isr_out)
        if again and (first is None or first_again < first):
            count, first = max(count, again), first_again
        codes, exact = run_float(build.network, rec.isr_in, drive.fixed_point.rounding)
        diff = codes.astype(np.int64) - rec.isr_out.astype(np.int64)
        lsb = {a: {"max": int(np.max(np.abs(diff[:, i]))),
                   "rms": round(float(np.sqrt(np.mean(diff[:, i] ** 2.0))), 9)}
               for i, a in enumerate(ACTUATORS)}
        metrics = compute(MetricInput(drive, scenario, sig, rec, exact))
        results.append(ScenarioResult(scenario.name, sig.n, count, first, lsb, metrics, rec))
        if dump_dir is not None:
            np.savez(dump_dir / f"{scenario.name}.npz", inputs=rec.isr_in, outputs=rec.isr_out)
    return VerifyReport(drive=drive.name, fs_hz=drive.sample_rate_hz, scenarios=tuple(results),
                        plant_check=plant_crosscheck(harness, build))
