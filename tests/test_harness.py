"""The compiled harness: reference plant, cache, and the loop timing convention."""
from __future__ import annotations

import control as ct
import numpy as np

from codegen.design.loops import paths_ss
from codegen.harness.build import build_harness
from codegen.harness.loop import ScenarioSignals, run_closed_loop, run_plant


def test_c_reference_plant_equals_numpy(built, harness):
    rng = np.random.default_rng(0)
    for plant in (built.plants.vcm, built.plants.pzt):
        u = rng.standard_normal(3000)
        y_c = run_plant(harness, plant, u)
        y_np = ct.forced_response(ct.ss(plant.ad, plant.bd, plant.cd, plant.dd, dt=1 / plant.fs_hz),
                                  U=u).outputs
        assert np.max(np.abs(y_c - y_np)) <= 1e-12 * np.max(np.abs(y_np))


def test_cache_is_keyed_by_content(built, harness, cache_dir):
    again = build_harness(built.files, built.drive.prefix, cache_dir)
    assert again.key == harness.key and again.directory == harness.directory
    changed = dict(built.files)
    changed["servo.c"] = changed["servo.c"].replace("DO NOT EDIT.", "DO NOT EDIT!", 1)
    other = build_harness(changed, built.drive.prefix, cache_dir)
    assert other.key != harness.key


def test_closed_loop_timing_matches_the_analysed_loop(feedback_built, feedback_harness):
    """The C loop (ADC, ISR, delay, DAC, plant) follows S(z) = 1/(1 + C z^-d P) of the
    design to within the converters' quantisation (the feedback alone: the ZPET
    feed-forward's memory changes the loop's response from the second revolution)."""
    built, harness = feedback_built, feedback_harness
    drive = built.drive
    n = 5400
    t = np.arange(n) / drive.sample_rate_hz
    # 0.2 um: small enough that neither DAC saturates (the loop stays linear).
    target = 2e-7 * (t >= 0.005)
    z = np.zeros(n)
    sig = ScenarioSignals(target, z, z, z, z)
    rec = run_closed_loop(harness, drive, built.plants.vcm, built.plants.pzt, sig)
    d = built.design
    # No reference: the 2DOF blocks add nothing and the feedback blocks see the error.
    ol = paths_ss([(d.controller.feedback("vcm"), built.plants.vcm), (d.controller.feedback("pzt"), built.plants.pzt)],
                  drive.computation_delay)
    sens = ct.feedback(ct.ss([], [], [], [[1.0]], dt=ol.dt), ol)
    expect = ct.forced_response(sens, U=target).outputs
    assert np.max(np.abs(rec.isr_out)) < 8191
    # An ADC LSB of error, amplified a little by the loop, is the whole difference.
    assert np.max(np.abs(rec.error_m - expect)) < 20 * drive.adc.lsb_m
    assert np.sqrt(np.mean((rec.error_m - expect) ** 2)) < 3 * drive.adc.lsb_m
