"""Scenario metrics, computed from the closed-loop record of the fixed-point ISR.

Each metric is a function of the scenario, its sampled signals, the record and
the float controller's unrounded commands; a scenario lists the metrics it
reports (``metrics = [...]``).  All figures are SI (s, m) or fractions.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..harness.loop import LoopRecord, ScenarioSignals
from ..spec import Channel, DriveSpec, ScenarioSpec, Shape
from ..supervisor import supervision, trace
from ..supervisor_lowering import STATUS_BITS

__all__ = ["MetricInput", "METRICS", "METRIC_NAMES", "compute", "rail_fraction"]


@dataclass(frozen=True)
class MetricInput:
    drive: DriveSpec
    scenario: ScenarioSpec
    signals: ScenarioSignals
    record: LoopRecord
    float_exact: np.ndarray   #: float controller's commands before rounding, DAC LSB [n, 2]


def _settle_index(err: np.ndarray, band: float, start: int, hold: int = 1) -> int | None:
    """First index >= start after which |err| stays within band, for at least ``hold`` samples to the
    end of the record (None if it never does: a record that enters the band in its last samples has
    not shown that it stays there)."""
    outside = np.flatnonzero(np.abs(err[start:]) > band)
    if len(outside) == 0:
        return start
    last = start + int(outside[-1]) + 1
    return last if last + hold <= len(err) else None


def _time(idx: int | None, start: int, fs: float) -> float | None:
    return None if idx is None else round((idx - start) / fs, 9)


def _first_step(m: MetricInput, channels: tuple[Channel, ...]):
    for sig in m.scenario.signals:
        if sig.shape is Shape.STEP and sig.channel in channels:
            return sig
    return None


def settling(m: MetricInput) -> dict:
    """Reference step: 2% settling time of the spot position, and overshoot."""
    fs = m.drive.sample_rate_hz
    step = _first_step(m, (Channel.COMMAND, Channel.TARGET))
    if step is None:
        return {}
    amp = step.amplitudes[0]
    k0 = int(np.ceil(step.at_s * fs))
    track = m.record.position_m - m.signals.target_m
    idx = _settle_index(track, 0.02 * abs(amp), k0)
    pos = m.record.position_m[k0:] - (m.signals.target_m[k0 - 1] if k0 else 0.0)
    overshoot = float(max(0.0, (np.max(pos * np.sign(amp)) - abs(amp)) / abs(amp)))
    return {"settling_time_s": _time(idx, k0, fs), "overshoot": round(overshoot, 6)}


def peak_recovery(m: MetricInput) -> dict:
    """Sudden disturbance: peak focus error, and the time after the disturbance
    ends until |error| stays within 2% of that peak."""
    fs = m.drive.sample_rate_hz
    step = _first_step(m, (Channel.VCM_INPUT, Channel.PZT_INPUT))
    if step is None:
        return {}
    k0 = int(np.ceil(step.at_s * fs))
    err = m.record.error_m
    peak = float(np.max(np.abs(err[k0:])))
    end = int(np.ceil((step.until_s if step.until_s is not None else step.at_s) * fs))
    idx = _settle_index(err, 0.02 * peak, end)
    return {"peak_error_m": peak, "recovery_time_s": _time(idx, end, fs)}


def residual(m: MetricInput) -> dict:
    """Periodic disturbance: RMS focus error over the last 10 revolutions, and
    the time after which |error| stays within 1% of the disturbance's peak
    (the peak of the target motion; of the error itself if the disturbance
    enters at an actuator only), None if it never does for at least the
    record's last revolution; the RMS error and the
    fraction of samples with the VCM DAC on a rail in each of the first 8
    revolutions (how the learning converges)."""
    per_rev = m.drive.samples_per_revolution
    err = m.record.error_m
    n = len(err)
    take = min(n // 2, int(round(10 * per_rev)))
    peak = float(np.max(np.abs(m.signals.target_m))) or float(np.max(np.abs(err)))
    idx = _settle_index(err, 0.01 * peak, 0, hold=int(round(per_rev)))   # a revolution within the band
    revs = [err[int(round(j * per_rev)):int(round((j + 1) * per_rev))] for j in range(8)]
    rail = _on_rail(m, "vcm")
    fs = m.drive.sample_rate_hz
    learning = _learning_start(m)
    after = None if idx is None or learning is None else round(max(0, idx - learning) / fs, 9)
    return {"residual_rms": float(np.sqrt(np.mean(err[n - take:] ** 2))),
            "converged_time_s": _time(idx, 0, fs),
            "converged_after_learning_s": after,
            "revolutions": round(take / per_rev, 3),
            "first_revolutions_rms": [float(f"{np.sqrt(np.mean(r ** 2)):.4g}") for r in revs if len(r)],
            "first_revolutions_vcm_saturated": [
                round(float(np.mean(rail[int(round(j * per_rev)):int(round((j + 1) * per_rev))])), 4)
                for j in range(8) if int(round(j * per_rev)) < n]}


#: ``out.status`` bits the metrics read from a record that has them.
RECOVERY_BIT, LEARNING_FROZEN_BIT = ({name: bit for name, bit, _ in STATUS_BITS}[k] for k in ("RECOVERY", "LEARNING_FROZEN"))


def _learning_start(m: MetricInput) -> int | None:
    """The first call at which the one-revolution memories learn (their gate open), or None: from
    the C's ``status`` when the record has it (the sweep's), else the supervisor's sequence
    (:func:`codegen.supervisor.trace`, which ``verify`` proves equal to the C's, bit for bit)."""
    z = m.drive.controller.zpetc
    if z is None:
        return None
    if m.record.status is not None:
        open_ = np.flatnonzero((m.record.status & LEARNING_FROZEN_BIT) == 0)
        return int(open_[0]) if len(open_) else None
    gate = z.learn_after_samples
    learn = trace(supervision(m.drive), m.record.isr_in[:, 0], gate).learn_n[:-1]
    open_ = np.flatnonzero(learn >= gate)
    return int(open_[0]) if len(open_) else None


def rms_error(m: MetricInput) -> dict:
    """RMS focus error over the second half of the scenario, and what the actuators are driven
    with meanwhile: each DAC's RMS, in its plant's input unit and as a fraction of its full scale
    (under sensor noise, coil heating and acoustic noise for nothing)."""
    err = m.record.error_m
    half = len(err) // 2
    out = {"steady_error_rms_m": float(np.sqrt(np.mean(err[half:] ** 2)))}
    for col, actuator in enumerate(("vcm", "pzt")):
        dac = m.drive.dac[actuator]
        rms = float(np.sqrt(np.mean((m.record.isr_out[half:, col].astype(float) * dac.lsb) ** 2)))
        out[f"{actuator}_drive_rms"] = round(rms, 6)
        out[f"{actuator}_drive_rms_fs"] = round(rms / dac.full_scale, 6)
    return out


def shock(m: MetricInput) -> dict:
    """A shock (the scenario's half-sine pulse) during a periodic disturbance: the time from the
    pulse's end until |error| stays within 1% of the ADC full scale, the RMS error over the
    revolution before the pulse and over the third revolution after its end (two revolutions
    after the shock the learned feed-forward must be working as before), their ratio, and the
    calls the ADC read at a rail."""
    pulse = next((s for s in m.scenario.signals if s.shape is Shape.HALF_SINE), None)
    if pulse is None:
        return {}
    fs = m.drive.sample_rate_hz
    per_rev = m.drive.samples_per_revolution
    start, end = int(np.ceil(pulse.at_s * fs)), int(np.ceil(pulse.until_s * fs))
    err = m.record.error_m
    rev = int(round(per_rev))
    before = float(np.sqrt(np.mean(err[max(0, start - rev):start] ** 2)))
    after = err[end + 2 * rev:end + 3 * rev]
    after_rms = float(np.sqrt(np.mean(after ** 2))) if len(after) == rev else None
    half = 1 << (m.drive.adc.bits - 1)
    codes = m.record.isr_in[:, 0].astype(np.int64)
    # the first revolution after the pulse from which every whole revolution stays within 2x
    revs = [float(np.sqrt(np.mean(err[end + j * rev:end + (j + 1) * rev] ** 2)))
            for j in range((len(err) - end) // rev)]
    late = [j for j in range(len(revs)) if all(r <= 2 * before for r in revs[j:])]
    return {"revolutions_to_2x": late[0] if late and before > 0 else None,
            "shock_recovery_time_s": _time(_settle_index(err, RECOVERY_BAND * m.drive.adc.full_scale_m, end),
                                           end, fs),
            "residual_before_rms": before, "residual_after_2_revolutions_rms": after_rms,
            "residual_ratio": None if after_rms is None or before == 0 else round(after_rms / before, 4),
            "first_revolutions_after_pulse_rms": [float(f"{r:.4g}") for r in revs[:8]],
            "adc_clipped_ms": round(float(np.sum((codes <= -half) | (codes >= half - 1))) / fs * 1e3, 4)}


#: ``recovery_time_s``: the error back within this fraction of the ADC full scale, and staying there.
RECOVERY_BAND = 0.01


def saturation(m: MetricInput) -> dict:
    """Clipping: fraction of samples at each rail, wraps (an output not on the
    rail while the float command is beyond it), and the time after the last
    disturbance ends until |error| stays within 1% of the ADC full scale (issue 14), and the
    fraction of calls the supervisor spent in recovery (codegen.supervisor)."""
    out = {}
    wraps = 0
    for col, actuator in enumerate(("vcm", "pzt")):
        bits = m.drive.dac[actuator].bits
        hi, lo = (1 << (bits - 1)) - 1, -(1 << (bits - 1))
        codes = m.record.isr_out[:, col].astype(np.int64)
        exact = m.float_exact[:, col]
        out[f"{actuator}_saturated_fraction"] = rail_fraction(m, actuator)
        wraps += int(np.sum((exact > hi + 1) & (codes != hi)) + np.sum((exact < lo - 1) & (codes != lo)))
    out["wrapped_samples"] = wraps
    ends = [s.until_s for s in m.scenario.signals if s.until_s is not None]
    if ends:
        fs = m.drive.sample_rate_hz
        end = int(np.ceil(max(ends) * fs))
        band = RECOVERY_BAND * m.drive.adc.full_scale_m
        out["recovery_time_s"] = _time(_settle_index(m.record.error_m, band, end), end, fs)
    sup = supervision(m.drive)
    if sup is not None:
        recovering = ((m.record.status & RECOVERY_BIT) != 0 if m.record.status is not None
                      else trace(sup, m.record.isr_in[:, 0], 0).recovering)
        out["recovery_mode_fraction"] = round(float(np.mean(recovering)), 6)
    return out


METRICS: dict[str, Callable[[MetricInput], dict]] = {
    "settling": settling,
    "peak_recovery": peak_recovery,
    "residual": residual,
    "rms_error": rms_error,
    "saturation": saturation,
    "shock": shock,
}
METRIC_NAMES = frozenset(METRICS)


def _on_rail(m: MetricInput, actuator: str) -> np.ndarray:
    """Per sample: the actuator's DAC code at one of its rails."""
    bits = m.drive.dac[actuator].bits
    codes = m.record.isr_out[:, ("vcm", "pzt").index(actuator)].astype(np.int64)
    return (codes == (1 << (bits - 1)) - 1) | (codes == -(1 << (bits - 1)))


def rail_fraction(m: MetricInput, actuator: str) -> float:
    """The fraction of samples the actuator's DAC code sits on a rail."""
    return round(float(np.mean(_on_rail(m, actuator))), 6)


def compute(m: MetricInput) -> dict:
    """The error's RMS and peak and the PZT's time on its rails in every scenario (a fine actuator
    that saturates outside the saturation scenario is a design error), then the scenario's metrics."""
    out: dict = {"error_rms_m": float(np.sqrt(np.mean(m.record.error_m ** 2))),
                 "error_peak_m": float(np.max(np.abs(m.record.error_m))),
                 "pzt_saturated_fraction": rail_fraction(m, "pzt")}
    for name in m.scenario.metrics:
        out.update(METRICS[name](m))
    return out
