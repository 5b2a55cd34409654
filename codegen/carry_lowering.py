"""Stage 6, for the CPU budget: part of each memory's recursion summed at an earlier call of its period.

A one-revolution memory (``codegen.design.learning.Memory``) computes, once a period of ``rate`` calls,
``M = clamp(round(c0 u + sum_j q_j M[j revolutions' slots back]))``: 14 products in one call, which is
then the ISR's worst (README "On the target").  Its recursion taps read its own ring, which only the
memory itself writes, at its phase: at any other call of the period they hold the same values.  So the
C sums the older half of them (rounded up) at the lightest other phase (:func:`_cost`) into an int64
member ``<memory>_carry``, and the memory's own call starts its accumulator from it (``servogen pil``,
the shipped drive: the worst call 621 -> 604 with seven of thirteen carried).

The integers are the same: the accumulator is an exact int64 sum whose every partial sum is within the
proved ``acc_bound`` whatever the order (the bound is the sum of the terms' bounds), so the carried part
plus the rest is the sum the models compute.  Neither model sees the split (``IsrOp.terms`` keeps every
term; the C emits ``IsrOp.c_terms``), and the carry is scratch the models do not predict: like the
accumulator within one call, what it holds is checked through the memory's value it produces.

A low-rate FIR that reads a full-rate ring (the learning filter Q Q' on the error, 17 products, then
the ISR's worst call) is split the same way, with one difference: the ring moves every call, so a tap
``delay`` samples back at the FIR's call is ``delay - d`` back at the call ``d`` earlier where its carry
is summed (:func:`_rebased`; every carried tap at least one sample back there, so in the ring, which no
call between writes at that slot: it holds the last ``depth`` samples).  Its carry reads the ring that
``servo_reset`` zeroes, so it is zeroed with it (role ``scratch``), where a memory's is kept with its
ring (the shipped drive: 9 of its 17 taps carried, the worst call 566 -> 560).
"""
from __future__ import annotations

from dataclasses import replace

from .fixedpoint.schedule import KNOT_COST

__all__ = ["carry_recursions", "CARRY_SUFFIX"]

#: The state member (and pseudo-op) holding a memory's carried partial sum: ``<memory>_carry``.
CARRY_SUFFIX = "_carry"


def _cost(op) -> int:
    """An op's instructions, roughly, for choosing a phase (PIL, shipped drive: about 3 a product; a
    memory's clamp, hold, forgetting and mirrored ring write about 12 more)."""
    return 3 * len(op.terms) + (12 if op.kind == "memory" else 2)


#: A memory read's knot in :func:`_cost`'s instructions: the scheduler's estimate (a product each),
#: at 3 instructions a product.
KNOT_INSTRUCTIONS = 3 * KNOT_COST

#: A low-rate FIR on a full-rate ring is split when it has at least this many products.
MIN_FIR_TAPS = 8


def _fir_taps(op, rings: frozenset[str]) -> int:
    """How many of a low-rate FIR's oldest terms may be carried: half (rounded up) of its products when
    it reads only full-rate rings (``rings``), by plain products, its delays rising; else 0."""
    terms = op.terms
    if (op.kind != "section" or op.rate <= 1 or len(terms) < MIN_FIR_TAPS or op.exact_c
            or any(t.signal not in rings or not t.x_c for t in terms)
            or [t.delay for t in terms] != sorted(t.delay for t in terms)):
        return 0
    return (len(terms) + 1) // 2


def _rebased(term, calls: int, operand) -> object:
    """``term`` read ``calls`` calls earlier: the same sample, ``calls`` fewer samples back."""
    x_c = operand(term.signal, term.delay - calls)
    return replace(term, args_c=term.args_c.replace(term.x_c, x_c, 1), x_c=x_c,
                   note=f"{term.note}, {calls} call(s) ahead of its use")


def carry_recursions(ops: list, rate: int, rings: frozenset[str], operand,
                     busy: frozenset[int] = frozenset()) -> tuple[list, list]:
    """The ops with each memory's oldest ``ceil(len(recursion) / 2)`` terms, and each long low-rate FIR's
    on a full-rate ring (``rings``, read through ``operand(signal, delay)``), moved to a carry op
    (module doc).

    Returns (the ops, their ``carried`` set: the C's view), and the carry ops (kind ``"carry"``, for the
    phase ``switch`` only; they are not the models' ops).  ``busy``: phases that carry other work the
    ops do not show (the supervisor's revolution end), never chosen.  Memories without at least four
    recursion terms, or a network without low-rate ops, are left as they are."""
    if rate <= 1:
        return ops, []
    load = [0] * rate
    for op in ops:
        if op.rate > 1:
            load[op.phase] += _cost(op)
        if op.kind == "interp":     # its knot (codegen.interp_lowering.interp_knot), made after the carries
            load[op.knot] += KNOT_INSTRUCTIONS
    out, carries = list(ops), []
    for i, op in enumerate(ops):
        own = [j for j, t in enumerate(op.terms) if t.signal == op.name]
        fir = _fir_taps(op, rings)
        if fir:
            moved = fir
        elif op.kind == "memory" and len(own) >= 4 and own == list(range(own[0], len(op.terms))):
            moved = (len(own) + 1) // 2
        else:
            continue
        terms = op.terms[len(op.terms) - moved:]
        # the lightest other phase; among equals the one furthest before the op's (a memory's ring's
        # values are settled since its last write either way; a FIR's carried taps must still be in its
        # ring, at least a sample back, that many calls earlier)
        free = [p for p in range(rate) if p != op.phase and p not in busy
                and (not fir or all(t.delay - (op.phase - p) % rate >= 1 for t in terms))]
        if not free:
            continue
        phase = min(free, key=lambda p: (load[p], (op.phase - p) % rate))
        load[phase] += 3 * moved + 2
        load[op.phase] -= 3 * moved
        name = f"{op.name}{CARRY_SUFFIX}"
        ahead = (op.phase - phase) % rate
        if fir:
            terms = tuple(_rebased(t, ahead, operand) for t in terms)
            what = (f"{moved} of {op.name}'s taps (its oldest), summed {ahead} call(s) before its next "
                    f"computation (block {op.block})")
            why = ("the ring they read holds the same samples then, each that many calls less far back: the "
                   "same integers (codegen.carry_lowering); servo_reset zeroes it with the ring")
        else:
            what = f"{moved} of {op.name}'s recursion terms (its oldest), summed for its next computation (block {op.block})"
            why = (f"{op.name}'s ring is written only at n = {op.phase}, so they read what it will: the same "
                   "integers (codegen.carry_lowering)")
        doc = (f"{name}: {what}", f"  computed at calls n = {phase} (mod {rate}); {why}")
        carries.append(replace(op, name=name, kind="carry", terms=terms, phase=phase, var=f"s->{name}",
                               acc_init_c="0", doc=doc, history_update=(), hold_c="", quiet_c="",
                               follow_c=(), output_c=()))
        out[i] = replace(op, carried=moved, acc_init_c=f"s->{name}",
                         doc=op.doc + (f"  the last {moved} terms summed at calls n = {phase} (mod {rate}) "
                                       f"into {name}",))
    return out, carries
