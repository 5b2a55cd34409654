"""A measurement: the supervisor's recovery with and without its brake, over the production spread (issue [3/4]).

    .venv/bin/python examples/recovery_brake_study.py                    # the README's table (about 32 s here)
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
re-lowers the drive for each gain (``brake_limit_fraction`` as configured) and runs the generated ISR,
bit-exact to both models like every build, over the sweep's drawn variants (``[sweep]``, the same draws
as ``servogen sweep --variants N --seed S``). It prints, for each gain:
- in ``shock``: the fraction whose recovery takes over 30 ms, the median and the largest recovery time,
  the largest ``residual_ratio``;
- in ``saturation``: the median and largest ``recovery_time_s`` (issue target 10 ms);
- the lens's peak in recovery at the spring x 0.8 (ADC full scales);
- without the brake (gain 0 among them): the long recoveries' VCM phase margin against the rest's, the
  drawn factor that correlates most with them, and the soft spring's time in recovery and spring mode.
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
from codegen.pipeline import build, relowered
from codegen.spec import ACTUATORS, PerActuator
from codegen.sweep.evaluate import swept_scenario
from codegen.sweep.linear import linear_figures, loop_grid_for
from codegen.sweep.variants import draw, parameters, sensor_gain, variant_plants
from codegen.verify.metrics import RECOVERY_BIT, MetricInput, compute
from codegen.verify.scenarios import sample

#: A shock recovery longer than this is counted as a lost spot (the nominal drive: 10.1 ms).
LONG_S = 0.030


def with_brake(b, gain: int):
    """The build ``b`` with ``[supervisor] brake_gain = gain`` (0: no brake), re-lowered: the brake is
    the supervisor's, so the design and its Q formats stay and only the C changes."""
    return relowered(b, dataclasses.replace(b.drive.supervisor, brake_gain=gain))


def drawn(b, count: int, seed: int):
    """The sweep's first ``count`` variants of ``[sweep]`` (seed ``seed``): ``(parameters, variants,
    plants)``."""
    drive, nominal = b.drive, b.plants
    params = parameters(drive, nominal)
    variants = draw(drive, params, count, seed)
    return params, variants, [variant_plants(drive, nominal, params, v) for v in variants]


def drawn_loops(b, count: int, seed: int) -> list[LoopVariant]:
    """The sweep's first ``count`` variants of ``[sweep]`` (seed ``seed``), as closed-loop plants."""
    params, variants, plants = drawn(b, count, seed)
    return [LoopVariant(p.vcm, p.pzt, sensor_gain(params, v), v.delay) for v, p in zip(variants, plants)]


def which_drives(b, count: int, seed: int, long: np.ndarray) -> dict:
    """What the drives with a long shock recovery (``long``, bool per drawn variant) have in common: the
    VCM loop's phase margin (the sweep's linear figures, delay included) on average in them and in the
    rest, its correlation with ``long``, and the drawn factor that correlates most."""
    params, variants, plants = drawn(b, count, seed)
    feedback = PerActuator(*(b.design.controller.feedback(a) for a in ACTUATORS))
    grid = loop_grid_for(feedback, b.drive.computation_delay, b.drive.sample_rate_hz)
    pm = np.array([linear_figures(grid, p, v.delay)["vcm_phase_margin_deg"] for v, p in zip(variants, plants)])
    flag = long.astype(float)
    r = {p.name: float(np.corrcoef([v.factors[i] for v in variants], flag)[0, 1])
         for i, p in enumerate(params) if np.ptp([v.factors[i] for v in variants]) > 0}
    strongest = max(r, key=lambda k: abs(r[k]))
    return {"pm_long_deg": float(pm[long].mean()), "pm_rest_deg": float(pm[~long].mean()),
            "r_pm": float(np.corrcoef(pm, flag)[0, 1]), "factor": strongest, "r_factor": r[strongest]}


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


def soft_spring(b, harness) -> dict:
    """``shock`` with the VCM's spring constant at the low end of the robust sweep's range: the lens's
    largest excursion while in recovery (ADC full scales; 0 if it never enters it), the time spent in
    recovery, and the spring mode (the VCM model's lowest pole pair: Hz, damping ratio)."""
    drive = b.drive
    scale, vcm = next(iter(perturbed_family(b.plants.vcm, drive.controller.robust.robustness,
                                            drive.plants.vcm.output_unit_m, 3)))
    scenario = next(s for s in drive.scenarios if s.name == "shock")
    rec = run_closed_loop(harness, drive, vcm, b.plants.pzt, sample(scenario, drive.sample_rate_hz))
    inside = (replay_status(harness, rec.isr_in) & RECOVERY_BIT) != 0
    mode = min((p for p in np.asarray(vcm.poles) if p.imag > 0), key=abs)
    return {"scale": scale, "peak_fs": float(np.max(np.abs(rec.position_m[inside]))) / drive.adc.full_scale_m
            if inside.any() else 0.0, "recovery_s": float(inside.sum()) / drive.sample_rate_hz,
            "mode_hz": float(abs(mode)) / (2 * np.pi), "mode_zeta": float(-mode.real / abs(mode))}


def study(shipped, gains: list[int], count: int = 32, seed: int = 0) -> list[dict]:
    """One row per gain (module doc): the drive re-lowered with each."""
    loops = drawn_loops(shipped, count, seed)
    cache = Path(tempfile.mkdtemp(prefix="servogen-brake-"))
    rows = []
    for gain in gains:
        b = with_brake(shipped, gain)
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
                     "long": t > LONG_S, "soft_spring": soft_spring(b, harness)})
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
    rows = study(b, gains, args.variants, args.seed)
    for r in rows:
        print(f"  {r['gain']:4d}  {r['shock_long_fraction']:11.3f}  {1e3 * r['shock_recovery_median_s']:8.1f} / "
              f"{1e3 * r['shock_recovery_max_s']:6.1f}       {r['shock_residual_ratio_max']:14.0f}  "
              f"{1e3 * r['saturation_recovery_median_s']:13.1f} / {1e3 * r['saturation_recovery_max_s']:5.1f}"
              f"      {r['soft_spring']['peak_fs']:5.2f}")
    unbraked = next((r for r in rows if r["gain"] == 0), None)
    if unbraked is not None and unbraked["long"].any() and not unbraked["long"].all():
        soft, w = unbraked["soft_spring"], which_drives(b, args.variants, args.seed, unbraked["long"])
        print(f"without the brake: the long recoveries' VCM phase margin {w['pm_long_deg']:.1f} deg on average, "
              f"the rest's {w['pm_rest_deg']:.1f} (r = {w['r_pm']:+.2f}); the factor that correlates most: "
              f"{w['factor']} (r = {w['r_factor']:+.2f})")
        print(f"  at the spring x {soft['scale']:g}: {1e3 * soft['recovery_s']:.1f} ms in recovery, the lens at "
              f"{soft['peak_fs']:.2f} FS peak, its spring mode {soft['mode_hz']:.1f} Hz, damping {soft['mode_zeta']:.3f}")


if __name__ == "__main__":
    sys.exit(main())
