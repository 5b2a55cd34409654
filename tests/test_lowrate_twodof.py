"""The 2DOF at the learning's rate (codegen.design.lowrate_twodof, issue [2/4]'s ISR cost): the
shipped drive's reference filters run at fs / 10, designed on the lifted VCM, pinned to their phases,
read interpolated (README contract item 8)."""
from pathlib import Path

import control as ct
import numpy as np
import pytest

from codegen import config
from codegen.design.loops import delayed_plant_ss
from codegen.design.lowrate_twodof import design_lowrate_2dof, phases, reference_response
from codegen.errors import DesignError
from codegen.pipeline import build

ROOT = Path(__file__).resolve().parents[1]


def _two_dof(built):
    drive = built.drive
    spec = drive.controller.robust.vcm.reference_model
    return design_lowrate_2dof(built.design.plants.vcm, spec, drive.computation_delay, spec.decimation)


def test_the_feedforward_through_the_vcm_meets_the_model_at_every_low_rate_instant(built):
    """The design is exact on the lifted VCM: the interpolated feed-forward, through the delayed ZOH
    VCM alone (float, from rest), puts the focus exactly on the model at the calls n = p (mod R) the
    lifting samples (p the feed-forward's phase), and only there (between them the model is a
    straight line and the VCM is not)."""
    two = _two_dof(built)
    r = two.rate
    assert r == 10 and (two.phase_ff, two.phase_ff + 1) == phases(r) == (1, 2)
    n = 4000
    step = 1e-6
    model, ff = reference_response(two, np.where(np.arange(n) >= 3 * r, step, 0.0))
    y = np.ravel(ct.forced_response(delayed_plant_ss(built.design.plants.vcm, built.drive.computation_delay),
                                    U=ff).outputs)
    error = np.abs(y - model) / step
    knots = np.arange(n) % r == two.phase_ff
    assert np.max(error[knots]) < 1e-9
    assert np.max(error[~knots]) > 1e-3
    assert abs(model[-1] / step - 1.0) < 1e-9 and abs(y[-1] / step - 1.0) < 1e-9     # unit DC gain
    assert (len(two.feedforward.poles), len(two.model_ahead.poles)) == (6, 4)


def test_the_isr_runs_the_2dof_at_the_learnings_rate_on_its_phases(built):
    """The network: both filters low-rate, the feed-forward's last section at its phase and the
    model's one later, each read by an interpolation whose knot is that phase; the model-following
    error is ``error + model - reference``; the C runs each knot right after its section."""
    net = built.network
    two = _two_dof(built)
    for block, phase in (("vcm_2dof_ff", two.phase_ff), ("vcm_2dof_model", two.phase_ff + 1)):
        sections = [op for op in net.ops if op.block == block and op.kind.value == "section"]
        assert sections and all(op.rate == 10 for op in sections), block
        assert [op.phase for op in sections] == sorted(op.phase for op in sections) and sections[-1].phase == phase
        read = built.program.op(f"{block}_read")
        assert read.kind == "interp" and read.knot == phase and read.terms[0].signal == sections[-1].name
        case = built.files["servo.c"].split(f"case {phase}:")[1].split("break;")[0]
        assert case.index(f"s->{sections[-1].name}_h[0] = {sections[-1].name};") < case.index(f"s->{block}_read_dv =")
    fb = net.op("fb_error")
    assert sorted(zip((t.signal for t in fb.taps), fb.coefs)) == [("error", 1.0), ("reference", -1.0),
                                                                  ("vcm_2dof_model_read", 1.0)]


def test_the_2dof_at_the_learnings_rate_meets_its_settling_target(built):
    """Issue [2/5]'s 2DOF targets hold on the closed loop the ISR runs (float, linear): settling
    within 2 ms and faster than the feedback, the model followed within 5 %."""
    settling = built.design.robust["linear_settling_s"]
    assert settling["two_dof"] <= 2e-3 < settling["feedback"]
    assert built.design.robust["two_dof"]["model_error"] < 0.05
    assert built.design.robust["two_dof"]["decimation"] == 10


def test_a_rigid_body_vcm_keeps_its_2dof_at_the_full_rate(tmp_path):
    """A rigid-body VCM's D R has no DC condition to fix its gain at fs / R: refused, naming the field."""
    text = (ROOT / "examples" / "rigid_vcm.toml").read_text(encoding="utf-8")
    old = "reference_model = { bandwidth_hz = 1000.0, order = 4 }"
    assert text.count(old) == 1
    path = tmp_path / "rigid_low.toml"
    path.write_text(text.replace(old, old[:-2] + ", decimation = 10 }"), encoding="utf-8")
    with pytest.raises(DesignError) as info:
        build(config.load(path))
    assert info.value.field == "controller.robust.vcm.reference_model.decimation"
