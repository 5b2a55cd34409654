"""Robustness cases (issue [2/4] item 7): named plant cases on which every loop of the designed
feedback must stay stable with its margin floors."""
from __future__ import annotations

import math

import numpy as np
import pytest

from codegen import config
from codegen.design.cases import varied_plant
from codegen.errors import ConfigError, DesignError
from codegen.pipeline import build
from codegen.spec import ModalModel, Mode, PlantSpec, PlantVariation
from conftest import example_text, pid_text


def _with_cases(text: str, cases: str) -> str:
    i = text.index("[fixed_point]")
    return text[:i] + f"[robustness]\ncases = [\n{cases}\n]\n\n" + text[i:]


def test_the_robust_servo_is_checked_on_every_case(built):
    text = _with_cases(example_text(), '  { name = "nominal" },\n  { name = "weak_vcm", vcm = { gain_scale = 0.95 } },\n'
                                       '  { name = "strong_pzt", pzt = { gain_scale = 1.05 } },')
    b = build(config.loads(text))
    assert [c["name"] for c in b.design.cases] == ["nominal", "weak_vcm", "strong_pzt"]
    nominal = b.design.cases[0]["loops"]
    for name in ("vcm", "pzt", "dual"):       # the nominal case is the design's own loops
        assert nominal[name]["crossover_hz"] == pytest.approx(built.design.loops[name].crossover_hz, rel=1e-9)
    weak = b.design.cases[1]["loops"]["vcm"]
    assert weak["crossover_hz"] < nominal["vcm"]["crossover_hz"]         # less gain, lower crossover
    assert b.files == built.files                                          # a check, not a design change


def test_a_case_that_breaks_a_floor_is_refused_naming_it():
    """The PID baseline sits on its 45 deg floor by tuning: 5 % more PZT gain takes the dual loop
    below it."""
    text = _with_cases(pid_text(), '  { name = "nominal" },\n  { name = "strong_pzt", pzt = { gain_scale = 1.05 } },')
    with pytest.raises(DesignError, match=r"^robustness\.cases\[1\]: case 'strong_pzt', the dual loop crosses 0 dB "
                                          r"at 1510\.8 Hz with 44\.4 deg of phase margin, below the floor of 45 deg"):
        build(config.loads(text))


def test_mode_scaling_needs_a_modal_plant_and_a_unique_name():
    with pytest.raises(ConfigError, match=r"^robustness\.cases\[0\]\.vcm\.freq_scale = 1\.04: scales the modes "
                                          r"of a modal plant; plants\.vcm is given as tf"):
        config.loads(_with_cases(pid_text(), '  { name = "lt", vcm = { freq_scale = 1.04 } },'))
    with pytest.raises(ConfigError, match=r"robustness\.cases\[1\]\.name = 'a': names a case already given"):
        config.loads(_with_cases(pid_text(), '  { name = "a" },\n  { name = "a" },'))


def test_a_mode_moved_by_a_case_keeps_its_residue_or_its_dc_gain():
    """Stiffness up 4 %: the mode at 1.04 f, its residue g w^2 kept (DC gain / 1.04^2), or with
    ``keep_dc_gain`` its DC gain kept (the benchmark's normalised PZT); damping scaled; then the gain."""
    fs = 50400.0
    spec = PlantSpec("pzt", ModalModel((Mode(14800.0, 0.025, 1.0),), 1.0, 0.0), 1.0, "V")
    for keep, dc in ((False, 1 / 1.04 ** 2), (True, 1.0)):
        p = varied_plant(spec, PlantVariation(freq_scale=1.04, damping_scale=0.8, gain_scale=1.05, keep_dc_gain=keep), fs)
        top = next(q for q in p.poles if q.imag > 0)
        assert abs(top) / (2 * math.pi) == pytest.approx(14800.0 * 1.04, rel=1e-12)
        assert -top.real / abs(top) == pytest.approx(0.025 * 0.8, rel=1e-12)
        assert p.dc_gain == pytest.approx(1.05 * dc, rel=1e-12)
        w = np.array([2 * math.pi * 20000.0])
        s = 1j * w
        wn, z = 2 * math.pi * 14800.0 * 1.04, 0.025 * 0.8
        want = 1.05 * dc * wn ** 2 / (s ** 2 + 2 * z * wn * s + wn ** 2)
        assert np.allclose(p.response(w), want, rtol=1e-12)
