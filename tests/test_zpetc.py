"""The ZPET feed-forward and its one-revolution memory (thesis ch. 3, §5.2), against their own equations.

The invariants of Eq. 21-25 are checked on each path's closed loop as the
state space computes it (python-control), not on the zpk the inverse was
built from, and the memory's behaviour in the compiled ISR on the periodic
scenario.
"""
from __future__ import annotations

import dataclasses
import math

import control as ct
import numpy as np
import pytest

from codegen.design.learning import herrmann_taps, split_taps
from codegen.design.lifting import lifted
from codegen.design.loops import paths_ss
from codegen.design.zpetc import PathLoop, closed_loops, divide_dc_zeros, invert_path, split_zeros
from codegen.lti import Ss, Zpk, zpk_ss
from codegen.spec import ZpetcMethod

W = np.linspace(1e-4, math.pi * 0.9999, 3000)
Z = np.exp(1j * W)


def _feedback_paths(built):
    c = built.design.controller
    return (c.feedback("vcm"), built.plants.vcm), (c.feedback("pzt"), built.plants.pzt)


def _closed_loop_ss(built, actuator: str) -> ct.StateSpace:
    vcm, pzt = _feedback_paths(built)
    dt = 1.0 / built.drive.sample_rate_hz
    delay = built.drive.computation_delay
    lv, lm = paths_ss([vcm], delay), paths_ss([pzt], delay)
    sens = ct.feedback(ct.ss([], [], [], [[1.0]], dt=dt), ct.parallel(lv, lm))
    return ct.series(sens, lv if actuator == "vcm" else lm)


def _inverse(built, actuator: str, method: ZpetcMethod = ZpetcMethod.ZPETC, model_order: int = 0,
             shipped: bool = False):
    """The path's inverse; of the full closed loop unless ``model_order`` says otherwise.  ``shipped``:
    of the loop as the shipped learning sees it (lifted to fs / decimation, with its memory's phase)."""
    spec = dataclasses.replace(built.drive.controller.zpetc, method=method, **{f"{actuator}_model_order": model_order})
    vcm, pzt = _feedback_paths(built)
    loop = closed_loops(vcm, pzt, built.drive.computation_delay)[actuator]
    if shipped and spec.decimation > 1:
        phase = built.design.zpetc["memory_phase"][f"{actuator}_memory"]
        loop = PathLoop(actuator, lifted(loop.sys, spec.decimation, phase=phase), loop.dc_zeros)
    return invert_path(actuator, loop, spec, 0 if actuator == "vcm" else 2)


def _divided(inv) -> Ss:
    """G' of the inverse's loop as a state space: its zeros at z = 1 divided out exactly."""
    loop = inv.closed_loop
    return divide_dc_zeros(loop.sys, loop.dc_zeros, "test") if loop.dc_zeros else loop.sys


def _tracking_from_ss(built, inv) -> np.ndarray:
    """G C z^P with G from the state space (and the split's (z - 2 + 1/z) removed on the PZT path)."""
    sys = _closed_loop_ss(built, inv.actuator)
    g = np.array([complex(np.asarray(sys(z)).ravel()[0]) for z in Z])
    g = g / (Z - 2.0 + 1.0 / Z) ** (inv.dc_zeros // 2)
    return g * inv.causal.at(Z) * Z ** inv.preview


@pytest.mark.parametrize("actuator", ["vcm", "pzt"])
@pytest.mark.parametrize("rate, tol", [("shipped", 2e-9), ("full_rate", 1e-4)])
def test_zpetc_is_zero_phase_with_unit_dc_gain(built, actuator, rate, tol):
    """Eq. 25 and 21-22 on the state-space closed loop, full-order inverse: phase 0 over the whole
    band, DC gain 1, magnitude |B_u|^2 / B_u(1)^2.  On the loops the shipped learning sees (lifted to
    fs / 10) to 2e-9 (measured 1.06e-9 on the PZT path with the reduced VCM feedback, below 1e-9
    with the full one); on the full-rate loops to 1e-4 of the peak: at 54 kHz the loop's Gramians
    resolve its balanced minimal realisation only to eps ||Wc|| ||Wo|| / sigma_1^2 = 1.4e-9, and the
    inverse's zeros at the loop's lightly damped zeros turn that into 1e-5 of the peak (2e-3 rad
    of phase at 0.0057 of it, near Nyquist, on the VCM path)."""
    inv = _inverse(built, actuator, shipped=rate == "shipped")
    h = _tracking_from_ss(built, inv) if rate == "full_rate" else \
        _divided(inv).at(Z) * inv.causal.at(Z) * Z ** inv.preview
    shaping = inv.shaping(Z)
    assert np.max(np.abs(h.imag)) < tol * np.max(shaping)            # zero phase, 0 to Nyquist
    assert np.max(np.abs(h - shaping)) < tol * np.max(shaping)       # |B_u|^2 / B_u(1)^2
    assert abs(h[0] - 1.0) < 1e-4                                    # DC gain 1 (w = 1e-4 rad)
    # and exactly, on the model the inverse was computed from
    exact = inv.model_tracking(Z)
    assert np.max(np.abs(exact.imag)) < 1e-9 * np.max(np.abs(exact))
    np.testing.assert_allclose(exact.real, shaping, rtol=1e-8, atol=1e-12)


def test_the_shipped_paths_and_their_previews(built):
    """Preview = relative degree + number of unacceptable zeros (Eq. 19), not configured.  With the
    reduced VCM feedback (its direct term) the full-rate VCM loop also has a lightly damped zero pair
    near Nyquist, 0.91 at +-168 deg: oscillatory (radius >= 0.9, angle >= 120 deg), not inverted."""
    spec = built.drive.controller.zpetc
    for actuator, preview, n_bad in (("vcm", 6, 4), ("pzt", 5, 3)):
        inv = _inverse(built, actuator)
        d = len(inv.model.poles) - len(inv.model.zeros)       # of G' = G / (z - 2 + z^-1)^(dc / 2)
        assert inv.preview == d + len(inv.unacceptable) == preview
        assert len(inv.unacceptable) == n_bad
        assert all(abs(u) >= 1.0 or (abs(u) >= spec.oscillatory_radius and
                                     abs(math.degrees(np.angle(u))) >= spec.oscillatory_angle_deg)
                   for u in inv.unacceptable)
        assert all(abs(a) < 1.0 for a in inv.acceptable)
        assert np.max(np.abs(inv.causal.poles)) < 1.0             # the inverse is stable
    assert _inverse(built, "pzt").dc_zeros == 2                   # the VCM DOB's two integrators
    # the shipped drive inverts reduced models (vcm_/pzt_model_order) of the loops lifted to its learning
    # rate: the same rule on the model
    blocks = {b.name: b for b in built.design.controller.blocks}
    for actuator in ("vcm", "pzt"):
        order = built.drive.controller.zpetc.model_order(actuator)
        inv = _inverse(built, actuator, model_order=order, shipped=True)
        d = len(inv.model.poles) - len(inv.model.zeros)
        assert inv.preview == d + len(inv.unacceptable) == blocks[f"{actuator}_zpetc"].params["preview_steps"]
        assert blocks[f"{actuator}_zpetc"].params["model_order"] == order


@pytest.mark.parametrize("actuator", ["vcm", "pzt"])
def test_reduced_order_inverse(built, actuator):
    """vcm_/pzt_model_order: the model is a balanced residualisation of G' within its Hankel-singular-
    value bound, with G''s DC gain; Eq. 21-25 hold exactly for it, and on the full loop G C z^P is 1 at DC."""
    order = built.drive.controller.zpetc.model_order(actuator)
    full, inv = _inverse(built, actuator, shipped=True), _inverse(built, actuator, model_order=order, shipped=True)
    assert 0 < order < len(full.model.poles) and len(inv.model.poles) == order
    g = _divided(inv)                                 # G' of the full loop, as a state space
    err = np.max(np.abs(g.at(Z) - inv.model.at(Z)))
    assert err <= inv.reduction["error_bound"] and err == pytest.approx(inv.reduction["error_max"], rel=0.05)
    # eig(Wc Wo) straight from scipy's Lyapunov solutions on the loop's own realisation resolves the
    # singular values to ~1e-4 of the largest: relative on the large ones, absolute on the tail
    hankel = np.sort(_hankel(g))[::-1]
    np.testing.assert_allclose(inv.reduction["hankel_singular_values"][:order + 2], hankel[:order + 2], rtol=1e-3)
    assert inv.reduction["error_bound"] == pytest.approx(2 * np.sum(hankel[order:]), abs=2e-4 * hankel[0])
    exact = inv.model_tracking(Z)
    assert np.max(np.abs(exact.imag)) < 1e-9 * np.max(np.abs(exact))
    np.testing.assert_allclose(exact.real, inv.shaping(Z), rtol=1e-8, atol=1e-12)
    one = np.array([1.0 + 0j])                   # the full loop at DC (its zeros at z = 1 divided out exactly)
    assert abs((g.at(one) * inv.causal.at(one))[0] - 1.0) < 1e-12
    sections = {b.name: len(b.branches[0].poles()) for b in built.design.controller.blocks}
    assert sections[f"{actuator}_zpetc"] == len(inv.causal.poles) < len(full.causal.poles)


def test_balanced_residualisation_keeps_dc_and_its_bound():
    """codegen.balance on a random stable discrete system, before any re-matching: the residualised
    model has the system's DC gain, and its error on the unit circle is within 2 sum(discarded)."""
    from codegen.balance import balance
    rng = np.random.default_rng(7)
    a = rng.normal(size=(10, 10))
    a *= 0.95 / np.max(np.abs(np.linalg.eigvals(a)))
    b, c, d = rng.normal(size=(10, 1)), rng.normal(size=(1, 10)), np.array([[0.3]])

    def at(z, m):
        am, bm, cm, dm = m
        return (cm @ np.linalg.solve(z * np.eye(len(am)) - am, bm) + dm).item()
    bal = balance(a, b, c, d, discrete=True)
    for r in (2, 4, 6):
        red = bal.residualised(r)
        assert at(1.0, red) == pytest.approx(at(1.0, (a, b, c, d)), rel=1e-9)
        err = max(abs(at(z, red) - at(z, (a, b, c, d))) for z in Z[::5])
        assert 0 < err <= bal.bound(r) * (1 + 1e-9)
        assert np.max(np.abs(np.linalg.eigvals(red[0]))) < 1.0


def _hankel(g: Ss) -> np.ndarray:
    """Hankel singular values of a stable discrete state space, from its Gramians (scipy, directly)."""
    import scipy.linalg as sla
    a, b, c = g.a, g.b, g.c
    wc = sla.solve_discrete_lyapunov(a, b @ b.T)
    wo = sla.solve_discrete_lyapunov(a.T, c.T @ c)
    return np.sqrt(np.abs(np.linalg.eigvals(wc @ wo)))


def test_npz_ignore_and_zmetc(built):
    """NPZ-ignore: DC gain 1, G C z^d = B_u(z^-1) / B_u(1); ZMETC: unit magnitude everywhere."""
    for actuator in ("vcm", "pzt"):
        order = built.drive.controller.zpetc.model_order(actuator)
        npz = _inverse(built, actuator, ZpetcMethod.NPZ_IGNORE, order)
        h = npz.model_tracking(Z)
        np.testing.assert_allclose(h, npz.shaping(Z), rtol=1e-7, atol=1e-10)
        assert abs(h[0].real - 1) < 1e-6   # (a phase error of order w at w = 1e-4 rad)
        zm = _inverse(built, actuator, ZpetcMethod.ZMETC, order)
        h = zm.model_tracking(Z)
        np.testing.assert_allclose(np.abs(h), 1.0, rtol=1e-7)
        assert abs(h[0].real - 1) < 1e-6   # (a phase error of order w at w = 1e-4 rad)
        assert np.max(np.abs(zm.causal.poles)) < 1.0


def test_split_of_zeros_on_a_known_loop(built):
    """A loop with one zero outside, one inside near -1 (oscillatory) and one acceptable."""
    spec = built.drive.controller.zpetc
    dt = 1.0 / 54000.0
    g = Zpk.of([-1.5, -0.95, 0.5], [0.2, 0.3, 0.4, 0.6, 0.1], 0.7, dt)
    acc, bad = split_zeros(g.zeros, spec)
    assert sorted(b.real for b in bad) == [-1.5, -0.95] and [a.real for a in acc] == [0.5]
    s = zpk_ss(g)
    inv = invert_path("vcm", PathLoop("vcm", Ss(*(np.asarray(m, float) for m in (s.A, s.B, s.C, s.D)), dt), 0), spec, 0)
    assert inv.preview == 2 + 2
    h = inv.tracking(Z)
    assert abs(inv.tracking(np.array([1.0]))[0] - 1) < 1e-12 and np.max(np.abs(h.imag)) < 1e-12
    b1 = (1 + 1.5) * (1 + 0.95)
    bu = (1 + 1.5 / Z) * (1 + 0.95 / Z)
    np.testing.assert_allclose(h.real, np.abs(bu) ** 2 / b1 ** 2, rtol=1e-10)


def test_herrmann_filters_and_the_split():
    """Zero phase (symmetric taps), unit DC gain, and R (z - 2 + 1/z) = 1 - F exactly."""
    for k, l in ((1, 45), (4, 30)):
        h = herrmann_taps(k, l)
        assert len(h) == 2 * (k + l) - 1
        np.testing.assert_allclose(h, h[::-1], rtol=0, atol=1e-15)
        assert h.sum() == pytest.approx(1.0, abs=1e-13)
        assert abs(np.sum(h * (-1.0) ** np.arange(len(h)))) < 1e-13     # zero at Nyquist
    f, r = split_taps(45)
    rebuilt = np.convolve(r, [1.0, -2.0, 1.0])
    one_minus = -f.copy()
    one_minus[len(f) // 2] += 1.0
    np.testing.assert_allclose(rebuilt, one_minus, atol=1e-13)


def test_learning_converges_on_the_shipped_drive(built):
    z = built.design.zpetc
    assert z["samples_per_revolution"] == 300
    assert z["decimation"] == 10 and z["slots_per_revolution"] == 30 and z["learning_rate_hz"] == 5400.0
    assert z["convergence_factor_max"] < 0.95
    # what each spindle harmonic keeps of its disturbance once converged: (1 - Q) / (1 - Q + k Q Q' H);
    # Q at 1.3 kHz and 5.4 kHz is no longer flat to 1e-5 at 720 Hz, but the 1% of the target holds
    for f, left in z["residual_factor_harmonics"].items():
        if float(f.split()[0]) <= 720.0:
            assert left < 1e-2, f
    assert z["residual_factor_harmonics"]["180 Hz"] < 1e-5
    assert z["memory_bytes"] <= z["ram_budget_bytes"]
    # the reduced models leave their paths within a few degrees of zero phase in the learning band
    assert 0 < z["tracking_phase_deg_max"]["vcm"] < 10 and z["tracking_phase_deg_max"]["pzt"] < 30


def test_memories_are_in_the_isr_and_its_ram(built):
    """Both memories, their reads, the shared error FIR Q Q' and the share FIRs are ops of
    servo_step; the ring buffers are in the state struct and counted in the header."""
    program = built.program
    kinds = {op.name: op.kind for op in program.ops}
    taps = {op.name: len(op.taps) for op in built.network.ops}
    assert kinds["ff_error_fir"] == "section" and taps["ff_error_fir"] == built.design.zpetc["error_filter_taps"]
    rate = built.drive.controller.zpetc.decimation
    for a in ("vcm", "pzt"):
        assert kinds[f"{a}_memory"] == "memory"
        # the read: no filter, only the linear interpolation of the learning at fs / 10 back to the full rate
        assert kinds[f"{a}_memory_read"] == "interp" and taps[f"{a}_memory_read"] == 2
        assert kinds[f"{a}_zpetc_fir"] == "section"
        assert program.op(f"{a}_memory").rate == program.op(f"{a}_zpetc_s1").rate == rate
    half_q = built.design.zpetc["q_filter"]["taps"] // 2
    rings = {m.member: m for m in program.state_members if m.role == "ring"}
    depth = 30 + half_q      # computations: a revolution and half the Q recursion
    assert rings["vcm_memory_r"].depth == 2 * depth and rings["pzt_memory_r"].depth == 2 * depth   # mirrored
    header = built.files["servo.h"]
    assert f"{program.ring_bytes} in ring buffers" in header
    # what the RAM budget was checked against: a bound (the error FIR's phase is the scheduler's)
    assert program.ring_bytes <= built.design.zpetc["memory_bytes"] <= program.ring_bytes + 8 * (rate - 1)
    assert f"vcm_memory_r: {depth} x int32" in header
    assert "vcm_memory_w[" in built.files["servo.c"]   # taps read the mirrored window at constant offsets
    assert "switch (s->phase)" in built.files["servo.c"]


def test_periodic_disturbance_targets(report):
    """Residual <= 1% of feedback alone, 0 mismatches and <= 1 LSB with the memory in the ISR;
    the non-harmonic component is reported apart."""
    s = {r.name: r for r in report.scenarios}["periodic_disturbance"]
    m = s.metrics
    assert s.mismatches == 0
    assert max(v["max"] for v in s.dac_error_lsb.values()) <= 1
    assert m["residual_rms"]["zpet_ff"] <= 0.01 * m["residual_rms"]["feedback"]
    assert m["converged_time_s"]["zpet_ff"] is not None
    assert m["converged_time_s"]["feedback"] is None or \
        m["converged_time_s"]["feedback"] > m["converged_time_s"]["zpet_ff"]
    assert m["non_harmonic_hz"] == [270.0]
    assert set(m["non_harmonic_residual_rms"]) == {"zpet_ff", "feedback"}
    assert all(v > 0 for v in m["non_harmonic_residual_rms"].values())


def test_memories_learn_nothing_before_the_gate(built):
    """learn_after_revolutions: the memories stay 0 for that many revolutions after reset
    (the start-up transient is not periodic), then learn; the counter is in the state."""
    gate = built.drive.controller.zpetc.learn_after_revolutions * 300
    assert gate == 600 and built.program.learn_after == gate
    rng = np.random.default_rng(3)
    n = gate + 400
    inputs = np.stack([rng.integers(-200, 200, n), np.zeros(n, dtype=np.int64)], axis=1).astype(np.int16)
    from codegen import intmodel
    run = intmodel.run(built.program, inputs)
    for a in ("vcm", "pzt"):
        memory = np.asarray(run.signals[f"{a}_memory"])
        assert not memory[:gate].any() and memory[gate:].any()
    counter = intmodel.state_trace(built.program, run)["learn_n"][:, 0]
    assert counter[0] == 1 and counter[gate - 1] == gate and counter[-1] == gate
    assert ("sg_count_to(s->learn_n, (sv_size + s->sv_room <= INT32_C(2047)) "
            "? INT32_C(600) : (-INT32_C(900)))") in built.files["servo.c"]


def test_an_error_beyond_the_learning_window_holds_the_learning_off(built):
    """The supervisor's learning gate (codegen.supervisor): one error code beyond the learning window
    (in the first revolutions, learn_error_fraction of the ADC range) and the memories learn nothing
    for the window's 3 revolutions and the gate's 600 calls after it, holding their values exactly;
    then learning resumes."""
    from codegen import intmodel
    sup = built.program.supervision
    gate, hold = built.program.learn_after, sup.revs * sup.rev
    assert (gate, hold) == (600, 900)
    rng = np.random.default_rng(4)
    n, bad = 4000, gate + 100
    codes = rng.integers(-200, 200, n)
    codes[bad] = sup.learn_code + 1          # one unhealthy call, while the memories learn
    run = intmodel.run(built.program, np.stack([codes, np.zeros(n, dtype=np.int64)], axis=1).astype(np.int16))
    counter = intmodel.state_trace(built.program, run)["learn_n"][:, 0]
    resume = bad + hold + gate + 1           # the first call that learns again
    assert counter[bad - 1] == gate and counter[bad] == -hold and counter[resume - 1] == gate
    frozen = run.status & 0x20 != 0
    assert frozen[:gate].all() and not frozen[gate:bad + 1].any()
    assert frozen[bad + 1:resume].all() and not frozen[resume:].any()
    # the same calls but other errors while held off: the memories cannot tell, until learning resumes
    other = codes.copy()
    other[bad + 1:resume] = rng.integers(-200, 200, resume - bad - 1)
    run2 = intmodel.run(built.program, np.stack([other, np.zeros(n, dtype=np.int64)], axis=1).astype(np.int16))
    for a in ("vcm", "pzt"):
        m1, m2 = (np.asarray(r.signals[f"{a}_memory"]) for r in (run, run2))
        assert np.array_equal(m1[:resume], m2[:resume]) and not np.array_equal(m1, m2)
        # held off, each slot keeps its value of a revolution back (once the first held computation is made)
        rev = sup.rev
        assert np.array_equal(m1[bad + 20:resume], m1[bad + 20 - rev:resume - rev]) and m1[bad + 20:resume].any()


@pytest.mark.parametrize("rate", ["shipped", "full_rate"])
@pytest.mark.parametrize("actuator", ["vcm", "pzt"])
def test_the_memory_read_is_the_inverse_applied_ahead(tmp_path, actuator, rate):
    """End to end through the float network, the phase bookkeeping (preview, the FIRs' centring, the
    memory's lag and read delay, and at fs / R the memory's phase, its source a period late and the
    interpolation): with a spindle-harmonic error and the memory learning from a late gate (the
    inverses' slow poles settled), the reads of the first learned revolution are exactly (shipped, and
    with the learning at the full rate)
    k S C Q Q' e at the phase P learning samples ahead, the FIRs zero phase, times what the hold and
    the interpolation do to the harmonic (to 1e-3; one learning sample off is 0.2 at the first
    harmonic, one call 2e-2)."""
    from codegen import config
    from codegen.design.learning import _response
    from codegen.floatmodel import run_float
    from codegen.pipeline import build
    from conftest import example_text, full_rate_text
    text = (example_text() if rate == "shipped" else full_rate_text())
    b = build(config.loads(text.replace("learn_after_revolutions = 2", "learn_after_revolutions = 60"), "gated.toml"))
    spec = b.drive.controller.zpetc
    n_rev, rate, gate = spec.samples_per_revolution, spec.decimation, 60 * 300
    blocks = {blk.name: blk for blk in b.design.controller.blocks}
    memory = next(m for m in b.design.controller.memories if m.name == f"{actuator}_memory")
    assert memory.rate == rate
    first = gate + (memory.phase - gate) % rate          # the memory's first learning call
    # reads of slots of the first pass whose Q recursion still reads zeros (and of the slot before)
    window = np.arange(first + (memory.read_delay + 2) * rate, first + (memory.read_delay + memory.period
                                                                        - memory.half_q) * rate)
    n = int(window[-1]) + 1
    t = np.arange(n)
    worst = 0.0
    for harmonic in (1, 3, 8):
        w = 2 * math.pi * harmonic / n_rev
        codes = np.round(2000 * np.cos(w * t + 0.3)).astype(np.int16)      # the reads stay inside the clamp
        values: dict[str, np.ndarray] = {}
        run_float(b.network, np.stack([codes, np.zeros(n, np.int16)], axis=1), b.drive.fixed_point.rounding, values)
        zeta = np.exp(1j * w * rate)                 # the harmonic at the learning rate
        zpetc = blocks[f"{actuator}_zpetc"]
        gain = (spec.learning_gain * zpetc.branches[0].at(np.array([zeta]))[0]
                * _response(np.array(zpetc.prefilter), zeta) * _response(np.array(blocks["ff_error"].prefilter), zeta)
                * zeta ** zpetc.params["preview_steps"])
        # held from the memory's phase, then interpolated: sum_q e^-jwq ((q + 1) + (R - 1 - q) zeta^-1) / R^2
        q = np.arange(rate)
        gain *= np.exp(-1j * w * memory.phase) * np.sum(np.exp(-1j * w * q) * ((q + 1) + (rate - 1 - q) / zeta)) / rate ** 2
        basis = (2000 / 2 ** (b.drive.adc.bits - 1)) * np.exp(1j * (w * window + 0.3))
        # the read's component at the harmonic, least squares (the input's rounding, amplified by the
        # PZT inverse, averages out), beside the interpolation's images at j fs / R +- f
        images = [np.exp(1j * (2 * math.pi * j / rate + sign * w) * window) for j in range(1, rate // 2 + 1)
                  for sign in (1, -1)]
        columns = [basis.real, -basis.imag] + [c for x in images for c in (x.real, x.imag)]
        re, im = np.linalg.lstsq(np.stack(columns, axis=1), values[memory.read][window], rcond=None)[0][:2]
        worst = max(worst, abs((re + 1j * im) / gain - 1.0))
    assert worst < 1e-3, worst


def test_the_full_rate_learning_is_bit_exact_in_the_isr(tmp_path):
    """decimation = 1 (the learning at 54 kHz, no low-rate op): the C ISR against the integer model on the
    periodic scenario's closed loop, outputs and the whole state after every sample."""
    from codegen import config, intmodel
    from codegen.harness.build import build_harness
    from codegen.harness.loop import replay_states, run_closed_loop
    from codegen.pipeline import build
    from codegen.verify.scenarios import sample
    from conftest import full_rate_text
    b = build(config.loads(full_rate_text(), "full_rate.toml"))
    assert b.network.rate == 1 and b.design.zpetc["decimation"] == 1
    assert b.program.op("vcm_memory_read").kind == "section" and "switch" not in b.files["servo.c"]
    h = build_harness(b.files, b.drive.prefix, tmp_path)
    scenario = next(s for s in b.drive.scenarios if s.name == "periodic_disturbance")
    sig = sample(dataclasses.replace(scenario, duration_s=0.05), b.drive.sample_rate_hz)
    rec = run_closed_loop(h, b.drive, b.plants.vcm, b.plants.pzt, sig)
    model = intmodel.run(b.program, rec.isr_in)
    assert np.array_equal(model.outputs, rec.isr_out)
    assert np.any(model.signals["vcm_memory"])       # it learned
    for start, out, states in replay_states(h, b.program, rec.isr_in):
        expected = intmodel.state_trace(b.program, model, start, start + len(out))
        for member, values in expected.items():
            assert np.array_equal(values, states[member]), member
