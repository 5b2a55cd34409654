"""Stage 6: the quantised network -> :class:`IsrProgram`.

The IsrProgram is the single description of what ``<prefix>_step`` computes
each sample.  Two independent consumers read it and nothing else:

* the Jinja2 templates (:mod:`codegen.render`) read its pre-formatted C
  strings (names, literals, comments) and do no arithmetic or formatting;
* the Python integer model (:mod:`codegen.intmodel`) reads its integers
  (coefficients, shifts, limits, bounds).

Statement semantics (one per op, in order; see README "Arithmetic contract"):

* ``input``:      ``x = clamp(in->field, lo, hi)``
* ``section``:    ``acc = sum C_i X_i 2^k_i;  y = round_shift(acc, shift)``
* ``integrator``: ``acc = I + sum C_i X_i 2^k_i;  I = clamp(acc, lo, hi)``  (int64 state)
* ``memory``:     ``acc = sum C_i X_i 2^k_i;  M = clamp(round_shift(acc, shift), lo, hi)``
* ``output``:     ``acc = sum ...;  out->field = saturate(round_shift(acc, shift), lo, hi)``

Taps with delay d >= 1 read a history kept in the state struct: a shift
register or (deeper than :data:`RING_MIN_DEPTH`) a ring buffer, shifted (or
written and advanced) once no later op of the step reads the slots it
overwrites: right after its last reader (:func:`_write_early`).
"""
from __future__ import annotations

import re
from dataclasses import dataclass, replace

from . import __version__
from .errors import RealizationError
from .fixedpoint.network import OpKind
from .fixedpoint.quantize import MAX_SHIFT, FixedNetwork
from .spec import ACTUATORS, DriveSpec, Rounding
from .cformat import c32, c64
from .carry_lowering import CARRY_SUFFIX, carry_recursions
from .interp_lowering import interp_knot, interp_members, interp_read
from .shock import ShockCompensation
from .shock_lowering import call_c as shock_call
from .shock_lowering import function_c as shock_function
from .shock_lowering import members as shock_members
from .supervisor import Supervision, learning_entries, reset_signals
from .supervisor import members as supervisor_members
from .supervisor_lowering import (STATUS_BITS, learning_gate, output_store, reset_statements,
                                  servo_reset_statements, status_statements, supervised)

__all__ = ["Term", "IsrOp", "History", "StateMember", "IsrProgram", "lower", "RUNTIME_VERSION", "MAX_SHIFT"]

#: The runtime version the generated code requires (major, minor, patch).
RUNTIME_VERSION = (1, 4, 0)

#: Largest int32_t.
INT32_MAX = 2 ** 31 - 1

#: A history deeper than this is a ring buffer, not a shift register.
RING_MIN_DEPTH = 8

#: the roundings that commute with adding a multiple of 2^shift (:func:`_exact_sum`)
_SEPARABLE = (Rounding.HALF_UP, Rounding.FLOOR)

_RSHIFT = {Rounding.HALF_UP: "sg_rshift_half_up", Rounding.FLOOR: "sg_rshift_floor",
           Rounding.HALF_EVEN: "sg_rshift_half_even"}


@dataclass(frozen=True)
class Term:
    """One product (or wide addend) of an accumulator."""

    signal: str
    delay: int
    coef: int
    shift: int
    wide: bool
    # C view
    fn: str           #: runtime primitive: sg_mac, sg_mac_shl, sg_mac_scaled, sg_add or sg_add_shl
    args_c: str       #: its arguments after acc, e.g. 'servo_s1_c[0], error, 17u'
    note: str         #: e.g. 'error[n-1] (Q15.16) * coef Q1.30'
    x_c: str = ""     #: the operand as C (a product's; '' for a wide addend or a rounded product)


@dataclass(frozen=True)
class IsrOp:
    name: str
    kind: str         #: 'input' | 'section' | 'integrator' | 'output'
    block: str
    terms: tuple[Term, ...]
    shift: int
    lo: int | None
    hi: int | None
    saturate: bool    #: output is saturated (else proved within range)
    frac_bits: int
    acc_frac_bits: int
    bound: int
    acc_bound: int
    field: str        #: in/out struct field for inputs and outputs
    # C view
    var: str          #: local variable or state member holding the value
    acc_init_c: str   #: what the accumulator starts from ('0', or the integrator state)
    lo_c: str
    hi_c: str
    shift_c: str
    coef_table: str   #: name of the coefficient table ('' if none)
    coef_table_values: tuple[str, ...]
    doc: tuple[str, ...]
    gate: int = 0     #: memory only: its inputs read as 0 for the first ``gate`` samples after reset
    rate: int = 1     #: low-rate ops: computed at calls n = phase (mod rate), held in ``history`` between
    phase: int = 0
    knot: int = 0     #: interp: the call (n mod rate) at which it is its newer slot and the next step is made
    #: interp and knot: the op's C statements (an interpolation's read and advance; its knot's step)
    statements_c: tuple[str, ...] = ()
    history_update: tuple[str, ...] = ()            #: C statements right after the op: a low-rate op's new
    #: value, and the full-rate histories whose last reader (or producer) it is (:func:`_write_early`)
    follow_c: tuple[str, ...] = ()                  #: C statements right after the op (the supervisor's, after the error)
    hold_c: str = ""     #: memory: ``learn_n < gate ? <its value a revolution back> : `` (it learns nothing then)
    hold_delay: int = 0  #: memory: that value's delay, in samples (0: no gate)
    quiet_c: str = ""    #: an entry of the learning chain: ``learn_n < 0 ? 0 : `` (the supervisor's hold-off)
    output_c: tuple[str, ...] = ()   #: an output: its rounding, saturation and store (the release in recovery)
    hold_on: str = ""    #: integrator: the actuator whose DAC code at a rail, the call before, holds it
    carried: int = 0     #: a memory: its last ``carried`` terms are its carry op's (codegen.carry_lowering)
    #: a section (or output) of power-of-two coefficients: its value with no product, as a 32-bit sum
    #: (:func:`_exact_sum`) or from shifted operands (:func:`_shifted_sum`), the same integer as the
    #: rounded accumulator; '' otherwise
    exact_c: str = ""
    #: integrator: its clamp of ``acc``; memory: of its rounded ``acc`` (:func:`_clamp64`)
    clamp_c: str = ""

    @property
    def c_terms(self) -> tuple[Term, ...]:
        """The terms this op's own C statement sums (all but those a carry op summed earlier)."""
        return self.terms[:len(self.terms) - self.carried]


@dataclass(frozen=True)
class History:
    """The past values of one signal that later samples read.

    A shallow history is a shift register (``updates``, run after every op);
    one deeper than :data:`RING_MIN_DEPTH` (a memory, a long FIR) is a
    *mirrored* ring buffer of ``depth`` values: ``member`` holds ``2 * depth``
    slots and every value is written twice, at ``position`` and ``position +
    depth``, where ``position`` (0 <= position < depth) is the slot of the
    oldest value ``x[n-depth]``.  The last ``depth`` values are then one
    contiguous window, ``x[n-d] = member[position + depth - d]``, and every tap
    is a load at a constant offset from one pointer (``window``): no index
    arithmetic, no branch, per tap.  It costs ``4 * depth`` bytes of RAM.
    """

    signal: str
    depth: int
    member: str       #: state member name, e.g. 'error_h' (or 'vcm_memory_r' for a ring)
    ctype: str
    writes: tuple[str, ...]   #: C statements storing the new value (a shift, or the ring's two writes and advance)
    ring: bool = False
    position: str = ""    #: ring only: the state member holding the write slot
    window: str = ""      #: ring only: the pointer to x[n-depth] that the taps read through
    rate: int = 1         #: a low-rate signal's: it holds computations (the newest at [0], or the
    #: ring's last slot), written by its op as it computes (re-pointing a ring's window), not after every op
    written_after: str = ""   #: a full-rate one's: the op after which ``writes`` run (its last reader, see
    #: :func:`_write_early`); '' runs them after every op


def _history(op, depth: int) -> History:
    """The history of ``op``'s values and the statements that store a new one."""
    wide = op.kind is OpKind.INTEGRATOR
    value = f"s->{op.name}" if wide else op.name
    if depth > RING_MIN_DEPTH and not wide:
        r, p_, n = f"s->{op.name}_r", f"s->{op.name}_p", f"INT32_C({depth})"
        writes = (f"{r}[{p_}] = {value};", f"{r}[{p_} + {n}] = {value};", f"{p_} = sg_ring_next({p_}, {n});")
        if op.rate > 1:     # its readers follow it in this very call
            writes += (f"{op.name}_w = &{r}[{p_}];",)
        return History(op.name, depth, f"{op.name}_r", "int32_t", writes, ring=True, position=f"{op.name}_p",
                       window=f"{op.name}_w", rate=op.rate)
    h = f"s->{op.name}_h"
    writes = tuple(f"{h}[{i}] = {h}[{i - 1}];" for i in range(depth - 1, 0, -1)) + (f"{h}[0] = {value};",)
    return History(op.name, depth, f"{op.name}_h", "int64_t" if wide else "int32_t", writes, rate=op.rate)


@dataclass(frozen=True)
class StateMember:
    """One member of ``<prefix>_state_t``, in declaration order.

    The 64-bit members come first, so the struct has no padding but its
    tail (to 8 bytes), and ``offset`` is the member's byte offset under
    any C ABI with natural alignment (the host harness checks it against
    ``sizeof``).
    """

    member: str       #: C name, e.g. 'error_h' or 'vcm_dob_i1'
    ctype: str        #: 'int32_t' or 'int64_t'
    depth: int        #: array length; 0 for a scalar (an integrator's state)
    signal: str       #: the op whose values it holds
    offset: int
    comment: str
    #: 'history', 'integrator', 'ring', 'position' (a ring's write slot), 'interp_value', 'interp_last' or
    #: 'interp_step' (a memory read's next value, a section read's value at this call, and the step),
    #: or a counter's, the supervisor's, a carry's
    role: str = "history"

    @property
    def bytes(self) -> int:
        return (8 if self.ctype == "int64_t" else 4) * max(self.depth, 1)


@dataclass(frozen=True)
class IsrProgram:
    prefix: str
    drive: str
    fs_hz: float
    generator_version: str
    runtime_version: tuple[int, int, int]
    rounding: Rounding
    rshift_fn: str
    adc_bits: int
    dac_bits: dict[str, int]
    ops: tuple[IsrOp, ...]
    histories: tuple[History, ...]
    integrators: tuple[IsrOp, ...]
    state_members: tuple[StateMember, ...]
    state_bytes: int                 #: sizeof(<prefix>_state_t), tail padding included
    ring_bytes: int                  #: of which ring buffers (the memories and long FIR histories)
    header_doc: tuple[str, ...]
    formats: tuple[dict, ...]      #: rows of the header's Q-format table
    guard: str                     #: include guard of <prefix>.h
    runtime_version_c: str         #: SG_RUNTIME_VERSION value required, as a C literal
    runtime_version_str: str       #: e.g. '1.0.0'
    learn_after: int = 0           #: samples after reset before the memories learn (0: from the start)
    counter_updates: tuple[str, ...] = ()   #: C statements advancing the learning counter
    supervision: Supervision | None = None  #: the supervisor's integers (None: no supervisor)
    reset_signals: tuple[str, ...] = ()     #: the signals whose histories (and integrators) recovery zeroes
    reset_c: tuple[str, ...] = ()           #: C statements zeroing them, run after a recovery call
    status_bits: tuple[tuple[str, int, str, str], ...] = ()   #: (name, bit, meaning, C macro) of <prefix>_out_t.status
    status_c: tuple[str, ...] = ()          #: C statements writing out->status (after the outputs; the
    #: inputs' bits are ``status_in``, computed after the last input)
    servo_reset_c: tuple[str, ...] = ()     #: the body of <prefix>_reset
    rate: int = 1                  #: the low-rate ops' rate divisor (1: none)
    #: the ops in order, as ("ops", ops) and ("phases", ((phase, windows_c, ops), ...)) runs, where
    #: ``windows_c`` declares the ring windows that phase's ops read (:func:`_place_windows`)
    segments: tuple = ()
    windows_c: tuple[str, ...] = ()   #: the ring windows declared at the step's top (a full-rate op reads them)
    carries: tuple[IsrOp, ...] = ()   #: the memories' carry ops (in ``segments`` only: C, not the models)
    shock: ShockCompensation | None = None   #: the shock compensation (codegen.shock; None: none)
    helpers_c: tuple[str, ...] = ()   #: C before <prefix>_init: the shock compensation's table and function

    def op(self, name: str) -> IsrOp:
        for op in self.ops:
            if op.name == name:
                return op
        raise KeyError(name)


def qformat(word: int, frac: int) -> str:
    """CMSIS-style Qm.n for a ``word``-bit signed value with ``frac`` fractional bits."""
    return f"Q{word - 1 - frac}.{frac}"


def _units(drive: DriveSpec, fixed: FixedNetwork) -> dict[str, tuple[float, str]]:
    """Physical full scale and unit of every signal (normalised value 1.0 =)."""
    out: dict[str, tuple[float, str]] = {}
    for op in fixed.ops:
        if op.domain == "adc":
            out[op.name] = (drive.adc.full_scale_m, "m")
        else:
            out[op.name] = (drive.dac[op.domain].full_scale, drive.plants[op.domain].input_unit)
    return out


def _state_layout(histories: list[History], integrators: tuple[IsrOp, ...],
                  learn_after: int = 0, rate: int = 1,
                  sup: Supervision | None = None, rails: tuple[str, ...] = (),
                  carries: tuple[IsrOp, ...] = (),
                  interps: tuple[IsrOp, ...] = (),
                  shock: ShockCompensation | None = None) -> tuple[tuple[StateMember, ...], int]:
    """The state struct's members, 64-bit first (no inner padding), and its size."""
    rows = []
    for h in histories:
        if h.ring:
            what = (f"{h.signal}: its last {h.depth} computations" if h.rate > 1
                    else f"{h.signal}[n-1..n-{h.depth}]")
            rows.append((h.member, h.ctype, 2 * h.depth, h.signal, f"{what}, mirrored ring buffer", "ring"))
            oldest = (f"the oldest of its {h.depth} computations" if h.rate > 1
                      else f"{h.signal}[n-{h.depth}]")
            rows.append((h.position, "int32_t", 0, h.signal, f"{h.member}: slot of {oldest}", "position"))
        elif h.rate > 1:
            rows.append((h.member, h.ctype, h.depth, h.signal, f"{h.signal}: its last {h.depth} computation(s), "
                         "the newest first", "history"))
        else:
            rows.append((h.member, h.ctype, h.depth, h.signal, f"{h.signal}[n-1..n-{h.depth}]", "history"))
    rows += [(op.name, "int64_t", 0, op.name, "integrator state", "integrator") for op in integrators]
    # a memory's carry is kept with its ring by servo_reset; a FIR's, which reads a full-rate ring that
    # servo_reset zeroes, is scratch and zeroed with it (codegen.carry_lowering)
    rows += [(c.name, "int64_t", 0, "", f"a partial sum of {c.name.removesuffix(CARRY_SUFFIX)}'s next "
              f"computation, made at calls n = {c.phase} (mod {rate})",
              "carry" if any(t.signal == c.name.removesuffix(CARRY_SUFFIX) for t in c.terms) else "scratch")
             for c in carries]
    rows += interp_members(interps, rate)
    if learn_after:
        since = (f"healthy samples in a row (error within the learning bound; from -{sup.holdoff} after a "
                 "recovery)") if sup else "samples since reset"
        rows.append(("learn_n", "int32_t", 0, "", f"{since}, up to {learn_after}: the memories "
                     "learn from then on", "counter"))
    rows += [(name, "int32_t", depth, "", what, "supervisor") for name, depth, what in supervisor_members(sup)]
    rows += [(f"{a}_rail", "int32_t", 0, f"{a}_out", f"1: the last call's {a.upper()} DAC code was at a rail "
              "(its feedback integrators hold this call)", "rail") for a in rails]
    rows += shock_members(shock)
    if rate > 1:
        rows.append(("phase", "int32_t", 0, "", f"n mod {rate}: which low-rate ops this call computes", "phase"))
    if not rows:
        rows = [("unused", "int32_t", 0, "", "no state: C forbids an empty struct", "")]
    rows.sort(key=lambda r: r[1] != "int64_t")   # stable: 64-bit members first
    members, offset = [], 0
    for member, ctype, depth, signal, comment, role in rows:
        m = StateMember(member, ctype, depth, signal, offset, comment, role)
        members.append(m)
        offset += m.bytes
    align = 8 if any(m.ctype == "int64_t" for m in members) else 4
    return tuple(members), -(-offset // align) * align


def lower(fixed: FixedNetwork, drive: DriveSpec) -> IsrProgram:
    """Name every state, format every literal and document every Q format."""
    prefix = drive.prefix
    spec = fixed.spec
    rshift = _RSHIFT[spec.rounding]
    frac = fixed.frac()
    units = _units(drive, fixed)
    word = {op.name: (64 if op.storage_bits == 64 else spec.state_bits) for op in fixed.ops}

    rate = fixed.network.rate
    low = {op.name for op in fixed.ops if op.rate > 1}
    # Full-rate signals: the deepest delay read (samples).  Low-rate signals: how many of their
    # computations are kept, the newest first (a tap rate * j back reads the j-th before the newest;
    # the op's own recursion, read before it computes, the (j - 1)-th).
    depths: dict[str, int] = {}
    for op in fixed.ops:
        for t in op.taps:
            if t.signal in low:
                j = t.delay // rate
                depths[t.signal] = max(depths.get(t.signal, 0), j if t.signal == op.name else j + 1)
            elif t.delay:
                depths[t.signal] = max(depths.get(t.signal, 0), t.delay)

    learn_after = max([op.gate for op in fixed.ops if op.kind is OpKind.MEMORY] + [0])

    sup = fixed.network.supervision
    entries = learning_entries(fixed.ops) if sup and learn_after else frozenset()

    def quiet(op) -> str:
        """An entry of the learning chain (a low-rate op reading the full-rate error) reads as 0 while the
        supervisor holds the learning off (learn_n < 0: after a fault), so that the chain restarts clean."""
        if op.name not in entries:
            return ""
        if any(t.signal == op.name for t in op.taps):
            raise RealizationError(f"{op.name}: a recursive entry of the learning chain cannot be quieted")
        return "(s->learn_n < INT32_C(0)) ? INT32_C(0) : "

    def operand(signal: str, delay: int, reader: str = "") -> str:
        if signal in low:
            j = delay // rate - (1 if reader == signal else 0)
            n = depths[signal]
            return f"{signal}_w[{n - 1 - j}]" if n > RING_MIN_DEPTH else f"s->{signal}_h[{j}]"
        if delay and depths[signal] > RING_MIN_DEPTH:
            n = depths[signal]
            return f"{signal}_w[{n - delay}]"
        if delay:
            return f"s->{signal}_h[{delay - 1}]"
        return f"s->{signal}" if fixed.op(signal).kind is OpKind.INTEGRATOR else signal

    histories = [_history(op, depths[op.name]) for op in fixed.ops if op.name in depths]
    # a low-rate op stores its value as it computes (its readers follow it), the rest after every op
    stores = {h.signal: h.writes for h in histories if h.rate > 1}

    held = {op.hold_on for op in fixed.network.ops if op.hold_on}
    # the low-rate sections an interpolation reads (its knot follows the section, contract item 8)
    sections = {op.name for op in fixed.ops if op.kind is OpKind.SECTION and op.rate > 1}
    ops: list[IsrOp] = []
    for op in fixed.ops:
        hold_on = fixed.network.op(op.name).hold_on
        if not 0 <= op.shift <= MAX_SHIFT or not all(abs(k) <= MAX_SHIFT for k in op.shifts):
            raise AssertionError(f"{op.name}: a shift outside 0..{MAX_SHIFT} reached the lowering")
        table = f"{prefix}_{op.name}_c" if any(not w for w in op.wide) and op.coefs else ""
        interp = op.kind is OpKind.INTERP
        values: list[str] = []
        terms: list[Term] = []
        for t, c, k, w in zip(op.taps, op.coefs, op.shifts, op.wide):
            if c == 0:
                continue
            e = op.acc_frac_bits - frac[t.signal] - k
            when = "n" if t.delay == 0 else f"n-{t.delay}"
            if t.signal in low:
                when = f"{t.delay // rate} computation(s) back" if t.delay else "newest"
            if w:
                terms.append(Term(t.signal, t.delay, c, k, True, "sg_add_shl" if k else "sg_add",
                                  operand(t.signal, t.delay) + (f", {k}u" if k else ""),
                                  f"{t.signal}[{when}] ({qformat(64, frac[t.signal])}), added exactly"))
                continue
            coef_c = f"{table}[{len(values)}]"
            values.append(c32(c))
            if k < 0:   # an integrator's input: the product rounded into the accumulator
                terms.append(Term(t.signal, t.delay, c, k, False, "sg_add",
                                  f"{rshift}(sg_mac(0, {coef_c}, {operand(t.signal, t.delay)}), {-k}u)",
                                  f"{t.signal}[{when}] ({qformat(word[t.signal], frac[t.signal])}) * "
                                  f"coef {qformat(spec.coef_bits, e)}, product rounded by 2^{-k}"))
                continue
            x_c = operand(t.signal, t.delay, op.name)
            # the alignment on the operand where it is proved to fit int32 (one 32-bit shift and a
            # multiply-accumulate instead of a 64-bit product shifted): the same integer
            fn = "sg_mac" if not k else ("sg_mac_scaled" if k <= 30 and fixed.op(t.signal).bound << k <= INT32_MAX
                                         else "sg_mac_shl")
            # a shifted 64-bit product whose coefficient is +-2^m is the operand shifted by m + k, the same
            # integer with no multiply (the memories' input term, 2^30 x 2^1: gcc doubled the 64-bit
            # product after shifting it, 8 instructions; ``servogen pil``, the worst call 389 -> 386).  A
            # plain product by a power of two stays a product: gcc shifts those itself, and an explicit
            # 64-bit shift of every one was dearer (408 against 386)
            m = abs(c).bit_length() - 1
            if fn == "sg_mac_shl" and abs(c) == 1 << m:
                values.pop()
                terms.append(Term(t.signal, t.delay, c, k, False, "sg_add_shl",
                                  f"{'-' if c < 0 else ''}(int64_t){x_c}, {m + k}u",
                                  f"{t.signal}[{when}] ({qformat(word[t.signal], frac[t.signal])}) * 2^{m + k}", x_c))
                continue
            terms.append(Term(t.signal, t.delay, c, k, False, fn,
                              f"{coef_c}, {x_c}" + (f", {k}u" if k else ""),
                              f"{t.signal}[{when}] ({qformat(word[t.signal], frac[t.signal])}) * "
                              f"coef {qformat(spec.coef_bits, e)}" + (f" * 2^{k}" if k else ""), x_c))
        scale, unit = units[op.name]
        w_op = word[op.name]
        doc = [f"{op.name}: {op.label}" + (f" (block {op.block})" if op.block else ""),
               f"  value {qformat(w_op, op.frac_bits)} in units of {scale:g} {unit}; "
               f"|value| <= {op.bound} ({op.real_bound * scale:.6g} {unit}), proved"]
        if op.kind is not OpKind.INPUT:
            doc.append(f"  accumulator {qformat(spec.acc_bits, op.acc_frac_bits)}, every partial sum "
                       f"|acc| <= {op.acc_bound} < 2^{spec.acc_bits - 1}")
        if op.kind in (OpKind.SECTION, OpKind.OUTPUT, OpKind.MEMORY):
            doc.append(f"  result = {rshift}(acc, {op.shift})" +
                       (f", saturated to [{op.lo}, {op.hi}]" if op.kind is OpKind.OUTPUT else "") +
                       (f", clamped to +-{op.hi} (+-{op.hi * 2.0 ** -op.frac_bits * scale:.6g} {unit})"
                        if op.kind is OpKind.MEMORY else ""))
        exact_c, exact_doc = _exact_sum(op, terms, rshift if spec.rounding in _SEPARABLE else "")
        if not exact_c:
            exact_c, exact_doc = _shifted_sum(op, terms, rshift)
        if exact_c:
            doc.append(exact_doc)
        if op.kind is OpKind.INTEGRATOR:
            doc.append(f"  state = clamp(acc, +-{op.hi}) (anti-windup at +-{op.hi * 2.0 ** -op.frac_bits * scale:.6g} {unit})")
            if hold_on:
                doc.append(f"  held (not integrating) after a call whose {hold_on.upper()} DAC code was at a rail")
        if op.kind is OpKind.INPUT:
            doc.append(f"  ADC code clamped to [{op.lo}, {op.hi}]")
        if op.rate > 1:
            doc.append(f"  computed at calls n = {op.phase} (mod {op.rate}), held in between")
        statements_c: tuple[str, ...] = ()
        if interp:
            line, statements_c = interp_read(op, rate, rshift, op.taps[0].signal in sections)
            doc.append(line)
            table, values = "", []
        saturate = op.kind is OpKind.OUTPUT and spec.output_saturation
        # a memory not learning (before its gate, or frozen by the supervisor) holds its value of a
        # revolution back, exactly; one the supervisor forgets writes 0 (codegen.supervisor)
        forgetting = "(s->sv_clear_n > INT32_C(0)) ? INT32_C(0) : " if sup and sup.rev and sup.forget else ""
        back = fixed.network.op(op.name).hold_delay() if op.kind is OpKind.MEMORY and op.gate else 0
        var = f"s->{op.name}" if op.kind is OpKind.INTEGRATOR else op.name
        wide_limits = (OpKind.INTEGRATOR, OpKind.OUTPUT, OpKind.MEMORY)
        # an output whose rounded value is proved to fit int32_t is clamped in 32 bits (the same integer)
        narrow = op.kind is OpKind.OUTPUT and op.bound <= INT32_MAX
        wide = op.kind in wide_limits and not narrow
        lo_c = (c64 if wide else c32)(op.lo) if op.lo is not None else ""
        hi_c = (c64 if wide else c32)(op.hi) if op.hi is not None else ""
        output_c: tuple[str, ...] = ()
        if op.kind is OpKind.OUTPUT:
            ctype, clamp = ("int32_t", "sg_clamp32") if narrow else ("int64_t", "sg_sat64")
            rounded = f"{rshift}(acc, {op.shift}u)"
            # an exact sum (_exact_sum) is the value itself, emitted by the template's own line
            output_c = () if exact_c else (f"const {ctype} {op.name} = {f'(int32_t){rounded}' if narrow else rounded};",)
            if saturate:
                output_c += (f"const {ctype} {op.name}_code = {clamp}({op.name}, {lo_c}, {hi_c});",)
            output_c += (output_store(op.source, f"{op.name}_code" if saturate else op.name, sup),)
            if saturate and op.source in held:
                # the integrators that hold on this actuator read it at the next call (codegen.supervisor)
                servo = "sv_mode == 0 && " if sup and sup.release else ""
                output_c += (f"s->{op.source}_rail = (int32_t)({servo}({op.name}_code == {lo_c} || "
                             f"{op.name}_code == {hi_c}));",)
        ops.append(IsrOp(name=op.name, kind=op.kind.value, block=op.block, terms=tuple(terms),
                         shift=op.shift, lo=op.lo, hi=op.hi, saturate=saturate, frac_bits=op.frac_bits,
                         acc_frac_bits=op.acc_frac_bits, bound=op.bound, acc_bound=op.acc_bound,
                         field=op.source if op.kind in (OpKind.INPUT, OpKind.OUTPUT) else "",
                         var=var, acc_init_c=var if op.kind is OpKind.INTEGRATOR else "0", lo_c=lo_c, hi_c=hi_c, shift_c=f"{op.shift}u", coef_table=table if values and not exact_c else "",
                         coef_table_values=() if exact_c else tuple(values), doc=tuple(doc), gate=op.gate, rate=op.rate,
                         phase=op.phase, knot=op.knot, statements_c=statements_c,
                         history_update=stores.get(op.name, ()), hold_delay=back,
                         hold_c=(forgetting + f"(s->learn_n < INT32_C({op.gate})) ? {operand(op.name, back, op.name)} : ")
                         if back else (f"(s->{hold_on}_rail != 0) ? s->{op.name} : " if hold_on else ""),
                         hold_on=hold_on,
                         quiet_c=quiet(op), output_c=output_c, exact_c=exact_c,
                         clamp_c=_clamp64(op, "acc" if op.kind is OpKind.INTEGRATOR else f"{rshift}(acc, {op.shift}u)",
                                          lo_c, hi_c) if op.kind in (OpKind.INTEGRATOR, OpKind.MEMORY) else ""))

    ops, histories = _write_early(ops, histories)
    # the supervisor's revolution counter steps at a period's last phase when a revolution is whole
    # periods (codegen.supervisor, ``tick``): no carry goes there
    if sup and sup.tick not in (1, rate):
        raise ValueError(f"the supervisor's revolution counter steps every {sup.tick} calls in a network of rate {rate}")
    rings = frozenset(h.signal for h in histories if h.ring and h.rate == 1)
    ops, carries = carry_recursions(ops, rate, fixed.network.carries, rings, operand,
                                    sup.rev_end_phases if sup else frozenset())
    interps = tuple(o for o in ops if o.kind == "interp")
    knots = [(o.terms[0].signal, interp_knot(o, rate, rshift, operand, o.terms[0].signal in sections))
             for o in interps]
    integrators = tuple(o for o in ops if o.kind == "integrator")
    bits = tuple((name, bit, meaning, f"{prefix.upper()}_STATUS_{name}") for name, bit, meaning in STATUS_BITS
                 if (name != "RECOVERY" or (sup and sup.release)) and (name != "LEARNING_FROZEN" or learn_after))
    shock = fixed.network.shock
    members, state_bytes = _state_layout(histories, integrators, learn_after, rate, sup,
                                         tuple(a for a in ACTUATORS if a in held), carries, interps, shock)
    counter_updates = ()
    reset: tuple[str, ...] = ()
    reset_c: tuple[str, ...] = ()
    if sup:
        error = next(o for o in ops if o.kind == "input" and o.field == "error")
        if sup.release:
            reset = tuple(sorted(reset_signals(fixed.ops)))
            reset_c = reset_statements(reset, histories, integrators)
        ops = [supervised(o, sup, learn_after) if o is error else o for o in ops]
        if learn_after:
            counter_updates = learning_gate(sup, learn_after, shock_call(shock, prefix))
    elif learn_after:
        counter_updates = (f"s->learn_n = sg_count_to(s->learn_n, INT32_C({learn_after}));",)
    if rate > 1:
        counter_updates += (f"s->phase = sg_ring_next(s->phase, INT32_C({rate}));",)
    ring_bytes = sum(m.bytes for m in members if m.role in ("ring", "position"))
    status_in, status_c = status_statements(bits, ops, sup, learn_after)
    last_input = max(i for i, o in enumerate(ops) if o.kind == "input")
    ops[last_input] = replace(ops[last_input], follow_c=ops[last_input].follow_c + status_in)
    segments, windows_c = _place_windows(
        _segments(ops, [(c.name.removesuffix(CARRY_SUFFIX), c) for c in carries] + knots), histories)

    formats = tuple({"name": op.name, "ctype": "int64_t" if op.storage_bits == 64 else "int32_t",
                     "q": qformat(word[op.name], op.frac_bits), "bound": op.bound,
                     "unit": f"{units[op.name][0]:g} {units[op.name][1]}", "what": op.label}
                    for op in fixed.ops)
    header_doc = (
        f"Drive '{drive.name}': dual-stage (VCM + PZT) focus servo, controller '{drive.controller.type.value}'.",
        f"Call {prefix}_step once per sample at {drive.sample_rate_hz:g} Hz "
        f"(T = {1e6 / drive.sample_rate_hz:.4f} us); its outputs are meant to take effect "
        f"{drive.computation_delay} sample(s) later, as designed.",
        f"Input: focus error and reference as {drive.adc.bits}-bit ADC codes, "
        f"+-{drive.adc.full_scale_m:g} m full scale ({drive.adc.lsb_m:.6g} m per LSB).",
        *(f"Output {a}: {drive.dac[a].bits}-bit DAC code, +-{drive.dac[a].full_scale:g} "
          f"{drive.plants[a].input_unit} full scale ({drive.dac[a].lsb:.6g} {drive.plants[a].input_unit} per LSB)."
          for a in ACTUATORS),
        f"Arithmetic: coefficients <= {spec.coef_bits} bits, signals <= {spec.state_bits} bits, "
        f"accumulators {spec.acc_bits} bits, rounding {spec.rounding.value}, outputs "
        f"{'saturated' if spec.output_saturation else 'proved in range'}; no float, division, malloc or libc.",
        f"State: {state_bytes} bytes of RAM per instance"
        + (f", of which {ring_bytes} in ring buffers:" if ring_bytes else "."),
        *(f"  {h.member}: {h.depth} x int32, mirrored = {8 * h.depth + 4} bytes with its slot ({h.signal})"
          for h in histories if h.ring),
    )
    return IsrProgram(prefix=prefix, drive=drive.name, fs_hz=drive.sample_rate_hz,
                      generator_version=__version__, runtime_version=RUNTIME_VERSION,
                      rounding=spec.rounding, rshift_fn=rshift, adc_bits=drive.adc.bits,
                      dac_bits={a: drive.dac[a].bits for a in ACTUATORS}, ops=tuple(ops),
                      histories=tuple(histories), integrators=integrators, state_members=members,
                      state_bytes=state_bytes, ring_bytes=ring_bytes,
                      header_doc=header_doc, formats=formats, guard=f"{prefix.upper()}_H",
                      runtime_version_c="{}L".format(RUNTIME_VERSION[0] * 10000 + RUNTIME_VERSION[1] * 100
                                                     + RUNTIME_VERSION[2]),
                      runtime_version_str=".".join(str(v) for v in RUNTIME_VERSION),
                      learn_after=learn_after, counter_updates=counter_updates, rate=rate,
                      segments=segments, windows_c=windows_c,
                      carries=tuple(carries), supervision=sup, reset_signals=reset, reset_c=reset_c,
                      status_bits=bits, status_c=status_c,
                      servo_reset_c=servo_reset_statements(members, histories, fixed),
                      shock=shock, helpers_c=shock_function(shock, prefix, histories, rshift))


def _exact_sum(op, terms: list[Term], rshift: str = "") -> tuple[str, str]:
    """A section's (or an output's, before its saturation) value as a plain 32-bit sum, when it is one:
    every coefficient ``+-2^m`` and every term's ``m + k`` at least the op's shift, so every term is a
    multiple of ``2^shift`` and the rounding (of any mode) of the accumulator drops exact zeros.  (An
    output must be proved to fit int32_t, as its saturation then is.)  The value is then ``sum +-x 2^(m + k -
    shift)``, the same integer, computed in int32_t: every partial sum is proved within ``acc_bound``,
    so in the value's units within ``acc_bound / 2^shift``, required below 2^31 (no signed overflow).

    With ``rshift`` (the rounding's primitive, when it is floor or half up) one term may be finer than
    ``2^shift``: the accumulator is ``E 2^shift +- x 2^j``, and those roundings commute with adding a
    multiple of 2^shift, so its rounding is ``E + rshift(+-x, shift - j)``, the same integer again (a
    partial sum moves by less than one unit more: ``acc_bound / 2^shift + 1`` is required below 2^31).
    Half-even is not: its tie goes to the even result, which E's parity decides.
    ``terms``: the op's (nonzero) terms.  Returns the C and the line that documents it, or ('', '')
    when the op is not such a sum."""
    if op.kind not in (OpKind.SECTION, OpKind.OUTPUT) or not terms or (op.acc_bound >> op.shift) + 1 > INT32_MAX \
            or (op.kind is OpKind.OUTPUT and op.bound > INT32_MAX):
        return "", ""
    parts, rounded = [], 0
    for term in terms:
        c, k = term.coef, term.shift
        m = abs(c).bit_length() - 1
        if term.wide or k < 0 or abs(c) != 1 << m or m + k - op.shift > 30:
            return "", ""
        if m + k < op.shift:
            rounded += 1
            if not rshift or rounded > 1:
                return "", ""
            x = f"(int32_t){rshift}({'-' if c < 0 else ''}(int64_t){term.x_c}, {op.shift - m - k}u)"
            parts.append("+ " + x)
            continue
        up = m + k - op.shift
        x = term.x_c if not up else f"{term.x_c} * INT32_C({1 << up})"
        parts.append(("- " if c < 0 else "+ ") + x)
    if rounded and len(parts) == 1:
        return parts[0][2:], "  its one term, a power of two times its operand, rounded from the operand: the same integer"
    first = parts[0][2:] if parts[0].startswith("+") else "-" + parts[0][2:]
    note = (f"  every term a multiple of 2^{op.shift} but one, rounded on its own: the sum in int32_t is that result, "
            "exactly" if rounded else f"  every term a multiple of 2^{op.shift}: the sum in int32_t is that result, exactly")
    return "(int32_t)(" + " ".join([first] + parts[1:]) + ")", note


#: A sum of power-of-two terms is emitted as shifted operands (:func:`_shifted_sum`) up to this many
#: terms: the shipped drive's two-term ``vcm_in`` and ``pzt_in`` took 4 instructions off every call so
#: (``servogen pil``), until the alignment of their operands (codegen.fixedpoint.quantize) made them
#: 32-bit adds.  Each 64-bit shifted addend costs about what a multiply-accumulate does, so what it
#: saves is the products' constants, in registers the rest of the step wants; a longer sum is not
#: measured, and keeps its products.
MAX_SHIFTED_TERMS = 2


def _shifted_sum(op, terms: list[Term], rshift: str) -> tuple[str, str]:
    """A section's (or an output's) value from shifted operands, with no product, when every coefficient
    is ``+-2^m`` (at most :data:`MAX_SHIFTED_TERMS` terms, none wide nor rounded in) but the terms are
    not all multiples of ``2^shift`` (:func:`_exact_sum`'s case).  With ``j`` the least ``m + k``, the
    accumulator is exactly ``2^j X``, ``X = sum +-x 2^(m + k - j)`` (an int64 sum: every partial sum of
    ``X`` is that of the accumulator over ``2^j``, within ``acc_bound / 2^j``), and rounding ``2^j X``
    by ``2^shift`` is rounding ``X`` by ``2^(shift - j)`` in every mode: the same floor, the same
    remainder over the same half for the tie, and the same parity.  Returns the C and its doc line, or
    ('', '')."""
    if (op.kind not in (OpKind.SECTION, OpKind.OUTPUT) or not 2 <= len(terms) <= MAX_SHIFTED_TERMS
            or (op.kind is OpKind.OUTPUT and op.bound > INT32_MAX)):
        return "", ""
    exps = []
    for term in terms:
        m = abs(term.coef).bit_length() - 1
        if term.wide or term.shift < 0 or abs(term.coef) != 1 << m or not term.x_c:
            return "", ""
        exps.append(m + term.shift)
    j = min(exps)
    if j >= op.shift:
        return "", ""
    order = sorted(range(len(terms)), key=lambda i: exps[i])     # the unshifted one first
    value = ""
    for i in order:
        x = f"{'-' if terms[i].coef < 0 else ''}(int64_t){terms[i].x_c}"
        e = exps[i] - j
        value = (x if not value and not e else
                 f"sg_add_shl({value or 'INT64_C(0)'}, {x}, {e}u)" if e else f"sg_add({value}, {x})")
    return (f"(int32_t){rshift}({value}, {op.shift - j}u)",
            f"  every coefficient a power of two: acc = 2^{j} X, X the int64 sum of the shifted operands, and its "
            f"rounding by 2^{op.shift} that of X by 2^{op.shift - j} (every mode), the same integer")


def _clamp64(op, value_c: str, lo_c: str, hi_c: str) -> str:
    """The 64-bit clamp of ``value_c`` to the op's limits (an integrator's anti-windup, a memory's clamp):
    ``sg_sat64_pow2`` (the same value, its usual case in one compare) when they are ``+-2^k``,
    1 <= k <= 62; else ``sg_sat64``."""
    k = op.hi.bit_length() - 1 if op.hi and op.hi > 0 else 0
    if op.lo == -op.hi and op.hi == 1 << k and 1 <= k <= 62:
        return f"sg_sat64_pow2({value_c}, {k}u)"
    return f"sg_sat64({value_c}, {lo_c}, {hi_c})"


def _write_early(ops: list[IsrOp], histories: list[History]) -> tuple[list[IsrOp], list[History]]:
    """Each full-rate history written right after the last op that reads it (or produces its value).

    The same statements as at the end of the step, in a place where no later op reads the slots they
    overwrite: the values are stored while the compiler still holds them in registers, instead of
    being kept live (spilled to the stack) through the whole step.  An op of a low-rate run is not a
    place (its statements run in one phase only): its run's next full-rate op takes the writes.
    """
    index = {op.name: i for i, op in enumerate(ops)}
    last: dict[str, int] = {}
    for i, op in enumerate(ops):
        for t in op.terms:
            if t.delay:
                last[t.signal] = i
    after: dict[int, list[History]] = {}
    placed = []
    for h in histories:
        if h.rate > 1:
            placed.append(h)
            continue
        i = max(index[h.signal], last.get(h.signal, -1))
        while i < len(ops) and ops[i].rate > 1:
            i += 1
        if i == len(ops):
            placed.append(h)
            continue
        after.setdefault(i, []).append(h)
        placed.append(replace(h, written_after=ops[i].name))
    ops = [replace(op, history_update=op.history_update + tuple(w for h in after.get(i, ()) for w in h.writes))
           for i, op in enumerate(ops)]
    return ops, placed


def _segments(ops: list[IsrOp], extras: list[tuple[str, IsrOp]] = ()) -> tuple:
    """The ops as runs: full-rate ones in order, and each run of low-rate ones as its phases in order
    (one ``switch`` on the phase counter in C), consecutive runs merged phase by phase.  The
    ``extras`` (owner, op): the carry ops, and the interpolations' knots, join the run of their owner
    (the op they sum for, the signal they read), in phase order, each first in its phase (a memory's
    carry reads another ring than that memory writes; a FIR's, a full-rate ring written after the
    run; a memory's knot, its memory's ring), but a knot in its owner's phase (a low-rate section's),
    which follows its owner."""
    out: list = []
    for op in ops:
        if op.rate == 1:
            if not out or out[-1][0] != "ops":
                out.append(("ops", []))
            out[-1][1].append(op)
            continue
        if not out or out[-1][0] != "phases" or out[-1][1][-1][0] > op.phase:
            out.append(("phases", []))
        groups = out[-1][1]
        if groups and groups[-1][0] == op.phase:
            groups[-1][1].append(op)
        else:
            groups.append((op.phase, [op]))
    # Consecutive runs of low-rate ops (nothing full-rate between them) are one switch: ops of different
    # phases run at different calls, so only each phase's own order counts, and it is kept.
    merged: list = []
    for kind, items in out:
        if kind == "phases" and merged and merged[-1][0] == "phases":
            groups = {p: list(g) for p, g in merged[-1][1]}
            for p, g in items:
                groups.setdefault(p, []).extend(g)
            merged[-1] = ("phases", sorted(groups.items()))
        else:
            merged.append((kind, items))
    out = merged
    for owner, c in extras:
        run = next(items for kind, items in out if kind == "phases" and any(o.name == owner for _, g in items for o in g))
        at = next((i for i, (p, _) in enumerate(run) if p >= c.phase), len(run))
        if at < len(run) and run[at][0] == c.phase:
            group = run[at][1]
            own = [i for i, o in enumerate(group) if o.name == owner]
            group.insert(own[0] + 1 if own else 0, c)
        else:
            run.insert(at, (c.phase, [c]))
    return tuple((kind, tuple(items) if kind == "ops" else tuple((p, tuple(g)) for p, g in items))
                 for kind, items in out)


def _c_text(op: IsrOp) -> str:
    """The C fragments the template prints for ``op`` (templates/servo.c.j2's ``emit``, branch by branch)."""
    if op.kind == "input":
        body: tuple[str, ...] = (op.lo_c, op.hi_c)
    elif op.statements_c:
        body = op.statements_c
    elif op.exact_c:
        body = (op.quiet_c, op.exact_c, *op.output_c)
    else:
        body = (op.acc_init_c, *(t.args_c for t in op.c_terms), op.quiet_c, op.hold_c, op.clamp_c, *op.output_c)
    return "\n".join((*body, *op.follow_c, *op.history_update))


def _place_windows(segments: tuple, histories: list[History]) -> tuple[tuple, tuple[str, ...]]:
    """Each ring's window pointer declared where it is read: at the step's top when a full-rate op
    reads it, else at the top of each phase's block whose ops read it, and nowhere else.

    A pointer made at the top is live (a register, or a stack slot) through the whole step, and is
    made at every call, while most rings are read in one or two phases of ten.  Made in the phase's
    block it points where the top's would: a full-rate ring is written after its last reader
    (:func:`_write_early`; a switch's reader is never after it), and a low-rate ring's re-pointing
    after its op's write (:func:`_history`) is ``&member[position]`` with the new position, which is
    what the block computes.  Returns the segments with each phase as (phase, windows_c, ops), and
    the top's declarations."""
    rings = [h for h in histories if h.ring]

    def declaration(h: History) -> str:
        if h.rate > 1:
            return (f"const int32_t *{h.window} = &s->{h.member}[s->{h.position}];   "
                    f"/* {h.signal}: its last {h.depth} computations, oldest first */")
        return (f"const int32_t *const {h.window} = &s->{h.member}[s->{h.position}];   "
                f"/* {h.signal}[n-{h.depth}..n-1] */")

    def used(h: History, ops) -> bool:
        pattern = re.compile(rf"\b{h.window}\b")
        return any(pattern.search(_c_text(op)) for op in ops)

    full_rate = [op for kind, items in segments if kind == "ops" for op in items]
    top = [h for h in rings if used(h, full_rate)]
    placed = []
    for kind, items in segments:
        if kind == "ops":
            placed.append((kind, items))
            continue
        placed.append((kind, tuple((phase, tuple(declaration(h) for h in rings if h not in top and used(h, group)),
                                    group) for phase, group in items)))
    return tuple(placed), tuple(declaration(h) for h in top)
