"""Stage 5a, last step: which call of each period runs each low-rate op, and each carry.

With the ZPET learning at fs / R (``controller.zpetc.decimation``) the ISR's
worst call is what the CPU budget limits, so the learning's work is spread
over the R calls of its period; the semantics of the result are
:class:`codegen.fixedpoint.network.Network`'s.  The C splits the longest of
these ops (:class:`codegen.fixedpoint.network.Carry`, lowered by
:mod:`codegen.carry_lowering`): part of their sums is made at another call,
so where those parts go is chosen here too, with the phases, against one
load (:func:`schedule_low_rate`).
"""
from __future__ import annotations

import itertools
from dataclasses import replace

from ..errors import RealizationError
from .network import Carry, Op, OpKind, Tap

__all__ = ["schedule_low_rate", "carried_terms"]

# The load of a call, in Cortex-M4 instructions: the worst call of each phase (n mod R) in
# ``periodic_disturbance`` on the emulated Cortex-M4, fitted by least squares to the phase's products,
# history stores, sections, memories, carries, knots and revolution end over 100 phases (the shipped
# mini-ODD and examples/mini_odd_2x.toml, each under five placements; rms 5.4).  The fit is loose (the
# counts are nearly collinear and gcc's registers move with the placement): these are the constants that
# placed both drives best of the fits measured (README "The ISR's cost", *The schedule*;
# examples/schedule_fit.py measures and refits them).
#: one product into the accumulator of a section or a memory (a load, a multiply-accumulate)
PRODUCT_INSTRUCTIONS = 4
#: one store of a low-rate op's history (its new value, each shift of its older ones)
HISTORY_INSTRUCTIONS = 2
#: a section's own, beyond them (the fit's: the rounding's cost is in its stores)
SECTION_INSTRUCTIONS = -4
#: a memory's clamp, hold, forgetting and mirrored ring write, beyond its products and stores
MEMORY_INSTRUCTIONS = 13
#: a carry's accumulator load and store, and (in halves) each of its products: ring reads that need no
#: history store
CARRY_INSTRUCTIONS = 6
CARRY_PRODUCT_HALVES = 5
#: A read's knot (README contract item 8: the next period's step, made at the call before a memory's
#: write, or at the call a pinned block's last section computes).  Counted, it moves a learning
#: section off the knot's phase.
KNOT_INSTRUCTIONS = 5
#: The supervisor's revolution end (``busy``: its counter's step, the learning gate, the window's
#: update at a revolution's last call)
REVOLUTION_END_INSTRUCTIONS = 54
#: A low-rate FIR on a full-rate ring is split when it has at least this many products.
MIN_FIR_TAPS = 8
#: Carry placements tried exhaustively up to this many combinations, else each carry in turn (largest
#: first) to the lightest phase it may take.
MAX_CARRY_COMBINATIONS = 4096


def carried_terms(op: Op, full_rate: set[str] | frozenset[str]) -> int:
    """How many of a low-rate op's last taps its carry sums, 0 for none.  A memory with at least four
    recursion taps, all after its other taps: the older half (rounded up), since only its own call writes
    its ring, so at any call of the period they read the same values.  A FIR (a section with no
    recursion) of at least :data:`MIN_FIR_TAPS` taps, all on full-rate signals with their delays rising:
    its older half, each read as many samples less far back as its carry's call is earlier."""
    if op.rate <= 1:
        return 0
    if op.kind is OpKind.MEMORY:
        own = [i for i, t in enumerate(op.taps) if t.signal == op.name]
        return (len(own) + 1) // 2 if len(own) >= 4 and own == list(range(own[0], len(op.taps))) else 0
    delays = [t.delay for t in op.taps]
    if (op.kind is OpKind.SECTION and len(op.taps) >= MIN_FIR_TAPS and delays == sorted(delays)
            and all(t.signal in full_rate for t in op.taps)):
        return (len(op.taps) + 1) // 2
    return 0


def _instructions(op: Op, carried: int, stores: int) -> int:
    """``op``'s load at its call: its products but the ``carried``, and its history's ``stores``."""
    fixed = MEMORY_INSTRUCTIONS if op.kind is OpKind.MEMORY else SECTION_INSTRUCTIONS
    return fixed + PRODUCT_INSTRUCTIONS * (len(op.taps) - carried) + HISTORY_INSTRUCTIONS * stores


def _carry_instructions(carried: int) -> int:
    return CARRY_INSTRUCTIONS + CARRY_PRODUCT_HALVES * carried // 2


def _stores(ops: list[Op], rate: int) -> dict[str, int]:
    """Each low-rate op's history stores: its value, and each older computation a tap reads (a section's
    two at most, then a ring: a memory's four)."""
    depth: dict[str, int] = {}
    for op in ops:
        for t in op.taps:
            depth[t.signal] = max(depth.get(t.signal, 0), t.delay // max(rate, 1))
    return {op.name: 4 if op.kind is OpKind.MEMORY else 1 + min(depth.get(op.name, 0), 2)
            for op in ops if op.rate > 1}


def schedule_low_rate(ops: list[Op], rate: int, pins: dict[str, int] | None = None,
                      busy: frozenset[int] = frozenset()) -> tuple[list[Op], list[Carry]]:
    """The low-rate ops moved together and given phases, and their carries.

    The worst call is what the CPU budget limits, so the work is spread: the memories
    keep their phases (the design's) and run last, each taking its source from the
    previous period (codegen.design.learning.Memory's lag counts it), and each read's
    knot loads the call before its memory's.  ``pins``: the blocks read at the full
    rate (the 2DOF at the learning's rate) and the phase at which each one's last
    section computes, its read's knot (the design's: :mod:`codegen.design.lowrate_twodof`);
    each block's sections go over phases ``0 .. pin`` in order, each to the least-loaded
    phase it may take, the last to the pin, the blocks of the earliest pins first.
    Then the learning chain keeps its order over non-decreasing phases, and each carry
    (:func:`carried_terms`) goes to a phase other than its op's and not in ``busy``
    (the supervisor's revolution end); of the chain's placements (each op to the
    current phase unless that takes the phase past a limit, for every limit) and the
    carries' phases, the one whose loads, largest first, are least.  An op that reads a
    full-rate signal reads it ``phase`` samples further back, so it sees the period's
    first call; a FIR's carry reads its taps that many calls less far back, each at
    least one sample back then.  The pinned blocks' ops are moved to where the first of
    them was, the learning's to where its first op was.
    """
    pins = pins or {}
    low = [op for op in ops if op.rate > 1]
    if not low:
        return ops, []
    memories = [op for op in low if op.kind is OpKind.MEMORY]
    pinned = [op for op in low if op.block in pins and op.kind is not OpKind.MEMORY]
    chain = [op for op in low if op.kind is not OpKind.MEMORY and op.block not in pins]
    full_rate = {op.name for op in ops if op.rate == 1}
    carried = {op.name: carried_terms(op, full_rate) for op in low}
    stores = _stores(ops, rate)
    cost = {op.name: _instructions(op, carried[op.name], stores[op.name]) for op in low}
    base = [0] * rate
    for m in memories:
        base[m.phase] += cost[m.name]
        base[(m.phase - 1) % rate] += KNOT_INSTRUCTIONS     # its read's knot, the call before its write
    for pin in pins.values():
        base[pin] += KNOT_INSTRUCTIONS                      # a section read's knot, right after the section
    for p in busy:
        base[p] += REVOLUTION_END_INSTRUCTIONS

    def placed_at(op: Op, phase: int) -> Op:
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
            phase = pin if i == len(own) - 1 else min(range(lowest, pin + 1), key=lambda p: (base[p], p))
            base[phase] += cost[op.name]
            where[op.name] = placed_at(op, phase)
            lowest = phase
    fixed = [where[op.name] for op in pinned]
    best = _balanced(chain, memories, base, cost, carried, rate, busy, placed_at)
    if best is None:
        raise RealizationError(f"{memories[0].name}: no placement of the learning over "
                               f"controller.zpetc.decimation = {rate} calls computes its source after the "
                               f"memory's phase ({memories[0].phase}): the learning is too short to spread; "
                               "choose a smaller decimation")
    phased, carries = best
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
    return out, carries


def _chain_at(chain: list[Op], base: list[int], cost: dict[str, int],
              limit: int) -> tuple[tuple[int, ...], list[int]]:
    """Each chain op's phase, in order (the current phase unless it is loaded and the op would take it
    more than half its cost past ``limit``), and the phases' loads then."""
    load, phases, phase = list(base), [], 0
    for op in chain:
        while phase < len(load) - 1 and load[phase] > 0 and 2 * load[phase] + cost[op.name] > 2 * limit:
            phase += 1
        load[phase] += cost[op.name]
        phases.append(phase)
    return tuple(phases), load


def _balanced(chain, memories, base, cost, carried, rate, busy, placed_at):
    """The chain placed and the carries' phases chosen (:func:`schedule_low_rate`): ``(ops, carries)``,
    or None if no placement computes every memory's source after the memory's phase.  A placement
    that leaves a carry no phase is passed over; if every one does, the drive is refused, naming it."""
    total = sum(base) + sum(cost[op.name] for op in chain)
    seen: set[tuple[int, ...]] = set()
    best, best_key, homeless = None, None, None
    for limit in range(0, total + 1):
        phases, load = _chain_at(chain, base, cost, limit)
        if phases in seen:
            continue
        seen.add(phases)
        placed = {op.name: placed_at(op, p) for op, p in zip(chain, phases)}
        if any(placed[m.taps[0].signal].phase <= m.phase for m in memories if m.taps[0].signal in placed):
            continue    # the design's lag counts a period between a memory and its source (learning.Memory)
        split = [placed.get(op.name, op) for op in chain + memories if carried[op.name]]
        options = [_carry_phases(op, carried[op.name], rate, busy) for op in split]
        if any(not o for o in options):
            homeless = next(op for op, o in zip(split, options) if not o)
            continue
        key, chosen = _carry_choice(load, [_carry_instructions(carried[op.name]) for op in split], options)
        if best_key is None or key < best_key:
            best_key = key
            best = ([placed[op.name] for op in chain],
                    [Carry(op=op.name, terms=carried[op.name], phase=p) for op, p in zip(split, chosen)])
    if best is None and homeless is not None:
        raise RealizationError(f"{homeless.name}: no call of its period may sum its carry; choose a smaller "
                               "controller.zpetc.decimation")
    return best


def _carry_phases(op: Op, terms: int, rate: int, busy: frozenset[int]) -> list[int]:
    """The phases ``op``'s carry may take: not its own, not busy, and a FIR's carried taps (its last
    ``terms``) each at least one sample back that many calls before the op's call."""
    late = op.taps[len(op.taps) - terms:]
    fir = op.kind is not OpKind.MEMORY
    return [p for p in range(rate) if p != op.phase and p not in busy
            and (not fir or all(t.delay - (op.phase - p) % rate >= 1 for t in late))]


def _carry_choice(load: list[int], sizes: list[int], options: list[list[int]]):
    """The carries' phases whose loads, sorted largest first, are least (then the first in order)."""
    def key(chosen) -> tuple[int, ...]:
        after = list(load)
        for size, p in zip(sizes, chosen):
            after[p] += size
        return tuple(sorted(after, reverse=True))

    count = 1
    for o in options:
        count *= len(o)
    if count <= MAX_CARRY_COMBINATIONS:
        return min((key(c), c) for c in itertools.product(*options))
    chosen = [0] * len(sizes)
    after = list(load)
    for i in sorted(range(len(sizes)), key=lambda i: -sizes[i]):
        chosen[i] = min(options[i], key=lambda p: (after[p], p))
        after[chosen[i]] += sizes[i]
    return key(chosen), tuple(chosen)
