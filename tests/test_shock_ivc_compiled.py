"""examples/shock_ivc_compiled.py (README, "What a supervisor could do about the tail"): in the compiled loop of
the shipped `shock`, a one-off change of the integrators estimated from the errors, the ISR's commands and the
controller's state, each against a revolution before, brings verify's residual_ratio within issue [3/4]'s 2 (at
the stiff end of the spread too, with K keyed on the calls since the ADC clipped); the
linear study's estimate from the controller's state as it is (which carries the learned feed-forward's
periodic content) makes the tail worse, not better."""
from __future__ import annotations

import numpy as np
import pytest

from codegen.spec import ACTUATORS
from conftest import example_script, needs


def test_the_networks_feedback_in_the_isrs_histories_is_the_designed_controller(built):
    """feedback_ss (the coordinates the change is made in) against each block's transfer function, in the
    units of the ISR's values (ADC and DAC full scales)."""
    a, b, outputs, states = example_script("shock_ivc_compiled").feedback_ss(built.network)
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


@pytest.fixture(scope="module")
def rows(built):
    needs("gcc")
    study = example_script("shock_ivc_compiled")
    return {r.label: r for r in study.measure(built, 60, ("state", "plant, a revolution back"), spread=False, bare=False)}


def test_the_change_a_revolution_back_meets_the_shock_residual_target(rows):
    without, changed = rows["without"].shock, rows["plant, a revolution back"].shock
    assert without["residual_ratio"] > 30                  # the feedback alone: 43
    assert changed["residual_ratio"] <= 2.0
    assert changed["residual_before_rms"] == without["residual_before_rms"]      # the same run before the pulse
    assert rows["without"].fire_after_end == rows["plant, a revolution back"].fire_after_end > 60


def test_the_controller_state_as_it_is_carries_the_runout_and_spoils_the_change(rows):
    assert rows["state"].shock["residual_ratio"] > 10 * rows["without"].shock["residual_ratio"]


def test_over_the_spread_the_change_keyed_on_the_calls_since_the_clip_still_meets_it(built):
    """At the stiff end of the robust sweep's range the change comes 150 calls after the pulse's end, not the
    nominal 213: a K designed for the nominal call leaves about 3.8, a K for the call counted from the
    first ADC clip (which the ISR can count) meets the 2."""
    needs("gcc")
    rows = example_script("shock_ivc_compiled").measure(built, 60, ("plant, a revolution back",), bare=False)
    stiff = [r for r in rows if r.ks_scale > 1.1]
    without = next(r for r in stiff if r.label == "without").shock["residual_ratio"]
    nominal_call = next(r.fire_after_end for r in rows if r.ks_scale == 1.0)
    keyed = [r for r in stiff if r.label != "without" and r.fire_after_end != nominal_call]
    fixed = [r for r in stiff if r.label != "without" and r.fire_after_end == nominal_call]
    assert without > 30 and len(keyed) == len(fixed) == 1
    assert keyed[0].shock["residual_ratio"] <= 2.0 < fixed[0].shock["residual_ratio"]
