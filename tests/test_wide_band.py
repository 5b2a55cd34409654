"""The PZT extending the bandwidth (issue [2/4] item 4), on the shipped mini-ODD plants:
``examples/mini_odd_wide.toml``, the PZT lead at 2 kHz behind a notch on its 1.29 kHz mode."""
from __future__ import annotations

import dataclasses

import pytest

from codegen import config
from codegen.pipeline import build
from conftest import ROOT, needs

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
