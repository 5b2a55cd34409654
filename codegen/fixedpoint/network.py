"""Stage 5a: discrete blocks -> a network of linear ops (float, normalised units).

The network is what the ISR computes each sample, before any word length is
chosen.  It is also the float64 reference controller: :mod:`codegen.floatmodel`
runs exactly these ops with these (unquantised) coefficients.

Units: every signal is *normalised* to its converter's full scale.  The
focus-error input is ``code / 2^(adc_bits - 1)`` (so +-1 is +-full_scale_m);
a block's output and the actuator commands are in units of their DAC's full
scale.  A block designed in SI units (actuator units per metre) is scaled by
``adc.full_scale_m / dac.full_scale`` on the way in.

Realisation of one block ``r / (z - 1) + rest(z)``:

* the integrator is an accumulator, ``I[n] = clamp(I[n-1] + r x[n-1])``,
  clamped to the anti-windup limit (it has an unbounded l1 norm otherwise);
* ``rest`` is a cascade of direct-form-I sections: one first-order section
  per real pole and one second-order section per complex pole pair, never a
  high-order direct form (the poles sit near z = 1).  Zeros are paired with
  the nearest poles; sections run in order of increasing pole radius, so the
  poles closest to the unit circle come last (scipy's ``zpk2sos`` rule);
  the gain is spread evenly over the sections.  DF-I with a wide accumulator
  rounds once per section, at its output.

Each actuator command is the sum of the outputs of the blocks that drive it.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from ..design.blocks import DiscreteBlock
from ..design.dualstage import Design
from ..lti import match_roots
from ..spec import ACTUATORS

__all__ = ["OpKind", "Tap", "Op", "Network", "realize"]


class OpKind(enum.Enum):
    INPUT = "input"            #: an ADC channel, clamped to the converter's range
    SECTION = "section"        #: direct-form-I section (or a plain gain), rounded once
    INTEGRATOR = "integrator"  #: clamped accumulator I[n] = clamp(I[n-1] + sum c x)
    OUTPUT = "output"          #: sum of block outputs, rounded and saturated to the DAC


@dataclass(frozen=True)
class Tap:
    """``signal`` delayed by ``delay`` samples (0 = this sample)."""

    signal: str
    delay: int


@dataclass(frozen=True)
class Op:
    """``name[n] = sum_i coefs[i] * taps[i]`` (+ the op's own previous value for
    an INTEGRATOR, which is then clamped to +-``clamp``).

    Taps on the op's own name (delay >= 1) are its recursion (DF-I feedback).
    ``source`` is the ISR input read (INPUT) or the actuator driven (OUTPUT).
    ``domain`` names the full scale the value is normalised to: ``"adc"`` or
    an actuator (its DAC).
    """

    name: str
    kind: OpKind
    taps: tuple[Tap, ...]
    coefs: tuple[float, ...]
    block: str
    label: str
    domain: str
    clamp: float | None = None
    source: str = ""

    def input_taps(self) -> list[tuple[Tap, float]]:
        return [(t, c) for t, c in zip(self.taps, self.coefs) if t.signal != self.name]

    def denominator(self, coefs: tuple[float, ...] | None = None) -> np.ndarray:
        """``1 - sum c_d z^-d`` over the self taps, in powers of z^-1 (``[1.0]`` if none)."""
        coefs = self.coefs if coefs is None else coefs
        own = [(t.delay, c) for t, c in zip(self.taps, coefs) if t.signal == self.name]
        den = np.zeros(max([d for d, _ in own] + [0]) + 1)
        den[0] = 1.0
        for d, c in own:
            den[d] -= c
        return den


@dataclass(frozen=True)
class Network:
    ops: tuple[Op, ...]
    fs_hz: float
    adc_bits: int
    dac_bits: dict[str, int]

    def __post_init__(self) -> None:
        seen: set[str] = set()
        for op in self.ops:
            for tap in op.taps:
                if tap.signal == op.name:
                    if tap.delay < 1:
                        raise ValueError(f"op {op.name} reads itself without delay")
                elif tap.signal not in seen:
                    raise ValueError(f"op {op.name} reads {tap.signal} before it is computed")
            seen.add(op.name)

    def op(self, name: str) -> Op:
        for op in self.ops:
            if op.name == name:
                return op
        raise KeyError(name)

    def consumers(self, name: str) -> list[Op]:
        return [op for op in self.ops if op.name != name and any(t.signal == name for t in op.taps)]

    def max_delay(self, name: str) -> int:
        return max([t.delay for op in self.ops for t in op.taps if t.signal == name] + [0])


def _sections(block: DiscreteBlock, scale: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """(b, a) in powers of z^-1 for each section of ``rest``, gain included."""
    rest = block.rest
    pole_groups = sorted(match_roots(rest.p), key=lambda g: abs(g[0]))
    zero_groups = match_roots(rest.z)
    complex_zeros = [g for g in zero_groups if len(g) == 2]
    real_zeros = [g[0] for g in zero_groups if len(g) == 1]
    # Pair from the pole closest to the unit circle down (it matters most).
    assigned: dict[int, list[complex]] = {}
    order = sorted(range(len(pole_groups)), key=lambda i: -abs(pole_groups[i][0]))
    merged: set[int] = set()
    for i in order:
        group = pole_groups[i]
        centre = group[0]
        if len(group) == 2:
            if complex_zeros:
                j = int(np.argmin([abs(g[0] - centre) for g in complex_zeros]))
                assigned[i] = list(complex_zeros.pop(j))
            else:
                take = []
                for _ in range(min(2, len(real_zeros))):
                    j = int(np.argmin([abs(z - centre) for z in real_zeros]))
                    take.append(real_zeros.pop(j))
                assigned[i] = take
        elif real_zeros:
            j = int(np.argmin([abs(z - centre) for z in real_zeros]))
            assigned[i] = [real_zeros.pop(j)]
        else:
            assigned[i] = []
    if complex_zeros:
        # Complex zero pairs left over but only real poles to carry them: put
        # two real poles into one second-order section per pair.
        singles = [i for i in order if len(pole_groups[i]) == 1 and not assigned[i]]
        for pair in complex_zeros:
            if len(singles) < 2:
                raise ValueError(f"block {block.name}: cannot section its zeros (improper rest)")
            i, k = singles.pop(0), singles.pop(0)
            pole_groups[i] = (pole_groups[i][0], pole_groups[k][0])
            assigned[i] = list(pair)
            merged.add(k)
    groups = [(pole_groups[i], assigned.get(i, [])) for i in range(len(pole_groups)) if i not in merged]
    groups.sort(key=lambda g: max(abs(p) for p in g[0]))
    n = max(len(groups), 1)
    total = rest.gain * scale
    each = abs(total) ** (1.0 / n)
    out = []
    if not groups:
        return [(np.array([total]), np.array([1.0]))]
    for idx, (poles, zeros) in enumerate(groups):
        a = np.real(np.poly(poles))
        b = np.real(np.poly(zeros)) if zeros else np.array([1.0])
        b = np.concatenate([np.zeros(len(poles) - len(zeros)), b])
        g = each * (np.sign(total) if idx == 0 else 1.0)
        out.append((g * b, a))
    return out


def _block_ops(block: DiscreteBlock, scale: float, clamp_norm: float) -> tuple[list[Op], list[str]]:
    ops: list[Op] = []
    outputs: list[str] = []
    src = block.input
    if block.integrator:
        name = f"{block.name}_int"
        ops.append(Op(name=name, kind=OpKind.INTEGRATOR,
                      taps=(Tap(src, 1),), coefs=(block.integrator * scale,),
                      block=block.name, label="integrator r/(z-1), clamped (anti-windup)",
                      domain=block.output, clamp=clamp_norm))
        outputs.append(name)
    sections = _sections(block, scale)
    prev = src
    for k, (b, a) in enumerate(sections, start=1):
        name = f"{block.name}_s{k}"
        taps, coefs = [], []
        for d, c in enumerate(b):
            if c != 0.0:
                taps.append(Tap(prev, d))
                coefs.append(float(c))
        for d, c in enumerate(a[1:], start=1):
            if c != 0.0:
                taps.append(Tap(name, d))
                coefs.append(float(-c))
        order = len(a) - 1
        label = {0: "gain", 1: "first-order DF-I section", 2: "second-order DF-I section"}[order]
        ops.append(Op(name=name, kind=OpKind.SECTION, taps=tuple(taps), coefs=tuple(coefs),
                      block=block.name, label=f"{label} {k} of {len(sections)}", domain=block.output))
        prev = name
    outputs.append(prev)
    return ops, outputs


def realize(design: Design) -> Network:
    """Build the ISR network of a design (float, normalised units)."""
    drive = design.drive
    ops: list[Op] = [Op(name="error", kind=OpKind.INPUT, taps=(), coefs=(), block="",
                        label="focus error, ADC code", domain="adc", source="error")]
    if any(b.input == "reference" for b in design.discrete):
        ops.append(Op(name="reference", kind=OpKind.INPUT, taps=(), coefs=(), block="",
                      label="reference, ADC code", domain="adc", source="reference"))
    feeds: dict[str, list[str]] = {a: [] for a in ACTUATORS}
    for block in design.discrete:
        dac = drive.dac[block.output]
        scale = drive.adc.full_scale_m / dac.full_scale
        block_ops, outs = _block_ops(block, scale, block.clamp / dac.full_scale)
        ops.extend(block_ops)
        feeds[block.output].extend(outs)
    for actuator in ACTUATORS:
        srcs = feeds[actuator]
        ops.append(Op(name=f"{actuator}_out", kind=OpKind.OUTPUT,
                      taps=tuple(Tap(s, 0) for s in srcs), coefs=tuple(1.0 for _ in srcs),
                      block="", label=f"{actuator.upper()} command, DAC code", domain=actuator,
                      source=actuator))
    return Network(ops=tuple(ops), fs_hz=drive.sample_rate_hz, adc_bits=drive.adc.bits,
                   dac_bits={a: drive.dac[a].bits for a in ACTUATORS})
