"""The second shipped drive (issue [2/4] item 7): examples/hdd_dual.toml, the IEEJ HDD benchmark's
rigid-body VCM (32 states) and flat PZT (16 states) at 50.4 kHz, from a newcomer's config: the
VCM designed on its rigid body (``design_model_max_hz``), the PZT's low-pass on the dual loop
(:mod:`codegen.design.lag`), notches, and the benchmark's nine plant cases."""
from __future__ import annotations

import cmath
import math

import numpy as np
import pytest

from codegen import config
from codegen.design.designmodel import truncated
from codegen.design.lag import tune_lag
from codegen.errors import ConfigError, DesignError
from codegen.pipeline import build
from codegen.plant import condition
from codegen.spec import LagLoopSpec
from conftest import ROOT

HDD = ROOT / "examples" / "hdd_dual.toml"


@pytest.fixture(scope="module")
def hdd_built():
    return build(config.load(HDD))


def test_the_hdd_example_meets_every_floor_in_all_nine_cases(hdd_built):
    drive = hdd_built.drive
    assert drive.controller.robust.vcm.design_model_max_hz == pytest.approx(4200.0)
    assert drive.controller.robust.pzt == LagLoopSpec(crossover_hz=1400.0, corner_ratio=2.0)
    d = hdd_built.design
    vcm, dual = d.loops["vcm"], d.loops["dual"]
    for m in (vcm, dual):
        assert m.closed_loop_stable and m.gain_margin_db >= 6.0 and abs(m.phase_margin_deg) >= 30.0
    assert dual.crossover_hz == pytest.approx(1400.0) and dual.crossover_hz >= 2.0 * vcm.crossover_hz
    assert [c["name"] for c in d.cases] == [f"{t}_pzt_{g}" for t in ("lt", "rt", "ht") for g in ("m5", "0", "p5")]
    for case in d.cases:
        cv, cd = case["loops"]["vcm"], case["loops"]["dual"]
        assert cv["closed_loop_stable"] and cd["closed_loop_stable"]
        assert min(cv["gain_margin_db"], cd["gain_margin_db"]) >= 6.0
        assert min(abs(cv["phase_margin_deg"]), abs(cd["phase_margin_deg"])) >= 30.0
        assert cd["crossover_hz"] >= 2.0 * cv["crossover_hz"]
    # the PZT's notches on its modes above Nyquist, at their aliases; the VCM's on modes its
    # design model (the rigid body) left out
    assert len(d.notches["pzt"]) >= 2 and all(n["why"].startswith("pzt mode at 4") for n in d.notches["pzt"])
    assert all(n["freq_hz"] > 4200.0 for n in d.notches["vcm"])
    assert d.controller.feedback("pzt").kind == "lag" and d.robust["all_stable"]


def test_the_hdd_example_is_bit_exact_and_its_pzt_never_saturates_outside_the_faults(hdd_built, cache_dir):
    from codegen.harness.build import build_harness
    from codegen.verify.run import verify
    report = verify(hdd_built, build_harness(hdd_built.files, hdd_built.drive.prefix, cache_dir))
    assert report.total_mismatches == 0 and report.passed and report.max_lsb <= 1
    faults = {s.name for s in hdd_built.drive.scenarios if s.fault}
    assert faults == {"saturation", "shock", "slow_bias"}
    for s in report.scenarios:
        if s.name not in faults:
            frac = s.metrics["pzt_saturated_fraction"]
            assert (frac if not isinstance(frac, dict) else frac.get("proposed", frac.get("two_dof"))) == 0.0, s.name


def test_a_rigid_body_vcm_is_never_released(hdd_built):
    """Nothing brings a released rigid body back to rest: the HDD's supervisor has no recovery (its
    default), only the status; recovery = "release" in the config asks for it anyway."""
    import dataclasses

    from codegen.supervisor import supervision
    sup = hdd_built.program.supervision
    assert sup is not None and not sup.release and hdd_built.program.reset_c == ()
    assert "sv_mode" not in hdd_built.files["servo.c"] and "SERVO_STATUS_RECOVERY" not in hdd_built.files["servo.h"]
    assert "SERVO_STATUS_ADC_CLIPPED" in hdd_built.files["servo.h"]
    forced = dataclasses.replace(hdd_built.drive, supervisor=dataclasses.replace(
        hdd_built.drive.supervisor, recovery="release"))
    assert supervision(forced).release


def test_without_notches_a_newcomer_hdd_gets_none_when_the_loops_do_without():
    """No [controller.notches]: designed without (each costs the ISR a section), and still every floor."""
    text = HDD.read_text(encoding="utf-8")
    start = text.index("[controller.notches]")
    text = text[:start] + text[text.index("\n[", start + 1) + 1:]
    text = text[:text.index("[robustness]")]
    drive = config.loads(text)
    assert any(w.startswith("controller.notches: none") for w in drive.controller.defaults)
    d = build(drive).design
    assert d.notches == {"vcm": [], "pzt": []}
    assert d.loops["dual"].closed_loop_stable and d.loops["dual"].gain_margin_db >= 6.0


def test_a_40_state_vcm_designs_on_its_rigid_body():
    """The benchmark's VCM with four more modes above Nyquist (40 states): taken as given, designed on
    its rigid body, every loop checked on all 40 states, the floors met."""
    text = HDD.read_text(encoding="utf-8")
    extra = ", ".join(f"{{ freq_hz = {f:.1f}, damping = 0.02, gain = {-0.5 / (2 * math.pi * f) ** 2!r} }}"
                      for f in (52000.0, 61000.0, 70000.0, 83000.0))
    line = next(l for l in text.splitlines() if l.startswith("modes = [{ freq_hz = 0.0"))
    text = text.replace(line, line[:-1] + ", " + extra + "]")
    text = text[:text.index("[robustness]")]
    b = build(config.loads(text))
    assert b.plants.vcm.order == 40 and b.plants.vcm.rigid_body == 2
    for name in ("vcm", "dual"):
        m = b.design.loops[name]
        assert m.closed_loop_stable and m.gain_margin_db >= 6.0 and abs(m.phase_margin_deg) >= 30.0
    assert b.design.loops["dual"].crossover_hz >= 2.0 * b.design.loops["vcm"].crossover_hz


def _hdd_plants():
    drive = config.load(HDD)
    return drive, condition(drive.plants.pzt, drive.sample_rate_hz)


def test_the_low_pass_puts_the_dual_crossover_where_asked():
    """|L_v + C_m P_m z^-d| = 1 at the crossover, for a VCM path there of any phase; refused, naming
    the field, when the VCM path alone is above 0 dB there in phase with what the PZT adds."""
    drive, pzt = _hdd_plants()
    loop = LagLoopSpec(crossover_hz=1400.0, corner_ratio=2.0)
    wc = 2 * math.pi * 1400.0
    fs, d = drive.sample_rate_hz, drive.computation_delay
    pm = pzt.dresponse_exact(wc) * cmath.exp(-1j * wc * d / fs)
    for other in (0.3 * cmath.exp(-2.6j), 0.5 * cmath.exp(-1.5j), 0.0j):
        block = tune_lag("pzt_lag", loop, pzt, d, 2.0, other, 1.0, "controller.robust.pzt")
        assert abs(other + block.response_exact(wc) * pm) == pytest.approx(1.0, abs=1e-9)
        assert block.params["series"]["corner_hz"] == pytest.approx(700.0)
    aligned = 1.5 * pm / abs(pm)
    with pytest.raises(DesignError, match=r"^controller\.robust\.pzt\.crossover_hz: no PZT gain"):
        tune_lag("pzt_lag", loop, pzt, d, 2.0, aligned, 1.0, "controller.robust.pzt")


def test_the_design_model_keeps_the_modes_below_its_frequency():
    drive, _ = _hdd_plants()
    spec = truncated(drive.plants.vcm, 6000.0)
    assert [m.freq_hz for m in spec.model.modes] == [0.0, 5300.0]
    plant = condition(spec, drive.sample_rate_hz)
    assert plant.order == 4 and plant.rigid_body == 2
    rigid = condition(truncated(drive.plants.vcm, 100.0), drive.sample_rate_hz)
    assert rigid.order == 2 and rigid.rigid_gain == pytest.approx(condition(drive.plants.vcm, 50400.0).rigid_gain)


@pytest.mark.parametrize("table, field, value", [
    ('design_model_max_hz = 100.0\n', "controller.robust.pzt.design_model_max_hz", "100.0"),
])
def test_a_design_model_needs_modes_to_keep(table, field, value):
    text = HDD.read_text(encoding="utf-8")
    # a coprime PZT designed on modes below 100 Hz: the PZT has none
    text = text.replace("[controller.notches]", "[controller.robust.pzt]\ndesign = \"coprime\"\n"
                        "feedback_poles = [{ freq_hz = 1000.0 }]\nobserver_poles = [{ freq_hz = 1000.0 }]\n"
                        + table + "\n[controller.notches]")
    with pytest.raises(ConfigError, match=rf"^{field} = {value}: keeps none of plants\.pzt's modes"):
        config.loads(text)


def test_the_hdd_isr_runs_on_lanes_bit_for_bit(hdd_built, cache_dir):
    """Its ISR (32- and 16-state plants, notches, another multirate schedule) takes the lane rewrite,
    and a batch on lanes is the single-plant loop's, record for record."""
    from codegen.harness.build import build_harness
    from codegen.harness.loop import LoopVariant, run_closed_loop, run_closed_loop_batch
    from codegen.verify.scenarios import sample
    drive, plants = hdd_built.drive, hdd_built.plants
    h = build_harness(hdd_built.files, drive.prefix, cache_dir)
    assert h.lanes
    scenario = next(s for s in drive.scenarios if s.name == "shock")
    sig = sample(scenario, drive.sample_rate_hz)
    alone = run_closed_loop(h, drive, plants.vcm, plants.pzt, sig)
    for rec in run_closed_loop_batch(h, drive, [LoopVariant(plants.vcm, plants.pzt)] * 3, sig):
        for field in ("isr_in", "isr_out", "position_m", "error_m"):
            assert np.array_equal(getattr(rec, field), getattr(alone, field)), field
