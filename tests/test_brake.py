"""The recovery's brake (codegen/supervisor.py, README "The brake"): in recovery the VCM code is the error's
step times ``[supervisor] brake_gain``, limited, and 0 when either error is at an ADC rail; the C and the
integer model agree on it bit for bit (outputs, status, state), UBSan finds nothing at its extremes, and
bad settings are refused at the config's edge."""
from __future__ import annotations

import numpy as np
import pytest

from codegen import config
from codegen.errors import ConfigError
from codegen.harness.build import build_harness
from codegen.supervisor import supervision
from conftest import ROOT, example_text
from helpers import bit_exact, build_replay, error_inputs, run_replay, without_brake


def _crossings(sup) -> np.ndarray:
    """Servo, then the error at the upper rail long enough to enter recovery, then swept through the range
    to the lower rail and back (a lens ringing through it), then still within the exit window: out of
    recovery."""
    fast = np.linspace(sup.hi, sup.lo, 30).round().astype(np.int64)      # steps beyond the brake's limit
    slow = np.linspace(sup.hi, sup.lo, 120).round().astype(np.int64)     # steps within it
    return np.concatenate([np.full(300, 100), np.full(sup.enter + 50, sup.hi), fast, np.full(80, sup.lo),
                           fast[::-1], np.full(40, sup.hi), slow, np.full(40, sup.lo),
                           np.full(sup.leave + 200, -300)])


def _rule(sup, e: np.ndarray, rec: np.ndarray) -> np.ndarray:
    """The brake's codes by the rule as the README states it, independently of codegen.supervisor."""
    rails = (e == sup.lo) | (e == sup.hi)
    step = np.diff(e, prepend=0)
    blind = rails | np.concatenate(([True], rails[:-1]))
    brake = np.clip(sup.brake_gain * step, -sup.brake_limit, sup.brake_limit)
    return np.where(rec & ~blind, brake, 0)


def test_the_brake_is_the_rule_in_the_c_and_the_model(built, harness):
    sup = built.program.supervision
    assert sup.brake_gain == 10 and sup.brake_limit == 4095          # the shipped [supervisor]
    e = _crossings(sup)
    model = bit_exact(built, harness, error_inputs(e))
    rec = model.supervisor.recovering
    assert rec.any() and not rec[-50:].any()                          # it entered recovery, and left it
    assert not model.outputs[rec, 1].any()                            # the PZT's code stays 0
    expected = _rule(sup, e, rec)
    assert np.array_equal(model.outputs[rec, 0], expected[rec])
    braked = model.outputs[rec, 0]
    # it pushes against the sweeps both ways, up to its limit and below it, and is 0 at the rails' calls
    assert braked.min() == -sup.brake_limit and braked.max() == sup.brake_limit
    assert np.count_nonzero((braked > -sup.brake_limit) & (braked < 0)) >= 100      # the slow sweep's
    assert np.count_nonzero(braked) >= 150


def test_without_the_brake_recovery_puts_out_zero(built, cache_dir):
    plain = without_brake(built)
    assert " sv_e;" not in plain.files["servo.h"] and " sv_b;" not in plain.files["servo.h"]
    assert "sv_mode != 0 ? INT32_C(0) : vcm_out_code" in plain.files["servo.c"]
    harness = build_harness(plain.files, plain.drive.prefix, cache_dir)
    model = bit_exact(plain, harness, error_inputs(_crossings(built.program.supervision)))
    assert model.supervisor.brake is None and model.supervisor.recovering.any()
    assert not model.outputs[model.supervisor.recovering].any()


def test_the_brakes_extremes_are_defined_behaviour(built, tmp_path):
    """The largest steps the clamped error can make in range, every call, in recovery: under UBSan
    (signed overflow would be a runtime error) and equal to the integer model."""
    from codegen import intmodel
    sup = built.program.supervision
    swing = np.tile([sup.lo + 1, sup.hi - 1], 200)
    e = np.concatenate([np.full(sup.enter + 5, sup.lo), swing, np.full(sup.leave + 20, 0)])
    inputs = error_inputs(e)
    out = run_replay(build_replay(built.files, built.drive.prefix, tmp_path), inputs, tmp_path)
    model = intmodel.run(built.program, inputs)
    assert np.array_equal(out, model.outputs)
    assert set(np.unique(out[model.supervisor.recovering, 0])) >= {-sup.brake_limit, sup.brake_limit}


@pytest.mark.parametrize("setting, field", [
    ("brake_limit_fraction = 1.0", "supervisor.brake_limit_fraction"),
    ("brake_limit_fraction = 0.0", "supervisor.brake_limit_fraction"),
    ("brake_gain = 1025", "supervisor.brake_gain"),
    ("brake_gain = -1", "supervisor.brake_gain"),
    ('brake_gain = 8\nrecovery = "none"', "supervisor.brake_gain"),
])
def test_bad_brake_settings_are_refused(setting, field):
    text = example_text().replace("brake_gain = 10\nbrake_limit_fraction = 0.5\n", setting + "\n")
    assert text != example_text()
    with pytest.raises(ConfigError, match=field):
        config.loads(text)


def test_a_rigid_body_vcm_never_recovers_so_it_has_no_brake():
    """The HDD example's VCM is a rigid body: recovery (and so the brake) is off unless asked for, and a
    brake there is refused when the config is read."""
    text = (ROOT / "examples" / "hdd_dual.toml").read_text(encoding="utf-8")
    assert supervision(config.loads(text)).brake_gain == 0
    assert "[supervisor]" not in text
    with pytest.raises(ConfigError, match="supervisor.brake_gain"):
        config.loads(text + "\n[supervisor]\nbrake_gain = 8\n")
    released = config.loads(text + '\n[supervisor]\nbrake_gain = 8\nrecovery = "release"\n')
    assert supervision(released).brake_gain == 8
