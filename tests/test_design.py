"""PID tuning, discretisation and loop analysis, checked against invariants."""
from __future__ import annotations

import dataclasses
import math

import control as ct
import numpy as np
import pytest

from codegen.design.blocks import ControllerBlock, join_integrator, split_integrator
from codegen.design.dualstage import design_pid_dual
from codegen.design.loops import delayed_plant_ss, block_ss, path_response
from codegen.discretize import discretize_block, tustin_constant
from codegen.errors import DesignError
from codegen.lti import Zpk
from codegen.spec import Discretization, PerActuator


@pytest.fixture
def drive(pid_drive):
    """This module checks the PID baseline: the shipped drive with type = "pid"."""
    return pid_drive


@pytest.fixture
def built(pid_built):
    return pid_built


def with_loops(drive, **changes):
    loops = drive.controller.pid.loops
    new = {a: dataclasses.replace(loops[a], **changes.get(a, {})) for a in ("vcm", "pzt")}
    pid = dataclasses.replace(drive.controller.pid, loops=PerActuator(new["vcm"], new["pzt"]))
    return dataclasses.replace(drive, controller=dataclasses.replace(drive.controller, pid=pid))


def test_crossover_targets_are_met_exactly_on_the_discrete_loop(built):
    d, drive = built.design, built.drive
    vcm_path = (d.controller.blocks[0], built.plants.vcm)
    pzt_path = (d.controller.blocks[1], built.plants.pzt)
    spec = drive.controller.pid.loops
    wv = np.array([2 * math.pi * spec.vcm.crossover_hz])
    lv = path_response(vcm_path, drive.computation_delay, wv)[0]
    assert abs(lv) == pytest.approx(1.0, abs=1e-9)
    assert math.degrees(np.angle(lv)) == pytest.approx(-180 + spec.vcm.phase_margin_deg, abs=1e-7)
    wd = np.array([2 * math.pi * spec.pzt.crossover_hz])
    ld = (path_response(vcm_path, drive.computation_delay, wd) + path_response(pzt_path, drive.computation_delay, wd))[0]
    assert abs(ld) == pytest.approx(1.0, abs=1e-9)
    assert math.degrees(np.angle(ld)) == pytest.approx(-180 + spec.pzt.phase_margin_deg, abs=1e-7)


def test_loops_are_stable_and_meet_their_floors(built):
    loops = built.design.loops
    assert loops["vcm"].closed_loop_stable, "the VCM loop must be stable on its own"
    assert loops["dual"].closed_loop_stable
    spec = built.drive.controller.pid.loops
    assert all(abs(pm) >= spec.vcm.phase_margin_deg - 1e-6 for pm in loops["vcm"].phase_margins_deg)
    assert all(abs(pm) >= spec.pzt.phase_margin_deg - 1e-6 for pm in loops["dual"].phase_margins_deg)
    assert loops["dual"].gain_margin_db >= spec.pzt.gain_margin_db
    # The PZT takes the high frequencies: the hand-off is below the dual crossover.
    assert 0 < built.design.handoff_hz < loops["dual"].crossover_hz


def test_margin_invariants_and_python_control_agree(built):
    """Every reported crossing satisfies its defining equation, and python-control's
    polynomial-free FRD margins give the same worst figures."""
    d, drive = built.design, built.drive
    paths = [(d.controller.blocks[0], built.plants.vcm), (d.controller.blocks[1], built.plants.pzt)]
    m = d.loops["dual"]

    def loop(f):
        w = np.array([2 * math.pi * f])
        return sum(path_response(p, drive.computation_delay, w)[0] for p in paths)

    for f in m.crossovers_hz:
        assert abs(loop(f)) == pytest.approx(1.0, abs=1e-6)
    for f in m.phase_crossovers_hz:
        v = loop(f)
        assert v.real < 0 and abs(v.imag) < 1e-6 * abs(v)
    w = 2 * math.pi * np.logspace(np.log10(0.5), np.log10(26990), 60000)
    resp = np.array([loop(f / (2 * math.pi)) for f in w[::20]])
    gm, pm, *_ = ct.stability_margins(ct.frd(resp, w[::20], dt=1 / drive.sample_rate_hz))
    assert 20 * math.log10(gm) == pytest.approx(m.gain_margin_db, abs=0.05)
    assert pm == pytest.approx(m.phase_margin_deg, abs=0.05)


def test_closed_loop_poles_agree_with_an_independent_interconnection(built):
    """Closed-loop poles from python-control's feedback() and from the explicit
    block matrix of the dual loop are the same set."""
    d, drive = built.design, built.drive
    sysv = ct.series(block_ss(d.controller.blocks[0]), delayed_plant_ss(built.plants.vcm, drive.computation_delay))
    sysm = ct.series(block_ss(d.controller.blocks[1]), delayed_plant_ss(built.plants.pzt, drive.computation_delay))
    ol = ct.parallel(sysv, sysm)
    a, b, c, dd = (np.asarray(x) for x in (ol.A, ol.B, ol.C, ol.D))
    acl = a - b @ c / (1.0 + dd[0, 0])
    mine = np.sort_complex(np.linalg.eigvals(acl))
    pc = np.sort_complex(np.linalg.eigvals(np.asarray(ct.feedback(ol, 1).A)))
    assert np.allclose(mine, pc, atol=1e-9)
    assert np.max(np.abs(mine)) == pytest.approx(d.loops["dual"].max_closed_loop_pole, abs=1e-12)
    assert np.max(np.abs(mine)) < 1.0


def _pid_block(method: Discretization) -> ControllerBlock:
    rest = Zpk.of([-2 * math.pi * 300.0], [-2 * math.pi * 3000.0], 5e4)
    return ControllerBlock(name="c", kind="pid", input="error", output="vcm", integrator=3e5, rest=rest,
                           method=method, prewarp_hz=900.0, clamp=1.0, params={})


def test_tustin_prewarp_matches_at_the_prewarp_frequency():
    block = _pid_block(Discretization.TUSTIN)
    d = discretize_block(block, 54000.0)
    w = np.array([2 * math.pi * 900.0])
    assert d.response(w)[0] == pytest.approx(block.response(w)[0], rel=1e-12)
    assert tustin_constant(1e-6, 54000.0) == pytest.approx(2 * 54000.0, rel=1e-9)


def test_zoh_controller_is_step_invariant():
    block = _pid_block(Discretization.ZOH)
    fs = 54000.0
    d = discretize_block(block, fs)
    n = 400
    k = np.arange(n)
    # Continuous step response of r/s + K (s - z)/(s - p): r t + K z/p + K (1 - z/p) e^{pt}
    z, p, g = block.rest.zeros[0].real, block.rest.poles[0].real, block.rest.gain
    t = k / fs
    cont = block.integrator * t + g * (z / p) + g * (1 - z / p) * np.exp(p * t)
    sys = ct.ss(block_ss(d))
    disc = ct.forced_response(sys, T=k / fs, U=np.ones(n)).outputs
    assert np.max(np.abs(disc - cont)) < 1e-9 * np.max(np.abs(cont))


def test_matched_maps_poles_and_matches_gain():
    block = _pid_block(Discretization.MATCHED)
    fs = 54000.0
    d = discretize_block(block, fs)
    total = d.total()
    expect = np.sort(np.exp(np.array([0.0, -2 * math.pi * 3000.0]) / fs))
    assert np.allclose(np.sort(np.real(total.p)), expect, atol=1e-14)
    w = np.array([2 * math.pi * 900.0])
    assert abs(d.response(w)[0]) == pytest.approx(abs(block.response(w)[0]), rel=1e-10)


def test_integrator_split_is_exact():
    rest = Zpk.of([0.9, 0.5], [0.7, 0.2], 3.0, 1e-4)
    total = join_integrator(0.25, rest, pole=1.0)
    r, back = split_integrator(total, pole=1.0)
    assert r == pytest.approx(0.25, rel=1e-12)
    z = np.exp(1j * np.linspace(0.01, 3.0, 50))
    assert np.allclose(back.at(z), rest.at(z), rtol=1e-10)


def test_unreachable_phase_margin_names_the_field(drive, built):
    bad = with_loops(drive, vcm={"phase_margin_deg": 85.0, "max_phase_deg": 70.0})
    with pytest.raises(DesignError) as info:
        design_pid_dual(bad, built.plants)
    assert str(info.value).startswith("controller.pid.vcm.phase_margin_deg")


def test_too_high_dual_crossover_is_refused(drive, built):
    bad = with_loops(drive, pzt={"crossover_hz": 2000.0, "prewarp_hz": 2000.0})
    with pytest.raises(DesignError) as info:
        design_pid_dual(bad, built.plants)
    assert str(info.value).startswith("controller.pid.pzt.")


@pytest.mark.parametrize("method", list(Discretization))
def test_every_discretisation_gives_a_stable_design(drive, built, method):
    other = with_loops(drive, vcm={"discretization": method}, pzt={"discretization": method})
    d = design_pid_dual(other, built.plants)
    assert d.loops["dual"].closed_loop_stable and d.loops["vcm"].closed_loop_stable
    lv = d.loops["vcm"]
    assert lv.phase_margin_deg == pytest.approx(40.0, abs=1e-6)


def test_without_pid_tables_the_baseline_is_derived_from_the_bandwidth(pid_built):
    """``controller.bandwidth_hz`` instead of the ``[controller.pid.*]`` tables: the shipped PID's
    values (VCM a decade below the 1.5 kHz dual crossover, 40 and 45 deg), so the same C; what
    was derived is listed; without either, the missing table is named."""
    import re
    from codegen import config
    from codegen.errors import ConfigError
    from codegen.pipeline import build
    from conftest import pid_text
    text = pid_text()
    for a in ("vcm", "pzt"):
        start = text.index(f"[controller.pid.{a}]")
        text = text[:start] + text[text.index("\n[", start + 1) + 1:]
    derived = re.sub(r'(?m)^type = "pid"$', 'type = "pid"\nbandwidth_hz = 1500.0', text)
    drive = config.loads(derived)
    assert [w.split(":")[0] for w in drive.controller.defaults] == \
        ["controller.pid.vcm", "controller.pid.pzt", "controller.notches"]
    assert "150 Hz (0.1 x bandwidth_hz)" in drive.controller.defaults[0]
    assert build(drive).files == pid_built.files
    with pytest.raises(ConfigError, match=r"^controller\.pid\.vcm: required without controller\.bandwidth_hz"):
        config.loads(text)


def test_two_lead_sections_share_the_phase_and_meet_the_targets_exactly():
    """``lead_sections = 2``: the lead/lag angle split between two identical sections (up to twice
    max_phase_deg: a flat actuator's lag), the block exactly ``K (1 + wi/s) L(s)^2`` split as
    ``K wi / s + rest``, and the tuning still meets the crossover and the phase margin."""
    import re
    from codegen import config
    from codegen.pipeline import build
    from conftest import pid_text
    text = pid_text()
    start = text.index("[controller.pid.pzt]")
    text = text[:start] + re.sub(r"(?m)^discretization = \"tustin\"$", 'discretization = "tustin"\nlead_sections = 2',
                                 text[start:], count=1)
    b = build(config.loads(text))
    pzt = next(c for c in b.design.continuous if c.output == "pzt")
    series = pzt.params["series"]
    assert series["lead_sections"] == 2 and pzt.params["parallel"] is None
    k, wz, wp = series["gain"], 2 * math.pi * series["lead_zero_hz"], 2 * math.pi * series["lead_pole_hz"]
    wi = 2 * math.pi * series["integrator_corner_hz"]
    w = 2 * math.pi * np.geomspace(10.0, 2e4, 300)
    s = 1j * w
    want = k * (1 + wi / s) * ((1 + s / wz) / (1 + s / wp)) ** 2
    assert np.max(np.abs(pzt.response(w) / want - 1)) < 1e-12
    dual = b.design.loops["dual"]
    assert dual.crossover_hz == pytest.approx(1500.0, rel=1e-6)
    assert dual.phase_margin_deg == pytest.approx(45.0, abs=1e-3)


def test_the_robust_servo_is_derived_from_the_bandwidth_too():
    """The shipped robust drive with its PID tables, ``[controller.robust.vcm]`` (poles, Q-filter,
    reference model) and ``[controller.robust.pzt]`` left out and ``bandwidth_hz = 1500``: the
    shipped C (``firmware/generated``), and the four derived tables listed."""
    import re
    from codegen import config
    from codegen.pipeline import build
    from conftest import ROOT, example_text
    text = example_text()
    for table in ("[controller.pid.vcm]", "[controller.pid.pzt]", "[controller.robust.vcm]",
                  "[controller.robust.pzt]"):
        start = text.index(table)
        text = text[:start] + text[text.index("\n[", start + 1) + 1:]
    text = re.sub(r'(?m)^type = "robust"$', 'type = "robust"\nbandwidth_hz = 1500.0', text)
    drive = config.loads(text)
    assert [w.split(":")[0] for w in drive.controller.defaults] == \
        ["controller.pid.vcm", "controller.pid.pzt", "controller.robust.vcm", "controller.robust.pzt",
         "controller.notches"]
    files = build(drive).files
    assert files == {name: (ROOT / "firmware" / "generated" / name).read_text(encoding="utf-8") for name in files}


def test_a_newcomer_config_designs_a_working_servo():
    """examples/newcomer_mini_odd.toml: plants, converters, rates and bandwidth_hz only.  Every floor
    holds on the derived design, and its derived values are listed."""
    from codegen import config
    from codegen.pipeline import build
    from conftest import ROOT
    drive = config.load(ROOT / "examples" / "newcomer_mini_odd.toml")
    assert len(drive.controller.defaults) == 5 and drive.controller.zpetc is None
    d = build(drive).design
    for name in ("vcm", "dual"):
        assert d.loops[name].closed_loop_stable
        assert d.loops[name].gain_margin_db >= 6.0 and abs(d.loops[name].phase_margin_deg) >= 30.0
    assert d.sensitivity_db_at_100_rad_s <= -60.0 and d.robust["all_stable"]
    assert d.robust["linear_settling_s"]["two_dof"] < min(2e-3, d.robust["linear_settling_s"]["feedback"])


def test_derived_poles_keep_out_of_band_modes_and_alias_them():
    """codegen.defaults: in-band poles (a rigid body's among them) to damped targets, a mode above
    the bandwidth to its own pole, one above Nyquist to its alias (the same z = exp(sT)); a rigid
    body's Q-filter with one zero at DC."""
    import cmath
    from codegen.defaults import robust_vcm_table
    fs, bw = 50400.0, 2000.0
    mode = lambda f, z: [complex(-z * 2 * math.pi * f, s * 2 * math.pi * f * math.sqrt(1 - z * z)) for s in (1, -1)]
    poles = np.array([0j, 0j] + mode(5300.0, 0.02) + mode(44800.0, 0.01) + [complex(-2 * math.pi * 30000.0, 0)])
    table, why = robust_vcm_table(poles, np.array([]), bw, fs)
    fb = table["feedback_poles"]
    assert fb[0] == {"freq_hz": 200.0, "damping": 0.5}                        # the rigid pair, in band
    assert fb[1]["freq_hz"] == pytest.approx(5300.0) and fb[1]["damping"] == pytest.approx(0.02)
    alias = cmath.exp(mode(44800.0, 0.01)[0] / fs)
    s = 2 * math.pi * fb[2]["freq_hz"] * complex(-fb[2]["damping"], math.sqrt(1 - fb[2]["damping"] ** 2))
    z_target = cmath.exp(s / fs)                                               # the same pair of z
    assert fb[2]["freq_hz"] < fs / 2 and min(abs(z_target - alias), abs(z_target - alias.conjugate())) < 1e-12
    assert fb[3] == {"freq_hz": pytest.approx(30000.0)}                      # a real pole, kept
    assert sum(2 if "damping" in t else 1 for t in fb) == len(poles)
    assert table["q_filter"]["zeros_at_dc"] == 1 and table["q_filter"]["relative_degree"] == 7
    assert "1 mode(s)" not in why and "3 mode(s) at or above it kept" in why


def test_a_newcomer_rigid_body_config_designs_too():
    """The rigid example's plants (a double integrator with a 5.3 kHz mode, the shipped PZT) with only
    bandwidth_hz = 1500 and automatic VCM notches: every floor, |S(j100 rad/s)| <= -60 dB, and the PZT
    extending the bandwidth (dual crossover at least twice the VCM's); the derived PID baseline misses
    its phase floor there and is dropped with a note."""
    from codegen import config
    from codegen.pipeline import build
    from conftest import ROOT
    text = (ROOT / "examples" / "rigid_vcm.toml").read_text(encoding="utf-8")
    text = text[:text.index("[controller]")] + ('[controller]\ntype = "robust"\nbandwidth_hz = 1500.0\n\n'
                                                 '[controller.notches]\nvcm = "auto"\n\n') + text[text.index("[fixed_point]"):]
    drive = config.loads(text)
    q = drive.controller.robust.vcm.q_filter
    assert (q.order, q.zeros_at_dc, q.cutoff_hz) == (3, 1, pytest.approx(2500.0))
    d = build(drive).design
    for name in ("vcm", "dual"):
        assert d.loops[name].closed_loop_stable
        assert d.loops[name].gain_margin_db >= 6.0 and abs(d.loops[name].phase_margin_deg) >= 30.0
    assert d.sensitivity_db_at_100_rad_s <= -60.0 and d.robust["all_stable"]
    assert d.loops["dual"].crossover_hz >= 2.0 * d.loops["vcm"].crossover_hz
    assert "pid" not in d.comparisons and d.robust["comparison_notes"][0].startswith("no PID comparison")


def test_a_newcomer_gets_auto_notches_only_when_the_design_without_fails(monkeypatch):
    """codegen.design.design: with the newcomer's notch default, a design that misses a floor without
    notches is redone with "auto" on both paths (and says so); with notches given, the error stands."""
    import dataclasses
    import codegen.design as d
    from codegen.errors import DesignError
    from codegen.spec import AUTO_NOTCHES, NOTCHES_IF_NEEDED, PerActuator
    seen = []

    def fake(drive, plants):
        seen.append(drive.controller.notches)
        if drive.controller.notches == PerActuator((), ()):
            raise DesignError("controller.robust.gain_margin_db", "misses its floor")
        return drive

    monkeypatch.setattr(d, "_design", fake)
    from codegen import config
    from conftest import ROOT
    drive = config.load(ROOT / "examples" / "newcomer_mini_odd.toml")
    assert NOTCHES_IF_NEEDED in drive.controller.defaults
    got = d.design(drive, None)
    assert seen == [PerActuator((), ()), PerActuator(AUTO_NOTCHES, AUTO_NOTCHES)]
    assert got.controller.defaults[-1].startswith('controller.notches: "auto" on both paths')
    given = dataclasses.replace(drive, controller=dataclasses.replace(
        drive.controller, defaults=tuple(w for w in drive.controller.defaults if w != NOTCHES_IF_NEEDED)))
    with pytest.raises(DesignError, match="misses its floor"):
        d.design(given, None)


def test_an_error_in_a_derived_table_says_where_the_value_came_from(monkeypatch):
    """A newcomer never wrote controller.robust.vcm.observer_poles: an error naming a field of a table the
    config left out says it was derived from bandwidth_hz (and what to change); an error naming a field
    the config gave, or a default floor, stands as it is."""
    import codegen.design as d
    from codegen import config
    from conftest import ROOT
    drive = config.load(ROOT / "examples" / "newcomer_mini_odd.toml")
    for field, noted in (("controller.robust.vcm.observer_poles", True), ("controller.robust.pzt", True),
                         ("controller.robust.phase_margin_deg", False), ("controller.robust.vcmx", False)):
        def fail(drive, plants, field=field):
            raise DesignError(field, "misses its floor")
        monkeypatch.setattr(d, "_design", fail)
        with pytest.raises(DesignError) as info:
            d.design(drive, None)
        assert str(info.value).startswith(f"{field}: misses its floor")
        assert ("derived from controller.bandwidth_hz = 1500" in str(info.value)) is noted, field
    shipped = config.load(ROOT / "examples" / "mini_odd.toml")
    assert not any(w.startswith("controller.robust.vcm:") for w in shipped.controller.defaults)

    def fail_given(drive, plants):
        raise DesignError("controller.robust.vcm.observer_poles", "misses its floor")
    monkeypatch.setattr(d, "_design", fail_given)
    with pytest.raises(DesignError) as info:
        d.design(shipped, None)
    assert str(info.value) == "controller.robust.vcm.observer_poles: misses its floor"


def test_a_newcomer_bandwidth_the_rules_cannot_reach_is_refused_with_its_origin():
    """At 2.5 kHz the derived F and L leave the central controller unstable (README "Where the derived
    defaults stop"): refused, naming the field and that bandwidth_hz chose it."""
    from codegen import config
    from codegen.pipeline import build
    from conftest import ROOT
    text = (ROOT / "examples" / "newcomer_mini_odd.toml").read_text(encoding="utf-8")
    assert text.count("bandwidth_hz = 1500.0") == 1
    with pytest.raises(DesignError) as info:
        build(config.loads(text.replace("bandwidth_hz = 1500.0", "bandwidth_hz = 2500.0")))
    assert str(info.value).startswith("controller.robust.vcm.observer_poles: the central controller X/Y is unstable")
    assert "derived from controller.bandwidth_hz = 2500" in str(info.value)
