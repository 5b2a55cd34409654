"""How fast the feedback forgets a shock: the dual loop's linear response to a pulse at the VCM input.

A shock is a force on the lens, an input disturbance ``d`` of the VCM; the focus error it leaves is
``y = P_v d / (1 + L_v + L_m)`` (``L_a = C_a P_a z^-delay``, the dual loop of thesis Eq. 50, delay
included).  The one-revolution memory cannot cancel it (it is not periodic, and the learning gate keeps
it out, codegen.supervisor), so what is left two revolutions after the pulse is the closed loop's free
response: its slowest poles set it.  ``verify``'s ``shock`` metric measures the compiled loop (its
``residual_ratio``: the third revolution after the pulse against the revolution before it); this is the
design-side figure behind it, cheap enough to compute for every design ``servogen tradeoff`` tries:

- ``tail_ratio``: the RMS of ``y`` over the revolution ``revolutions`` revolutions after the pulse's end,
  over its RMS in the first revolution after it (linear: the ADC's clipping during the pulse is not
  modelled, so the compiled loop's tail is somewhat longer);
- the slowest closed-loop pole: its radius ``|z|``, its frequency, and its time constant
  ``-1 / (fs ln |z|)``.  A tail ratio ``r`` over ``k`` revolutions of ``N`` samples needs every pole
  with ``|z|^(k N) <= r`` at least;
- each actuator's linear command peak, ``max |K_a y|`` for the scenario's pulse amplitude, in its input
  unit and as a fraction of its DAC's full scale.  Above 1 the DAC saturates in the compiled loop.  For
  the PZT this is the stroke that a design's bandwidth asks of the fine stage in a shock.  A dual loop
  that crosses over well above the VCM alone gives the PZT about unit loop gain near the VCM's
  crossover, and the shock's error lives there (README, "What the dual crossover costs in a shock").
"""
from __future__ import annotations

import math

import control as ct
import numpy as np

from ..spec import ACTUATORS, Channel, DriveSpec, Shape
from .loops import block_ss, delayed_plant_ss, paths_ss
from .model import Design

__all__ = ["linear_shock", "pulse_tail", "shock_pulse", "DEFAULT_SHOCK_WIDTH_S"]

#: The pulse width of the linear shock tail when the drive has no ``shock`` scenario (the shipped one's).
DEFAULT_SHOCK_WIDTH_S = 1e-3


def shock_pulse(drive: DriveSpec) -> tuple[float, float | None]:
    """The half-sine VCM-input pulse of the drive's first scenario with the ``shock`` metric: its width,
    in whole samples as ``verify`` samples it (on from ceil(at fs) to ceil(until fs)), and its peak in
    the VCM's input unit; else ``DEFAULT_SHOCK_WIDTH_S`` and None."""
    fs = drive.sample_rate_hz
    for scenario in drive.scenarios:
        if "shock" not in scenario.metrics:
            continue
        for s in scenario.signals:
            if s.shape is Shape.HALF_SINE and s.channel is Channel.VCM_INPUT:
                return (math.ceil(s.until_s * fs) - math.ceil(s.at_s * fs)) / fs, s.amplitudes[0]
    return DEFAULT_SHOCK_WIDTH_S, None


def pulse_tail(design: Design, width_s: float, revolutions: int = 2, amplitude: float | None = None) -> dict:
    """The linear shock tail of ``design``'s feedback (module doc): a half-sine of ``width_s`` (rounded to
    whole samples) at the VCM input, from sample 0; with ``amplitude`` (the pulse's peak, the VCM's input
    unit) also each actuator's linear command peak (``command_peak``, and ``command_peak_fs`` over its
    DAC's full scale)."""
    drive = design.drive
    fs = drive.sample_rate_hz
    rev = int(round(drive.samples_per_revolution))
    loop = paths_ss([(design.controller.feedback(a), design.plants[a]) for a in ACTUATORS],
                    drive.computation_delay)
    sensitivity = ct.feedback(ct.ss([], [], [], [[1.0]], dt=1.0 / fs), loop)
    response = ct.series(delayed_plant_ss(design.plants.vcm, 0), sensitivity)
    width = max(1, int(round(width_s * fs)))
    k = np.arange(width + (revolutions + 1) * rev)
    pulse = np.where(k < width, np.sin(np.pi * k / width), 0.0)
    y = np.ravel(ct.forced_response(response, T=k / fs, U=pulse).outputs)
    peaks = {}
    if amplitude is not None:
        for a in ACTUATORS:
            u = ct.forced_response(block_ss(design.controller.feedback(a)), T=k / fs, U=y).outputs
            peaks[a] = abs(amplitude) * float(np.max(np.abs(u)))
    rms = [float(np.sqrt(np.mean(y[width + j * rev:width + (j + 1) * rev] ** 2))) for j in range(revolutions + 1)]
    poles = np.linalg.eigvals(np.asarray(ct.feedback(loop, 1).A, dtype=float))
    slowest = poles[np.argmax(np.abs(poles))]
    radius = float(abs(slowest))
    return {"tail_ratio": rms[-1] / rms[0], "revolutions": revolutions,
            "slowest_pole_radius": radius, "slowest_pole_hz": abs(float(np.angle(slowest))) * fs / (2 * math.pi),
            "slowest_pole_tau_s": -1.0 / (fs * math.log(radius)) if 0 < radius < 1 else None,
            **({"command_peak": peaks, "command_peak_fs": {a: v / drive.dac[a].full_scale for a, v in peaks.items()}}
               if peaks else {})}


def linear_shock(design: Design) -> dict:
    """:func:`pulse_tail` for the drive's own shock pulse (:func:`shock_pulse`), with the pulse's
    ``width_s`` and ``amplitude`` (None without a ``shock`` scenario: no command peaks then): what
    ``servogen design`` prints and ``design.json`` holds as ``shock_linear``."""
    width, amplitude = shock_pulse(design.drive)
    return {"width_s": width, "amplitude": amplitude, **pulse_tail(design, width, amplitude=amplitude)}
