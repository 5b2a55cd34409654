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
running sample by sample.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .fixedpoint.arith import round_shift, saturate
from .lower import MAX_SHIFT, IsrOp, IsrProgram
from .spec import Rounding

__all__ = ["ProofViolation", "IntegerRun", "run", "state_trace"]


class ProofViolation(ArithmeticError):
    """A value exceeded the bound the generator proved for it (a servogen bug)."""


@dataclass(frozen=True)
class IntegerRun:
    outputs: np.ndarray           #: int16 [n, 2]: vcm, pzt
    signals: dict[str, list[int]]  #: every op's value per sample (outputs before saturation)


def _delayed(values: list[int], delay: int) -> list[int]:
    if delay == 0:
        return values
    return [0] * delay + values[: len(values) - delay]


def _terms(op: IsrOp, signals: dict[str, list[int]], n: int, mode) -> list[np.ndarray]:
    """Each feed-forward term of ``op`` over the recording (exact object arrays), in C order."""
    out = []
    for t in op.terms:
        if t.signal == op.name:
            continue
        x = np.array(_delayed(signals[t.signal], t.delay), dtype=object)
        if t.wide:
            out.append(x << t.shift)
        elif t.shift >= 0:
            out.append(x * (t.coef << t.shift))
        else:   # the product rounded into the accumulator (integrator inputs)
            out.append(np.array([round_shift(v, -t.shift, mode) for v in (x * t.coef).tolist()], dtype=object))
    return out


def _offset(op: IsrOp, mode) -> int:
    """What round half up adds to the accumulator before its shift (the other modes add nothing)."""
    return (1 << (op.shift - 1)) if op.shift > 0 and mode is Rounding.HALF_UP else 0


def _partial_sums(op: IsrOp, terms: list[np.ndarray], n: int, limit: int) -> np.ndarray:
    """Sum the terms in C order, checking every partial sum against ``limit``."""
    acc = np.zeros(n, dtype=object)
    acc[:] = 0
    for k, term in enumerate(terms):
        acc = acc + term
        worst = max(acc, key=abs, default=0)
        if abs(worst) > limit:
            i = next(i for i, a in enumerate(acc) if abs(a) > limit)
            raise ProofViolation(f"{op.name}: partial sum {k + 1} = {acc[i]} at sample {i} exceeds the "
                                 f"proved accumulator bound")
    return acc


def _check(op: IsrOp, values, bound: int) -> None:
    worst = max((abs(v) for v in values), default=0)
    if worst > bound:
        idx = next(i for i, v in enumerate(values) if abs(v) > bound)
        raise ProofViolation(f"{op.name}: |value| = {abs(values[idx])} at sample {idx} exceeds "
                             f"the proved bound {bound}")


def _check_own_last(op: IsrOp) -> None:
    seen_own = False
    for t in op.terms:
        if t.signal == op.name:
            seen_own = True
        elif seen_own:
            raise ValueError(f"{op.name}: feed-forward term after a recursive one")


def _section(op: IsrOp, signals: dict[str, list[int]], n: int, mode) -> list[int]:
    _check_own_last(op)
    limit = op.acc_bound - _offset(op, mode)
    ff = _partial_sums(op, _terms(op, signals, n, mode), n, limit).tolist()
    own = [(t.delay, t.coef << t.shift) for t in op.terms if t.signal == op.name]
    shift = op.shift
    if not own:
        return [round_shift(a, shift, mode) for a in ff]
    depth = max(d for d, _ in own)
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
    return out


def _integrator(op: IsrOp, signals: dict[str, list[int]], n: int, mode) -> list[int]:
    terms = [t.tolist() for t in _terms(op, signals, n, mode)]
    lo, hi, limit = op.lo, op.hi, op.acc_bound
    value = 0
    out = [0] * n
    for i in range(n):
        acc = value
        for term in terms:
            acc += term[i]
            if acc > limit or -acc > limit:
                raise ProofViolation(f"{op.name}: accumulator {acc} at sample {i} exceeds the proved bound")
        value = saturate(acc, lo, hi)
        out[i] = value
    return out


def run(program: IsrProgram, inputs: np.ndarray) -> IntegerRun:
    """Run the ISR model over recorded inputs (int16 [n, 2]: error, reference) from reset."""
    inputs = np.asarray(inputs)
    if inputs.ndim != 2 or inputs.shape[1] != 2:
        raise ValueError("inputs must have shape [n, 2]")
    n = inputs.shape[0]
    mode = program.rounding
    columns = {"error": inputs[:, 0].astype(np.int64).tolist(),
               "reference": inputs[:, 1].astype(np.int64).tolist()}
    signals: dict[str, list[int]] = {}
    outputs = np.zeros((n, 2), dtype=np.int16)
    for op in program.ops:
        if not 0 <= op.shift <= MAX_SHIFT or any(abs(t.shift) > MAX_SHIFT for t in op.terms):
            raise ProofViolation(f"{op.name}: a shift outside 0..{MAX_SHIFT} (undefined in the C runtime)")
        if op.kind == "input":
            signals[op.name] = [saturate(v, op.lo, op.hi) for v in columns[op.field]]
        elif op.kind == "section":
            signals[op.name] = _section(op, signals, n, mode)
            _check(op, signals[op.name], op.bound)
        elif op.kind == "integrator":
            signals[op.name] = _integrator(op, signals, n, mode)
        else:
            acc = _partial_sums(op, _terms(op, signals, n, mode), n, op.acc_bound - _offset(op, mode)).tolist()
            values = [round_shift(a, op.shift, mode) for a in acc]
            _check(op, values, op.bound)
            signals[op.name] = values
            col = 0 if op.field == "vcm" else 1
            outputs[:, col] = [saturate(v, op.lo, op.hi) for v in values] if op.saturate else values
    return IntegerRun(outputs=outputs, signals=signals)


def state_trace(program: IsrProgram, result: IntegerRun) -> dict[str, np.ndarray]:
    """The ISR's state struct after every sample, as the model predicts it.

    ``{member: int64 array [n, max(depth, 1)]}``: a history ``x_h`` holds
    ``x[k], x[k-1], ...`` after sample k (zero before the recording), an
    integrator its value.  The C state, copied out after every sample by
    the host harness, must equal this bit for bit.
    """
    out = {}
    for m in program.state_members:
        if not m.signal:
            continue
        values = np.array(result.signals[m.signal], dtype=np.int64)
        depth = max(m.depth, 1)
        trace = np.zeros((len(values), depth), dtype=np.int64)
        for j in range(depth):
            trace[j:, j] = values[: len(values) - j]
        out[m.member] = trace
    return out
