"""Stage 9: verification of the compiled ISR.

For every scenario:

1. the closed loop runs in C: generated fixed-point ISR against the float64
   ZOH reference plants, with ADC/DAC quantisation and the computation delay;
2. the recorded ADC codes are replayed through the Python integer model and
   compared with the C, bit for bit: every output sample of the closed loop
   and of an open-loop replay, and the whole state struct (every history
   and integrator) after every sample of the replay;
3. the same codes go through the float64 controller (same network,
   unquantised, same DAC rounding) and the fixed-vs-float difference is
   measured in DAC LSB, with every block of the float controller fed the
   fixed-point values of its inputs (``dac_error_lsb``, the criterion), and
   end to end (``open_loop_dac_error_lsb``, reported).  The end-to-end
   replay is open loop: an integrator that integrates an upstream block's
   rounding (the DOB integrators after the 2DOF model-error block) drifts
   from its float twin without bound, as any type-2 controller would, while
   in the closed loop the feedback removes it.  Feeding each block its
   fixed-point inputs measures what the fixed-point stage controls: each
   block's own arithmetic;
4. the scenario's metrics are computed from the record; a periodic
   scenario's (``residual``) from closed loops of its synchronous part and of
   its other components, each alone (:func:`_periodic`).

The C reference plant is also cross-checked against a numpy simulation of
the same matrices.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import intmodel
from ..floatmodel import run_float
from ..harness.build import BuiltHarness
from ..harness.loop import LoopRecord, replay_states, replay_status, run_closed_loop, run_closed_loop_float, run_plant
from ..pipeline import Build
from ..spec import ACTUATORS, ControllerType, Shape
from .metrics import MetricInput, compute, residual
from .scenarios import sample

__all__ = ["ScenarioResult", "VerifyReport", "verify", "plant_crosscheck", "synchronous", "comparison_runs"]

#: Largest allowed |fixed - float| in DAC LSB for a passing verification.
MAX_LSB = 1


@dataclass(frozen=True)
class ScenarioResult:
    name: str
    samples: int
    mismatches: int
    first_mismatch: int | None
    mismatch_in: str | None          #: what differed first: 'output vcm' or a state member
    dac_error_lsb: dict[str, dict[str, float]]       #: blocks fed their fixed-point inputs (criterion)
    open_loop_dac_error_lsb: dict[str, dict[str, float]]   #: the float network end to end
    metrics: dict
    record: LoopRecord = field(repr=False)
    #: the float twin's DAC codes along the same record, every block fed its fixed-point inputs
    #: (the criterion's comparison: ``dac_error_lsb``), int [n, 2]
    float_codes: np.ndarray | None = field(default=None, repr=False)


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
                                   "first_mismatch": s.first_mismatch, "mismatch_in": s.mismatch_in,
                                   "dac_error_lsb": s.dac_error_lsb,
                                   "open_loop_dac_error_lsb": s.open_loop_dac_error_lsb,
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


def _lsb(codes: np.ndarray, isr_out: np.ndarray) -> dict[str, dict[str, float]]:
    diff = codes.astype(np.int64) - isr_out.astype(np.int64)
    return {a: {"max": int(np.max(np.abs(diff[:, i]))), "rms": round(float(np.sqrt(np.mean(diff[:, i] ** 2.0))), 9)}
            for i, a in enumerate(ACTUATORS)}


def _compare(build: Build, harness: BuiltHarness, model: intmodel.IntegerRun,
             rec: LoopRecord) -> tuple[int, int | None, str | None]:
    """Samples where the C and the model differ, the first, and in what (a block of samples at a time)."""
    n = len(rec.isr_in)
    bad = np.zeros(n, dtype=bool)
    first, where = None, None

    def mark(name: str, start: int, want: np.ndarray, got: np.ndarray) -> None:
        nonlocal first, where
        rows = np.any(want != got, axis=1)
        if rows.any():
            k = start + int(np.argmax(rows))
            if first is None or k < first:
                first, where = k, name
            bad[start:start + len(rows)] |= rows

    for i, a in enumerate(ACTUATORS):
        mark(f"output {a}", 0, model.outputs[:, i:i + 1], rec.isr_out[:, i:i + 1])
    mark("status", 0, model.status[:, None], replay_status(harness, rec.isr_in)[:, None])
    for start, replayed, states in replay_states(harness, build.program, rec.isr_in):
        stop = start + len(replayed)
        for i, a in enumerate(ACTUATORS):
            mark(f"replayed output {a}", start, rec.isr_out[start:stop, i:i + 1], replayed[:, i:i + 1])
        expected = intmodel.state_trace(build.program, model, start, stop)
        for m in expected:
            mark(f"state {m}", start, expected[m], states[m])
    return int(bad.sum()), first, where


def _own_label(build: Build, scenario) -> str:
    """What the fixed-point ISR is called beside the comparisons: the scenario's
    label, unless the controller lacks what it names (the PID, or no ZPET-FF)."""
    if scenario.label == "zpet_ff" and not build.design.controller.memories:
        return "feedback"
    return "pid" if build.drive.controller.type is ControllerType.PID else scenario.label


def synchronous(sig, spindle_hz: float) -> bool:
    """A spindle harmonic (what the one-revolution memory can learn)."""
    if sig.shape is not Shape.HARMONICS:
        return False
    ratio = sig.base_hz / spindle_hz
    return abs(ratio - round(ratio)) <= 1e-9 * ratio and round(ratio) >= 1


def _periodic(build: Build, harness: BuiltHarness, scenario) -> dict:
    """``residual`` metrics of the synchronous part and, separately, of the rest.

    Each part runs as its own closed loop (the ISR, and each float
    comparison): the loop is linear apart from quantisation and clamps, so
    the parts are what the full disturbance is made of, and a part's
    residual is not hidden under the other's.  Keys: ``residual_rms`` and
    ``converged_time_s`` as ``{label: value}``; ``non_harmonic_`` ones for
    the components that are not spindle harmonics, with their frequencies.
    """
    drive = build.drive
    spindle = drive.spindle_rpm / 60.0
    own = _own_label(build, scenario)
    groups = (("", [s for s in scenario.signals if synchronous(s, spindle)]),
              ("non_harmonic_", [s for s in scenario.signals if not synchronous(s, spindle)]))
    out: dict = {}
    for prefix, signals in groups:
        if not signals:
            continue
        part = dataclasses.replace(scenario, signals=tuple(signals))
        sig = sample(part, drive.sample_rate_hz)
        rec = run_closed_loop(harness, drive, build.plants.vcm, build.plants.pzt, sig)
        runs = {label: residual(MetricInput(drive, part, sig, r, np.zeros((sig.n, 2))))
                for label, r in {own: rec, **comparison_runs(build, harness, scenario, sig, own)}.items()}
        for key in ("residual_rms", "converged_time_s", "converged_after_learning_s", "first_revolutions_rms",
                    "first_revolutions_vcm_saturated"):
            out[prefix + key] = {label: r[key] for label, r in runs.items()}
        if prefix:
            out["non_harmonic_hz"] = sorted({s.base_hz for s in signals if s.shape is Shape.HARMONICS})
    return out


def _sensor_noise_drive(build: Build, harness: BuiltHarness, scenario) -> dict:
    """The DAC drive the sensor noise alone causes (issue 14: coil heating and acoustic noise for
    nothing): the scenario's ``sensor_m`` components alone in their own closed loop, each DAC's RMS
    over the second half, in its plant's input unit and as a fraction of its full scale."""
    noise = [s for s in scenario.signals if s.channel.value == "sensor_m"]
    if not noise:
        return {}
    drive = build.drive
    sig = sample(dataclasses.replace(scenario, signals=tuple(noise)), drive.sample_rate_hz)
    rec = run_closed_loop(harness, drive, build.plants.vcm, build.plants.pzt, sig)
    half = sig.n // 2
    out = {}
    for col, a in enumerate(ACTUATORS):
        rms = float(np.sqrt(np.mean((rec.isr_out[half:, col].astype(float) * drive.dac[a].lsb) ** 2)))
        out[f"sensor_noise_{a}_drive_rms"] = round(rms, 6)
        out[f"sensor_noise_{a}_drive_rms_fs"] = round(rms / drive.dac[a].full_scale, 6)
    return out


def comparison_runs(build: Build, harness: BuiltHarness, scenario, sig, own: str | None = None) -> dict[str, LoopRecord]:
    """The closed loop of each float comparison the scenario names (not the ISR's own label, ``own``:
    by default the one :func:`_own_label` gives)."""
    own = _own_label(build, scenario) if own is None else own
    out = {}
    for name in scenario.compare:
        controller = build.design.comparisons.get(name)
        if controller is not None and name != own:
            out[name] = run_closed_loop_float(harness, build.drive, build.plants.vcm, build.plants.pzt, sig,
                                              controller.mimo_ss())
    return out


def _with_comparisons(build: Build, harness: BuiltHarness, scenario, sig, metrics: dict,
                      exact: np.ndarray) -> dict:
    """Scenario metrics as {label: value}: the fixed-point ISR beside each float comparison."""
    drive = build.drive
    own = _own_label(build, scenario)
    runs = {own: metrics}
    for name, rec in comparison_runs(build, harness, scenario, sig, own).items():
        runs[name] = compute(MetricInput(drive, scenario, sig, rec, exact))
    out = {k: v for k, v in metrics.items() if k in ("error_rms_m", "error_peak_m")}
    for key in metrics:
        if key not in out:
            out[key] = {label: m.get(key) for label, m in runs.items()}
    return out


def verify(build: Build, harness: BuiltHarness, dump_dir: Path | None = None) -> VerifyReport:
    drive = build.drive
    results = []
    for scenario in drive.scenarios:
        sig = sample(scenario, drive.sample_rate_hz)
        rec = run_closed_loop(harness, drive, build.plants.vcm, build.plants.pzt, sig)
        status = replay_status(harness, rec.isr_in) if build.program.shock else None
        model = intmodel.run(build.program, rec.isr_in, rec.isr_out, status=status)
        count, first, where = _compare(build, harness, model, rec)
        frac = build.fixed.frac()
        fixed_values = {name: np.array(v, dtype=np.float64) * 2.0 ** -frac[name] for name, v in model.signals.items()}
        codes, exact = run_float(build.network, rec.isr_in, drive.fixed_point.rounding, block_inputs=fixed_values,
                                 outputs=rec.isr_out, status=status)
        lsb = _lsb(codes, rec.isr_out)
        open_codes, _ = run_float(build.network, rec.isr_in, drive.fixed_point.rounding, outputs=rec.isr_out,
                                  status=status)
        open_lsb = _lsb(open_codes, rec.isr_out)
        periodic = "residual" in scenario.metrics
        plain = dataclasses.replace(scenario, metrics=tuple(m for m in scenario.metrics if m != "residual"))
        metrics = compute(MetricInput(drive, plain, sig, rec, exact))
        if plain.compare and plain.metrics:
            metrics = _with_comparisons(build, harness, plain, sig, metrics, exact)
        if periodic:
            metrics.update(_periodic(build, harness, scenario))
        if "rms_error" in scenario.metrics:
            metrics.update(_sensor_noise_drive(build, harness, scenario))
        results.append(ScenarioResult(scenario.name, sig.n, count, first, where, lsb, open_lsb, metrics, rec, codes))
        if dump_dir is not None:
            np.savez(dump_dir / f"{scenario.name}.npz", inputs=rec.isr_in, outputs=rec.isr_out)
    return VerifyReport(drive=drive.name, fs_hz=drive.sample_rate_hz, scenarios=tuple(results),
                        plant_check=plant_crosscheck(harness, build))
