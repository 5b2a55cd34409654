"""A measurement: the supervisor's recovery with and without its brake, over the production spread (issue [3/4]).

    .venv/bin/python examples/recovery_brake_study.py                    # the README's table (about 2 min here)
    .venv/bin/python examples/recovery_brake_study.py --variants 32 --gains 0,10

In recovery the ISR puts the PZT code at 0 and zeroes the feedback state (README "The supervisor").
Without the brake (``[supervisor] brake_gain = 0``) the VCM code is 0 too. On the shipped drive the 7 V
shock never enters recovery: the ADC clips for 24 calls. Over the production spread (``servogen sweep
--scenarios shock``) many drives do:
- the saturated loop swings, the ADC clips for 54 calls in a row, and recovery drops the VCM from its
  rail to 0;
- the lens then rings at its spring mode (100 to 122 Hz over the spring's +-20 %, damping ratio about
  0.04), some 7 ADC full scales peak, and the ADC is blind but for the crossings;
- it stays in recovery until the ringing has decayed (70 ms at the spring x 0.8).

The brake (``brake_gain`` > 0, shipped 10) makes the recovery's VCM code ``clamp(brake_gain * (e[n] -
e[n-1]))`` instead, 0 when either error is at an ADC rail (``codegen.supervisor``): it acts in the
crossings, where the error is in range, against the lens's motion (``e`` = target - position). This
rebuilds the drive for each gain (``brake_limit_fraction`` as configured) and runs the generated ISR,
bit-exact to both models like every build, over the sweep's drawn variants (``[sweep]``, the same draws
as ``servogen sweep --variants N --seed S``). It prints, for each gain:
- in ``shock``: the fraction whose recovery takes over 30 ms, the median and the largest recovery time,
  the largest ``residual_ratio``;
- in ``saturation``: the median and largest ``recovery_time_s`` (issue target 10 ms);
- the lens's peak in recovery at the spring x 0.8 (ADC full scales).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

import numpy as np

from codegen.config import load
from codegen.design.robust import perturbed_family
from codegen.harness.build import build_harness
from codegen.harness.loop import LoopVariant, replay_status, run_closed_loop, run_closed_loop_batch
from codegen.pipeline import build
from codegen.sweep.evaluate import swept_scenario
from codegen.sweep.variants import draw, parameters, sensor_gain, variant_plants
from codegen.verify.metrics import MetricInput, compute
from codegen.verify.scenarios import sample

#: ``servo.h``'s status bit of recovery.
RECOVERY_BIT = 0x10
#: A shock recovery longer than this is counted as a lost spot (the nominal drive: 10.1 ms).
LONG_S = 0.030


def with_brake(drive, gain: int):
    """``drive`` with ``[supervisor] brake_gain = gain`` (0: no brake)."""
    return dataclasses.replace(drive, supervisor=dataclasses.replace(drive.supervisor, brake_gain=gain))


def drawn_loops(b, count: int, seed: int) -> list[LoopVariant]:
    """The sweep's first ``count`` variants of ``[sweep]`` (seed ``seed``), as closed-loop plants."""
    drive, nominal = b.drive, b.plants
    params = parameters(drive, nominal)
    variants = draw(drive, params, count, seed)
    plants = [variant_plants(drive, nominal, params, v) for v in variants]
    return [LoopVariant(p.vcm, p.pzt, sensor_gain(params, v), v.delay) for v, p in zip(variants, plants)]


def scenario_metrics(b, harness, loops: list[LoopVariant], name: str) -> list[dict]:
    """``verify``'s metrics of scenario ``name`` (as the sweep runs it) for each loop."""
    drive = b.drive
    scenario = swept_scenario(drive, name)
    sig = sample(scenario, drive.sample_rate_hz)
    plain = dataclasses.replace(scenario, compare=())
    return [compute(MetricInput(drive, plain, sig, rec, np.zeros((sig.n, 2))))
            for rec in run_closed_loop_batch(harness, drive, loops, sig)]


def _seconds(metrics: list[dict], key: str) -> np.ndarray:
    """``key`` of each row, a recovery that never comes as infinity."""
    return np.array([np.inf if m.get(key) is None else m[key] for m in metrics])


def soft_spring_peak(b, harness) -> float:
    """The lens's largest excursion while in recovery, in ADC full scales, in ``shock`` with the VCM's
    spring constant at the low end of the robust sweep's range (0: it never enters recovery)."""
    drive = b.drive
    scale, vcm = next(iter(perturbed_family(b.plants.vcm, drive.controller.robust.robustness,
                                            drive.plants.vcm.output_unit_m, 3)))
    scenario = next(s for s in drive.scenarios if s.name == "shock")
    rec = run_closed_loop(harness, drive, vcm, b.plants.pzt, sample(scenario, drive.sample_rate_hz))
    inside = (replay_status(harness, rec.isr_in) & RECOVERY_BIT) != 0
    if not inside.any():
        return 0.0
    return float(np.max(np.abs(rec.position_m[inside]))) / drive.adc.full_scale_m


def study(shipped, gains: list[int], count: int = 32, seed: int = 0) -> list[dict]:
    """One row per gain (module doc): the drive rebuilt with each."""
    loops = drawn_loops(shipped, count, seed)
    cache = Path(tempfile.mkdtemp(prefix="servogen-brake-"))
    rows = []
    for gain in gains:
        b = build(with_brake(shipped.drive, gain))
        harness = build_harness(b.files, b.drive.prefix, cache)
        shock = scenario_metrics(b, harness, loops, "shock")
        saturation = _seconds(scenario_metrics(b, harness, loops, "saturation"), "recovery_time_s")
        t = _seconds(shock, "shock_recovery_time_s")
        rows.append({"gain": gain, "variants": count,
                     "shock_long_fraction": float(np.mean(t > LONG_S)),
                     "shock_recovery_median_s": float(np.median(t)), "shock_recovery_max_s": float(t.max()),
                     "shock_residual_ratio_max": float(max(m["residual_ratio"] for m in shock)),
                     "saturation_recovery_median_s": float(np.median(saturation)),
                     "saturation_recovery_max_s": float(saturation.max()),
                     "soft_spring_peak_fs": soft_spring_peak(b, harness)})
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("config", nargs="?", default="examples/mini_odd.toml")
    parser.add_argument("--variants", type=int, default=128, help="drawn variants of [sweep] (default 128)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--gains", default="0,4,8,10,16,32", help="brake gains, codes per code (0: no brake)")
    args = parser.parse_args(argv)
    b = build(load(args.config))
    gains = [int(g) for g in args.gains.split(",")]
    print(f"{args.variants} variants of [sweep] (seed {args.seed}); shock: recovery over {LONG_S * 1e3:g} ms, "
          "median / max; saturation: recovery median / max; the lens's peak in recovery at the spring x 0.8")
    print("  gain  shock >30ms  shock median / max ms  residual_ratio max  saturation median / max ms  peak FS")
    for r in study(b, gains, args.variants, args.seed):
        print(f"  {r['gain']:4d}  {r['shock_long_fraction']:11.3f}  {1e3 * r['shock_recovery_median_s']:8.1f} / "
              f"{1e3 * r['shock_recovery_max_s']:6.1f}       {r['shock_residual_ratio_max']:14.0f}  "
              f"{1e3 * r['saturation_recovery_median_s']:13.1f} / {1e3 * r['saturation_recovery_max_s']:5.1f}"
              f"      {r['soft_spring_peak_fs']:5.2f}")


if __name__ == "__main__":
    sys.exit(main())
