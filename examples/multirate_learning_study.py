"""A float study: the ZPET learning run at fs / R instead of fs, for choosing ``controller.zpetc.decimation``.

    .venv/bin/python examples/multirate_learning_study.py            # the table below
    .venv/bin/python examples/multirate_learning_study.py 4 8 6 3000 # one case: R, model orders, Q cutoff

The study that led to the shipped ``decimation = 10`` (README, "The ZPET
feed-forward"): at the full 54 kHz the learning was two thirds of servo_step,
for a disturbance at 180-720 Hz.  It builds the learning at fs / R from the
shipped drive's feedback and simulates it in float64 against the full-rate
loop, quickly, for any R, model orders and Q cutoff (the cutoffs here may
exceed the config's fs / 4R rule; both memories are written at the period's
first call and take that period's inverse output, where the ISR writes the
PZT's at R / 2 and takes the previous period's: the ISR's own figures come
from ``servogen run`` and ``servogen pil``):

* error: the full-rate focus error subsampled every R samples (``--box``:
  averaged over the last R first, an anti-alias boxcar);
* learning: the law of :mod:`codegen.design.learning` at fs / R: Q, Q' and
  the VCM/PZT split F, 1 - F designed at fs / R, a memory of N / R slots;
* read: the memory's output held for R samples, then an R-tap boxcar at the
  full rate: together linear interpolation between low-rate samples (which
  keeps the PZT path's double zero at z = 1 in the lifted loop exactly; a
  plain hold leaves one of the two off z = 1 and the split cannot cancel it);
* inverse: the ZPETC (:func:`codegen.design.zpetc.invert_path`, reduced to
  the given orders) of the *lifted* loop, interpolation -> G_i -> subsampling,
  which is LTI at fs / R and exact (``A^R``, ``sum A^j B``): no
  approximation in the model the inverse and the convergence check use.

It prints the filters' lengths, the inverses' orders and previews, the
convergence factor max |Q (1 - k Q' H)| at fs / R, and, from a 120 ms
closed loop (the synchronous part of the periodic_disturbance scenario,
the float feedback loop's error plus the feed-forward through each path's
full-rate closed loop), the residual over the last 5 revolutions and the
time after which |error| stays within 1% of the disturbance's peak (the
verify metrics' definition).  R = 1 reproduces the shipped design in float
(17.2 ms, as the ISR's).  Quantisation is not modelled.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import tempfile
from pathlib import Path

import numpy as np

from codegen.config import load
from codegen.design.learning import (INCREMENT_FLATNESS, Q_FLATNESS, _response, herrmann_order, herrmann_taps,
                                     split_taps)
from codegen.design.lifting import interpolating_boxcar, lifted
from codegen.design.zpetc import PathLoop, closed_loops, invert_path
from codegen.harness.build import build_harness
from codegen.harness.loop import run_closed_loop_float
from codegen.lti import Ss, zpk_ss
from codegen.pipeline import build
from codegen.verify.run import _synchronous
from codegen.verify.scenarios import sample

CASES = ((1, 12, 8, 5000.0), (4, 12, 8, 5000.0), (4, 12, 8, 3000.0), (4, 8, 6, 3000.0), (6, 8, 6, 2500.0),
         (10, 8, 6, 1500.0), (10, 6, 4, 1500.0))


def _output_boxcar(a, b, c, d, r):
    """``(1/r) sum_{j<r} z^-j G(z)``: the output's last r - 1 values as extra states."""
    n = a.shape[0]
    a2, b2 = np.zeros((n + r - 1, n + r - 1)), np.zeros((n + r - 1, 1))
    a2[:n, :n], b2[:n] = a, b
    a2[n, :n], b2[n, 0] = c[0], d[0, 0]
    for j in range(1, r - 1):
        a2[n + j, n + j - 1] = 1.0
    c2 = np.zeros((1, n + r - 1))
    c2[0, :n], c2[0, n:] = c[0] / r, 1.0 / r
    return a2, b2, c2, d / r


def study(b, harness, r: int, vcm_order: int, pzt_order: int, q_cutoff: float, box: bool) -> None:
    drive = b.drive
    fs = drive.sample_rate_hz
    fs_low = fs / r
    spec = dataclasses.replace(drive.controller.zpetc, vcm_model_order=vcm_order, pzt_model_order=pzt_order,
                               memory_cutoff_hz=q_cutoff)
    c = b.design.controller
    fb = {a: c.feedback(a) for a in ("vcm", "pzt")}
    paths = closed_loops((fb["vcm"], b.plants.vcm), (fb["pzt"], b.plants.pzt), drive.computation_delay)
    full, inv = {}, {}
    for a, allowed in (("vcm", 0), ("pzt", 2)):
        s = paths[a].sys
        full[a] = interpolating_boxcar(s.a, s.b, s.c, s.d, r)
        if box and r > 1:      # the error averaged over R samples before it is taken
            g = lifted(Ss(*_output_boxcar(*full[a], r), 1 / fs), r, hold=True)
        else:
            g = lifted(s, r)
        inv[a] = invert_path(a, PathLoop(a, g, paths[a].dc_zeros), spec, allowed)
    n_low = drive.samples_per_revolution / r
    if abs(n_low - round(n_low)) > 1e-9:
        print(f"R = {r}: a revolution is {n_low:g} low-rate samples, not whole")
        return
    n_low = int(round(n_low))
    f, rr = split_taps(herrmann_order(1, spec.vcm_cutoff_hz, fs_low))
    shares = {"vcm": f, "pzt": rr}
    q = herrmann_taps(Q_FLATNESS, herrmann_order(Q_FLATNESS, q_cutoff, fs_low))
    qi = herrmann_taps(INCREMENT_FLATNESS, herrmann_order(INCREMENT_FLATNESS, q_cutoff, fs_low))
    pre = np.convolve(q, qi)
    k = spec.learning_gain
    w = np.linspace(1e-5, math.pi, 20001)
    z = np.exp(1j * w)
    fz = _response(f, z)
    h = fz * inv["vcm"].tracking(z) + (1 - fz) * inv["pzt"].tracking(z)
    factor = np.abs(_response(q, z) * (1 - k * _response(qi, z) * h))

    # 120 ms of the synchronous disturbance: e = e_feedback - sum_i G_i (interpolated memory read)
    scenario = next(s for s in drive.scenarios if s.name == "periodic_disturbance")
    part = dataclasses.replace(scenario, duration_s=0.12, signals=tuple(
        s for s in scenario.signals if _synchronous(s, drive.spindle_rpm / 60.0)))
    sig = sample(part, fs)
    rec = run_closed_loop_float(harness, drive, b.plants.vcm, b.plants.pzt, sig,
                                b.design.comparisons["feedback"].mimo_ss())
    e_fb = rec.error_m / drive.adc.full_scale_m
    steps = sig.n // r
    e = np.zeros(steps * r)
    memory = {a: np.zeros(steps) for a in inv}
    xg = {a: np.zeros(full[a][0].shape[0]) for a in inv}
    causal = {a: [np.asarray(x, dtype=float) for x in (lambda s: (s.A, s.B, s.C, s.D))(zpk_ss(inv[a].causal))]
              for a in inv}
    xc = {a: np.zeros(causal[a][0].shape[0]) for a in inv}
    err_hist, share_hist = np.zeros(len(pre)), {a: np.zeros(len(shares[a])) for a in inv}
    hq = (len(q) - 1) // 2
    lag = {a: inv[a].preview + (len(pre) - 1) // 2 + (len(shares[a]) - 1) // 2 for a in inv}
    gate = spec.learn_after_revolutions * n_low
    for m in range(steps):
        v = {a: memory[a][m - (n_low - lag[a])] if m - (n_low - lag[a]) >= 0 else 0.0 for a in inv}
        for j in range(r):
            y = 0.0
            for a in inv:
                a_, b_, c_, d_ = full[a]
                y += float(c_[0] @ xg[a] + d_[0, 0] * v[a])
                xg[a] = a_ @ xg[a] + b_[:, 0] * v[a]
            e[m * r + j] = e_fb[m * r + j] - y
        i0 = m * r
        err_hist = np.roll(err_hist, 1)
        err_hist[0] = e[max(0, i0 - r + 1):i0 + 1].sum() / r if box else e[i0]
        filtered = float(pre @ err_hist)
        for a in inv:
            share_hist[a] = np.roll(share_hist[a], 1)
            share_hist[a][0] = filtered
            s_out = float(shares[a] @ share_hist[a])
            a_, b_, c_, d_ = causal[a]
            x = float(c_[0] @ xc[a] + d_[0, 0] * s_out)
            xc[a] = a_ @ xc[a] + b_[:, 0] * s_out
            recursion = sum(q[j] * memory[a][m - (n_low - hq + j)] for j in range(len(q))
                            if m - (n_low - hq + j) >= 0)
            memory[a][m] = (k * x if m >= gate else 0.0) + recursion
    e_m = e * drive.adc.full_scale_m
    per = int(round(drive.samples_per_revolution))
    outside = np.nonzero(np.abs(e_m) > 0.01 * np.max(np.abs(sig.target_m)))[0]
    converged = (outside[-1] + 1) / fs if len(outside) else 0.0
    sections = {a: math.ceil(len(inv[a].causal.poles) / 2) for a in inv}
    print(f"| {r} | {fs_low:g} | {n_low} | {vcm_order}/{pzt_order} | {q_cutoff:g} | {len(pre)}/{len(q)}/"
          f"{len(f)}/{len(rr)} | {inv['vcm'].preview}/{inv['pzt'].preview} | {sections['vcm']}/{sections['pzt']} | "
          f"{factor.max():.3f} | {np.sqrt(np.mean(e_m[-5 * per:] ** 2)):.3g} | {1e3 * converged:.2f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("case", nargs="*", type=float, help="R vcm_order pzt_order q_cutoff_hz (else the table)")
    parser.add_argument("--box", action="store_true", help="average the error over R samples before subsampling")
    args = parser.parse_args()
    b = build(load())
    harness = build_harness(b.files, b.drive.prefix, Path(tempfile.mkdtemp(prefix="servogen-study-")))
    print("| R | fs/R Hz | N/R | model orders VCM/PZT | Q cutoff Hz | taps QQ'/Q/F/R | preview | inverse sections"
          " | max abs Q(1 - kQ'H) | residual m | converged ms |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r, vo, po, qc in ([tuple(args.case)] if args.case else CASES):
        study(b, harness, int(r), int(vo), int(po), qc, args.box)


if __name__ == "__main__":
    main()
