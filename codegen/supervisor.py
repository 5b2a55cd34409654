"""The ISR's supervisor: normal servo, or recovery after a focus loss (README "The supervisor").

Its decisions depend on the focus-error ADC codes alone, so they are one
integer sequence that the C computes call by call and that both Python
models (:mod:`codegen.intmodel`, :mod:`codegen.floatmodel`) take from
:func:`trace` before they run the ops.  Per call ``n``, with ``e`` the error
code after its clamp to ``[lo, hi]``:

* ``clip_n = (e == lo or e == hi) ? min(clip_n + 1, enter) : 0``;
* ``ok_n = (|e| <= exit_code) ? min(ok_n + 1, leave) : 0``;
* ``mode = mode ? (ok_n < leave) : (clip_n >= enter)`` (1: recovery);
* in recovery both DAC codes are 0 and, after the call, the *feedback
  state* is zeroed: every history a full-rate op reads and every integrator
  (not the memories, nor the learning chain's low-rate histories);
* after the call ``learn_n = mode ? -holdoff : count_to(learn_n, |e| <= learn_code ?
  learn_after : 0)`` (``count_to(k, m) = k < m ? k + 1 : m``): a memory learns at
  call ``n`` only if ``learn_n`` (before the call) has reached its gate, so an
  error beyond the learning bound and the ``learn_after`` calls after it are
  never learned, nor a recovery and the ``holdoff + learn_after`` calls after it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .spec import DriveSpec

__all__ = ["Supervision", "SupervisorTrace", "supervision", "trace", "reset_signals"]


@dataclass(frozen=True)
class Supervision:
    """The supervisor's integers, as the C compares them."""

    enter: int        #: clipped calls in a row that enter recovery
    leave: int        #: in-range calls in a row that leave it
    exit_code: int    #: |error code| at most this is in range
    learn_code: int   #: |error code| at most this may be learned
    holdoff: int      #: calls after a recovery before the learning counter starts again
    lo: int           #: the error code's rails
    hi: int


@dataclass(frozen=True)
class SupervisorTrace:
    recovering: np.ndarray    #: bool [n]: the call ran in recovery (outputs 0, feedback state zeroed after it)
    learn_n: np.ndarray       #: int [n + 1]: the learning counter before each call (and after the last)
    clip_n: np.ndarray        #: int [n]: after each call
    ok_n: np.ndarray          #: int [n]: after each call

    def last_reset(self) -> np.ndarray:
        """int [n]: the latest recovery call before each call (-1 if none)."""
        idx = np.where(self.recovering, np.arange(len(self.recovering)), -1)
        before = np.maximum.accumulate(idx) if len(idx) else idx
        return np.concatenate(([-1], before[:-1])) if len(idx) else idx


def supervision(drive: DriveSpec) -> Supervision | None:
    """The supervisor's integers for ``drive`` (None when ``[supervisor] enabled = false``)."""
    s = drive.supervisor
    if not s.enabled:
        return None
    half = 1 << (drive.adc.bits - 1)
    fs = drive.sample_rate_hz
    return Supervision(enter=max(1, round(s.enter_s * fs)), leave=max(1, round(s.exit_s * fs)),
                       exit_code=int(s.exit_fraction * (half - 1)), learn_code=int(s.learn_error_fraction * (half - 1)),
                       holdoff=round(s.learn_holdoff_s * fs), lo=-half, hi=half - 1)


def trace(sup: Supervision | None, error_codes: np.ndarray, learn_after: int) -> SupervisorTrace:
    """The supervisor's sequence over recorded error codes (int16 [n]), from reset."""
    raw = np.asarray(error_codes, dtype=np.int64)
    n = len(raw)
    learn = np.zeros(n + 1, dtype=np.int64)
    if sup is None:
        learn[:] = np.minimum(np.arange(n + 1), learn_after)
        zeros = np.zeros(n, dtype=np.int64)
        return SupervisorTrace(np.zeros(n, dtype=bool), learn, zeros, zeros)
    e = np.clip(raw, sup.lo, sup.hi).tolist()
    rec = np.zeros(n, dtype=bool)
    clip_out = np.zeros(n, dtype=np.int64)
    ok_out = np.zeros(n, dtype=np.int64)
    clip_n = ok_n = mode = learn_n = 0
    for i, code in enumerate(e):
        clip_n = min(clip_n + 1, sup.enter) if code in (sup.lo, sup.hi) else 0
        ok_n = min(ok_n + 1, sup.leave) if -sup.exit_code <= code <= sup.exit_code else 0
        mode = int(ok_n < sup.leave) if mode else int(clip_n >= sup.enter)
        if mode:
            learn_n = -sup.holdoff
        else:
            limit = learn_after if -sup.learn_code <= code <= sup.learn_code else 0
            learn_n = learn_n + 1 if learn_n < limit else limit
        rec[i] = bool(mode)
        clip_out[i], ok_out[i] = clip_n, ok_n
        learn[i + 1] = learn_n
    return SupervisorTrace(rec, learn, clip_out, ok_out)


def reset_signals(ops) -> frozenset[str]:
    """The signals whose histories recovery zeroes: those a full-rate op reads a sample or more back
    (its own recursion included), and the integrators.  ``ops``: the network's
    (:class:`codegen.fixedpoint.network.Op`: ``name``, ``kind``, ``rate``, ``taps``)."""
    rate = {op.name: op.rate for op in ops}
    out = set()
    for op in ops:
        if op.kind.value == "integrator":
            out.add(op.name)
        if op.rate != 1:
            continue
        for t in op.taps:
            if t.delay >= 1 and rate.get(t.signal, 1) == 1:
                out.add(t.signal)
    return frozenset(out)
