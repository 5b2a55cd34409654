"""Stage 5a: discrete blocks -> a network of linear ops (float, normalised units).

The network is what the ISR computes each sample, before any word length is
chosen.  It is also the float64 reference controller: :mod:`codegen.floatmodel`
runs exactly these ops with these (unquantised) coefficients.

Units: every signal is *normalised* to its converter's full scale.  The
focus-error input is ``code / 2^(adc_bits - 1)`` (so +-1 is +-full_scale_m);
a block's output and the actuator commands are in units of their DAC's full
scale.  A block designed in SI units (actuator units per metre) is scaled by
``adc.full_scale_m / dac.full_scale`` on the way in.

Realisation of one block, branch by branch (after its FIR prefilter, if it
has one: one op of direct taps on the input's history):

* a zpk part is a cascade of direct-form-I sections: one first-order
  section per real pole and one second-order section per complex pole pair,
  never a high-order direct form (the poles sit near z = 1).  Zeros are
  paired with the nearest poles; sections run in order of increasing pole
  radius (scipy's ``zpk2sos`` rule), then reordered by adjacent swaps while
  the worst-case rounding noise at the output falls; the gain is spread
  evenly over the sections.  DF-I with a wide accumulator rounds once per
  section, at its output;
* a pole-residue part is a bank of parallel sections, one per real pole or
  complex pair, plus its direct term;
* the integrator chain ``sum r_m / (z - 1)^m`` is nested int64 accumulators
  fed by the exact input, ``I_m[n] = clamp(I_m[n-1] + r_m x[n-1] + I_{m+1}[n-1])``,
  each clamped to the anti-windup limit (an integrator has an unbounded l1
  norm otherwise); the PID's ``r / (z - 1)`` is a chain of one.  With the
  supervisor's ``hold`` an integrator of a block driving an actuator holds
  (``I_m[n] = I_m[n-1]``) at a call after one whose DAC code was at a rail
  (``Op.hold_on``; conditional integration, :mod:`codegen.supervisor`);

* low-rate ops (``Network.rate`` > 1) and INTERP ops: see :class:`Network`;

* a one-revolution memory (:class:`codegen.design.learning.Memory`) is one
  MEMORY op, ``M[n] = clamp(sum_j learn_j x[n-j] + sum_l q_l M[n-N+hq-l])``,
  clamped to its limit: its recursion has Q(1) = 1, a pole at every
  harmonic on the unit circle, so like an integrator it has no finite l1
  norm and its clamp is its bound.  Its read, ``M[n-(N-lag)]``, is a
  one-tap section.

Each actuator command is the sum of the outputs of the blocks that drive it.
"""
from __future__ import annotations

import enum
import functools
import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.signal import lfilter

from ..design.blocks import DiscreteBlock, IntegratorChain
from ..design.model import Controller
from ..lti import PoleResidue, Zpk, section_groups
from ..numerics import decide
from ..spec import ACTUATORS, DriveSpec
from ..shock import ShockCompensation
from ..supervisor import Supervision, supervision

__all__ = ["OpKind", "Tap", "Op", "Carry", "Network", "realize"]


class OpKind(enum.Enum):
    INPUT = "input"            #: an ADC channel, clamped to the converter's range
    SECTION = "section"        #: direct-form-I section (or a plain gain), rounded once
    INTEGRATOR = "integrator"  #: clamped accumulator I[n] = clamp(I[n-1] + sum c x)
    MEMORY = "memory"          #: clamped recursion over a revolution M[n] = clamp(sum c x + sum q M[n-d])
    INTERP = "interp"          #: a low-rate signal interpolated to the full rate: coefficients per phase
    OUTPUT = "output"          #: sum of block outputs, rounded and saturated to the DAC


@dataclass(frozen=True)
class Tap:
    """``signal`` delayed by ``delay`` samples (0 = this sample)."""

    signal: str
    delay: int


@dataclass(frozen=True)
class Op:
    """``name[n] = sum_i coefs[i] * taps[i]`` (+ the op's own previous value for
    an INTEGRATOR, which is then clamped to +-``clamp``; a MEMORY is clamped
    too, its recursion being its taps on itself, a revolution back).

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
    gate: int = 0    #: MEMORY only: its taps on other ops count from this sample after reset on
    rate: int = 1    #: 1, or the network's rate divisor R: computed at calls n = phase (mod R), held between
    phase: int = 0
    #: INTERP only: the coefficients at call n, row n mod R (``coefs`` then holds each tap's largest)
    phase_coefs: tuple[tuple[float, ...], ...] = ()
    #: SECTION: the size its input coefficients are accurate relative to (the section's largest, or a
    #: parallel branch's largest numerator): quantisation keeps ``COEF_GUARD_BITS`` below it and no
    #: more, so the C does not carry a coefficient's rounding noise.  0: each coefficient to itself.
    #: Its recursion coefficients are accurate relative to the leading 1 of ``1 - sum a z^-d``.
    coef_ref: float = 0.0
    #: The coefficients in 40-digit arithmetic (mpmath) where they were computed so (cascade
    #: sections: from their roots), one per tap or None; quantisation rounds from these.
    exact: tuple = ()
    #: INTEGRATOR only: the actuator whose DAC code at a rail, the call before, holds it (codegen.supervisor)
    hold_on: str = ""

    def input_taps(self) -> list[tuple[Tap, float]]:
        return [(t, c) for t, c in zip(self.taps, self.coefs) if t.signal != self.name]

    def hold_delay(self) -> int:
        """A MEMORY: the delay of the centre tap of its Q recursion, its value a revolution back (what a
        memory that does not learn holds, codegen.supervisor)."""
        own = sorted(t.delay for t in self.taps if t.signal == self.name)
        centre = (own[0] + own[-1]) // 2
        if centre not in own:
            raise AssertionError(f"{self.name}: its Q recursion has no centre tap")
        return centre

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
class Carry:
    """The C's split of a low-rate op (:mod:`codegen.carry_lowering`): its last ``terms`` taps summed at
    calls ``n = phase (mod rate)`` into a carry its own computation starts from.  The scheduler chooses
    it with the ops' phases (:func:`codegen.fixedpoint.schedule.schedule_low_rate`); the models do not
    see it (the same integers)."""

    op: str
    terms: int
    phase: int


@dataclass(frozen=True)
class Network:
    """The ops in the order the ISR runs them.

    ``rate`` > 1: the ops with ``op.rate == rate`` (*low-rate* ops) run only at
    calls ``n = op.phase (mod rate)`` and hold their value in between.  A tap on
    a low-rate signal reads its history of computations, ``delay / rate`` of them
    back from the latest one made so far (so the op's own recursion, read
    before it computes, reaches one computation less far); its delay is a
    multiple of ``rate``, and only ops after it (and itself) read it.  A
    low-rate op reads a full-rate signal ``delay >= phase`` samples back, and
    full-rate ops read low-rate signals only through an INTERP op: a memory's
    slots a revolution back, or a low-rate section's two newest computations
    (:func:`codegen.fixedpoint.quantize.interp_shape`).
    """

    ops: tuple[Op, ...]
    fs_hz: float
    adc_bits: int
    dac_bits: dict[str, int]
    rate: int = 1
    #: the ISR's supervisor (codegen.supervisor: recovery releases the outputs and zeroes the feedback
    #: state, the memories learn only when healthy); None: no supervisor
    supervision: Supervision | None = None
    #: the shock compensation (codegen.shock: the supervisor changes the VCM feedback's integrators once
    #: a fault is over); None: none
    shock: ShockCompensation | None = None
    #: the low-rate ops' carries, chosen with their phases (:class:`Carry`)
    carries: tuple[Carry, ...] = ()

    def __post_init__(self) -> None:
        seen: dict[str, Op] = {}
        for op in self.ops:
            if op.rate not in (1, self.rate) or not 0 <= op.phase < op.rate:
                raise ValueError(f"op {op.name}: rate {op.rate}, phase {op.phase} in a network of rate {self.rate}")
            if (op.kind is OpKind.INTERP) != bool(op.phase_coefs) or (
                    op.phase_coefs and (op.rate != 1 or len(op.phase_coefs) != self.rate
                                        or any(len(row) != len(op.taps) for row in op.phase_coefs))):
                raise ValueError(f"op {op.name}: an INTERP op is full-rate with one row of coefficients per phase")
            for tap in op.taps:
                src = op if tap.signal == op.name else seen.get(tap.signal)
                if tap.signal == op.name:
                    if tap.delay < max(1, op.rate):
                        raise ValueError(f"op {op.name} reads itself without delay")
                elif src is None:
                    raise ValueError(f"op {op.name} reads {tap.signal} before it is computed")
                if src.rate > 1 and (tap.delay % src.rate or (op.rate == 1 and op.kind is not OpKind.INTERP)):
                    raise ValueError(f"op {op.name} reads the low-rate {tap.signal} {tap.delay} samples back")
                if op.rate > 1 and src.rate == 1 and tap.delay < op.phase:
                    raise ValueError(f"op {op.name} (phase {op.phase}) reads {tap.signal} only {tap.delay} back")
            seen[op.name] = op

    def as_of_delay(self, op: Op, tap: Tap) -> int:
        """How far back ``tap`` reads, counted from the call at which ``op``'s period starts (phase 0):
        the delay of the time-invariant network whose samples the low-rate ops compute (the
        worst-case bounds are that network's).  Full-rate ops: the tap's delay."""
        if op.rate == 1 or tap.signal == op.name:
            return tap.delay
        src = self.op(tap.signal)
        if src.rate == 1:
            return tap.delay - op.phase
        late = src.phase > op.phase      # not computed yet in this period: the previous period's
        return tap.delay + (op.rate if late else 0)

    @functools.cached_property
    def _by_name(self) -> dict[str, Op]:
        return {op.name: op for op in self.ops}

    def op(self, name: str) -> Op:
        return self._by_name[name]

    def consumers(self, name: str) -> list[Op]:
        return [op for op in self.ops if op.name != name and any(t.signal == name for t in op.taps)]

    def max_delay(self, name: str) -> int:
        return max([t.delay for op in self.ops for t in op.taps if t.signal == name] + [0])


@dataclass(frozen=True)
class _Section:
    """One cascade section: ``b``, ``a`` in powers of z^-1 (float, for analysis) and the same
    coefficients in 40-digit arithmetic (``exact_b``, ``exact_a``), which quantisation rounds from."""

    b: np.ndarray
    a: np.ndarray
    exact_b: tuple = ()
    exact_a: tuple = ()


def _monic(roots) -> list:
    """``prod (x - r)`` in powers of x^-1 (descending in x), exactly, for a real set of at most two roots."""
    import mpmath as mp
    rs = [mp.mpc(complex(r).real, complex(r).imag) for r in roots]
    if not rs:
        return [mp.mpf(1)]
    if len(rs) == 1:
        return [mp.mpf(1), -rs[0].real]
    return [mp.mpf(1), -(rs[0] + rs[1]).real, (rs[0] * rs[1]).real]


def _cascade(rest: Zpk, block_name: str, scale: float) -> list[_Section]:
    """The cascade sections of a zpk part, gain included (``b``, ``a`` in powers of z^-1).

    Each section's polynomials are expanded from its (at most two) roots, and its share of the
    gain taken, in 40-digit arithmetic (mpmath), kept exactly and rounded once to float: the
    generated coefficients are functions of the roots alone, with no dependence on how a BLAS
    orders a product's sum, and quantisation rounds them from the 40-digit values (a float
    first would round twice: issue [1/4] item 3).
    """
    import mpmath as mp
    try:
        groups = section_groups(rest)
    except ValueError:
        raise ValueError(f"block {block_name}: cannot section its zeros (improper part)") from None
    n = max(len(groups), 1)
    total = rest.gain * scale
    if not groups:
        return [_Section(np.array([total]), np.array([1.0]))]
    sign = -1 if total < 0 else 1
    sections = []
    with mp.workdps(40):
        each = mp.root(abs(mp.mpf(rest.gain) * mp.mpf(scale)), n)
        for poles, zeros in groups:
            a = _monic(poles)
            b = [mp.mpf(0)] * (len(poles) - len(zeros)) + [each * v for v in _monic(zeros)]
            sections.append(_Section(np.array([float(v) for v in b]), np.array([float(v) for v in a]),
                                     tuple(b), tuple(a)))
    # A pure difference x[n] - x[n-1] (exact zero at z = 1) stays last: whatever
    # dead band the recursive sections before it settle in, a constant input
    # then gives exactly zero out (the DOB integrators downstream integrate it).
    last = sections.pop() if groups[-1] == ((0j,), [1.0 + 0j]) else None
    order = _order_for_noise([(x.b, x.a) for x in sections], f"block {block_name}")
    sections = [sections[i] for i in order] + ([last] if last is not None else [])
    first = sections[0]
    sections[0] = _Section(first.b * sign, first.a, tuple(-v if sign < 0 else v for v in first.exact_b), first.exact_a)
    return sections


def _noise_cost(sections: list[tuple[np.ndarray, np.ndarray]], length: int) -> float:
    """Sum over nodes of (node bound) x (l1 gain of its rounding to the output).

    Each node's format follows its bound, so its rounding error scales with
    it; this is the worst-case output error of the cascade up to a constant.
    """
    impulse = np.zeros(length)
    impulse[0] = 1.0
    forward = []          # input -> node i
    x = impulse
    for b, a in sections:
        x = lfilter(b, a, x)
        forward.append(float(np.sum(np.abs(x))))
    cost = 0.0
    for i, (_, a) in enumerate(sections):
        g = lfilter([1.0], a, impulse)
        for b2, a2 in sections[i + 1:]:
            g = lfilter(b2, a2, g)
        cost += forward[i] * float(np.sum(np.abs(g)))
    return cost


def _order_for_noise(sections: list[tuple[np.ndarray, np.ndarray]], what: str) -> list[int]:
    """The order (a permutation) that adjacent swaps reach while the rounding-noise cost falls.

    Starts from increasing pole radius (scipy's ``zpk2sos`` order); a cascade of
    one section is left alone.
    """
    if len(sections) < 2:
        return list(range(len(sections)))
    radius = max(float(np.max(np.abs(np.roots(a)))) if len(a) > 1 else 0.0 for _, a in sections)
    # A heuristic only (the proof is separate): long cascades (a ZPETC) get a shorter horizon.
    horizon = 1 << 15 if len(sections) <= 8 else 1 << 12
    length = int(min(max(256, 4 * math.ceil(math.log(1e-9) / math.log(max(radius, 1e-3)))), horizon))
    best = list(range(len(sections)))
    cost = _noise_cost([sections[i] for i in best], length)
    improved, sweep = True, 0
    while improved:
        improved, sweep = False, sweep + 1
        for i in range(len(best) - 1):
            trial = best[:i] + [best[i + 1], best[i]] + best[i + 2:]
            c = _noise_cost([sections[j] for j in trial], length)
            if decide(f"{what}: noise order, sweep {sweep}, swap {i + 1}: relative cost gain against 1e-9",
                      "controller", 1.0 - c / cost, 1e-9):
                best, cost, improved = trial, c, True
    return best


def _parallel(rest: PoleResidue, scale: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """(b, a) in powers of z^-1 for each parallel section of a pole-residue ``rest``.

    r/(z - p) = r z^-1 / (1 - p z^-1); a pair (n1 z + n0) / ((z - p)(z - conj p)) is
    (n1 z^-1 + n0 z^-2) / (1 - 2 Re p z^-1 + |p|^2 z^-2).  The real poles go two to a section,
    r1/(z - p1) + r2/(z - p2) = ((r1 + r2) z^-1 - (r1 p2 + r2 p1) z^-2) / (1 - (p1 + p2) z^-1 + p1 p2 z^-2)
    (:func:`_real_pairs`): one section, its one rounding and one term of the block's sum instead of
    two of each (about 10 instructions of a Cortex-M4 call less per pair, ``servogen pil``).
    """
    out = []
    poles = sorted(zip(rest.poles, rest.numerators), key=lambda pn: abs(pn[0]))
    for p, n in poles:
        if p.imag != 0.0:
            out.append((np.array([0.0, n[0] * scale, n[1] * scale]),
                        np.array([1.0, -2 * p.real, p.real ** 2 + p.imag ** 2])))
    real = [(p.real, n[0] * scale) for p, n in poles if p.imag == 0.0]   # stable: |p| < 1
    for pair in _real_pairs(real):
        if len(pair) == 1:
            (p, r), = pair
            out.append((np.array([0.0, r]), np.array([1.0, -p])))
        else:
            (p1, r1), (p2, r2) = pair
            out.append((np.array([0.0, r1 + r2, -(r1 * p2 + r2 * p1)]), np.array([1.0, -(p1 + p2), p1 * p2])))
    return sorted(out, key=lambda ba: float(np.max(np.abs(np.roots(ba[1])))))


def _real_pairs(real: list[tuple[float, float]]) -> list[tuple[tuple[float, float], ...]]:
    """The real poles (pole, residue) two to a section: neighbours in the order of their sections'
    l1 norms (|r| / (1 - |p|), the bound each output would have alone), so that a pair's output
    needs about the Q format of each of its poles' alone, and neither loses the bits of precision
    a pole of much smaller output would lose in a pair with a large one (on the shipped DOB: a
    worst-case fixed-vs-float error of 0.086 LSB, against 0.068 unpaired and 0.154 and 0.464 for
    the two other pairings of its four real poles).  Two poles closer than 0.05 stay first-order
    sections: a pair's roots move by about its quantised coefficients' error over their distance.
    An odd one out (the largest norm) stays alone."""
    by_norm = sorted(real, key=lambda pr: abs(pr[1]) / (1.0 - abs(pr[0])))
    out: list[tuple[tuple[float, float], ...]] = []
    while by_norm:
        if len(by_norm) >= 2 and abs(by_norm[0][0] - by_norm[1][0]) >= 0.05:
            out.append((by_norm[0], by_norm[1]))
            by_norm = by_norm[2:]
        else:
            out.append((by_norm[0],))
            by_norm = by_norm[1:]
    return out


def _section_op(name: str, source: str, b: np.ndarray, a: np.ndarray, block: DiscreteBlock,
                label: str, coef_ref: float | None = None, exact_b: tuple = (), exact_a: tuple = ()) -> Op:
    taps, coefs, exact = [], [], []
    for d, c in enumerate(b):
        if c != 0.0:
            taps.append(Tap(source, d))
            coefs.append(float(c))
            exact.append(exact_b[d] if exact_b else None)
    for d, c in enumerate(a[1:], start=1):
        if c != 0.0:
            taps.append(Tap(name, d))
            coefs.append(float(-c))
            exact.append(-exact_a[d] if exact_a else None)
    ref = float(np.max(np.abs(b))) if coef_ref is None else coef_ref
    return Op(name=name, kind=OpKind.SECTION, taps=tuple(taps), coefs=tuple(coefs), block=block.name,
              label=label, domain=block.output_domain, coef_ref=ref,
              exact=tuple(exact) if exact_b or exact_a else ())


def _block_ops(block: DiscreteBlock, scale: float, clamp_norm: float) -> tuple[list[Op], list[tuple[Tap, float]]]:
    """The ops of one block and its contributions (tap, coefficient) to its output signal.

    Stable branches become cascade or parallel sections; the integrator chain
    becomes nested accumulators, last first, so each reads the next one's
    previous value: ``I_m[n] = clamp(I_m[n-1] + r_m x[n-1] + I_{m+1}[n-1])``.
    """
    ops: list[Op] = []
    out: list[tuple[Tap, float]] = []
    src = block.input
    counts = {"s": 0, "p": 0}
    if block.prefilter:
        taps = [(Tap(src, j), c) for j, c in enumerate(block.prefilter) if c != 0.0]
        what = block.params.get("prefilter", "band split")
        ops.append(Op(name=f"{block.name}_fir", kind=OpKind.SECTION, taps=tuple(t for t, _ in taps),
                      coefs=tuple(c for _, c in taps), block=block.name,
                      label=f"FIR prefilter, {len(block.prefilter)} taps ({what})", domain="adc"))
        src = ops[-1].name

    def name(kind: str) -> str:
        counts[kind] += 1
        return f"{block.name}_{kind}{counts[kind]}"

    for branch in block.branches:
        if isinstance(branch, IntegratorChain):
            k = len(branch.residues)
            names = [f"{block.name}_int"] if k == 1 else [f"{block.name}_i{m}" for m in range(1, k + 1)]
            for m in range(k, 0, -1):
                taps, coefs = [Tap(src, 1)], [branch.residues[m - 1] * scale]
                if m < k:
                    taps.append(Tap(names[m], 1))
                    coefs.append(1.0)
                what = "integrator r/(z-1)" if k == 1 else f"integrator {m} of {k}, sum r_m/(z-1)^m"
                ops.append(Op(name=names[m - 1], kind=OpKind.INTEGRATOR, taps=tuple(taps), coefs=tuple(coefs),
                              block=block.name, label=f"{what}, clamped (anti-windup)",
                              domain=block.output_domain, clamp=clamp_norm))
            # One op rounds the int64 state to an int32 signal, once, on its way out.
            ops.append(Op(name=f"{block.name}_iout", kind=OpKind.SECTION, taps=(Tap(names[0], 0),), coefs=(1.0,),
                          block=block.name, label="integrator output, rounded to a signal",
                          domain=block.output_domain))
            out.append((Tap(f"{block.name}_iout", 0), 1.0))
        else:
            out.extend(_part_ops(branch.part, src, block, scale, name, ops))
    return ops, out


def _part_ops(part, src: str, block: DiscreteBlock, scale: float, name, ops: list[Op]) -> list[tuple[Tap, float]]:
    """Sections of one stable part; returns its outputs as (tap, coefficient)."""
    if isinstance(part, PoleResidue):
        feed = [(Tap(src, 0), part.direct * scale)] if part.direct else []
        sections = _parallel(part, scale)
        branch_ref = max(float(np.max(np.abs(b))) for b, _ in sections) if sections else 0.0
        for i, (b, a) in enumerate(sections, start=1):
            order = "first" if len(a) == 2 else "second"
            op = _section_op(name("p"), src, b, a, block, f"{order}-order parallel section {i} of {len(sections)}",
                             coef_ref=branch_ref)
            ops.append(op)
            feed.append((Tap(op.name, 0), 1.0))
        return feed
    sections = _cascade(part, block.name, scale)
    prev = src
    for i, sec in enumerate(sections, start=1):
        label = {0: "gain", 1: "first-order DF-I section", 2: "second-order DF-I section"}[len(sec.a) - 1]
        op = _section_op(name("s"), prev, sec.b, sec.a, block, f"{label} {i} of {len(sections)}",
                         exact_b=sec.exact_b, exact_a=sec.exact_a)
        ops.append(op)
        prev = op.name
    return [(Tap(prev, 0), 1.0)]


def _memory_ops(memory, adc_full_scale_m: float) -> list[Op]:
    """The MEMORY op and its read (normalised units: both sides are ADC-domain signals).

    A low-rate memory (``memory.rate`` = R) is written at calls ``jR + p`` (p its
    phase); its read is the linear interpolation between the slot a revolution back
    and the one before it, ``((q + 1) M[j - d] + (R - 1 - q) M[j - d - 1]) / R`` at
    call ``jR + p + q``: the low-rate signal held, then averaged over R calls, which
    is what :mod:`codegen.design.lifting` lifts."""
    n, hq, r = memory.period, memory.half_q, memory.rate
    taps = [Tap(memory.source, j * r) for j, c in enumerate(memory.learn) if c != 0.0]
    coefs = [c for c in memory.learn if c != 0.0]
    taps += [Tap(memory.name, (n - hq + i) * r) for i in range(len(memory.q))]
    coefs += list(memory.q)
    what = f"{n} samples" if r == 1 else f"{n} slots, one per {r} samples"
    write = Op(name=memory.name, kind=OpKind.MEMORY, taps=tuple(taps), coefs=tuple(coefs), block=memory.name,
               label=f"one-revolution memory ({what}), learned feed-forward, clamped",
               domain="adc", clamp=memory.clamp_m / adc_full_scale_m, gate=memory.gate, rate=r,
               phase=memory.phase)
    d = memory.read_delay
    if r == 1:
        read = Op(name=memory.read, kind=OpKind.SECTION, taps=(Tap(memory.name, d),), coefs=(1.0,),
                  block=memory.name, label="memory read: the phase n, a revolution back", domain="adc")
    else:
        held = [(n_ - memory.phase) % r for n_ in range(r)]     # calls since the memory was written
        rows = tuple(((q + 1) / r, (r - 1 - q) / r) for q in held)
        read = Op(name=memory.read, kind=OpKind.INTERP, taps=(Tap(memory.name, d * r), Tap(memory.name, (d + 1) * r)),
                  coefs=(1.0, (r - 1) / r), block=memory.name, domain="adc", phase_coefs=rows,
                  label="memory read: the phase n, a revolution back, interpolated to the full rate")
    return [write, read]


def _section_read(block: DiscreteBlock, contributions: list[tuple[Tap, float]], rate: int) -> Op:
    """The full-rate read of a low-rate block (its last section, computed at the block's
    ``read_phase``): the interpolation of its two newest computations (README contract item 8),
    ``((q + 1) a + (R - 1 - q) b) / R`` at the call ``q`` calls after the section computes."""
    if len(contributions) != 1 or contributions[0][1] != 1.0 or contributions[0][0].delay:
        raise ValueError(f"block {block.name}: a low-rate block read at the full rate must end in one section")
    last = contributions[0][0].signal
    rows = tuple(((q + 1) / rate, (rate - 1 - q) / rate) for q in ((n - block.read_phase) % rate for n in range(rate)))
    return Op(name=f"{block.name}_read", kind=OpKind.INTERP, taps=(Tap(last, 0), Tap(last, rate)),
              coefs=(1.0, (rate - 1) / rate), block=block.name, domain=block.output_domain, phase_coefs=rows,
              label=f"{block.kind} at fs / {rate}, interpolated to the full rate")


def realize(controller: Controller, drive: DriveSpec) -> Network:
    """Build the ISR network of a controller (float, normalised units).

    Blocks are taken in design order; an intermediate signal (a sum) becomes
    one op, made when the first block that reads it is reached, from its
    pass-through inputs and the contributions of the blocks that wrote it.
    """
    inputs = ["error"] + (["reference"] if controller.uses_reference else [])
    ops: list[Op] = [Op(name=name, kind=OpKind.INPUT, taps=(), coefs=(), block="",
                        label=f"{'focus error' if name == 'error' else 'reference'}, ADC code",
                        domain="adc", source=name) for name in inputs]
    pending: dict[str, list[tuple[Tap, float]]] = {a: [] for a in ACTUATORS}
    for name, passthrough in controller.sums:
        pending[name] = [(Tap(p.lstrip("-"), 0), -1.0 if p.startswith("-") else 1.0) for p in passthrough]
    done = set(inputs)
    reads = {m.read: m for m in controller.memories}
    fs = drive.sample_rate_hz
    # the blocks at fs / R read at the full rate (the 2DOF at the learning's rate): R, and their phases
    pins = {b.name: b.read_phase for b in controller.blocks if b.read_phase is not None}
    rates = {m.rate for m in controller.memories} | {round(fs / b.fs_hz) for b in controller.blocks
                                                     if b.name in pins}
    if len(rates) > 1:
        raise ValueError(f"one low rate per ISR, not fs / {sorted(rates)}")
    rate = max(rates | {1})
    low: set[str] = set()      # the low-rate signals (rate > 1: the learning at fs / rate)
    sup = supervision(drive)

    def full_scale(domain: str) -> float:
        return drive.adc.full_scale_m if domain == "adc" else drive.dac[domain].full_scale

    def materialise(signal: str) -> None:
        if signal in done:
            return
        terms = pending.pop(signal)
        for tap, _ in terms:           # what the sum reads first: other sums, a memory's read
            if tap.signal in reads and tap.signal not in done:
                memory = reads[tap.signal]
                materialise(memory.source)
                ops.extend(_memory_ops(memory, drive.adc.full_scale_m))
                done.update((memory.name, memory.read))
            elif tap.signal in pending and tap.signal not in ACTUATORS:
                materialise(tap.signal)
        slow = bool(terms) and all(t.signal in low for t, _ in terms)   # a sum of low-rate signals is one
        ops.append(Op(name=signal, kind=OpKind.SECTION, taps=tuple(t for t, _ in terms),
                      coefs=tuple(c for _, c in terms), block="", label="sum", domain="adc",
                      rate=rate if slow else 1))
        if slow:
            low.add(signal)
        done.add(signal)

    for block in controller.blocks:
        materialise(block.input)
        scale = full_scale(block.input_domain) / full_scale(block.output_domain)
        block_ops, contributions = _block_ops(block, scale, block.clamp / full_scale(block.output_domain))
        if rate > 1 and abs(block.fs_hz * rate - drive.sample_rate_hz) <= 1e-9 * drive.sample_rate_hz:
            block_ops = [replace(op, taps=tuple(Tap(t.signal, t.delay * rate) for t in op.taps), rate=rate)
                         for op in block_ops]
            low.update(op.name for op in block_ops)
            contributions = [(Tap(t.signal, t.delay * rate), c) for t, c in contributions]
            if block.name in pins:
                read = _section_read(block, contributions, rate)
                block_ops.append(read)
                contributions = [(Tap(read.name, 0), 1.0)]
        if sup is not None and sup.hold and block.output in ACTUATORS:
            block_ops = [replace(op, hold_on=block.output) if op.kind is OpKind.INTEGRATOR else op
                         for op in block_ops]
        ops.extend(block_ops)
        if block.output not in pending:
            raise ValueError(f"block {block.name} writes {block.output} after it was read")
        pending[block.output].extend(contributions)
    for actuator in ACTUATORS:
        terms = pending.pop(actuator)
        ops.append(Op(name=f"{actuator}_out", kind=OpKind.OUTPUT, taps=tuple(t for t, _ in terms),
                      coefs=tuple(c for _, c in terms), block="",
                      label=f"{actuator.upper()} command, DAC code", domain=actuator, source=actuator))
    from .schedule import schedule_low_rate   # it builds on this module's Op: imported when used
    scheduled, carries = schedule_low_rate(ops, rate, pins, sup.rev_end_phases if sup else frozenset())
    return Network(ops=tuple(scheduled), fs_hz=drive.sample_rate_hz, adc_bits=drive.adc.bits,
                   dac_bits={a: drive.dac[a].bits for a in ACTUATORS}, rate=rate, supervision=sup,
                   carries=tuple(carries))
