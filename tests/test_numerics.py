"""Numerics (issue [1/4]): the design does not depend on rounding.

The coefficients move by little when the plants move by a few ulps; every
threshold the design chooses at is recorded and refused when too close; the
exact steps (the DOB's integrator split, the division of the PZT path's zeros at
z = 1, the section polynomials) hold as identities; a coefficient's rounding
depends on its roots, not on how a BLAS orders a sum.
"""
from __future__ import annotations

import json
import math
from fractions import Fraction

import numpy as np
import pytest

from codegen import config
from codegen.design.dob import _taylor_at_one, split_integrators
from codegen.errors import DesignError
from codegen.fixedpoint.network import _cascade
from codegen.fixedpoint.quantize import _qround_scaled
from codegen.lti import Ss, Zpk, section_groups, zpk_ss
from codegen.numerics import decide, recording
from codegen.numerics.decisions import Decision, DecisionLog
from codegen.numerics.perturb import ULPS, perturbed_drive
from codegen.numerics.sensitivity import Numerics, measure
from codegen.pipeline import checked_build, numerics

Z = np.exp(1j * np.linspace(1e-3, math.pi * 0.999, 500))


@pytest.fixture(scope="module")
def shipped_numerics(built):
    return numerics(built)


def test_the_shipped_design_is_well_conditioned(shipped_numerics):
    """Target of issue [1/4] item 4: every block coefficient moves by at most 1e-10 (relative to its
    polynomial) when the plants move by 4 ulps, every design decision is at least 1e3 times its
    measured error from its threshold, and no decision flips."""
    n = shipped_numerics
    assert n.ulps == ULPS and n.perturbations >= 3
    assert 0 < n.max_coefficient_sensitivity <= 1e-10
    assert not n.flipped
    assert len(n.decisions) > 100
    assert n.closest.margin >= 1e3
    n.check()


def test_design_json_reports_the_numerics(tmp_path, built):
    from codegen.cli import main
    out = tmp_path / "design.json"
    assert main(["design", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())["numerics"]
    assert doc["max_coefficient_sensitivity"] <= 1e-10
    assert doc["closest_decision"]["margin"] >= 1e3
    for d in doc["decisions"]:
        assert set(d) >= {"what", "value", "threshold", "margin"}
    assert doc["closest_rounding"]["distance_lsb"] <= 0.5


def test_the_numerics_stage_in_worker_processes_gives_the_serial_figures(pid_drive, pid_built):
    """``checked_build`` (the CLI's path) forks the perturbed designs off: the same C and the same
    numerics, figure for figure, as the build and the stage run one after the other here."""
    b, n = checked_build(pid_drive)
    assert b.files == pid_built.files
    assert n == numerics(pid_built)


def test_an_error_in_a_worker_reaches_the_user_as_the_same_one_line():
    import pickle
    from codegen.errors import NO_VALUE, ConfigError
    for err in (DesignError("controller.x", "too close"), ConfigError("plants.vcm.a", [1.0, 2.0], "bad"),
                ConfigError("plants.vcm", NO_VALUE, "missing")):
        back = pickle.loads(pickle.dumps(err))
        assert type(back) is type(err) and str(back) == str(err) and back.field == err.field
    assert str(pickle.loads(pickle.dumps(ConfigError("plants.vcm", NO_VALUE, "missing")))) == "plants.vcm: missing"


def test_a_perturbed_drive_moves_every_plant_number_by_at_most_a_few_ulps(drive):
    other = perturbed_drive(drive, 1)
    for a in ("vcm", "pzt"):
        for x, y in zip(drive.plants[a].model.den + drive.plants[a].model.num,
                        other.plants[a].model.den + other.plants[a].model.num):
            assert abs(y - x) <= (ULPS + 1) * np.finfo(float).eps * abs(x)     # (and its rounding)
    assert other != drive and perturbed_drive(drive, 1) == other    # seeded


def test_a_decision_within_its_margin_is_refused_naming_the_field():
    with recording() as log:
        assert decide("a comfortable one", "controller.x", 0.5, 1.0, above=False)
        with pytest.raises(DesignError, match=r"^controller\.y: a close one: the value 1\.0000000000000002 .*"
                                              r"threshold 1"):
            decide("a close one", "controller.y", 1.0 + 2.2e-16, 1.0)
    assert [d.what for d in log.items] == ["a comfortable one", "a close one"]


def test_the_numerics_check_refuses_a_decision_its_measured_error_could_flip(drive):
    """A decision 1e-9 from its threshold passes the floor but not a measured error of 1e-11, and one
    that a perturbed run takes differently is refused as flipped."""
    log = DecisionLog([Decision("margin", "controller.zpetc.learning_gain", 0.95 - 1e-9, 0.95, 1.0)])
    moved = DecisionLog([Decision("margin", "controller.zpetc.learning_gain", 0.95 - 1e-9 + 1e-11, 0.95, 1.0)])
    n = measure(_net(), log, [(_net(), moved)])
    assert 90 < n.closest.margin < 110
    with pytest.raises(DesignError, match=r"controller\.zpetc\.learning_gain: margin: .* times its numerical error"):
        n.check()
    flipped = measure(_net(), log, [(_net(), DecisionLog())])
    with pytest.raises(DesignError, match="taken differently when the plant moves"):
        flipped.check()


def _net():
    from codegen.fixedpoint.network import Network
    return Network(ops=(), fs_hz=1.0, adc_bits=14, dac_bits={"vcm": 14, "pzt": 14})


def test_the_integrator_split_is_exact():
    """H0 (z/(z-1))^k = sum r_m / (z - 1)^m + rest on the unit circle, the rest with H0's poles, for
    poles as close to z = 1 as the DOB term's (0.9875)."""
    h0 = Zpk.of([0.99 + 0.015j, 0.99 - 0.015j, -1.0, -1.0, 0.97], [0.9875, 0.96 + 0.07j, 0.96 - 0.07j, 0.5, -0.27],
                2.3, 1e-5)
    for k in (1, 2, 3):
        residues, rest = split_integrators(h0, k)
        got = sum(r / (Z - 1) ** m for m, r in enumerate(residues, start=1)) + rest.at(Z)
        want = h0.at(Z) * (Z / (Z - 1)) ** k
        assert np.max(np.abs(got - want)) < 1e-13 * np.max(np.abs(want))
        assert sorted(np.abs(rest.p)) == sorted(np.abs(h0.p))


def test_taylor_coefficients_at_one_from_the_roots():
    g = Zpk.of([0.5, -0.9], [0.99, 0.3 + 0.4j, 0.3 - 0.4j], 1.7, 1e-4)
    h = _taylor_at_one(g, 4)
    t = 1e-3 * np.exp(2j * math.pi * np.arange(64) / 64)      # Cauchy's formula on a small circle
    values = g.at(1 + t)
    for n, c in enumerate(h):
        assert c == pytest.approx(np.real(np.mean(values / t ** n)), rel=1e-9)


def test_close_real_roots_share_a_section():
    """Two real zeros 1.2e-6 apart (the DOB term's, near z = 0) are each found to eps / 1.2e-6 only,
    their sum and product to eps: they are kept in one section."""
    g = Zpk.of([4.8e-7, -6.8e-7, 0.3], [1.65e-6, -0.025, 0.031, 0.5], 2.0, 1e-5)
    groups = section_groups(g)
    holding = [zs for _ps, zs in groups if any(abs(z) < 1e-5 for z in zs)]
    assert len(holding) == 1 and len(holding[0]) == 2


def test_a_section_coefficient_is_rounded_from_its_roots_not_from_an_order_of_operations():
    """Issue [1/4] item 3, on a constructed case: a section whose coefficient b2 = g z1 z2 lies 1e-7
    LSB from a rounding boundary.  Two float orders of the same product (what two BLAS kernels do
    to a dot product) put it on either side; the network's coefficients come from the roots in
    40-digit arithmetic, and quantisation rounds that value once: the exactly rounded product of
    the inputs (rounding its float first would round twice)."""
    e = 30                                   # the coefficient's exponent: C = round(c 2^e)
    z1, z2 = 0.6180339887498949, 0.7236067977499789

    def rounded(v: float) -> int:
        return math.floor(v + 0.5)
    for j in range(2000):                    # a gain putting g z1 z2 2^e within an ulp of k + 1/2
        target = Fraction(300000000) + Fraction(1, 2) + Fraction(j - 1000, 10 ** 10)
        g = float(target / (Fraction(z1) * Fraction(z2) * 2 ** e))
        orders = {rounded(((g * z1) * z2) * 2.0 ** e), rounded((g * (z1 * z2)) * 2.0 ** e)}
        if len(orders) == 2:                 # the two orders round apart
            break
    else:
        pytest.fail("no gain makes the two orders round apart")
    exact = Fraction(g) * Fraction(z1) * Fraction(z2) * 2 ** e
    (section,) = _cascade(Zpk.of([z1, z2], [0.1 + 0.2j, 0.1 - 0.2j], g, 1e-5), "constructed", 1.0)
    assert section.b[2] == float(Fraction(g) * Fraction(z1) * Fraction(z2))     # the product, rounded once
    # quantised from the 40-digit product: the exactly rounded value, whatever the order of operations
    assert _qround_scaled(section.b[2], section.exact_b[2], e) == math.floor(exact + Fraction(1, 2))


def test_the_dc_zeros_are_divided_out_exactly(built):
    """The PZT path's two zeros at z = 1 are divided out on the state space, the result equal to
    G z / (z - 1)^2 on the unit circle."""
    from codegen.design.zpetc import closed_loops, divide_dc_zeros
    c = built.design.controller
    loop = closed_loops((c.feedback("vcm"), built.plants.vcm), (c.feedback("pzt"), built.plants.pzt),
                        built.drive.computation_delay)["pzt"]
    assert loop.dc_zeros == 2
    g2 = divide_dc_zeros(loop.sys, 2, "pzt")
    want = loop.sys.at(Z) * Z / (Z - 1) ** 2
    assert np.max(np.abs(g2.at(Z) - want)) < 1e-9 * np.max(np.abs(want))
    assert np.isfinite(g2.dc_gain()) and g2.dc_gain() != 0.0


def test_zpk_state_spaces_are_the_zpk():
    g = Zpk.of([-1.0, -1.0, 0.5 + 0.5j, 0.5 - 0.5j, 0.0], [0.99, 0.99, 0.9 + 0.05j, 0.9 - 0.05j, 0.3, 1e-6], 3.0, 1e-5)
    s = zpk_ss(g)
    got = np.array([complex(np.asarray(s(z)).ravel()[0]) for z in Z])
    assert np.max(np.abs(got - g.at(Z))) < 1e-12 * np.max(np.abs(g.at(Z)))


@pytest.mark.parametrize("which", ["full_rate", "pid"])
def test_the_same_config_gives_the_same_c_under_two_kernels(tmp_path, which):
    """The full-rate learning (models of 12 and 8 states of the 54 kHz loops, conftest.full_rate_text) is
    the worst-conditioned design servogen has a test for: its ZPETC coefficients move by LSBs when the
    plants move by 4 ulps.  Its route is deterministic all the same (no BLAS or LAPACK reaches a
    coefficient), so the same config gives the same C under two OpenBLAS kernels, as the PID baseline
    does (issue [1/4] item 3; ``make kernels`` runs every kernel on the shipped drive)."""
    import conftest
    from codegen.numerics.kernels import NUMPY_DISPATCH, _generate, _runs, _supported
    path = tmp_path / f"{which}.toml"
    path.write_text(conftest.full_rate_text() if which == "full_rate" else conftest.pid_text(), encoding="utf-8")
    kernels = [k for k in ("Prescott", "Sandybridge", "Haswell") if _runs(k)][:2]
    if len(kernels) < 2:
        pytest.skip(f"numpy runs on fewer than two OpenBLAS kernels here ({kernels})")
    got = [_generate(str(path), k, "1", tmp_path / k) for k in kernels]
    if _supported(NUMPY_DISPATCH[0]):      # and numpy's dispatch reduced: its complex multiply without FMA
        got.append(_generate(str(path), None, "1", tmp_path / "numpy", NUMPY_DISPATCH[0]))
        kernels.append(f"numpy without {_supported(NUMPY_DISPATCH[0])}")
    for files, error in got:
        assert not error and set(files) == {"servo.c", "servo.h"}
    for k, (files, _error) in zip(kernels[1:], got[1:]):
        assert files == got[0][0], f"the {which} C differs between {kernels[0]} and {k}"
