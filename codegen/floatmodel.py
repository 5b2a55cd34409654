"""The float64 reference controller: the same network, unquantised.

It runs the ops of :class:`~codegen.fixedpoint.network.Network` with the
designed coefficients and no rounding, with the same input clamp, integrator
and memory clamps and output saturation, and quantises the actuator commands to DAC codes
with the configured rounding mode, so its outputs compare code for code with
the fixed-point ISR.  Low-rate ops run over the calls at which they compute
and are held in between, as in the ISR (:class:`codegen.fixedpoint.network.Network`).
With a supervisor (:mod:`codegen.supervisor`) its recovery calls release the
outputs and zero the feedback state as the ISR's do, and the memories learn
only after the same healthy calls.  Its integrators hold where the ISR's do
(:func:`codegen.supervisor.held_calls`): after a call whose DAC code was at a
rail, taken from ``outputs`` (the fixed-point ISR's codes, so that both run the
same decisions and differ by their arithmetic alone) or, without them, the
fixed point of its own codes (:func:`codegen.supervisor.settle_holds`).
The shock compensation (:mod:`codegen.shock`) takes its decisions from the
ISR's status when it is given (``status``), else from its own saturations,
and its changes in double from the designed gains on its own taps (or the
fixed-point ones, with ``block_inputs``).
"""
from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from .fixedpoint.network import Network, OpKind
from .shock import events, rev_before
from .spec import Rounding
from .supervisor_lowering import STATUS_BITS
from .supervisor import holds_from, learning_entries, reset_signals, settle_holds, trace

__all__ = ["run_float"]


def _round(values: np.ndarray, mode: Rounding) -> np.ndarray:
    if mode is Rounding.HALF_UP:
        return np.floor(values + 0.5)
    if mode is Rounding.FLOOR:
        return np.floor(values)
    return np.rint(values)


def _shifted(x: np.ndarray, delay: int) -> np.ndarray:
    if delay == 0:
        return x
    out = np.zeros_like(x)
    out[delay:] = x[:-delay]
    return out


def _memory(op, u: np.ndarray, holding: np.ndarray, clearing: np.ndarray) -> np.ndarray:
    """``M[n] = clamp(u[n] + sum q M[n - d])``, in blocks of the shortest recursion delay (a low-rate
    memory: ``u`` and the delays are in its computations); where ``holding`` (not learning), its
    value of a revolution back (the centre of its Q taps), exactly; where ``clearing`` (forgotten by
    the supervisor), 0."""
    own = [(t.delay // op.rate, c) for t, c in zip(op.taps, op.coefs) if t.signal == op.name]
    back = op.hold_delay() // op.rate
    step = min(d for d, _ in own)
    lim = float(op.clamp)
    out = np.zeros(len(u))
    for start in range(0, len(u), step):
        stop = min(len(u), start + step)
        acc = u[start:stop].copy()
        for d, c in own:
            lo = start - d
            if stop - d > 0:
                first = max(lo, 0)
                acc[first - lo:] += c * out[first:stop - d]
        out[start:stop] = np.clip(acc, -lim, lim)
        held = np.flatnonzero(holding[start:stop]) + start
        if len(held):
            out[held] = np.where(held >= back, out[np.maximum(held - back, 0)], 0.0)
        out[start:stop][clearing[start:stop]] = 0.0
    return out


def _restarting(den: np.ndarray, u: np.ndarray, restart: np.ndarray) -> np.ndarray:
    """``lfilter([1], den, u)`` with the history zeroed after every call where ``restart`` holds."""
    y = np.empty_like(u)
    ends = np.flatnonzero(restart)
    start = 0
    for end in ends.tolist() + [len(u) - 1]:
        if end < start:
            continue
        y[start:end + 1] = lfilter([1.0], den, u[start:end + 1])
        start = end + 1
    return y


def _held(y: np.ndarray, phase: int, rate: int, n: int) -> np.ndarray:
    """A low-rate op's computations ``y`` (at calls phase, phase + rate, ...) as its value after each of
    ``n`` calls: held between computations, 0 before the first."""
    out = np.zeros(n, dtype=y.dtype)
    idx = (np.arange(n) - phase) // rate
    ok = idx >= 0
    out[ok] = y[idx[ok]]
    return out


def run_float(net: Network, inputs: np.ndarray, rounding: Rounding,
              signals: dict[str, np.ndarray] | None = None,
              block_inputs: dict[str, np.ndarray] | None = None,
              outputs: np.ndarray | None = None,
              status: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Run the float controller over ISR inputs (int16 [n, 2]).

    With ``block_inputs`` (every signal's fixed-point value, normalised like
    the float's), an op of a block reads the signals of *other* blocks from
    it: each block then runs in float fed the very inputs its fixed-point
    twin saw, so the difference at the outputs is the blocks' own arithmetic
    and not the drift that an integrator accumulates, open loop, from an
    upstream block's rounding (see :mod:`codegen.verify.run`).

    Returns
    -------
    codes : ndarray of int16, [n, 2]
        DAC codes (vcm, pzt), rounded and saturated like the ISR's.
    exact : ndarray of float, [n, 2]
        The commands before rounding, in DAC LSB.
    """
    inputs = np.asarray(inputs)
    held = {op.hold_on for op in net.ops if op.hold_on}
    if not held or outputs is not None:
        return _settled(net, inputs, rounding, signals, block_inputs,
                        holds_from(outputs, held, net.dac_bits) if held else {}, status)
    (codes, exact), holds = settle_holds(
        lambda h: _settled(net, inputs, rounding, {} if signals is not None else None, block_inputs, h, status),
        lambda result: result[0], held, net.dac_bits, len(inputs))
    if signals is not None:
        _settled(net, inputs, rounding, signals, block_inputs, holds, status)
    return codes, exact


#: Passes of the search for the shock compensation's status (its own saturations) before giving up.
MAX_STATUS_PASSES = 200

_BIT = {name: b for name, b, _ in STATUS_BITS}


def _settled(net: Network, inputs: np.ndarray, rounding: Rounding, signals, block_inputs, holds,
             status: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """A run whose shock compensation decided on ``status`` or, without it, on a status of the
    inputs' bits and its own saturations, found as the fixed point (as :func:`codegen.intmodel.run`)."""
    if net.shock is None or status is not None:
        return _run_float(net, inputs, rounding, signals, block_inputs, holds, status)
    loud = net.shock.loud_bits
    given = _input_bits(net, inputs, trace(net.supervision, inputs[:, 0], 0))
    guess = given
    for _ in range(MAX_STATUS_PASSES):
        codes, exact = _run_float(net, inputs, rounding, signals, block_inputs, holds, guess)
        implied = given | _saturations(net, exact)
        if np.array_equal(implied & loud, guess & loud):
            return codes, exact
        guess = implied
    raise ArithmeticError(f"the shock compensation's status did not settle in {MAX_STATUS_PASSES} passes")


def _error_codes(net: Network, inputs: np.ndarray) -> np.ndarray:
    """The error codes as the ISR clamps them to the ADC's range."""
    half = 1 << (net.adc_bits - 1)
    return np.clip(np.asarray(inputs)[:, 0].astype(np.int64), -half, half - 1)


def _input_bits(net: Network, inputs: np.ndarray, sup) -> np.ndarray:
    """The ADC-clipped and recovery bits of each call's status (what the error codes decide; ``sup``
    the supervisor's trace of them)."""
    half = 1 << (net.adc_bits - 1)
    e = _error_codes(net, inputs)
    return (np.where((e == -half) | (e == half - 1), _BIT["ADC_CLIPPED"], 0)
            | np.where(sup.recovering, _BIT["RECOVERY"], 0)).astype(np.int64)


def _saturations(net: Network, exact: np.ndarray) -> np.ndarray:
    """The saturation bits of each call's status: a command (DAC LSB, before rounding) that rounds
    beyond its DAC's codes (released outputs, in recovery, are codes already)."""
    out = np.zeros(len(exact), dtype=np.int64)
    for col, name in enumerate(("VCM", "PZT")):
        scale = float(1 << (net.dac_bits[name.lower()] - 1))
        out |= np.where((exact[:, col] < -scale - 0.5) | (exact[:, col] >= scale - 0.5), _BIT[f"{name}_SATURATED"], 0)
    return out


def _run_float(net: Network, inputs: np.ndarray, rounding: Rounding, signals: dict[str, np.ndarray] | None,
               block_inputs: dict[str, np.ndarray] | None,
               holds: dict[str, np.ndarray], status: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    n = inputs.shape[0]
    values: dict[str, np.ndarray] = {} if signals is None else signals
    codes = np.zeros((n, 2), dtype=np.int16)
    exact = np.zeros((n, 2))
    half = 1 << (net.adc_bits - 1)
    gates = [op.gate for op in net.ops if op.kind is OpKind.MEMORY]
    learn_after = max(gates + [0])
    sup = trace(net.supervision, inputs[:, 0] if n else np.zeros(0), learn_after)
    rec = sup.recovering
    resets = reset_signals(net.ops) if rec.any() else frozenset()
    entries = learning_entries(net.ops) if net.supervision is not None and learn_after else frozenset()
    last = sup.last_reset()
    after: dict[str, np.ndarray] = {}      # a changed integrator's values after each call
    changes = None
    for op in net.ops:
        if op.kind is OpKind.INPUT:
            col = 0 if op.source == "error" else 1
            values[op.name] = np.clip(inputs[:, col].astype(float), -half, half - 1) / half
            continue
        calls = np.arange(op.phase, n, op.rate)     # the calls at which the op computes
        u = np.zeros(len(calls))
        for i, (tap, c) in enumerate(zip(op.taps, op.coefs)):
            if tap.signal == op.name:
                continue
            source = values
            if block_inputs is not None and op.block and net.op(tap.signal).block != op.block:
                source = block_inputs
            elif tap.delay and tap.signal in after:
                source = after
            x = _shifted(source[tap.signal], tap.delay)[calls]
            if tap.delay and tap.signal in resets:     # a history recovery zeroed
                x = np.where(last[calls] >= calls - tap.delay, 0.0, x)
            if op.kind is OpKind.INTERP:
                x = x * np.array([row[i] for row in op.phase_coefs])[calls % net.rate]
                c = 1.0
            u += c * x
        if op.kind is OpKind.INTEGRATOR:
            lim = float(op.clamp)
            out = np.empty(n)
            acc = 0.0
            zero = rec.tolist() if op.name in resets else [False] * n
            hold = holds[op.hold_on].tolist() if op.hold_on else [False] * n
            if net.shock is not None and op.name in net.shock.integrators and changes is None:
                changes = _shock_changes(net, inputs, block_inputs if block_inputs is not None else values, sup,
                                         status if status is not None else _input_bits(net, inputs, sup))
            delta = changes[op.name].tolist() if changes is not None and op.name in changes else None
            kept = np.empty(n) if delta is not None else None
            for i, du in enumerate(u.tolist()):
                if not hold[i]:
                    acc = min(max(acc + du, -lim), lim)
                out[i] = acc
                if zero[i]:
                    acc = 0.0
                if delta is not None:
                    acc = min(max(acc + delta[i], -lim), lim)
                    kept[i] = acc
            values[op.name] = out
            if kept is not None:
                after[op.name] = kept
        elif op.kind is OpKind.MEMORY:
            holding = sup.learn_n[calls] < op.gate if op.gate else np.zeros(len(calls), dtype=bool)
            clearing = sup.clearing[calls] if sup.clearing is not None and op.gate else np.zeros(len(calls), dtype=bool)
            values[op.name] = _held(_memory(op, u, holding, clearing), op.phase, op.rate, n)
        elif op.kind in (OpKind.SECTION, OpKind.INTERP):
            den = op.denominator()
            if op.rate > 1:      # the recursion counts computations
                den = den[::op.rate]
            if len(den) == 1:
                y = u
            elif op.name in resets and op.rate == 1:
                y = _restarting(den, u, rec)
            else:
                y = lfilter([1.0], den, u)
            if op.name in entries:     # the learning chain's entry, 0 while the learning is held off
                y = np.where(sup.learn_n[calls] < 0, 0.0, y)
            values[op.name] = _held(y, op.phase, op.rate, n) if op.rate > 1 else y
        else:
            scale = float(1 << (net.dac_bits[op.source] - 1))
            col = 0 if op.source == "vcm" else 1
            released = sup.recovery_code(op.source)   # an integer code, exact
            exact[:, col] = np.where(rec, released, u * scale)
            codes[:, col] = np.where(rec, released,
                                     np.clip(_round(u * scale, rounding), -scale, scale - 1)).astype(np.int16)
            values[op.name] = u
    return codes, exact


def _shock_changes(net: Network, inputs: np.ndarray, taps_from: dict[str, np.ndarray], sup,
                   status: np.ndarray) -> dict[str, np.ndarray]:
    """The shock compensation's changes after each call, in the integrators' full scales: the ISR's
    decisions (:func:`codegen.shock.events` on ``status``), the designed gains on the taps in
    double, each change clamped as the ISR clamps it."""
    comp = net.shock
    n = len(inputs)
    size = np.abs(_error_codes(net, inputs))
    _iv, taps, fires = events(comp, status, rev_before(sup.members.get("sv_rev_n"), n), size)
    codes = np.asarray(taps_from[comp.tap_signal], dtype=float)
    gains = np.array(comp.real_gains)
    out = {name: np.zeros(n) for name in comp.integrators}
    z = np.zeros(len(gains))
    for i in np.flatnonzero((taps >= 0) | (fires >= 0)).tolist():
        t, j = int(taps[i]), int(fires[i])
        if t >= 0:
            z = (0.0 if t == 0 else z) + gains[:, t] * codes[i]
        else:
            for m, name in enumerate(comp.integrators):
                lim = float(net.op(name).clamp)
                out[name][i] = min(max(float(z[comp.row(j, m)]), -lim), lim)
    return out
