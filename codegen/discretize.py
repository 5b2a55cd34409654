"""Stage 4: continuous controller blocks -> discrete blocks, per-block method.

* Tustin, prewarped: s = K (z - 1)/(z + 1), K = wp / tan(wp T / 2), so the
  discrete response equals the continuous one exactly at wp.  Mapped in zpk
  form with ``scipy.signal.bilinear_zpk``.
* ZOH: step-invariant; ``python-control``'s ``sample_system`` on a
  section-by-section state space.  The integrator maps exactly:
  r/s -> r T/(z - 1).
* Matched pole-zero: poles and finite zeros map by z = exp(sT), zeros at
  infinity go to z = -1 (Franklin & Powell), and the gain is matched at the
  prewarp frequency (a controller with an integrator has no finite DC gain
  to match).

The integrator / rest split of :mod:`codegen.design.blocks` is kept exact
through every method, so the discrete integrator pole is exactly z = 1.
"""
from __future__ import annotations

import math

import control as ct
import numpy as np
import scipy.signal as ss

from .design.blocks import Branch, ControllerBlock, IntegratorChain, DiscreteBlock, add_constant, join_integrator, split_integrator
from .lti import Zpk, invariant_zeros, zpk_ss
from .spec import Discretization

__all__ = ["discretize_block", "tustin_constant"]


def tustin_constant(prewarp_hz: float, fs_hz: float) -> float:
    """K in s = K (z - 1)/(z + 1); equals 2 fs as the prewarp frequency goes to 0."""
    wp = 2 * math.pi * prewarp_hz
    return wp / math.tan(wp / (2 * fs_hz))


def discretize_block(block: ControllerBlock, fs_hz: float) -> DiscreteBlock:
    """Discretise one controller block with its configured method."""
    t = 1.0 / fs_hz
    method = block.method
    if method is Discretization.TUSTIN:
        k = tustin_constant(block.prewarp_hz, fs_hz)
        z, p, g = ss.bilinear_zpk(block.rest.z, block.rest.p, block.rest.gain, fs=k / 2)
        rest = Zpk.of(z, p, g, t)
        # r/s = r (z + 1)/(K (z - 1)) = r/K + (2 r / K)/(z - 1)
        integrator = 2 * block.integrator / k
        rest = add_constant(rest, block.integrator / k)
    elif method is Discretization.ZOH:
        integrator = block.integrator * t
        rest = _zoh(block.rest, t)
    else:
        total = join_integrator(block.integrator, block.rest, pole=0.0)
        matched = _matched(total, t, 2 * math.pi * block.prewarp_hz)
        integrator, rest = split_integrator(matched, pole=1.0) if block.integrator else (0.0, matched)
    branches: tuple = (Branch(rest),)
    if integrator:
        branches = (IntegratorChain((float(integrator),)),) + branches
    return DiscreteBlock(name=block.name, kind=block.kind, input=block.input, output=block.output,
                         fs_hz=fs_hz, branches=branches, clamp=block.clamp, method=method, params=block.params)


def _zoh(rest: Zpk, t: float) -> Zpk:
    if not rest.poles:
        return Zpk.of([], [], rest.gain, t)
    sysd = ct.sample_system(zpk_ss(rest), t, method="zoh")
    a, b, c, d = (np.asarray(m, dtype=float) for m in (sysd.A, sysd.B, sysd.C, sysd.D))
    poles = np.exp(rest.p * t)
    zeros = invariant_zeros(a, b, c, d)  # |eig(a)| <= 1: only b and c need scaling
    dc = float((d + c @ np.linalg.solve(np.eye(a.shape[0]) - a, b))[0, 0])
    shape = Zpk.of(zeros, poles, 1.0, t).at(np.array([1.0]))[0]
    return Zpk.of(zeros, poles, dc / np.real(shape), t)


def _matched(total: Zpk, t: float, w_match: float) -> Zpk:
    poles = np.exp(total.p * t)
    zeros = np.concatenate([np.exp(total.z * t), -np.ones(len(total.poles) - len(total.zeros))])
    shape = Zpk.of(zeros, poles, 1.0, t)
    target = abs(total.response(np.array([w_match]))[0])
    got = abs(shape.response(np.array([w_match]))[0])
    sign = np.sign(np.real(total.gain)) or 1.0
    return Zpk.of(zeros, poles, sign * target / got, t)
