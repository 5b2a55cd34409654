"""Worst-case (l1-norm) bounds on every node of a linear op network.

Every SECTION and OUTPUT node of a :class:`~codegen.fixedpoint.network.Network`
is a linear function of a few *sources*: the ADC inputs, the clamped
integrator and memory states, and the rounding error injected at each
rounded node.  For
a source bounded by ``|s[n]| <= B`` for all n, the node is bounded by
``||h||_1 * B``, where ``h`` is the impulse response from the source to the
node, and that bound is attained by the input ``s[n] = B sign(h[N - n])``.
Summing over sources gives a bound that holds for *every* input sequence in
range.

Low-rate ops (``Network.rate`` > 1) compute, at each of their calls, a sample
of the time-invariant network in which every op runs every sample and each
tap reads :meth:`Network.as_of_delay` back (the delays counted from the
period's first call), so their bounds are that network's.  An INTERP op
(a low-rate signal interpolated to the full rate, with per-phase
coefficients) is not time-invariant: like a memory it is a *source*, bounded
by the triangle inequality on its inputs' bounds.

The impulse responses are computed by running the network (scipy's
``lfilter``, float64) for ``L`` samples, with ``L`` chosen so the slowest mode
has decayed by 1e-20; the remaining tail is bounded geometrically from the
last samples and the largest pole radius.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter, oaconvolve

from ..errors import RealizationError
from .network import Network, Op, OpKind

__all__ = ["Source", "SOURCE_KINDS", "impulse_l1", "response_length", "simulate_impulses"]


@dataclass(frozen=True)
class Source:
    """An impulse entering the network: at an op's value (``kind='value'``, for
    inputs and integrators) or into an op's sum before its recursion
    (``kind='noise'``, a rounding error)."""

    op: str
    kind: str  # "value" | "noise"


def _radius(op: Op, coefs: tuple[float, ...]) -> float:
    den = op.denominator(coefs)
    return float(np.max(np.abs(np.roots(den)))) if len(den) > 1 else 0.0


#: Ops whose value enters the bounds as a source of its own (with its own bound), not as a linear node.
SOURCE_KINDS = (OpKind.INPUT, OpKind.INTEGRATOR, OpKind.MEMORY, OpKind.INTERP)

#: Longest impulse response computed (samples); a slower network is refused.
MAX_LENGTH = 1 << 22


def downstream(net: Network, src: Source) -> set[str]:
    """The ops an impulse at ``src`` reaches (its own op included)."""
    live = {src.op}
    for op in net.ops:
        if op.kind in SOURCE_KINDS:
            continue
        if any(t.signal in live for t in op.taps if t.signal != op.name):
            live.add(op.name)
    return live


def response_length(net: Network, coefs: dict[str, tuple[float, ...]],
                    src: Source | None = None) -> tuple[int, float]:
    """Samples needed for the slowest recursion (of those ``src`` reaches, if given)
    to decay by 1e-20, and its radius.

    Raises
    ------
    RealizationError
        If a section is unstable, or decays too slowly for its l1 norm to be
        bounded within ``MAX_LENGTH`` samples.
    """
    reached = downstream(net, src) if src is not None else {op.name for op in net.ops}
    worst = max([(_radius(op, coefs[op.name]), op) for op in net.ops
                 if op.kind is OpKind.SECTION and op.name in reached],
                key=lambda x: x[0], default=(0.0, None))
    rho, op = worst
    # Long enough that the deepest tap (a memory read a revolution back) reaches in.
    deepest = max([t.delay for o in net.ops for t in o.taps] + [0])
    if rho == 0.0:
        return max(64, 2 * deepest), 0.0
    where = f"block {op.block} ({op.label})"
    if rho >= 1.0:
        raise RealizationError(f"{where}: its quantised pole radius is {rho:.12f}, not inside the unit circle; "
                               "it needs more coefficient bits (fixed_point.coef_bits)")
    n = math.ceil(math.log(1e-20) / math.log(rho))
    if n > MAX_LENGTH:
        raise RealizationError(f"{where}: its slowest pole (|z| = {rho:.9f}) decays too slowly for a worst-case "
                               f"bound within {MAX_LENGTH} samples")
    return max(n, 256, 2 * deepest), rho


def simulate_impulses(net: Network, coefs: dict[str, tuple[float, ...]], src: Source,
                      length: int) -> dict[str, np.ndarray]:
    """Response of every linear node to a unit impulse at ``src`` (float64).

    Only the nodes downstream of the source are computed; the others are
    zero (one shared, read-only array).
    """
    impulse = np.zeros(length)
    impulse[0] = 1.0
    zero = np.zeros(length)
    zero.flags.writeable = False
    signals: dict[str, np.ndarray] = {}
    live = downstream(net, src)
    for op in net.ops:
        if op.name not in live:
            signals[op.name] = zero
            continue
        if op.kind in SOURCE_KINDS:
            signals[op.name] = impulse      # the source's own value (a noise source is a linear node)
            continue
        noisy = src == Source(op.name, "noise")
        u = np.zeros(length)
        fir: dict[str, np.ndarray] = {}
        delays = [net.as_of_delay(op, t) for t in op.taps]
        for tap, delay, c in zip(op.taps, delays, coefs[op.name]):
            if tap.signal == op.name or tap.signal not in live:
                continue
            b = fir.setdefault(tap.signal, np.zeros(max(d for t, d in zip(op.taps, delays)
                                                        if t.signal == tap.signal) + 1))
            b[delay] += c
        for signal, b in fir.items():   # the taps on one signal as one FIR (a 157-tap split filter)
            x = signals[signal]
            if len(b) > 32:
                u += oaconvolve(x, b)[:length]
            else:
                for d in np.flatnonzero(b):
                    u[d:] += b[d] * x[: length - d]
        if noisy:
            u = u + impulse
        den = op.denominator(coefs[op.name])
        signals[op.name] = lfilter([1.0], den, u) if len(den) > 1 else u
        live.add(op.name)
    return signals


def impulse_l1(net: Network, coefs: dict[str, tuple[float, ...]],
               sources: list[Source]) -> dict[Source, dict[str, float]]:
    """l1 norm from each source to each linear node (SECTION and OUTPUT ops).

    Parameters
    ----------
    net : Network
    coefs : dict
        Coefficients to use per op name (float, or quantised and rescaled).
    sources : list of Source

    Returns
    -------
    dict
        ``result[source][op_name] = ||h||_1`` (tail bound included).
    """
    response_length(net, coefs)   # every section stable, or refused (whatever reaches it)
    out: dict[Source, dict[str, float]] = {}
    for src in sources:
        # Each source's own horizon: the slowest section it reaches.  After L
        # samples every mode is below 1e-20 of its start (rho^L <= 1e-20, far
        # below the 1e-6 safety factor on every bound); the tail beyond is
        # bounded by the last samples times a geometric sum, doubled to cover
        # repeated poles (h ~ n rho^n).
        length, rho = response_length(net, coefs, src)
        tail_factor = 2.0 / (1.0 - rho) if rho > 0 else 0.0
        signals = simulate_impulses(net, coefs, src, length)
        out[src] = {op.name: float(np.sum(np.abs(signals[op.name])))
                    + float(np.max(np.abs(signals[op.name][-32:]))) * tail_factor
                    for op in net.ops if op.kind in (OpKind.SECTION, OpKind.OUTPUT)}
    return out
