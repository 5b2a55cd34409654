"""Stage 6, for the CPU budget: part of each memory's recursion summed at an earlier call of its period.

A one-revolution memory (``codegen.design.learning.Memory``) computes, once a period of ``rate`` calls,
``M = clamp(round(c0 u + sum_j q_j M[j revolutions' slots back]))``: 14 products in one call, which is
then the ISR's worst (README "On the target").  Its recursion taps read its own ring, which only the
memory itself writes, at its phase: at any other call of the period they hold the same values.  So the
C sums the older half of them (rounded up) at another phase into an int64 member ``<memory>_carry``, and the memory's own call starts its accumulator from it (``servogen pil``,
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

Which ops are split, how many terms, and at which call: the scheduler's choice, made with the ops'
phases against one load (``Network.carries``, :func:`codegen.fixedpoint.schedule.schedule_low_rate`);
this module lowers it.
"""
from __future__ import annotations

from dataclasses import replace

__all__ = ["carry_recursions", "CARRY_SUFFIX"]

#: The state member (and pseudo-op) holding a memory's carried partial sum: ``<memory>_carry``.
CARRY_SUFFIX = "_carry"


def _rebased(term, calls: int, operand) -> object:
    """``term`` read ``calls`` calls earlier: the same sample, ``calls`` fewer samples back."""
    x_c = operand(term.signal, term.delay - calls)
    return replace(term, args_c=term.args_c.replace(term.x_c, x_c, 1), x_c=x_c,
                   note=f"{term.note}, {calls} call(s) ahead of its use")


def carry_recursions(ops: list, rate: int, plan, rings: frozenset[str], operand,
                     busy: frozenset[int] = frozenset()) -> tuple[list, list]:
    """The ops with each planned carry's terms (``plan``: ``Network.carries``, each op's last
    ``terms``) moved to a carry op (module doc); a FIR's read on the full-rate rings (``rings``) through
    ``operand(signal, delay)``, that many calls less far back.

    Returns (the ops, their ``carried`` set: the C's view), and the carry ops (kind ``"carry"``, for the
    phase ``switch`` only; they are not the models' ops).  The plan's phases and terms are the
    scheduler's (it checks them); this checks what only the lowering sees: ``busy``, the phases that carry
    other work the ops do not show (the supervisor's revolution end, which ``relowered`` may change), and
    a FIR's terms plain products on the rings."""
    if rate <= 1 or not plan:
        return ops, []
    index = {op.name: i for i, op in enumerate(ops)}
    out, carries = list(ops), []
    for c in plan:
        op = ops[index[c.op]]
        moved, phase = c.terms, c.phase
        terms = op.terms[len(op.terms) - moved:]
        memory = op.kind == "memory"
        ahead = (op.phase - phase) % rate
        if phase in busy or op.exact_c or (not memory and any(t.signal not in rings or not t.x_c for t in terms)):
            raise ValueError(f"{op.name}: its planned carry ({moved} terms at calls n = {phase} (mod {rate})) "
                             "cannot be lowered")
        name = f"{op.name}{CARRY_SUFFIX}"
        if not memory:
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
        out[index[c.op]] = replace(op, carried=moved, acc_init_c=f"s->{name}",
                                   doc=op.doc + (f"  the last {moved} terms summed at calls n = {phase} (mod {rate}) "
                                                 f"into {name}",))
    return out, carries
