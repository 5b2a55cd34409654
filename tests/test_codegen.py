"""Generated C: reproducible, committed, strict-clean, self-documenting, version-checked."""
from __future__ import annotations

import re
import subprocess
import sys

import pytest

from codegen import config
from codegen.harness.build import STRICT_FLAGS
from codegen.pipeline import build
from codegen.lower import RUNTIME_VERSION
from codegen.resources import runtime_dir
from conftest import EXAMPLE, ROOT
from helpers import needs


def test_regeneration_is_byte_identical(built):
    again = build(config.load(EXAMPLE))
    assert again.files == built.files


def test_committed_firmware_is_current(built):
    """firmware/generated/ must be what `make generate` writes today."""
    for name, text in built.files.items():
        committed = ROOT / "firmware" / "generated" / name
        assert committed.is_file(), f"{committed} is missing: run `make generate`"
        assert committed.read_text() == text, f"{committed} is stale: run `make generate` and commit"


def test_generate_cli_writes_the_same_bytes(built, tmp_path):
    out = tmp_path / "gen"
    proc = subprocess.run([sys.executable, "-m", "codegen", "generate", str(EXAMPLE), "-o", str(out)],
                          capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert {p.name for p in out.iterdir()} == set(built.files)
    for name, text in built.files.items():
        assert (out / name).read_text() == text


def test_marked_generated_with_version_and_no_timestamp(built):
    from codegen import __version__
    for text in built.files.values():
        head = "\n".join(text.splitlines()[:3])
        assert "DO NOT EDIT" in head and f"servogen {__version__}" in head
        assert not re.search(r"\b(19|20)\d\d-\d\d-\d\d\b|\d\d:\d\d:\d\d", text)
        assert "/work/" not in text and "/tmp/" not in text


def test_no_float_division_malloc_or_libc(built):
    code = built.files["servo.c"]
    body = re.sub(r"/\*.*?\*/", "", code, flags=re.S)
    body = re.sub(r'"[^"\n]*"', '""', body)  # string literals (the #error text) are not code
    for word in ("float", "double", "malloc", "free", "memset", "memcpy", "printf"):
        assert not re.search(rf"\b{word}\b", body), word
    assert not re.search(r"[^/*]/[^/*]", body), "division"
    assert "%" not in body
    includes = re.findall(r'#include\s+[<"]([^>"]+)[>"]', code + built.files["servo.h"])
    assert set(includes) <= {"stdint.h", "servo.h", "servogen_fixed.h"}
    runtime = re.sub(r"/\*.*?\*/", "", (runtime_dir() / "servogen_fixed.h").read_text(), flags=re.S)
    assert not re.search(r"\b(float|double)\b", runtime) and "/" not in runtime.replace("*/", "")


def test_api_is_exactly_the_contract(built):
    h = built.files["servo.h"]
    assert "typedef struct { int16_t error; int16_t reference; } servo_in_t;" in h
    assert "typedef struct { int16_t vcm; int16_t pzt; uint16_t status; } servo_out_t;" in h
    assert "void servo_init(servo_state_t *s);" in h
    assert "void servo_reset(servo_state_t *s);" in h
    assert "void servo_step(servo_state_t *s, const servo_in_t *in, servo_out_t *out);" in h
    # every status bit the drive has, once, with its meaning (codegen.lower.STATUS_BITS)
    for name in ("VCM_SATURATED", "PZT_SATURATED", "ADC_CLIPPED", "INPUT_RANGE", "RECOVERY", "LEARNING_FROZEN"):
        assert len(re.findall(rf"#define SERVO_STATUS_{name} 0x[0-9a-f]{{2}}u   /\* \S", h)) == 1, name


def test_header_documents_every_q_format_and_the_sample_rate(built):
    h = built.files["servo.h"]
    assert "54000 Hz" in h
    for op in built.program.ops:
        assert re.search(rf"\b{op.name}\b int(32|64)_t Q-?\d+\.\d+", h), op.name
    c = built.files["servo.c"]
    assert c.count("accumulator Q") == sum(1 for op in built.program.ops if op.kind != "input")


def test_strict_compile(built, tmp_path):
    needs("gcc")
    for name, text in built.files.items():
        (tmp_path / name).write_text(text)
    proc = subprocess.run(["gcc", *STRICT_FLAGS, f"-I{runtime_dir()}", "-c", str(tmp_path / "servo.c"),
                           "-o", str(tmp_path / "servo.o")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_runtime_version_mismatch_is_a_compile_error(built, tmp_path):
    needs("gcc")
    for name, text in built.files.items():
        (tmp_path / name).write_text(text)
    fake = tmp_path / "rt"
    fake.mkdir()
    runtime = (runtime_dir() / "servogen_fixed.h").read_text()
    current = re.search(r"#define SG_RUNTIME_VERSION \d+L", runtime).group(0)
    (fake / "servogen_fixed.h").write_text(runtime.replace(current, "#define SG_RUNTIME_VERSION 20000L"))
    proc = subprocess.run(["gcc", "-std=c99", f"-I{fake}", "-c", str(tmp_path / "servo.c"), "-o",
                           str(tmp_path / "x.o")], capture_output=True, text=True)
    assert proc.returncode != 0
    assert f"generated for servogen runtime {'.'.join(map(str, RUNTIME_VERSION))}" in proc.stderr


def test_templates_use_strict_undefined():
    from codegen.render import environment
    import jinja2
    env = environment()
    with pytest.raises(jinja2.UndefinedError):
        env.from_string("{{ nothing.here }}").render()


def test_each_history_is_written_after_its_last_read(built):
    """A full-rate history is stored right after its last reader (codegen.lower._write_early), not at
    the end of the step: in the C text every statement that writes one of its slots follows every
    expression that reads them (ring windows included), and the recovery's zeroing follows them all."""
    p = built.program
    body = built.files["servo.c"].split("void servo_step(")[1]
    early = [h for h in p.histories if h.rate == 1 and h.written_after]
    assert len(early) >= 8, "the writes are meant to follow their last readers, not the last op"
    recovery = body.index("/* recovery: the feedback state back to zero")
    for h in early:
        first_write = min(body.index(w) for w in h.writes)
        code = body[:recovery]
        for w in h.writes:   # the shifts' own reads are part of the write
            code = code.replace(w, " " * len(w))
        reads = [m.start() for m in re.finditer(rf"{h.window}\[" if h.ring else rf"s->{h.member}\[", code)]
        assert reads and max(reads) < first_write, h.member
        assert first_write < recovery


def test_memory_recursions_are_carried_from_another_phase(built):
    """codegen.carry_lowering: each memory's older recursion terms are summed at another phase (not the
    supervisor's revolution end) into its carry, which its own statement starts from; the models' ops
    keep every term, and the C sums each term exactly once."""
    p = built.program
    body = built.files["servo.c"].split("void servo_step(")[1]
    memories = [op for op in p.ops if op.kind == "memory"]
    assert len(memories) == 2 and len(p.carries) == 3     # and the learning FIR's (next test)
    rev_end = (p.supervision.rev - 1) % p.rate
    for m in memories:
        carry = next(c for c in p.carries if c.name == f"{m.name}_carry")
        own = [t for t in m.terms if t.signal == m.name]
        assert m.carried == len(carry.terms) == (len(own) + 1) // 2 and m.terms[-m.carried:] == carry.terms
        assert carry.phase not in (m.phase, rev_end)
        assert f"acc = s->{m.name}_carry;" in body and f"s->{m.name}_carry = acc;" in body
        for t in m.terms:   # each term's product once in the step: in the carry or in the memory
            assert body.count(f"acc = {t.fn}(acc, {t.args_c});") == 1, t.note
        at = body.index(f"s->{m.name}_carry = acc;")
        assert re.findall(r"    case (\d+): \{", body[:at])[-1] == str(carry.phase)   # in its phase's case
    assert sum(1 for m in p.state_members if m.role == "carry") == 2


def test_the_learning_fir_is_carried_from_calls_before(built):
    """codegen.carry_lowering: the learning filter's 17-tap FIR on the full-rate error ring sums its 9
    oldest taps at another phase, d calls before its own, each tap read d samples less far back (the
    same sample); its own statement starts from that carry and sums the rest. The models keep every
    term (the bit-exact tests), and the carry is scratch that servo_reset zeroes with the ring."""
    p = built.program
    body = built.files["servo.c"].split("void servo_step(")[1]
    fir = p.op("ff_error_fir")
    carry = next(c for c in p.carries if c.name == "ff_error_fir_carry")
    ahead = (fir.phase - carry.phase) % p.rate
    assert fir.carried == len(carry.terms) == 9 and ahead >= 1 and carry.phase != (p.supervision.rev - 1) % p.rate
    depth = next(h.depth for h in p.histories if h.signal == "fb_error")
    for t, c in zip(fir.terms[-9:], carry.terms):
        assert (t.signal, t.delay, t.coef) == (c.signal, c.delay, c.coef)
        assert t.args_c.endswith(f"fb_error_w[{depth - t.delay}]") and c.args_c.endswith(f"fb_error_w[{depth - t.delay + ahead}]")
        assert body.count(f"acc = {c.fn}(acc, {c.args_c});") == 1 and f"acc = {t.fn}(acc, {t.args_c});" not in body
    for t in fir.terms[:-9]:
        assert body.count(f"acc = {t.fn}(acc, {t.args_c});") == 1
    at = body.index("s->ff_error_fir_carry = acc;")
    assert re.findall(r"    case (\d+): \{", body[:at])[-1] == str(carry.phase)
    assert at < body.index("s->fb_error_r[s->fb_error_p] = fb_error;")     # before this call's ring write
    member = next(m for m in p.state_members if m.member == "ff_error_fir_carry")
    assert member.role == "scratch" and "s->ff_error_fir_carry = INT64_C(0);" in built.files["servo.c"].split(
        "void servo_reset(")[1].split("void servo_step(")[0]


def test_power_of_two_sums_are_plain_32_bit_sums(built):
    """codegen.lower._exact_sum: a section whose every coefficient is +-2^m and every term a multiple
    of 2^shift is emitted as a 32-bit sum (the same integer as the rounded accumulator, which the
    bit-exact tests hold against the integer model), with no coefficient table; under a rounding that
    commutes with adding a multiple of 2^shift (half up, floor) one finer term is rounded on its own;
    two finer terms, half-even, a rounded product, or partial sums beyond int32_t keep the accumulator."""
    from types import SimpleNamespace
    from codegen.fixedpoint.network import OpKind
    from codegen.lower import Term, _exact_sum as exact_sum
    c = built.files["servo.c"]
    # the sums' operands are stored in the sums' formats (quantize, "Alignment"): no term is rounded
    assert ("const int32_t fb_error = (int32_t)(error * INT32_C(32768) - reference * INT32_C(32768) + "
            "vcm_2dof_model_read);") in c
    assert "const int32_t vcm_in = (int32_t)(fb_error + vcm_memory_read);" in c
    assert "const int32_t pzt_in = (int32_t)(fb_error + pzt_memory_read);" in c
    assert "servo_ff_error_c" not in c and "servo_fb_error_c" not in c
    assert "const int32_t pzt_zpetc_fir = (int32_t)(-s->ff_error_h[0]);" in c
    exact = [op for op in built.program.ops if op.exact_c]
    assert {op.name for op in exact} >= {"fb_error", "ff_error", "vcm_zpetc", "pzt_zpetc", "pzt_zpetc_fir"}
    assert all(not op.coef_table and op.kind in ("section", "output") for op in exact)
    # an output of one term, a power of two: its operand rounded, then saturated as every output
    assert "const int32_t pzt_out = (int32_t)sg_rshift_half_up((int64_t)pzt_lead_s1, 13u);" in c
    assert "servo_pzt_out_c" not in c and "pzt_out_code = sg_clamp32(pzt_out, " in c

    def op(coefs, shifts, shift=31, acc_bound=1 << 60, wide=None):
        return SimpleNamespace(kind=OpKind.SECTION, coefs=coefs, shifts=shifts, shift=shift, acc_bound=acc_bound,
                               wide=wide or (False,) * len(coefs))

    def _exact_sum(o, operands, rshift=""):    # the op's terms, each with its operand
        return exact_sum(o, [Term(x, 0, c, k, w, "", "", "", "" if w or k < 0 else x)
                             for c, k, w, x in zip(o.coefs, o.shifts, o.wide, operands)], rshift)[0]
    half_up = "sg_rshift_half_up"
    assert _exact_sum(op((1 << 30, -(1 << 30)), (17, 1)), ["a", "b"]) == "(int32_t)(a * INT32_C(65536) - b)"
    assert _exact_sum(op((-(1 << 30),), (1,)), ["a"]) == "(int32_t)(-a)"
    assert _exact_sum(op((1 << 30, 1 << 29), (1, 1)), ["a", "b"]) == ""         # b / 2: rounded
    assert _exact_sum(op((1 << 30, 1 << 29), (1, 1)), ["a", "b"], half_up) == \
        "(int32_t)(a + (int32_t)sg_rshift_half_up((int64_t)b, 1u))"           # ... on its own
    assert _exact_sum(op((1 << 29,), (1,)), ["b"], half_up) == "(int32_t)sg_rshift_half_up((int64_t)b, 1u)"
    assert _exact_sum(op((1 << 30, -(1 << 28)), (1, 0)), ["a", "b"], half_up) == \
        "(int32_t)(a + (int32_t)sg_rshift_half_up(-(int64_t)b, 3u))"          # -b / 8, its sign inside
    assert _exact_sum(op((1 << 29, 1 << 29), (1, 1)), ["a", "b"], half_up) == ""   # two finer terms
    assert _exact_sum(op((1 << 30, 3 << 28), (1, 3)), ["a", "b"]) == ""         # 3: not a power of two
    assert _exact_sum(op((1 << 30,), (-1,)), ["a"]) == ""                       # a product rounded in
    assert _exact_sum(op((1 << 30,), (1,), acc_bound=1 << 62), ["a"]) == ""     # partial sums beyond int32_t
    assert _exact_sum(op((1,), (0,), wide=(True,)), ["a"]) == ""                # a wide (int64) addend


def test_power_of_two_sums_of_finer_terms_are_shifted_operands(built):
    """codegen.lower._shifted_sum: a sum of two power-of-two terms that are not both multiples of 2^shift
    (so not _exact_sum's) is the rounding of the int64 sum of the shifted operands, with no product and
    no coefficient table (the shipped drive's vcm_in and pzt_in were such sums until their operands took
    their format: quantize, "Alignment"; now they are _exact_sum's); three terms, a coefficient not a power
    of two, a wide addend or a rounded product keep the accumulator."""
    from types import SimpleNamespace
    from codegen.fixedpoint.network import OpKind
    from codegen.lower import Term, _shifted_sum
    c = built.files["servo.c"]
    for a in ("vcm", "pzt"):
        assert f"const int32_t {a}_in = (int32_t)(fb_error + {a}_memory_read);" in c
        assert f"servo_{a}_in_c" not in c

    def shifted(coefs, shifts, shift=31, wide=None, kind=OpKind.SECTION, bound=1 << 30):
        o = SimpleNamespace(kind=kind, shift=shift, bound=bound)
        wide = wide or (False,) * len(coefs)
        terms = [Term(x, 0, c, k, w, "", "", "", "" if w or k < 0 else x)
                 for c, k, w, x in zip(coefs, shifts, wide, "abc")]
        return _shifted_sum(o, terms, "RS")[0]
    assert shifted((1 << 30, 1 << 29), (0, 0)) == "(int32_t)RS(sg_add_shl((int64_t)b, (int64_t)a, 1u), 2u)"
    assert shifted((-(1 << 28), 1 << 30), (1, 0)) == "(int32_t)RS(sg_add_shl(-(int64_t)a, (int64_t)b, 1u), 2u)"
    assert shifted((1 << 30, 1 << 30), (0, 0)) == "(int32_t)RS(sg_add((int64_t)a, (int64_t)b), 1u)"
    assert shifted((1 << 30, 1 << 30), (1, 1)) == ""             # both multiples of 2^31: _exact_sum's
    assert shifted((1 << 30, 1 << 29, 1 << 29), (0, 0, 0)) == ""   # three terms: the products stay
    assert shifted((1 << 30, 3 << 28), (0, 0)) == ""             # 3: not a power of two
    assert shifted((1 << 30, 1 << 29), (0, -1)) == ""            # a product rounded in
    assert shifted((1 << 30, 1), (0, 0), wide=(False, True)) == ""   # a wide addend
    assert shifted((1 << 30, 1 << 29), (0, 0), kind=OpKind.OUTPUT, bound=1 << 40) == ""   # beyond int32_t


def test_a_shifted_product_of_a_power_of_two_is_a_shift(built):
    """codegen.lower: a term that would be a shifted 64-bit product (sg_mac_shl) with a coefficient
    +-2^m is the operand shifted by m + k (sg_add_shl, the same integer, no multiply): each memory's
    input term, 2^30 x 2^1; the coefficient is then no entry of the op's table."""
    c = built.files["servo.c"]
    p = built.program
    for a in ("vcm", "pzt"):
        memory = p.op(f"{a}_memory")
        first = memory.terms[0]
        assert first.coef == 1 << 30 and first.shift == 1
        assert first.fn == "sg_add_shl" and first.args_c == f"(int64_t)s->{a}_zpetc_h[0], 31u"
        assert len(memory.coef_table_values) == len(memory.terms) - 1
        assert f"acc = sg_add_shl(acc, (int64_t)s->{a}_zpetc_h[0], 31u);" in c
    # a shifted product whose coefficient is not a power of two keeps its multiply
    assert "sg_mac_shl(acc, servo_vcm_zpetc_s1_c[0], s->vcm_zpetc_fir_h[0], 1u)" in c


def test_a_power_of_two_accumulator_rounds_as_its_quotient():
    """The identity _shifted_sum rests on, in every rounding mode (half-even included) and over every
    residue and sign: rounding 2^j X by 2^s (j < s) is rounding X by 2^(s - j)."""
    from codegen.fixedpoint.arith import round_shift
    from codegen.spec import Rounding
    for s, j in ((5, 2), (4, 3), (3, 0)):
        for x in range(-300, 301):
            for mode in Rounding:
                assert round_shift(x * 2 ** j, s, mode) == round_shift(x, s - j, mode), (s, j, x, mode)


def test_power_of_two_limits_clamp_with_the_one_compare_primitive(built):
    """codegen.lower._clamp64: an integrator's or a memory's limits +-2^k take sg_sat64_pow2 (the same
    value as sg_sat64, tests/test_fixedpoint.py), any other limits sg_sat64 itself."""
    from types import SimpleNamespace
    from codegen.lower import _clamp64
    c = built.files["servo.c"]
    assert "s->vcm_dob_i1 = (s->vcm_rail != 0) ? s->vcm_dob_i1 : sg_sat64_pow2(acc, 61u);" in c
    assert "(int32_t)sg_sat64_pow2(sg_rshift_half_up(acc, 30u), 28u);" in c       # the VCM memory (Q3.28: aligned)
    assert "sg_sat64(" not in c.split("void servo_step(")[1]
    for lo, hi, want in [(-(1 << 61), 1 << 61, "sg_sat64_pow2(acc, 61u)"), (-(1 << 30), 1 << 30, "sg_sat64_pow2(acc, 30u)"),
                         (-(1 << 62), 1 << 62, "sg_sat64_pow2(acc, 62u)"),
                         (-3 << 60, 3 << 60, "sg_sat64(acc, LO, HI)"), (-(1 << 61), (1 << 61) - 1, "sg_sat64(acc, LO, HI)"),
                         (-1, 1, "sg_sat64(acc, LO, HI)")]:
        assert _clamp64(SimpleNamespace(lo=lo, hi=hi), "acc", "LO", "HI") == want, (lo, hi)


def test_a_finer_term_rounded_on_its_own_is_the_accumulators_rounding():
    """The identity _exact_sum's one finer term rests on, over every residue and sign: for floor and
    half up, rounding E 2^s + y by 2^s is E + the rounding of y (y = +-x 2^j, so that of +-x by
    2^(s - j)); half-even is not, which is why the lowering keeps its accumulator."""
    from codegen.fixedpoint.arith import round_shift
    from codegen.lower import _SEPARABLE
    from codegen.spec import Rounding
    s, j = 5, 2
    for e in range(-3, 4):
        for x in range(-40, 41):
            for sign in (1, -1):
                acc = e * 2 ** s + sign * x * 2 ** j
                for mode in _SEPARABLE:
                    assert round_shift(acc, s, mode) == e + round_shift(sign * x, s - j, mode)
    assert Rounding.HALF_EVEN not in _SEPARABLE
    assert any(round_shift(e * 2 ** s + x * 2 ** j, s, Rounding.HALF_EVEN) != e + round_shift(x, s - j, Rounding.HALF_EVEN)
               for e in range(-3, 4) for x in range(-40, 41))


def test_ring_windows_are_made_in_the_blocks_that_read_them(built):
    """codegen.lower._place_windows: a ring's window pointer is declared at the top of the step only
    when a full-rate op reads it, else in each phase's block that reads it, and in no other block: the
    step does not make (and keep live) a pointer that most calls never use."""
    p = built.program
    body = built.files["servo.c"].split("void servo_step(")[1]
    windows = [h.window for h in p.histories if h.ring]
    assert len(windows) >= 3
    switch_at = [m.start() for m in re.finditer(r"\n    switch \(s->phase\) \{", body)]
    cases = re.split(r"\n    case \d+: \{|\n    default:", body)
    top = body[:switch_at[0]]
    outside = re.sub(r"\n    switch \(s->phase\) \{.*?\n    default:", "", body, flags=re.S)
    in_cases = 0
    for w in windows:
        declared_top = f"*{w} = " in top or f"*const {w} = " in top
        read_outside = re.search(rf"\b{w}\[", outside.replace(top, "")) is not None
        assert declared_top == read_outside, w
        for block in cases[1:]:
            block = block.split("\n        break;")[0]
            declared = re.search(rf"\*(const )?{w} = ", block) is not None
            read = re.search(rf"\b{w}\[", block) is not None
            assert declared == (read and not declared_top), (w, block[:200])
            in_cases += declared
    assert in_cases >= 5    # the shipped drive's memories and learning FIR: read in a few phases each
