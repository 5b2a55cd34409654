"""Notch filters on a feedback path: placed (from the config, or from the plant's modes), made
discrete, and multiplied into the path's feedback block.

A notch at ``f`` of depth ``D`` (dB, negative) and width ``W`` (Hz) is the continuous

    N(s) = (s^2 + 2 zeta_z w s + w^2) / (s^2 + 2 zeta_p w s + w^2),   w = 2 pi f,
    zeta_p = W / (2 f),  zeta_z = zeta_p 10^(D / 20),

whose -3 dB band (of the attenuation) is ``W`` wide and whose gain at ``f`` is ``D`` (its DC
and high-frequency gains are 1).  It is made discrete by mapping its roots (``z = exp(s T)``,
so the notch sits at ``f`` exactly, as Tustin would only after prewarping) and scaling to
``N(1) = 1``; ``f`` must lie below Nyquist (a mode above it is notched at its alias).

The block a notch is applied to stays what the fixed-point stage expects: integrator chains
driven by the block's input, stable branches.  ``N C`` is re-expanded exactly (40 digits):
each parallel branch's poles keep their places with residues times ``N(p)``; the chain's residues
become the Laurent coefficients of ``N(z) sum r_m / (z - 1)^m`` at z = 1 (``N(1) = 1`` leaves
the highest one as it was); the notch's own poles get one new parallel branch, with residues
``Res N(q) C(q)`` over those branches.  A cascade (zpk) branch of more than ``CASCADE_ABOVE``
poles takes the notch's sections into its own cascade instead (re-expanding it would need the
roots of its numerator, as ill-conditioned as the cascade avoids); a shorter one is re-expanded
like the parallel ones.  Nothing is fitted.

``"auto"`` places one notch on each lightly damped mode of the plant (damping below
``AUTO_DAMPING``) whose frequency, aliased into the Nyquist band, lies between ``AUTO_ABOVE``
times the loop's crossover and Nyquist, and where the loop designed without automatic notches
reaches ``AUTO_LOOP_GAIN`` (so a design takes two passes): deep enough to cancel the mode's resonant peak
(``1 / (2 zeta)``, between ``AUTO_DEPTH_DB``), and ``AUTO_WIDTH`` times the mode's half-power
bandwidth wide (the mode moves from drive to drive).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable

import mpmath as mp
import numpy as np

from ..errors import DesignError
from ..lti import PoleResidue, Zpk
from ..numerics import decide, exact
from ..plant import ConditionedPlant
from ..spec import NotchSpec
from .blocks import Branch, DiscreteBlock, IntegratorChain

__all__ = ["notch_zpk", "apply_notches", "feedback_notches", "path_gain", "is_auto", "AUTO_LOOP_GAIN", "auto_notches", "notches_response_exact", "AUTO_DAMPING",
           "AUTO_ABOVE", "AUTO_DEPTH_DB", "AUTO_WIDTH"]

#: ... and when the loop designed without it reaches this gain there (-12 dB: 6 dB of gain margin
#: and 6 more for the mode's spread).
AUTO_LOOP_GAIN = 0.25
#: A zpk branch with more poles than this takes the notch as sections of its own cascade.
CASCADE_ABOVE = 2
#: Modes with less damping than this get a notch under ``"auto"`` (a resonant peak of 14 dB).
AUTO_DAMPING = 0.1
#: ... when their (aliased) frequency lies at least this many times above the loop's crossover.
AUTO_ABOVE = 1.5
#: Depth range of an automatic notch (dB).
AUTO_DEPTH_DB = (-40.0, -6.0)
#: An automatic notch is this many times the mode's half-power bandwidth (2 zeta f) wide.
AUTO_WIDTH = 4.0


def notch_zpk(spec: NotchSpec, fs_hz: float) -> Zpk:
    """The discrete notch of ``spec`` (module doc), with ``N(1) = 1``."""
    t = 1.0 / fs_hz
    w = 2.0 * math.pi * spec.freq_hz
    zeta_p = spec.width_hz / (2.0 * spec.freq_hz)
    zeta_z = zeta_p * 10.0 ** (spec.depth_db / 20.0)
    zeros, poles = [], []
    for zeta, out in ((zeta_z, zeros), (zeta_p, poles)):
        s = complex(-zeta * w, w * math.sqrt(max(0.0, 1.0 - zeta * zeta)))
        if zeta >= 1.0:
            raise ValueError("a notch this wide is not a resonant section")
        root = exact.exp_complex(s * t)
        out.extend([root, root.conjugate()])
    shape = Zpk.of(zeros, poles, 1.0, t)
    return Zpk.of(zeros, poles, 1.0 / shape.at_exact(1.0).real, t)


def notches_response_exact(notches: tuple[Zpk, ...], w: float) -> complex:
    """The product of ``notches`` at ``w`` rad/s, in 40 digits (what a tuning sees)."""
    if not notches:
        return 1.0 + 0j
    with mp.workdps(exact.DPS):
        z = mp.exp(mp.mpc(0, float(w) * notches[0].dt))
        out = mp.mpc(1)
        for n in notches:
            out *= n.at_mp(z)
        return complex(out)


def _product(notches: tuple[Zpk, ...]) -> Zpk:
    zeros = tuple(z for n in notches for z in n.zeros)
    poles = tuple(p for n in notches for p in n.poles)
    return Zpk(zeros, poles, float(np.prod([n.gain for n in notches])), notches[0].dt)


def _mpc(x: complex):
    return mp.mpc(x.real, x.imag)


def _residue(zpk: Zpk, i: int):
    """The residue of ``zpk`` at its simple pole ``i`` (mp)."""
    p = _mpc(zpk.poles[i])
    out = mp.mpc(zpk.gain)
    for zr in zpk.zeros:
        out *= p - _mpc(zr)
    for j, q in enumerate(zpk.poles):
        if j != i:
            out /= p - _mpc(q)
    return out


def _pair_numerator(r, p: complex) -> tuple[float, float]:
    """``(n1, n0)`` of the pair term with residue ``r`` at ``p`` (upper half plane)."""
    return float(2 * mp.re(r)), float(-2 * mp.re(r * mp.conj(_mpc(p))))


def _notched_pole_residue(part: PoleResidue, n: Zpk) -> PoleResidue:
    numerators = []
    for p, num in zip(part.poles, part.numerators):
        at = n.at_mp(_mpc(p))
        if p.imag == 0.0:
            numerators.append((float(mp.re(mp.mpf(float(num[0])) * at)),))
        else:
            pm = _mpc(p)
            r = (mp.mpf(float(num[0])) * pm + mp.mpf(float(num[1]))) / (pm - mp.conj(pm))
            numerators.append(_pair_numerator(r * at, p))
    return PoleResidue(float(mp.re(mp.mpf(part.direct) * mp.mpf(n.gain))), part.poles, tuple(numerators), part.dt)


def _notched_zpk(part: Zpk, n: Zpk) -> Zpk:
    """``N Z`` without the notch's poles: ``Z``'s own poles with residues times ``N(p)``, the direct
    term times ``N(inf)``, as one zpk again (numerator from its partial fractions, roots in mp)."""
    poles = part.poles
    if len(set(poles)) != len(poles):
        raise ValueError("a notch needs the block's poles simple")
    direct = mp.mpf(part.gain) if len(part.zeros) == len(poles) else mp.mpf(0)

    def times(poly, root):
        out = poly + [mp.mpc(0)]
        for k in range(1, len(out)):
            out[k] -= root * poly[k - 1]
        return out

    full = [mp.mpc(1)]
    for p in poles:
        full = times(full, _mpc(p))
    num = [direct * mp.mpf(n.gain) * c for c in full]      # coefficients, highest power first
    for i, p in enumerate(poles):
        r = _residue(part, i) * n.at_mp(_mpc(p))
        others = [mp.mpc(1)]
        for j, q in enumerate(poles):
            if j != i:
                others = times(others, _mpc(q))
        for k, c in enumerate(others):
            num[k + 1] += r * c
    real = [mp.re(c) for c in num]
    while real and abs(real[0]) <= mp.mpf(10) ** (-30) * max(abs(c) for c in real):
        real = real[1:]
    coefs = [float(c) for c in real]
    return Zpk.of(exact.roots(coefs), poles, coefs[0], part.dt)


def _chain_residues(chain: IntegratorChain, n: Zpk) -> tuple[float, ...]:
    """The Laurent coefficients at z = 1 of ``N(z) sum r_m / (z - 1)^m``: ``c_l = sum_{m >= l}
    r_m n_(m-l)`` with ``n_k`` the Taylor coefficients of N at 1."""
    m = len(chain.residues)
    residues = [_residue(n, j) for j in range(len(n.poles))]
    taylor = [n.at_mp(mp.mpc(1))]
    for k in range(1, m):
        taylor.append(mp.fsum(s * (-1) ** k / (1 - _mpc(q)) ** (k + 1) for s, q in zip(residues, n.poles)))
    return tuple(float(mp.re(mp.fsum(mp.mpf(float(chain.residues[mm - 1])) * taylor[mm - l]
                                     for mm in range(l, m + 1)))) for l in range(1, m + 1))


def apply_notches(block: DiscreteBlock, notches: tuple[Zpk, ...], field: str) -> DiscreteBlock:
    """``block`` times the product of ``notches``, re-expanded (module doc)."""
    if not notches:
        return block
    if block.prefilter:
        raise ValueError("a notch goes on a feedback block, not a prefiltered feed-forward")
    n = _product(notches)
    # a cascade of more than two poles takes the notch into its own sections: re-expanding it
    # would mean roots of its numerator, as ill-conditioned as the cascade form avoids (the DOB
    # term's 12 poles cluster near z = 0.95: 1e-8 off)
    # (and so does one with a repeated pole, as two identical lead sections have: no partial fractions)
    cascaded = [isinstance(b, Branch) and isinstance(b.part, Zpk) and
                (len(b.part.poles) > CASCADE_ABOVE or len(set(b.part.poles)) != len(b.part.poles))
                for b in block.branches]
    branches: list = []
    with mp.workdps(exact.DPS):
        for b, cascade in zip(block.branches, cascaded):
            try:
                if cascade:
                    branches.append(Branch(Zpk(b.part.zeros + n.zeros, b.part.poles + n.poles, b.part.gain * n.gain,
                                               b.part.dt)))
                elif isinstance(b, IntegratorChain):
                    branches.append(IntegratorChain(_chain_residues(b, n)))
                elif isinstance(b.part, PoleResidue):
                    branches.append(Branch(_notched_pole_residue(b.part, n)))
                else:
                    branches.append(Branch(_notched_zpk(b.part, n)))
            except ValueError as exc:
                raise DesignError(field, f"cannot apply the notches to {block.name}: {exc}") from None
        rest = [b for b, c in zip(block.branches, cascaded) if not c]
        if not rest:
            return dataclasses.replace(block, branches=tuple(branches))
        poles, numerators = [], []
        for j, q in enumerate(n.poles):
            if q.imag < 0.0:
                continue
            qm = _mpc(q)
            c = mp.fsum(b.at_mp(qm) for b in rest)
            r = _residue(n, j) * c
            if q.imag == 0.0:
                poles.append(complex(q.real, 0.0))
                numerators.append((float(mp.re(r)),))
            else:
                poles.append(q)
                numerators.append(_pair_numerator(r, q))
    branches.append(Branch(PoleResidue(0.0, tuple(poles), tuple(numerators), n.dt)))
    return dataclasses.replace(block, branches=tuple(branches))


def path_gain(path, delay: int, what: str) -> Callable[[float], tuple[float, str]]:
    """``|C P|`` of one path (block, plant) at w rad/s, in 40 digits, named ``what``: the measure an
    automatic notch is placed by (:func:`feedback_notches`)."""
    from .loops import path_response_exact
    return lambda w: (exact.cabs(path_response_exact(path, delay, float(w))), what)


def is_auto(drive, actuator: str) -> bool:
    from ..spec import AUTO_NOTCHES
    return drive.controller.notches[actuator] == AUTO_NOTCHES


def feedback_notches(drive, plant: ConditionedPlant, actuator: str, crossover_hz: float,
                     path_gain: Callable[[float], tuple[float, str]] | None = None) -> tuple[tuple[Zpk, ...], tuple[dict, ...]]:
    """The discrete notches of ``actuator``'s feedback (``controller.notches.<actuator>``; under
    ``"auto"`` placed for a loop crossing over at ``crossover_hz``), and what was chosen and why.

    ``path_gain`` (at w rad/s: a measure of the path designed without its automatic notches, in
    40 digits, and what it is; ``|C P|``, or for the PID's VCM path the larger of that and
    ``AUTO_LOOP_GAIN |Cv Pv| / |Cm Pm|``, the hand-off) keeps an automatic notch only where the
    measure reaches ``AUTO_LOOP_GAIN``: a mode the loop does not reach needs no notch and costs the
    ISR nothing.  With ``path_gain`` None (the first pass of a design) "auto" places none."""
    given = drive.controller.notches[actuator]
    if is_auto(drive, actuator) and path_gain is None:
        return (), ()
    if is_auto(drive, actuator):
        chosen = []
        for spec, why in auto_notches(plant, crossover_hz):
            gain, what = path_gain(2 * math.pi * spec.freq_hz)
            if decide(f"controller.notches.{actuator}: {what} at the {spec.freq_hz:.6g} Hz mode against "
                      f"{AUTO_LOOP_GAIN:g} (notch it or not)", f"controller.notches.{actuator}", gain, AUTO_LOOP_GAIN,
                      scale=max(gain, AUTO_LOOP_GAIN)):
                chosen.append((spec, f"{why}; without it {what} is {20 * math.log10(gain):.1f} dB there"))
        chosen = tuple(chosen)
    else:
        chosen = tuple((n, "configured") for n in given)
    zpks, info = [], []
    for spec, why in chosen:
        try:
            zpk = notch_zpk(spec, drive.sample_rate_hz)
        except ValueError as exc:
            raise DesignError(f"controller.notches.{actuator}", f"the notch at {spec.freq_hz:g} Hz: {exc}") from None
        zpks.append(zpk)
        info.append({"freq_hz": spec.freq_hz, "depth_db": spec.depth_db, "width_hz": spec.width_hz,
                     "measured_depth_db": 20 * math.log10(abs(notches_response_exact((zpk,), 2 * math.pi * spec.freq_hz))),
                     "why": why})
    return tuple(zpks), tuple(info)


def _alias(f: float, fs: float) -> float:
    f = math.fmod(f, fs)
    return fs - f if f > fs / 2 else f


def auto_notches(plant: ConditionedPlant, crossover_hz: float) -> tuple[tuple[NotchSpec, str], ...]:
    """One notch per lightly damped mode of ``plant`` between ``AUTO_ABOVE`` times
    ``crossover_hz`` and Nyquist (aliases folded in), each with the reason it was placed."""
    fs = plant.fs_hz
    out = []
    for p in plant.poles:
        if p.imag <= 0.0:
            continue
        w0 = abs(p)
        zeta = -p.real / w0
        f_mode = w0 / (2 * math.pi)
        f = _alias(f_mode, fs)
        if zeta >= AUTO_DAMPING or not AUTO_ABOVE * crossover_hz <= f < 0.45 * fs:
            continue
        peak_db = -20.0 * math.log10(2.0 * zeta) if zeta > 0 else -AUTO_DEPTH_DB[0]
        depth = min(max(-peak_db, AUTO_DEPTH_DB[0]), AUTO_DEPTH_DB[1])
        width = min(AUTO_WIDTH * 2.0 * zeta * f, 0.5 * f)
        width = float(max(width, 0.02 * f))
        where = (f"{f_mode:.4g} Hz" if abs(f - f_mode) <= 1e-9 * f_mode
                 else f"{f_mode:.4g} Hz, aliased to {f:.4g} Hz")
        out.append((NotchSpec(freq_hz=f, depth_db=depth, width_hz=width),
                    f"{plant.name} mode at {where}, damping {zeta:.3g} (peak {peak_db:.1f} dB), above "
                    f"{AUTO_ABOVE:g} x the {crossover_hz:.4g} Hz crossover"))
    return tuple(out)
