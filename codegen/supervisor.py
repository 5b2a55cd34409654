"""The ISR's supervisor: normal servo, or recovery after a focus loss (README "The supervisor").

Its decisions depend on the focus-error ADC codes alone, so they are one
integer sequence that the C computes call by call and that both Python
models (:mod:`codegen.intmodel`, :mod:`codegen.floatmodel`) take from
:func:`trace` before they run the ops.  Per call ``n``, with ``e`` the error
code after its clamp to ``[lo, hi]``:

* one counter ``sv_n = k`` for both decisions and the mode (``mode = (k >= enter)``, 1: recovery;
  no counter, and always servo, without ``release``): in servo ``k`` counts the calls in a row with
  the error at a rail, ``k = (e == lo or e == hi) ? k + 1 : 0``, so it reaches ``enter`` (recovery)
  at the ``enter``-th; in recovery ``k - enter`` counts the calls in a row within range, ``k = (|e|
  <= exit_code) ? k + 1 : enter``, and ``k = 0`` (servo) as it reaches ``enter + leave``.  The
  run counted restarts from 0 at each change of mode, as a counter and a mode member kept apart
  decide (the ISR's earlier form, 8 instructions more in the worst call, ``servogen pil``).  (Two
  counters kept in both modes, the ISR's until commit 036f961, decide the same whenever
  ``exit_code`` is below the upper rail: the call that enters recovery is at a rail, so out of
  range, and the call that leaves is within range, so at no rail);
* in recovery both DAC codes are 0 (the VCM's the brake's, below, with one) and, after the call, the
  *feedback state* is zeroed: every history a full-rate op reads and every integrator
  (not the memories, nor the learning chain's low-rate histories);
* the brake (with ``brake_gain`` > 0): in recovery the VCM code is instead ``b = 0`` if ``e`` or
  ``e_last`` is at a rail, else ``clamp(brake_gain * (e - e_last), -brake_limit, brake_limit)``, and
  then ``e_last = e`` (member ``sv_e``, and ``b`` in member ``sv_b``: both 0 from reset, written at
  recovery calls only).  The call that
  enters recovery has its error at a rail (it is the ``enter``-th clipped call), so ``e_last`` is read
  only where it is the previous call's error: the brake acts on the error's step, in the crossings of
  the range, against the lens's motion (``e`` = target - position);
* the learning window ``w = revs_seen < revs ? learn_code : bound``, which the ISR keeps as
  ``room = learn_code - w`` (0 from reset; no ``bound`` member) and tests as ``|e| + room <=
  learn_code``; after the call
  ``learn_n = mode ? -holdoff : count_to(learn_n, |e| <= w ? learn_after : -revs * rev)``
  (``count_to(k, m) = k < m ? k + 1 : m``): a memory learns at call ``n`` only if
  ``learn_n`` (before the call) has reached its gate, so an error beyond the
  window and the ``revs * rev + learn_after`` calls after it are never learned
  (the window's revolutions all follow the fault by then), nor a recovery and
  the ``holdoff + learn_after`` calls after it;
* the window follows the residual (with a memory, ``rev`` calls a revolution):
  ``peak = max(peak, |e|)`` every call; at a revolution's last call the last
  ``revs`` peaks shift (``peaks[0] = peak``, ``peak = 0``), ``revs_seen`` counts
  to ``revs``, ``bound = min(learn_code, max(floor_code, ratio * min(peaks)))`` and ``room =
  revs_seen < revs ? 0 : learn_code - bound``.  A revolution
  of the learning's whole low-rate periods (``tick`` = the rate) is counted in periods: ``rev_n``
  steps at each period's last call (phase ``tick - 1``), so a revolution's last call is one with
  ``rev_n == rev / tick - 1`` there, the same calls as counting every call from reset, and the ISR
  spends the count's instructions once a period (issue [2/4]'s CPU budget).  ``servo_reset`` keeps the
  phase and zeroes ``rev_n``, so the first revolution after it is ``rev - tick + 1`` to ``rev`` calls;
* a memory at a call where it does not learn (``learn_n`` below its gate) holds its value of a
  revolution back exactly, and while ``learn_n < 0`` the learning chain's entry (the low-rate op
  reading the full-rate error) reads 0 (codegen.lower: ``hold_c``, ``quiet_c``);
* forgetting (with ``forget`` > 0): ``bad = bad or (not mode and |e| > w)`` every call; at a
  revolution's last call ``bad_revs = bad ? count_to(bad_revs, forget) : 0``, ``bad = 0``, and
  ``clear_n = 2`` if ``bad_revs == forget`` (then ``bad_revs = 0``), else ``clear_n = max(clear_n - 1,
  0)``: ``clear_n`` counts revolutions.  A memory at a call with ``clear_n > 0`` (before the call) writes
  0, before any hold, for the two revolutions after the one that set it: two revolutions of zeros empty
  its Q taps too, and it learns again from empty.

One decision reads the outputs instead (``hold``, ``[supervisor] hold_integrators``): an integrator
of a block that drives an actuator holds its value (does not add its input) at a call that follows
one whose DAC code of that actuator was at a rail (-2^(b-1) or 2^(b-1) - 1; 0 in recovery), member
``<actuator>_rail``.  The Python models take these from the recorded DAC codes
(:func:`held_calls`), or find them as the fixed point of their own outputs when none are given.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .plant import has_rigid_body
from .spec import ACTUATORS, DriveSpec, PlantModel, SupervisorSpec

__all__ = ["Supervision", "SupervisorTrace", "releases", "supervision", "members", "trace", "reset_signals", "learning_entries",
           "held_calls", "at_rail", "holds_from", "settle_holds"]


@dataclass(frozen=True)
class Supervision:
    """The supervisor's integers, as the C compares them."""

    release: bool     #: whether recovery exists (False: never entered; the learning gate and status only)
    enter: int        #: clipped calls in a row that enter recovery
    leave: int        #: in-range calls in a row that leave it
    exit_code: int    #: |error code| at most this is in range
    learn_code: int   #: |error code| at most this may be learned
    holdoff: int      #: calls after a recovery before the learning counter starts again
    lo: int           #: the error code's rails
    hi: int
    rev: int = 0      #: calls a revolution (0: no memory, no window)
    ratio: int = 4    #: the window: this times the smallest recent revolution peak of |error|
    revs: int = 3     #: over this many revolutions
    floor_code: int = 0   #: the window's least half-width, in codes
    forget: int = 0   #: revolutions in a row beyond the window (outside recovery) that empty the memories (0: never)
    hold: bool = False   #: a feedback integrator holds at a call after one whose DAC code of its actuator was at a rail
    tick: int = 1     #: calls per step of the revolution counter: the learning's rate when ``rev`` is whole periods of it
    brake_gain: int = 0     #: the recovery's VCM code per code of the error's step (0: no brake, the code 0)
    brake_limit: int = 0    #: |the brake's code| at most this (below the DAC's rails)

    @property
    def rev_steps(self) -> int:
        """Steps of the revolution counter a revolution (``sv_rev_n`` runs 0 .. rev_steps - 1)."""
        return self.rev // self.tick

    @property
    def rev_end_phases(self) -> frozenset[int]:
        """The low-rate phase at which the revolution counter steps (a period's last, when a revolution is
        whole periods): no carry goes there (codegen.fixedpoint.schedule); empty when it steps every call."""
        return frozenset({self.tick - 1}) if self.rev and self.tick > 1 else frozenset()


@dataclass(frozen=True)
class SupervisorTrace:
    recovering: np.ndarray    #: bool [n]: the call ran in recovery (outputs 0, feedback state zeroed after it)
    learn_n: np.ndarray       #: int [n + 1]: the learning counter before each call (and after the last)
    members: dict[str, np.ndarray]   #: each supervisor state member (C name) after each call, int [n, depth]
    clearing: np.ndarray | None = None   #: bool [n]: the memories write 0 at the call (None: never)
    brake: np.ndarray | None = None      #: int [n]: the VCM code at each recovery call (0 elsewhere; None: no brake)

    def recovery_code(self, actuator: str) -> np.ndarray | int:
        """What ``actuator``'s DAC puts out at a recovery call: the brake's code for the VCM when it
        has one, else 0."""
        return self.brake if self.brake is not None and actuator == "vcm" else 0

    def last_reset(self) -> np.ndarray:
        """int [n]: the latest recovery call before each call (-1 if none)."""
        idx = np.where(self.recovering, np.arange(len(self.recovering)), -1)
        before = np.maximum.accumulate(idx) if len(idx) else idx
        return np.concatenate(([-1], before[:-1])) if len(idx) else idx


def releases(s: SupervisorSpec, vcm: PlantModel) -> bool:
    """Whether recovery exists: ``recovery = "release"``, or by default unless the VCM is a rigid body
    (nothing brings a released rigid body back to rest)."""
    return (s.recovery == "release") if s.recovery else not has_rigid_body(vcm)


def supervision(drive: DriveSpec) -> Supervision | None:
    """The supervisor's integers for ``drive`` (None when ``[supervisor] enabled = false``)."""
    s = drive.supervisor
    if not s.enabled:
        return None
    half = 1 << (drive.adc.bits - 1)
    fs = drive.sample_rate_hz
    z = drive.controller.zpetc
    release = releases(s, drive.plants.vcm.model)
    rev = z.samples_per_revolution if z is not None and z.learn_after_revolutions else 0
    tick = z.decimation if rev and z.decimation > 1 and rev % z.decimation == 0 else 1
    return Supervision(release=release, enter=max(1, round(s.enter_s * fs)), leave=max(1, round(s.exit_s * fs)),
                       exit_code=int(s.exit_fraction * (half - 1)), learn_code=int(s.learn_error_fraction * (half - 1)),
                       holdoff=round(s.learn_holdoff_s * fs), lo=-half, hi=half - 1,
                       rev=rev, tick=tick,
                       ratio=s.learn_window_ratio, revs=s.learn_window_revolutions,
                       floor_code=int(s.learn_floor_fraction * (half - 1)),
                       forget=s.learn_forget_revolutions if z is not None and z.learn_after_revolutions else 0,
                       hold=s.hold_integrators and drive.fixed_point.output_saturation,
                       brake_gain=s.brake_gain if release else 0,
                       brake_limit=int(s.brake_limit_fraction * ((1 << (drive.dac["vcm"].bits - 1)) - 1)))


def members(sup: Supervision | None) -> tuple[tuple[str, int, str], ...]:
    """The supervisor's state members: (C name, array length (0: a scalar), what it holds)."""
    if sup is None:
        return ()
    out = [("sv_n", 0, f"below {sup.enter}: servo, after that many error calls at an ADC rail in a row; "
            f"from {sup.enter}: recovery ({'the PZT code 0, the VCM the brake' if sup.brake_gain else 'DAC codes 0'}, "
            f"feedback state zeroed), {sup.enter} + the error calls "
            f"within +-{sup.exit_code} in a row (servo again at {sup.enter + sup.leave}: 0)")] if sup.release else []
    if sup.rev:
        out += [("sv_peak", 0, "largest |error| code of this revolution so far"),
                ("sv_peaks", sup.revs, "largest |error| code of each of the last revolutions, the newest first"),
                ("sv_rev_n", 0, f"calls into this revolution (0..{sup.rev - 1})" if sup.tick == 1 else
                 f"periods of {sup.tick} calls into this revolution (0..{sup.rev_steps - 1})"),
                ("sv_seen", 0, f"revolutions seen, up to {sup.revs}"),
                ("sv_room", 0, f"{sup.learn_code} minus the learning window's half-width (0 until they are seen)")]
    if sup.rev and sup.forget:
        out += [("sv_bad", 0, "1: this revolution saw an error beyond the learning window, outside recovery"),
                ("sv_bad_revs", 0, f"such revolutions in a row, up to {sup.forget}"),
                ("sv_clear_n", 0, "revolutions left in which the memories write 0 (from 2)")]
    if sup.brake_gain:
        out += [("sv_e", 0, "the error code of the last recovery call (the brake's previous error; written in "
                 "recovery only)"),
                ("sv_b", 0, "the brake's VCM code at the last recovery call (written in recovery only)")]
    return tuple(out)


def trace(sup: Supervision | None, error_codes: np.ndarray, learn_after: int) -> SupervisorTrace:
    """The supervisor's sequence over recorded error codes (int16 [n]), from reset."""
    raw = np.asarray(error_codes, dtype=np.int64)
    n = len(raw)
    learn = np.zeros(n + 1, dtype=np.int64)
    if sup is None:
        learn[:] = np.minimum(np.arange(n + 1), learn_after)
        return SupervisorTrace(np.zeros(n, dtype=bool), learn, {})
    e = np.clip(raw, sup.lo, sup.hi).tolist()
    rows = np.zeros((n, sum(max(depth, 1) for _, depth, _ in members(sup))), dtype=np.int64)
    rec = np.zeros(n, dtype=bool)
    k = mode = learn_n = 0
    peak = rev_n = seen = bound = room = 0
    bad = bad_revs = clear_n = 0
    forget = sup.forget if sup.rev else 0
    clearing = np.zeros(n, dtype=bool)
    peaks = [0] * sup.revs
    brake = np.zeros(n, dtype=np.int64) if sup.brake_gain else None
    last_e = last_b = 0
    for i, code in enumerate(e):
        clearing[i] = clear_n > 0
        if sup.release:
            run_on = -sup.exit_code <= code <= sup.exit_code if mode else code in (sup.lo, sup.hi)
            k = k + 1 if run_on else (sup.enter if mode else 0)
            k = 0 if k == sup.enter + sup.leave else k
            mode = int(k >= sup.enter)
        size = -code if code < 0 else code
        window = sup.learn_code - room
        if mode:
            learn_n = -sup.holdoff
        else:
            limit = learn_after if size <= window else -sup.revs * sup.rev
            learn_n = learn_n + 1 if learn_n < limit else limit
        learn[i + 1] = learn_n
        rec[i] = bool(mode)
        row = [k] if sup.release else []
        if sup.rev:
            if forget and not mode and size > window:
                bad = 1
            peak = max(peak, size)
            if i % sup.tick == sup.tick - 1:      # the counter's step (every call when tick is 1)
                if rev_n == sup.rev_steps - 1:
                    peaks = [peak] + peaks[:-1]
                    peak = 0
                    seen = min(seen + 1, sup.revs)
                    bound = min(sup.learn_code, max(sup.floor_code, sup.ratio * min(peaks)))
                    room = 0 if seen < sup.revs else sup.learn_code - bound
                    if forget:
                        bad_revs = min(bad_revs + 1, forget) if bad else 0
                        bad = 0
                        if bad_revs == forget:
                            clear_n, bad_revs = 2, 0
                        else:
                            clear_n = clear_n - 1 if clear_n > 0 else 0
                rev_n = rev_n + 1 if rev_n + 1 < sup.rev_steps else 0
            row += [peak, *peaks, rev_n, seen, room]
            if forget:
                row += [bad, bad_revs, clear_n]
        if brake is not None:
            if mode:    # codegen.supervisor_lowering.supervised: the same rule
                blind = code in (sup.lo, sup.hi) or last_e in (sup.lo, sup.hi)
                brake[i] = 0 if blind else min(max(sup.brake_gain * (code - last_e), -sup.brake_limit), sup.brake_limit)
                last_e, last_b = code, int(brake[i])
            row += [last_e, last_b]
        rows[i] = row
    out, col = {}, 0
    for name, depth, _ in members(sup):
        width = max(depth, 1)
        out[name] = rows[:, col:col + width]
        col += width
    return SupervisorTrace(rec, learn, out, clearing if forget else None, brake)


def at_rail(codes: np.ndarray, bits: int) -> np.ndarray:
    """bool [n]: the DAC codes (int [n], ``bits`` wide) at a rail: the ``<actuator>_rail`` member after each call."""
    codes = np.asarray(codes, dtype=np.int64)
    half = 1 << (bits - 1)
    return (codes == -half) | (codes == half - 1)


def held_calls(codes: np.ndarray, bits: int) -> np.ndarray:
    """bool [n]: the calls at which an integrator holding on an actuator holds, from that actuator's
    DAC codes (int [n], ``bits`` wide): those after a call whose code was at a rail."""
    at = at_rail(codes, bits)
    return np.concatenate((np.zeros(min(1, len(at)), dtype=bool), at[:-1]))


def holds_from(codes: np.ndarray, actuators, dac_bits: dict[str, int]) -> dict[str, np.ndarray]:
    """The calls at which the integrators holding on each of ``actuators`` hold, from DAC codes
    (int [n, 2]: vcm, pzt)."""
    codes = np.asarray(codes).reshape(-1, len(ACTUATORS))
    return {a: held_calls(codes[:, ACTUATORS.index(a)], dac_bits[a]) for a in sorted(actuators)}


#: Passes of the fixed-point search for the integrators' holds before a model gives up.
MAX_HOLD_PASSES = 200


def settle_holds(run, codes_of, actuators, dac_bits: dict[str, int], n: int):
    """A model's run with the holds its own outputs imply: ``run(holds)`` from no holds, then again
    with the holds its DAC codes (``codes_of(result)``) imply, until they imply the holds it ran with.
    A run is exact up to its first wrong hold, so each pass moves that point on.  Returns
    ``(result, holds)``."""
    holds = {a: np.zeros(n, dtype=bool) for a in sorted(actuators)}
    for _ in range(MAX_HOLD_PASSES):
        result = run(holds)
        implied = holds_from(codes_of(result), actuators, dac_bits)
        if all(np.array_equal(implied[a], holds[a]) for a in holds):
            return result, holds
        holds = implied
    raise ArithmeticError(f"the integrators' holds did not settle in {MAX_HOLD_PASSES} passes")


def learning_entries(ops) -> frozenset[str]:
    """The learning chain's entries: the low-rate ops a memory reads (through other low-rate ops)
    that read a full-rate signal (what reads as 0 while the learning is held off; not the 2DOF's
    filters at the learning's rate, which no memory reads).  ``ops``: the network's."""
    by_name = {op.name: op for op in ops}
    chain: set[str] = set()
    todo = [op.name for op in ops if op.kind.value == "memory"]
    while todo:
        for t in by_name[todo.pop()].taps:
            if by_name[t.signal].rate > 1 and t.signal not in chain:
                chain.add(t.signal)
                todo.append(t.signal)
    return frozenset(name for name in chain if by_name[name].kind.value != "memory"
                     and any(by_name[t.signal].rate == 1 for t in by_name[name].taps))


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
