"""The bit-true Python integer model of the emitted ISR.

Written from the :class:`~codegen.lower.IsrProgram` alone, independently of
the C (it never reads the templates or the generated text), with the
arithmetic of :mod:`codegen.fixedpoint.arith`.  Python integers do not
overflow, so the model also *checks* the overflow proof: every stored value
and every partial sum of every accumulator, in the order the C adds them and
with the rounding offset, is compared with its proved bound, and a violation
raises :class:`ProofViolation` naming the op and the sample.

The ISR's data flow has no feedback between ops within a sample (each op
reads earlier ops and its own past values), so the model runs op by op over
the whole recording: the non-recursive part of each op with exact
integer arrays, the recursion in a plain loop.  The result is the same as
running sample by sample.  A low-rate op runs over the calls at which it
computes (its recursion counts those) and is then held, so every signal is
an array of its value after each call, and every tap reads it ``delay``
calls back.

One decision does feed back within the ISR: an integrator that holds on its
actuator's DAC code at a rail (:func:`codegen.supervisor.held_calls`) reads
the previous call's output.  The model takes those decisions from recorded
outputs when it is given them (the C's: the comparison then shows the
model's own outputs imply the same decisions), and otherwise runs to the
fixed point of its own outputs (:func:`codegen.supervisor.settle_holds`).
The shock compensation's window (:mod:`codegen.shock`) restarts on the
call's status, whose saturation bits follow from the outputs too: the model
takes it from the C's status when given it, and otherwise runs to the fixed
point of its own, the same way.  Its changes move the integrators after the
call: an integrator's value *at* the call (what the ops of the call read) is
its value before the change, its value *after* the call (its state, and what
later calls read of it) the changed one.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .fixedpoint.arith import round_shift, saturate
from .lower import MAX_SHIFT, IsrOp, IsrProgram
from .shock import ShockTrace, rev_before
from .shock import trace as shock_trace
from .spec import ACTUATORS, Rounding
from .supervisor import SupervisorTrace, at_rail, holds_from, settle_holds, trace

__all__ = ["ProofViolation", "IntegerRun", "run", "state_trace"]


class ProofViolation(ArithmeticError):
    """A value exceeded the bound the generator proved for it (a servogen bug)."""


@dataclass(frozen=True)
class IntegerRun:
    outputs: np.ndarray               #: int16 [n, 2]: vcm, pzt
    signals: dict[str, np.ndarray]    #: every op's value per sample, int64 (outputs before saturation)
    supervisor: SupervisorTrace       #: the supervisor's sequence (no recovery without a supervisor)
    status: np.ndarray                #: uint16 [n]: out.status of every call
    #: each interpolation's step in force after every call (its knot's; ``[n]``, the state's ``_dv``)
    steps: dict[str, np.ndarray] | None = None
    shock: ShockTrace | None = None   #: the shock compensation's sequence (None: none)
    #: an integrator the shock compensation changes: its value after each call (``signals``: at the call)
    after: dict[str, np.ndarray] | None = None


class _Resets:
    """Where recovery zeroed the feedback state (codegen.supervisor): a history of a signal in
    ``signals`` read ``d`` calls back at call ``n`` reads 0 if a recovery call fell in ``[n - d, n - 1]``;
    the recursion of such an op, and an integrator's state, restart from 0 after a recovery call."""

    def __init__(self, sup: SupervisorTrace, signals: frozenset[str]):
        self.recovering = sup.recovering
        self.last = sup.last_reset()
        self.signals = signals

    def mask(self, signal: str, delay: int, calls: np.ndarray) -> np.ndarray | None:
        """bool over ``calls``: the tap reads a zeroed history (None: never)."""
        if not delay or signal not in self.signals or not self.recovering.any():
            return None
        return self.last[calls] >= calls - delay

    def restarts(self, op: IsrOp) -> np.ndarray | None:
        """bool per call: the op's own state is zeroed after it (None: never)."""
        if op.name not in self.signals or op.rate != 1 or not self.recovering.any():
            return None
        return self.recovering


_I64 = (1 << 63) - 1


def _delayed(values, delay: int) -> np.ndarray:
    """``values[n - delay]`` (0 before the recording), as int64 (every value is within a proved int64 bound)."""
    x = np.asarray(values, dtype=np.int64)
    if delay == 0:
        return x
    out = np.zeros_like(x)
    out[delay:] = x[: len(x) - delay]
    return out


def _calls(op: IsrOp, n: int) -> np.ndarray:
    """The calls at which ``op`` computes: all of them, or a low-rate op's every ``rate``-th."""
    return np.arange(op.phase, n, op.rate)


def _held(y: np.ndarray, op: IsrOp, n: int) -> np.ndarray:
    """A low-rate op's computations as its value after each call (held; 0 before the first)."""
    if op.rate == 1:
        return y
    out = np.zeros(n, dtype=np.int64)
    idx = (np.arange(n) - op.phase) // op.rate
    ok = idx >= 0
    out[ok] = np.asarray(y, dtype=np.int64)[idx[ok]]
    return out


def _terms(op: IsrOp, signals: dict[str, list[int]], n: int, mode, resets: _Resets,
           after: dict[str, np.ndarray] | None = None) -> list[np.ndarray]:
    """Each feed-forward term of ``op`` over the calls at which it computes, exact, in C order.

    Every signal is read as its value after each call (a low-rate one held), ``delay``
    calls back.  A term
    is computed in int64 when ``|coefficient| * max|x|`` fits (it always does for a
    proved op whose inputs kept their bounds), else in Python integers.
    """
    out = []
    calls = _calls(op, n)
    for t in op.terms:
        if t.signal == op.name:
            continue
        source = after[t.signal] if t.delay and after and t.signal in after else signals[t.signal]
        x = _delayed(source, t.delay)[calls]
        zeroed = resets.mask(t.signal, t.delay, calls)
        if zeroed is not None:
            x = np.where(zeroed, 0, x)
        peak = int(np.max(np.abs(x))) if len(x) else 0
        if t.wide:
            scale, rounded = 1 << t.shift, False
        elif t.shift >= 0:
            scale, rounded = t.coef << t.shift, False
        else:
            scale, rounded = t.coef, True
        if abs(scale) * peak <= _I64:
            term = x * np.int64(scale)
        else:
            term = x.astype(object) * scale
        if rounded:   # the product rounded into the accumulator (integrator inputs)
            term = np.array([round_shift(int(v), -t.shift, mode) for v in term.tolist()], dtype=object) \
                if term.dtype == object else _round_shift_array(term, -t.shift, mode)
        out.append(term)
    return out


def _round_shift_array(x: np.ndarray, shift: int, mode) -> np.ndarray:
    """:func:`round_shift` elementwise on int64 (numpy's >> is an arithmetic floor shift, as Python's)."""
    if shift == 0:
        return x
    if mode is Rounding.HALF_UP:
        return (x + np.int64(1 << (shift - 1))) >> np.int64(shift)
    if mode is Rounding.FLOOR:
        return x >> np.int64(shift)
    return np.array([round_shift(int(v), shift, mode) for v in x.tolist()], dtype=np.int64)


def _offset(op: IsrOp, mode) -> int:
    """What round half up adds to the accumulator before its shift (the other modes add nothing)."""
    return (1 << (op.shift - 1)) if op.shift > 0 and mode is Rounding.HALF_UP else 0


def _partial_sums(op: IsrOp, terms: list[np.ndarray], n: int, limit: int) -> np.ndarray:
    """Sum the terms in C order, checking every partial sum against ``limit``.

    When the sum of |terms| stays within ``limit`` at every sample (a float64
    shadow with a relative margin), no partial sum can exceed it and int64
    holds them all exactly; otherwise the sum is taken, and checked term by
    term, in Python integers.
    """
    shadow = np.zeros(n)
    for term in terms:
        shadow += np.abs(term.astype(np.float64))
    if all(t.dtype == np.int64 for t in terms) and (n == 0 or float(np.max(shadow)) <= limit * (1 - 1e-9)):
        acc = np.zeros(n, dtype=np.int64)
        for term in terms:
            acc += term
        return acc.astype(object)
    acc = np.zeros(n, dtype=object)
    acc[:] = 0
    for k, term in enumerate(terms):
        acc = acc + term.astype(object)
        worst = max(acc, key=abs, default=0)
        if abs(worst) > limit:
            i = next(i for i, a in enumerate(acc) if abs(a) > limit)
            raise ProofViolation(f"{op.name}: partial sum {k + 1} = {acc[i]} at sample {i} exceeds the "
                                 f"proved accumulator bound")
    return acc


def _check(op: IsrOp, values: np.ndarray, bound: int) -> None:
    worst = int(np.max(np.abs(values))) if len(values) else 0
    if worst > bound:
        idx = int(np.argmax(np.abs(values) > bound))
        raise ProofViolation(f"{op.name}: |value| = {abs(int(values[idx]))} at sample {idx} exceeds "
                             f"the proved bound {bound}")


def _check_own_last(op: IsrOp) -> None:
    seen_own = False
    for t in op.terms:
        if t.signal == op.name:
            seen_own = True
        elif seen_own:
            raise ValueError(f"{op.name}: feed-forward term after a recursive one")


def _rounded(values, shift: int, mode) -> np.ndarray:
    """:func:`round_shift` of every accumulator (int64 when they all fit, else exact)."""
    acc = np.asarray(values)
    if acc.dtype != object or all(-_I64 <= int(v) <= _I64 for v in (acc.min(), acc.max())):
        acc64 = acc.astype(np.int64)
        if mode is not Rounding.HALF_EVEN and (shift == 0 or int(np.max(np.abs(acc64))) < _I64 - (1 << shift)):
            return _round_shift_array(acc64, shift, mode)
    return np.array([round_shift(int(a), shift, mode) for a in acc.tolist()], dtype=np.int64)


def _section(op: IsrOp, signals: dict[str, np.ndarray], n: int, mode, resets: _Resets,
             after: dict[str, np.ndarray] | None = None) -> np.ndarray:
    """A section's (or interpolation's) values at the calls it computes (its recursion counts those)."""
    _check_own_last(op)
    limit = op.acc_bound - _offset(op, mode)
    terms = _terms(op, signals, n, mode, resets, after)
    n = len(_calls(op, n))
    ff = _partial_sums(op, terms, n, limit)
    own = [(t.delay // op.rate, t.coef << t.shift) for t in op.terms if t.signal == op.name]
    shift = op.shift
    if not own:
        return _rounded(ff, shift, mode)
    ff = ff.tolist()
    depth = max(d for d, _ in own)
    restarts = resets.restarts(op)
    restart = set(np.flatnonzero(restarts).tolist()) if restarts is not None else set()
    if mode is not Rounding.HALF_EVEN and [d for d, _ in own] in ([1], [1, 2]):
        return np.array(_first_or_second_order(op, ff, own, limit, shift, mode, restart), dtype=np.int64)
    hist = [0] * depth            # hist[d-1] = y[n-d]
    out = [0] * n
    for i in range(n):
        acc = ff[i]
        for d, c in own:
            acc += c * hist[d - 1]
            if acc > limit or -acc > limit:
                raise ProofViolation(f"{op.name}: accumulator {acc} at sample {i} exceeds the proved bound")
        y = round_shift(acc, shift, mode)
        out[i] = y
        hist.insert(0, y)
        hist.pop()
        if i in restart:
            hist = [0] * depth
    return np.array(out, dtype=np.int64)


def _first_or_second_order(op: IsrOp, ff: list[int], own, limit: int, shift: int, mode,
                           restart: set[int]) -> list[int]:
    """The recursion of a DF-I section of order 1 or 2, unrolled (the same sums, in the same order,
    with every partial sum checked): half up or floor, ``(acc + half) >> shift``; its history
    zeroed after the calls in ``restart``."""
    half = (1 << (shift - 1)) if shift > 0 and mode is Rounding.HALF_UP else 0
    c1 = own[0][1]
    c2 = own[1][1] if len(own) > 1 else 0
    y1 = y2 = 0
    out = []
    append = out.append
    for i, acc in enumerate(ff):
        acc += c1 * y1
        if acc > limit or -acc > limit:
            raise ProofViolation(f"{op.name}: accumulator {acc} at sample {i} exceeds the proved bound")
        if c2:
            acc += c2 * y2
            if acc > limit or -acc > limit:
                raise ProofViolation(f"{op.name}: accumulator {acc} at sample {i} exceeds the proved bound")
        y2 = y1
        y1 = (acc + half) >> shift
        append(y1)
        if restart and i in restart:
            y1 = y2 = 0
    return out


def _interp(op: IsrOp, held: np.ndarray, n: int, rate: int, mode,
            section: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A low-rate signal's interpolation (README contract item 8): at the call ``q`` calls after
    its source's write, ``b + (q + 1) step`` with ``step = round_shift(C a - C b, S)`` of the
    period's slots ``a`` (newer) and ``b``.  A memory's read is ``a`` itself at the period's last
    call (its knot, where the C computes the next period's step from the ring); a section's
    (``section``) has its knot at the write, where the C makes the step from the section's two
    newest computations.  ``held``: the source's value after each call.  Returns the read's values
    and the step in force after each call (the next call's value less this one's)."""
    newer, older = op.terms
    calls = np.arange(n + 1)
    held = np.asarray(held, dtype=np.int64)

    def slot(delay: int) -> np.ndarray:
        idx = calls - delay
        return np.where(idx >= 0, held[np.clip(idx, 0, n - 1)] if n else 0, 0)

    if section:     # the slots as of the window's knot, the section's last write (0 before the first)
        first = calls - (calls - op.knot) % rate
        a = np.where(first >= 0, held[np.clip(first, 0, max(n - 1, 0))] if n else 0, 0)
        b = np.where(first >= rate, held[np.clip(first - rate, 0, max(n - 1, 0))] if n else 0, 0)
    else:
        a, b = slot(newer.delay), slot(older.delay)
    acc = a * np.int64(newer.coef) + b * np.int64(older.coef)      # |C| <= 2^31 / R, |a|, |b| < 2^31
    limit = op.acc_bound - _offset(op, mode)
    if len(acc) and int(np.max(np.abs(acc))) > limit:
        raise ProofViolation(f"{op.name}: its step's accumulator exceeds the proved bound")
    step = _rounded(acc, op.shift, mode)
    if section:
        q = (calls - op.knot) % rate
        values = b + (q + 1) * step
        return values[:n], step[:n]
    q = (calls - (op.knot + 1)) % rate
    values = np.where(q == rate - 1, a, b + (q + 1) * step)
    return values[:n], step[1:]


def _integrator(op: IsrOp, signals: dict[str, list[int]], n: int, mode, resets: _Resets,
                held: np.ndarray | None, after: dict[str, np.ndarray],
                delta: np.ndarray | None = None) -> list[int]:
    """An integrator's values at each call; with ``delta`` (the shock compensation's changes after
    each call) its values after each call go to ``after``."""
    terms = [t.tolist() for t in _terms(op, signals, n, mode, resets, after)]
    changes = delta.tolist() if delta is not None else None
    kept = [0] * n
    hold = held.tolist() if held is not None else [False] * n
    restarts = resets.restarts(op)
    restart = restarts.tolist() if restarts is not None else None
    lo, hi, limit = op.lo, op.hi, op.acc_bound
    value = 0
    out = [0] * n
    for i in range(n):
        acc = value
        for term in terms:
            acc += term[i]
            if acc > limit or -acc > limit:
                raise ProofViolation(f"{op.name}: accumulator {acc} at sample {i} exceeds the proved bound")
        if not hold[i]:
            value = saturate(acc, lo, hi)
        out[i] = value
        if restart is not None and restart[i]:
            value = 0
        if changes is not None:
            value = saturate(value + changes[i], lo, hi)
            kept[i] = value
    if changes is not None:
        after[op.name] = np.array(kept, dtype=np.int64)
    return np.array(out, dtype=np.int64)


def _memory(op: IsrOp, signals: dict[str, list[int]], n: int, mode, resets: _Resets,
            learn_n: np.ndarray, clear: np.ndarray | None) -> list[int]:
    """A one-revolution memory: its recursion reaches back at least ``min delay`` samples,
    so it runs in blocks of that many samples, each block a vector operation.

    With ``max|ff| + sum |c_own| * clamp`` within the proved accumulator bound
    (the proof's own triangle inequality, with the feed-forward part as it
    really was), no partial sum can exceed it and int64 is exact; otherwise
    every partial sum is checked in Python integers."""
    _check_own_last(op)
    limit = op.acc_bound - _offset(op, mode)
    calls = _calls(op, n)
    ff = _partial_sums(op, _terms(op, signals, n, mode, resets), len(calls), limit)
    # not learning (learn_n below the gate: start-up, or frozen by the supervisor): its value of a
    # revolution back, exactly
    holding = learn_n[calls] < op.gate if op.gate else np.zeros(len(calls), dtype=bool)
    # forgotten by the supervisor (codegen.supervisor): 0, before any hold
    clearing = clear[calls] if clear is not None and op.gate else np.zeros(len(calls), dtype=bool)
    back = op.hold_delay // op.rate
    own = [(t.delay // op.rate, t.coef << t.shift) for t in op.terms if t.signal == op.name]
    n = len(calls)
    step = min(d for d, _ in own)
    peak_ff = max((abs(int(v)) for v in ff), default=0)
    fast = peak_ff + sum(abs(c) for _, c in own) * max(abs(op.lo), abs(op.hi)) <= limit
    dtype = np.int64 if fast else object
    ff = np.array(ff, dtype=dtype)
    out = np.zeros(n, dtype=dtype)
    half = 1 << (op.shift - 1) if op.shift > 0 else 0
    for start in range(0, n, step):
        stop = min(n, start + step)
        acc = ff[start:stop].copy()
        for d, c in own:
            lo = start - d
            past = np.zeros(stop - start, dtype=dtype)
            if stop - d > 0:
                first = max(lo, 0)
                past[first - lo:] = out[first:stop - d]
            acc = acc + past * (np.int64(c) if fast else c)
            if not fast:
                worst = max((abs(v) for v in acc), default=0)
                if worst > limit:
                    i = start + next(i for i, v in enumerate(acc) if abs(v) > limit)
                    raise ProofViolation(f"{op.name}: accumulator at sample {i} exceeds the proved bound")
        if fast and mode is Rounding.HALF_UP:
            y = (acc + np.int64(half)) >> np.int64(op.shift) if op.shift else acc
            out[start:stop] = np.clip(y, op.lo, op.hi)
        else:
            out[start:stop] = [saturate(round_shift(int(v), op.shift, mode), op.lo, op.hi) for v in acc]
        held = np.flatnonzero(holding[start:stop]) + start
        if len(held):       # back >= step: a value of an earlier block
            out[held] = np.where(held >= back, out[np.maximum(held - back, 0)], 0)
        out[start:stop][clearing[start:stop]] = 0
    return out.astype(np.int64)


#: Passes of the fixed-point search for the shock compensation's status before the model gives up.
MAX_STATUS_PASSES = 200


def run(program: IsrProgram, inputs: np.ndarray, outputs: np.ndarray | None = None,
        status: np.ndarray | None = None) -> IntegerRun:
    """Run the ISR model over recorded inputs (int16 [n, 2]: error, reference) from reset.

    ``outputs`` (int16 [n, 2], e.g. the C's) gives the integrators' holds (module doc); without it
    they are the fixed point of the model's own outputs.  ``status`` (uint16 [n], the C's) is where
    the shock compensation's search for its status starts (module doc)."""
    inputs = np.asarray(inputs)
    if inputs.ndim != 2 or inputs.shape[1] != 2:
        raise ValueError("inputs must have shape [n, 2]")
    held = {op.hold_on for op in program.ops if op.hold_on}
    if not held or outputs is not None:
        return _settled(program, inputs, holds_from(outputs, held, program.dac_bits) if held else {}, status)
    return settle_holds(lambda h: _settled(program, inputs, h, status), lambda result: result.outputs, held,
                        program.dac_bits, len(inputs))[0]


def _settled(program: IsrProgram, inputs: np.ndarray, holds: dict[str, np.ndarray],
             status: np.ndarray | None) -> IntegerRun:
    """A run whose shock compensation read the status the run puts out (module doc): from ``status``
    (or the inputs' bits alone), then from each run's own, until they agree on every loud bit."""
    comp = program.shock
    result = _run(program, inputs, holds, status)
    if comp is None or not result.shock.iv_n.any():
        return result     # never armed (nothing clipped): the status's other bits decide nothing
    for _ in range(MAX_STATUS_PASSES):
        if status is not None and np.array_equal(np.asarray(status) & comp.loud_bits, result.status & comp.loud_bits):
            return result
        status = result.status
        result = _run(program, inputs, holds, status)
    raise ArithmeticError(f"the shock compensation's status did not settle in {MAX_STATUS_PASSES} passes")


def _run(program: IsrProgram, inputs: np.ndarray, holds: dict[str, np.ndarray],
         status: np.ndarray | None = None) -> IntegerRun:
    n = inputs.shape[0]
    sections = {op.name for op in program.ops if op.kind == "section" and op.rate > 1}
    mode = program.rounding
    columns = {"error": inputs[:, 0].astype(np.int64), "reference": inputs[:, 1].astype(np.int64)}
    sup = trace(program.supervision, columns["error"], program.learn_after)
    resets = _Resets(sup, frozenset(program.reset_signals))
    signals: dict[str, np.ndarray] = {}
    steps: dict[str, np.ndarray] = {}
    after: dict[str, np.ndarray] = {}
    outputs = np.zeros((n, 2), dtype=np.int16)
    comp = program.shock
    shock: ShockTrace | None = None
    for op in program.ops:
        if not 0 <= op.shift <= MAX_SHIFT or any(abs(t.shift) > MAX_SHIFT for t in op.terms):
            raise ProofViolation(f"{op.name}: a shift outside 0..{MAX_SHIFT} (undefined in the C runtime)")
        if op.kind == "input":
            signals[op.name] = np.clip(columns[op.field], op.lo, op.hi)
        elif op.kind == "interp":
            src = op.terms[0].signal
            values, steps[op.name] = _interp(op, signals[src], n, program.rate, mode, src in sections)
            _check(op, values, op.bound)
            if src not in sections:     # a memory's read stores the next call's value (README item 8)
                _check(op, values + steps[op.name], op.bound)
            signals[op.name] = values
        elif op.kind == "section":
            values = _section(op, signals, n, mode, resets, after)
            if op.quiet_c:     # an entry of the learning chain, 0 while the supervisor holds the learning off
                values = np.where(sup.learn_n[_calls(op, n)] < 0, 0, values)
            _check(op, values, op.bound)
            signals[op.name] = _held(values, op, n)
        elif op.kind == "integrator":
            if comp is not None and op.name in comp.integrators and shock is None:
                shock = _shock(program, signals, sup, columns, status)
            delta = shock.deltas[op.name] if shock is not None and op.name in shock.deltas else None
            signals[op.name] = _integrator(op, signals, n, mode, resets, holds.get(op.hold_on), after, delta)
        elif op.kind == "memory":
            signals[op.name] = _held(_memory(op, signals, n, mode, resets, sup.learn_n, sup.clearing), op, n)
        else:
            acc = _partial_sums(op, _terms(op, signals, n, mode, resets, after), n, op.acc_bound - _offset(op, mode))
            values = _rounded(acc, op.shift, mode)
            _check(op, values, op.bound)
            signals[op.name] = values
            col = 0 if op.field == "vcm" else 1
            outputs[:, col] = np.where(sup.recovering, sup.recovery_code(op.field),
                                       np.clip(values, op.lo, op.hi) if op.saturate else values)
    return IntegerRun(outputs=outputs, signals=signals, supervisor=sup,
                      status=_status(program, columns, signals, sup), steps=steps, shock=shock, after=after)


def _shock(program: IsrProgram, signals: dict[str, np.ndarray], sup: SupervisorTrace,
           columns: dict[str, np.ndarray], status: np.ndarray | None) -> ShockTrace:
    """The shock compensation's sequence (codegen.shock) from the tap signal's values and ``status``
    (without one, the bits the inputs decide: the ADC clipped and recovery)."""
    comp = program.shock
    n = len(sup.recovering)
    if status is None:
        status = _input_status(program, columns, signals, sup)
    x = signals[comp.tap_signal]
    z_limit = comp.z_bound
    error = next(op for op in program.ops if op.kind == "input" and op.field == "error")
    size = np.abs(signals[error.name])
    result = shock_trace(comp, x, status, rev_before(sup.members.get("sv_rev_n"), n), size, program.rounding)
    if len(result.z) and int(np.max(np.abs(result.z))) > z_limit:
        raise ProofViolation(f"the shock compensation's accumulator exceeds the proved bound {z_limit}")
    return result


def _status(program: IsrProgram, raw: dict[str, np.ndarray], signals: dict[str, np.ndarray],
            sup: SupervisorTrace) -> np.ndarray:
    """``out.status`` per call (codegen.lower.STATUS_BITS: the bits the program defines)."""
    bit = {name: b for name, b, _, _ in program.status_bits}
    status = _input_status(program, raw, signals, sup).astype(np.int64)
    for op in program.ops:
        if op.kind == "output" and op.saturate:
            v = signals[op.name]
            status |= np.where(~sup.recovering & ((v < op.lo) | (v > op.hi)), bit[op.field.upper() + "_SATURATED"], 0)
    return status.astype(np.uint16)


def _input_status(program: IsrProgram, raw: dict[str, np.ndarray], signals: dict[str, np.ndarray],
                  sup: SupervisorTrace) -> np.ndarray:
    """The bits of ``out.status`` that the inputs decide (all but the saturations)."""
    bit = {name: b for name, b, _, _ in program.status_bits}
    n = len(sup.recovering)
    status = np.zeros(n, dtype=np.int64)
    inputs = [op for op in program.ops if op.kind == "input"]
    error = next(op for op in inputs if op.field == "error")
    e = signals[error.name]
    status |= np.where((e == error.lo) | (e == error.hi), bit["ADC_CLIPPED"], 0)
    beyond = np.zeros(n, dtype=bool)
    for op in inputs:
        beyond |= (raw[op.field] < op.lo) | (raw[op.field] > op.hi)
    status |= np.where(beyond, bit["INPUT_RANGE"], 0)
    if "RECOVERY" in bit:
        status |= np.where(sup.recovering, bit["RECOVERY"], 0)
    if "LEARNING_FROZEN" in bit:
        status |= np.where(sup.learn_n[:-1] < program.learn_after, bit["LEARNING_FROZEN"], 0)
    return status.astype(np.uint16)


def state_trace(program: IsrProgram, result: IntegerRun, start: int = 0,
                stop: int | None = None) -> dict[str, np.ndarray]:
    """The ISR's state struct after every sample in ``[start, stop)``, as the model predicts it.

    ``{member: int64 array [stop - start, max(depth, 1)]}``: a history ``x_h``
    holds ``x[k], x[k-1], ...`` after sample k (zero before the recording), an
    integrator its value; the learning counter ``learn_n`` ``min(k + 1, gate)``;
    a mirrored ring ``x_r`` of length L holds ``x[k']`` in slots
    ``k' mod L`` and ``k' mod L + L`` for the last L samples k', and its position member ``x_p``
    the slot written next, ``(k + 1) mod L``.  A low-rate signal's members count
    its computations instead of samples, the newest (made by call k) first in a
    history; the phase counter ``phase`` is ``(k + 1) mod rate``.  The C state,
    copied out after every sample by the host harness, must equal this bit for bit.
    """
    n = len(result.outputs)
    stop = n if stop is None else stop
    ks = np.arange(start, stop)
    out = {}
    ops = {op.name: op for op in program.ops}
    sup = result.supervisor
    rec = sup.recovering
    # the latest recovery call at or before each call (-1: none): a history entry from call idx
    # stored after call k reads 0 if one fell in [idx, k]
    upto = np.maximum.accumulate(np.where(rec, np.arange(n), -1)) if n else np.zeros(0, dtype=np.int64)
    for m in program.state_members:
        if m.role == "rail":      # 1 after a call whose DAC code was at a rail (the next call's hold)
            a = m.member[:-len("_rail")]
            at = at_rail(result.outputs[:, ACTUATORS.index(a)], program.dac_bits[a])
            out[m.member] = at[ks][:, None].astype(np.int64)
            continue
        if m.role == "counter":
            out[m.member] = sup.learn_n[ks + 1][:, None]
            continue
        if m.role == "supervisor":
            out[m.member] = sup.members[m.member][ks]
            continue
        if m.role == "shock":
            seq = result.shock.iv_n[:, None] if m.member == "iv_n" else result.shock.z
            out[m.member] = seq[ks]
            continue
        if m.role == "phase":
            out[m.member] = ((ks + 1) % program.rate)[:, None]
            continue
        if m.role in ("interp_value", "interp_step", "interp_last"):
            # a memory read's next value, a section read's value (this call's), and the step in force
            step = result.steps[m.signal][ks]
            value = result.signals[m.signal][ks]
            out[m.member] = (step if m.role == "interp_step" else value if m.role == "interp_last"
                             else value + step)[:, None]
            continue
        if not m.signal:
            continue
        values = np.asarray((result.after or {}).get(m.signal, result.signals[m.signal]), dtype=np.int64)
        op = ops[m.signal]
        # A low-rate signal's members count its computations: c = the newest one made by call k.
        count = (ks - op.phase) // op.rate if op.rate > 1 else ks
        if op.rate > 1:
            values = values[op.phase::op.rate]
        if m.role == "position":
            length = next(o.depth for o in program.state_members if o.role == "ring" and o.signal == m.signal) // 2
            out[m.member] = ((count + 1) % length)[:, None]
            continue
        depth = max(m.depth, 1)
        if m.role == "ring":   # mirrored: slots j and j + L both hold the value of slot j mod L
            length = depth // 2
            slots = np.arange(depth) % length
            idx = count[:, None] - ((count[:, None] - slots[None, :]) % length)
        elif op.rate > 1:      # the newest computation first
            idx = count[:, None] - np.arange(depth)[None, :]
        else:
            idx = ks[:, None] - np.arange(depth)[None, :]
        kept = np.where(idx >= 0, values[np.clip(idx, 0, None)] if len(values) else 0, 0)
        if m.signal in program.reset_signals and op.rate == 1 and len(ks):
            kept = np.where(upto[ks][:, None] >= idx, 0, kept)
        out[m.member] = kept
    return out
