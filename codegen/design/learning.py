"""Stage 3, feed-forward: the one-revolution memory that feeds the ZPETC (thesis §5.2, Fig. 5.2, Eq. 53-55).

The focus error of a spinning disc repeats every revolution (``N`` samples,
from the spindle rpm and the sample rate).  Each path ``i`` keeps a memory
of the feed-forward it has learned, one value per phase of the revolution,
and updates it every revolution (repetitive learning, Tomizuka's ZPETC as
the learning operator):

    M_i,j = Q M_i,j-1 + k Q Q' S_i C_i e_j            v_i,j = M_i,j-1

``e_j`` is revolution j's error; ``Q`` a zero-phase low-pass (the learning
filter: Herrmann, flatness K = 4) that keeps the learning off the frequencies
where the models are least reliable; ``Q'`` a shorter one (K = 2, same
cutoff) that keeps the sensor noise the inverses amplify (their gain rises
toward Nyquist) out of the increment; ``S_i`` the path's share of the band
and ``C_i`` its ZPET inverse (:mod:`codegen.design.zpetc`), applied ``P_i``
samples ahead: the samples are in the memory already (the preview
e(k + d + s) of Eq. 54-55).  ``v_i`` is added to the input of path i's
controller.

The ISR runs it as one FIR ``y = Q Q' e`` (zero phase, centred: its output
lags by half its length), each path's ``x_i = C_i S_i y`` (its share, a
zero-phase FIR, then the inverse's sections) on that live stream, and each
memory ``M_i[n] = clamp(k x_i[n] + (Q M_i)[n - N])``, read a revolution
later with no filter.  With ``Q' = Q`` this is exactly the law ``M_j = Q
M_j-1 + k Q S C e_j``, ``v = Q M`` with the read's Q moved into the
increment (linear filters commute): one Q-FIR over each memory instead of
two, and the shared ``Q Q'`` instead of two ``S_i Q``.  The inverse runs on
the live error, not on the memory's output: the inverses have lightly
damped poles (the PZT path's at 112.7 Hz, zeta 0.048: the VCM's mode seen
through the loop), and fed the memory's output they ring for tens of
milliseconds each time it changes (tried, not kept: it converged more than twice as slowly).

Why the memory accumulates and does not hold the raw error: fed only the
previous revolution's error, ``v_j = C e_j-1`` gives ``e_j = e* - H e_j-1``
with ``H = G C ~ 1``, so ``e_j -> e* / (1 + H)``: half the residual, never
near zero.  Accumulating (the internal model of a period) gives, for the
feed-forward's effect ``X = H M``, ``X_j = Q (1 - k Q' H) X_j-1 + k Q Q' H e*``,
which converges wherever ``|Q (1 - k Q' H)| < 1`` (checked on a dense grid,
up to Nyquist) and leaves ``(1 - Q) / (1 - Q + k Q Q' H)`` of the
disturbance at each harmonic (``Q`` = 1 to 1e-6 there).  ``H = F T_v + (1 -
F) T_m``, with ``T_i`` each path's ``G_i C_i z^P_i``.

The band split (Fig. 5.2: a low-pass on the VCM path, none on the PZT's):
the VCM takes ``F``, a zero-phase maximally flat low-pass (Herrmann), so it
gets no high-frequency content; the PZT takes ``1 - F``.  ``1 - F`` has an
exact double zero at z = 1, which cancels the PZT path's (see zpetc):
``S_m C_m = R C_m'`` with ``R = (1 - F) / (z - 2 + z^-1)``, a polynomial
(exact division), so the combined ``H = F T_v + (1 - F) T_m`` with both
``T`` zero phase.  The split has to be zero phase: a causal complementary
pair (``F = P / D``, ``1 - F`` with the double zero) cannot keep ``1 - F``
small over the runout's harmonics (180-720 Hz) with a 1.5 kHz split, so the
PZT, whose stroke is a fraction of a micrometre, would be asked for the
runout; the memory's preview makes the non-causal FIR free.

Herrmann's maximally flat zero-phase FIR of order (K, L):
``H(x) = (1 - x)^L sum_{k<K} C(L-1+k, k) x^k``, ``x = (1 - cos w) / 2 =
1 - (z + 2 + z^-1)/4``: 1 at DC with 2K - 1 flat derivatives, 0 at Nyquist
with 2L - 1, symmetric taps (zero phase once centred), sum of taps 1.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, DesignError
from ..numerics import decide, exact
from ..spec import ZpetcMethod, ZpetcSpec
from .zpetc import PathInverse

__all__ = ["Memory", "herrmann_taps", "herrmann_order", "split_taps", "design_memories", "Q_FLATNESS",
           "INCREMENT_FLATNESS"]

#: Flatness K of the learning filter Q (2K - 1 zero derivatives at DC).
Q_FLATNESS = 4

#: Flatness K of the increment's filter Q' (shorter: it only has to keep noise near Nyquist out).
INCREMENT_FLATNESS = 2

#: Largest |Q (1 - k Q' H)| accepted on the unit circle (a margin for model error).
CONVERGENCE_LIMIT = 0.95


@dataclass(frozen=True)
class Memory:
    """One path's memory, as the ISR runs it (all taps in signal units, metres normalised alike).

    Every sample: ``M[n] = clamp(sum_j learn[j] x[n - j] + sum_l q[l] M[n - (N - hq + l)])``,
    ``hq = (len(q) - 1) / 2``, ``x`` the path's ZPETC output (so ``learn =
    (k,)``): slot n holds the phase ``n - lag`` (the preview plus half of each
    FIR before it, ``Q Q'`` and the share).  ``read`` is the signal ``M[n - (N -
    lag)]``: the phase n, a revolution back.  At a learning rate fs / R
    (``rate`` = R) n counts the memory's writes, one per R samples, and ``lag``
    includes one write more: the memory takes ``x`` of the previous learning
    sample (the inverse finishes later in the period than the memory runs,
    :func:`codegen.fixedpoint.network.realize`); ``read`` is then ``M`` linearly
    interpolated to the full rate between ``M[n - (N - lag)]`` and the write
    before it.
    """

    name: str
    source: str
    read: str
    period: int
    learn: tuple[float, ...]
    q: tuple[float, ...]
    lag: int
    clamp_m: float
    gate: int = 0     #: samples after reset before the memory learns (its increment is 0 until then)
    rate: int = 1     #: > 1: the memory is written every rate-th sample, its period and lag count those
    phase: int = 0    #: ... at the calls n = phase (mod rate)

    @property
    def half_q(self) -> int:
        return (len(self.q) - 1) // 2

    @property
    def depth(self) -> int:
        """Samples of memory the ISR keeps (the deepest tap, its own recursion's)."""
        return self.period + self.half_q

    @property
    def read_delay(self) -> int:
        return self.period - self.lag


def _centered_add(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = max(len(a), len(b))
    out = np.zeros(n)
    out[(n - len(a)) // 2:(n - len(a)) // 2 + len(a)] += a
    out[(n - len(b)) // 2:(n - len(b)) // 2 + len(b)] += b
    return out


def herrmann_taps(k: int, l: int) -> np.ndarray:
    """Taps (symmetric, length 2(K + L) - 1) of Herrmann's maximally flat FIR."""
    b = np.array([0.25, 0.5, 0.25])
    x = _centered_add(np.array([1.0]), -b)
    out = np.zeros(1)
    bl = np.array([1.0])
    for _ in range(l):
        bl = exact.polymul(bl, b)
    xk = np.array([1.0])
    for i in range(k):
        out = _centered_add(out, math.comb(l - 1 + i, i) * exact.polymul(bl, xk))
        xk = exact.polymul(xk, x)
    return (out + out[::-1]) / 2   # exactly symmetric: zero phase to the last bit


def _herrmann_gain(k: int, l: int, w: float) -> float:
    x = (1 - math.cos(w)) / 2
    return (1 - x) ** l * sum(math.comb(l - 1 + i, i) * x ** i for i in range(k))


def herrmann_order(k: int, cutoff_hz: float, fs: float) -> int:
    """The L whose -3 dB frequency is nearest ``cutoff_hz`` (flatness K fixed)."""
    w = 2 * math.pi * cutoff_hz / fs
    miss = sorted((abs(_herrmann_gain(k, l, w) - 1 / math.sqrt(2)), l) for l in range(1, 400))
    decide(f"Herrmann K = {k} at {cutoff_hz:g} Hz: the nearest -3 dB order against the next", "controller.zpetc",
           miss[1][0] - miss[0][0], 0.0)
    return miss[0][1]


def split_taps(l: int) -> tuple[np.ndarray, np.ndarray]:
    """``F`` (Herrmann K = 1, order L) and ``R = (1 - F) / (z - 2 + z^-1)``, both symmetric."""
    f = herrmann_taps(1, l)
    one_minus = _centered_add(np.array([1.0]), -f)
    r, rem = np.polydiv(one_minus, [1.0, -2.0, 1.0])
    if np.max(np.abs(rem)) > 1e-12:
        raise ArithmeticError("1 - F has no double zero at z = 1")
    r = np.trim_zeros(r)
    return f, (r + r[::-1]) / 2


def _response(taps: np.ndarray, z: np.ndarray) -> np.ndarray:
    """A centred symmetric FIR on the unit circle (real)."""
    h = (len(taps) - 1) // 2
    return sum((t * z ** (h - i) for i, t in enumerate(taps)), np.zeros_like(z))


def design_memories(spec: ZpetcSpec, vcm: PathInverse, pzt: PathInverse, source: str, fs: float,
                    adc_full_scale_m: float, rpm: float,
                    phases: dict[str, int]) -> tuple[tuple[Memory, Memory], np.ndarray,
                                                                  dict[str, np.ndarray], dict]:
    """Both memories, the error's FIR ``Q Q'`` and each path's share of the band
    (the FIR its ZPETC block runs first: F or R), each centred on its middle
    tap, the convergence check and the figures for the report.  ``fs`` is the
    learning's rate (fs / decimation); ``phases`` the call (mod decimation) at
    which each path's memory is written.

    Raises
    ------
    ConfigError
        A preview longer than the memory, or a memory over the RAM budget.
    DesignError
        When the learning does not converge (``|Q (1 - k Q' H)| >= 0.95`` somewhere).
    """
    n = spec.slots_per_revolution
    rate = spec.decimation
    lf = herrmann_order(1, spec.vcm_cutoff_hz, fs)
    f, r = split_taps(lf)
    shares = {"vcm": f, "pzt": r}
    lq = herrmann_order(Q_FLATNESS, spec.memory_cutoff_hz, fs)
    lqi = herrmann_order(INCREMENT_FLATNESS, spec.memory_cutoff_hz, fs)
    q, qi = herrmann_taps(Q_FLATNESS, lq), herrmann_taps(INCREMENT_FLATNESS, lqi)
    k = spec.learning_gain
    prefilter = exact.polymul(q, qi)
    prefilter = (prefilter + prefilter[::-1]) / 2     # exactly symmetric, as the taps it is made of
    memories = []
    for inv in (vcm, pzt):
        filters = (len(prefilter) - 1) // 2 + (len(shares[inv.actuator]) - 1) // 2
        lag = inv.preview + filters + (1 if rate > 1 else 0)
        if n - lag < 1 or n - (len(q) - 1) < 1:     # the read, and the Q recursion's newest tap
            unit, per = ("samples", "") if rate == 1 else ("slots", f" (one per {rate} samples)")
            raise ConfigError("drive.spindle_rpm", rpm,
                              f"the {inv.actuator} feed-forward needs {max(lag, len(q) - 1)} {unit} ahead "
                              f"(preview {inv.preview}, filters {filters}; Q {len(q)} taps), more than the "
                              f"one-revolution memory of {n} {unit}{per} holds")
        memories.append(Memory(name=f"{inv.actuator}_memory", source=f"{inv.actuator}_zpetc",
                               read=f"{inv.actuator}_memory_read", period=n, learn=(k,),
                               q=tuple(float(v) for v in q), lag=lag, clamp_m=spec.memory_limit * adc_full_scale_m,
                               gate=spec.learn_after_samples, rate=rate,
                               phase=phases[inv.actuator]))
    # Two memories, the error history the FIR reads and that of the shares, each a mirrored ring
    # (twice its length, codegen/lower.py) with its write slot when deeper than 8 (lower.RING_MIN_DEPTH;
    # shallower ones are shift registers).  At fs / R the error's history is the full-rate one, R
    # samples per tap and up to R - 1 more (the FIR reads it as many samples further back as the
    # phase it runs at: the network's scheduler's choice, so this is a bound), and the shares read
    # the low-rate Q Q' output, newest included.
    def ring(depth: int) -> int:
        return 2 * depth + 1 if depth > 8 else 0
    share_depth = max(len(v) for v in shares.values()) - (1 if rate == 1 else 0)
    ram = 4 * (sum(ring(m.depth) for m in memories) + ring((len(prefilter) - 1) * rate + rate - 1)
               + ring(share_depth))
    if ram > spec.ram_budget_bytes:
        raise ConfigError("controller.zpetc.ram_budget_bytes", spec.ram_budget_bytes,
                          f"the memories need {ram} bytes ({n} samples per revolution, two paths, plus the "
                          "error history of the learning filter)")

    def learning(z: np.ndarray, exact: str = "") -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """H, Q, Q' and each path's tracking on ``z``; with ``exact`` naming a path, that path as if
        its reduced model were the loop (what its model order costs)."""
        fz = _response(f, z)
        t = {"vcm": vcm.tracking(z), "pzt": pzt.tracking(z)}
        if exact:
            t[exact] = {"vcm": vcm, "pzt": pzt}[exact].model_tracking(z)
        return fz * t["vcm"] + (1 - fz) * t["pzt"], _response(q, z), _response(qi, z), t

    w = np.linspace(1e-5, math.pi, 20001)   # z = 1 itself is 0/0 in the PZT path (its DC zeros)
    h, qz, qiz, tracking = learning(np.exp(1j * w))
    factor = np.abs(qz * (1 - k * qiz * h))
    worst = int(np.argmax(factor))
    hh, qh, qih, _ = learning(np.exp(1j * np.arange(1, n // 2) * 2 * math.pi / n))
    left = np.abs((1 - qh) / (1 - qh + k * qh * qih * hh))
    if not decide("zpetc: learning convergence factor max |Q (1 - k Q' H)| against its limit",
                  "controller.zpetc.learning_gain", float(factor[worst]), CONVERGENCE_LIMIT, above=False):
        where = (f"the learning does not converge with margin: |Q (1 - k Q' H)| = {factor[worst]:.3f} at "
                 f"{w[worst] * fs / (2 * math.pi):.0f} Hz (limit {CONVERGENCE_LIMIT})")
        for inv in (vcm, pzt):     # a reduced model that the learning would converge on is the cause
            if inv.reduction is not None:
                hx, qx, qix, _ = learning(np.exp(1j * w), inv.actuator)
                if np.max(np.abs(qx * (1 - k * qix * hx))) < CONVERGENCE_LIMIT:
                    raise DesignError(f"controller.zpetc.{inv.actuator}_model_order",
                                      f"{where}, from the {inv.actuator} path's reduced model "
                                      f"({len(inv.model.poles)} states): choose a higher order, or 0 to invert the "
                                      "full closed loop")
        rival = "" if spec.method is ZpetcMethod.ZPETC else ' or use method = "zpetc"'
        raise DesignError("controller.zpetc.learning_gain",
                          f"{where}; lower the gain, lower controller.zpetc.memory_cutoff_hz or change "
                          f"controller.zpetc.vcm_model_order or pzt_model_order (0 inverts the full closed "
                          f"loop){rival}")
    spindle = rpm / 60.0
    report = {
        "samples_per_revolution": spec.samples_per_revolution,
        "decimation": rate,
        "learning_rate_hz": fs,
        "slots_per_revolution": n,
        "revolution_s": n / fs,
        "fractional_revolution": fs * rate * 60.0 / rpm - spec.samples_per_revolution,
        "learning_gain": k,
        "vcm_share": {"herrmann_k": 1, "herrmann_l": lf, "taps": len(f), "cutoff_hz": spec.vcm_cutoff_hz},
        "pzt_share_taps": len(r),
        "q_filter": {"herrmann_k": Q_FLATNESS, "herrmann_l": lq, "taps": len(q), "cutoff_hz": spec.memory_cutoff_hz},
        "increment_filter": {"herrmann_k": INCREMENT_FLATNESS, "herrmann_l": lqi, "taps": len(qi),
                             "cutoff_hz": spec.memory_cutoff_hz},
        "error_filter_taps": len(prefilter),
        "convergence_factor_max": float(factor[worst]),
        "convergence_factor_at_hz": float(w[worst] * fs / (2 * math.pi)),
        # how far each path's G C z^P on the full loop is from zero phase in the learning band (0 to
        # rounding for a full-order inverse; what a reduced model leaves, which the check above bounds)
        "tracking_phase_deg_max": {a: float(np.degrees(np.max(np.abs(np.angle(t[w * fs / (2 * math.pi)
                                                                                  <= spec.memory_cutoff_hz])))))
                                   for a, t in tracking.items()},
        "residual_factor_harmonics": {f"{m * spindle:g} Hz": float(left[m - 1]) for m in (1, 2, 3, 4, 10, 20)
                                      if m - 1 < len(left)},
        "memory_lag_samples": {m.name: m.lag for m in memories},
        "memory_phase": {m.name: m.phase for m in memories},
        "learn_after_samples": spec.learn_after_samples,
        "memory_bytes": ram,
        "ram_budget_bytes": spec.ram_budget_bytes,
        "memory_limit_m": spec.memory_limit * adc_full_scale_m,
        "source": source,
    }
    return (memories[0], memories[1]), prefilter, shares, report
