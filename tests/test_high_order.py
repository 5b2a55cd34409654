"""High-order plants (issue [2/4] item 2): the IEEJ benchmark's HDD VCM, a rigid body with 15
resonances (32 states, modes up to 44.8 kHz, above the 25.2 kHz Nyquist of its 50.4 kHz loop),
accepted as given in the modal form and as a block-diagonal ``ss``."""
from __future__ import annotations

import math

import numpy as np
import pytest

from codegen import config
from codegen.plant import condition
from conftest import pid_text, without_brake_text

FS = 50400.0
KP = 3.7976e7            # tracks / A / s^2 (the benchmark's Kp_vcm)
TRACK = 2.54e-7          # m (100 kTPI)
# (freq_hz, kappa, zeta) of the benchmark's VCM: P(s) = sum kappa Kp / (s^2 + 2 zeta w s + w^2)
HDD_VCM = [(0, 1.0, 0.0), (5300, -1.0, 0.02), (6100, 0.1, 0.04), (6500, -0.1, 0.02), (8050, 0.04, 0.01),
           (9600, -0.7, 0.03), (14800, -0.2, 0.01), (17400, -1.0, 0.02), (21000, 3.0, 0.02), (26000, -3.2, 0.012),
           (26600, 2.1, 0.007), (29000, -1.5, 0.01), (32200, 2.0, 0.03), (38300, -0.2, 0.01), (43300, 0.3, 0.01),
           (44800, -0.5, 0.01)]


def _modal_toml() -> str:
    modes = []
    for f, k, z in HDD_VCM:
        if f == 0:
            modes.append(f"{{ freq_hz = 0.0, gain = {k!r} }}")
        else:
            modes.append(f"{{ freq_hz = {float(f)!r}, damping = {z!r}, gain = {k / (2 * math.pi * f) ** 2!r} }}")
    return (f'[plants.vcm]\nform = "modal"\ngain = {KP!r}\noutput_unit_m = {TRACK!r}\ninput_unit = "A"\n'
            f'modes = [{", ".join(modes)}]\n\n')


def _ss_toml() -> str:
    """The same plant as a block-diagonal state space: the rigid body a nilpotent block
    [[0, 1], [0, 0]], each mode a companion block scaled by w."""
    n = 2 * len(HDD_VCM)
    a, b, c = np.zeros((n, n)), np.zeros(n), np.zeros(n)
    for i, (f, k, z) in enumerate(HDD_VCM):
        w = 2 * math.pi * f
        j = 2 * i
        b[j + 1] = 1.0
        if f == 0:
            a[j, j + 1] = 1.0
            c[j] = k * KP
        else:
            a[j:j + 2, j:j + 2] = [[0.0, w], [-w, -2 * z * w]]
            c[j] = k * KP / w
    rows = ", ".join("[" + ", ".join(repr(float(x)) for x in row) + "]" for row in a)
    return (f'[plants.vcm]\nform = "ss"\na = [{rows}]\nb = [{", ".join(repr(float(x)) for x in b)}]\n'
            f'c = [{", ".join(repr(float(x)) for x in c)}]\noutput_unit_m = {TRACK!r}\ninput_unit = "A"\n\n')


def _with_vcm(table: str) -> str:
    text = without_brake_text(pid_text()).replace("sample_rate_hz = 54000.0", "sample_rate_hz = 50400.0") \
        .replace("spindle_rpm = 10800.0", "spindle_rpm = 7200.0")
    return text[:text.index("[plants.vcm]")] + table + text[text.index("[plants.pzt]"):]


def _model(w: np.ndarray) -> np.ndarray:
    s = 1j * w
    return sum(k * KP / (s ** 2 + 2 * z * (2 * math.pi * f) * s + (2 * math.pi * f) ** 2) for f, k, z in HDD_VCM) * TRACK


@pytest.mark.parametrize("form, table", [("modal", _modal_toml), ("ss", _ss_toml)])
def test_the_32_state_hdd_vcm_is_taken_as_given(form, table):
    drive = config.loads(_with_vcm(table()))
    plant = condition(drive.plants.vcm, FS)
    assert plant.order == 32 and plant.rigid_body == 2
    assert plant.form == ("rigid body + modal, as given" if form == "modal" else "block-diagonal, as given")
    assert plant.rigid_gain == pytest.approx(KP * TRACK, rel=1e-14)
    w = 2 * math.pi * np.geomspace(10.0, 2e5, 4000)
    assert np.max(np.abs(plant.response(w) / _model(w) - 1)) < 1e-12
    assert plant.conditioning["response_error"] < 1e-12
    wanted = sorted(f for f, _, _ in HDD_VCM if f)
    got = sorted(abs(p) / (2 * math.pi) for p in plant.poles if p.imag > 0)
    assert got == pytest.approx(wanted, rel=1e-12)


def test_a_state_space_that_is_not_block_diagonal_takes_the_general_route():
    a = '[plants.vcm]\nform = "ss"\na = [[-100.0, 50.0], [-300.0, -40.0]]\nb = [1.0, 0.5]\nc = [1.0, 0.0]\n' \
        'output_unit_m = 1e-3\ninput_unit = "V"\n\n'
    plant = condition(config.loads(_with_vcm(a)).plants.vcm, FS)
    assert plant.form == "block-diagonal, as given"          # one 2x2 block is block-diagonal too
    full = '[plants.vcm]\nform = "ss"\na = [[-100.0, 50.0, 1.0], [-300.0, -40.0, 0.0], [0.0, 2.0, -500.0]]\n' \
           'b = [1.0, 0.5, 0.0]\nc = [1.0, 0.0, 1.0]\noutput_unit_m = 1e-3\ninput_unit = "V"\n\n'
    plant = condition(config.loads(_with_vcm(full)).plants.vcm, FS)
    assert plant.form == "modal"
