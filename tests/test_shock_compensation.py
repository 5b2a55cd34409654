"""The shock compensation (codegen/shock.py, README "The shock compensation"): once a fault that clipped
the ADC is over, the supervisor changes the VCM DOB's integrators twice, by gains on a window of the
error's free response, so that the loop's slow modes do not ring out.  In the shipped `shock` it brings
the residual two revolutions after the pulse within 2x of before (issue [3/4]); the C and both models
agree on it; it arms on a clip only; its extremes are defined behaviour; a drive it cannot serve is
refused at its config field."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from codegen import config, intmodel
from codegen.errors import ConfigError
from codegen.harness.build import build_harness
from codegen.harness.loop import replay_status, run_closed_loop
from codegen.pipeline import relowered
from codegen.shock import ShockCompensation, events
from codegen.shock_design import feedback_ss
from codegen.spec import ACTUATORS
from codegen.verify import metrics
from codegen.verify.scenarios import sample
from conftest import ROOT, example_text, needs
from helpers import bit_exact, build_replay, error_inputs, run_replay


def _shock(built, harness, vcm=None):
    drive = built.drive
    scenario = next(s for s in drive.scenarios if s.name == "shock")
    sig = sample(scenario, drive.sample_rate_hz)
    rec = run_closed_loop(harness, drive, vcm or built.plants.vcm, built.plants.pzt, sig)
    found = metrics.shock(metrics.MetricInput(drive, scenario, sig, rec, np.zeros((sig.n, 2))))
    return rec, found


@pytest.fixture(scope="module")
def uncompensated(built, cache_dir):
    b = relowered(built, dataclasses.replace(built.drive.supervisor, shock_compensation=False))
    assert b.program.shock is None and "_shock(" not in b.files["servo.c"]
    return b, build_harness(b.files, b.drive.prefix, cache_dir)


def test_it_brings_the_shock_residual_within_2x_where_the_feedback_alone_leaves_43x(built, harness, uncompensated):
    needs("gcc")
    assert built.program.shock is not None                         # the shipped [supervisor]
    rec, on = _shock(built, harness)
    _, off = _shock(*uncompensated)
    assert off["residual_ratio"] > 30                               # the feedback's own tail: 43
    assert on["residual_ratio"] <= 2.0                              # issue [3/4]: 1.56
    assert on["residual_before_rms"] == off["residual_before_rms"]  # the same run until the pulse
    assert on["shock_recovery_time_s"] <= off["shock_recovery_time_s"]
    model = intmodel.run(built.program, rec.isr_in, rec.isr_out, status=replay_status(harness, rec.isr_in))
    assert np.array_equal(model.outputs, rec.isr_out)
    assert np.count_nonzero(model.shock.fired) == len(built.program.shock.fires)   # both changes, once


def test_the_c_and_the_integer_model_agree_from_their_own_status(built, harness):
    """Without the C's status the model finds it as the fixed point of its own (module doc of
    codegen.intmodel): outputs, status and every state member (iv_n, iv_z, the changed integrators)."""
    needs("gcc")
    rec, _ = _shock(built, harness)
    model = bit_exact(built, harness, rec.isr_in)
    assert model.shock.fired.any() and model.after


def test_the_rule_arms_on_a_clip_restarts_on_a_loud_call_and_idles_in_recovery():
    """codegen.shock.events on a made-up status: the README's rule, call by call."""
    comp = ShockCompensation(taps=3, tick=10, fires=(0, 2), tap_signal="fb_error", integrators=("i",), clamps=(61,),
                             gains=((1, 1, 1), (1, 1, 1)), shifts=(0, 0), tap_bound=1, loud_bits=0x17, clip_bit=0x04,
                             recovery_bit=0x10, arm_code=4000)
    n = 400
    rev = (np.arange(n) // 10) % 30                   # sv_rev_n before each call, from reset
    status = np.zeros(n, dtype=np.int64)
    status[59] = 0x01                                 # a rail, unarmed: nothing
    status[99] = 0x04                                 # the ADC clipped at a period's end: armed
    status[119] = 0x01                                # a rail at the next slot: the window starts again
    size = np.zeros(n, dtype=np.int64)
    size[79] = 4000                                   # at the bound, not beyond it: nothing
    iv, taps, fires = events(comp, status, rev, size)
    assert not iv[:99].any() and iv[99] == 1 and iv[119] == 1
    slots = [k for k in range(120, n) if k % 10 == 9 and rev[k] % 2 == 0]
    assert [int(taps[k]) for k in slots[:3]] == [0, 1, 2]          # three taps, one a slot
    assert fires[slots[3]] == 0 and fires[slots[5]] == 1          # the changes at window + 1 + fires
    assert iv[slots[5]] == 0 and not (taps[slots[5]:] >= 0).any()  # idle after the last
    assert (taps[np.arange(n) % 10 != 9] < 0).all()               # only at a period's last call ...
    assert all(rev[k] % 2 == 0 for k in np.flatnonzero(taps >= 0))   # ... every second one
    recovering = status.copy()
    recovering[139] = 0x14                            # recovery (clipped) in the window: idle
    iv, taps, _ = events(comp, recovering, rev, size)
    assert iv[139] == 0 and not (taps[140:] >= 0).any()
    quiet = np.zeros(n, dtype=np.int64)
    size[98] = 4001                                   # an error beyond the arming bound, not at a period's end
    size[99] = 4001                                   # and at one: armed, no clip needed
    iv, taps, _ = events(comp, quiet, rev, size)
    assert not iv[:99].any() and iv[99] == 1 and (taps[100:] >= 0).sum() == 3


def test_it_arms_only_on_a_clip_or_a_large_error(built, report):
    """The other scenarios saturate a DAC (noise, slow_bias, saturation's own recovery), but only the shock
    clips the ADC in servo, and only it and slow_bias (13.8 um, its VCM at a rail under a slow force) take
    the error beyond half the ADC range: the counter stays 0 in step, sudden_disturbance,
    periodic_disturbance and noise."""
    needs("gcc")
    for r in report.scenarios:
        model = intmodel.run(built.program, r.record.isr_in, r.record.isr_out)
        assert r.mismatches == 0
        if r.name in ("shock", "saturation", "slow_bias"):
            continue
        assert not model.shock.iv_n.any(), r.name


def test_its_extremes_are_defined_behaviour(built, tmp_path):
    """The ADC clipped at a period's end (armed), then at every slot of the window the largest error
    that keeps both DACs off their rails in an open-loop replay (800 codes, 2 um; 1600 saturates),
    its sign that of the first row's gain, so that the accumulators grow: both changes made, under
    UBSan, equal to the integer model."""
    needs("gcc")
    comp = built.program.shock
    sup = built.program.supervision
    n = 1200
    e = np.zeros(n, dtype=np.int64)
    e[9] = sup.hi                                      # clipped at the first period's end: armed
    rev = (np.arange(n) // 10) % 30
    slots = [k for k in range(10, n) if k % 10 == 9 and rev[k] % 2 == 0]
    e[slots[:comp.taps]] = np.sign(np.array(comp.gains[0])) * 800
    inputs = error_inputs(e)
    out = run_replay(build_replay(built.files, built.drive.prefix, tmp_path), inputs, tmp_path)
    model = intmodel.run(built.program, inputs)
    assert np.array_equal(out, model.outputs)
    assert np.count_nonzero(model.shock.fired) == 2 and np.abs(model.shock.z).max() > 1e12
    assert np.abs(model.shock.z).max() <= comp.z_bound


def test_the_networks_feedback_in_the_isrs_histories_is_the_designed_controller(built):
    """feedback_ss (the coordinates the gains are designed in) against each block's transfer function,
    in the units of the ISR's values (ADC and DAC full scales)."""
    a, b, outputs, states, _ = feedback_ss(built.network)
    assert ("vcm_dob_i1", 1) in states and ("vcm_dob_i2", 1) in states and len(states) == a.shape[0]
    fs = built.drive.sample_rate_hz
    for actuator in ACTUATORS:
        c, d = outputs[actuator]
        block = built.design.controller.feedback(actuator)
        for hz in (3.0, 120.0, 900.0, 5000.0):
            z = np.exp(2j * np.pi * hz / fs)
            h = c @ np.linalg.solve(z * np.eye(len(states)) - a, b) + d
            scale = built.drive.adc.full_scale_m / built.drive.dac[actuator].full_scale
            assert h == pytest.approx(complex(block.at(np.array([z]))[0]) * scale, rel=1e-9)


def test_a_drive_it_cannot_serve_is_refused_naming_the_field():
    """The HDD example has no one-revolution memory (no slots to run at): refused, one line."""
    text = (ROOT / "examples" / "hdd_dual.toml").read_text(encoding="utf-8") + "\n[supervisor]\nshock_compensation = true\n"
    from codegen.pipeline import build
    with pytest.raises(ConfigError, match="supervisor.shock_compensation"):
        build(config.loads(text))


def test_the_shipped_config_turns_it_on():
    assert "shock_compensation = true" in example_text()
    assert config.loads(example_text()).supervisor.shock_compensation
