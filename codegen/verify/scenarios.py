"""Scenario signals: data (``ScenarioSpec``) -> sampled channels.

The built-in scenarios live in ``scenarios.toml`` beside this module and go
through the same validation as a user's ``[verify.scenarios.*]`` tables.
Every signal is deterministic: noise comes from ``numpy.random.default_rng``
with the signal's seed.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.signal import butter, sosfilt

from ..harness.loop import ScenarioSignals
from ..spec import Channel, ScenarioSpec, Shape, SignalSpec

__all__ = ["default_scenarios_toml", "sample", "scenario_samples"]


def default_scenarios_toml() -> str:
    return Path(__file__).with_name("scenarios.toml").read_text(encoding="utf-8")


def scenario_samples(scenario: ScenarioSpec, fs_hz: float) -> int:
    return int(round(scenario.duration_s * fs_hz))


def _component(sig: SignalSpec, t: np.ndarray, fs_hz: float) -> np.ndarray:
    """One signal, switched on over [at_s, until_s)."""
    on = t >= sig.at_s
    if sig.until_s is not None:
        on &= t < sig.until_s
    return _shape(sig, t, fs_hz) * on


def _shape(sig: SignalSpec, t: np.ndarray, fs_hz: float) -> np.ndarray:
    if sig.shape is Shape.STEP:
        return np.full(len(t), sig.amplitudes[0])
    if sig.shape is Shape.HALF_SINE:
        return sig.amplitudes[0] * np.sin(np.pi * (t - sig.at_s) / (sig.until_s - sig.at_s))
    if sig.shape is Shape.HARMONICS:
        out = np.zeros_like(t)
        for k, (a, ph) in enumerate(zip(sig.amplitudes, sig.phases_deg), start=1):
            if a:
                out += a * np.sin(2 * np.pi * k * sig.base_hz * t + np.radians(ph))
        return out
    x = np.random.default_rng(sig.seed).standard_normal(len(t))
    if sig.bandwidth_hz is not None and sig.bandwidth_hz < fs_hz / 2:
        x = sosfilt(butter(2, sig.bandwidth_hz, fs=fs_hz, output="sos"), x)
    rms = float(np.sqrt(np.mean(x * x))) or 1.0
    return sig.amplitudes[0] * x / rms


def sample(scenario: ScenarioSpec, fs_hz: float) -> ScenarioSignals:
    """The five channels of a scenario; the command also moves the target."""
    n = scenario_samples(scenario, fs_hz)
    t = np.arange(n) / fs_hz
    chans = {c: np.zeros(n) for c in Channel}
    for sig in scenario.signals:
        chans[sig.channel] = chans[sig.channel] + _component(sig, t, fs_hz)
    return ScenarioSignals(target_m=chans[Channel.TARGET] + chans[Channel.COMMAND],
                           command_m=chans[Channel.COMMAND], vcm_input=chans[Channel.VCM_INPUT],
                           pzt_input=chans[Channel.PZT_INPUT], sensor_m=chans[Channel.SENSOR])
