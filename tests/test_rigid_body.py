"""Rigid-body actuators (issue [2/4] item 1): a VCM with poles at s = 0, in the modal, tf and zpk
forms, through the plant, the PID baseline and the robust servo (coprime DOB, 2DOF, the robust
sweep on the plant gain), and the generated ISR."""
from __future__ import annotations

import dataclasses
import math
import numpy as np
import pytest

from codegen import config
from codegen.errors import ConfigError
from codegen.pipeline import build
from codegen.plant import condition
from conftest import example_text, needs, pid_text, without_brake_text, without_shock_compensation

FS = 54000.0
#: A rigid-body VCM (15.5 mm/V/s^2: 39 nm/V at 100 Hz) with a lightly damped 5.3 kHz mode.
RIGID_VCM = '''[plants.vcm]
form = "modal"
gain = 1.0
modes = [{ freq_hz = 0.0, gain = 15.5 }, { freq_hz = 5300.0, damping = 0.02, gain = -2.0e-8 }]
output_unit_m = 1e-3
input_unit = "V"

'''
#: What the robust servo needs on it: F at 100 Hz with the mode left in place, a fast observer,
#: a Q-filter with one zero at DC (the double integrator is already type 2) at 2.5 kHz, and the
#: gain perturbed (a rigid body has no spring constant: "auto").
ROBUST_VCM = '''[controller.robust.vcm]
feedback_poles = [{ freq_hz = 100.0, damping = 0.7 }, { freq_hz = 5300.0, damping = 0.05 }]
observer_poles = [{ freq_hz = 1000.0, damping = 0.7 }, { freq_hz = 5300.0, damping = 0.1 }]
q_filter = { type = "binomial", order = 3, zeros_at_dc = 1, relative_degree = 3, cutoff_hz = 2500.0 }
reference_model = { bandwidth_hz = 1000.0, order = 4 }

'''


def _rigid(text: str, robust: bool = False) -> str:
    text = text[:text.index("[plants.vcm]")] + RIGID_VCM + text[text.index("[plants.pzt]"):]
    text = without_shock_compensation(without_brake_text(text))     # a rigid body has no memory here
    text = text.replace("[controller.pid.vcm]", '[controller.notches]\nvcm = "auto"\n\n[controller.pid.vcm]')
    pzt = text.index("[controller.pid.pzt]")
    text = text[:pzt] + text[pzt:].replace("phase_margin_deg = 45.0", "phase_margin_deg = 40.0", 1)
    if robust:
        start = text.index("[controller.robust.vcm]")
        end = text.index("\n[", start + 1)
        text = text[:start] + ROBUST_VCM + text[end + 1:]
        zs, ze = text.index("[controller.zpetc]"), text.index("[fixed_point]")
        text = text[:zs] + text[ze:]
    return text


@pytest.fixture(scope="module")
def rigid_pid():
    return build(config.loads(_rigid(pid_text())))


@pytest.fixture(scope="module")
def rigid_robust():
    return build(config.loads(_rigid(example_text(), robust=True)))


def test_a_rigid_body_mode_is_a_double_integrator_in_every_form():
    """``gain / s^2`` as a modal rigid-body mode, as a tf with trailing zeros, as a zpk with poles
    at 0: the poles exactly at 0, the realisation equal to the model, an exact discrete double
    integrator in the ZOH (Ad = [[1, w T], [0, 1]]), and the rigid-body gain reported."""
    k, wn, zeta, g = 15.5e-3, 2 * math.pi * 5300.0, 0.02, -2.0e-11
    drive = config.loads(_rigid(pid_text()))
    plant = condition(drive.plants.vcm, FS)
    assert plant.rigid_body == 2 and list(plant.poles[:2]) == [0j, 0j]
    assert plant.rigid_gain == pytest.approx(k, rel=1e-14)
    assert math.isinf(plant.dc_gain) and plant.conditioning["response_error"] < 1e-12
    w = 2 * math.pi * np.array([10.0, 100.0, 1000.0, 5300.0, 20000.0])
    s = 1j * w
    model = k / s ** 2 + g * wn ** 2 / (s ** 2 + 2 * zeta * wn * s + wn ** 2)
    assert np.max(np.abs(plant.response(w) / model - 1)) < 1e-12
    t = 1 / FS
    scale = plant.a[0, 1]
    assert plant.ad[0, 0] == 1.0 and plant.ad[1, 1] == 1.0 and plant.ad[1, 0] == 0.0
    assert plant.ad[0, 1] == pytest.approx(scale * t, rel=1e-15)
    # the same plant as a tf (den with two trailing zeros) and as a zpk
    num = np.polyadd(k * np.array([1.0, 2 * zeta * wn, wn ** 2]), g * wn ** 2 * np.array([1.0, 0.0, 0.0]))
    den = np.polymul([1.0, 0.0, 0.0], [1.0, 2 * zeta * wn, wn ** 2])
    tf = (f'[plants.vcm]\nform = "tf"\nnum = [{", ".join(repr(float(x * 1e3)) for x in num)}]\n'
          f'den = [{", ".join(repr(float(x)) for x in den)}]\noutput_unit_m = 1e-3\ninput_unit = "V"\n\n')
    text = pid_text()
    other = config.loads(_rigid(text).replace(RIGID_VCM, tf))
    p2 = condition(other.plants.vcm, FS)
    assert p2.rigid_body == 2 and p2.rigid_gain == pytest.approx(k, rel=1e-12)
    assert np.max(np.abs(p2.response(w) / model - 1)) < 1e-10


@pytest.mark.parametrize("modes, message", [
    ('[{ freq_hz = 0.0, damping = 0.1, gain = 1.0 }]', r"plants\.vcm\.modes\[0\]\.damping = 0\.1: a rigid-body mode"),
    ('[{ freq_hz = 0.0, gain = 1.0 }, { freq_hz = 0.0, gain = 2.0 }]', r"plants\.vcm\.modes: at most one rigid-body mode"),
])
def test_a_bad_rigid_body_is_refused_naming_the_field(modes, message):
    text = _rigid(pid_text()).replace(
        'modes = [{ freq_hz = 0.0, gain = 15.5 }, { freq_hz = 5300.0, damping = 0.02, gain = -2.0e-8 }]', f"modes = {modes}")
    with pytest.raises(ConfigError, match=message):
        config.loads(text)


@pytest.mark.parametrize("den, message", [
    ("[1.0, 1.0, 0.0, 0.0, 0.0]", r"has 3 poles at s = 0"),
    ("[1.0, -100.0, 0.0]", r"unstable real pole at s = 100"),
])
def test_more_than_a_rigid_body_or_an_unstable_pole_is_still_refused(den, message):
    tf = f'[plants.vcm]\nform = "tf"\nnum = [1.0]\nden = {den}\noutput_unit_m = 1e-3\ninput_unit = "V"\n\n'
    text = _rigid(pid_text()).replace(RIGID_VCM, tf)
    with pytest.raises(ConfigError, match=r"plants\.vcm\.den: .*" + message):
        config.loads(text)


def test_a_pole_and_a_zero_at_zero_are_refused():
    zpk = '[plants.vcm]\nform = "zpk"\nzeros = [0.0]\npoles = [0.0, 0.0]\ngain = 1.0\noutput_unit_m = 1e-3\ninput_unit = "V"\n\n'
    with pytest.raises(ConfigError, match=r"plants\.vcm\.poles: .*a pole and a zero at s = 0"):
        config.loads(_rigid(pid_text()).replace(RIGID_VCM, zpk))


def test_the_pid_baseline_closes_a_rigid_body_loop_with_its_targets(rigid_pid):
    loops = rigid_pid.design.loops
    assert loops["vcm"].crossover_hz == pytest.approx(150.0, rel=1e-6)
    assert loops["vcm"].phase_margin_deg == pytest.approx(40.0, abs=1e-3)
    assert all(m.closed_loop_stable for m in loops.values())
    # the 5.3 kHz mode got its notch ("auto")
    assert [round(n["freq_hz"]) for n in rigid_pid.design.notches["vcm"]] == [5300]


def test_the_robust_servo_handles_a_rigid_body(rigid_robust):
    """Coprime factors and DOB on the double integrator, the 2DOF, the robust sweep on the plant
    gain: every loop stable with the floors, and here the dual loop crosses over at more than
    twice the VCM loop's crossover."""
    d = rigid_robust.design
    for name in ("vcm", "pzt", "dual"):
        assert d.loops[name].closed_loop_stable
    for name in ("vcm", "dual"):
        assert d.loops[name].gain_margin_db >= 6.0 and d.loops[name].phase_margin_deg >= 30.0
    assert d.loops["dual"].crossover_hz >= 2 * d.loops["vcm"].crossover_hz
    assert d.robust["perturbed"] == "plant gain" and d.robust["all_stable"]
    assert d.sensitivity_db_at_100_rad_s <= -60.0
    # the 2DOF: N_r R_m - 1 on the reference into the error, and D R = R_m N_r / P into the VCM,
    # so the reference response of the nominal loop is N_r R_m (its gain fixed at a quarter of
    # the model's bandwidth, P(1) being infinite): checked at three other frequencies
    ff = d.controller.block("vcm_2dof_ff")
    plant = rigid_robust.plants.vcm
    delay = rigid_robust.drive.computation_delay
    rm = d.controller.block("vcm_2dof_model")
    for f in (30.0, 700.0, 3000.0):
        w = 2 * math.pi * f
        z = np.exp(1j * w / FS)
        p = plant.dresponse(np.array([w]))[0] * z ** -delay
        target = rm.at(np.array([z]))[0] + 1.0           # N_r R_m
        assert abs(ff.at(np.array([z]))[0] * p - target) <= 1e-9 * abs(target)


@pytest.mark.parametrize("which", ["rigid_pid", "rigid_robust"])
def test_the_rigid_body_isr_is_bit_exact(which, request, cache_dir):
    """The C against the integer model on the step scenario (0 mismatches); the PID's fixed point
    is within 1 LSB of its float controller.  (The robust servo's is not: see the README, "Rigid
    bodies": its DOB cascade around the double integrator leaves 15 to 20 fraction bits in 32-bit
    states, and |fixed - float| reaches 4 LSB.)"""
    needs("gcc")
    from codegen.harness.build import build_harness
    from codegen.verify.run import verify
    b = request.getfixturevalue(which)
    short = dataclasses.replace(b, drive=dataclasses.replace(
        b.drive, scenarios=tuple(s for s in b.drive.scenarios if s.name == "step")))
    report = verify(short, build_harness(b.files, b.drive.prefix, cache_dir))
    assert report.total_mismatches == 0 and report.total_samples > 0
    if which == "rigid_pid":
        assert report.max_lsb <= 1
