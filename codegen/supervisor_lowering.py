"""Stage 6, the supervisor's part: its C statements (codegen.supervisor states the rules; both
Python models follow them there), ``<prefix>_out_t.status`` and ``<prefix>_reset``.  Called by
:func:`codegen.lower.lower`; every literal is prepared here, the templates only place the lines."""
from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

from .cformat import c32
from .fixedpoint.network import OpKind
from .supervisor import Supervision

if TYPE_CHECKING:
    from .fixedpoint.quantize import FixedNetwork
    from .lower import History, IsrOp

__all__ = ["STATUS_BITS", "status_statements", "servo_reset_statements", "supervised", "learning_gate",
           "reset_statements", "output_store"]


#: ``<prefix>_out_t.status``: (name, bit, meaning), in bit order.
STATUS_BITS = (
    ("VCM_SATURATED", 0x01, "the VCM command was beyond its DAC range: out->vcm is a rail"),
    ("PZT_SATURATED", 0x02, "the PZT command was beyond its DAC range: out->pzt is a rail"),
    ("ADC_CLIPPED", 0x04, "the error code was at (or beyond) an ADC rail: the error may be larger"),
    ("INPUT_RANGE", 0x08, "in->error or in->reference beyond the ADC's codes (clamped): a wiring or driver fault"),
    ("RECOVERY", 0x10, "the supervisor's recovery: the PZT code 0, the VCM code 0 or the brake's, the feedback "
                       "state zeroed after the call"),
    ("LEARNING_FROZEN", 0x20, "the one-revolution memories did not learn at this call (start-up, a fault, "
                              "its hold-off, or an error beyond the learning bound)"),
)


def status_statements(bits, ops: list[IsrOp], sup: Supervision | None,
                      learn_after: int) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``out->status`` from this call's values (the learning counter before its update), in two parts.

    The bits the inputs decide (ADC clipped, input range, recovery, learning frozen) are one local,
    ``status_in``, computed right after the last input: the ISR then keeps one word live to the end,
    not the raw and clamped inputs (issue [2/4]'s CPU budget).  The outputs add their saturation bits
    after they are computed.  Returns (the early statement, the store of ``out->status``)."""
    macro = {name: m for name, _, _, m in bits}
    error = next(o for o in ops if o.kind == "input" and o.field == "error")
    # each bit a 0/1 comparison times its flag: no branch, so a faulty call costs what any other does
    clipped = ("sv_clipped" if sup and sup.release
               else f"({error.var} == {error.lo_c}) | ({error.var} == {error.hi_c})")
    early = [f"(uint32_t)({clipped}) * {macro['ADC_CLIPPED']}"]
    raw = " | ".join(f"((int32_t)in->{o.field} != {o.var})" for o in ops if o.kind == "input")
    early.append(f"(uint32_t)({raw}) * {macro['INPUT_RANGE']}")
    if sup and sup.release:
        early.append(f"(uint32_t)sv_mode * {macro['RECOVERY']}")
    if learn_after:
        # learn_n < learn_after as the sign of learn_n - learn_after (learn_n is within [-holdoff or
        # -revs * rev, learn_after], so the difference cannot overflow), shifted to the flag: one
        # subtraction and two shifts where the comparison took five (``servogen pil``: 2 a call)
        frozen = macro["LEARNING_FROZEN"]
        early.append(f"(((uint32_t)(s->learn_n - INT32_C({learn_after})) >> 31) * {frozen})")
    lines = ["/* status (servo.h): the bits the inputs decide; the outputs add theirs */",
             "const int32_t status_in = (int32_t)(" + early[0]]
    lines += [f"    | {t}" for t in early[1:]]
    lines[-1] += ");"
    late = ["(uint32_t)status_in"]
    for op in ops:
        if op.kind == "output" and op.saturate:
            beyond = f"{op.name}_code != {op.name}"
            if sup and sup.release:
                beyond = f"sv_mode == 0 && {beyond}"
            late.append(f"(({beyond}) ? {macro[op.field.upper() + '_SATURATED']} : 0u)")
    store = ["out->status = (uint16_t)(" + late[0]]
    store += [f"    | {t}" for t in late[1:]]
    store[-1] += ");"
    return tuple(lines), tuple(store)


def servo_reset_statements(members, histories: list[History], fixed: FixedNetwork) -> tuple[str, ...]:
    """``<prefix>_reset``: every member back to 0 as ``<prefix>_init`` leaves it, but the
    one-revolution memories (the learned feed-forward: calibration, not state), the ring
    positions and the phase counter that keep them aligned with the disc, the partial sums
    carried from the memories (codegen.carry_lowering: what the kept rings hold), and their
    interpolations' next values and steps (made from the kept rings; a low-rate section's
    interpolation is zeroed with the section's history)."""
    memories = {op.name for op in fixed.ops if op.kind is OpKind.MEMORY}
    memory_reads = {op.name for op in fixed.ops if op.kind is OpKind.INTERP and op.taps[0].signal in memories}
    ring = {h.member: h for h in histories if h.ring}
    lines = []
    for m in members:
        if (m.role in ("phase", "position", "carry", "")
                or (m.role in ("interp_value", "interp_step") and m.signal in memory_reads)
                or (m.role == "ring" and m.signal in memories)):
            continue
        zero = "INT64_C(0)" if m.ctype == "int64_t" else "INT32_C(0)"
        if m.depth > 4 or m.member in ring:
            lines += [f"for (i = 0u; i < {m.depth}u; ++i) {{", f"    s->{m.member}[i] = {zero};", "}"]
        elif m.depth:
            lines += [f"s->{m.member}[{i}] = {zero};" for i in range(m.depth)]
        else:
            lines.append(f"s->{m.member} = {zero};")
    if any(line.startswith("for (") for line in lines):
        lines.insert(0, "unsigned i;")
    return tuple(lines)


def _at_rail(code: str, sup: Supervision) -> str:
    """1 when the clamped error code ``code`` is at either ADC rail, by one unsigned comparison: it is
    in [lo, hi], so at a rail exactly when ``code - (lo + 1)``, as unsigned, is not below ``hi - lo - 1``."""
    return f"(int32_t)((uint32_t)({code} - {c32(sup.lo + 1)}) >= UINT32_C({sup.hi - sup.lo - 1}))"


def supervised(error: IsrOp, sup: Supervision, learn_after: int) -> IsrOp:
    """The error input followed by the supervisor's update (codegen.supervisor: the same rules).

    The counter is computed into a local and stored once, and the mode is no member but the
    counter's range (``sv_n >= enter``), a local that every later reader (the outputs, ``status``,
    the learning gate, the recovery) reads: the ISR loads the counter once a call and keeps no
    second word in step with it (issue [2/4]'s CPU budget).  ``sv_clipped`` tests both rails with one
    unsigned comparison (:func:`_at_rail`)."""
    e = error.var
    lines: tuple[str, ...] = ()
    if learn_after or sup.release:
        users = " and ".join(u for u, on in (("the recovery's exit", sup.release), ("the learning window", learn_after))
                             if on)
        lines += (f"const int32_t sv_size = {e} < 0 ? -{e} : {e};   /* |error|, for {users} */",)
    if sup.release:
        enter, top = sup.enter, sup.enter + sup.leave
        lines += (
            "/* supervisor: recovery after the error sat at an ADC rail for "
            f"{sup.enter} calls, servo again after {sup.leave} calls within +-{sup.exit_code} */",
            f"const int32_t sv_clipped = {_at_rail(e, sup)};",
            f"/* one counter: servo below {enter} (the clipped calls in a row), recovery from {enter} ({enter} + the "
            f"in-range calls in a row), servo (0) at {top} */",
            f"const int32_t sv_was = (int32_t)(s->sv_n >= INT32_C({enter}));",
            f"const int32_t sv_count = ((sv_was != 0) ? (int32_t)(sv_size <= {c32(sup.exit_code)}) : sv_clipped) != 0",
            f"    ? s->sv_n + INT32_C(1) : ((sv_was != 0) ? INT32_C({enter}) : INT32_C(0));",
            f"const int32_t sv_next = (sv_count == INT32_C({top})) ? INT32_C(0) : sv_count;",
            "s->sv_n = sv_next;",
            f"const int32_t sv_mode = (int32_t)(sv_next >= INT32_C({enter}));",
        )
    if sup.brake_gain:
        # made here, in recovery only, where the error and sv_clipped are at hand, as a product with 0 or 1;
        # the VCM output selects it (output_store).  ``servogen pil`` on the shipped drive, the worst call over
        # every sample (386 without the brake): 389, in phase 1 (the 2DOF's sections, 372 -> 389 by the
        # registers the compiler gives them; the brake's own calls top out at 373).  The forms measured
        # against it: chosen by a conditional, 389; the output stored and then overwritten in recovery, 387 in
        # servo but 399 in recovery; made after the call from in->error (which kept the in and out pointers
        # live through the call), 397; made before the phase switch, 397; into a local instead of the member
        # sv_b (which only this call reads), 392.  |e - e_last| < 2^14 and
        # brake_gain <= config.MAX_BRAKE_GAIN, so the product stays far inside int32_t.
        limit = sup.brake_limit
        lines += (
            "if (sv_mode != 0) {   /* the brake: the VCM code from the error's step, against the lens's motion; "
            "0 when either error is at a rail */",
            f"    s->sv_b = sg_clamp32(({e} - s->sv_e) * INT32_C({sup.brake_gain}), {c32(-limit)}, {c32(limit)})",
            f"        * (INT32_C(1) - (sv_clipped | {_at_rail('s->sv_e', sup)}));",
            f"    s->sv_e = {e};",
            "}",
        )
    return replace(error, follow_c=lines)


def learning_gate(sup: Supervision, learn_after: int, period_first: tuple[str, ...] = ()) -> tuple[str, ...]:
    """The learning counter and the learning window's revolution peaks (codegen.supervisor);
    ``period_first``: statements that open the block of a low-rate period's last call (the shock
    compensation's call, codegen.shock_lowering)."""
    # |e| within the window w = learn_code - room (codegen.supervisor: room, 0 until the window's
    # revolutions are seen); |e| + room stays below 2^14
    size = "sv_size + s->sv_room" if sup.rev else "sv_size"
    recovery = f"(sv_mode != 0) ? {c32(-sup.holdoff)} : " if sup.release else ""
    lines = [f"s->learn_n = {recovery}sg_count_to(s->learn_n, "
             f"({size} <= {c32(sup.learn_code)}) ? INT32_C({learn_after}) : {c32(-sup.revs * sup.rev)});"]
    if not sup.rev:
        return tuple(lines)
    forget = sup.forget
    if forget:
        outside = "sv_mode == 0 && " if sup.release else ""
        lines.append(f"s->sv_bad = ({outside}{size} > {c32(sup.learn_code)}) ? INT32_C(1) : s->sv_bad;")
    forgetting = [
        f"    s->sv_bad_revs = (s->sv_bad != 0) ? sg_count_to(s->sv_bad_revs, INT32_C({forget})) : INT32_C(0);",
        "    s->sv_bad = INT32_C(0);",
        f"    s->sv_clear_n = (s->sv_bad_revs == INT32_C({forget})) ? INT32_C(2) : "
        "(s->sv_clear_n > INT32_C(0)) ? s->sv_clear_n - INT32_C(1) : INT32_C(0);",
        f"    s->sv_bad_revs = (s->sv_bad_revs == INT32_C({forget})) ? INT32_C(0) : s->sv_bad_revs;",
    ] if forget else []
    shift = [f"    s->sv_peaks[{i}] = s->sv_peaks[{i - 1}];" for i in range(sup.revs - 1, 0, -1)]
    least = [f"    least = s->sv_peaks[{i}] < least ? s->sv_peaks[{i}] : least;" for i in range(1, sup.revs)]
    revolution_end = [
        f"if (s->sv_rev_n == INT32_C({sup.rev_steps - 1})) {{   /* a revolution's last call: the window follows its peak */",
        *shift,
        "    s->sv_peaks[0] = s->sv_peak;",
        "    s->sv_peak = INT32_C(0);",
        f"    s->sv_seen = sg_count_to(s->sv_seen, INT32_C({sup.revs}));",
        "    int32_t least = s->sv_peaks[0];",
        *least,
        f"    s->sv_room = (s->sv_seen < INT32_C({sup.revs})) ? INT32_C(0)",
        f"        : {c32(sup.learn_code)} - sg_clamp32(INT32_C({sup.ratio}) * least, {c32(sup.floor_code)}, "
        f"{c32(sup.learn_code)});",
        *forgetting,
        "}",
        f"s->sv_rev_n = sg_ring_next(s->sv_rev_n, INT32_C({sup.rev_steps}));",
    ]
    lines.append("s->sv_peak = sv_size > s->sv_peak ? sv_size : s->sv_peak;")
    if sup.tick == 1:
        return tuple(lines + revolution_end)
    # the counter steps once a low-rate period, at its last phase (s->phase before its own step)
    return tuple(lines + [f"if (s->phase == INT32_C({sup.tick - 1})) {{   /* a period's last call: the revolution "
                          "counter steps */", *("    " + line for line in period_first + tuple(revolution_end)), "}"])


def reset_statements(reset: tuple[str, ...], histories: list[History],
                      integrators: tuple[IsrOp, ...]) -> tuple[str, ...]:
    """Zero every history of ``reset`` (a ring's both halves) and every integrator."""
    lines = []
    for h in histories:
        if h.signal not in reset:
            continue
        zero = "INT64_C(0)" if h.ctype == "int64_t" else "INT32_C(0)"
        lines += [f"s->{h.member}[{i}] = {zero};" for i in range(2 * h.depth if h.ring else h.depth)]
    lines += [f"s->{o.name} = INT64_C(0);" for o in integrators if o.name in reset]
    return tuple(lines)


def output_store(actuator: str, code: str, sup: Supervision | None) -> str:
    """The store of ``actuator``'s DAC code ``code``: in recovery (a supervisor that releases) 0, or
    for the VCM with the brake the brake's code (``sv_b``, made by :func:`supervised`)."""
    if sup is None or not sup.release:
        return f"out->{actuator} = (int16_t)({code});"
    released = "s->sv_b" if sup.brake_gain and actuator == "vcm" else "INT32_C(0)"
    return f"out->{actuator} = (int16_t)(sv_mode != 0 ? {released} : {code});"
