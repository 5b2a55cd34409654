"""A float study: the 2DOF reference path at the full rate and at fs / R (issue [2/4]'s ISR cost).

    .venv/bin/python examples/lowrate_2dof_study.py                 # the README's table (about 20 s here)
    .venv/bin/python examples/lowrate_2dof_study.py CONFIG 2 5 10    # other rates
    .venv/bin/python examples/lowrate_2dof_study.py --latency 1      # a period more of latency

The shipped drive runs the 2DOF of thesis section 2.4 at the learning's rate, fs / 10
(``controller.robust.vcm.reference_model.decimation``; :mod:`codegen.design.lowrate_twodof` designs
it on the lifted VCM and says how the ISR times it).  This prints, for the same drive with its 2DOF
at the full rate (``decimation = 1``: :mod:`codegen.design.twodof`) and at each rate asked, the
reference step's figures in the dual loop the ISR runs (the shipped feedback, delay included, float,
linear, nominal plants; quantisation is not modelled): the 2 % settling (issue [2/5] asks at most
2 ms and less than the feedback's), the overshoot, the largest model-following error
``|model - y|`` (what the feedback sees; 0 for an exact model) and the feed-forward's peak VCM
command per um of step (the DAC's reach).  ``--latency`` adds low-rate delays to ``N_rL``: what a
schedule that had the filters' output a period later would cost.
"""
from __future__ import annotations

import argparse
import dataclasses

import control as ct
import numpy as np

from codegen.config import load
from codegen.design.lowrate_twodof import design_lowrate_2dof, reference_loop, response_figures, step_figures
from codegen.pipeline import build

STEP_M = 1e-6        #: the reference step (the response is linear: only the VCM command scales with it)


def _at_rate(drive, decimation: int):
    """``drive`` with its 2DOF at fs / ``decimation`` (and its learning, which shares the ISR's one rate,
    left as it is when the 2DOF is at the full rate)."""
    robust = drive.controller.robust
    ref = dataclasses.replace(robust.vcm.reference_model, decimation=decimation)
    vcm = dataclasses.replace(robust.vcm, reference_model=ref)
    return dataclasses.replace(drive, controller=dataclasses.replace(
        drive.controller, robust=dataclasses.replace(robust, vcm=vcm)))


def study(full_rate_design, rates: list[int], latency: int = 0) -> list[dict]:
    """One row per 2DOF rate, the full rate first: its step response's figures (module doc).
    ``full_rate_design``: the drive's design with its 2DOF at the full rate."""
    design = full_rate_design
    drive = design.drive
    fs = drive.sample_rate_hz
    spec = drive.controller.robust.vcm.reference_model if drive.controller.robust else None
    if spec is None:
        raise ValueError("no 2DOF reference model (controller.robust.vcm.reference_model)")
    if spec.decimation != 1:
        raise ValueError("the full-rate row needs the design with reference_model.decimation = 1")
    vcm_fb, pzt_fb = design.controller.feedback("vcm"), design.controller.feedback("pzt")
    loop = reference_loop(design.plants, vcm_fb, pzt_fb, drive.computation_delay)
    ff_full = design.controller.block("vcm_2dof_ff").ss()
    model_full = design.controller.block("vcm_2dof_model").ss()
    n = int(0.05 * fs)
    r = np.full(n, STEP_M)
    model = np.ravel(ct.forced_response(model_full, U=r).outputs) + r
    ff = np.ravel(ct.forced_response(ff_full, U=r).outputs)
    y = np.ravel(ct.forced_response(loop, U=np.vstack([model, ff])).outputs)
    rows = [{"rate": 1, "phase": None, **response_figures(model, ff, y, fs, STEP_M),
             "orders": {"feed-forward": len(ff_full.poles()), "model": len(model_full.poles())}}]
    for rate in rates:
        two = design_lowrate_2dof(design.plants.vcm, spec, drive.computation_delay, rate, latency)
        rows.append({"rate": rate, "phase": two.phase_ff, **step_figures(two, loop, fs, STEP_M),
                     "orders": {"feed-forward": len(two.feedforward.poles), "model": len(two.model_ahead.poles)}})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("config", nargs="?", default="examples/mini_odd.toml")
    ap.add_argument("rates", nargs="*", type=int, default=[2, 5, 10])
    ap.add_argument("--latency", type=int, default=0, help="extra low-rate delays in N_rL (default 0: the ISR's)")
    args = ap.parse_args()
    drive = load(args.config)
    if drive.controller.robust is None or drive.controller.robust.vcm.reference_model is None:
        raise SystemExit(f"{args.config}: no 2DOF reference model (controller.robust.vcm.reference_model)")
    full = build(_at_rate(drive, 1)).design
    fs = drive.sample_rate_hz
    try:
        rows = study(full, args.rates, args.latency)
    except (ValueError, ArithmeticError) as exc:
        raise SystemExit(f"{args.config}: {exc}")
    print(f"{drive.name}: the 2DOF's reference step response in the dual loop "
          f"(float, linear, {STEP_M * 1e6:g} um step)")
    print(f"  {'2DOF rate':34s} {'settling':>9s} {'overshoot':>10s} {'max |model - y|':>16s} {'peak VCM ff':>12s}")
    for row in rows:
        rate, t = row["rate"], row["settling_s"]
        label = ("full rate" if rate == 1 else f"fs / {rate} ({fs / rate:.0f} Hz), phase {row['phase']}"
                 + (f", latency {args.latency}" if args.latency else ""))
        print(f"  {label:34s} {('%.2f ms' % (t * 1e3)) if t is not None else 'never':>9s} "
              f"{row['overshoot'] * 100:9.2f}% {row['model_error'] * 100:15.3f}% "
              f"{row['feedforward_peak_per_m'] * 1e-6:8.2f} V/um")
    for row in rows:
        print(f"  {'full rate' if row['rate'] == 1 else 'fs / %d' % row['rate']}: "
              + ", ".join(f"{k} {n} poles" for k, n in row["orders"].items()))


if __name__ == "__main__":
    main()
