"""The PZT as a low-pass on the dual loop: the fine stage of a flat actuator.

Form
----
    C_m(s) = K w_l / (s + w_l) [s / (s + w_h)],   w_l = w_c / corner_ratio,  w_h = w_c / washout_ratio

Why a low-pass, not a lead
--------------------------
In the parallel structure the PZT sees ``P_m / (1 + C_v P_v)`` (the dual loop's return
difference is ``(1 + L_v)(1 + L_m / (1 + L_v))``, thesis Eq. 50): below the VCM's crossover
``1 / (1 + L_v)`` is small and turns the phase *up* (a double integrator's ``1 / L_v`` leads by up
to 180 deg), near it it peaks.  A flat actuator (unit DC gain, its first mode far above the
crossover: the IEEJ benchmark's PZT, 14.8 kHz) needs no phase lead at a dual crossover of a few
kHz; what the parallel loop needs is that the PZT's path fall *below* the VCM's before their
phases part by 180 deg.  A lead (or the baseline's lag network, whose gain below its corner is
``1 / a`` times the crossover's) keeps ``L_m`` flat and in phase with the reference while ``L_v``
sits near -180 deg: where the two meet they cancel and the dual loop crosses 0 dB below the VCM
alone (measured on the HDD example: unstable, |z| = 1.001).  The low-pass rolls ``L_m`` off at
-20 dB/decade above ``w_l`` with -90 deg of phase: the two paths meet about 90 deg apart, and the
crossover's phase margin is ``90 deg - (delay + ZOH + plant phase)``, about 70 deg at 2 kHz and
50.4 kHz, a result, checked against the floors, not a target.

No integrator: the VCM keeps the DC load (Eq. 51).  Below ``w_l`` the low-pass is flat at about
``corner_ratio`` times its crossover gain, with phase 0,
and there it meets a VCM loop whose phase has crossed -180 deg with gain to spare (a rigid body
under a DOB: four integrations at DC); the flat PZT gain subtracts from ``L_v``.  A low corner ratio
keeps it small: on the HDD example ``corner_ratio = 10`` left a gain-reduction margin of 2.3 dB at a
1 kHz crossover (and at 2 kHz, with a washout at crossover / 30, an unstable dual loop with 0 dB
dips at 85-93 Hz); ``corner_ratio = 2`` 11 dB.  The washout
``s / (s + w_h)`` (``washout_ratio``, 0 for none) takes the PZT out of that band altogether; it is
offered, not derived: on the HDD example at ``w_h`` = crossover / 10 it put a 0 dB dip at 88 Hz
(34 deg), where ``L_m`` falls through ``L_v``'s magnitude with its phase turned by the washout's lead.

Tuning rule
-----------
``K`` is the one positive gain at which the *dual* loop crosses 0 dB at ``w_c``:
``|L_v(w_c) + K b| = 1`` with ``b`` the unit-gain low-pass, notches, computation delay and ZOH
plant at ``w_c``, a quadratic in ``K``; ``b`` is taken on the discrete (Tustin) block itself,
which is linear in ``K``, so the target holds exactly.
"""
from __future__ import annotations

import math

from ..discretize import discretize_block
from ..errors import DesignError
from ..lti import Zpk
from ..numerics import exact
from ..plant import ConditionedPlant
from ..spec import Discretization, LagLoopSpec
from .blocks import ControllerBlock, DiscreteBlock

__all__ = ["tune_lag"]


def _block(name: str, loop: LagLoopSpec, gain: float, clamp: float) -> ControllerBlock:
    wc = 2 * math.pi * loop.crossover_hz
    wl = wc / loop.corner_ratio
    wh = wc / loop.washout_ratio if loop.washout_ratio else None
    rest = Zpk.of([], [-wl], gain * wl) if wh is None else Zpk.of([0.0], [-wl, -wh], gain * wl)
    return ControllerBlock(name=name, kind="lag", input="error", output="pzt", integrator=0.0,
                           rest=rest, method=Discretization.TUSTIN, prewarp_hz=loop.crossover_hz, clamp=clamp,
                           params={"series": {"gain": gain, "corner_hz": wl / (2 * math.pi),
                                              "washout_hz": wh / (2 * math.pi) if wh else None,
                                              "crossover_hz": loop.crossover_hz}})


def tune_lag(name: str, loop: LagLoopSpec, plant: ConditionedPlant, delay: int, clamp: float,
             other: complex, series: complex, field_prefix: str) -> DiscreteBlock:
    """The discrete low-pass whose dual loop crosses 0 dB at ``loop.crossover_hz``.

    ``other`` is the VCM path ``C_v P_v z^-d`` at the crossover, ``series`` the notches' response
    there (the block is multiplied by them).
    """
    fs = plant.fs_hz
    wc = 2 * math.pi * loop.crossover_hz
    unit = discretize_block(_block(name, loop, 1.0, clamp), fs)
    b = (unit.response_exact(wc) * plant.dresponse_exact(wc) * exact.exp_complex(-1j * wc * delay / fs)
         * complex(series))
    p = (other * b.conjugate()).real
    bb = exact.cabs(b) ** 2
    disc = p * p - bb * (exact.cabs(other) ** 2 - 1.0)
    gain = (-p + math.sqrt(disc)) / bb if disc >= 0.0 else float("nan")
    if not gain > 0.0:
        raise DesignError(f"{field_prefix}.crossover_hz",
                          f"no PZT gain puts the dual loop's 0 dB crossing at {loop.crossover_hz:g} Hz: the VCM "
                          f"path alone has |L_v| = {exact.cabs(other):.3g} there, and adding the PZT's low-pass "
                          f"only {'raises' if p >= 0 else 'cannot lower'} it; move the crossover above the VCM's")
    assert abs(exact.cabs(other + gain * b) - 1.0) < 1e-9      # the quadratic's root
    return discretize_block(_block(name, loop, gain, clamp), fs)
