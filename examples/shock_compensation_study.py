"""A measurement: the shipped shock compensation against the same ISR without it (issue [3/4]).

    .venv/bin/python examples/shock_compensation_study.py                 # the README's figures (about 25 s here)
    .venv/bin/python examples/shock_compensation_study.py --variants 32

README "The shock compensation" quotes what this prints, each figure for the shipped drive with
``[supervisor] shock_compensation = true`` and re-lowered without it (``pipeline.relowered``: the design
and the Q formats stay, only the supervisor's C changes):
- ``verify``'s ``shock`` on the nominal plants: the error RMS per revolution after the pulse,
  ``residual_ratio``, ``revolutions_to_2x``, ``shock_recovery_time_s``, and the two changes (their calls
  after the pulse starts, each integrator's change in volts, the VCM code around the first);
- the same shock with the VCM's spring constant at the robust sweep's five points (the gains are the
  nominal loop's);
- the sweep's first ``--variants`` drawn drives (seed 0, as ``examples/recovery_brake_study.py`` draws
  them): the median ``residual_ratio``, over all and over those that keep the spot (the ADC clipped under
  1 ms), and the median shock recovery; and, for the arming's sake, the same with the compensation armed
  by a clip alone (its error bound at the rail).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

import numpy as np

from codegen import intmodel
from codegen.config import load
from codegen.design.robust import perturbed_family
from codegen.harness.build import build_harness
from codegen.harness.loop import replay_status, run_closed_loop
from codegen.lower import lower
from codegen.pipeline import build, relowered
from codegen.render import render
from codegen.spec import Shape
from codegen.verify import metrics
from codegen.verify.scenarios import sample

sys.path.insert(0, str(Path(__file__).parent))
import recovery_brake_study as brake  # noqa: E402  (the drawn drives and the batched shock, shared)

KEPT_CLIP_MS = 1.0


def variants(b):
    """``{label: build}``: the shipped drive, the same without the compensation, and armed by a clip alone."""
    off = relowered(b, dataclasses.replace(b.drive.supervisor, shock_compensation=False))
    comp = b.program.shock
    network = dataclasses.replace(b.network, shock=dataclasses.replace(comp, arm_code=comp.rail_size - 1))
    fixed = dataclasses.replace(b.fixed, network=network)
    program = lower(fixed, b.drive)
    clip = dataclasses.replace(b, network=network, fixed=fixed, program=program, files=render(program))
    return {"with": b, "without": off, "armed by a clip alone": clip}


def nominal(b, harness, vcm=None) -> dict:
    drive = b.drive
    scenario = next(s for s in drive.scenarios if s.name == "shock")
    sig = sample(scenario, drive.sample_rate_hz)
    rec = run_closed_loop(harness, drive, vcm or b.plants.vcm, b.plants.pzt, sig)
    out = metrics.shock(metrics.MetricInput(drive, scenario, sig, rec, np.zeros((sig.n, 2))))
    if b.program.shock is not None and vcm is None:
        model = intmodel.run(b.program, rec.isr_in, rec.isr_out, status=replay_status(harness, rec.isr_in))
        fired = np.flatnonzero(model.shock.fired)
        start = int(np.ceil(next(g.at_s for g in scenario.signals if g.shape is Shape.HALF_SINE) * drive.sample_rate_hz))
        volts = {name: [float(v) / 2.0 ** 61 * drive.dac["vcm"].full_scale for v in d[fired]]
                 for name, d in model.shock.deltas.items()}
        out["changes"] = {"calls_after_pulse": (fired - start).tolist(), "volts": volts,
                          "vcm_codes_around_first": rec.isr_out[fired[0] - 1:fired[0] + 3, 0].tolist() if len(fired) else []}
    return out


def spread(b, harness, count: int) -> dict:
    found = brake.scenario_metrics(b, harness, brake.drawn_loops(b, count, 0), "shock")
    ratio = np.array([m["residual_ratio"] for m in found])
    kept = np.array([m["adc_clipped_ms"] for m in found]) < KEPT_CLIP_MS
    recovery = np.array([np.inf if m.get("shock_recovery_time_s") is None else m["shock_recovery_time_s"] for m in found])
    return {"within_2": int(np.sum(ratio <= 2.0)), "median": float(np.median(ratio)), "kept": int(kept.sum()),
            "kept_median": float(np.median(ratio[kept])), "recovery_median_s": float(np.median(recovery))}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("config", nargs="?", default="examples/mini_odd.toml")
    parser.add_argument("--variants", type=int, default=128)
    args = parser.parse_args(argv)
    b = build(load(args.config))
    if b.program.shock is None:
        raise SystemExit("shock_compensation_study: the config has no [supervisor] shock_compensation")
    cache = Path(tempfile.mkdtemp(prefix="servogen-shock-"))
    builds = variants(b)
    harness = {label: build_harness(v.files, v.drive.prefix, cache) for label, v in builds.items()}
    drive = b.drive
    print(f"the shock compensation: drive {drive.name!r}, verify's shock, with it and without it")
    for label in ("with", "without"):
        m = nominal(builds[label], harness[label])
        revs = ", ".join(f"{v * 1e9:.3g}" for v in m["first_revolutions_after_pulse_rms"][:6])
        print(f"  {label:8s} residual per revolution after the pulse (nm) {revs}; residual_ratio "
              f"{m['residual_ratio']:.3g}, revolutions_to_2x {m['revolutions_to_2x']}, shock_recovery_time_s "
              f"{m['shock_recovery_time_s'] * 1e3:.1f} ms")
        if "changes" in m:
            c = m["changes"]
            volts = "; ".join(f"{name} " + ", ".join(f"{v * 1e3:.4g} mV" for v in vs) for name, vs in c["volts"].items())
            print(f"           the changes at calls {c['calls_after_pulse']} after the pulse starts: {volts}; "
                  f"the VCM codes around the first {c['vcm_codes_around_first']}")
    print("  the VCM's spring constant scaled (the gains are the nominal loop's): residual_ratio with / without")
    for scale, vcm in perturbed_family(b.plants.vcm, drive.controller.robust.robustness, drive.plants.vcm.output_unit_m, 5):
        ratios = [nominal(builds[label], harness[label], vcm)["residual_ratio"] for label in ("with", "without")]
        print(f"    Ks x {scale:.1f}: {ratios[0]:.3g} / {ratios[1]:.3g}")
    print(f"  the sweep's first {args.variants} drawn drives (seed 0), the shipped 7 V shock:")
    for label in builds:
        s = spread(builds[label], harness[label], args.variants)
        print(f"    {label:22s} within 2x: {s['within_2']}; median residual_ratio {s['median']:.3g}, of the "
              f"{s['kept']} that keep the spot {s['kept_median']:.3g}; median recovery "
              f"{s['recovery_median_s'] * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
