"""The ISR's supervisor (codegen/supervisor.py, README "The supervisor"): recovery after a focus
loss, the learning gate, out.status and servo_reset, in the C and in the integer model."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from codegen import intmodel
from codegen.harness.build import build_harness
from codegen.harness.loop import replay_final_state, replay_status, reset_state, run_closed_loop
from codegen.supervisor_lowering import STATUS_BITS
from codegen.verify.metrics import MetricInput, saturation
from codegen.verify.run import _compare
from codegen.verify.scenarios import sample
from helpers import bit_exact, dual_loop_radius, error_inputs, never_forgetting, unsupervised, without_hold

BIT = {name: bit for name, bit, _ in STATUS_BITS}


def test_recovery_enters_and_leaves_as_specified(built, harness):
    """A rail for enter - 1 calls is not a focus loss; for enter calls it is, from that call on:
    both DAC codes 0, the feedback state zeroed, status RECOVERY; back to servo after leave calls
    within the exit window, from zero state."""
    sup = built.program.supervision
    hi = sup.hi
    codes = np.concatenate([np.full(300, 100), np.full(sup.enter - 1, hi), np.full(300, 100),
                            np.full(sup.enter + 200, hi), np.full(sup.leave - 1, 100), [sup.exit_code + 1],
                            np.full(sup.leave + 300, 100)])
    model = bit_exact(built, harness, error_inputs(codes))
    rec = model.supervisor.recovering
    second = 300 + sup.enter - 1 + 300
    assert not rec[:second + sup.enter - 1].any()
    assert rec[second + sup.enter - 1]           # the enter-th call at the rail
    left = np.flatnonzero(rec)[-1] + 1
    first_in_range = second + sup.enter + 200 + sup.leave     # after the one call outside the window
    assert left == first_in_range + sup.leave - 1          # leave calls in a row, the last one servoes
    # the PZT's code 0 in recovery; the VCM's the brake's (tests/test_brake.py), here 0 but where the error steps
    assert not model.outputs[rec, 1].any() and model.outputs[~rec].any()
    assert np.array_equal(model.outputs[rec, 0], model.supervisor.brake[rec])
    assert np.count_nonzero(model.outputs[rec, 0]) == 2          # out to the one call outside the window, and back
    assert np.array_equal(model.status & BIT["RECOVERY"] != 0, rec)
    states = intmodel.state_trace(built.program, model)
    assert built.program.reset_signals
    for name in built.program.reset_signals:
        member = f"{name}_h" if f"{name}_h" in states else name
        assert not states[member][rec].any(), member


def test_without_the_supervisor_the_robust_servo_never_recovers(built, cache_dir):
    """The saturation scenario without the supervisor: with the error beyond the ADC range the loop
    is blind, and the type-2 robust servo limit-cycles between the rails (issue 14's finding)."""
    b = unsupervised(built)
    h = build_harness(b.files, b.drive.prefix, cache_dir)
    scenario = next(s for s in b.drive.scenarios if s.name == "saturation")
    sig = sample(scenario, b.drive.sample_rate_hz)
    rec = run_closed_loop(h, b.drive, b.plants.vcm, b.plants.pzt, sig)
    metrics = saturation(MetricInput(b.drive, scenario, sig, rec, np.zeros((sig.n, 2))))
    assert metrics["recovery_time_s"] is None and metrics["vcm_saturated_fraction"] > 0.5
    assert "recovery_mode_fraction" not in metrics


def test_status_bits(built, harness):
    """ADC_CLIPPED at a rail, INPUT_RANGE for codes beyond the ADC's 14 bits (clamped, never
    overflowing: the sanitizer tests feed +-32767 too), a DAC code at its rail with the command
    beyond it, LEARNING_FROZEN until the gate: the C's out.status equals the model's."""
    sup = built.program.supervision
    rng = np.random.default_rng(5)
    codes = np.concatenate([rng.integers(-300, 300, 700), [sup.hi, 9000, -9000, sup.lo, 32767],
                            rng.integers(-300, 300, 40), np.full(20, 3000), rng.integers(-300, 300, 40)])
    inputs = error_inputs(codes)
    model = bit_exact(built, harness, inputs)
    status = replay_status(harness, inputs)
    assert np.array_equal(status, model.status)
    k = 700
    assert all(status[k + i] & BIT["ADC_CLIPPED"] for i in range(5))
    assert [bool(status[k + i] & BIT["INPUT_RANGE"]) for i in range(5)] == [False, True, True, False, True]
    assert not (status[:k] & (BIT["ADC_CLIPPED"] | BIT["INPUT_RANGE"])).any()
    assert (status[:built.program.learn_after] & BIT["LEARNING_FROZEN"]).all()
    rails = np.abs(model.outputs[:, 0].astype(int)) >= 8191
    assert rails.any() and np.array_equal(status & BIT["VCM_SATURATED"] != 0,
                                          rails & (np.abs(model.signals["vcm_out"]) > 8191))


def _member_bytes(program, state: bytes) -> dict[str, bytes]:
    return {m.member: state[m.offset:m.offset + m.bytes] for m in program.state_members}


def test_servo_reset_keeps_the_memories_and_clears_the_rest(built, harness, report):
    """servo_reset: every member as servo_init leaves it, but the learned memories, their ring
    positions and the phase counter (they stay aligned with the disc), the partial sums carried
    from the memories' rings (codegen.carry_lowering), and their reads' next values and steps
    (made from those rings: README contract item 8; the 2DOF's reads, made from its sections, are
    zeroed with them)."""
    periodic = next(s for s in report.scenarios if s.name == "periodic_disturbance")
    state = replay_final_state(harness, periodic.record.isr_in[:5000])
    after = _member_bytes(built.program, reset_state(harness, state))
    before = _member_bytes(built.program, state)
    memories = {op.name for op in built.program.ops if op.kind == "memory"}
    memory_reads = {op.name for op in built.program.ops if op.kind == "interp" and op.terms[0].signal in memories}
    kept = 0
    for m in built.program.state_members:
        if (m.role in ("phase", "position", "carry")
                or (m.role in ("interp_value", "interp_step") and m.signal in memory_reads)
                or (m.role == "ring" and m.signal in memories)):
            assert after[m.member] == before[m.member], m.member
            kept += any(before[m.member])
        else:
            assert not any(after[m.member]), m.member
    assert kept >= 5     # the two memories learned, their carries, and the phase is not 0


def test_servo_reset_is_servo_init_once_the_rings_come_round(built, harness):
    """With nothing learned (the error beyond the learning window throughout) and a whole number of
    every ring's and counter's periods run, servo_reset leaves exactly the state servo_init does:
    the ISR then runs on as the integer model from reset."""
    periods = [m.depth // 2 * (built.program.rate if m.signal in {o.name for o in built.program.ops if o.rate > 1}
                                else 1) for m in built.program.state_members if m.role == "ring"]
    n = int(np.lcm.reduce(periods + [built.program.rate]))
    code = built.program.supervision.learn_code + 1
    state = replay_final_state(harness, error_inputs(np.full(n, code)))
    init = replay_final_state(harness, error_inputs([]))
    assert reset_state(harness, state) == init != state


def test_a_shock_is_not_learned(built, report, cache_dir):
    """The learning gate: the shock scenario's learned feed-forward two revolutions after the
    shock is within 1% of what it was before it; without the gate (no supervisor) the same shock
    is learned, and the memories move by far more."""
    shock = next(s for s in report.scenarios if s.name == "shock")
    scenario = next(s for s in built.drive.scenarios if s.name == "shock")
    pulse = next(sig for sig in scenario.signals if sig.shape.value == "half_sine")
    fs, rev = built.drive.sample_rate_hz, int(round(built.drive.samples_per_revolution))
    start = int(pulse.at_s * fs)
    assert int(np.ceil(pulse.until_s * fs)) + 2 * rev <= start + 3 * rev

    def moved(program, isr_in) -> float:
        model = intmodel.run(program, isr_in)
        worst = 0.0
        for a in ("vcm", "pzt"):
            m = model.signals[f"{a}_memory"].astype(float)
            # the revolution before the shock, and the same phases a whole number of revolutions
            # later, at least two revolutions after the shock
            was, now = m[start - rev:start], m[start + 3 * rev:start + 4 * rev]
            worst = max(worst, float(np.max(np.abs(now - was)) / np.max(np.abs(was))))
        return worst

    assert moved(built.program, shock.record.isr_in) <= 0.01
    b = unsupervised(built)
    h = build_harness(b.files, b.drive.prefix, cache_dir)
    rec = run_closed_loop(h, b.drive, b.plants.vcm, b.plants.pzt, sample(scenario, fs))
    assert moved(b.program, rec.isr_in) > 0.05


def test_the_shock_scenario_recovers(report):
    """The spot is thrown beyond the ADC range and the servo keeps it (no recovery needed); the
    residual comes back within 2x of its value before (README gives the revolutions)."""
    m = next(s for s in report.scenarios if s.name == "shock").metrics
    assert m["adc_clipped_ms"] > 0 and m["shock_recovery_time_s"] is not None
    assert m["revolutions_to_2x"] is not None and m["residual_before_rms"] > 0


def _slow_bias(drive, volts: float):
    """verify's ``slow_bias`` scenario (a 100 ms half-sine force at the VCM input, slow enough that the
    loop follows it with a small error until the DAC runs out) at ``-volts``."""
    base = next(s for s in drive.scenarios if s.name == "slow_bias")
    return dataclasses.replace(base, signals=tuple(dataclasses.replace(s, amplitudes=(-volts,)) for s in base.signals))


def _recovery_s(drive, err: np.ndarray, end: int) -> float | None:
    """Seconds after ``end`` from which |error| stays within 1% of the ADC range (None: never, or only
    in the record's last 50 ms)."""
    out = np.flatnonzero(np.abs(err[end:]) > 0.01 * drive.adc.full_scale_m)
    last = 0 if not len(out) else out[-1] + 1
    return None if end + last > len(err) - int(0.05 * drive.sample_rate_hz) else last / drive.sample_rate_hz


def test_a_memory_that_learned_a_fault_is_forgotten(built, cache_dir):
    """5.3 V of slow bias with the integrators not held at the rail (hold_integrators = false): the VCM
    DAC saturates for ~20 ms with the ADC in range, the DOB's integrators wind, the memories learn the
    wound-up loop, and what they replay keeps the error beyond the learning window, so their learning
    stays frozen. Forgotten after learn_forget_revolutions such revolutions, they empty and the error
    comes back within 1% of the ADC range (README: 60.6 ms after the bias); never forgotten, it never
    does (a periodic error of several um for good). The C and the integer model agree bit for bit over
    the closed loop, state included; without saturation (4.9 V) nothing is forgotten."""
    wound = without_hold(built)
    drive = wound.drive
    assert drive.supervisor.learn_forget_revolutions == 8
    fs = drive.sample_rate_hz
    end = int(0.1 * fs)
    sig = sample(_slow_bias(drive, 5.3), fs)
    harness = build_harness(wound.files, drive.prefix, cache_dir)
    rec = run_closed_loop(harness, drive, built.plants.vcm, built.plants.pzt, sig)
    assert np.mean(rec.isr_out[:end, 0] == 8191) > 0.1          # the VCM on its rail
    assert np.max(np.abs(rec.error_m[:end])) < 0.9 * drive.adc.full_scale_m   # the ADC in range
    model = intmodel.run(wound.program, rec.isr_in)
    count, first, where = _compare(wound, harness, model, rec)
    assert count == 0, (first, where)
    assert model.supervisor.clearing is not None and model.supervisor.clearing.any()
    assert not model.supervisor.recovering.any()
    recovered = _recovery_s(drive, rec.error_m, end)
    assert recovered is not None and recovered < 0.1

    stuck = never_forgetting(wound)
    h = build_harness(stuck.files, drive.prefix, cache_dir)
    rec0 = run_closed_loop(h, drive, built.plants.vcm, built.plants.pzt, sig)
    assert _recovery_s(drive, rec0.error_m, end) is None
    assert np.sqrt(np.mean(rec0.error_m[-int(0.05 * fs):] ** 2)) > 1e-6

    calm = run_closed_loop(harness, drive, built.plants.vcm, built.plants.pzt, sample(_slow_bias(drive, 4.9), fs))
    assert not intmodel.run(wound.program, calm.isr_in).supervisor.clearing.any()


def test_the_dual_loop_is_only_conditionally_stable_in_its_vcm_gain(built):
    """Why the VCM's integrators must hold (README "Anti-windup"): the shipped dual loop (delay included)
    is unstable with its VCM path's gain scaled by k < 0.385 (a saturated DAC is such a gain), stable from
    0.39 to 1; scaling the PZT path's gain anywhere in [0, 1] leaves it stable, at full VCM gain and at 0.4
    (README "What the dual crossover costs in a shock")."""
    radius = dual_loop_radius(built)
    assert all(radius(k, 1.0) > 1.0 for k in (0.2, 0.3, 0.38))
    assert all(radius(k, 1.0) < 1.0 for k in (0.39, 0.6, 1.0))
    assert all(radius(1.0, k) < 1.0 for k in (0.0, 0.25, 0.5, 0.75))
    assert all(radius(0.4, k) < 1.0 for k in (0.0, 0.25, 0.5, 0.75, 1.0))


def test_held_integrators_do_not_wind_up_on_a_saturated_vcm(built, harness):
    """The shipped ISR (hold_integrators = true) on the same 5.3 V of slow bias: the VCM DAC on its rail,
    its feedback integrators held while it is, so the loop has nothing wound up to learn: the error is
    back within 1% of the ADC range within 10 ms of the bias (README "Anti-windup": 3.3 ms, against
    60.6 ms and the forgetting without the hold) and no memory is forgotten. The C and the integer
    model agree bit for bit, the rail flag in the state included, and the model finds the same holds
    from its own outputs (its fixed point) as from the C's."""
    drive = built.drive
    assert drive.supervisor.hold_integrators
    held = [op.name for op in built.program.ops if op.hold_on == "vcm"]
    assert held and all(op.kind == "integrator" for op in built.program.ops if op.hold_on)
    fs = drive.sample_rate_hz
    end = int(0.1 * fs)
    rec = run_closed_loop(harness, drive, built.plants.vcm, built.plants.pzt, sample(_slow_bias(drive, 5.3), fs))
    assert np.mean(rec.isr_out[:end, 0] == 8191) > 0.05
    model = intmodel.run(built.program, rec.isr_in)
    assert np.array_equal(model.outputs, intmodel.run(built.program, rec.isr_in, rec.isr_out).outputs)
    count, first, where = _compare(built, harness, model, rec)
    assert count == 0, (first, where)
    states = intmodel.state_trace(built.program, model)
    rail = states["vcm_rail"][:, 0].astype(bool)
    half = 1 << (drive.dac["vcm"].bits - 1)
    assert np.array_equal(rail, np.isin(rec.isr_out[:, 0], (-half, half - 1)))
    for name in held:       # held exactly at the calls after a rail, integrating otherwise
        v = model.signals[name]
        assert np.array_equal(v[1:][rail[:-1]], v[:-1][rail[:-1]])
        assert np.any(v[1:][~rail[:-1]] != v[:-1][~rail[:-1]])
    assert not model.supervisor.clearing.any() and not model.supervisor.recovering.any()
    recovered = _recovery_s(drive, rec.error_m, end)
    assert recovered is not None and recovered < 0.01


def test_the_hold_keeps_a_shock_that_the_wound_loop_loses(built, harness, cache_dir):
    """verify's shock (7 V for 1 ms at the VCM input): with the hold the spot leaves the ADC range for
    less than 1 ms and is kept (no recovery mode); the same ISR without it winds up on the saturated VCM
    and loses the spot (the ADC clipped for 7.1 ms, the supervisor's recovery entered; 47.7 ms without
    the recovery's brake, tests/test_brake.py)."""
    drive = built.drive
    fs = drive.sample_rate_hz
    sig = sample(next(s for s in drive.scenarios if s.name == "shock"), fs)
    clipped = {}
    for tag, b in (("held", built), ("wound", without_hold(built))):
        h = harness if tag == "held" else build_harness(b.files, drive.prefix, cache_dir)
        rec = run_closed_loop(h, drive, built.plants.vcm, built.plants.pzt, sig)
        codes = rec.isr_in[:, 0].astype(np.int64)
        half = 1 << (drive.adc.bits - 1)
        clipped[tag] = (float(np.sum((codes <= -half) | (codes >= half - 1))) / fs,
                        bool(intmodel.run(b.program, rec.isr_in, rec.isr_out).supervisor.recovering.any()))
    assert 0 < clipped["held"][0] < 1e-3 and not clipped["held"][1], clipped
    assert clipped["wound"][0] > 10 * clipped["held"][0] and clipped["wound"][1], clipped


@pytest.mark.parametrize("field", ["enter_s", "exit_s"])
def test_supervisor_times_are_checked(field):
    from codegen import config
    from codegen.errors import ConfigError
    from conftest import example_text, with_supervisor
    with pytest.raises(ConfigError, match=f"supervisor.{field}"):
        config.loads(with_supervisor(example_text(), f"{field} = 0.0"))
    d = config.loads(with_supervisor(example_text(), f"{field} = 0.002"))
    assert dataclasses.asdict(d.supervisor)[field] == 0.002


def _forgetting_codes(sup) -> np.ndarray:
    """Error codes that make the supervisor forget, then recover: three quiet revolutions (the window
    narrows to 4x their peak), nine revolutions beyond the learning window (never within it: above
    learn_code) but inside the ADC range, a clipped stretch long enough to enter recovery, then quiet."""
    rng = np.random.default_rng(7)
    rev = sup.rev
    quiet = lambda n: rng.integers(-10, 11, n)   # noqa: E731
    loud = np.where(np.arange(9 * rev) % 2 == 0, 1, -1) * (sup.learn_code + 1000)
    return np.concatenate([quiet(3 * rev), loud, np.full(2 * sup.enter, sup.hi), quiet(5 * rev + 17)])


def test_the_revolution_counter_steps_once_a_period(built, harness, cache_dir):
    """codegen.supervisor ``tick``: the shipped revolution (300 calls) is 30 periods of the learning's
    rate (10), so the counter steps once a period, at its last phase, and the forgetting counts
    revolutions. The same supervisor stepped every call (tick 1) gives the same decisions at every
    call (learning counter, recovery, forgetting) and the same window, its counter being 10x the
    shipped one's; a forgotten memory writes 0 for exactly the two revolutions after the one that set
    it. The C of both (the shipped drive, and the learning at the full rate) agrees with the integer
    model bit for bit over these codes, state included."""
    from codegen import config
    from codegen.pipeline import build
    from codegen.supervisor import trace
    from conftest import full_rate_text
    sup = built.program.supervision
    assert (sup.tick, sup.rev_steps) == (10, 30)
    body = built.files["servo.c"].split("void servo_step(")[1]
    period_end = body.index("if (s->phase == INT32_C(9)) {")
    assert period_end < body.index("s->sv_rev_n = sg_ring_next(s->sv_rev_n, INT32_C(30));") < body.index(
        "s->phase = sg_ring_next")
    assert body.count("sv_rev_n = sg_ring_next") == 1 and "sv_clear_n - INT32_C(1)" in body[period_end:]

    codes = _forgetting_codes(sup)
    gate = built.program.learn_after
    shipped, every = trace(sup, codes, gate), trace(dataclasses.replace(sup, tick=1), codes, gate)
    assert np.array_equal(shipped.learn_n, every.learn_n) and np.array_equal(shipped.recovering, every.recovering)
    assert shipped.recovering.any() and np.array_equal(shipped.clearing, every.clearing)
    for name, values in every.members.items():
        expected = values // 10 if name == "sv_rev_n" else values
        assert np.array_equal(shipped.members[name], expected), name
    runs = np.flatnonzero(np.diff(np.concatenate([[0], shipped.clearing.astype(int), [0]])))
    starts, stops = runs[::2], runs[1::2]
    assert len(starts) >= 1 and all(a % sup.rev == 0 and b - a == 2 * sup.rev for a, b in zip(starts, stops))

    bit_exact(built, harness, error_inputs(codes))
    full_rate = build(config.loads(full_rate_text(), "full_rate.toml"))
    assert full_rate.program.supervision.tick == 1
    assert "if (s->sv_rev_n == INT32_C(299))" in full_rate.files["servo.c"]
    model = bit_exact(full_rate, build_harness(full_rate.files, full_rate.drive.prefix, cache_dir), error_inputs(codes))
    assert model.supervisor.clearing.any()


def test_one_counter_decides_as_two(built):
    """codegen.supervisor: one counter, restarted at each change of mode, enters and leaves recovery
    at the same calls as two counters kept in both modes (the clipped calls in a row and the in-range
    calls in a row), over error codes with clipped bursts of every length around ``enter`` and
    in-range stretches around ``leave``."""
    from codegen.supervisor import trace
    sup = built.program.supervision
    assert sup.release and sup.exit_code < sup.hi
    rng = np.random.default_rng(11)
    pieces = []
    for _ in range(300):
        kind = rng.integers(4)
        # the edges: a burst that ends at the very call that enters, a stretch at the one that leaves
        n = int(rng.choice([sup.enter - 1, sup.enter, sup.enter + 1, sup.leave - 1, sup.leave, sup.leave + 1,
                            int(rng.integers(1, 2 * max(sup.enter, sup.leave)))]))
        pieces.append(np.full(n, sup.hi if kind == 0 else sup.lo) if kind < 2 else
                      rng.integers(-sup.exit_code, sup.exit_code + 1, n) if kind == 2 else
                      rng.choice([-1, 1], n) * rng.integers(sup.exit_code + 1, sup.hi, n))
    codes = np.concatenate(pieces)
    clip = ok = mode = 0
    expected = []
    for e in codes.tolist():
        clip = min(clip + 1, sup.enter) if e in (sup.lo, sup.hi) else 0
        ok = min(ok + 1, sup.leave) if abs(e) <= sup.exit_code else 0
        mode = int(ok < sup.leave) if mode else int(clip >= sup.enter)
        expected.append(bool(mode))
    got = trace(sup, codes, built.program.learn_after).recovering
    assert np.array_equal(got, expected) and 0.1 < np.mean(got) < 0.9
