"""The robust VCM's hand-chosen values, derived from the plant and ``controller.bandwidth_hz``.

A newcomer's config gives the plants, the converters, the rates and a target
bandwidth B (the dual loop's crossover); :mod:`codegen.config` fills in every
table left out from it, and ``servogen design`` lists what it derived.  The
rules reproduce the shipped mini-ODD's explicit values at B = 1.5 kHz (so the
shipped drive without its ``[controller.robust.vcm]`` table designs the same
servo, byte for byte), and say why for any other plant:

* **state feedback F and observer L** (Eq. 4-7): the plant's poles below B
  (the in-band modes, a rigid body's poles at s = 0 among them) are moved to
  well-damped targets, pairs spaced geometrically from ``F_LOW`` B to ``F_HIGH``
  B with damping 0.5 (F; the shipped 150 and 600 Hz), and from ``L_LOW`` B to
  ``F_HIGH`` B with damping rising from 0.5 to 0.9 (L, a little faster and
  better damped than F, as an observer should be: the shipped 200 and 600 Hz);
  an odd in-band pole count leaves one real target at ``F_HIGH`` B.  Modes at
  or above B keep their own poles (targets equal to the plant's poles, aliased
  into the Nyquist band when above it): moving a resonance the loop does not
  reach costs gain for nothing, and notches handle those the loop does reach.
* **Q-filter** (Eq. 4): binomial, of relative degree that of the plant (so
  g / N is proper), order two above it, cutoff B, with two zeros of
  ``1 - g N_r`` at z = 1 (``|S|`` falling 40 dB/decade, the -60 dB at
  100 rad/s of Eq. 13).  For a rigid body one zero (its own 1/s^2 already
  carries the low-frequency gain; with two, every pole set tried on the rigid
  example left less than 28 deg of phase margin), order one above the
  relative degree and cutoff 5/3 B: measured on the rigid example's plants at
  B = 1.5 kHz, the spring-mounted rule (order 4 at 1.5 kHz) reaches only
  -57.9 dB at 100 rad/s, order 3 at 2.5 kHz -63.4 dB with the VCM loop at
  605 Hz / 68.8 deg / 11.0 dB (the example's hand-chosen Q-filter).
* **2DOF reference model** (§2.4): 4th order (at least the plant's relative
  degree, or the feed-forward R_m / P differentiates the reference) at 2/3 B.
* **design model**: a modal VCM's modes above ``DESIGN_MODEL_RATIO`` B are left
  out of what F, L and the Q-filter are designed on (``design_model_max_hz``);
  the notches (``"auto"`` in a newcomer's config) keep the loop off them.
* **the PZT** (``[controller.robust.pzt]``): a resonant PZT (a mode below
  ``FLAT_ABOVE`` B: the mini-ODD's 1.29 kHz) gets the lead on the dual loop at B
  (the shipped drive's); a flat one (every mode above it: the HDD benchmark's,
  14.8 kHz and up) the low-pass of :mod:`codegen.design.lag` at B with its corner
  at B / 2, and the VCM above is then derived for ``FLAT_VCM_RATIO`` B: a rigid
  VCM under these rules crosses over near half its B (the rigid example: 605 Hz
  at 1.5 kHz), so the dual loop reaches nearly three times the VCM's crossover
  (examples/hdd_dual.toml, B = 1.4 kHz: VCM 492.1 Hz, dual 1400 Hz).  Measured
  there: with the VCM at B / 2 (341.7 Hz, 4.1 x) the PZT takes so much of a
  sudden disturbance that it saturates (1.2 % of the scenario); at 6/7 B (553
  Hz, 2.5 x) the nine plant cases keep the dual crossover only 2.4 x the VCM's.
"""
from __future__ import annotations

import math

import numpy as np

from .numerics import decide, exact

__all__ = ["robust_vcm_table", "robust_pzt_table", "pzt_is_flat", "DESIGN_MODEL_RATIO", "FLAT_ABOVE",
           "FLAT_VCM_RATIO", "LAG_CORNER_RATIO", "ROBUST_PZT_LEAD", "F_LOW", "F_HIGH", "L_LOW", "REFERENCE_RATIO", "RIGID_Q_RATIO"]

#: A modal VCM's modes above DESIGN_MODEL_RATIO x bandwidth are left out of its design model
#: (``design_model_max_hz``, :mod:`codegen.design.designmodel`): they are above the Q-filter's
#: cutoff (at most 5/3 of the bandwidth) by more than an octave, and the notches take them.
DESIGN_MODEL_RATIO = 4.0
#: A PZT is flat when every mode lies above FLAT_ABOVE x bandwidth.
FLAT_ABOVE = DESIGN_MODEL_RATIO
#: With a flat PZT the VCM's tables are derived for FLAT_VCM_RATIO x bandwidth.
FLAT_VCM_RATIO = 0.75
#: The flat PZT's low-pass corner: bandwidth / LAG_CORNER_RATIO.
LAG_CORNER_RATIO = 2.0
#: ``[controller.robust.pzt]`` for a resonant PZT (the shipped drive's values).
ROBUST_PZT_LEAD = {"design": "lead", "phase_margin_deg": 40.0, "max_phase_deg": 80.0}
#: Lowest in-band feedback target, times the bandwidth (the shipped 150 Hz at 1.5 kHz).
F_LOW = 0.1
#: Highest in-band feedback and observer target, times the bandwidth (600 Hz).
F_HIGH = 0.4
#: Lowest in-band observer target, times the bandwidth (200 Hz).
L_LOW = 2.0 / 15.0
#: The 2DOF reference model's bandwidth, times the bandwidth (1 kHz).
REFERENCE_RATIO = 2.0 / 3.0
#: A rigid body's Q-filter cutoff, times the bandwidth (the rigid example's hand-chosen 2.5 kHz at 1.5 kHz).
RIGID_Q_RATIO = 5.0 / 3.0


def _targets(low: float, high: float, count: int, damping: tuple[float, float]) -> list[dict]:
    """``count`` in-band states as pairs spaced geometrically over [low, high] Hz (and one real
    target at ``high`` for an odd count), damping linear from ``damping[0]`` to ``damping[1]``."""
    pairs = count // 2
    freqs = np.geomspace(low, high, pairs) if pairs > 1 else np.array([low] * pairs)
    zetas = np.linspace(damping[0], damping[1], pairs) if pairs > 1 else np.array([damping[0]] * pairs)
    out = [{"freq_hz": float(f), "damping": float(z)} for f, z in zip(freqs, zetas)]
    if count % 2:
        out.append({"freq_hz": float(high)})
    return out


def _own(pole: complex, fs: float) -> dict:
    """A target equal to the plant's own pole, aliased into the Nyquist band (the same z = exp(sT)),
    in correctly rounded real arithmetic (numpy's complex exp and log are CPU-dispatched)."""
    w_s = 2 * math.pi * fs
    im = abs(pole.imag)
    if im > w_s / 2:
        im = abs(im - w_s * round(im / w_s))
    if im == 0.0:
        return {"freq_hz": -pole.real / (2 * math.pi)}
    w = exact.cabs(complex(pole.real, im))
    return {"freq_hz": w / (2 * math.pi), "damping": -pole.real / w}


def robust_vcm_table(poles: np.ndarray, zeros: np.ndarray, bandwidth: float, fs: float,
                     learning_decimation: int = 1) -> tuple[dict, str]:
    """The ``[controller.robust.vcm]`` table for a plant with these continuous poles and zeros
    (rad/s), and a line saying what was chosen.  ``learning_decimation``: the ZPET learning's R; the
    2DOF then runs at the learning's rate too (its filters cost a tenth a call at R = 10,
    :mod:`codegen.design.lowrate_twodof`), unless the VCM is a rigid body or the reference model is
    beyond fs / 2R."""
    w_b = 2 * math.pi * bandwidth
    in_band, own = 0, []
    for p in poles:
        if p.imag < 0:
            continue
        count = 1 if p.imag == 0 else 2
        if p == 0 or decide(f"plant pole at {abs(p) / (2 * math.pi):.6g} Hz against controller.bandwidth_hz",
                            "controller.bandwidth_hz", abs(p), w_b, scale=w_b, above=False):
            in_band += count
        else:
            own.append(_own(complex(p), fs))
    rigid = int(np.sum(poles == 0))
    rel = len(poles) - len(zeros)
    f_lo, f_hi, l_lo = F_LOW * bandwidth, F_HIGH * bandwidth, L_LOW * bandwidth
    table = {
        "feedback_poles": _targets(f_lo, f_hi, in_band, (0.5, 0.5)) + own,
        "observer_poles": _targets(l_lo, f_hi, in_band, (0.5, 0.9)) + own,
        "q_filter": {"type": "binomial", "order": min(rel + (1 if rigid else 2), 8), "zeros_at_dc": 1 if rigid else 2,
                     "relative_degree": rel, "cutoff_hz": (RIGID_Q_RATIO if rigid else 1.0) * bandwidth},
        "reference_model": {"bandwidth_hz": REFERENCE_RATIO * bandwidth, "order": min(max(4, rel), 8)},
    }
    slow = (learning_decimation > 1 and not rigid
            and REFERENCE_RATIO * bandwidth < fs / (2 * learning_decimation))
    if slow:
        table["reference_model"]["decimation"] = learning_decimation
    kept = f", {len(own)} mode(s) at or above it kept where they are" if own else ""
    why = (f"controller.robust.vcm: F and L place the {in_band} plant pole(s) below bandwidth_hz between "
           f"{f_lo:g}/{l_lo:g} and {f_hi:g} Hz{kept}; Q-filter binomial order {table['q_filter']['order']}, "
           f"{table['q_filter']['zeros_at_dc']} zero(s) at DC, cutoff {table['q_filter']['cutoff_hz']:g} Hz; "
           f"reference model order "
           f"{table['reference_model']['order']} at {REFERENCE_RATIO * bandwidth:g} Hz"
           + (f", at the learning's rate (fs / {learning_decimation})" if slow else ""))
    return table, why


def pzt_is_flat(poles: np.ndarray, bandwidth: float) -> bool:
    """No rigid body, and every pole (rad/s) above ``FLAT_ABOVE`` x ``bandwidth``."""
    edge = 2 * math.pi * FLAT_ABOVE * bandwidth
    return len(poles) > 0 and all(
        p != 0 and decide(f"PZT pole at {abs(p) / (2 * math.pi):.6g} Hz against {FLAT_ABOVE:g} x "
                          "controller.bandwidth_hz (a flat PZT or a resonant one)", "controller.bandwidth_hz",
                          abs(p), edge, scale=edge)
        for p in poles)


def robust_pzt_table(flat: bool, bandwidth: float) -> tuple[dict, str]:
    """The ``[controller.robust.pzt]`` table (module doc), and a line saying what was chosen."""
    if flat:
        return ({"design": "lag", "crossover_hz": bandwidth, "corner_ratio": LAG_CORNER_RATIO},
                f"controller.robust.pzt: a flat PZT (every mode above {FLAT_ABOVE:g} x bandwidth_hz): the "
                f"low-pass on the dual loop at {bandwidth:g} Hz (bandwidth_hz), corner at "
                f"{bandwidth / LAG_CORNER_RATIO:g} Hz; the VCM derived for {FLAT_VCM_RATIO:g} x bandwidth_hz")
    return (dict(ROBUST_PZT_LEAD, crossover_hz=bandwidth),
            f"controller.robust.pzt: the lead on the dual loop at {bandwidth:g} Hz (bandwidth_hz), phase margin "
            f"{ROBUST_PZT_LEAD['phase_margin_deg']:g} deg, at most {ROBUST_PZT_LEAD['max_phase_deg']:g} deg of lead")
