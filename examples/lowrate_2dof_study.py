"""A float study: the 2DOF reference path run at fs / R, for the ISR's 12.5 % target (issue [2/4]).

    .venv/bin/python examples/lowrate_2dof_study.py              # the README's table (8 s here)
    .venv/bin/python examples/lowrate_2dof_study.py CONFIG 5 10  # other rates

The shipped ISR runs the 2DOF (thesis section 2.4, ``codegen/design/twodof.py``) at the full
54 kHz: the model-error block ``N_r R_m - 1`` and the feed-forward ``D R = R_m N_r / P``, 109
instructions of a 494-instruction call (README, "The ISR's cost against the 12.5 % target").  Their
input, the focus reference, is an exogenous signal, so they could run at the learning's rate with
their outputs interpolated, as the memories' are.  What would that do to the reference response?

At fs / R the design is the thesis' on the plant as the low-rate 2DOF sees it:

* the feed-forward's value ``f[m]``, interpolated to the full rate as the memories' reads are
  (``u[mR + q] = ((q + 1) f[m] + (R - 1 - q) f[m - 1]) / R``), drives the delayed ZOH VCM, whose
  output sampled at ``n = mR`` is exactly an LTI system at fs / R, ``P_L``
  (:func:`codegen.design.lifting.lifted`, the same lifting the learning is designed on);
* ``N_rL``: ``P_L``'s delay and its zeros outside the unit circle (unit DC gain), and one more
  low-rate delay per ``latency`` (the ISR samples the reference at a period's first call and spreads
  the filters over the period's calls, so their output is ready a period later);
* ``R_mL``: the config's reference model at fs / R, ``D R_L = R_mL N_rL / P_L`` (its poles ``P_L``'s
  zeros inside the unit circle and ``R_mL``'s, its DC gain ``1 / P_L(1)``), and the model output
  ``Y[m] = N_rL R_mL r[mR]``, the VCM's sampled response to the feed-forward.  Between two samples
  the model is interpolated linearly, from ``Y[m]`` to ``Y[m + 1]`` (which ``N_rL``'s delay makes
  causal), and the feedback acts on ``model - y`` as in the ISR.

It prints, for the full-rate design (which it reproduces: ``y`` equals ``N_r R_m r``) and each rate,
the linear 2% settling of the focus position after a reference step (the design's figure, 1.46 ms;
issue [2/5] asks at most 2 ms and less than the feedback's), the overshoot, the largest
model-following error ``|model - y|`` (what the feedback sees; 0 for an exact model), and the
feed-forward's peak VCM command per um of step (the DAC's reach).  The dual loop is the shipped
feedback (VCM and PZT, delay included), float64, nominal plants; quantisation is not modelled.
"""
from __future__ import annotations

import argparse

import control as ct
import numpy as np

from codegen.config import load
from codegen.design.lifting import lifted
from codegen.design.loops import delayed_plant_ss
from codegen.design.twodof import reference_model
from codegen.design.robustdual import settling_time
from codegen.lti import Ss, Zpk, cancel_at_zero, zpk_ss
from codegen.pipeline import build

STEP_M = 1e-6        #: the reference step (the response is linear: only the VCM command scales with it)
LENGTH_S = 0.03      #: the simulated record after the step


def _closed_loop(design) -> ct.StateSpace:
    """The dual loop with inputs (model reference r_m, VCM feed-forward) and output the focus position y
    (metres, as the design's blocks and conditioned plants take it): fb_error = r_m - y into both
    feedbacks, the feed-forward added to the VCM's command."""
    drive = design.drive
    delay = drive.computation_delay
    pv = delayed_plant_ss(design.plants.vcm, delay)
    pm = delayed_plant_ss(design.plants.pzt, delay)
    cv = design.controller.feedback("vcm").ss()
    cm = design.controller.feedback("pzt").ss()
    dt = pv.dt
    systems = [
        ct.ss(pv.A, pv.B, pv.C, pv.D, dt=dt, inputs=["uv"], outputs=["yv"], name="pv"),
        ct.ss(pm.A, pm.B, pm.C, pm.D, dt=dt, inputs=["um"], outputs=["ym"], name="pm"),
        ct.ss(cv.A, cv.B, cv.C, cv.D, dt=dt, inputs=["e"], outputs=["cv"], name="cv"),
        ct.ss(cm.A, cm.B, cm.C, cm.D, dt=dt, inputs=["e"], outputs=["um"], name="cm"),
        ct.summing_junction(inputs=["cv", "ff"], output="uv", dt=dt, name="sum_v"),
        ct.summing_junction(inputs=["yv", "ym"], output="y", dt=dt, name="sum_y"),
        ct.summing_junction(inputs=["rm", "-y"], output="e", dt=dt, name="sum_e"),
    ]
    return ct.interconnect(systems, inplist=["rm", "ff"], outlist=["y"], dt=dt)


def _filter(zpk: Zpk, u: np.ndarray) -> np.ndarray:
    """``u`` through ``zpk``, realised as sections (:func:`codegen.lti.zpk_ss`: no polynomial formed)."""
    return np.ravel(ct.forced_response(zpk_ss(zpk), U=u).outputs)


def low_rate_paths(design, r: np.ndarray, rate: int, latency: int) -> tuple[np.ndarray, np.ndarray, dict]:
    """The model output and the VCM feed-forward (the VCM's input unit) at the full rate, for the 2DOF
    designed and run at fs / ``rate`` (module doc), for the reference ``r`` (metres, full rate)."""
    drive = design.drive
    vcm = design.plants.vcm
    pv = delayed_plant_ss(vcm, drive.computation_delay)
    pl = lifted(Ss(np.asarray(pv.A), np.asarray(pv.B), np.asarray(pv.C), np.asarray(pv.D), pv.dt), rate)
    dtl = pl.dt
    pl_ct = ct.ss(pl.a, pl.b, pl.c, pl.d, dt=dtl)
    poles = np.linalg.eigvals(pl.a)
    # a zero at the origin comes out of the lifted realisation as ~1e-17 (the delay state: A^R has an
    # exact zero column there); taken as the z = 0 it is, so that it cancels against R_m's and the delays'
    zeros = [0j if abs(z) < 1e-12 else z for z in ct.zeros(pl_ct)]
    # P_L = k prod(z - zeros) / prod(z - poles): its excess of poles is its delay in low-rate steps
    excess = len(poles) - len(zeros)
    outside = [z for z in zeros if abs(z) >= 1.0]
    inside = [z for z in zeros if abs(z) < 1.0]
    dc = float((pl.c @ np.linalg.solve(np.eye(pl.a.shape[0]) - pl.a, pl.b) + pl.d)[0, 0])
    delay_l = excess + len(outside) + latency        # N_rL's delay: z^-delay_l prod(z - outside) / prod(1 - outside)
    rm = reference_model(drive.controller.robust.vcm.reference_model, dtl)
    # N_rL R_mL in z: zeros outside + R_m's (at 0), poles R_m's + delay_l at 0; unit DC gain
    nr_gain = 1.0 / np.prod([1.0 - z for z in outside]).real if outside else 1.0
    y_zeros = list(outside) + list(rm.z)
    y_poles = list(rm.p) + [0.0] * delay_l
    y_zeros, y_poles = cancel_at_zero([complex(z) for z in y_zeros], [complex(p) for p in y_poles])
    model_l = Zpk.of(y_zeros, y_poles, nr_gain * rm.gain, dtl)
    # D R_L = N_rL R_mL / P_L: zeros at P_L's poles, poles at its inside zeros, R_m's, and z = 0
    f_zeros = list(poles) + list(rm.z)
    f_poles = list(inside) + list(rm.p) + [0.0] * delay_l
    f_zeros, f_poles = cancel_at_zero([complex(z) for z in f_zeros], [complex(p) for p in f_poles])
    shape = Zpk.of(f_zeros, f_poles, 1.0, dtl).at(1.0).real
    r_l = r[::rate]
    f_l = _filter(Zpk.of(f_zeros, f_poles, 1.0 / (dc * shape), dtl), r_l)
    y_l = _filter(model_l, r_l)
    # the model a step ahead, Y[m + 1] = z Y[m] (proper, as N_rL has at least one delay)
    next_zeros, next_poles = cancel_at_zero(y_zeros + [0j], y_poles)
    if len(next_zeros) > len(next_poles):
        raise ValueError("the model a step ahead is improper: N_rL has no delay")
    y_next = _filter(Zpk.of(next_zeros, next_poles, model_l.gain, dtl), r_l)
    orders = {name: (len(p), sum(1 for v in p if v == 0)) for name, p in
              (("feed-forward", f_poles), ("model", y_poles))}
    n = len(r)
    q = np.arange(n) % rate
    m = np.arange(n) // rate
    f_prev = np.concatenate([[0.0], f_l[:-1]])
    ff = ((q + 1) * f_l[m] + (rate - 1 - q) * f_prev[m]) / rate
    model = ((rate - q) * y_l[m] + q * y_next[m]) / rate
    return model, ff, orders


def study(design, rates: list[int], latency: int = 1) -> list[dict]:
    """One row per 2DOF rate (the full rate first): its step response's figures (module doc)."""
    drive = design.drive
    fs = drive.sample_rate_hz
    if design.plants.vcm.rigid_body:
        raise ValueError("a rigid-body VCM (its D R's gain is not a DC condition): not studied here")
    if drive.controller.robust is None or drive.controller.robust.vcm.reference_model is None:
        raise ValueError("no 2DOF reference model (controller.robust.vcm.reference_model)")
    loop = _closed_loop(design)
    k0 = 10 * max(rates, default=1)
    n = k0 + int(LENGTH_S * fs)
    r = np.where(np.arange(n) >= k0, STEP_M, 0.0)
    model_full = np.ravel(ct.forced_response(design.controller.block("vcm_2dof_model").ss(), U=r).outputs) + r
    ff_full = np.ravel(ct.forced_response(design.controller.block("vcm_2dof_ff").ss(), U=r).outputs)
    paths = [(1, model_full, ff_full, None)]
    for rate in rates:
        paths.append((rate, *low_rate_paths(design, r, rate, latency)))
    rows = []
    for rate, model, ff, orders in paths:
        y = np.ravel(ct.forced_response(loop, U=np.vstack([model, ff])).outputs)
        rows.append({"rate": rate, "latency": latency if rate > 1 else 0, "settling_s": settling_time(y[k0:], fs),
                     "overshoot": max(0.0, (float(np.max(y[k0:])) - STEP_M) / STEP_M),
                     "model_error": float(np.max(np.abs(model - y))) / STEP_M,
                     "feedforward_peak_v_per_um": float(np.max(np.abs(ff))) / (STEP_M * 1e6), "orders": orders})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("config", nargs="?", default="examples/mini_odd.toml")
    ap.add_argument("rates", nargs="*", type=int, default=[2, 5, 10])
    ap.add_argument("--latency", type=int, default=1, help="low-rate periods between the reference's sample and "
                    "the filters' output (default 1: the ISR spreads them over a period)")
    args = ap.parse_args()
    design = build(load(args.config)).design
    fs = design.drive.sample_rate_hz
    try:
        rows = study(design, args.rates, args.latency)
    except ValueError as exc:
        raise SystemExit(f"{args.config}: {exc}")
    print(f"{design.drive.name}: the 2DOF's reference step response in the dual loop "
          f"(float, linear, {STEP_M * 1e6:g} um step)")
    print(f"  {'2DOF rate':34s} {'settling':>9s} {'overshoot':>10s} {'max |model - y|':>16s} {'peak VCM ff':>12s}")
    for row in rows:
        rate, t = row["rate"], row["settling_s"]
        label = "full rate (shipped)" if rate == 1 else f"fs / {rate} ({fs / rate:.0f} Hz), latency {row['latency']}"
        print(f"  {label:34s} {('%.2f ms' % (t * 1e3)) if t is not None else 'never':>9s} "
              f"{row['overshoot'] * 100:9.2f}% {row['model_error'] * 100:15.3f}% "
              f"{row['feedforward_peak_v_per_um']:8.2f} V/um")
    for row in rows[1:]:
        print(f"  fs / {row['rate']}: " + ", ".join(f"{k} {n} poles"
                                                for k, (n, _) in row["orders"].items()))


if __name__ == "__main__":
    main()
