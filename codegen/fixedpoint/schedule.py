"""Stage 5a, last step: which call of each period runs each low-rate op.

With the ZPET learning at fs / R (``controller.zpetc.decimation``) the ISR's
worst call is what the CPU budget limits, so the learning's work is spread
over the R calls of its period; the semantics of the result are
:class:`codegen.fixedpoint.network.Network`'s.
"""
from __future__ import annotations

from dataclasses import replace

from ..errors import RealizationError
from .network import Op, OpKind, Tap

__all__ = ["schedule_low_rate", "KNOT_COST"]

#: A memory read's knot (README contract item 8: the next period's step, made at the call before the
#: memory's write), in this cost's units (a product each): two products, a rounding and two stores.
#: Counted, it moves a learning section off the knot's phase (the shipped drive: ``vcm_zpetc_s6``
#: from phase 4, beside the PZT read's knot, to phase 6; ``servogen pil`` 494 / 526 -> 492 / 513).
KNOT_COST = 4


def schedule_low_rate(ops: list[Op], rate: int, pins: dict[str, int] | None = None) -> list[Op]:
    """The low-rate ops moved together and given phases.

    The worst call is what the CPU budget limits, so the work is spread: the memories
    keep their phases (the design's) and run last, each taking its source from the
    previous period (codegen.design.learning.Memory's lag counts it), and each read's
    knot loads the call before its memory's (:data:`KNOT_COST`).  ``pins``: the blocks
    read at the full rate (the 2DOF at the learning's rate) and the phase at which each
    one's last section computes, its read's knot (the design's:
    :mod:`codegen.design.lowrate_twodof`); each block's sections go over phases
    ``0 .. pin`` in order, each to the least-loaded phase it may take, the last to the
    pin, the blocks of the earliest pins first.  Then the learning chain keeps its order over non-decreasing phases, each op
    where the load so far leaves it nearest the mean (its cost: its products).  An op
    that reads a full-rate signal reads it ``phase`` samples further back, so it sees
    the period's first call.  The pinned blocks' ops are moved to where the first of
    them was, the learning's to where its first op was.
    """
    pins = pins or {}
    low = [op for op in ops if op.rate > 1]
    if not low:
        return ops
    memories = [op for op in low if op.kind is OpKind.MEMORY]
    pinned = [op for op in low if op.block in pins and op.kind is not OpKind.MEMORY]
    chain = [op for op in low if op.kind is not OpKind.MEMORY and op.block not in pins]
    cost = {op.name: len(op.taps) + 3 for op in low}
    load = [0.0] * rate
    for m in memories:
        load[m.phase] += cost[m.name]
        load[(m.phase - 1) % rate] += KNOT_COST     # its read's knot, the call before its write
    for pin in pins.values():
        load[pin] += KNOT_COST                      # a section read's knot, right after the section
    mean = (sum(cost.values()) + KNOT_COST * (len(memories) + len(pins))) / rate
    full_rate = {op.name for op in ops if op.rate == 1}

    def placed_at(op: Op, phase: int) -> Op:
        load[phase] += cost[op.name]
        taps = tuple(Tap(t.signal, t.delay + phase) if t.signal in full_rate else t for t in op.taps)
        return replace(op, taps=taps, phase=phase)

    # the block with the fewest phases to choose from is placed first (the 2DOF's feed-forward, pinned
    # at 1, before its reference model, pinned at 2, which then takes the lighter phase 2 for its first
    # section: ``servogen pil`` on the shipped drive, phase 1's worst call 391 -> 377 over all samples); the ops keep
    # the network's order
    where: dict[str, Op] = {}
    for block, pin in sorted(pins.items(), key=lambda bp: bp[1]):
        own = [op for op in pinned if op.block == block]
        lowest = 0
        for i, op in enumerate(own):
            phase = pin if i == len(own) - 1 else min(range(lowest, pin + 1), key=lambda p: (load[p], p))
            where[op.name] = placed_at(op, phase)
            lowest = phase
    fixed = [where[op.name] for op in pinned]
    phased, phase = [], 0
    for op in chain:
        while phase < rate - 1 and load[phase] > 0 and load[phase] + cost[op.name] / 2 > mean:
            phase += 1
        phased.append(placed_at(op, phase))
    placed = {op.name: op for op in phased}
    for m in memories:
        src = placed[m.taps[0].signal]
        if src.phase <= m.phase:    # the design's lag counts a period between them (learning.Memory)
            raise RealizationError(f"{m.name}: its source {src.name} fits in phase {src.phase}, not after the "
                                   f"memory's ({m.phase}): the learning is too short to spread over "
                                   f"controller.zpetc.decimation = {rate} calls; choose a smaller decimation")
    runs = [(set(o.name for o in pinned), fixed),
            (set(o.name for o in chain + memories), phased + sorted(memories, key=lambda m: m.phase))]
    out: list[Op] = []
    for op in ops:
        run = next((r for r in runs if op.name in r[0]), None)
        if run is None:
            out.append(op)
        elif run[1] is not None:
            out.extend(run[1])
            runs[runs.index(run)] = (run[0], None)
    return out
