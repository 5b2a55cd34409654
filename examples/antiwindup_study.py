"""Observer-form anti-windup against the integrators' hold, on a shock (issue [3/4] item 1; README "Anti-windup").

    .venv/bin/python examples/antiwindup_study.py [CONFIG ...]   (default: mini_odd.toml, mini_odd_wide.toml)

A study, not a product path: it runs each drive's designed float feedback (the blocks the ISR realises,
``Design.controller.feedback``, as state space) against the plants' exact ZOH models, with the computation
delay, both DACs saturating at their full scale and the ADC clipping at its own, for a 1 ms half-sine pulse
at the VCM input from rest (no runout, no learning, no 2DOF, and no supervisor: what the feedback alone does
with the saturation).  Each VCM controller variant:

- ``plain``: the controller integrates its own command, applied or not;
- ``hold``: its integrator branch does not integrate at a call that follows one whose VCM command was beyond
  the DAC (the shipped rule, ``[supervisor] hold_integrators``);
- ``observer r``: the observer form ``x+ = A x + B e + H (sat(u) - u)``, the controller fed the output that was
  applied, with ``H`` placing every eigenvalue of ``A - H C`` at radius ``r`` (``scipy.signal.place_poles``,
  spread over 0.9 r .. r); the same controller whenever nothing saturates;
- ``model (IMC)``: the model-recovery form with no recovery gain, the controller fed ``e + P_v (sat(u) - u)``
  (the error the unsaturated command would have left; the loop through the saturation is then open and,
  for a stable plant, stable whatever the saturation does, but only while the ADC reads the error).

Printed per pulse, as a Markdown table: how long the ADC read at its clip, the time from the pulse's end until
|error| stays within 1% of the ADC range, and the RMS error over the third revolution after the pulse (what
verify's ``residual_ratio`` divides by the residual before the shock: 1.64 nm on the shipped drive, so its 2x
target is 3.3 nm).  The float loop here keeps the shipped drive's spot with the hold up to a 6.9 V pulse
(7.0 V is lost); ``servogen verify``'s compiled loop, with the runout, the learned feed-forward and the
supervisor, up to 7.05 V (README "Anti-windup"): the same edge within 2%.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import scipy.linalg as sl
from scipy.signal import place_poles

from codegen import config
from codegen.design.blocks import IntegratorChain
from codegen.pipeline import build

HERE = Path(__file__).resolve().parent
AMPLITUDES_V = (2.5, 5.0, 6.25, 6.9, 7.0, 8.0)
RADII = (0.5, 0.8, 0.9, 0.95, 0.97)
RUN_S, START_S, WIDTH_S = 0.2, 0.002, 1e-3


def feedback_ss(block):
    """The block's branches stacked (A block-diagonal), and the state indices of its integrator chain.

    The chain is in the ISR's coordinates (``IntegratorChain``): ``I_m[n+1] = I_m[n] + r_m e[n] +
    I_(m+1)[n]``, the output reading ``I_1``, so that its states are volts and clamp at the DAC's full
    scale as the ISR's do."""
    parts, integrator, n = [], [], 0
    for br in block.branches:
        if isinstance(br, IntegratorChain):
            k = len(br.residues)
            a = np.eye(k) + np.diag(np.ones(k - 1), 1)
            b, c, d = np.array(br.residues, dtype=float)[:, None], np.eye(1, k), np.zeros((1, 1))
            integrator += range(n, n + k)
        else:
            sys_ = br.ss(1.0 / block.fs_hz)
            a, b, c, d = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (sys_.A, sys_.B, sys_.C, sys_.D))
        parts.append((a, b, c, d))
        n += a.shape[0]
    a = sl.block_diag(*[p[0] for p in parts])
    b = np.vstack([p[1] for p in parts])
    c = np.hstack([p[2] for p in parts])
    d = sum(p[3] for p in parts)
    return a, b[:, 0], c[0], float(d[0, 0]), np.array(integrator, dtype=int)


def observer_gain(a, c, radius):
    n = a.shape[0]
    poles = [radius * (0.9 + 0.1 * i / max(n - 1, 1)) for i in range(n)]
    return place_poles(a.T, c[:, None], poles).gain_matrix.T[:, 0]


def simulate(b, amplitude, variant, radius=None):
    with np.errstate(all="ignore"):   # a diverging loop overflows: reported as such below
        return _simulate(b, amplitude, variant, radius)


def _simulate(b, amplitude, variant, radius):
    drive = b.drive
    fs = drive.sample_rate_hz
    ctrl = {a: feedback_ss(b.design.controller.feedback(a)) for a in ("vcm", "pzt")}
    lim = {a: drive.dac[a].full_scale for a in ctrl}
    gain = observer_gain(ctrl["vcm"][0], ctrl["vcm"][2], radius) if variant == "observer" else None
    plants = {a: (b.plants[a].ad, b.plants[a].bd[:, 0], b.plants[a].cd[0], float(np.ravel(b.plants[a].dd)[0]))
              for a in ctrl}
    n, k0 = int(RUN_S * fs), int(np.ceil(START_S * fs))
    k1 = k0 + int(round(WIDTH_S * fs))
    xp = {a: np.zeros(plants[a][0].shape[0]) for a in ctrl}
    xc = {a: np.zeros(ctrl[a][0].shape[0]) for a in ctrl}
    pending = [{a: 0.0 for a in ctrl} for _ in range(drive.computation_delay)]
    deficits = [0.0] * drive.computation_delay   # model: sat(u) - u of the VCM, delayed as the command is
    xm = np.zeros(plants["vcm"][0].shape[0])      # model: the VCM plant driven by that deficit
    held = False
    err = np.zeros(n)
    fsadc = drive.adc.full_scale_m
    for k in range(n):
        applied = pending.pop(0)
        deficit = deficits.pop(0)
        shock = amplitude * np.sin(np.pi * (k - k0) / (k1 - k0)) if k0 <= k < k1 else 0.0
        inputs = {a: applied[a] + (shock if a == "vcm" else 0.0) for a in ctrl}
        y = sum(plants[a][2] @ xp[a] + plants[a][3] * inputs[a] for a in ctrl)
        err[k] = -y
        e = float(np.clip(-y, -fsadc, fsadc))
        if variant == "model":   # the error the unsaturated command would have left
            e += float(plants["vcm"][2] @ xm + plants["vcm"][3] * deficit)
        command = {}
        for a in ctrl:
            A, B, C, D, integ = ctrl[a]
            u = float(C @ xc[a] + D * e)
            us = float(np.clip(u, -lim[a], lim[a]))
            nxt = A @ xc[a] + B * e
            if a == "vcm" and variant == "observer":
                nxt = nxt + gain * (us - u)
            if a == "vcm" and variant == "hold" and held:
                nxt[integ] = xc[a][integ]
            nxt[integ] = np.clip(nxt[integ], -lim[a], lim[a])   # the ISR's anti-windup clamp
            if a == "vcm":
                held = us != u
                deficits.append(us - u)
            xc[a] = nxt
            command[a] = us
        pending.append(command)
        for a in ctrl:
            ad, bd, _, _ = plants[a]
            xp[a] = ad @ xp[a] + bd * inputs[a]
        if variant == "model":
            xm = plants["vcm"][0] @ xm + plants["vcm"][1] * deficit
    rev = int(round(drive.samples_per_revolution))
    if not np.all(np.isfinite(err)):
        return None
    out = np.flatnonzero(np.abs(err) > 0.01 * fsadc)
    third = err[k1 + 2 * rev:k1 + 3 * rev]
    return {"clipped_ms": np.sum(np.abs(err) >= fsadc) / fs * 1e3,
            "recovery_ms": None if out.size and out[-1] >= n - rev else max((out[-1] + 1 - k1) / fs if out.size
                                                                            else 0.0, 0.0) * 1e3,
            "rms3_nm": float(np.sqrt(np.mean(third ** 2))) * 1e9,
            "last_rev_nm": float(np.sqrt(np.mean(err[-rev:] ** 2))) * 1e9}


def cell(m) -> str:
    if m is None:
        return "diverges"
    if m["clipped_ms"] > 10:
        return f"lost ({m['clipped_ms']:.0f} ms clipped)"
    rec = f"{m['recovery_ms']:.1f} ms" if m["recovery_ms"] is not None else f"never ({m['last_rev_nm']:.3g} nm at the end)"
    return f"{m['clipped_ms']:.2f} ms; {rec}; {m['rms3_nm']:.3g} nm"


def main(paths):
    print("Each cell: ADC clipped; recovery (|error| within 1% of the ADC range for good, from the pulse's end);"
          f" RMS error in the third revolution after it.  {RUN_S * 1e3:g} ms runs; 'lost': the ADC clipped"
          " for more than 10 ms (the spot left the sensor's range); 'never': still out of the band in the last"
          " revolution (a sustained oscillation).")
    for path in paths:
        b = build(config.load(str(path)))
        block = b.design.controller.feedback("vcm")
        print(f"\n{path.name} ({block.name}, {len(feedback_ss(block)[4])} integrator states; no supervisor)\n")
        variants = [("plain", None), ("hold", None), ("model", None)] + [("observer", r) for r in RADII]
        names = [{"model": "model (IMC)"}.get(v, v) if r is None else f"observer, r = {r:g}" for v, r in variants]
        print("| VCM-input pulse | " + " | ".join(names) + " |")
        print("|---" * (len(names) + 1) + "|")
        for amp in AMPLITUDES_V:
            print(f"| {amp:g} V | " + " | ".join(cell(simulate(b, amp, v, r)) for v, r in variants) + " |")


if __name__ == "__main__":
    args = [Path(p) for p in sys.argv[1:]] or [HERE / "mini_odd.toml", HERE / "mini_odd_wide.toml"]
    main(args)
