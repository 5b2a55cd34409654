"""The PID baseline: series PI x lead form, tuned by loop shaping.

Form
----
    C(s) = K (1 + wi/s) (1 + s/wz) / (1 + s/wp),   wz = wc/sqrt(a), wp = wc sqrt(a)

This is the parallel PID ``kp + ki/s + kd s/(1 + s/wp)`` written in factors:
the PI corner ``wi = wc / integrator_ratio`` and a lead (or, for ``a < 1``,
lag) network whose extreme phase sits at the crossover ``wc``.

Tuning rule (loop shaping to a crossover with a phase-margin floor)
-------------------------------------------------------------------
The loop must pass through ``L(e^{j wc T}) = 1 at -180 deg + PM`` exactly,
where L is the *discrete* loop (controller, ``z^-d`` computation delay and ZOH
plant).  That fixes the complex value the controller must have at ``wc``:

    C_req = (target - L_other(wc)) / (P_zoh(wc) e^{-j wc d T})

with ``L_other = 0`` for the VCM loop and ``L_other = Cv Pv`` for the PZT,
whose targets apply to the dual loop ``Cv Pv + Cm Pm`` (thesis Eq. 50).  The
lead angle is ``arg C_req - arg PI(wc)``, ``a = (1 + sin phi)/(1 - sin phi)``
and ``K = |C_req| / |PI(wc) lead(wc)|``.  Tustin prewarped at ``wc`` keeps
the discrete response equal to the continuous one at ``wc``, so the target is
met exactly; for other methods the target is corrected by fixed-point
iteration until it is met to 1e-12.  The margins at every other crossover
are then checked against the floors by :mod:`codegen.design.dualstage`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..discretize import discretize_block
from ..errors import DesignError
from ..numerics import decide, exact
from ..lti import Zpk
from ..plant import ConditionedPlant
from ..spec import PidLoopSpec
from .blocks import ControllerBlock

__all__ = ["PidParameters", "pid_block", "tune_pid"]


@dataclass(frozen=True)
class PidParameters:
    """Series-form parameters, SI units (gain in actuator units per metre)."""

    gain: float
    wi: float
    wz: float
    wp: float
    lead_deg: float
    sections: int = 1

    def parallel_form(self) -> dict | None:
        """kp, ki, kd, derivative filter pole: C = kp + ki/s + kd s/(1 + s/wp) (one section only)."""
        if self.sections != 1:
            return None
        k, wi, wz, wp = self.gain, self.wi, self.wz, self.wp
        # K(1 + wi/s)(1 + s/wz)/(1 + s/wp) = ki/s + kp + kd s/(1 + s/wp)
        ki = k * wi
        kp = k * (1.0 + wi / wz - wi / wp)
        kd = k * (1.0 / wz - 1.0 / wp) * (1.0 - wi / wp)
        return {"kp": kp, "ki": ki, "kd": kd, "derivative_pole_hz": wp / (2 * math.pi)}


def pid_block(name: str, actuator: str, params: PidParameters, loop: PidLoopSpec,
              clamp: float) -> ControllerBlock:
    """The continuous block, split exactly as ``K wi / s + rest(s)``.

    rest(s) = K (wp/wz) (s + wz + wi (1 - wz/wp)) / (s + wp)
    """
    k, wi, wz, wp = params.gain, params.wi, params.wz, params.wp
    if params.sections == 1:
        rest = Zpk.of([-(wz + wi * (1.0 - wz / wp))], [-wp], k * wp / wz)
    else:
        # C = K (s + wi) (1 + s/wz)^n / (s (1 + s/wp)^n): rest = C - K wi / s
        #   = K [(s + wi) (1 + s/wz)^n - wi (1 + s/wp)^n] / s / (1 + s/wp)^n, the bracket's
        #   constant term cancelling exactly (its coefficients in fsum products, roots in 40 digits)
        n = params.sections
        top, bottom = np.array([1.0]), np.array([1.0])
        for _ in range(n):
            top, bottom = exact.polymul(top, [1.0 / wz, 1.0]), exact.polymul(bottom, [1.0 / wp, 1.0])
        bracket = np.polysub(exact.polymul([1.0, wi], top), wi * bottom)[:-1]     # / s
        bracket = np.trim_zeros(bracket, "f")
        rest = Zpk.of(exact.roots(bracket), [-wp] * n, k * bracket[0] * wp ** n)
    return ControllerBlock(name=name, kind="pid", input="error", output=actuator,
                           integrator=k * wi, rest=rest, method=loop.discretization,
                           prewarp_hz=loop.prewarp_hz, clamp=clamp,
                           params={"series": {"gain": k, "integrator_corner_hz": wi / (2 * math.pi),
                                              "lead_zero_hz": wz / (2 * math.pi),
                                              "lead_pole_hz": wp / (2 * math.pi),
                                              "lead_deg": params.lead_deg, "lead_sections": params.sections},
                                   "parallel": params.parallel_form()})


def _params_for(value: complex, wc: float, loop: PidLoopSpec, field: str) -> PidParameters:
    """Closed-form parameters giving C(j wc) = value."""
    beta = loop.integrator_ratio
    wi = wc / beta if beta else 0.0
    pi_at = 1.0 - 1j * (wi / wc)
    lead = math.degrees(math.remainder(exact.atan2(value.imag, value.real) - exact.atan2(pi_at.imag, pi_at.real),
                                       2 * math.pi))
    if not decide(f"{field}: lead/lag angle against max_phase_deg", field.rsplit(".", 1)[0] + ".max_phase_deg",
                  abs(lead), loop.max_phase_deg * loop.lead_sections, scale=180.0, above=False):
        raise DesignError(field, f"reaching {loop.phase_margin_deg:g} deg of phase margin at "
                          f"{loop.crossover_hz:g} Hz needs {lead:+.1f} deg from the lead/lag network, "
                          f"beyond max_phase_deg = {loop.max_phase_deg:g}"
                          + (f" x {loop.lead_sections} sections" if loop.lead_sections > 1 else
                             " (lead_sections = 2 shares it between two sections)")
                          + "; move the crossover or lower the phase margin")
    n = loop.lead_sections
    s = exact.sin(math.radians(lead / n))
    a = (1.0 + s) / (1.0 - s)
    wz, wp = wc / math.sqrt(a), wc * math.sqrt(a)
    lead_at = ((1 + 1j * wc / wz) / (1 + 1j * wc / wp)) ** n
    gain = exact.cabs(value) / exact.cabs(pi_at * lead_at)
    return PidParameters(gain=gain, wi=wi, wz=wz, wp=wp, lead_deg=lead, sections=n)


def tune_pid(actuator: str, loop: PidLoopSpec, plant: ConditionedPlant, delay: int,
             clamp: float, other: Callable[[np.ndarray], np.ndarray] | None = None,
             field_prefix: str | None = None, series: complex = 1.0) -> ControllerBlock:
    """Tune one PID so the discrete loop crosses 0 dB at the target with the target phase.

    Parameters
    ----------
    actuator : {"vcm", "pzt"}
    loop : PidLoopSpec
        Crossover, phase margin and structure.
    plant : ConditionedPlant
        The actuator's plant (ZOH reference is used).
    delay : int
        Computation delay in samples.
    clamp : float
        Anti-windup limit of the integrator, actuator units.
    other : callable, optional
        Response of the loop that runs in parallel (``Cv Pv`` when tuning the
        PZT), added before matching the target.
    field_prefix : str, optional
        Config path of ``loop``, for messages (default ``controller.pid.<actuator>``).
    series : complex
        What the block will be multiplied by, at the crossover (its notches,
        :func:`codegen.design.notch.notches_response_exact`): the tuning sees it.

    Raises
    ------
    DesignError
        When the lead/lag network would need more phase than allowed.
    """
    field = f"{field_prefix or f'controller.pid.{actuator}'}.phase_margin_deg"
    wc = 2 * math.pi * loop.crossover_hz
    w = np.array([wc])
    fs = plant.fs_hz
    h = plant.dresponse_exact(wc) * exact.exp_complex(-1j * wc * delay / fs) * complex(series)
    target = exact.exp_complex(1j * math.radians(-180.0 + loop.phase_margin_deg))
    if other is not None:
        target = target - other(w)[0]
    required = target / h
    guess = required
    for _ in range(60):
        params = _params_for(guess, wc, loop, field)
        block = pid_block(f"{actuator}_pid", actuator, params, loop, clamp)
        got = discretize_block(block, fs).response_exact(wc)
        ratio = required / got
        if exact.cabs(ratio - 1.0) < 1e-12:
            return block
        guess = guess * ratio
    raise DesignError(field, f"the {loop.discretization.value} discretisation does not converge to the "
                      f"crossover target at {loop.crossover_hz:g} Hz; use tustin")
