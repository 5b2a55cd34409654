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
"""
from __future__ import annotations

from dataclasses import replace

__all__ = ["carry_recursions", "CARRY_SUFFIX"]

#: The state member (and pseudo-op) holding a memory's carried partial sum: ``<memory>_carry``.
CARRY_SUFFIX = "_carry"


def _cost(op) -> int:
    """An op's instructions, roughly, for choosing a phase (PIL, shipped drive: about 3 a product; a
    memory's clamp, hold, forgetting and mirrored ring write about 12 more)."""
    return 3 * len(op.terms) + (12 if op.kind == "memory" else 2)


def carry_recursions(ops: list, rate: int, busy: frozenset[int] = frozenset()) -> tuple[list, list]:
    """The ops with each memory's oldest ``ceil(len(recursion) / 2)`` terms moved to a carry op (module doc).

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
    out, carries = list(ops), []
    for i, op in enumerate(ops):
        own = [j for j, t in enumerate(op.terms) if t.signal == op.name]
        if op.kind != "memory" or len(own) < 4 or own != list(range(own[0], len(op.terms))):
            continue
        moved = (len(own) + 1) // 2
        # the lightest other phase; among equals the one furthest before the memory's (its ring's values
        # are settled since the memory's last write either way)
        free = [p for p in range(rate) if p != op.phase and p not in busy]
        if not free:
            continue
        phase = min(free, key=lambda p: (load[p], (op.phase - p) % rate))
        load[phase] += 3 * moved + 2
        load[op.phase] -= 3 * moved
        name = f"{op.name}{CARRY_SUFFIX}"
        terms = op.terms[len(op.terms) - moved:]
        doc = (f"{name}: {moved} of {op.name}'s recursion terms (its oldest), summed for its next computation "
               f"(block {op.block})",
               f"  computed at calls n = {phase} (mod {rate}); {op.name}'s ring is written only at n = "
               f"{op.phase}, so they read what it will: the same integers (codegen.carry_lowering)")
        carries.append(replace(op, name=name, kind="carry", terms=terms, phase=phase, var=f"s->{name}",
                               acc_init_c="0", doc=doc, history_update=(), hold_c="", quiet_c="",
                               follow_c=(), output_c=()))
        out[i] = replace(op, carried=moved, acc_init_c=f"s->{name}",
                         doc=op.doc + (f"  the last {moved} terms summed at calls n = {phase} (mod {rate}) "
                                       f"into {name}",))
    return out, carries
