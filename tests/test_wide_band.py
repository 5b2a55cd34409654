"""The PZT extending the bandwidth (issue [2/4] item 4), on the shipped mini-ODD plants:
``examples/mini_odd_wide.toml``, the PZT lead at 2 kHz behind a notch on its 1.29 kHz mode."""
from __future__ import annotations

import dataclasses

import pytest

from codegen import config
from codegen.pipeline import build
from conftest import ROOT, needs
from helpers import dual_loop_radius

WIDE = ROOT / "examples" / "mini_odd_wide.toml"


@pytest.fixture(scope="module")
def wide():
    return build(config.load(WIDE))


def test_the_dual_loop_crosses_over_at_more_than_twice_the_vcm_loop(wide):
    """Dual crossover >= 2x the VCM loop's, GM >= 6 dB and PM >= 30 deg on the VCM, PZT and dual
    loops (delay included), and the earlier targets: |S(j100 rad/s)| <= -60 dB, the Ks sweep
    stable, the 2DOF settling within 2 ms and faster than the feedback."""
    loops = wide.design.loops
    assert loops["dual"].crossover_hz >= 2 * loops["vcm"].crossover_hz
    assert loops["dual"].crossover_hz == pytest.approx(2000.0, rel=1e-6)
    for name in ("vcm", "pzt", "dual"):
        assert loops[name].closed_loop_stable
        assert loops[name].gain_margin_db >= 6.0 and min(abs(p) for p in loops[name].phase_margins_deg) >= 30.0
    assert wide.design.sensitivity_db_at_100_rad_s <= -60.0
    rob = wide.design.robust
    assert rob["all_stable"]
    settle = rob["linear_settling_s"]
    assert settle["two_dof"] <= 2e-3 and settle["two_dof"] < settle["feedback"]


def test_the_pzt_stays_off_its_rails_outside_the_fault_scenarios(wide, cache_dir):
    """Bit-exact and within 1 LSB on every scenario but the faults, with the PZT never on a rail
    (``pzt_saturated_fraction`` 0: a fine actuator that saturates is a design error)."""
    needs("gcc")
    from codegen.harness.build import build_harness
    from codegen.verify.run import verify
    short = dataclasses.replace(wide, drive=dataclasses.replace(
        wide.drive, scenarios=tuple(s for s in wide.drive.scenarios if not s.fault)))
    report = verify(short, build_harness(wide.files, wide.drive.prefix, cache_dir))
    assert report.total_mismatches == 0 and report.max_lsb <= 1
    assert len(report.scenarios) == 4
    labels = {sc.name: sc.label for sc in short.drive.scenarios}
    for s in report.scenarios:
        value = s.metrics["pzt_saturated_fraction"]     # {label: value} beside float comparisons
        assert (value[labels[s.name]] if isinstance(value, dict) else value) == 0, s.name


def test_a_dual_loop_at_twice_the_vcm_crossover_asks_the_pzt_beyond_its_stroke_in_a_shock(wide):
    """Why the 2x designs saturate the PZT in the `shock` fault (README "What the dual crossover costs in
    a shock"): on these plants every PZT crossover that meets the floors with the dual loop at 2x the VCM
    loop's or more (1800 and 2000 Hz; 1700 Hz misses the gain-margin floor) asks the PZT, linearly, for
    more than its 60 V in the shipped 7.0 V pulse, and more the wider the loop; the shipped design
    (dual/VCM 0.87) asks 28% (tests/test_tradeoff.py)."""
    from codegen.design import design
    from codegen.design.noise import qfilter_tradeoff
    rows = qfilter_tradeoff(wide.drive, wide.plants, (1500.0,), design, pzt_crossovers_hz=(1700.0, 1800.0, 2000.0))
    refused, *met = rows
    assert not refused["designed"] and "gain_margin_db" in refused["reason"]
    peaks = []
    for r in met:
        loops = r["loops"]
        assert r["designed"] and loops["dual"]["crossover_hz"] >= 2 * loops["vcm"]["crossover_hz"]
        assert loops["dual"]["gain_margin_db"] >= 6.0 and loops["dual"]["phase_margin_deg"] >= 30.0
        peaks.append(r["shock_tail"]["command_peak_fs"]["pzt"])
    assert 1.0 < peaks[0] < peaks[1]


def test_the_wide_dual_loop_is_conditionally_stable_in_both_paths_gains(wide):
    """README "What the dual crossover costs in a shock": at full PZT gain the wide dual loop (delay
    included) is unstable with its VCM path's gain scaled below 0.564 (the shipped loop's boundary is
    0.385, tests/test_supervisor.py); with the VCM path at 0.4 it is stable for a PZT gain of 0.3 and
    unstable from 0.4, where the shipped loop is stable for any PZT gain."""
    radius = dual_loop_radius(wide)
    assert radius(0.56, 1.0) > 1.0 > radius(0.57, 1.0)
    assert radius(0.4, 0.3) < 1.0 < radius(0.4, 0.4)
