"""What sensor noise costs in actuator drive, and its trade-off against the DOB's Q-filter cutoff.

White sensor noise ``n`` (per-sample RMS ``sigma``, in m) enters the error as ``e = S n`` and each
actuator's command as ``u_a = -K_a S n`` (``S = 1 / (1 + sum_a K_a P_a z^-d)``, the dual loop's
sensitivity, computation delay included).  Its RMS is ``sigma`` times the H2 norm of ``K_a S``,
taken here on the unit circle by the midpoint rule (``K_a`` has integrators: ``K_a S`` is finite at
z = 1, but a state-space realisation of the product is not minimal there, and its Lyapunov equation
singular).  The ISR adds its ZPET feed-forward and its quantisation on top: ``verify``'s
``sensor_noise_vcm_drive_rms`` measures the compiled loop, and a test holds the two within 5%.
"""
from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

from ..errors import ConfigError, DesignError
from ..spec import ACTUATORS, Channel, DriveSpec, PoleTarget, Shape
from .loops import path_response
from .model import Design
from .transient import pulse_tail, shock_pulse

__all__ = ["sensor_noise_rms", "sensor_noise_drive", "qfilter_tradeoff", "POINTS"]

#: Midpoints on [0, pi): the H2 integral's grid (the loops' resonances are far wider than pi / 2^15).
POINTS = 1 << 15


def sensor_noise_rms(drive: DriveSpec) -> tuple[float, str]:
    """The white sensor noise of the drive's ``noise`` scenario (or the first scenario with one): its
    per-sample RMS in m, and the scenario's name."""
    for scenario in sorted(drive.scenarios, key=lambda s: s.name != "noise"):
        white = [s for s in scenario.signals if s.channel is Channel.SENSOR and s.shape is Shape.NOISE
                 and s.bandwidth_hz is None]
        if white:
            return math.sqrt(sum(s.amplitudes[0] ** 2 for s in white)), scenario.name
    raise ConfigError("verify.scenarios", "", "no scenario has white sensor noise (a sensor_m noise signal "
                      "without bandwidth_hz): the noise drive needs one")


def sensor_noise_drive(design: Design, sigma_m: float) -> dict[str, float]:
    """Each actuator's command RMS (its input unit) under white sensor noise of RMS ``sigma_m``."""
    drive = design.drive
    fs = drive.sample_rate_hz
    w = (np.arange(POINTS) + 0.5) * math.pi / POINTS * fs
    paths = [(design.controller.feedback(a), design.plants[a]) for a in ACTUATORS]
    sens = 1.0 / (1.0 + sum(path_response(p, drive.computation_delay, w) for p in paths))
    return {a: sigma_m * float(np.sqrt(np.mean(np.abs(block.response(w) * sens) ** 2)))
            for a, (block, _) in zip(ACTUATORS, paths)}


def _with_cutoff(drive: DriveSpec, cutoff_hz: float, feedback_pole: PoleTarget | None = None,
                 observer_pole: PoleTarget | None = None, pzt_crossover_hz: float | None = None) -> DriveSpec:
    """``drive`` with the VCM Q-filter at ``cutoff_hz`` and, if given, ``feedback_pole`` / ``observer_pole``
    for the first target of the VCM's state feedback F / observer L (their slowest pairs in the shipped
    configs), and the PZT's dual-loop crossover at ``pzt_crossover_hz`` (a lead or low-pass PZT)."""
    robust = drive.controller.robust
    vcm = dataclasses.replace(robust.vcm, q_filter=dataclasses.replace(robust.vcm.q_filter, cutoff_hz=cutoff_hz))
    for field, key, pole in (("feedback", "feedback_poles", feedback_pole), ("observer", "observer_poles", observer_pole)):
        if pole is None:
            continue
        gain = getattr(vcm, field)
        if not gain.poles:
            raise ConfigError(f"controller.robust.vcm.{key}", gain.method.value,
                              "the pole trade-off needs the VCM gain placed by poles")
        vcm = dataclasses.replace(vcm, **{field: dataclasses.replace(gain, poles=(pole,) + gain.poles[1:])})
    pzt = robust.pzt
    if pzt_crossover_hz is not None:
        if not hasattr(pzt, "crossover_hz"):
            raise ConfigError("controller.robust.pzt.design", "coprime",
                              "the PZT crossover trade-off needs a PZT tuned to a crossover ('lead' or 'lag')")
        pzt = dataclasses.replace(pzt, crossover_hz=pzt_crossover_hz)
    return dataclasses.replace(drive, controller=dataclasses.replace(
        drive.controller, robust=dataclasses.replace(robust, vcm=vcm, pzt=pzt)))


def qfilter_tradeoff(drive: DriveSpec, plants, cutoffs_hz: tuple[float, ...], design_fn,
                     feedback_poles: tuple[PoleTarget | None, ...] = (None,),
                     observer_poles: tuple[PoleTarget | None, ...] = (None,),
                     pzt_crossovers_hz: tuple[float | None, ...] = (None,)) -> list[dict]:
    """The robust servo redesigned at each VCM Q-filter cutoff (and each first VCM feedback pole of
    ``feedback_poles``, observer pole of ``observer_poles`` and PZT dual-loop crossover of
    ``pzt_crossovers_hz``; None: the config's): its loops, |S(j100 rad/s)|, the Ks sweep, the
    sensor-noise drive and the linear shock tail with each actuator's command peak
    (:func:`codegen.design.transient.pulse_tail`, with the pulse of the drive's ``shock`` scenario if it
    has one), or why the design is refused (a floor missed)."""
    sigma, _ = sensor_noise_rms(drive)
    width, amplitude = shock_pulse(drive)
    rows = []
    for pole, observer, pzt_hz, cutoff in itertools.product(feedback_poles, observer_poles, pzt_crossovers_hz,
                                                            cutoffs_hz):
        row: dict = {"cutoff_hz": cutoff}
        for key, p in (("feedback_pole", pole), ("observer_pole", observer)):
            if p is not None:
                row[key] = {"freq_hz": p.freq_hz, "damping": p.damping}
        if pzt_hz is not None:
            row["pzt_crossover_hz"] = pzt_hz
        try:
            d = design_fn(_with_cutoff(drive, cutoff, pole, observer, pzt_hz), plants)
        except DesignError as exc:
            row.update(designed=False, reason=str(exc))
            rows.append(row)
            continue
        drive_rms = sensor_noise_drive(d, sigma)
        row.update(designed=True, loops={k: {"crossover_hz": round(m.crossover_hz, 1),
                                             "phase_margin_deg": round(m.phase_margin_deg, 1),
                                             "gain_margin_db": round(m.gain_margin_db, 2)} for k, m in d.loops.items()},
                   s_100_db=round(d.sensitivity_db_at_100_rad_s, 2),
                   robust_stable=bool(d.robust["all_stable"]),
                   **{f"{a}_drive_rms": round(v, 4) for a, v in drive_rms.items()},
                   **{f"{a}_drive_rms_fs": round(v / drive.dac[a].full_scale, 4) for a, v in drive_rms.items()},
                   shock_tail=pulse_tail(d, width, amplitude=amplitude))
        rows.append(row)
    return rows
