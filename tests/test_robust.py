"""The robust design of thesis ch. 2 and §4, checked against its own equations.

Every check evaluates the factors and the realised blocks independently of
the code path that produced the reported figure (frequency responses of the
state-space factors against the zpk/pole-residue branches the ISR runs, a
closed loop assembled here by hand against the one the design analysed).
"""
from __future__ import annotations

import dataclasses
import math

import control as ct
import numpy as np
import pytest

from codegen import config
from codegen.design.coprime import delayed_plant
from codegen.design.dob import youla_response
from codegen.design.model import Controller
from codegen.design.robust import dominant_mode, perturbed_plant
from codegen.design.robustdual import factor_actuator
from codegen.errors import DesignError
from codegen.pipeline import build
from conftest import example_text, full_order_text


@pytest.fixture(scope="module")
def vcm_factors(built):
    return factor_actuator(built.drive, built.plants.vcm, built.drive.controller.robust.vcm, "vcm")


@pytest.fixture(scope="module")
def full_order():
    """The shipped drive with the VCM controller as Eq. 5 gives it (no order reduction)."""
    return build(config.loads(full_order_text()))


def _unit_circle(fs: float, lo_hz: float = 0.1, points: int = 3000) -> np.ndarray:
    f = np.geomspace(lo_hz, 0.999 * fs / 2, points)
    return np.exp(2j * math.pi * f / fs)


def test_bezout_identity_over_frequency(built, vcm_factors):
    """X N + Y D = 1 and P = N / D (Eq. 4-7) on 3000 points from 0.1 Hz to Nyquist."""
    cp, _q = vcm_factors
    z = _unit_circle(built.drive.sample_rate_hz)
    bezout = cp.x.at(z) * cp.n.at(z) + cp.y.at(z) * cp.d.at(z)
    assert np.max(np.abs(bezout - 1.0)) < 1e-9
    plant = delayed_plant(built.plants.vcm, built.drive.computation_delay)
    p = plant.at(z)
    assert np.max(np.abs(cp.n.at(z) / cp.d.at(z) - p) / np.abs(p)) < 1e-8
    # N = N_mp N_r with N_mp stable and minimum phase, N_r(1) = 1.  N's zeros come
    # from a pencil (the ZOH sampling zeros rest on Markov parameters 1e-9 of the
    # state scale): good to 1e-7 typically, 1e-5 near Nyquist.
    n_mp = cp.n_mp()
    split = np.abs(n_mp.at(z) * cp.nr_at(z) - cp.n.at(z)) / np.abs(cp.n.at(z))
    assert np.median(split) < 1e-6 and np.max(split) < 2e-5
    assert np.all(np.abs(n_mp.z) < 1) and np.all(np.abs(n_mp.p) < 1)
    assert cp.nr_at(np.array([1.0]))[0] == pytest.approx(1.0, abs=1e-12)
    # The VCM's ZOH sampling zero outside the unit circle is in N_r, not inverted.
    assert len(cp.zeros_outside) >= 1


def test_dob_block_is_eq5(full_order, vcm_factors):
    """The realised VCM controller at full order (pole-residue central part, zpk rest and the
    integrator chain the ISR runs) is Eq. 5, C = X/Y + g / (N_mp Y (1 - g N_r)),
    and the Youla form (X + Q D) / (Y - Q N) with Q = Y g / N_mp."""
    built = full_order
    cp, q = vcm_factors
    block = built.design.controller.block("vcm_dob")
    z = _unit_circle(built.drive.sample_rate_hz, lo_hz=1.0)
    eq5 = (cp.x.at(z) / cp.y.at(z)
           + q.at(z) / (cp.n_mp().at(z) * cp.y.at(z) * (1.0 - q.at(z) * cp.nr_at(z))))
    err = np.abs(block.at(z) - eq5) / np.abs(eq5)
    f = np.angle(z) * built.drive.sample_rate_hz / (2 * math.pi)
    # Below 10 Hz the double integrator dominates and its residues carry the
    # split's error (1e-6); above, the branches reproduce Eq. 5 to 1e-7.
    assert np.max(err) < 1e-5 and np.max(err[f > 10.0]) < 1e-7
    # The Youla form needs N / N_mp = N_r exactly, and 1 - g N_r ~ (w T)^2 cancels
    # at low frequency: compare it where that cancellation is mild.
    hi = f > 200.0
    youla = youla_response(cp, q, z[hi])
    assert np.max(np.abs(youla - eq5[hi]) / np.abs(eq5[hi])) < 1e-4
    # Two zeros of 1 - g N_r at z = 1 are two exact integrators.
    assert block.integrators == q.zeros_at_dc == 2
    # g(1) = 1; evaluating a(1) = (1 - p)^5 = 1.2e-4 from coefficients near 10
    # cancels 5 decades, so the evaluation itself is good to 1e-11.
    assert q.at(np.array([1.0]))[0] == pytest.approx(1.0, abs=1e-10)


def test_sensitivity_is_d_y_one_minus_g_nr(full_order, vcm_factors):
    """S = 1 / (1 + C P) = D Y (1 - g N_r) (Eq. 6, 13) at full order, and |S| falls 40 dB per
    decade at low frequency (two zeros at DC)."""
    built = full_order
    cp, q = vcm_factors
    fs = built.drive.sample_rate_hz
    z = _unit_circle(fs, lo_hz=1.0)
    plant = delayed_plant(built.plants.vcm, built.drive.computation_delay)
    s_loop = 1.0 / (1.0 + built.design.controller.block("vcm_dob").at(z) * plant.at(z))
    s_eq = cp.d.at(z) * cp.y.at(z) * (1.0 - q.at(z) * cp.nr_at(z))
    assert np.max(np.abs(s_loop - s_eq) / np.abs(s_eq)) < 1e-5
    lo = np.exp(2j * math.pi * np.array([1.0, 10.0]) / fs)
    s_lo = np.abs(cp.d.at(lo) * cp.y.at(lo) * (1.0 - q.at(lo) * cp.nr_at(lo)))
    assert 20 * math.log10(s_lo[1] / s_lo[0]) == pytest.approx(40.0, abs=0.5)


def _closed_loop_poles(paths, delay: int) -> np.ndarray:
    """Eigenvalues of the feedback loop assembled by hand: plant states, delay
    register and controller states in one A matrix (e = -y, u = C e)."""
    blocks = []
    for block, plant in paths:
        c = block.ss()
        blocks.append((np.asarray(c.A), np.asarray(c.B), np.asarray(c.C), np.asarray(c.D), plant))
    sizes = [(b[0].shape[0], b[4].ad.shape[0]) for b in blocks]
    n = sum(nc + npl + delay for nc, npl in sizes)
    a = np.zeros((n, n))
    # y = sum_i Cp_i xp_i (the plants are strictly proper after the delay register).
    offsets = []
    k = 0
    for (nc, npl) in sizes:
        offsets.append((k, k + nc, k + nc + npl))   # controller, plant, delay register
        k += nc + npl + delay
    y_row = np.zeros(n)
    for (ac, bc, cc, dc, plant), (oc, op, od) in zip(blocks, offsets):
        y_row[op:op + plant.ad.shape[0]] += plant.cd[0]
        y_row[od + delay - 1] += plant.dd[0, 0]
    for (ac, bc, cc, dc, plant), (oc, op, od), (nc, npl) in zip(blocks, offsets, sizes):
        a[oc:oc + nc, oc:oc + nc] += ac
        a[oc:oc + nc, :] += -np.outer(bc[:, 0], y_row)
        a[op:op + npl, op:op + npl] = plant.ad
        a[op:op + npl, od + delay - 1] = plant.bd[:, 0]
        # delay register: r0+ = u = Cc xc - Dc y;  r_j+ = r_{j-1}
        a[od, oc:oc + nc] += cc[0]
        a[od, :] += -dc[0, 0] * y_row
        for j in range(1, delay):
            a[od + j, od + j - 1] = 1.0
    return np.linalg.eigvals(a)


def test_internal_stability_of_every_loop(built):
    """Every state of the interconnection (both plants, the delay registers and
    every controller block, the 2DOF blocks included) decays: all closed-loop
    maps are stable, not only reference to output.  The hand-built A matrix
    agrees with the loop the design analysed."""
    d, drive = built.design, built.drive
    c = d.controller
    vcm, pzt = (c.block("vcm_dob"), built.plants.vcm), (c.block("pzt_lead"), built.plants.pzt)
    delay = drive.computation_delay
    for paths in ([vcm], [vcm, pzt]):
        poles = _closed_loop_poles(paths, delay)
        assert np.max(np.abs(poles)) < 1.0
    assert np.max(np.abs(_closed_loop_poles([vcm, pzt], delay))) == pytest.approx(
        d.loops["dual"].max_closed_loop_pole, abs=1e-9)
    # The open-loop 2DOF blocks (model and feed-forward) are stable filters.
    for name in ("vcm_2dof_model", "vcm_2dof_ff"):
        assert np.max(np.abs(c.block(name).ss().poles())) < 1.0
    # The whole controller with both plants, by python-control's interconnect:
    # inputs target, reference and both input disturbances, every state stable.
    # (the ZPET feed-forward is outside the loop: its memory is read a revolution late; the blocks at
    # the learning's rate are left out: the 2DOF's, open-loop filters of the reference, are checked
    # above at their own rate)
    source = c.feedback("vcm").input.replace("vcm_in", "fb_error")
    fb_only = Controller(tuple(dataclasses.replace(b, input=source) if b.output in ("vcm", "pzt") and b.input.endswith("_in")
                               else b for b in c.blocks if b.fs_hz == drive.sample_rate_hz),
                         tuple((n, p) for n, p in c.sums if not n.endswith(("_zpetc", "_in"))))
    k = fb_only.mimo_ss()
    plants = [ct.ss(p.ad, p.bd, p.cd, p.dd, dt=1 / drive.sample_rate_hz) for p in (built.plants.vcm, built.plants.pzt)]
    z1 = ct.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], dt=1 / drive.sample_rate_hz)
    k.input_labels, k.output_labels = ["e", "r"], ["cv", "cp"]
    parts = [k,
             ct.ss(z1.A, z1.B, z1.C, z1.D, dt=z1.dt, inputs=["cv"], outputs=["qv"], name="dv"),
             ct.ss(z1.A, z1.B, z1.C, z1.D, dt=z1.dt, inputs=["cp"], outputs=["qp"], name="dp"),
             ct.summing_junction(["qv", "dist_v"], "uv", dt=z1.dt),
             ct.summing_junction(["qp", "dist_p"], "up", dt=z1.dt),
             ct.ss(*(np.asarray(m) for m in (plants[0].A, plants[0].B, plants[0].C, plants[0].D)), dt=z1.dt,
                   inputs=["uv"], outputs=["yv"], name="pv"),
             ct.ss(*(np.asarray(m) for m in (plants[1].A, plants[1].B, plants[1].C, plants[1].D)), dt=z1.dt,
                   inputs=["up"], outputs=["yp"], name="pp"),
             ct.summing_junction(["target", "-yv", "-yp"], "e", dt=z1.dt)]
    loop = ct.interconnect(parts, inplist=["target", "r", "dist_v", "dist_p"], outlist=["e", "uv", "up"],
                           dt=z1.dt, check_unused=False)
    assert np.max(np.abs(np.linalg.eigvals(np.asarray(loop.A)))) < 1.0


def test_every_ks_perturbed_loop_is_stable(built):
    """The sweep of Eq. 8-10 redone here: Ks of the dominant mode scaled over
    [0.8, 1.2], each perturbed ZOH plant in the hand-built loop."""
    drive, d = built.drive, built.design
    spec = drive.controller.robust.robustness
    c = d.controller
    pole = dominant_mode(built.plants.vcm, spec.dominant_mode_hz)
    unit = drive.plants.vcm.output_unit_m
    worst = 0.0
    for s in np.linspace(spec.ks_scale[0], spec.ks_scale[1], 21):
        pert = perturbed_plant(built.plants.vcm, pole, float(s), unit)
        # The perturbation is the spring constant only: w0^2 scales by s, 2 zeta w0 does not.
        top = max((p for p in pert.poles if p.imag > 0), key=lambda p: -abs(p - pole))
        assert abs(top) ** 2 == pytest.approx(s * abs(pole) ** 2, rel=1e-9)
        assert -2 * top.real == pytest.approx(-2 * pole.real, rel=1e-9)
        for paths in ([(c.block("vcm_dob"), pert)], [(c.block("vcm_dob"), pert), (c.block("pzt_lead"), built.plants.pzt)]):
            worst = max(worst, float(np.max(np.abs(_closed_loop_poles(paths, drive.computation_delay)))))
    assert worst < 1.0
    assert d.robust["all_stable"] and d.robust["max_closed_loop_pole"] == pytest.approx(worst, abs=2e-3)
    assert 0 < d.robust["hinf_Ein_g"] < 1.0


def test_targets_of_the_shipped_drive(built):
    d = built.design
    assert d.sensitivity_db_at_100_rad_s <= -60.0
    for name in ("vcm", "pzt", "dual"):
        m = d.loops[name]
        assert m.closed_loop_stable
        assert m.gain_margin_db >= 6.0 and all(abs(pm) >= 30.0 for pm in m.phase_margins_deg), name
    assert d.robust["disturbance_norm"] < d.robust["disturbance_eps"]
    # The 2DOF feed-forward takes the verify step (10% of the ADC full scale) unsaturated.
    assert d.robust["two_dof"]["max_unsaturated_step_m"] > 0.1 * built.drive.adc.full_scale_m


def test_a_pzt_designed_alone_by_coprime_factorisation_breaks_the_dual_loop(tmp_path):
    """Why the shipped PZT path is a lead shaped on the dual loop: an observer-based
    PZT controller designed on the PZT alone leaves Cv Pv + Cm Pm unstable."""
    text = example_text()
    start = text.index("[controller.robust.pzt]")
    end = text.index("\n[", start + 1)
    coprime = ('[controller.robust.pzt]\ndesign = "coprime"\n'
               'feedback_poles = [{ freq_hz = 1500.0, damping = 0.5 }, { freq_hz = 8450.0, damping = 0.3 }]\n'
               'observer_poles = [{ freq_hz = 2000.0, damping = 0.7 }, { freq_hz = 8450.0, damping = 0.5 }]\n')
    path = tmp_path / "coprime_pzt.toml"
    path.write_text(text[:start] + coprime + text[end + 1:], encoding="utf-8")
    with pytest.raises(DesignError, match=r"the dual loop is unstable in closed loop \(pole at \|z\| = 1\.0"):
        build(config.load(path))
