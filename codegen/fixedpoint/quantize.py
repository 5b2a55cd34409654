"""Stage 5b: Q formats, integer coefficients and the overflow proof.

Every signal ``x`` is stored as an integer ``X`` with ``x = X * 2^-f`` in
normalised units; ``f`` is its number of fractional bits, so a w-bit signal
is in Q(w-1-f).f.  Every op sums products into an accumulator with ``F``
fractional bits, then rounds it back to its own format:

    acc = sum_i  C_i * X_i * 2^k_i            (int64)
    Y   = round_shift(acc, F - f)             (rounded once)

Each coefficient is ``c_i = C_i * 2^-e_i`` with its own exponent, so it keeps
``coef_bits`` of precision whatever its size, and ``k_i = F - f_i - e_i >= 0``
aligns the product to the accumulator (an exact multiplication by 2^k_i).

Formats, op by op, from the worst-case bounds of
:mod:`codegen.fixedpoint.bounds`:

* INPUT: the ADC code, f = adc_bits - 1, clamped to the ADC range.
* SECTION: the largest f for which the node's bound fits ``state_bits``
  (minus ``headroom_bits``); F as large as the recursion coefficients allow
  at full precision, and small enough that every partial sum fits
  ``acc_bits``.
* INTEGRATOR: an int64 accumulator at the largest F its clamp allows (every
  bit lost in an integrator's increments would be integrated), clamped to its
  anti-windup limit; one op reads it, rounding it once to an int32 signal.
* OUTPUT: the DAC code, f = dac_bits - 1, saturated to the DAC range.
* INTERP: a memory's linear interpolation between its slots ``a`` (newer) and
  ``b`` (older), in the memory's format, as a *step* rounded once a period:
  ``step = round_shift(C a - C b, S)`` with ``C = round(2^S / R)``, and at
  the call ``q`` calls after the memory's write ``b + (q + 1) step``, or ``a``
  itself at the period's last call (:func:`interp_shape`; README contract item
  8).  Its bound is the memory's clamp plus ``R`` LSB (each step's rounding,
  at most 1 LSB, times at most R); it is a source of the bounds
  (:mod:`codegen.fixedpoint.bounds`).  A low-rate section's read is the same
  interpolation of its two newest computations, ``b + step`` at the section's
  own call; its bound is the section's proved bound plus ``R`` LSB.
* Low-rate ops are quantised as any other: their bounds are those of the
  time-invariant network they sample.
* Alignment: a signal a *unit sum* reads (a full-rate SECTION with no
  recursion whose every coefficient is +-2^m: the feed-forward's injections
  ``vcm_in = fb_error + vcm_memory_read``, and ``fb_error`` itself) is stored
  no finer than that sum when that drops at most :data:`MAX_ALIGN_BITS` of
  its fractional bits (:func:`_alignment_caps`): a memory in its clamp's
  format, a section in its bound's, a low-rate section read through an
  interpolation.  The sum is then a plain 32-bit add (no 64-bit rounding),
  and the signal loses bits far below the ADC's LSB (2^-28 of 20 um is
  7.5e-14 m); the proof and the error bound below count them as any other.

The proof: with the formats fixed and the coefficients quantised, the bounds
are recomputed *with the quantised coefficients and every rounding error as
an extra source* (|e| <= 1/2 LSB, or 1 LSB for floor), and each node's
integer bound must fit its word; a node that does not fit loses a fractional
bit and the pass repeats.  Each accumulator's bound is the sum over its taps
of ``|C_i| 2^k_i bound(X_i)`` (which bounds every partial sum, in any order)
plus the rounding offset, and must fit ``acc_bits``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..errors import RealizationError
from ..numerics import note
from ..spec import FixedPointSpec
from .arith import rounding_error_range, word_max
from .bounds import Source, impulse_l1, response_length, simulate_impulses
from .network import Network, Op, OpKind, Tap

__all__ = ["FixedOp", "FixedNetwork", "quantize", "interp_shape"]

#: Relative safety factor on float64-computed l1 norms.
L1_SAFETY = 1e-6

#: Largest right or left shift the generated code may use (the runtime's
#: primitives are defined for 0 <= s <= 62).
MAX_SHIFT = 62

#: Bits a section's coefficient keeps below its reference (``Op.coef_ref``): a coefficient far
#: smaller than its section's largest is known only to the section's accuracy (the central
#: controller's residue of 0.067 beside 7e4: 4e-11 of itself between BLAS kernels, 4e-17 of the
#: branch), and quantised to 31 bits of itself the C would carry that noise.
COEF_GUARD_BITS = 8

#: An integrator's input coefficient is aligned to the integrator's format (its product added
#: exactly, no rounding) when it keeps at least this many significant bits there: a relative error
#: of at most 2^-22 (2.4e-7) in an integrator's gain, against a 64-bit rounding of the product that
#: costs some 9 Cortex-M4 instructions a call per term (issue [2/4]'s CPU budget).  Below it the
#: product is rounded into the integrator and the coefficient keeps its 31 bits.
ALIGNED_INTEGRATOR_BITS = 22

#: A signal read by a unit sum is stored in the sum's format when that drops at most this many of its
#: fractional bits (module doc, "Alignment").  The shipped drive's three sums need 1 and 2:
#: ``fb_error`` (Q2.29 -> Q3.28, and the 2DOF model read it sums, Q1.30 -> Q3.28) and the two memories
#: (Q1.30 -> Q3.28), for 24 instructions off the worst call (``servogen pil``, 385 -> 361 over 20,000
#: samples).  A DAC output is not a unit sum: its operands keep their formats.
MAX_ALIGN_BITS = 2


@dataclass(frozen=True)
class FixedOp:
    """One op with its integer realisation.

    ``coefs[i] * 2^shifts[i]`` multiplies ``taps[i]`` into the accumulator (a
    negative shift, integrators only, rounds the product by 2^-shift); a
    ``wide`` tap is an int64 integrator state, added times ``2^shifts[i]``
    with no multiplication.  ``bound`` bounds ``|value|`` (before saturation,
    for an OUTPUT) and ``acc_bound`` every partial sum of the accumulator
    including the rounding offset; both are proved by :func:`quantize`.
    ``lo``/``hi`` are explicit clamp or saturation limits.
    """

    name: str
    kind: OpKind
    block: str
    label: str
    domain: str
    source: str
    taps: tuple[Tap, ...]
    coefs: tuple[int, ...]
    shifts: tuple[int, ...]
    wide: tuple[bool, ...]
    frac_bits: int
    acc_frac_bits: int
    storage_bits: int
    lo: int | None
    hi: int | None
    bound: int = 0
    acc_bound: int = 0
    real_bound: float = 0.0
    gate: int = 0
    rate: int = 1
    phase: int = 0
    #: INTERP: the call (n mod rate) at which its value is its newer slot exactly and the next period's
    #: step is computed: the period's last call before the memory's write
    knot: int = 0

    @property
    def shift(self) -> int:
        """Right shift (with rounding) from accumulator to value; 0 for integrators (a memory rounds)."""
        return 0 if self.kind in (OpKind.INTEGRATOR, OpKind.INPUT) else self.acc_frac_bits - self.frac_bits

    def real_coefs(self, tap_frac: dict[str, int]) -> tuple[float, ...]:
        """Coefficients as realised, in normalised units."""
        return tuple(c * 2.0 ** (k + tap_frac[t.signal] - self.acc_frac_bits)
                     for t, c, k in zip(self.taps, self.coefs, self.shifts))


@dataclass(frozen=True)
class FixedNetwork:
    """The quantised network with its proof, ready to lower to C."""

    network: Network
    ops: tuple[FixedOp, ...]
    spec: FixedPointSpec
    error_bound_lsb: dict[str, float]
    response_error: dict[str, float]

    def op(self, name: str) -> FixedOp:
        for op in self.ops:
            if op.name == name:
                return op
        raise KeyError(name)

    def frac(self) -> dict[str, int]:
        return {op.name: op.frac_bits for op in self.ops}


def _qround(x: float) -> int:
    """Round half away from zero: symmetric, so c and -c quantise to C and -C
    (a section g (1, -1) keeps its exact zero at z = 1)."""
    return int(math.copysign(math.floor(abs(x) + 0.5), x))


def _qround_scaled(c: float, exact, e: int) -> int:
    """``_qround(c 2^e)``, from the coefficient's 40-digit value when it has one (``exact``): a
    float first would round twice, and a value within 2^-53 of a half-integer could go either way."""
    if exact is None:
        return _qround(c * 2.0 ** e)
    import mpmath as mp
    with mp.workdps(40):
        x = mp.ldexp(mp.mpf(exact), e)
        return int(mp.sign(x) * mp.floor(abs(x) + mp.mpf(0.5)))


def _term_bound(c: int, k: int, tap_bound: int) -> int:
    """Bound on one term: |C X 2^k|, or for k < 0 the product rounded by 2^-k."""
    product = abs(c) * tap_bound
    return product << k if k >= 0 else (product >> -k) + 1


def interp_shape(net: Network, op: Op) -> tuple[Op, int]:
    """The low-rate signal an INTERP op interpolates, and its knot (README contract item 8).

    An INTERP reads one low-rate op (period ``R = net.rate``) at two slots, ``a`` then ``b`` one
    computation older, with the rows of a linear interpolation from the call at which that op is
    written (its phase): ``((q + 1) / R, (R - 1 - q) / R)`` at the call ``q`` calls after it (as
    :mod:`codegen.fixedpoint.network` builds a memory's read).  Two sources:

    * a MEMORY, read a revolution back (``a`` at least one computation back): its knot is the call
      before its write, where the value is ``a`` itself, and its ring already holds the slot after
      ``a``, from which the next period's step is made;
    * a low-rate SECTION (a filter at fs / R, its newest computation ``a``, tap delay 0): its knot is
      its own call, right after it computes, where the step is made from ``a`` and ``b`` and the
      value is ``b + step`` (its output is a period late: nothing newer than ``a`` exists).

    Anything else is refused."""
    r = net.rate
    taps = op.taps
    src = net.op(taps[0].signal) if taps else None
    section = src is not None and src.kind is OpKind.SECTION and src.rate > 1
    if (len(taps) != 2 or src is None or not (section or src.kind is OpKind.MEMORY) or taps[1].signal != src.name
            or taps[1].delay != taps[0].delay + r or (taps[0].delay != 0 if section else taps[0].delay < r)):
        raise RealizationError(f"{op.name}: an interpolation reads one memory (a revolution back) or one "
                               "low-rate section (its newest computation) at two slots, the second one "
                               "computation older")
    knot = src.phase if section else (src.phase - 1) % r
    for n, row in enumerate(op.phase_coefs):
        q = (n - src.phase) % r
        if not (math.isclose(row[0], (q + 1) / r, abs_tol=1e-15)
                and math.isclose(row[1], (r - 1 - q) / r, abs_tol=1e-15)):
            raise RealizationError(f"{op.name}: its phase {n} row {row} is not the linear interpolation "
                                   f"from the write of {src.name}")
    return src, knot


class _Planner:
    def __init__(self, net: Network, spec: FixedPointSpec):
        self.net = net
        self.spec = spec
        self.cmax = word_max(spec.coef_bits)
        self.smax = word_max(spec.state_bits)
        self.amax = word_max(spec.acc_bits)
        self.err = max(abs(e) for e in rounding_error_range(spec.rounding))

    # ------------------------------------------------------------------ bounds
    def value_sources(self, fixed: dict[str, FixedOp] | None = None) -> list[tuple[Source, float]]:
        """The sources of the bounds with their bounds (normalised units); an interpolation of a
        section has the bound its section gets, filled in by :meth:`bounds`."""
        out = []
        for op in self.net.ops:
            if op.kind is OpKind.INPUT:
                out.append((Source(op.name, "value"), 1.0))
            elif op.kind in (OpKind.INTEGRATOR, OpKind.MEMORY):
                out.append((Source(op.name, "value"), float(op.clamp)))
            elif op.kind is OpKind.INTERP:
                src, _ = interp_shape(self.net, op)
                if src.kind is OpKind.SECTION:
                    out.append((Source(op.name, "value"), math.nan))
                    continue
                bound = (fixed[op.name].bound * 2.0 ** -fixed[op.name].frac_bits if fixed is not None
                         else float(src.clamp))
                out.append((Source(op.name, "value"), bound))
        return out

    def bounds(self, coefs: dict[str, tuple[float, ...]], noise: dict[str, float],
               fixed: dict[str, FixedOp] | None = None) -> dict[str, float]:
        """Every SECTION's and OUTPUT's worst case (normalised units).  An interpolation of a
        section is a convex combination of two of its values, so its bound is the section's, plus
        its steps' rounding (``R`` LSB of its format, once the format is known): the section, before
        it in the network, is resolved first (its bound cannot depend on its own interpolation)."""
        sources = self.value_sources(fixed) + [(Source(n, "noise"), b) for n, b in noise.items()]
        l1 = impulse_l1(self.net, coefs, [s for s, _ in sources])
        bound_of = dict(sources)
        out: dict[str, float] = {}
        for op in self.net.ops:
            if op.kind is OpKind.INTERP and math.isnan(bound_of[Source(op.name, "value")]):
                src, _ = interp_shape(self.net, op)
                if l1[Source(op.name, "value")][src.name] != 0.0:
                    raise RealizationError(f"{op.name}: the section it interpolates, {src.name}, reads it back")
                lsb = self.net.rate * 2.0 ** -fixed[op.name].frac_bits if fixed is not None else 0.0
                bound_of[Source(op.name, "value")] = out[src.name] + lsb
            elif op.kind in (OpKind.SECTION, OpKind.OUTPUT):
                # an interpolation not resolved yet comes later in the network: it reaches no op before it
                out[op.name] = sum(l1[s][op.name] * b for s, b in bound_of.items()
                                   if not math.isnan(b)) * (1.0 + L1_SAFETY)
        return out

    # ------------------------------------------------------------------ search
    def plan(self) -> dict[str, FixedOp]:
        net, spec = self.net, self.spec
        real = self.bounds({op.name: op.coefs for op in net.ops}, {})
        frac: dict[str, int] = {}
        for op in net.ops:
            if op.kind is OpKind.INPUT:
                frac[op.name] = net.adc_bits - 1
            elif op.kind is OpKind.OUTPUT:
                frac[op.name] = net.dac_bits[op.source] - 1
            elif op.kind is OpKind.SECTION:
                frac[op.name] = self._frac_for(real[op.name]) - spec.headroom_bits
        for _ in range(64):
            # the aligned ops' formats at most their caps (a memory's cap is its only entry here)
            caps = self._alignment_caps(frac)
            frac = {**frac, **{n: min(frac.get(n, c), c) for n, c in caps.items()}}
            fixed = self._quantize(frac)
            tap_frac = {n: f.frac_bits for n, f in fixed.items()}
            qcoefs = {n: (f.real_coefs(tap_frac) if f.kind in (OpKind.SECTION, OpKind.OUTPUT)
                          else net.op(n).coefs) for n, f in fixed.items()}
            noise = {n: self.err * 2.0 ** -f.frac_bits for n, f in fixed.items()
                     if f.kind is OpKind.SECTION and f.shift > 0}
            proven = self.bounds(qcoefs, noise, fixed)
            over = [n for n, f in fixed.items() if f.kind is OpKind.SECTION
                    and math.ceil(proven[n] * 2.0 ** f.frac_bits) + 1 > self.smax]
            if not over:
                return self._finish(fixed, proven)
            for n in over:
                frac[n] = fixed[n].frac_bits - 1
        raise RealizationError("the fixed-point format search did not converge")

    def _format_owner(self, name: str) -> Op | None:
        """The op whose format ``name`` is stored in, when alignment may choose it: a section (not an
        integrator's read), a memory, or, for an interpolation, the memory or section it reads."""
        op = self.net.op(name)
        if op.kind is OpKind.INTERP:
            op = self.net.op(op.taps[0].signal)
        if op.kind is OpKind.MEMORY:
            return op
        if op.kind is OpKind.SECTION and all(self.net.op(t.signal).kind is not OpKind.INTEGRATOR for t in op.taps):
            return op
        return None

    def _natural_frac(self, op: Op, frac: dict[str, int]) -> int:
        return self._frac_for(float(op.clamp)) if op.kind is OpKind.MEMORY else frac[op.name]

    def _alignment_caps(self, frac: dict[str, int]) -> dict[str, int]:
        """Each aligned op's largest format (module doc, "Alignment"), for the sums' formats ``frac``:
        a sum's own cap, when it has one, is its format, so the caps are found as a fixed point."""
        caps: dict[str, int] = {}
        sums = [op for op in self.net.ops if op.kind is OpKind.SECTION and op.rate == 1 and op.taps
                and all(t.signal != op.name for t in op.taps)
                and all(c != 0.0 and math.frexp(abs(c))[0] == 0.5 for c in op.coefs)]
        for _ in range(len(sums) + 1):
            changed = False
            for op in sums:
                f_sum = min(frac[op.name], caps.get(op.name, frac[op.name]))
                for t in op.taps:
                    owner = self._format_owner(t.signal)
                    if owner is None or owner.name == op.name:
                        continue
                    natural = self._natural_frac(owner, frac)
                    if f_sum < natural <= f_sum + MAX_ALIGN_BITS and caps.get(owner.name, natural) > f_sum:
                        caps[owner.name] = f_sum
                        changed = True
            if not changed:
                return caps
        raise RealizationError("the fixed-point alignment of sums did not converge")

    def _frac_for(self, bound: float) -> int:
        if bound <= 0.0:
            return self.spec.state_bits - 2
        return math.floor(math.log2((self.smax - 2) / bound))

    # ------------------------------------------------------------------ taps
    def _tap(self, c: float, f_tap: int, f_acc: int, round_product: bool = False,
             ref: float = 0.0, exact=None) -> tuple[int, int]:
        """(C, k) with c ~ C 2^-e at full precision, k = f_acc - f_tap - e.

        k >= 0 aligns the product exactly; with ``round_product`` (integrator
        inputs only) k < 0 is allowed: the product is rounded by 2^-k into the
        accumulator, so the coefficient keeps all its bits, unless aligned it
        still keeps ``ALIGNED_INTEGRATOR_BITS`` of them (then k = 0).
        """
        if c == 0.0:
            return 0, 0
        e = math.floor(math.log2(self.cmax / abs(c)))
        if abs(_qround_scaled(c, exact, e)) > self.cmax:
            e -= 1
        if round_product and e > f_acc - f_tap and \
                abs(_qround_scaled(c, exact, f_acc - f_tap)) >= 1 << (ALIGNED_INTEGRATOR_BITS - 1):
            e = f_acc - f_tap
        if ref > abs(c):        # no finer than its reference allows (COEF_GUARD_BITS below it)
            e = min(e, math.floor(math.log2(self.cmax / ref)) + COEF_GUARD_BITS)
        if not round_product:
            e = min(e, f_acc - f_tap)
        e = max(e, f_acc - f_tap - MAX_SHIFT)
        e = min(e, f_acc - f_tap + MAX_SHIFT)
        return _qround_scaled(c, exact, e), f_acc - f_tap - e

    def _acc_worst(self, ints: list[int], shifts: list[int], tap_bounds: list[int], shift: int) -> int:
        return sum(_term_bound(c, k, b) for c, k, b in zip(ints, shifts, tap_bounds)) + \
            ((1 << (shift - 1)) if shift > 0 else 0)

    def _accumulate(self, op: Op, f_out: int, frac: dict[str, int], bounds: dict[str, int], own_bound: int,
                    shrink_out: bool) -> tuple[list[int], list[int], int, int] | None:
        """Integer taps, value format and accumulator format of a summing op.

        Full precision for the recursion coefficients fixes F (FIR-only ops get
        31 guard bits); F then falls until the worst-case sum fits ``acc_bits``.
        With ``shrink_out`` the value format follows F down (a section); without,
        it is fixed (a memory's, by its clamp) and None says it cannot be held.
        """
        own = [abs(c) for t, c in zip(op.taps, op.coefs) if t.signal == op.name and c != 0.0]
        f_acc = min([f_out + math.floor(math.log2(self.cmax / a)) for a in own] + [f_out + 31, f_out + MAX_SHIFT])
        while shrink_out or f_acc >= f_out:
            f_out = min(f_out, f_acc)
            tf = [f_out if t.signal == op.name else frac[t.signal] for t in op.taps]
            refs = [1.0 if t.signal == op.name else op.coef_ref for t in op.taps] if op.coef_ref else [0.0] * len(tf)
            exact = op.exact or (None,) * len(tf)
            pairs = [self._tap(c, f, f_acc, ref=r, exact=x) for c, f, r, x in zip(op.coefs, tf, refs, exact)]
            ints, shifts = [p[0] for p in pairs], [p[1] for p in pairs]
            tb = [own_bound if t.signal == op.name else bounds[t.signal] for t in op.taps]
            if self._acc_worst(ints, shifts, tb, f_acc - f_out) <= self.amax:
                return ints, shifts, f_out, f_acc
            f_acc -= 1
        return None

    def _section(self, op: Op, frac: dict[str, int], bounds: dict[str, int]) -> FixedOp:
        found = self._accumulate(op, frac[op.name], frac, bounds, self.smax, shrink_out=True)
        assert found is not None
        ints, shifts, f_out, f_acc = found
        return FixedOp(op.name, op.kind, op.block, op.label, op.domain, op.source, op.taps, tuple(ints),
                       tuple(shifts), (False,) * len(ints), f_out, f_acc, 32, None, None)

    def _memory(self, op: Op, frac: dict[str, int], bounds: dict[str, int]) -> FixedOp:
        """A one-revolution memory: the largest format its clamp allows, rounded once, then clamped.

        Its accumulator holds the learning input and the Q-filtered recursion a
        revolution back, at full precision for the recursion coefficients.
        """
        f_out = min(self._frac_for(float(op.clamp)), frac.get(op.name, self.spec.state_bits))   # its alignment cap
        clamp = math.floor(op.clamp * 2.0 ** f_out)
        found = self._accumulate(op, f_out, frac, bounds, clamp, shrink_out=False)
        if found is None:
            raise RealizationError(f"block {op.block}: the memory's accumulator cannot hold its sum within "
                                   f"fixed_point.acc_bits = {self.spec.acc_bits}")
        ints, shifts, f_out, f_acc = found
        return FixedOp(op.name, op.kind, op.block, op.label, op.domain, op.source, op.taps, tuple(ints),
                       tuple(shifts), (False,) * len(ints), f_out, f_acc, 32, -clamp, clamp, bound=clamp,
                       gate=op.gate)

    def _interp(self, op: Op, frac: dict[str, int], bounds: dict[str, int]) -> FixedOp:
        """An interpolation (module doc): in its source's format, its step ``round_shift(C a - C b, S)``
        with ``C = round(2^S / R)`` at the coefficients' full precision; its bound its source's
        plus R LSB, which covers every value ``b + j step`` (j <= R) the C stores (a memory's is its
        clamp; a section's is proved with it, :meth:`_finish`)."""
        src, knot = interp_shape(self.net, op)
        r = self.net.rate
        f_out = frac[src.name]
        s = self.spec.coef_bits - 1
        c = _qround(2.0 ** s / r)
        bound = bounds[src.name] + r
        if src.kind is OpKind.MEMORY and bound > self.smax:
            raise RealizationError(f"{op.name}: its interpolated values reach {bound}, beyond fixed_point."
                                   f"state_bits = {self.spec.state_bits}")
        acc = self._acc_worst([c, c], [0, 0], [bounds[src.name]] * 2, s)
        if acc > self.amax:
            raise RealizationError(f"{op.name}: the interpolation's step cannot be held within "
                                   f"fixed_point.acc_bits = {self.spec.acc_bits}")
        return FixedOp(op.name, op.kind, op.block, op.label, op.domain, op.source, op.taps, (c, -c),
                       (0, 0), (False, False), f_out, f_out + s, 32, None, None, bound=bound, knot=knot)

    def _chains(self) -> list[list[Op]]:
        """Integrators grouped by wide (int64) taps between them: one format per group."""
        groups: list[list[Op]] = []
        for op in self.net.ops:
            if op.kind is not OpKind.INTEGRATOR:
                continue
            linked = [g for g in groups if any(t.signal in {o.name for o in g} for t in op.taps)]
            merged = [op] + [o for g in linked for o in g]
            groups = [g for g in groups if g not in linked] + [merged]
        return groups

    def _integrators(self, chain: list[Op], frac: dict[str, int], bounds: dict[str, int]) -> list[FixedOp]:
        """The largest accumulator format at which every member's sum fits ``acc_bits``.

        The integrators keep their own format (their increments are tiny beside
        their range, and any bit lost there is integrated); the op that reads
        them rounds once, on the way out.
        """
        f_acc = min(MAX_SHIFT + 30, math.floor(math.log2(self.amax / (3 * max(op.clamp for op in chain)))))
        while f_acc > -64:
            fixed = [self._integrator(op, f_acc, frac) for op in chain]
            clamps = {fi.name: fi.hi for fi in fixed}
            if all(self._integrator_worst(fi, bounds, clamps) <= self.amax
                   and all(abs(c) <= self.cmax for c, w in zip(fi.coefs, fi.wide) if not w) for fi in fixed):
                return fixed
            f_acc -= 1
        raise RealizationError(f"block {chain[0].block}: its integrators cannot be held in "
                               f"fixed_point.acc_bits = {self.spec.acc_bits}")

    def _integrator_worst(self, fi: FixedOp, bounds: dict[str, int], clamps: dict[str, int]) -> int:
        taps = [clamps[t.signal] if w else bounds[t.signal] for t, w in zip(fi.taps, fi.wide)]
        return fi.hi + self._acc_worst(list(fi.coefs), list(fi.shifts), taps, 0)

    def _integrator(self, op: Op, f_acc: int, frac: dict[str, int]) -> FixedOp:
        """I = clamp(I + sum C X 2^k + other integrators), all at the accumulator format f_acc."""
        clamp = math.floor(op.clamp * 2.0 ** f_acc)
        ints, shifts, wide = [], [], []
        for t, c in zip(op.taps, op.coefs):
            if self.net.op(t.signal).kind is OpKind.INTEGRATOR:
                ints.append(1)
                shifts.append(0)
                wide.append(True)
            else:
                ci, k = self._tap(c, frac[t.signal], f_acc, round_product=True)
                ints.append(ci)
                shifts.append(k)
                wide.append(False)
        return FixedOp(op.name, op.kind, op.block, op.label, op.domain, op.source, op.taps, tuple(ints),
                       tuple(shifts), tuple(wide), f_acc, f_acc, 64, -clamp, clamp, bound=clamp)

    def _wide_section(self, op: Op, frac: dict[str, int], source: FixedOp) -> FixedOp:
        """An op that reads one integrator: its accumulator is the integrator's, rounded once."""
        if len(op.taps) != 1 or op.coefs != (1.0,):
            raise RealizationError(f"{op.name}: an integrator may only be read alone, with coefficient 1")
        f_acc = source.acc_frac_bits
        f_out = min(frac[op.name], f_acc)
        return FixedOp(op.name, op.kind, op.block, op.label, op.domain, op.source, op.taps, (1,), (0,), (True,),
                       f_out, f_acc, 32, None, None)

    def _output(self, out: Op, frac: dict[str, int], bounds: dict[str, int]) -> FixedOp:
        net = self.net
        f_out = frac[out.name]
        f_acc = f_out + MAX_SHIFT
        while f_acc >= f_out:
            pairs = [self._tap(c, frac[t.signal], f_acc) for t, c in zip(out.taps, out.coefs)]
            ints, shifts = [p[0] for p in pairs], [p[1] for p in pairs]
            tb = [bounds[t.signal] for t in out.taps]
            if self._acc_worst(ints, shifts, tb, f_acc - f_out) <= self.amax:
                lim = 1 << (net.dac_bits[out.source] - 1)
                return FixedOp(out.name, out.kind, out.block, out.label, out.domain, out.source, out.taps,
                               tuple(ints), tuple(shifts), (False,) * len(ints), f_out, f_acc, 32, -lim, lim - 1)
            f_acc -= 1
        raise RealizationError(
            f"output {out.source}: its accumulator cannot hold the {f_out} fractional bits of the DAC code "
            f"within fixed_point.acc_bits = {self.spec.acc_bits}; it needs at least {f_out - f_acc} more "
            "accumulator bits")

    def _quantize(self, frac: dict[str, int]) -> dict[str, FixedOp]:
        """Quantise every op for the given section formats."""
        net = self.net
        frac = dict(frac)
        bounds: dict[str, int] = {}
        fixed: dict[str, FixedOp] = {}
        for op in net.ops:
            if op.kind is OpKind.INPUT:
                b = 1 << (net.adc_bits - 1)
                frac[op.name] = net.adc_bits - 1
                bounds[op.name] = b
                fixed[op.name] = FixedOp(op.name, op.kind, op.block, op.label, op.domain, op.source, (), (), (), (),
                                         frac[op.name], frac[op.name], 32, -b, b - 1, bound=b)
        chains = {op.name: chain for chain in self._chains() for op in chain}
        for op in net.ops:
            if op.kind is OpKind.INTEGRATOR and op.name not in fixed:
                # The chain reads the block's input, computed by now (network order).
                for fi in self._integrators(chains[op.name], frac, bounds):
                    fixed[fi.name] = fi
                    frac[fi.name] = fi.frac_bits
                    bounds[fi.name] = fi.hi
            elif op.kind is OpKind.MEMORY:
                fixed[op.name] = self._memory(op, frac, bounds)
                frac[op.name] = fixed[op.name].frac_bits
                bounds[op.name] = fixed[op.name].bound
            elif op.kind is OpKind.INTERP:
                fixed[op.name] = self._interp(op, frac, bounds)
                frac[op.name] = fixed[op.name].frac_bits
                bounds[op.name] = self.smax
            elif op.kind is OpKind.SECTION:
                src = [fixed[t.signal] for t in op.taps if net.op(t.signal).kind is OpKind.INTEGRATOR]
                fixed[op.name] = self._wide_section(op, frac, src[0]) if src else self._section(op, frac, bounds)
                frac[op.name] = fixed[op.name].frac_bits
                bounds[op.name] = self.smax
            elif op.kind is OpKind.OUTPUT:
                fixed[op.name] = self._output(op, frac, bounds)
        return {op.name: replace(fixed[op.name], rate=op.rate, phase=op.phase) for op in net.ops}

    # ------------------------------------------------------------------ proof
    def _finish(self, fixed: dict[str, FixedOp], proven: dict[str, float]) -> dict[str, FixedOp]:
        bounds: dict[str, int] = {}
        out: dict[str, FixedOp] = {}
        for op in self.net.ops:
            f = fixed[op.name]
            if f.kind in (OpKind.SECTION, OpKind.OUTPUT):
                real = proven[op.name]
                bound = math.ceil(real * 2.0 ** f.frac_bits) + 1
            elif f.kind is OpKind.INTERP and self.net.op(f.taps[0].signal).kind is OpKind.SECTION:
                bound = bounds[f.taps[0].signal] + self.net.rate    # its section's, plus its steps' rounding
                real = bound * 2.0 ** -f.frac_bits
            else:    # a clamp, or an INTERP's triangle inequality on the memory it reads (_interp)
                bound = f.bound
                real = bound * 2.0 ** -f.frac_bits
            bounds[op.name] = bound
            acc = 0
            # an INTERP's coefs are each tap's largest over the phases: its worst case
            for t, c, k, w in zip(f.taps, f.coefs, f.shifts, f.wide):
                tap_bound = bound if t.signal == op.name else bounds[t.signal]
                acc += _term_bound(1 if w else c, k, tap_bound)
            if f.kind is OpKind.INTEGRATOR:
                acc += f.bound
            acc += (1 << (f.shift - 1)) if f.shift > 0 else 0
            self._check(f, bound, acc)
            out[op.name] = replace(f, bound=bound, acc_bound=acc, real_bound=real)
        return out

    def _check(self, f: FixedOp, bound: int, acc: int) -> None:
        where = f"block {f.block} ({f.label})" if f.block else f"{f.source} {f.kind.value}"
        if acc > self.amax:
            need = math.ceil(math.log2(acc + 1)) + 1 - self.spec.acc_bits
            raise RealizationError(f"{where}: its accumulator can reach {acc:.3e}, {need} bit(s) more than fixed_point."
                                   f"acc_bits = {self.spec.acc_bits}")
        if f.kind in (OpKind.SECTION, OpKind.INTERP) and bound > self.smax:
            need = math.ceil(math.log2(bound + 1)) + 1 - self.spec.state_bits
            raise RealizationError(f"{where}: its worst-case value needs {need} bit(s) more than fixed_point."
                                   f"state_bits = {self.spec.state_bits}")
        if any(abs(c) > self.cmax for c, w in zip(f.coefs, f.wide) if not w):
            raise RealizationError(f"{where}: a coefficient does not fit fixed_point.coef_bits = {self.spec.coef_bits}")
        if f.kind is OpKind.OUTPUT and not self.spec.output_saturation and bound > f.hi:
            bits = self.net.dac_bits[f.source]
            need = math.ceil(math.log2(bound + 1)) + 1 - bits
            raise RealizationError(f"output {f.source}: its worst-case command reaches {bound} codes, beyond the "
                                   f"{bits}-bit DAC ({f.hi}); it needs {need} more DAC bit(s), or set "
                                   "fixed_point.output_saturation = true")


# --------------------------------------------------------------------------- checks
def _section_response(op: Op, coefs: tuple[float, ...], zinv: np.ndarray) -> np.ndarray:
    num = sum((c * zinv ** t.delay for t, c in zip(op.taps, coefs) if t.signal != op.name),
              np.zeros_like(zinv))
    den = np.polyval(op.denominator(coefs)[::-1], zinv)
    return num / den


def _memory_error(op: Op, quantised: tuple[float, ...], zinv: np.ndarray) -> float:
    """Largest change of a memory's learning FIR and of its Q recursion, relative to each one's peak."""
    worst = 0.0
    for own in (False, True):
        pick = [(t.delay, c, q) for t, c, q in zip(op.taps, op.coefs, quantised) if (t.signal == op.name) == own]
        ref = sum((c * zinv ** d for d, c, _ in pick), np.zeros_like(zinv))
        got = sum((q * zinv ** d for d, _, q in pick), np.zeros_like(zinv))
        worst = max(worst, float(np.max(np.abs(got - ref)) / np.max(np.abs(ref))))
    return worst


def _reference_blocks(net: Network) -> set[str]:
    """The feed-forward blocks on the reference's path alone: none of their ops reads the ADC error,
    directly or through another op, and only DAC commands read them (the 2DOF's feed-forward; not
    its model, whose output enters the feedback's input and through it the integrators)."""
    fed = {op.name for op in net.ops if op.kind is OpKind.INPUT and op.source == "error"}
    grew = True
    while grew:
        grew = False
        for op in net.ops:
            if op.name not in fed and any(t.signal in fed for t in op.taps):
                fed.add(op.name)
                grew = True
    block_of = {op.name: op.block for op in net.ops}
    out = set()
    for block in {op.block for op in net.ops if op.block}:
        ops = [op for op in net.ops if op.block == block]
        readers = [op for op in net.ops if op.block != block
                   and any(block_of.get(t.signal) == block for t in op.taps)]
        if not any(op.name in fed for op in ops) and readers and all(op.kind is OpKind.OUTPUT for op in readers):
            out.add(block)
    return out


def _block_error(net: Network, fixed: dict[str, FixedOp], frac: dict[str, int]) -> dict[str, float]:
    """Largest relative change of each block's response caused by coefficient quantisation.

    At every frequency, relative to the response there, for a block in a loop: its gain and phase
    at each frequency set the margins, and a notch's depth is its purpose.  Relative to the
    block's peak for a memory and an FIR prefilter (their stop bands reach 1e-27) and for a
    feed-forward block on the reference's path alone (:func:`_reference_blocks`): outside every loop
    and read by a DAC command only, what its coefficients' rounding does reaches the DAC as an
    absolute error, which the error bound
    (:func:`_error_bound_lsb`, ``||h_fixed - h_float||_1`` per input) counts in LSB and verify
    measures.  The 2DOF's feed-forward ``R_m / P`` has dips at the VCM's resonance, where its
    zeros sit near z = 1: at 108 kHz the newcomer mini-ODD's dip near 110 Hz moved by 1.5e-4 of
    itself (7.6e-4 of the peak), 1.2e-7 of the peak, with the error bound at 0.30 LSB
    (README "Where the derived defaults stop")."""
    zinv = np.exp(-1j * np.linspace(1e-4, np.pi * 0.999, 4000))
    ref: dict[str, np.ndarray] = {}
    got: dict[str, np.ndarray] = {}
    for op in net.ops:
        if op.kind is OpKind.SECTION:
            ref[op.block] = ref.get(op.block, 1.0) * _section_response(op, op.coefs, zinv)
            got[op.block] = got.get(op.block, 1.0) * _section_response(op, fixed[op.name].real_coefs(frac), zinv)
        elif op.kind is OpKind.INTEGRATOR:
            f = fixed[op.name]
            c_q = f.real_coefs(frac)
            rel = max(abs(q / c - 1.0) for q, c in zip(c_q, op.coefs) if c)
            got.setdefault(op.block + "/int", np.array([rel]))
        elif op.kind is OpKind.MEMORY:
            got[op.block + "/int"] = np.array([_memory_error(op, fixed[op.name].real_coefs(frac), zinv)])
    # A memory's FIRs and a block's FIR prefilter have stop bands down to 1e-27
    # (binomial tails): their error is taken relative to their peak.
    relative_to_peak = ({op.block for op in net.ops if op.kind is OpKind.MEMORY or op.name.endswith("_fir")}
                        | _reference_blocks(net))
    out = {}
    for block, r in ref.items():
        floor = 1.0 if block in relative_to_peak else 1e-9
        rel = np.abs(got[block] - r) / np.maximum(np.abs(r), floor * np.max(np.abs(r)))
        out[block] = float(np.max(rel))
    for key, rel in got.items():
        if key.endswith("/int"):
            block = key[:-4]
            out[block] = max(out.get(block, 0.0), float(rel[0]))
    return out


def _error_bound_lsb(net: Network, fixed: dict[str, FixedOp], frac: dict[str, int], err: float) -> dict[str, float]:
    """Worst-case |fixed - float| of each DAC output before its final rounding, in LSB.

    Sums the rounding error of every section (<= ``err`` LSB of its node,
    through its l1 gain to the output) and the effect of coefficient
    quantisation on the linear paths (``||h_fixed - h_float||_1`` per input).
    Integrators are exact accumulators; their quantised gain (relative error
    below 2^-(coef_bits - 2)) is not included.
    """
    qcoefs = {n: (f.real_coefs(frac) if f.kind in (OpKind.SECTION, OpKind.OUTPUT) else net.op(n).coefs)
              for n, f in fixed.items()}
    fcoefs = {op.name: op.coefs for op in net.ops}
    outputs = [op for op in net.ops if op.kind is OpKind.OUTPUT]
    total = {op.source: 0.0 for op in outputs}
    for op in net.ops:
        if op.kind is OpKind.INPUT:
            src = Source(op.name, "value")
            length, _ = response_length(net, qcoefs, src)
            hq = simulate_impulses(net, qcoefs, src, length)
            hf = simulate_impulses(net, fcoefs, src, length)
            for out in outputs:
                total[out.source] += float(np.sum(np.abs(hq[out.name] - hf[out.name]))) * 2.0 ** fixed[out.name].frac_bits
        elif op.kind in (OpKind.SECTION, OpKind.INTERP) and fixed[op.name].shift > 0:
            src = Source(op.name, "noise")
            h = simulate_impulses(net, qcoefs, src, response_length(net, qcoefs, src)[0])
            # an interpolation's step is rounded once and added up to R - 1 times (a memory's: its knot
            # is exact) or R times (a section's; module doc)
            times = (1 if op.kind is not OpKind.INTERP else
                     net.rate if net.op(op.taps[0].signal).kind is OpKind.SECTION else net.rate - 1)
            scale = times * err * 2.0 ** -fixed[op.name].frac_bits
            for out in outputs:
                total[out.source] += float(np.sum(np.abs(h[out.name]))) * scale * 2.0 ** fixed[out.name].frac_bits
    return total


def _note_quantisation(net: Network, fixed: dict[str, FixedOp], frac: dict[str, int], planner: "_Planner") -> None:
    """Record every coefficient's rounding (``C = round(c 2^e)``: the distance of ``c 2^e`` from a
    rounding boundary, in LSB) and every section's format (``log2`` of the room its proved bound
    leaves, against the integer it is floored to), for :mod:`codegen.numerics.sensitivity`."""
    import mpmath as mp
    for op in net.ops:
        f = fixed[op.name]
        if op.kind in (OpKind.SECTION, OpKind.OUTPUT, OpKind.MEMORY, OpKind.INTEGRATOR):
            exact = op.exact or (None,) * len(op.coefs)
            for i, (t, c, k, w, x) in enumerate(zip(f.taps, op.coefs, f.shifts, f.wide, exact)):
                if w or c == 0.0:
                    continue
                e = f.acc_frac_bits - frac[t.signal] - k
                v = abs(c) * 2.0 ** e if x is None else float(abs(mp.ldexp(x, e)))
                note(f"{op.name}: coefficient {i + 1} of {len(f.taps)}, |c| 2^e against its rounding boundary",
                     "fixed_point.coef_bits", v, math.floor(v) + 0.5, scale=v)
        if op.kind is OpKind.SECTION and f.real_bound > 0.0 and not any(f.wide):
            room = math.log2((planner.smax - 2) / f.real_bound)
            note(f"{op.name}: log2 of the room its bound leaves, against the nearest integer",
                 "fixed_point.state_bits", room, float(round(room)), scale=abs(room))


def quantize(net: Network, spec: FixedPointSpec) -> FixedNetwork:
    """Choose every Q format, quantise every coefficient and prove no overflow.

    Raises
    ------
    RealizationError
        Naming the block and the number of bits missing, when the design does
        not fit the configured word lengths.
    """
    planner = _Planner(net, spec)
    fixed = planner.plan()
    frac = {n: f.frac_bits for n, f in fixed.items()}
    _note_quantisation(net, fixed, frac, planner)
    resp_err = _block_error(net, fixed, frac)
    for block, rel in resp_err.items():
        if rel > 1e-4:
            need = max(1, math.ceil(math.log2(rel / 1e-4)))
            raise RealizationError(f"block {block}: quantising its coefficients to fixed_point.coef_bits = {spec.coef_bits} "
                                   f"changes its response by {100 * rel:.3f}% (more than 0.01%); it needs "
                                   f"about {need} more coefficient bit(s)")
    err_lsb = _error_bound_lsb(net, fixed, frac, planner.err)
    return FixedNetwork(network=net, ops=tuple(fixed[op.name] for op in net.ops), spec=spec,
                        error_bound_lsb=err_lsb, response_error=resp_err)
