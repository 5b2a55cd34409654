"""Two-degree-of-freedom reference response (thesis §2.4).

The thesis sets ``G_ry = N R`` with the feed-forward ``C2 = D R + C1 (N R - 1)``
(u = C1 (r - y) + C2 r).  servogen chooses ``R = R_m / N_mp``: the reference
model R_m(s) = w^n / (s + w)^n of the config, times the inverse of N's
invertible factor, so the reference response is

    G_ry = N R = N_r R_m                 (delay and sampling zeros, then the model)

and not the state-feedback dynamics of N.  C2 is never built as one block: it
contains C1's integrators, which would have to cancel exactly.  Substituting
it, ``u = C1 (r - y) + C2 r = C1 (e + (N R - 1) r) + D R r``, so the ISR runs

* ``model``: ``N R - 1 = N_r R_m - 1`` on the reference, added to the focus
  error (the feedback then acts on the model-following error r_m - y);
* ``ff``: ``D R = R_m N_r / P`` on the reference, into the VCM;

both stable.  ``D R`` is the minimum-phase part of the plant inverse, so its
zeros are the plant's poles and its poles are N's zeros inside the unit circle.
"""
from __future__ import annotations

import math

import numpy as np

from ..lti import Zpk, cancel_at_zero
from ..numerics import exact
from ..plant import ConditionedPlant
from ..spec import ReferenceModelSpec
from .coprime import Coprime

__all__ = ["reference_model", "model_error_block", "feedforward_block"]


def reference_model(spec: ReferenceModelSpec, dt: float) -> Zpk:
    """R_m(z) = ((1 - p) z / (z - p))^n, p = exp(-w T): the poles of w^n/(s + w)^n, DC gain 1."""
    p = math.exp(-2 * math.pi * spec.bandwidth_hz * dt)
    return Zpk.of([0.0] * spec.order, [p] * spec.order, (1.0 - p) ** spec.order, dt)


def model_error_block(cp: Coprime, rm: Zpk) -> Zpk:
    """N_r R_m - 1, in zpk form, with its zero at exactly z = 1.

    ``N_r(1) R_m(1) = 1``, so the numerator has the factor (1 - z^-1); it is
    divided out exactly and the zero put back as 1.0.  The fixed-point stage
    keeps it in a first-order section with coefficients g (1, -1), so a
    constant reference adds nothing to the feedback input, in fixed point as
    in float (the DOB integrators downstream would integrate any offset).
    """
    dt = rm.dt
    n = len(rm.poles)
    p = rm.poles[0].real
    # In x = z^-1: N_r(x) (1 - p)^n / (1 - p x)^n - 1 = [ (1-p)^n N_r(x) - (1 - p x)^n ] / (1 - p x)^n
    den = np.array([1.0])
    for _ in range(n):
        den = exact.polymul(den, [1.0, -p])
    num = np.zeros(max(len(den), len(cp.nr)))
    num[: len(cp.nr)] += (1.0 - p) ** n * cp.nr
    num[: len(den)] -= den
    length = len(num)
    quotient = np.array([math.fsum(num[:i + 1]) for i in range(len(num) - 1)])   # num = (1 - x) quotient
    if abs(math.fsum(num)) > 1e-12 * np.max(np.abs(num)):
        raise ArithmeticError("N_r R_m - 1 has no zero at z = 1")
    lead = np.flatnonzero(np.abs(quotient) > 1e-15 * np.max(np.abs(quotient)))[0]
    zeros = np.concatenate([[1.0], exact.roots(quotient[lead:])])
    poles = np.concatenate([[p] * n, np.zeros(length - 1 - n)])
    return Zpk.of(zeros, poles, quotient[lead], dt)


def feedforward_block(cp: Coprime, rm: Zpk, plant: ConditionedPlant, delay: int) -> Zpk:
    """D R = R_m N_r / P: zeros at the plant's poles, poles at N's inside zeros (and z = 0).

    The gain is fixed by the DC condition D R (1) = 1 / P(1) (G_ry(1) = 1); for a rigid body
    (P(1) infinite, D R has zeros at z = 1) by ``D R = R_m N_r / P`` at a quarter of the reference
    model's bandwidth, on the delayed ZOH plant, in 40 digits.
    """
    dt = rm.dt
    plant_poles = plant.poles
    n_plant = len(plant_poles)
    inside = np.array(cp.zeros_inside, dtype=complex)
    zeros = np.concatenate([[exact.exp_complex(p * dt) for p in plant_poles], rm.z])
    poles = np.concatenate([inside, np.zeros(n_plant - len(inside)), rm.p])
    # R_m's zeros at z = 0 against the poles at z = 0, cancelled by count (exact): the shipped
    # drive's D R has 6 states, not 8
    zeros, poles = (np.array(v, dtype=complex) for v in cancel_at_zero(list(zeros), list(poles)))
    shape = Zpk.of(zeros, poles, 1.0, dt)
    if not plant.rigid_body:
        gain = 1.0 / (plant.dc_gain * shape.at_exact(1.0).real)
        return Zpk.of(zeros, poles, gain, dt)
    w = 0.25 * -exact.log(rm.poles[0].real) / dt         # rad/s: a quarter of the model's bandwidth
    z = exact.exp_complex(1j * w * dt)
    p_delayed = plant.dresponse_exact(w) * exact.exp_complex(-1j * w * delay * dt)
    wanted = rm.at_exact(z) * cp.nr_at_exact(z) / p_delayed
    return Zpk.of(zeros, poles, (wanted / shape.at_exact(z)).real, dt)
