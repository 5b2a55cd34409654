"""The shock compensation: the rule the ISR follows, written once for both Python models
(README "The shock compensation"; the gains come from :mod:`codegen.shock_design`, the C from
:mod:`codegen.shock_lowering`).

After a fault that clipped the ADC (a shock) the loop is linear again once no DAC is at a rail, and
what is left of the error is the loop's free response, which its slowest modes carry for revolutions.
The supervisor then estimates that free response from the error and changes the VCM feedback's
integrators (the ISR's accumulators, clamped like any integrator) so that those modes do not ring
out: *initial value compensation*.  All of it runs at the end of a *slot* call: a call at the last
phase of a low-rate period (``phase == tick - 1``) whose revolution counter ``sv_rev_n`` (before its
step) is even, so every second period, and never a revolution's last call (``sv_rev_n`` odd there):
the ISR has room there (README "The ISR's cost").  With ``x`` the tap signal's value at the call
(``fb_error``, the feedback's error) and ``status`` the call's ``out.status``, one counter ``iv_n``
(0 from reset: idle):

* at any call at the last phase of a period with ``iv_n != 0``, the ADC clipped or ``|e| > arm_code``
  (the call site's test), a *loud* call (a DAC saturated, the ADC clipped, or recovery: ``loud_bits``)
  restarts: ``iv_n = 0`` in recovery (idle: the recovery zeroes the feedback state itself), else
  ``iv_n = 1`` (armed, no tap yet); a quiet one with ``iv_n = 0`` (an error beyond ``arm_code``) arms it
  the same way.  A clip or such an error arms it; nothing else does;
* at a quiet slot with ``1 <= iv_n <= taps``: tap ``t = iv_n - 1``, ``z_r = (t == 0 ? 0 : z_r) +
  g_r[t] * x`` for every row ``r`` (int64; |z_r| <= ``z_bound``, proved from the tap's bound);
* at a quiet slot with ``iv_n = taps + 1 + fires[j]``: change ``j``: for each integrator ``m`` of
  ``integrators``, row ``r = j * len(integrators) + m``, ``d = shifts[r] >= 0 ?
  sat(rshift(z_r, shifts[r]), k) : sat(z_r, k + shifts[r]) * 2^-shifts[r]`` and ``I_m =
  sat(I_m + d, k)`` (``k`` the integrator's clamp exponent, ``rshift`` the drive's rounding);
  the integrator's history (the value the next integrator of the chain reads) is the changed value;
* at every quiet slot with ``iv_n != 0``, ``iv_n`` steps, and is 0 again after the last change.

The taps are every ``slot`` calls, so a window of ``taps`` quiet slots sees the free response over
``slot * (taps - 1)`` calls; a loud slot (a rail or a clip in it) starts it again.  Both models run it
from the ISR's status (its saturation bits depend on the outputs, so a model without the C's finds
it as the fixed point of its own, as it does the integrators' holds: :func:`codegen.intmodel.run`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .fixedpoint.arith import round_shift, saturate
from .spec import Rounding

__all__ = ["ShockCompensation", "ShockTrace", "trace", "slot_calls", "rev_before"]


@dataclass(frozen=True)
class ShockCompensation:
    """The shock compensation's integers (module doc)."""

    taps: int                             #: taps a window (one a slot)
    tick: int                             #: the low rate: slots are at phase tick - 1
    fires: tuple[int, ...]                #: the changes' slots, counted from the first slot after the window
    tap_signal: str                       #: the op whose value is tapped
    integrators: tuple[str, ...]          #: the integrators each change moves, in order
    clamps: tuple[int, ...]               #: each integrator's clamp exponent k (|I| <= 2^k)
    gains: tuple[tuple[int, ...], ...]    #: one row of ``taps`` gains per (change, integrator)
    shifts: tuple[int, ...]               #: per row: d = z / 2^shift (shift >= 0, rounded) or z * 2^-shift
    tap_bound: int                        #: |x| at most this (the tap signal's proved bound)
    loud_bits: int                        #: ``status`` bits that restart the window
    clip_bit: int                         #: the ADC-clipped bit (arms it)
    recovery_bit: int                     #: the recovery bit (idles it)
    arm_code: int = 0                     #: |error code| beyond this at a period's last call arms it too
    rail_size: int = 1 << 30              #: |error code| at the ADC's nearer rail (a clip's least size)
    #: the gains as the float model applies them: per unit of the tap's normalised value, in the
    #: integrator's full scale (the integers times powers of two, so exact in double)
    real_gains: tuple[tuple[float, ...], ...] = ()

    @property
    def slot(self) -> int:
        """Calls between two slots."""
        return 2 * self.tick

    @property
    def last(self) -> int:
        """``iv_n`` at the last change."""
        return self.taps + 1 + max(self.fires)

    @property
    def z_bound(self) -> int:
        """|z_r| at most this: the sum of the row's |gains| times the tap's bound."""
        return max(sum(abs(g) for g in row) for row in self.gains) * self.tap_bound

    def as_json(self) -> dict:
        """``design.json``'s ``shock_compensation``."""
        return {"tap_signal": self.tap_signal, "taps": self.taps, "slot_calls": self.slot, "arm_code": self.arm_code,
                "window_calls": self.slot * (self.taps - 1),
                "changes_after_window_calls": [self.slot * (1 + f) for f in self.fires],
                "integrators": list(self.integrators), "gains": [list(row) for row in self.gains],
                "shifts": list(self.shifts), "accumulator_bound": self.z_bound}

    def row(self, change: int, integrator: int) -> int:
        return change * len(self.integrators) + integrator

    def delta(self, z: int, row: int, clamp: int, mode: Rounding) -> int:
        """The change of row ``row``'s integrator for an accumulator ``z`` (module doc)."""
        s = self.shifts[row]
        if s >= 0:
            return saturate(round_shift(z, s, mode), -(1 << clamp), 1 << clamp)
        return saturate(z, -(1 << (clamp + s)), 1 << (clamp + s)) * (1 << -s)


@dataclass(frozen=True)
class ShockTrace:
    iv_n: np.ndarray                     #: int [n]: the counter after each call
    z: np.ndarray                        #: int [n, rows]: the accumulators after each call
    #: per integrator: the change ``d`` made after each call (0 elsewhere); the model adds it, clamped
    deltas: dict[str, np.ndarray]
    fired: np.ndarray                    #: bool [n]: a change was made after the call


def rev_before(rev_after: np.ndarray | None, n: int) -> np.ndarray:
    """``sv_rev_n`` before each call, from its value after each (the supervisor's trace): 0 at reset."""
    if rev_after is None:
        return np.zeros(n, dtype=np.int64)
    flat = np.asarray(rev_after, dtype=np.int64).reshape(n, -1)[:, 0]
    return np.concatenate(([0], flat[:-1])) if n else flat


def slot_calls(comp: ShockCompensation, n: int, rev: np.ndarray) -> np.ndarray:
    """bool [n]: the slots (module doc), from ``sv_rev_n`` before each call."""
    k = np.arange(n)
    return (k % comp.tick == comp.tick - 1) & (np.asarray(rev) % 2 == 0)


def events(comp: ShockCompensation, status, rev, size) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rule's decisions (module doc), which depend on ``status`` (each call's ``out.status``),
    ``rev`` (``sv_rev_n`` before each call) and ``size`` (each call's ``|error code|``, clamped) alone:
    ``iv_n`` after each call, the tap taken at each call (-1: none) and the change made after each call
    (-1: none)."""
    n = len(status)
    st = [int(v) for v in np.asarray(status).tolist()]
    big = (np.asarray(size) > comp.arm_code).tolist()
    slots = slot_calls(comp, n, rev).tolist()
    period_end = (np.arange(n) % comp.tick == comp.tick - 1).tolist()
    fire_at = {comp.taps + 1 + f: j for j, f in enumerate(comp.fires)}
    iv_out = np.zeros(n, dtype=np.int64)
    taps = np.full(n, -1, dtype=np.int64)
    fires = np.full(n, -1, dtype=np.int64)
    iv = 0
    for i in range(n):
        if period_end[i] and (iv != 0 or st[i] & comp.clip_bit or big[i]):
            if st[i] & comp.loud_bits:
                iv = 0 if st[i] & comp.recovery_bit else 1
            elif iv == 0:
                iv = 1
            elif slots[i]:
                if iv <= comp.taps:
                    taps[i] = iv - 1
                elif iv in fire_at:
                    fires[i] = fire_at[iv]
                iv = 0 if iv == comp.last else iv + 1
        iv_out[i] = iv
    return iv_out, taps, fires


def trace(comp: ShockCompensation, x, status, rev, size, mode: Rounding) -> ShockTrace:
    """The rule (module doc) over a run: ``x`` the tap signal's values (int [n]), ``status`` each
    call's ``out.status`` (its loud bits are what matters), ``rev`` ``sv_rev_n`` before each call,
    ``size`` each call's ``|error code|``."""
    n = len(status)
    iv_out, taps, fires = events(comp, status, rev, size)
    rows = len(comp.gains)
    z_out = np.zeros((n, rows), dtype=np.int64)
    deltas = {name: np.zeros(n, dtype=np.int64) for name in comp.integrators}
    xs = np.asarray(x, dtype=np.int64)
    z = [0] * rows
    last = 0
    for i in np.flatnonzero((taps >= 0) | (fires >= 0)).tolist():
        z_out[last:i] = z
        t, j = int(taps[i]), int(fires[i])
        if t >= 0:
            z = [(0 if t == 0 else z[r]) + comp.gains[r][t] * int(xs[i]) for r in range(rows)]
        else:
            for m, name in enumerate(comp.integrators):
                r = comp.row(j, m)
                deltas[name][i] = comp.delta(z[r], r, comp.clamps[m], mode)
        last = i
    z_out[last:] = z
    return ShockTrace(iv_out, z_out, deltas, fires >= 0)
