"""Stage 3, feed-forward: the one-revolution memory that feeds the ZPETC (thesis §5.2, Fig. 5.2, Eq. 53-55).

The focus error of a spinning disc repeats every revolution (``N`` samples,
from the spindle rpm and the sample rate).  Each path ``i`` keeps a memory of
the feed-forward it has learned, one value per phase of the revolution, and
updates it every revolution (repetitive learning, Tomizuka's ZPETC as the
learning operator):

    M_i,j = Q M_i,j-1 + k Q S_i C_i e_j           v_i,j = Q M_i,j-1

``e_j`` is revolution j's error, ``C_i`` the path's ZPET inverse
(:mod:`codegen.design.zpetc`, applied ``P_i`` samples ahead: the samples are
in the memory already), ``S_i`` its share of the band and ``Q`` a zero-phase
low-pass that keeps the learning off the frequencies where the models are
least reliable, and off the sensor noise that the inverse amplifies (the
PZT path's has a gain near 2000 at Nyquist: unfiltered, 100 nm of sensor
noise saturates its memory in the first revolution).  ``v_i`` is added to
the input of path i's controller.

Why the memory holds the learned feed-forward and not the raw error: fed
only the previous revolution's error, ``v_j = C e_j-1`` gives
``e_j = e* - H e_j-1`` with ``H = G C ~ 1``, so ``e_j -> e* / (1 + H)``: half
the residual, never near zero.  Accumulating (the internal model of a
period) gives ``X_j = Q (1 - k Q H) X_j-1 + ...`` for the feed-forward's effect
``X`` on the error, which converges to the disturbance itself wherever
``|Q (1 - k Q H)| < 1`` (checked on a dense grid, up to Nyquist) and leaves
``(1 - Q) / (1 - Q + k Q^2 H)`` of it at each harmonic (``Q`` = 1 to 1e-6
there); here ``X_j = Q (1 - k Q H) X_j-1 + k Q^2 H e*``.

The band split (Fig. 5.2: a low-pass on the VCM path, none on the PZT's):
the VCM takes ``F``, a zero-phase maximally flat low-pass (Herrmann), so it
gets no high-frequency content; the PZT takes ``1 - F``.  ``1 - F`` has an
exact double zero at z = 1, which cancels the PZT path's (see zpetc):
``S_m C_m = R C_m'`` with ``R = (1 - F) / (z - 2 + z^-1)``, a polynomial
(exact division), so the combined ``H = F T_v + (1 - F) T_m`` with both
``T`` zero phase.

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
from ..spec import ZpetcSpec
from .zpetc import PathInverse

__all__ = ["Memory", "herrmann_taps", "herrmann_order", "split_taps", "design_memories", "Q_FLATNESS"]

#: Flatness K of the learning filter Q (2K - 1 zero derivatives at DC).
Q_FLATNESS = 4

#: Largest |Q (1 - k Q H)| accepted on the unit circle (a margin for model error).
CONVERGENCE_LIMIT = 0.95


@dataclass(frozen=True)
class Memory:
    """One path's memory, as the ISR runs it (all taps in signal units, metres normalised alike).

    Every sample: ``M[n] = clamp(sum_j learn[j] x[n - j] + sum_l q[l] M[n - (N - hq + l)])``
    and ``v[n] = sum_l q[l] M[n - (N - lag - hq + l)]``, ``x`` the path's ZPETC
    output (its share filter and inverse, so ``learn = (k,)``), ``hq = (len(q) -
    1) / 2``; the memory lags the revolution's phase by ``lag`` samples
    (preview plus half the share filter).
    """

    name: str
    source: str
    target: str
    period: int
    learn: tuple[float, ...]
    q: tuple[float, ...]
    lag: int
    clamp_m: float
    gate: int = 0     #: samples after reset before the memory learns (its increment is 0 until then)

    @property
    def half_q(self) -> int:
        return (len(self.q) - 1) // 2

    @property
    def depth(self) -> int:
        """Samples of memory the ISR keeps (the deepest read)."""
        return self.period + self.half_q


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
        bl = np.convolve(bl, b)
    xk = np.array([1.0])
    for i in range(k):
        out = _centered_add(out, math.comb(l - 1 + i, i) * np.convolve(bl, xk))
        xk = np.convolve(xk, x)
    return (out + out[::-1]) / 2   # exactly symmetric: zero phase to the last bit


def _herrmann_gain(k: int, l: int, w: float) -> float:
    x = (1 - math.cos(w)) / 2
    return (1 - x) ** l * sum(math.comb(l - 1 + i, i) * x ** i for i in range(k))


def herrmann_order(k: int, cutoff_hz: float, fs: float) -> int:
    """The L whose -3 dB frequency is nearest ``cutoff_hz`` (flatness K fixed)."""
    w = 2 * math.pi * cutoff_hz / fs
    best = min(range(1, 400), key=lambda l: abs(_herrmann_gain(k, l, w) - 1 / math.sqrt(2)))
    return best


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
                    adc_full_scale_m: float, rpm: float) -> tuple[tuple[Memory, Memory], dict[str, np.ndarray], dict]:
    """Both memories, each path's share filter (the FIR its ZPETC block runs
    first: F or R, centred on its middle tap), the convergence check and the
    figures for the report.

    Raises
    ------
    ConfigError
        A preview longer than the memory, or a memory over the RAM budget.
    DesignError
        When the learning does not converge (``|Q (1 - k H)| >= 0.95`` somewhere).
    """
    n = spec.samples_per_revolution
    lf = herrmann_order(1, spec.vcm_cutoff_hz, fs)
    lq = herrmann_order(Q_FLATNESS, spec.memory_cutoff_hz, fs)
    f, r = split_taps(lf)
    q = herrmann_taps(Q_FLATNESS, lq)
    hq = (len(q) - 1) // 2
    # The increment is Q-filtered too: the PZT path's inverse has a gain of
    # ~2000 near Nyquist, and sensor noise learned there would saturate the memory.
    shares = {"vcm": np.convolve(f, q), "pzt": np.convolve(r, q)}
    k = spec.learning_gain
    memories = []
    for inv in (vcm, pzt):
        share = shares[inv.actuator]
        lag = inv.preview + (len(share) - 1) // 2
        read = n - lag - hq
        if read < 1:
            raise ConfigError("drive.spindle_rpm", rpm,
                              f"the {inv.actuator} feed-forward needs {lag + hq} samples ahead (preview "
                              f"{inv.preview}, filters {(len(share) - 1) // 2} + {hq}), more than the one-revolution "
                              f"memory of {n} samples holds")
        memories.append(Memory(name=f"{inv.actuator}_memory", source=f"{inv.actuator}_zpetc",
                               target=f"{inv.actuator}_in", period=n, learn=(k,),
                               q=tuple(float(v) for v in q), lag=lag, clamp_m=spec.memory_limit * adc_full_scale_m,
                               gate=spec.learn_after_revolutions * n))
    # Two memories and the error history the split FIRs read, each a mirrored ring (twice its
    # length, codegen/lower.py) with its write slot.
    ram = 4 * (sum(2 * m.depth + 1 for m in memories) + 2 * (max(len(v) for v in shares.values()) - 1) + 1)
    if ram > spec.ram_budget_bytes:
        raise ConfigError("controller.zpetc.ram_budget_bytes", spec.ram_budget_bytes,
                          f"the memories need {ram} bytes ({n} samples per revolution, two paths, plus the "
                          "filter histories)")

    w = np.linspace(1e-5, math.pi, 20001)   # z = 1 itself is 0/0 in the PZT path (its DC zeros)
    z = np.exp(1j * w)
    fz = _response(f, z)
    h = fz * vcm.tracking(z) + (1 - fz) * pzt.tracking(z)
    qz = _response(q, z)
    factor = np.abs(qz * (1 - k * qz * h))
    worst = int(np.argmax(factor))
    harmonics = np.arange(1, n // 2) * 2 * math.pi / n
    zh = np.exp(1j * harmonics)
    fh = _response(f, zh)
    hh = fh * vcm.tracking(zh) + (1 - fh) * pzt.tracking(zh)
    qh = _response(q, zh)
    left = np.abs((1 - qh) / (1 - qh + k * qh * qh * hh))
    if factor[worst] >= CONVERGENCE_LIMIT:
        raise DesignError("controller.zpetc.learning_gain",
                          f"the learning does not converge with margin: |Q (1 - k Q H)| = {factor[worst]:.3f} at "
                          f"{w[worst] * fs / (2 * math.pi):.0f} Hz (limit {CONVERGENCE_LIMIT}); lower the gain, "
                          "lower controller.zpetc.memory_cutoff_hz, change controller.zpetc.vcm_model_order or "
                          "pzt_model_order (0 inverts the full closed loop) or use method = \"zpetc\"")
    spindle = rpm / 60.0
    report = {
        "samples_per_revolution": n,
        "revolution_s": n / fs,
        "fractional_revolution": fs * 60.0 / rpm - n,
        "learning_gain": k,
        "vcm_share": {"herrmann_k": 1, "herrmann_l": lf, "taps": len(f), "cutoff_hz": spec.vcm_cutoff_hz},
        "pzt_share_taps": len(r),
        "prefilter_taps": {a: len(v) for a, v in shares.items()},
        "q_filter": {"herrmann_k": Q_FLATNESS, "herrmann_l": lq, "taps": len(q), "cutoff_hz": spec.memory_cutoff_hz},
        "convergence_factor_max": float(factor[worst]),
        "convergence_factor_at_hz": float(w[worst] * fs / (2 * math.pi)),
        "residual_factor_harmonics": {f"{m * spindle:g} Hz": float(left[m - 1]) for m in (1, 2, 3, 4, 10, 20)
                                      if m - 1 < len(left)},
        "memory_lag_samples": {m.name: m.lag for m in memories},
        "learn_after_samples": spec.learn_after_revolutions * n,
        "memory_bytes": ram,
        "ram_budget_bytes": spec.ram_budget_bytes,
        "memory_limit_m": spec.memory_limit * adc_full_scale_m,
        "source": source,
    }
    return (memories[0], memories[1]), shares, report
