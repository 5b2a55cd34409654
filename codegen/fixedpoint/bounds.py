"""Worst-case (l1-norm) bounds on every node of a linear op network.

Every SECTION and OUTPUT node of a :class:`~codegen.fixedpoint.network.Network`
is a linear function of a few *sources*: the ADC inputs, the clamped
integrator states, and the rounding error injected at each rounded node.  For
a source bounded by ``|s[n]| <= B`` for all n, the node is bounded by
``||h||_1 * B``, where ``h`` is the impulse response from the source to the
node, and that bound is attained by the input ``s[n] = B sign(h[N - n])``.
Summing over sources gives a bound that holds for *every* input sequence in
range.

The impulse responses are computed by running the network (scipy's
``lfilter``, float64) for ``L`` samples, with ``L`` chosen so the slowest mode
has decayed by 1e-17; the remaining tail is bounded geometrically from the
last samples and the largest pole radius.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from ..errors import RealizationError
from .network import Network, Op, OpKind

__all__ = ["Source", "impulse_l1", "response_length", "simulate_impulses"]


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


#: Longest impulse response computed (samples); a slower network is refused.
MAX_LENGTH = 1 << 22


def response_length(net: Network, coefs: dict[str, tuple[float, ...]]) -> tuple[int, float]:
    """Samples needed for the slowest recursion to decay by 1e-17, and its radius.

    Raises
    ------
    RealizationError
        If a section is unstable, or decays too slowly for its l1 norm to be
        bounded within ``MAX_LENGTH`` samples.
    """
    worst = max([(_radius(op, coefs[op.name]), op) for op in net.ops if op.kind is OpKind.SECTION],
                key=lambda x: x[0], default=(0.0, None))
    rho, op = worst
    if rho == 0.0:
        return 64, 0.0
    where = f"block {op.block} ({op.label})"
    if rho >= 1.0:
        raise RealizationError(f"{where}: its quantised pole radius is {rho:.12f}, not inside the unit circle")
    n = math.ceil(math.log(1e-17) / math.log(rho)) * 2
    if n > MAX_LENGTH:
        raise RealizationError(f"{where}: its slowest pole (|z| = {rho:.9f}) decays too slowly for a worst-case "
                               f"bound within {MAX_LENGTH} samples")
    return max(n, 256), rho


def simulate_impulses(net: Network, coefs: dict[str, tuple[float, ...]], src: Source,
                      length: int) -> dict[str, np.ndarray]:
    """Response of every linear node to a unit impulse at ``src`` (float64)."""
    impulse = np.zeros(length)
    impulse[0] = 1.0
    signals: dict[str, np.ndarray] = {}
    for op in net.ops:
        if op.kind in (OpKind.INPUT, OpKind.INTEGRATOR):
            signals[op.name] = impulse if src == Source(op.name, "value") else np.zeros(length)
            continue
        u = np.zeros(length)
        for tap, c in zip(op.taps, coefs[op.name]):
            if tap.signal == op.name:
                continue
            x = signals[tap.signal]
            if tap.delay:
                u[tap.delay:] += c * x[: length - tap.delay]
            else:
                u += c * x
        if src == Source(op.name, "noise"):
            u = u + impulse
        den = op.denominator(coefs[op.name])
        signals[op.name] = lfilter([1.0], den, u) if len(den) > 1 else u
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
    length, rho = response_length(net, coefs)
    # After L samples every mode is below 1e-34 of its start (rho^L <= 1e-34);
    # the tail beyond is bounded by the last samples times a geometric sum,
    # doubled to cover repeated poles (h ~ n rho^n).
    tail_factor = 2.0 / (1.0 - rho) if rho > 0 else 0.0
    out: dict[Source, dict[str, float]] = {}
    for src in sources:
        signals = simulate_impulses(net, coefs, src, length)
        out[src] = {op.name: float(np.sum(np.abs(signals[op.name])))
                    + float(np.max(np.abs(signals[op.name][-32:]))) * tail_factor
                    for op in net.ops if op.kind in (OpKind.SECTION, OpKind.OUTPUT)}
    return out
