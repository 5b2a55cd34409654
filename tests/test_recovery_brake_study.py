"""examples/recovery_brake_study.py (README, "Recovery over the production spread"): with the VCM's spring at
the soft end of the robust sweep's range, the shipped `shock` throws the loop into recovery, where the lens
rings at its spring mode for tens of milliseconds; the prototype brake (the recovery's VCM code from the
error's step) brings it back within the 30 ms the study counts as kept, and changes nothing outside
recovery."""
from __future__ import annotations

import numpy as np
import pytest

from codegen.harness.build import build_harness
from codegen.harness.loop import LoopVariant, replay_status, run_closed_loop
from codegen.design.robust import perturbed_family
from codegen.verify.scenarios import sample
from conftest import example_script, needs


@pytest.fixture(scope="module")
def soft(built, tmp_path_factory):
    """The soft-spring loop's shock metrics without and with the brake (gain 16), and each harness."""
    needs("gcc")
    study = example_script("recovery_brake_study")
    drive = built.drive
    scale, vcm = next(iter(perturbed_family(built.plants.vcm, drive.controller.robust.robustness,
                                            drive.plants.vcm.output_unit_m, 3)))
    assert scale == pytest.approx(0.8)
    loop = [LoopVariant(vcm, built.plants.pzt, 1.0, None)]
    cache = tmp_path_factory.mktemp("brake")
    out = {}
    for gain in (0, 16):
        harness = build_harness(study.braked_files(built.files, gain), drive.prefix, cache)
        out[gain] = (study.scenario_metrics(built, harness, loop, "shock")[0], harness)
    return study, vcm, out


def test_the_shipped_recovery_lets_the_soft_spring_ring_and_the_brake_ends_it(soft):
    study, _, out = soft
    shipped, braked = out[0][0], out[16][0]
    assert shipped["shock_recovery_time_s"] > 2 * study.LONG_S          # 85 ms here
    assert braked["shock_recovery_time_s"] is not None
    assert braked["shock_recovery_time_s"] < study.LONG_S               # 20 ms here
    assert braked["residual_ratio"] < shipped["residual_ratio"] / 5


def test_the_brake_changes_nothing_outside_recovery(built, soft):
    """The nominal drive's shock never enters recovery, so the braked ISR's codes are the shipped ones."""
    _, _, out = soft
    drive = built.drive
    scenario = next(s for s in drive.scenarios if s.name == "shock")
    sig = sample(scenario, drive.sample_rate_hz)
    shipped = run_closed_loop(out[0][1], drive, built.plants.vcm, built.plants.pzt, sig)
    braked = run_closed_loop(out[16][1], drive, built.plants.vcm, built.plants.pzt, sig)
    assert not np.any(replay_status(out[0][1], shipped.isr_in) & example_script("recovery_brake_study").RECOVERY_BIT)
    assert np.array_equal(shipped.isr_out, braked.isr_out)


def test_a_generated_file_without_the_recovery_statement_is_refused(built):
    study = example_script("recovery_brake_study")
    files = dict(built.files)
    files["servo.c"] = files["servo.c"].replace(study.SHIPPED_OUTPUT, "/* gone */")
    with pytest.raises(ValueError, match="recovery output"):
        study.braked_files(files, 8)
    assert study.braked_files(built.files, 0) == dict(built.files)
