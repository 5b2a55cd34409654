"""Notch filters (issue [2/4] item 3): placed from the config or from the plant's modes, multiplied
exactly into the feedback blocks, part of every margin check, and bit-exact in the ISR."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from codegen import config
from codegen.design.blocks import IntegratorChain
from codegen.design.notch import apply_notches, auto_notches, notch_zpk, notches_response_exact
from codegen.errors import ConfigError
from codegen.pipeline import build
from codegen.plant import condition
from codegen.spec import ModalModel, Mode, NotchSpec, PlantSpec
from conftest import example_text, needs, pid_text

FS = 54000.0
Z = np.exp(1j * np.linspace(1e-3, math.pi * 0.999, 3000))
NOTCHES = ('[controller.notches]\n'
           'pzt = [{ freq_hz = 8450.0, depth_db = -20.0, width_hz = 2000.0 }]\n'
           'vcm = [{ freq_hz = 12000.0, depth_db = -12.0, width_hz = 1500.0 }]\n\n')


def _with(text: str, table: str) -> str:
    i = text.index("[controller.pid.vcm]")
    return text[:i] + table + text[i:]


@pytest.fixture(scope="module")
def notched_pid():
    return build(config.loads(_with(pid_text(), NOTCHES)))


@pytest.fixture(scope="module")
def notched_robust():
    return build(config.loads(_with(example_text(), NOTCHES)))


def test_a_notch_has_its_depth_at_its_frequency_and_unit_gain_at_dc():
    n = notch_zpk(NotchSpec(8450.0, -20.0, 2000.0), FS)
    w = 2 * math.pi * 8450.0
    assert abs(n.at_exact(1.0) - 1.0) < 1e-15
    assert abs(20 * math.log10(abs(notches_response_exact((n,), w))) + 20.0) < 0.05
    # the zeros sit at the notch frequency exactly (matched mapping, no prewarping needed)
    assert abs(np.angle(n.zeros[0]) * FS / (2 * math.pi) - 8450.0) < 8450.0 * 1e-3
    # away from it the notch passes: within 0.5 dB a decade below, and at 3x its width above
    assert abs(20 * math.log10(abs(notches_response_exact((n,), w / 10)))) < 0.5
    assert abs(20 * math.log10(abs(notches_response_exact((n,), 2 * math.pi * (8450.0 + 3 * 2000.0))))) < 1.5


@pytest.mark.parametrize("text", [pid_text, example_text], ids=["pid", "robust"])
def test_a_notched_block_is_the_product_exactly(text):
    """Each feedback block (the PID's integrator and lead, the DOB's parallel sections and
    integrators, the PZT lead) times a notch, re-expanded, is the product to rounding, in the
    structure the fixed-point stage needs (the integrators kept, the notch's poles one new branch)."""
    plain = build(config.loads(text()))
    for actuator, spec in (("vcm", NotchSpec(12000.0, -12.0, 1500.0)), ("pzt", NotchSpec(8450.0, -20.0, 2000.0))):
        n = notch_zpk(spec, FS)
        before = plain.design.controller.feedback(actuator)
        got = apply_notches(before, (n,), "x")
        ref = before.at(Z) * n.at(Z)
        # to rounding of the sum: relative to the size of the terms (the DOB's parallel branches
        # cancel by 1e4 between its sections; the product is exact, its float evaluation is not)
        terms = sum(np.abs(b.at(Z)) for b in got.branches) + sum(np.abs(b.at(Z)) for b in before.branches) * np.abs(n.at(Z))
        assert np.max(np.abs(got.at(Z) - ref) / terms) <= 1e-13
        assert len(got.branches) == len(before.branches) + 1
        for x, y in zip(before.branches, got.branches):
            if isinstance(x, IntegratorChain):    # N(1) = 1: the highest integrator residue is the design's
                assert y.residues[-1] == pytest.approx(x.residues[-1], rel=1e-14)


@pytest.mark.parametrize("which", ["notched_pid", "notched_robust"])
def test_the_designs_carry_their_notches_and_the_pid_tuning_sees_them(which, request):
    """The notch's zeros are zeros of the feedback block the margins are computed on; the PID
    tuning, told the notch's response at its crossover, still meets its crossover and phase margin."""
    b = request.getfixturevalue(which)
    for actuator, spec in (("vcm", NotchSpec(12000.0, -12.0, 1500.0)), ("pzt", NotchSpec(8450.0, -20.0, 2000.0))):
        block = b.design.controller.feedback(actuator)
        z0 = notch_zpk(spec, FS).zeros[0]
        assert abs(block.at(np.array([z0]))[0]) <= 1e-9 * np.max(np.abs(block.at(Z)))
    assert [len(b.design.notches[a]) for a in ("vcm", "pzt")] == [1, 1]
    assert b.design.notches["pzt"][0]["measured_depth_db"] == pytest.approx(-20.0, abs=0.05)
    if which == "notched_pid":
        vcm = b.design.loops["vcm"]
        assert vcm.crossover_hz == pytest.approx(150.0, rel=1e-6)
        assert vcm.phase_margin_deg == pytest.approx(40.0, abs=1e-3)


def test_a_product_with_a_double_integrator_keeps_the_laurent_coefficients():
    """``N(z) (r1 / (z - 1) + r2 / (z - 1)^2)``: the new residues are ``r1 + r2 N'(1)`` and ``r2``."""
    from codegen.design.blocks import DiscreteBlock
    n = notch_zpk(NotchSpec(3000.0, -15.0, 400.0), FS)
    block = DiscreteBlock("b", "test", "error", "vcm", FS, (IntegratorChain((0.3, 0.02)),), 1.0, None)
    got = apply_notches(block, (n,), "x")
    h = 1e-6
    slope = (n.at_exact(1.0 + h) - n.at_exact(1.0 - h)).real / (2 * h)
    assert got.branches[0].residues == pytest.approx((0.3 + 0.02 * slope, 0.02), rel=1e-8)
    ref = block.at(Z) * n.at(Z)
    assert np.max(np.abs(got.at(Z) - ref) / np.abs(ref)) < 1e-12


def test_a_block_with_a_repeated_pole_takes_the_notch_into_its_cascade():
    """Two identical lead/lag sections (``lead_sections = 2``) share a double pole: no partial
    fractions, so the notch's sections join the cascade, and the product is exact."""
    from codegen.design.blocks import Branch, DiscreteBlock
    from codegen.lti import Zpk
    n = notch_zpk(NotchSpec(3000.0, -15.0, 400.0), FS)
    lag = Zpk.of([0.97, 0.97], [0.8, 0.8], 2.5, 1.0 / FS)
    block = DiscreteBlock("b", "test", "error", "pzt", FS, (Branch(lag),), 1.0, None)
    got = apply_notches(block, (n,), "x")
    assert len(got.branches) == 1 and len(got.branches[0].part.poles) == 4
    ref = block.at(Z) * n.at(Z)
    assert np.max(np.abs(got.at(Z) - ref) / np.abs(ref)) < 1e-12


def test_auto_places_a_notch_on_each_lightly_damped_mode_above_the_crossover_and_at_aliases():
    modes = (Mode(300.0, 0.5, 1.0), Mode(1000.0, 0.02, 0.1), Mode(9000.0, 0.01, 0.01), Mode(40000.0, 0.02, 0.01),
             Mode(15000.0, 0.3, 0.01))
    plant = condition(PlantSpec("pzt", ModalModel(modes, 1e-6, 0.0), 1.0, "V"), FS)
    chosen = auto_notches(plant, crossover_hz=1500.0)
    freqs = sorted(round(n.freq_hz) for n, _ in chosen)
    # 1 kHz is below 1.5 x the crossover, 15 kHz damped; 40 kHz folds to 14 kHz
    assert freqs == [9000, 14000]
    by_f = {round(n.freq_hz): (n, why) for n, why in chosen}
    assert "aliased to 1.4e+04 Hz" in by_f[14000][1]
    # deep enough to cancel the resonant peak 1 / (2 zeta) (34 dB at zeta 0.01, capped at 40 dB)
    assert by_f[9000][0].depth_db == pytest.approx(-20 * math.log10(1 / 0.02), rel=1e-3)


def test_the_shipped_pzt_under_auto_gets_its_8_45_khz_mode_notched_only():
    text = _with(example_text(), '[controller.notches]\npzt = "auto"\n\n')
    drive = config.loads(text)
    plant = condition(drive.plants.pzt, drive.sample_rate_hz)
    chosen = auto_notches(plant, drive.controller.robust.pzt.crossover_hz)
    assert [round(n.freq_hz) for n, _ in chosen] == [8454]      # not the 1.29 kHz mode below crossover


@pytest.mark.parametrize("entry, message", [
    ('pzt = [{ freq_hz = 30000.0, depth_db = -20.0, width_hz = 100.0 }]',
     r"controller\.notches\.pzt\[0\]\.freq_hz = 30000\.0: must lie below Nyquist"),
    ('pzt = [{ freq_hz = 3000.0, depth_db = -20.0, width_hz = 3000.0 }]',
     r"controller\.notches\.pzt\[0\]\.width_hz = 3000\.0: must be less than freq_hz"),
    ('vcm = [{ freq_hz = 3000.0, depth_db = 3.0, width_hz = 300.0 }]', r"controller\.notches\.vcm\[0\]\.depth_db = 3\.0"),
    ('vcm = "automatic"', r'controller\.notches\.vcm = .automatic.: expected "auto"'),
    ('pzt = [{ freq_hz = 3000.0, depth_db = -20.0, width_hz = 300.0, q = 3 }]', r"controller\.notches\.pzt\[0\]\.q"),
])
def test_a_bad_notch_is_refused_naming_its_field(entry, message):
    with pytest.raises(ConfigError, match=message):
        config.loads(_with(example_text(), f"[controller.notches]\n{entry}\n\n"))


@pytest.mark.parametrize("which", ["notched_pid", "notched_robust"])
def test_the_notched_isr_is_bit_exact(which, request, cache_dir):
    """The notch sections in the C against the integer model, and the fixed point against the float
    controller, on the step scenario."""
    needs("gcc")
    from codegen.harness.build import build_harness
    from codegen.verify.run import verify
    b = request.getfixturevalue(which)
    short = dataclasses.replace(b, drive=dataclasses.replace(
        b.drive, scenarios=tuple(s for s in b.drive.scenarios if s.name == "step")))
    report = verify(short, build_harness(b.files, b.drive.prefix, cache_dir))
    assert report.total_mismatches == 0 and report.max_lsb <= 1 and report.total_samples > 0


def test_auto_notches_only_the_modes_the_loop_reaches():
    """A lightly damped mode is a candidate; it gets a notch only where the loop designed without
    automatic notches reaches -12 dB (or, on the PID's VCM path, rises over the PZT path): the
    shipped PZT's 8.45 kHz mode (the loop reaches +1.5 dB there) is notched, the same mode made
    1000 times weaker is not."""
    from codegen.plant import condition
    text = _with(example_text(), '[controller.notches]\npzt = "auto"\n\n')
    b = build(config.loads(text))
    [notch] = b.design.notches["pzt"]
    assert round(notch["freq_hz"]) == 8454 and "without it the path's loop gain is 1.5 dB" in notch["why"]
    weak = ('[plants.pzt]\nform = "modal"\nmodes = [{ freq_hz = 1294.0, damping = 0.03, gain = 0.9 }, '
            '{ freq_hz = 8450.0, damping = 0.03, gain = 1e-4 }]\ngain = 6.376e-5\noutput_unit_m = 1e-3\n'
            'input_unit = "V"\n\n')
    text = text[:text.index("[plants.pzt]")] + weak + text[text.index("[controller]"):]
    drive = config.loads(text)
    from codegen.design.notch import auto_notches
    assert [round(n.freq_hz) for n, _ in auto_notches(condition(drive.plants.pzt, FS), 1500.0)] == [8450]
    assert build(drive).design.notches["pzt"] == []
