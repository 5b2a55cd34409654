"""The report's plots (matplotlib, Agg): each a function of computed values, returning PNG bytes.

No plot computes a figure the design, verify, pil or sweep JSON does not have: the numbers printed
beside each plot are read from that JSON (:mod:`.page`); the curves here are the responses and
records those figures were taken from.
"""
from __future__ import annotations

import io
import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)
import numpy as np  # noqa: E402

from ..design.loops import loop_grid, path_response  # noqa: E402
from ..spec import ACTUATORS  # noqa: E402

__all__ = ["loops_bode", "sensitivity", "scenario_response", "lsb_histograms", "learning_curve", "pil_profile",
           "sweep_distributions", "worst_bode"]

#: Points of a plotted frequency response, and samples of a plotted record (min/max envelope past it).
GRID_POINTS = 2000
RECORD_POINTS = 4000


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def _loop(paths, delay: int, w: np.ndarray) -> np.ndarray:
    return sum(path_response(p, delay, w) for p in paths)


def _paths(build):
    fb = {a: (build.design.controller.feedback(a), build.plants[a]) for a in ACTUATORS}
    return {"vcm": [fb["vcm"]], "pzt": [fb["pzt"]], "dual": [fb["vcm"], fb["pzt"]]}, fb


def loops_bode(build) -> bytes:
    """|L| and the phase of the VCM, PZT and dual loops (delay included), each with its worst-PM
    crossover and its gain-margin phase crossovers marked; and |Cv Pv|, |Cm Pm| with the hand-off."""
    drive = build.drive
    w = loop_grid(drive.sample_rate_hz, GRID_POINTS)
    f = w / (2 * math.pi)
    paths, fb = _paths(build)
    fig, axes = plt.subplots(2, 4, figsize=(16, 6.5), sharex=True)
    for col, (name, p) in enumerate(paths.items()):
        m = build.design.loops[name]
        resp = _loop(p, drive.computation_delay, w)
        mag, ax_m, ax_p = 20 * np.log10(np.abs(resp)), axes[0, col], axes[1, col]
        ax_m.semilogx(f, mag, color="C0")
        ax_m.axhline(0, color="k", lw=0.6)
        ax_m.axvline(m.crossover_hz, color="C3", ls="--", lw=0.8)
        ax_m.set_title(f"{name} loop: {m.crossover_hz:.0f} Hz, PM {abs(m.phase_margin_deg):.1f} deg, "
                       f"GM {m.gain_margin_db:.1f} dB", fontsize=9)
        for fx in m.phase_crossovers_hz:
            ax_m.axvline(fx, color="C2", ls=":", lw=0.8)
        ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(resp))), color="C0")
        ax_p.axhline(-180, color="k", lw=0.6)
        for mult in range(-5, 2):
            ax_p.axhline(-180 + 360 * mult, color="k", lw=0.3)
        ax_p.axvline(m.crossover_hz, color="C3", ls="--", lw=0.8)
        ax_m.set_ylabel("|L| (dB)")
        ax_p.set_ylabel("phase (deg)")
        ax_p.set_xlabel("Hz")
        ax_m.grid(True, which="both", lw=0.2)
        ax_p.grid(True, which="both", lw=0.2)
    ax = axes[0, 3]
    for a, color in (("vcm", "C0"), ("pzt", "C1")):
        ax.semilogx(f, 20 * np.log10(np.abs(_loop([fb[a]], drive.computation_delay, w))), color=color,
                    label=f"|C{a[0]} P{a[0]}| ({a})")
    ax.axvline(build.design.handoff_hz, color="C3", ls="--", lw=0.8, label=f"hand-off {build.design.handoff_hz:.0f} Hz")
    ax.axhline(0, color="k", lw=0.6)
    ax.legend(fontsize=8)
    ax.set_title("the two paths of the dual loop", fontsize=9)
    ax.grid(True, which="both", lw=0.2)
    axes[1, 3].axis("off")
    return _png(fig)


def sensitivity(build, family: list[tuple[float, object]]) -> bytes:
    """|S| and |T| of the dual loop, the -60 dB specification at 100 rad/s, and |S| of the VCM
    perturbed as the robust sweep does (``family``: (scale, VCM plant) pairs)."""
    drive = build.drive
    w = loop_grid(drive.sample_rate_hz, GRID_POINTS)
    f = w / (2 * math.pi)
    paths, fb = _paths(build)
    fig, ax = plt.subplots(figsize=(10, 5))
    for scale, plant in family:
        resp = _loop([(fb["vcm"][0], plant), fb["pzt"]], drive.computation_delay, w)
        ax.semilogx(f, 20 * np.log10(np.abs(1 / (1 + resp))), color="0.75", lw=0.6)
    resp = _loop(paths["dual"], drive.computation_delay, w)
    ax.semilogx(f, 20 * np.log10(np.abs(1 / (1 + resp))), color="C0", label="|S| dual loop")
    ax.semilogx(f, 20 * np.log10(np.abs(resp / (1 + resp))), color="C1", label="|T| dual loop")
    if family:
        ax.plot([], [], color="0.75", label=f"|S|, robust sweep ({family[0][0]:g} .. {family[-1][0]:g})")
    s100 = build.design.sensitivity_db_at_100_rad_s
    ax.plot([100 / (2 * math.pi)], [s100], "o", color="C3", label=f"|S(j100 rad/s)| = {s100:.1f} dB")
    ax.axhline(-60, color="C3", ls="--", lw=0.8, label="-60 dB (thesis Eq. 13 spec at 100 rad/s)")
    ax.set_xlabel("Hz")
    ax.set_ylabel("dB")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", lw=0.2)
    return _png(fig)


def _envelope(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """At most RECORD_POINTS points: every sample of a short record, the min and max of each bin of a long one."""
    if len(y) <= RECORD_POINTS:
        return t, y
    bins = RECORD_POINTS // 2
    cut = len(y) // bins * bins
    yy = y[:cut].reshape(bins, -1)
    tt = t[:cut].reshape(bins, -1)[:, 0]
    return np.repeat(tt, 2), np.column_stack([yy.min(axis=1), yy.max(axis=1)]).ravel()


def scenario_response(drive, result, comparisons: dict) -> bytes:
    """One scenario: the spot position with the fixed-point ISR (and each float comparison's closed
    loop), the focus error, and both DAC commands, the ISR's codes against the float twin's along
    the same record, the rails and the samples on them marked."""
    rec = result.record
    fs = drive.sample_rate_hz
    t = np.arange(len(rec.error_m)) / fs
    fig, axes = plt.subplots(4, 1, figsize=(11, 9), sharex=True)
    axes[0].plot(*_envelope(t, rec.position_m * 1e6), color="C0", lw=0.7, label="position, fixed-point ISR")
    for i, (label, other) in enumerate(comparisons.items()):
        axes[0].plot(*_envelope(t, other.position_m * 1e6), color=f"C{i + 2}", lw=0.6, alpha=0.8,
                     label=f"position, float {label}")
    axes[0].set_ylabel("um")
    axes[0].legend(fontsize=8, loc="upper right")
    axes[1].plot(*_envelope(t, rec.error_m * 1e9), color="C0", lw=0.7)
    axes[1].set_ylabel("error (nm)")
    for row, a in enumerate(ACTUATORS, start=2):
        dac = drive.dac[a]
        col = ACTUATORS.index(a)
        codes = rec.isr_out[:, col].astype(float) * dac.lsb
        axes[row].plot(*_envelope(t, codes), color="C0", lw=0.7, label=f"{a} DAC, fixed point")
        if result.float_codes is not None:
            axes[row].plot(*_envelope(t, result.float_codes[:, col].astype(float) * dac.lsb), color="C1", lw=0.5,
                           ls="--", label=f"{a} DAC, float twin")
        hi, lo = ((1 << (dac.bits - 1)) - 1) * dac.lsb, -(1 << (dac.bits - 1)) * dac.lsb
        for rail in (hi, lo):
            axes[row].axhline(rail, color="C3", lw=0.5, ls=":")
        on = (rec.isr_out[:, col] == (1 << (dac.bits - 1)) - 1) | (rec.isr_out[:, col] == -(1 << (dac.bits - 1)))
        if on.any():
            axes[row].plot(t[on], codes[on], ".", color="C3", ms=1.5, label=f"on a rail ({100 * on.mean():.2f} %)")
        axes[row].set_ylabel(drive.plants[a].input_unit)
        axes[row].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("s")
    axes[0].set_title(result.name, fontsize=10)
    for ax in axes:
        ax.grid(True, lw=0.2)
    return _png(fig)


def lsb_histograms(results) -> bytes:
    """Per scenario, the fixed-point DAC code minus the float twin's (blocks fed their fixed-point
    inputs: verify's criterion), both actuators, in LSB."""
    n = len(results)
    fig, axes = plt.subplots(1, n, figsize=(3 * n, 3), sharey=True)
    axes = np.atleast_1d(axes)
    for ax, r in zip(axes, results):
        diff = r.record.isr_out.astype(np.int64) - r.float_codes.astype(np.int64)
        for col, a in enumerate(ACTUATORS):
            values, counts = np.unique(diff[:, col], return_counts=True)
            ax.bar(values + (col - 0.5) * 0.35, counts / len(diff), width=0.35, label=a)
        ax.set_yscale("log")
        ax.set_title(r.name, fontsize=8)
        ax.set_xlabel("LSB")
    axes[0].set_ylabel("fraction of samples")
    axes[0].legend(fontsize=8)
    return _png(fig)


def learning_curve(per_rev: dict[str, np.ndarray], fs: float, samples_per_rev: float) -> bytes:
    """RMS focus error of each revolution of the periodic scenario's spindle harmonics: the ISR
    (ZPET-FF learning) against the float feedback alone."""
    fig, ax = plt.subplots(figsize=(9, 4))
    for i, (label, values) in enumerate(per_rev.items()):
        ax.semilogy(np.arange(1, len(values) + 1), values * 1e9, "o-", ms=2.5, lw=0.8, color=f"C{i}", label=label)
    ax.set_xlabel(f"revolution ({samples_per_rev:g} samples at {fs:g} Hz)")
    ax.set_ylabel("RMS error (nm)")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", lw=0.2)
    return _png(fig)


def pil_profile(profile: dict[str, float], labels: dict[str, str], top: int = 24) -> bytes:
    """Instructions per ``servo_step`` call charged to each op on the emulated Cortex-M4 (the
    largest ``top``)."""
    items = sorted(profile.items(), key=lambda kv: -kv[1])[:top][::-1]
    fig, ax = plt.subplots(figsize=(10, 0.28 * len(items) + 1))
    ax.barh([f"{k} ({labels.get(k, '')[:40]})" for k, _ in items], [v for _, v in items], color="C0")
    ax.set_xlabel("instructions per call")
    ax.tick_params(axis="y", labelsize=7)
    ax.grid(True, axis="x", lw=0.2)
    return _png(fig)


def sweep_distributions(rows: list[dict], figures: list[tuple[str, float | None]]) -> bytes:
    """The distribution of each figure over the sweep's variants, its floor or bound marked."""
    n = len(figures)
    cols = 3
    fig, axes = plt.subplots(math.ceil(n / cols), cols, figsize=(13, 3.2 * math.ceil(n / cols)))
    axes = np.atleast_1d(axes).ravel()
    for ax, (name, bound) in zip(axes, figures):
        values = np.array([r[name] for r in rows if isinstance(r.get(name), (int, float)) and r[name] is not None],
                          dtype=float)
        values = values[np.isfinite(values)]
        ax.hist(values, bins=40, color="C0")
        if bound is not None:
            ax.axvline(bound, color="C3", ls="--", lw=1.0, label=f"floor / bound {bound:g}")
            ax.legend(fontsize=7)
        ax.set_title(name, fontsize=8)
    for ax in axes[n:]:
        ax.axis("off")
    return _png(fig)


def worst_bode(build, variants: list[tuple[str, object]]) -> bytes:
    """The dual loop of the worst variants (``(label, plants)``) against the nominal one."""
    drive = build.drive
    w = loop_grid(drive.sample_rate_hz, GRID_POINTS)
    f = w / (2 * math.pi)
    paths, fb = _paths(build)
    fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    nominal = _loop(paths["dual"], drive.computation_delay, w)
    ax_m.semilogx(f, 20 * np.log10(np.abs(nominal)), color="k", lw=1.2, label="nominal")
    ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(nominal))), color="k", lw=1.2)
    for i, (label, plants) in enumerate(variants):
        resp = _loop([(fb["vcm"][0], plants.vcm), (fb["pzt"][0], plants.pzt)], drive.computation_delay, w)
        ax_m.semilogx(f, 20 * np.log10(np.abs(resp)), color=f"C{i}", lw=0.8, label=label)
        ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(resp))), color=f"C{i}", lw=0.8)
    ax_m.axhline(0, color="k", lw=0.5)
    ax_p.axhline(-180, color="k", lw=0.5)
    ax_m.set_ylabel("|L| dual (dB)")
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_xlabel("Hz")
    ax_m.legend(fontsize=8)
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", lw=0.2)
    return _png(fig)
