"""``servogen tradeoff``: what the sensor noise costs in VCM drive, against |S(j100 rad/s)|, the
margins and the linear shock tail, over the DOB's Q-filter cutoff and, optionally, the first pole pair of
the VCM's state feedback F and of its observer L and the PZT's dual-loop crossover (issues [2/4], [3/4];
codegen.design.noise, codegen.design.transient)."""
from __future__ import annotations

import argparse

from . import config
from .design import design
from .design.noise import qfilter_tradeoff, sensor_noise_rms
from .errors import ConfigError
from .output import write_json
from .plant import condition
from .spec import ACTUATORS, ControllerType, PerActuator, PoleTarget

__all__ = ["tradeoff_command", "S100_SPEC_DB", "DEFAULT_FACTORS"]

#: Thesis Eq. 13's specification of the low-frequency rejection.
S100_SPEC_DB = -60.0
#: The cutoffs tried by default, as multiples of the config's.
DEFAULT_FACTORS = (0.8, 0.87, 0.93, 1.0, 1.17)


def _cutoffs(text: str | None, shipped: float, nyquist: float) -> tuple[float, ...]:
    if text is None:
        return tuple(round(shipped * f, 1) for f in DEFAULT_FACTORS)
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError("--cutoffs", text, "must be comma-separated frequencies in Hz") from None
    bad = [v for v in values if not 0 < v < nyquist]
    if bad or not values:
        raise ConfigError("--cutoffs", text, f"every cutoff must lie in (0, {nyquist:g}) Hz")
    return values


def _poles(text: str | None, flag: str) -> tuple[PoleTarget | None, ...]:
    """``--vcm-feedback-poles`` / ``--vcm-observer-poles HZ:ZETA,...``: pairs (0 < zeta < 1) tried for
    the first target of the VCM's F / L."""
    if text is None:
        return (None,)
    poles = []
    for item in text.split(","):
        try:
            hz, zeta = (float(v) for v in item.split(":"))
        except ValueError:
            raise ConfigError(flag, text, "must be comma-separated HZ:ZETA pairs") from None
        if not (hz > 0 and 0 < zeta < 1):
            raise ConfigError(flag, text, "every pair needs HZ > 0 and 0 < ZETA < 1")
        poles.append(PoleTarget(hz, zeta))
    return tuple(poles)


def _crossovers(text: str | None, nyquist: float) -> tuple[float | None, ...]:
    """``--pzt-crossovers HZ,...``: the PZT's dual-loop crossover targets tried (None: the config's)."""
    if text is None:
        return (None,)
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError("--pzt-crossovers", text, "must be comma-separated frequencies in Hz") from None
    if not values or any(not 0 < v < nyquist for v in values):
        raise ConfigError("--pzt-crossovers", text, f"every crossover must lie in (0, {nyquist:g}) Hz")
    return values


def best(rows: list[dict]) -> dict | None:
    """The least VCM drive among the designs that meet every floor, the Ks sweep and the |S(j100)| spec."""
    ok = [r for r in rows if r["designed"] and r["robust_stable"] and r["s_100_db"] <= S100_SPEC_DB]
    return min(ok, key=lambda r: r["vcm_drive_rms"]) if ok else None


def tradeoff_command(args: argparse.Namespace) -> int:
    drive = config.load(args.config)
    if drive.controller.type is not ControllerType.ROBUST or drive.controller.robust is None:
        raise ConfigError("controller.type", drive.controller.type.value, "the trade-off is the robust servo's "
                          "(its DOB's Q-filter)")
    shipped = drive.controller.robust.vcm.q_filter.cutoff_hz
    cutoffs = _cutoffs(args.cutoffs, shipped, drive.sample_rate_hz / 2)
    poles = _poles(args.vcm_feedback_poles, "--vcm-feedback-poles")
    observers = _poles(args.vcm_observer_poles, "--vcm-observer-poles")
    sigma, scenario = sensor_noise_rms(drive)
    plants = PerActuator(*(condition(drive.plants[a], drive.sample_rate_hz) for a in ACTUATORS))
    pzt_crossovers = _crossovers(args.pzt_crossovers, drive.sample_rate_hz / 2)
    rows = qfilter_tradeoff(drive, plants, cutoffs, design, poles, observers, pzt_crossovers)
    chosen = best(rows)
    doc = {"drive": drive.name, "sensor_noise_rms_m": sigma, "scenario": scenario, "config_cutoff_hz": shipped,
           "s_100_spec_db": S100_SPEC_DB, "rows": rows, "best_cutoff_hz": chosen["cutoff_hz"] if chosen else None,
           "best_feedback_pole": chosen.get("feedback_pole") if chosen else None,
           "best_observer_pole": chosen.get("observer_pole") if chosen else None,
           "best_pzt_crossover_hz": chosen.get("pzt_crossover_hz") if chosen else None}
    if args.json:
        write_json(args.json, doc)
    if args.json != "-":
        print(_summary(doc, drive))
    return 0


def _summary(doc: dict, drive) -> str:
    unit = {a: drive.plants[a].input_unit for a in ACTUATORS}
    lines = [f"servogen tradeoff: drive '{doc['drive']}', {doc['sensor_noise_rms_m'] * 1e9:.0f} nm RMS white sensor "
             f"noise (scenario {doc['scenario']}), VCM Q-filter cutoff (config: {doc['config_cutoff_hz']:g} Hz)",
             "  shock tail: the linear error 2 revolutions after the shock pulse / in the first revolution after it,"
             " and the slowest closed-loop pole's time constant; shock PZT: the PZT's linear command peak in that"
             " pulse, in % of its DAC's full scale (above 100%: it saturates); dual/VCM: the crossovers' ratio",
             "  F pole        L pole        PZT xover  cutoff     VCM drive          PZT drive          |S(j100)|  "
             "shock tail          shock PZT  dual/VCM  vcm / pzt / dual loop (crossover Hz, PM deg, GM dB)"]
    for r in doc["rows"]:
        head = ("".join("  config      " if p is None else f"  {p['freq_hz']:5.0f} Hz {p['damping']:.2f}"
                        for p in (r.get("feedback_pole"), r.get("observer_pole")))
                + ("  config    " if "pzt_crossover_hz" not in r else f"  {r['pzt_crossover_hz']:6.0f} Hz")
                + f"  {r['cutoff_hz']:7.1f} Hz")
        if not r["designed"]:
            lines.append(f"{head}  refused: {r['reason']}")
            continue
        loops = " / ".join(f"{m['crossover_hz']:.0f} {m['phase_margin_deg']:.1f} {m['gain_margin_db']:.1f}"
                           for m in (r["loops"][k] for k in ("vcm", "pzt", "dual")))
        notes = [] if r["s_100_db"] <= doc["s_100_spec_db"] else [f"|S(j100)| above {doc['s_100_spec_db']:g} dB"]
        if not r["robust_stable"]:
            notes.append("a Ks-perturbed loop unstable")
        tail = r["shock_tail"]
        tau = tail["slowest_pole_tau_s"]
        lines.append(f"{head}  {r['vcm_drive_rms']:.3f} {unit['vcm']} ({100 * r['vcm_drive_rms_fs']:4.1f}% FS)"
                     f"  {r['pzt_drive_rms']:.3f} {unit['pzt']} ({100 * r['pzt_drive_rms_fs']:4.1f}% FS)"
                     f"  {r['s_100_db']:6.1f} dB  {tail['tail_ratio']:.2e} tau "
                     + (f"{tau * 1e3:4.2f} ms" if tau is not None else "   none")
                     + (f"  {100 * tail['command_peak_fs']['pzt']:7.0f}%" if "command_peak_fs" in tail else "        -")
                     + f"  {r['loops']['dual']['crossover_hz'] / r['loops']['vcm']['crossover_hz']:8.2f}"
                     + f"  {loops}" + (f"  ({'; '.join(notes)})" if notes else ""))
    if doc["best_cutoff_hz"] is None:
        lines.append("  no cutoff tried meets every floor and the |S(j100)| spec")
    else:
        r = next(r for r in doc["rows"] if r["cutoff_hz"] == doc["best_cutoff_hz"]
                 and r.get("feedback_pole") == doc["best_feedback_pole"]
                 and r.get("observer_pole") == doc["best_observer_pole"]
                 and r.get("pzt_crossover_hz") == doc["best_pzt_crossover_hz"])
        at = "".join(f", {name} pole {p['freq_hz']:g} Hz / {p['damping']:g}"
                     for name, p in (("F", r.get("feedback_pole")), ("L", r.get("observer_pole"))) if p is not None)
        at += f", PZT crossover {r['pzt_crossover_hz']:g} Hz" if "pzt_crossover_hz" in r else ""
        lines.append(f"  least VCM drive meeting every floor and |S(j100)| <= {doc['s_100_spec_db']:g} dB: "
                     f"{r['cutoff_hz']:g} Hz{at}, {r['vcm_drive_rms']:.3f} {unit['vcm']} RMS")
    return "\n".join(lines)
