"""The low-rate schedule: the learning chain's phases and the carries, chosen against one load."""
from __future__ import annotations

import itertools
from dataclasses import replace

import pytest

from codegen.errors import RealizationError
from codegen.fixedpoint import schedule
from codegen.fixedpoint.network import Carry, Op, OpKind, Tap

RATE = 5


def _section(name: str, source: str, taps: int, recursion: int = 0, full_rate: bool = False) -> Op:
    step = 1 if full_rate else RATE
    own = tuple(Tap(name, RATE * d) for d in range(1, recursion + 1))
    return Op(name=name, kind=OpKind.SECTION, taps=tuple(Tap(source, step * d) for d in range(taps)) + own,
              coefs=(0.1,) * (taps + recursion), block="learn", label="", domain="adc", rate=RATE)


def _learning(phase: int) -> list[Op]:
    """A full-rate error, a 12-tap FIR on it, three sections and a memory with a 6-tap recursion."""
    error = Op(name="e", kind=OpKind.INPUT, taps=(), coefs=(), block="", label="", domain="adc", source="error")
    chain = [_section("fir", "e", 12, full_rate=True), _section("s1", "fir", 3, 2),
             _section("s2", "s1", 3, 2), _section("s3", "s2", 3, 2)]
    memory = Op(name="m", kind=OpKind.MEMORY, taps=(Tap("s3", 0),) + tuple(Tap("m", 100 + RATE * d) for d in range(6)),
                coefs=(0.1,) * 7, block="mem", label="", domain="adc", rate=RATE, phase=phase)
    return [error] + chain + [memory]


def _loads(ops: list[Op], carries, busy: frozenset[int]) -> list[int]:
    """The scheduler's load of each phase, recomputed from its result."""
    full_rate = {op.name for op in ops if op.rate == 1}
    stores = schedule._stores(ops, RATE)
    load = [0] * RATE
    for p in busy:
        load[p] += schedule.REVOLUTION_END_INSTRUCTIONS
    moved = {c.op: c.terms for c in carries}
    for op in ops:
        if op.rate > 1:
            assert moved.get(op.name, 0) == schedule.carried_terms(op, full_rate)
            load[op.phase] += schedule._instructions(op, moved.get(op.name, 0), stores[op.name])
            if op.kind is OpKind.MEMORY:
                load[(op.phase - 1) % RATE] += schedule.KNOT_INSTRUCTIONS
    for c in carries:
        load[c.phase] += schedule._carry_instructions(c.terms)
    return load


@pytest.mark.parametrize("memory_phase, busy", [(0, frozenset()), (0, frozenset({4})), (1, frozenset({0}))])
def test_the_carries_and_the_chain_take_the_least_worst_load(memory_phase, busy):
    """schedule_low_rate: every carry off its op's phase and the busy one, a FIR's carried taps still a
    sample back at the carry's call; and the worst phase's load is the least of every placement of the
    chain over non-decreasing phases after the memory's, with every placement of the carries (checked by
    enumerating them all). The previous scheduler put the FIR's carry on a phase the chain had filled:
    the 2x-crossover mini-ODD's worst call, 400 instructions (README "On the target")."""
    ops = _learning(memory_phase)
    out, carries = schedule.schedule_low_rate(ops, RATE, busy=busy)
    placed = {op.name: op for op in out}
    assert {c.op: c.terms for c in carries} == {"fir": 6, "m": 3}
    for c in carries:
        op = placed[c.op]
        assert c.phase != op.phase and c.phase not in busy
        ahead = (op.phase - c.phase) % RATE
        assert all(t.delay - ahead >= 1 for t in op.taps[-c.terms:] if op.kind is not OpKind.MEMORY)
    chain = ["fir", "s1", "s2", "s3"]
    phases = [placed[n].phase for n in chain]
    assert phases == sorted(phases) and phases[-1] > memory_phase
    assert [t.delay for t in placed["fir"].taps] == [d + placed["fir"].phase for d in range(12)]
    worst = max(_loads(out, carries, busy))

    best = None
    for chosen in itertools.combinations_with_replacement(range(memory_phase + 1, RATE), len(chain)):
        at = dict(zip(chain, chosen))
        trial = [replace(op, phase=at[op.name], taps=tuple(Tap(t.signal, t.delay + at[op.name]) if t.signal == "e"
                                                           else t for t in op.taps)) if op.name in at else op
                 for op in ops]
        fir, memory = trial[1], trial[-1]
        for pf, pm in itertools.product(range(RATE), repeat=2):
            trial_carries = [Carry("fir", 6, pf), Carry("m", 3, pm)]
            if (pf == fir.phase or pm == memory.phase or {pf, pm} & busy
                    or any(t.delay - (fir.phase - pf) % RATE < 1 for t in fir.taps[-6:])):
                continue
            got = max(_loads(trial, trial_carries, busy))
            best = got if best is None else min(best, got)
    assert worst == best


def test_a_learning_that_cannot_spread_is_refused():
    """No placement computes the memory's source after the memory's phase when the memory runs at the
    period's last call: the decimation named."""
    with pytest.raises(RealizationError, match="controller.zpetc.decimation = 5"):
        schedule.schedule_low_rate(_learning(RATE - 1), RATE)


def test_past_the_combinations_each_carry_takes_the_lightest_phase_it_may(monkeypatch):
    """Beyond MAX_CARRY_COMBINATIONS the carries are placed one at a time, the largest first, each to the
    lightest phase it may take: still off its op's phase and the busy one, and here as light as the
    exhaustive choice."""
    ops = _learning(0)
    exhaustive = max(_loads(*schedule.schedule_low_rate(ops, RATE, busy=frozenset({4})), frozenset({4})))
    monkeypatch.setattr(schedule, "MAX_CARRY_COMBINATIONS", 1)
    out, carries = schedule.schedule_low_rate(ops, RATE, busy=frozenset({4}))
    placed = {op.name: op for op in out}
    assert all(c.phase not in (placed[c.op].phase, 4) for c in carries)
    assert max(_loads(out, carries, frozenset({4}))) == exhaustive


def test_a_carry_with_no_call_to_take_is_refused():
    """With two calls a period, the memory at the first and the revolution's end at the second, the
    memory's carry has no call to take, and so has the FIR's wherever the chain puts it: refused, naming
    one."""
    with pytest.raises(RealizationError, match=r"^(m|fir): no call of its period may sum its carry"):
        schedule.schedule_low_rate([_retimed(op, 2) for op in _learning(0)], 2, busy=frozenset({1}))


def _retimed(op: Op, rate: int) -> Op:
    """``op`` in a network of rate ``rate`` (its low-rate taps' delays rescaled)."""
    if op.rate == 1:
        return op
    taps = tuple(t if t.signal == "e" else Tap(t.signal, t.delay // RATE * rate) for t in op.taps)
    return replace(op, rate=rate, taps=taps)
