"""Low-rate ops and the interpolation (Network.rate > 1), through every stage: a hand-built network
with cross-phase taps, recursions, a memory and an interpolation, quantised, lowered, compiled and
replayed; the C outputs and the whole state struct after every sample equal the integer model's,
and the float network is within 1 LSB."""
from fractions import Fraction

import numpy as np
import pytest

from codegen import intmodel
from codegen.floatmodel import run_float
from codegen.fixedpoint.network import Network, Op, OpKind, Tap
from codegen.fixedpoint.quantize import quantize
from codegen.harness.build import build_harness
from codegen.errors import RealizationError
from codegen.harness.loop import replay, replay_final_state, replay_states, reset_state
from codegen.lower import lower
from codegen.render import render

N = 10   # the memory's period, in its computations


def _op(name, taps, rate, phase=None, **kw):
    kind = kw.pop("kind", OpKind.SECTION)
    return Op(name=name, kind=kind, taps=tuple(Tap(s, d) for s, d, _ in taps), coefs=tuple(c for _, _, c in taps),
              block=name, label=name, domain="adc", rate=rate if phase is not None else 1, phase=phase or 0, **kw)


def network(r: int) -> Network:
    ops = [
        Op(name="error", kind=OpKind.INPUT, taps=(), coefs=(), block="", label="focus error", domain="adc",
           source="error"),
        # phase 1 (r > 1): it reads the error 1 and 1 + r samples back, i.e. at the period's first call
        _op("a", [("error", 1 % r, 1.0), ("error", 1 % r + r, -0.5), ("a", r, 0.9)], r, 1 % r),
        _op("b", [("a", 0, 0.7), ("a", r, 0.2), ("b", r, -0.3)], r, 1 % r),
        _op("c", [("b", 0, 1.0), ("a", 0, 0.5)], r, 2 % r),
        # phase 0 after phase 2: it reads c of the previous period
        _op("m", [("c", 0, 1.0), ("m", (N - 1) * r, 0.25), ("m", N * r, 0.5), ("m", (N + 1) * r, 0.25)], r, 0,
            kind=OpKind.MEMORY, clamp=0.5, gate=20),
        _op("y", [("m", 2 * r, 1.0), ("m", 3 * r, 1.0)], r, kind=OpKind.INTERP,
            phase_coefs=tuple(((q + 1) / r, (r - 1 - q) / r) for q in range(r))),
        # the low-rate section c read at the full rate: its two newest computations, interpolated
        _op("z", [("c", 0, 1.0), ("c", r, 1.0)], r, kind=OpKind.INTERP,
            phase_coefs=tuple(((q + 1) / r, (r - 1 - q) / r) for q in ((n - 2 % r) % r for n in range(r)))),
        _op("fbk", [("error", 0, 0.3), ("y", 0, 1.0), ("fbk", 1, 0.5)], r),
        Op(name="vcm_out", kind=OpKind.OUTPUT, taps=(Tap("fbk", 0),), coefs=(1.0,), block="", label="vcm",
           domain="vcm", source="vcm"),
        Op(name="pzt_out", kind=OpKind.OUTPUT, taps=(Tap("y", 0), Tap("error", 0), Tap("z", 0)),
           coefs=(0.5, 0.1, 0.4), block="", label="pzt", domain="pzt", source="pzt"),
    ]
    return Network(ops=tuple(ops), fs_hz=54000.0, adc_bits=14, dac_bits={"vcm": 14, "pzt": 14}, rate=r)


@pytest.mark.parametrize("r", [2, 3, 4, 10])
def test_low_rate_ops_are_bit_exact_in_c_and_the_model(drive, tmp_path, r):
    net = network(r)
    fixed = quantize(net, drive.fixed_point)
    program = lower(fixed, drive)
    files = render(program)
    assert "switch (s->phase)" in files["servo.c"] and f"sg_ring_next(s->phase, INT32_C({r}))" in files["servo.c"]
    harness = build_harness(files, drive.prefix, tmp_path)
    rng = np.random.default_rng(r)
    n = 3000
    inputs = np.stack([rng.integers(-8192, 8192, n), np.zeros(n, dtype=np.int64)], axis=1).astype(np.int16)
    out = replay(harness, inputs)
    model = intmodel.run(program, inputs)
    assert np.array_equal(out, model.outputs) and np.count_nonzero(out[:, 1]) > n // 2
    for start, chunk, states in replay_states(harness, program, inputs):
        expected = intmodel.state_trace(program, model, start, start + len(chunk))
        assert set(expected) == set(states)
        for member, values in expected.items():
            assert np.array_equal(values, states[member]), member
    codes, _ = run_float(net, inputs, drive.fixed_point.rounding)
    assert np.max(np.abs(codes.astype(int) - out.astype(int))) <= 1
    # the held values: each low-rate op changes only at its phase's calls
    for name in ("a", "b", "c", "m"):
        op = net.op(name)
        moved = np.flatnonzero(np.diff(model.signals[name])) + 1
        assert np.all(moved % r == op.phase), name
    # the memory learns nothing before its gate (in calls)
    assert not np.any(model.signals["m"][:20])


def test_a_low_rate_op_that_reads_itself_within_a_period_is_refused():
    ops = list(network(4).ops)
    ops[1] = _op("a", [("error", 1, 1.0), ("a", 2, 0.9)], 4, 1)
    with pytest.raises(ValueError, match="reads itself"):
        Network(ops=tuple(ops), fs_hz=54000.0, adc_bits=14, dac_bits={"vcm": 14, "pzt": 14}, rate=4)


@pytest.mark.parametrize("edit, message", [
    (lambda ops: ops.__setitem__(7, _op("fbk", [("error", 0, 0.3), ("m", 8, 1.0)], 4)), "low-rate m"),
    (lambda ops: ops.__setitem__(2, _op("b", [("a", 2, 0.7)], 4, 1)), "low-rate a 2 samples back"),
    (lambda ops: ops.__setitem__(1, _op("a", [("error", 0, 1.0)], 4, 1)), "phase 1.*only 0 back"),
])
def test_taps_across_rates_follow_the_rules(edit, message):
    ops = list(network(4).ops)
    edit(ops)
    with pytest.raises(ValueError, match=message):
        Network(ops=tuple(ops), fs_hz=54000.0, adc_bits=14, dac_bits={"vcm": 14, "pzt": 14}, rate=4)


def test_the_bounds_are_those_of_the_network_the_low_rate_ops_sample(drive):
    """Every value of every op stays within its proved bound on worst-case-like input (the integer
    model raises otherwise), and the as-of delays are what the phases say."""
    net = network(4)
    assert net.as_of_delay(net.op("a"), Tap("error", 5)) == 4          # phase 1: one call into the period
    assert net.as_of_delay(net.op("m"), Tap("c", 0)) == 4              # c (phase 2) of the previous period
    assert net.as_of_delay(net.op("c"), Tap("b", 0)) == 0
    program = lower(quantize(net, drive.fixed_point), drive)
    n = 4000
    codes = np.where((np.arange(n) // 7) % 2 == 0, 8191, -8192)       # a full-scale square wave
    intmodel.run(program, np.stack([codes, np.zeros(n, dtype=np.int64)], axis=1).astype(np.int16))


@pytest.mark.parametrize("r", [2, 3, 10])
def test_the_memory_read_is_the_interpolation_of_its_slots_within_r_lsb(drive, tmp_path, r):
    """README contract item 8: the read, from the memory's held values alone (an independent
    computation), is within R - 1 LSB of the exact linear interpolation between its two slots and is
    the newer slot itself at the period's last call before the write; the C's state (its next value
    and its step) is the model's after every call."""
    net = network(r)
    program = lower(quantize(net, drive.fixed_point), drive)
    read = program.op("y")
    assert read.kind == "interp" and read.knot == r - 1 and "y_knot" in render(program)["servo.c"]
    rng = np.random.default_rng(7 + r)
    n = 4000
    inputs = np.stack([rng.integers(-8192, 8192, n), np.zeros(n, dtype=np.int64)], axis=1).astype(np.int16)
    model = intmodel.run(program, inputs)
    m, y = model.signals["m"].astype(object), model.signals["y"].astype(object)
    calls = np.arange(n)
    a = np.where(calls >= 2 * r, m[np.maximum(calls - 2 * r, 0)], 0)
    b = np.where(calls >= 3 * r, m[np.maximum(calls - 3 * r, 0)], 0)
    q = calls % r        # the memory writes at phase 0
    off = _off_interpolation(y, a, b, q, r)
    assert max(off) <= r - 1 and max(off) > 0
    assert all(y[i] == a[i] for i in range(n) if q[i] == r - 1)
    assert np.count_nonzero(np.diff(a.astype(np.int64))) > n // (2 * r)     # the slots really move
    harness = build_harness(render(program), drive.prefix, tmp_path)
    assert np.array_equal(replay(harness, inputs), model.outputs)
    for start, chunk, states in replay_states(harness, program, inputs):
        expected = intmodel.state_trace(program, model, start, start + len(chunk))
        for member in ("y_v", "y_dv"):
            assert np.array_equal(expected[member], states[member]), member


@pytest.mark.parametrize("r", [2, 3, 10])
def test_a_low_rate_sections_read_is_the_interpolation_of_its_two_newest_within_r_lsb(drive, tmp_path, r):
    """README contract item 8, a low-rate section's read (the 2DOF at the learning's rate, issue
    [2/4]): from the section's held values alone, the read at the call q calls after the section
    computes is within R LSB of ``((q + 1) a + (R - 1 - q) b) / R`` of its two newest computations,
    and is ``b + step`` at the section's own call, its knot, which follows the section in its phase;
    the C's state (next value and step) is the model's after every call, and servo_reset zeroes them
    with the section's history (not the memory's read: it is made from the kept ring)."""
    net = network(r)
    program = lower(quantize(net, drive.fixed_point), drive)
    read, c = program.op("z"), program.op("c")
    assert read.kind == "interp" and read.knot == c.phase
    servo_c = render(program)["servo.c"]
    phase_c = servo_c.split(f"case {c.phase}:")[1].split("break;")[0]
    assert phase_c.index("s->c_h[0] = c;") < phase_c.index("s->z_dv =")    # the knot follows c
    rng = np.random.default_rng(11 + r)
    n = 4000
    inputs = np.stack([rng.integers(-8192, 8192, n), np.zeros(n, dtype=np.int64)], axis=1).astype(np.int16)
    model = intmodel.run(program, inputs)
    held, z = model.signals["c"].astype(object), model.signals["z"].astype(object)
    calls = np.arange(n)
    q = (calls - c.phase) % r
    write = calls - q                       # the section's last computation at or before each call
    a = np.array([held[w] if w >= 0 else 0 for w in write], dtype=object)
    b = np.array([held[w - r] if w >= r else 0 for w in write], dtype=object)
    off = _off_interpolation(z, a, b, q, r)
    assert max(off) <= r and max(off) > 0
    step = [z[i] - b[i] for i in range(n) if q[i] == 0]        # at the knot: b + step, step the rounded (a - b) / R
    assert all(abs(Fraction(int(s)) - Fraction(int(a[i] - b[i]), r)) <= 1
               for s, i in zip(step, (i for i in range(n) if q[i] == 0)))
    assert np.count_nonzero(np.diff(a.astype(np.int64))) > n // (2 * r)     # the section really moves
    harness = build_harness(render(program), drive.prefix, tmp_path)
    assert np.array_equal(replay(harness, inputs), model.outputs)
    for start, chunk, states in replay_states(harness, program, inputs):
        expected = intmodel.state_trace(program, model, start, start + len(chunk))
        for member in ("z_v", "z_dv", "y_v", "y_dv"):
            assert np.array_equal(expected[member], states[member]), member
    state = replay_final_state(harness, inputs[:997])
    before, after = _members(program, state), _members(program, reset_state(harness, state))
    assert any(before["z_v"]) and any(before["z_dv"]) and any(before["c_h"])
    assert not any(after["z_v"]) and not any(after["z_dv"]) and not any(after["c_h"])
    assert after["y_v"] == before["y_v"] and after["y_dv"] == before["y_dv"]


def test_an_interpolation_of_anything_else_is_refused(drive):
    """An INTERP reads a memory a revolution back or a low-rate section's newest computation, at
    two slots one computation apart; reading a section's older computations is refused."""
    ops = list(network(4).ops)
    ops[6] = _op("z", [("c", 4, 1.0), ("c", 8, 1.0)], 4, kind=OpKind.INTERP,
                 phase_coefs=tuple(((q + 1) / 4, (3 - q) / 4) for q in ((n - 2) % 4 for n in range(4))))
    net = Network(ops=tuple(ops), fs_hz=54000.0, adc_bits=14, dac_bits={"vcm": 14, "pzt": 14}, rate=4)
    with pytest.raises(RealizationError, match="low-rate section"):
        quantize(net, drive.fixed_point)


def _off_interpolation(read, a, b, q, r: int) -> list:
    """How far each value of ``read`` is from the exact interpolation ``((q + 1) a + (R - 1 - q) b) / R``."""
    return [abs(Fraction(int(v)) - Fraction(int(bi) * (r - 1 - int(qi)) + int(ai) * (int(qi) + 1), r))
            for v, ai, bi, qi in zip(read, a, b, q)]


def _members(program, state: bytes) -> dict[str, bytes]:
    return {m.member: state[m.offset:m.offset + m.bytes] for m in program.state_members}
