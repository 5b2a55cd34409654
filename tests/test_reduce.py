"""Controller-order reduction (codegen.design.reduce), checked against the full design it replaces
and against scipy's Gramians, independently of the code that chose the order."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from codegen import config
from codegen.cli import main
from codegen.errors import DesignError
from codegen.design.blocks import Branch, IntegratorChain
from codegen.design.loops import loop_grid
from codegen.balance import balance_40
from codegen.design.reduce import _stable_part
from codegen.pipeline import build
from conftest import example_text, full_order_text


@pytest.fixture(scope="module")
def full():
    return build(config.loads(full_order_text()))


def _delayed(plant, delay, w):
    return plant.dresponse(w) * np.exp(-1j * w * delay / plant.fs_hz)


def test_reduction_keeps_the_integrators_and_the_dc_gain(built, full):
    """The integrator chain is the full design's, residue for residue; the stable part has fewer
    states and, residualised, the same DC gain."""
    reduced, whole = built.design.controller.block("vcm_dob"), full.design.controller.block("vcm_dob")
    chain = [b for b in reduced.branches if isinstance(b, IntegratorChain)]
    assert chain == [b for b in whole.branches if isinstance(b, IntegratorChain)]
    assert len(chain[0].residues) == 2
    states = lambda blk: sum(len(b.poles()) for b in blk.branches if isinstance(b, Branch))
    info = built.design.robust["reduction"]["vcm"]
    assert states(whole) == info["states_before"] == 17
    assert states(reduced) == info["states_after"] < 10
    dc = lambda blk: sum(b.at(np.array([1.0 + 0j]))[0] for b in blk.branches if isinstance(b, Branch))
    assert dc(reduced) == pytest.approx(dc(whole), rel=1e-9)
    assert max(abs(p) for b in reduced.branches if isinstance(b, Branch) for p in b.poles()) < 1.0


def test_each_closed_loop_moves_within_the_small_gain_bound(built, full):
    """With rho = max |dC P / (1 + L)| over the VCM-alone and the dual loop (of the full design),
    S_reduced / S = 1 / (1 + dC P S), so |S_reduced / S| lies in [1/(1+rho), 1/(1-rho)] at every
    frequency, and rho is within the configured tolerance."""
    fs, delay = built.drive.sample_rate_hz, built.drive.computation_delay
    w = loop_grid(fs, 6000)
    pv, pm = _delayed(built.plants.vcm, delay, w), _delayed(built.plants.pzt, delay, w)
    cf = full.design.controller.block("vcm_dob").response(w)
    cr = built.design.controller.block("vcm_dob").response(w)
    cm = full.design.controller.block("pzt_lead").response(w)
    rho = 0.0
    for other in (0.0, cm * pm):
        s_full = 1.0 / (1.0 + cf * pv + other)
        s_red = 1.0 / (1.0 + cr * pv + other)
        r = float(np.max(np.abs((cf - cr) * pv * s_full)))
        ratio = np.abs(s_red / s_full)
        assert np.all(ratio <= 1.0 / (1.0 - r) * (1 + 1e-12)) and np.all(ratio >= 1.0 / (1.0 + r) * (1 - 1e-12))
        rho = max(rho, r)
    tol = built.drive.controller.robust.vcm.reduction.tolerance
    assert rho <= tol
    assert rho == pytest.approx(built.design.robust["reduction"]["vcm"]["rho"], rel=0.05)


def test_the_reduced_design_keeps_every_target(built):
    """Margins of the VCM and dual loops, |S(j100 rad/s)| and the robust sweep, on the reduced block."""
    d = built.design
    for name in ("vcm", "dual"):
        assert d.loops[name].closed_loop_stable
        assert d.loops[name].gain_margin_db >= 6.0 and abs(d.loops[name].phase_margin_deg) >= 30.0
    assert d.sensitivity_db_at_100_rad_s <= -60.0
    assert d.robust["all_stable"]


def test_forty_digit_balancing_matches_scipy(full):
    """The Hankel singular values of the 40-digit balancing are scipy's (Lyapunov solutions from
    LAPACK, a different algorithm), where double precision resolves them."""
    block = full.design.controller.block("vcm_dob")
    a, b, c, d = _stable_part(block)
    wc = sla.solve_discrete_lyapunov(a, b @ b.T)
    wo = sla.solve_discrete_lyapunov(a.T, c.T @ c)
    ref = np.sqrt(np.sort(np.abs(np.linalg.eigvals(wc @ wo)))[::-1])
    ref = ref / ref[0]
    ours = np.array(balance_40(a, b, c, d).hankel)
    resolved = ref > 1e-6
    assert np.allclose(ours[: int(resolved.sum())], ref[resolved], rtol=1e-6)
    # 17 states, of which 11 are controllable and observable (the others' singular values are below 1e-20)
    assert len(ours) == 11


def test_an_explicit_order_is_kept():
    text = example_text().replace('reduced_order = "auto"', "reduced_order = 7")
    b = build(config.loads(text))
    info = b.design.robust["reduction"]["vcm"]
    assert info["states_after"] == 7
    states = sum(len(x.poles()) for x in b.design.controller.block("vcm_dob").branches if isinstance(x, Branch))
    assert states == 7


def test_a_reduction_too_far_fails_the_floors():
    """Every margin is re-checked on the reduced block: 4 states (loop-weighted error above 1)
    leave the VCM loop conditionally stable with 4.5 dB of gain-reduction margin."""
    text = example_text().replace('reduced_order = "auto"', "reduced_order = 4")
    with pytest.raises(DesignError, match="gain_margin_db: the VCM loop is conditionally stable"):
        build(config.loads(text))


@pytest.mark.parametrize("value", ['"fast"', "0", "true", "1.5"])
def test_a_bad_order_is_refused(tmp_path, capsys, value):
    cfg = tmp_path / "drive.toml"
    cfg.write_text(example_text().replace('reduced_order = "auto"', f"reduced_order = {value}"), encoding="utf-8")
    out = tmp_path / "out"
    assert main(["generate", str(cfg), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "controller.robust.vcm.reduced_order" in err[0]
    assert not out.exists()


def test_a_coprime_pzt_controller_is_reduced_in_its_loops():
    """``[controller.robust.pzt] design = "coprime"`` gets the same reduction, judged in the PZT-alone
    and the dual loop (with the VCM feedback it runs beside)."""
    from codegen.design.robustdual import _pzt_block
    from codegen.numerics import recording
    text = example_text()
    start = text.index("[controller.robust.pzt]")
    end = text.index("\n[", start + 1)
    coprime = ('[controller.robust.pzt]\ndesign = "coprime"\n'
               'feedback_poles = [{ freq_hz = 1500.0, damping = 0.5 }, { freq_hz = 8450.0, damping = 0.3 }]\n'
               'observer_poles = [{ freq_hz = 2000.0, damping = 0.7 }, { freq_hz = 8450.0, damping = 0.5 }]\n'
               'reduced_order = "auto"\nreduction_tolerance = 0.1\n')
    drive = config.loads(text[:start] + coprime + text[end + 1:])
    shipped = build(config.loads(text))
    with recording():
        block, _cp, _info = _pzt_block(drive, shipped.plants, shipped.design.controller.block("vcm_dob"), "fb_error")
    info = block.params["reduction"]
    assert info["states_before"] == 5 and info["states_after"] < info["states_before"]
    assert info["rho"] <= 0.1
    states = sum(len(b.poles()) for b in block.branches if isinstance(b, Branch))
    assert states == info["states_after"]


def test_a_looser_feedforward_tolerance_reduces_the_2dof_feedforward():
    """``feedforward_reduction_tolerance = 0.1``: D R (6 states) is reduced to the fewest whose change
    of the reference response, |dF P z^-d / (1 + L)| with the design's dual loop, stays within it,
    recomputed here from the blocks; the 2DOF still settles within 2 ms and before the feedback."""
    # the 2DOF at the full rate: at fs / R it is not reduced (codegen.design.lowrate_twodof)
    full_rate = example_text().replace("order = 4, decimation = 10 }", "order = 4 }")
    assert full_rate.count("reduction_tolerance = 0.1\n") == 1 and "decimation = 10 }" not in full_rate
    text = full_rate.replace("reduction_tolerance = 0.1\n",
                             "reduction_tolerance = 0.1\nfeedforward_reduction_tolerance = 0.1\n")
    b = build(config.loads(text))
    full = build(config.loads(full_rate.replace('reduced_order = "auto"', 'reduced_order = "full"')))
    info = b.design.robust["reduction"]["vcm_2dof_ff"]
    assert info["states_before"] == 6 and info["states_after"] < 6
    fs, delay = b.drive.sample_rate_hz, b.drive.computation_delay
    w = loop_grid(fs, 6000)
    c = b.design.controller
    pv, pm = _delayed(b.plants.vcm, delay, w), _delayed(b.plants.pzt, delay, w)
    whole = full.design.controller.block("vcm_2dof_ff").response(w)
    change = np.abs((whole - c.block("vcm_2dof_ff").response(w)) * pv /
                    (1.0 + c.block("vcm_dob").response(w) * pv + c.block("pzt_lead").response(w) * pm))
    assert np.max(change) <= 0.1 and np.max(change) == pytest.approx(info["rho"], rel=0.05)
    settle = b.design.robust["linear_settling_s"]
    assert settle["two_dof"] < min(2e-3, settle["feedback"])
