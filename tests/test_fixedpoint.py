"""The arithmetic contract, the overflow proof and the integer model."""
from __future__ import annotations

import dataclasses
import random
import subprocess

import control as ct
import numpy as np
import pytest

from codegen import intmodel
from codegen.errors import RealizationError
from codegen.fixedpoint.arith import round_shift
from codegen.fixedpoint.bounds import Source, impulse_l1, simulate_impulses
from codegen.fixedpoint.network import OpKind, realize
from codegen.fixedpoint.quantize import quantize
from codegen.floatmodel import run_float
from codegen.harness.build import STRICT_FLAGS
from codegen.lower import lower
from codegen.render import render
from codegen.resources import runtime_dir
from codegen.spec import Rounding
from helpers import SANITIZE, build_replay, needs, run_replay, unsupervised

PROBE = r"""
#include <stdio.h>
#include <inttypes.h>
#include "servogen_fixed.h"
int main(void) {
    long long acc; unsigned s; int mode;
    while (scanf("%lld %u %d", &acc, &s, &mode) == 3) {
        int64_t r = mode == 0 ? sg_rshift_half_up(acc, s) : mode == 1 ? sg_rshift_floor(acc, s)
                                                                       : sg_rshift_half_even(acc, s);
        printf("%" PRId64 "\n", r);
    }
    return 0;
}
"""
MODES = [Rounding.HALF_UP, Rounding.FLOOR, Rounding.HALF_EVEN]


def _cases():
    rng = random.Random(7)
    out = []
    for s in range(0, 63):
        for base in (0, 1, -1, 2, -2, 3, -3):
            out.append((base, s))
        for k in (s - 1, s, s + 1):
            if 0 <= k <= 62:
                for delta in (-1, 0, 1):
                    for sign in (1, -1):
                        out.append((sign * ((1 << k) + delta), s))
        half = (1 << (s - 1)) if s else 0
        out.append(((1 << 63) - 1 - half, s))            # largest acc where +half cannot overflow
        out.append((-(1 << 63) + 1, s))
        for _ in range(20):
            out.append((rng.randrange(-(1 << 62), 1 << 62), s))
            out.append((rng.randrange(-(1 << s) * 4, (1 << s) * 4 + 1) if s else rng.randrange(-9, 10), s))
    # The contract's precondition (what the overflow proof guarantees): the
    # accumulator plus the rounding offset fits int64.
    return [(a, s) for a, s in out if abs(a) + ((1 << (s - 1)) if s else 0) < (1 << 63)]


def test_c_runtime_rounding_equals_python_contract(tmp_path):
    """Every rounding primitive, C (under UBSan) against Python, on edge and random cases."""
    needs("gcc")
    src = tmp_path / "probe.c"
    src.write_text(PROBE)
    exe = tmp_path / "probe"
    cmd = ["gcc", *STRICT_FLAGS, *SANITIZE, f"-I{runtime_dir()}", str(src), "-o", str(exe)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    cases = [(a, s, m) for a, s in _cases() for m in range(3)]
    text = "\n".join(f"{a} {s} {m}" for a, s, m in cases) + "\n"
    run = subprocess.run([str(exe)], input=text, capture_output=True, text=True)
    assert run.returncode == 0 and "runtime error" not in run.stderr, run.stderr[-2000:]
    got = [int(x) for x in run.stdout.split()]
    want = [round_shift(a, s, MODES[m]) for a, s, m in cases]
    assert len(got) == len(cases)
    bad = [(c, g, w) for c, g, w in zip(cases, got, want) if g != w]
    assert not bad, bad[:10]


SAT_PROBE = r"""
#include <stdio.h>
#include <inttypes.h>
#include "servogen_fixed.h"
#define K(k) case k: r = sg_sat64_pow2(x, k##u); break;
int main(void) {
    long long x; unsigned k;
    while (scanf("%lld %u", &x, &k) == 2) {
        int64_t r = 0;
        switch (k) { K(1) K(2) K(13) K(30) K(31) K(32) K(33) K(45) K(61) K(62) default: return 2; }
        printf("%" PRId64 " %" PRId64 "\n", r, sg_sat64(x, -((int64_t)1 << k), (int64_t)1 << k));
    }
    return 0;
}
"""


def test_c_power_of_two_clamp_equals_the_general_one_and_the_contract(tmp_path):
    """sg_sat64_pow2(x, k), the clamp the C emits for limits +-2^k (its usual case on one compare; the
    high word alone from k = 32), is sg_sat64(x, -2^k, 2^k) and the Python contract's saturate, under
    UBSan, at both sides of every boundary and of the high word's."""
    needs("gcc")
    from codegen.fixedpoint.arith import saturate
    src = tmp_path / "sat.c"
    src.write_text(SAT_PROBE)
    exe = tmp_path / "sat"
    proc = subprocess.run(["gcc", *STRICT_FLAGS, *SANITIZE, f"-I{runtime_dir()}", str(src), "-o", str(exe)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    rng = random.Random(11)
    cases = []
    for k in (1, 2, 13, 30, 31, 32, 33, 45, 61, 62):
        for edge in (1 << k, 1 << (k + 1), 1 << 32, 1 << 31, 0):
            for d in (-2, -1, 0, 1, 2):
                cases += [(edge + d, k), (-edge + d, k)]
        cases += [((1 << 63) - 1, k), (-(1 << 63), k)]
        cases += [(rng.randrange(-(1 << 63), 1 << 63), k) for _ in range(50)]
        cases += [(rng.randrange(-(4 << k), 4 << k), k) for _ in range(50)]
    cases = [(x, k) for x, k in cases if -(1 << 63) <= x < (1 << 63)]
    run = subprocess.run([str(exe)], input="".join(f"{x} {k}\n" for x, k in cases), capture_output=True, text=True)
    assert run.returncode == 0 and "runtime error" not in run.stderr, run.stderr[-2000:]
    got = [tuple(int(v) for v in line.split()) for line in run.stdout.splitlines()]
    assert len(got) == len(cases)
    bad = [(c, g) for c, g in zip(cases, got) if g != (saturate(c[0], -(1 << c[1]), 1 << c[1]),) * 2]
    assert not bad, bad[:10]


@pytest.mark.parametrize("mode", MODES)
def test_python_rounding_matches_its_definition(mode):
    from fractions import Fraction
    import math
    for a, s in _cases()[::7]:
        x = Fraction(a, 1 << s)
        if mode is Rounding.HALF_UP:
            want = math.floor(x + Fraction(1, 2))
        elif mode is Rounding.FLOOR:
            want = math.floor(x)
        else:
            want = round(x)  # Fraction.__round__ is ties-to-even
        assert round_shift(a, s, mode) == want


@pytest.fixture
def built(each_built):
    """Every test here runs on both ISRs of the shipped drive: robust and PID."""
    return each_built


#: Longest worst-case sequence run per node (the ZPETC's slowest pole would need 74,000).
WORST_LENGTH = 6000


def _input_responses(built) -> dict[str, dict[str, np.ndarray]]:
    """Impulse responses from each ISR input to every node, over WORST_LENGTH samples."""
    coefs = {op.name: op.coefs for op in built.network.ops}
    return {name: simulate_impulses(built.network, coefs, Source(name, "value"), WORST_LENGTH)
            for name in ("error", "reference") if any(op.name == name for op in built.network.ops)}


def _worst_inputs(built, node: str, responses=None) -> np.ndarray:
    """ADC codes (error and reference) that drive `node` to its l1 bound at the last sample.

    A low-rate op's last value is the one it computed at its last call, which is the
    time-invariant network's (the one its bounds are) at that call's period start:
    the sequence is aligned to end there (zeros after)."""
    responses = _input_responses(built) if responses is None else responses
    half = 1 << (built.drive.adc.bits - 1)
    op = built.network.op(node)
    end = WORST_LENGTH - 1
    if op.rate > 1:
        end = (end - op.phase) // op.rate * op.rate     # the period start of its last computation
    columns = []
    for name in ("error", "reference"):
        column = np.zeros(WORST_LENGTH, dtype=np.int16)
        if name in responses:
            h = responses[name][node][:end + 1]
            column[:end + 1] = np.where(h[::-1] >= 0, half - 1, -half)
        columns.append(column)
    return np.stack(columns, axis=1)


def _reaches_a_clamped_state(built, node: str) -> bool:
    """Whether ``node`` depends on an integrator, a memory (bounded by a clamp, not by the inputs) or an
    interpolation (a source of the bounds with its own, by the triangle inequality: the 2DOF's model
    read and the reference it is a filter of enter the model-following error as independent sources,
    which no one input sequence maximises together)."""
    net = built.network
    seen, todo = set(), [node]
    while todo:
        op = net.op(todo.pop())
        for t in op.taps:
            src = net.op(t.signal)
            if src.kind in (OpKind.INTEGRATOR, OpKind.MEMORY, OpKind.INTERP):
                return True
            if t.signal not in seen and t.signal != op.name:
                seen.add(t.signal)
                todo.append(t.signal)
    return False


def test_worst_case_inputs_reach_but_never_exceed_the_proved_bounds(built, tmp_path):
    """For every linear node: the sequence that maximises it, run through the
    integer model (which checks every value against its bound) and through the
    compiled ISR under UBSan+ASan, bit for bit.  A node fed by the ISR inputs
    alone reaches 90% of what its bound allots them (over WORST_LENGTH samples:
    the rest of a slow section's l1 norm lies beyond).  Without the supervisor (see
    ``unsupervised``); with it, the same sequences stay bit-exact and within the bounds."""
    supervised = build_replay(built.files, built.drive.prefix, tmp_path / "supervised")
    supervised_program = built.program
    built = unsupervised(built)
    exe = build_replay(built.files, built.drive.prefix, tmp_path / "ubsan")
    responses = _input_responses(built)
    coefs = {op.name: op.coefs for op in built.network.ops}
    full = impulse_l1(built.network, coefs, [Source(name, "value") for name in responses])
    linear = [op for op in built.fixed.ops if op.kind in (OpKind.SECTION, OpKind.OUTPUT)]
    for op in linear:
        inputs = _worst_inputs(built, op.name, responses)
        model = intmodel.run(built.program, inputs)
        c_out = run_replay(exe, inputs, tmp_path)
        assert np.array_equal(model.outputs, c_out), op.name
        assert np.array_equal(intmodel.run(supervised_program, inputs).outputs,
                              run_replay(supervised, inputs, tmp_path)), op.name
        reached = abs(model.signals[op.name][-1])
        if op.kind is OpKind.SECTION and not _reaches_a_clamped_state(built, op.name):
            seen = sum(float(np.sum(np.abs(r[op.name]))) for r in responses.values())
            total = sum(full[Source(name, "value")][op.name] for name in responses)
            assert 0.9 * op.bound * seen / total <= reached <= op.bound, (op.name, reached, op.bound, seen / total)
        else:
            assert reached <= op.bound


def test_extreme_sequences_under_sanitizers(built, tmp_path):
    exe = build_replay(built.files, built.drive.prefix, tmp_path / "ubsan")
    rng = np.random.default_rng(3)
    n = 20000
    seqs = [np.full(n, 32767), np.full(n, -32768), np.tile([32767, -32768], n // 2),
            rng.integers(-32768, 32768, n), np.repeat(rng.choice([-32768, 32767], n // 50), 50)]
    for seq in seqs:
        inputs = np.stack([seq, seq[::-1]], axis=1).astype(np.int16)
        model = intmodel.run(built.program, inputs)
        assert np.array_equal(model.outputs, run_replay(exe, inputs, tmp_path))


def test_the_model_detects_a_violated_bound(built):
    """The overflow check can fail: shrink one proved bound and the model objects."""
    built = unsupervised(built)
    op = next(o for o in built.program.ops if o.kind == "section")
    tampered = dataclasses.replace(built.program, ops=tuple(
        dataclasses.replace(o, bound=o.bound // 1000) if o is op else o for o in built.program.ops))
    with pytest.raises(intmodel.ProofViolation, match=op.name):
        intmodel.run(tampered, _worst_inputs(built, op.name))


def test_fixed_follows_float_snr_and_lsb(built):
    """CMSIS-style: an SNR floor and a max error in LSB against the float controller."""
    rng = np.random.default_rng(11)
    n = 40000
    codes = np.clip(np.cumsum(rng.normal(0, 40, n)), -8192, 8191).astype(np.int16)
    inputs = np.stack([codes, np.zeros(n, np.int16)], axis=1)
    model = intmodel.run(built.program, inputs)
    fixed = model.outputs.astype(float)
    # Open loop, a one-revolution memory integrates its input at every harmonic, the fixed
    # and the float twin's alike, without bound: each float block is fed its fixed-point
    # inputs, as verify's criterion does (the proved bound covers each block's own rounding).
    frac = built.fixed.frac()
    feed = None
    if any(op.kind is OpKind.MEMORY for op in built.network.ops):
        feed = {n: np.array(v, dtype=np.float64) * 2.0 ** -frac[n] for n, v in model.signals.items()}
    _, exact = run_float(built.network, inputs, built.drive.fixed_point.rounding, block_inputs=feed)
    inside = np.all(np.abs(exact) < 8190, axis=1)
    for col, actuator in enumerate(("vcm", "pzt")):
        err = fixed[inside, col] - exact[inside, col]
        # The final DAC rounding, plus at most the proved worst-case internal error.
        assert np.max(np.abs(err)) <= 0.5 + built.fixed.error_bound_lsb[actuator] + 1e-9
        snr = 10 * np.log10(np.mean(exact[inside, col] ** 2) / np.mean(err ** 2))
        assert snr > 50.0


def test_formats_fit_their_words(built):
    spec = built.drive.fixed_point
    for op in built.fixed.ops:
        assert op.acc_bound < 2 ** (spec.acc_bits - 1)
        if op.kind is OpKind.SECTION:
            assert op.bound < 2 ** (spec.state_bits - 1)
        assert all(abs(c) < 2 ** (spec.coef_bits - 1) for c, w in zip(op.coefs, op.wide) if not w)


def test_a_unit_sums_operands_take_its_format_within_two_bits(robust_built):
    """quantize, "Alignment": the feed-forward's injections and the feedback's error are unit sums; the
    memories (their clamp's Q1.30), the feedback error (its bound's Q2.29) and the 2DOF model's last
    section (Q1.30, read through its interpolation) are stored in the sums' Q3.28, so the sums round
    nothing.  An operand more than MAX_ALIGN_BITS finer keeps its format: the PZT lead's value, which
    the DAC output reads by a power of two, is not a unit sum's."""
    from codegen.fixedpoint.quantize import MAX_ALIGN_BITS, _Planner
    built = robust_built
    f = built.fixed.frac()
    model = built.network.op("vcm_2dof_model_read").taps[0].signal
    assert f["vcm_in"] == f["pzt_in"] == f["fb_error"] == f["vcm_memory"] == f["pzt_memory"] == f[model] == 28
    assert f["vcm_memory_read"] == f["pzt_memory_read"] == f["vcm_2dof_model_read"] == 28
    assert f["pzt_lead_s1"] - f["pzt_out"] > MAX_ALIGN_BITS
    # without the rule: the formats the bounds and clamps give (the memories' clamp is one ADC full scale)
    planner = _Planner(built.network, built.drive.fixed_point)
    natural = {op.name: planner._natural_frac(op, {o.name: f[o.name] for o in built.network.ops})
               for op in built.network.ops if op.kind is OpKind.MEMORY}
    assert natural == {"vcm_memory": 30, "pzt_memory": 30}


def test_integrator_inputs_are_added_exactly_when_their_coefficient_keeps_its_bits(built):
    """An integrator's input coefficient aligned to the integrator's format (the product added exactly,
    no 64-bit rounding in the ISR) keeps at least ALIGNED_INTEGRATOR_BITS significant bits: the gain is
    within 2^-22 of the design's; one that would keep fewer is rounded into the integrator and keeps
    its 31 bits. The shipped DOB's two integrators are both aligned."""
    from codegen.fixedpoint.quantize import ALIGNED_INTEGRATOR_BITS
    aligned = rounded = 0
    for f in built.fixed.ops:
        if f.kind is not OpKind.INTEGRATOR:
            continue
        designed = dict(zip(built.network.op(f.name).taps, built.network.op(f.name).coefs))
        for tap, c, k, w in zip(f.taps, f.coefs, f.shifts, f.wide):
            if w:
                continue
            e = f.acc_frac_bits - built.fixed.op(tap.signal).frac_bits - k
            error = abs(c * 2.0 ** -e / designed[tap] - 1)
            if k == 0:      # aligned: at least ALIGNED_INTEGRATOR_BITS of it
                aligned += 1
                assert abs(c) >= 1 << (ALIGNED_INTEGRATOR_BITS - 1) and error <= 2.0 ** -ALIGNED_INTEGRATOR_BITS
            elif k < 0:     # rounded in: aligned, it would have kept too few
                rounded += 1
                assert abs(c) >> -k < 1 << (ALIGNED_INTEGRATOR_BITS - 1) and error <= 2.0 ** -30
            else:           # the product shifted up, exactly, the coefficient at full precision (the PID's)
                assert error <= 2.0 ** -30
    if built.drive.controller.type.value == "robust":
        assert (aligned, rounded) == (2, 0)
        assert "product rounded" not in built.files["servo.c"]


@pytest.mark.parametrize("change, needle", [
    ({"coef_bits": 10}, "more coefficient bit"),
    ({"acc_bits": 40, "coef_bits": 16, "state_bits": 24}, "bit"),
])
def test_too_short_words_name_the_block_and_the_bits(built, change, needle):
    spec = dataclasses.replace(built.drive.fixed_point, **change)
    with pytest.raises(RealizationError) as info:
        quantize(built.network, spec)
    msg = str(info.value)
    assert needle in msg and ("block" in msg or "output" in msg)


@pytest.mark.parametrize("mode", MODES)
def test_every_rounding_mode_is_bit_exact_in_c(built, tmp_path, mode):
    spec = dataclasses.replace(built.drive.fixed_point, rounding=mode)
    drive = dataclasses.replace(built.drive, fixed_point=spec)
    program = lower(quantize(built.network, spec), drive)
    files = render(program)
    exe = build_replay(files, drive.prefix, tmp_path / mode.value)
    rng = np.random.default_rng(5)
    codes = np.clip(np.cumsum(rng.normal(0, 200, 30000)), -9000, 9000).astype(np.int16)
    inputs = np.stack([codes, codes], axis=1)
    assert np.array_equal(intmodel.run(program, inputs).outputs, run_replay(exe, inputs, tmp_path))


def test_network_is_the_designed_controller(built):
    """The realised network (float) reproduces each block's discrete transfer
    function: one ADC code into the block's input, the block's share of the
    sum it writes, against the block's own state space, sample by sample
    (integrator chains included: their ramps are compared exactly).  The blocks
    after a one-revolution memory are run without it and its read (the memory
    would add the impulse back into their input from the 249th sample on); a
    block fed by an FIR-only block (the ZPETCs, by the error's Q Q') is
    compared with the two in series; a block at fs / R read interpolated (the 2DOF) by its last
    section's computations."""
    drive = built.drive
    controller = built.design.controller
    reads = {m.read for m in controller.memories}
    sums = tuple((name, tuple(p for p in through if p not in reads)) for name, through in controller.sums)
    memoryless = realize(dataclasses.replace(controller, memories=(), sums=sums), drive)
    firs = {b.output: b for b in controller.blocks if b.kind == "fir"}
    n = 3000
    for block in controller.blocks:
        net = built.network if block.output.endswith("_zpetc") else memoryless
        column = 1 if block.input == "reference" else 0     # error and fb_error blocks: an error code
        inputs = np.zeros((n, 2), dtype=np.int16)
        inputs[0, column] = 1
        values: dict[str, np.ndarray] = {}
        run_float(net, inputs, built.drive.fixed_point.rounding, values)
        sink = next(op for op in net.ops if op.name == (f"{block.output}_out" if block.output in ("vcm", "pzt")
                                                        else block.output))
        got = np.zeros(n)
        # the block's own ops, and the signal it reads where a direct term taps it into the sink
        # (a parallel part's feed-through: the reduced VCM feedback's)
        own = {op.name for op in net.ops if op.block == block.name}
        sources = {t.signal for op in net.ops if op.name in own for t in op.taps if t.signal not in own}
        for tap, c in sink.input_taps():
            if tap.signal in own or tap.signal in sources:
                x = values[tap.signal]
                got[tap.delay:] += c * x[: n - tap.delay]
        if sink.rate > 1:     # a low-rate block (the learning at fs / R): its computations, period by period
            got = got[sink.phase::sink.rate]
        if block.read_phase is not None:    # the 2DOF at fs / R: its last section's computations, not its read
            last = net.op(net.op(f"{block.name}_read").taps[0].signal)
            got = values[last.name][last.phase::last.rate]
        m = len(got)
        out_fs = drive.dac[block.output].full_scale if block.output in ("vcm", "pzt") else drive.adc.full_scale_m
        u = np.zeros(m)
        u[0] = drive.adc.lsb_m
        want = np.asarray(ct.forced_response(block.ss(), U=u).outputs).ravel() / out_fs
        if block.prefilter:   # the ZPETC's split FIR runs before its sections
            want = np.convolve(want, block.prefilter)[:m]
        if block.input in firs:
            want = np.convolve(want, firs[block.input].prefilter)[:m]
        assert np.allclose(got, want, rtol=1e-6, atol=1e-9 * np.max(np.abs(want))), block.name


def test_unsaturated_outputs_must_be_proved_in_range(built):
    spec = dataclasses.replace(built.drive.fixed_point, output_saturation=False)
    with pytest.raises(RealizationError, match="output_saturation = true"):
        quantize(built.network, spec)


def test_the_model_detects_a_violated_accumulator_bound(built):
    built = unsupervised(built)
    op = next(o for o in built.program.ops if o.kind == "output")
    tampered = dataclasses.replace(built.program, ops=tuple(
        dataclasses.replace(o, acc_bound=o.acc_bound // 1000) if o is op else o for o in built.program.ops))
    with pytest.raises(intmodel.ProofViolation, match=f"{op.name}: partial sum"):
        intmodel.run(tampered, _worst_inputs(built, op.name))


def test_no_shift_above_62_even_for_extreme_scaling(tmp_path):
    """A tiny clamp, a 4-bit DAC and a 20 nm ADC once asked for a 63-bit shift,
    undefined in C; the planner caps every shift at 62 (found by review)."""
    from codegen import config
    from codegen.pipeline import build
    from conftest import example_text
    text = (example_text().replace("anti_windup = 1.0", "anti_windup = 1e-3")
            .replace("full_scale_m = 20e-6", "full_scale_m = 20e-9")
            .replace('rounding = "half_up"', 'rounding = "half_even"'))
    vcm = text.index("[dac.vcm]")
    text = text[:vcm] + text[vcm:].replace("bits = 14", "bits = 4", 1)
    b = build(config.loads(text))
    assert all(op.shift <= 62 and all(t.shift <= 62 for t in op.terms) for op in b.program.ops)
    exe = build_replay(b.files, b.drive.prefix, tmp_path / "ubsan")
    rng = np.random.default_rng(2)
    inputs = np.stack([rng.integers(-8192, 8192, 5000), np.zeros(5000)], axis=1).astype(np.int16)
    assert np.array_equal(intmodel.run(b.program, inputs).outputs, run_replay(exe, inputs, tmp_path))


def test_real_poles_go_two_to_a_parallel_section():
    """codegen.fixedpoint.network._parallel: the real poles of a pole-residue part become second-order
    sections, paired as neighbours in the order of their sections' l1 norms (the odd one, the largest,
    alone), two poles closer than 0.05 kept apart; complex pairs stay as they are, and the sum of the
    sections is the part's transfer function to rounding."""
    from codegen.fixedpoint.network import _parallel, _real_pairs
    from codegen.lti import PoleResidue
    poles = (0.034, -0.316, 0.552, 0.9886, 0.6 + 0.3j)
    nums = ((2.0,), (0.5,), (1.5,), (0.01,), (0.7, -0.2))
    part = PoleResidue(direct=0.0, poles=poles, numerators=nums, dt=1.0)
    sections = _parallel(part, 3.0)
    assert sorted(len(a) for _, a in sections) == [3, 3, 3]
    norms = {p.real: abs(n[0]) / (1 - abs(p)) for p, n in zip(poles, nums) if p.imag == 0}
    pairs = [sorted(pr for pr, _ in pair) for pair in _real_pairs([(p, r) for p, r in zip((0.034, -0.316, 0.552, 0.9886),
                                                                                          (2.0, 0.5, 1.5, 0.01))])]
    assert pairs == [sorted([0.9886, -0.316]), sorted([0.552, 0.034])]   # norms 0.88, 0.38 | 2.07, 3.35
    assert sorted(norms, key=norms.get) == [-0.316, 0.9886, 0.034, 0.552]
    z = np.exp(1j * np.linspace(0.01, 3.1, 64))
    want = sum(3.0 * n[0] / (z - p) for p, n in zip(poles, nums) if p.imag == 0)
    p, (n1, n0) = poles[4], nums[4]
    want = want + 3.0 * (n1 * z + n0) / ((z - p) * (z - np.conj(p)))
    got = sum(np.polyval(b[::-1], 1 / z) / np.polyval(a[::-1], 1 / z) for b, a in sections)
    assert np.max(np.abs(got - want)) <= 1e-12 * np.max(np.abs(want))
    # close poles stay first-order; an odd count leaves the largest norm alone
    assert _real_pairs([(0.5, 1.0), (0.52, 1.0)]) == [((0.5, 1.0),), ((0.52, 1.0),)]
    assert [len(g) for g in _real_pairs([(0.1, 1.0), (0.5, 1.0), (0.9, 1.0)])] == [2, 1]


def test_the_shipped_dob_runs_three_second_order_sections(robust_built):
    """On the shipped drive the reduced DOB's four real poles and one pair are three second-order
    sections (five before the pairing), and the most constrained 2DOF block is scheduled first: the
    feed-forward (pinned at phase 1) fills phase 1, and the reference model's first section takes
    phase 2 with the rest of it (schedule_low_rate)."""
    ops = [op for op in robust_built.fixed.ops if op.block == "vcm_dob" and op.kind is OpKind.SECTION
           and op.name.startswith("vcm_dob_p")]
    assert len(ops) == 3 and all("second-order parallel section" in op.label for op in ops)
    phase = {op.name: op.phase for op in robust_built.fixed.ops}
    assert all(phase[f"vcm_2dof_ff_s{i}"] == 1 for i in range(1, 5))
    assert all(phase[f"vcm_2dof_model_s{i}"] == 2 for i in range(1, 5))


def test_only_the_reference_path_is_judged_against_its_peak(robust_built, cache_dir):
    """quantize._block_error: a block in a loop is held to 0.01 % at every frequency; a feed-forward on
    the reference's path alone, read by a DAC command only (the 2DOF's feed-forward), to 0.01 % of its
    peak, since its rounding reaches the DAC as an absolute error that the LSB bound counts. At 108 kHz the newcomer mini-ODD's 2DOF feed-forward moves
    by 1.5e-4 of itself at its dip near 110 Hz (the VCM's spring mode as zeros near z = 1), which refused
    the drive; against its peak it is 1.2e-7, the bound stays under 1 LSB, and the ISR is bit-exact."""
    from codegen import config
    from codegen.fixedpoint.quantize import _reference_blocks, _section_response
    from codegen.harness.build import build_harness
    from codegen.pipeline import build
    from conftest import ROOT
    from helpers import bit_exact, error_inputs
    assert _reference_blocks(robust_built.network) == {"vcm_2dof_ff"}   # the model feeds the loop's input
    text = (ROOT / "examples" / "newcomer_mini_odd.toml").read_text(encoding="utf-8")
    assert text.count("sample_rate_hz = 54000.0") == 1
    fast = build(config.loads(text.replace("sample_rate_hz = 54000.0", "sample_rate_hz = 108000.0")))
    zinv = np.exp(-1j * np.linspace(1e-4, np.pi * 0.999, 4000))
    fixed = {f.name: f for f in fast.fixed.ops}
    frac = {n: f.frac_bits for n, f in fixed.items()}
    ref = got = 1.0
    for op in fast.network.ops:
        if op.kind is OpKind.SECTION and op.block == "vcm_2dof_ff":
            ref = ref * _section_response(op, op.coefs, zinv)
            got = got * _section_response(op, fixed[op.name].real_coefs(frac), zinv)
    assert np.max(np.abs(got - ref) / np.abs(ref)) > 1e-4                 # pointwise: 1.5e-4, refused before
    assert fast.fixed.response_error["vcm_2dof_ff"] == pytest.approx(np.max(np.abs(got - ref)) / np.max(np.abs(ref)))
    assert fast.fixed.response_error["vcm_2dof_ff"] < 1e-6 and max(fast.fixed.error_bound_lsb.values()) < 1.0
    harness = build_harness(fast.files, fast.drive.prefix, cache_dir)
    steps = np.repeat([0, 2000, -2000, 0], 3000)
    inputs = np.stack([np.zeros(len(steps)), steps], axis=1).astype(np.int16)   # reference steps
    bit_exact(fast, harness, inputs)
    bit_exact(fast, harness, error_inputs(np.random.default_rng(3).integers(-8192, 8192, 4000)))
