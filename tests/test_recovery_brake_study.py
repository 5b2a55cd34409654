"""examples/recovery_brake_study.py (README, "The brake"): with the VCM's spring at the soft end of the robust
sweep's range, the shipped `shock` throws the loop into recovery. Without the brake the lens rings at its
spring mode for tens of milliseconds; with the shipped brake it is back within the 30 ms the study counts
as kept. The brake changes nothing outside recovery."""
from __future__ import annotations

import numpy as np
import pytest

from codegen.design.robust import perturbed_family
from codegen.harness.build import build_harness
from codegen.harness.loop import LoopVariant, replay_status, run_closed_loop
from codegen.verify.scenarios import sample
from conftest import example_script, needs


@pytest.fixture(scope="module")
def soft(built, tmp_path_factory):
    """The soft-spring loop's shock metrics with the shipped brake and without it (gain 0), and each
    harness."""
    needs("gcc")
    study = example_script("recovery_brake_study")
    drive = built.drive
    scale, vcm = next(iter(perturbed_family(built.plants.vcm, drive.controller.robust.robustness,
                                            drive.plants.vcm.output_unit_m, 3)))
    assert scale == pytest.approx(0.8)
    loop = [LoopVariant(vcm, built.plants.pzt, 1.0, None)]
    cache = tmp_path_factory.mktemp("brake")
    out = {}
    for label, b in (("shipped", built), ("no brake", study.with_brake(built, 0))):
        harness = build_harness(b.files, drive.prefix, cache)
        out[label] = (study.scenario_metrics(b, harness, loop, "shock")[0], harness)
    return study, out


def test_without_the_brake_the_soft_spring_rings_and_the_brake_ends_it(soft):
    study, out = soft
    plain, braked = out["no brake"][0], out["shipped"][0]
    assert plain["shock_recovery_time_s"] > 2 * study.LONG_S            # 85 ms here
    assert braked["shock_recovery_time_s"] is not None
    assert braked["shock_recovery_time_s"] < study.LONG_S               # 22 ms here
    assert braked["residual_ratio"] < plain["residual_ratio"]


def test_the_brake_changes_nothing_outside_recovery(built, soft):
    """The nominal drive's shock never enters recovery, so its codes are the same with and without it."""
    study, out = soft
    drive = built.drive
    scenario = next(s for s in drive.scenarios if s.name == "shock")
    sig = sample(scenario, drive.sample_rate_hz)
    braked = run_closed_loop(out["shipped"][1], drive, built.plants.vcm, built.plants.pzt, sig)
    plain = run_closed_loop(out["no brake"][1], drive, built.plants.vcm, built.plants.pzt, sig)
    assert not np.any(replay_status(out["shipped"][1], braked.isr_in) & study.RECOVERY_BIT)
    assert np.array_equal(braked.isr_out, plain.isr_out)
