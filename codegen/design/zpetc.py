"""Stage 3, feed-forward: the zero-phase-error tracking inverse of each path (thesis ch. 3, Eq. 14-28).

In the dual loop (Eq. 50, 53) a feed-forward ``v_i`` injected at the input of
path ``i``'s controller reaches the spot through the path's closed loop

    G_i = L_i / (1 + L_v + L_m),      L_i = C_i z^-d P_i          (Eq. 14, 54-55)

(the actuator input is no place for it: there ``P_i S`` has the VCM DOB's
double zero at z = 1, which nothing can invert).  ``G_i`` is assembled as a
state space with python-control; its poles are the closed-loop eigenvalues,
its zeros the invariant zeros of the scaled pencil (:func:`codegen.lti.invariant_zeros`),
and pole-zero pairs that the interconnection leaves (the plant's and the
controller's own modes, uncontrollable from ``v_i``) cancel.  The zpk is then
checked against the state space on a frequency grid.

Writing ``G = k prod(z - a) prod(z - u) / prod(z - p)`` with the acceptable
zeros ``a`` (inside the unit circle and not oscillatory) and the unacceptable
``u`` (on or outside it, or ``|u| >= radius`` and ``|arg u| >= angle``: the
zeros near -1 that an inverse would turn into lightly damped poles), ``d``
the relative degree and ``s`` the number of ``u`` (Eq. 17), Tomizuka's
inverse, as the causal filter this module returns, is

    C(z) = prod(z - p) prod(1 - u z) / (k B_u(1)^2 prod(z - a) z^(d + 2s))

with ``B_u(1) = prod(1 - u)``.  ``C`` is biproper and stable; applied ``P =
d + s`` samples *ahead* (the preview), ``G C z^P = prod (1 - u z^-1)(1 - u z)
/ B_u(1)^2``: real and non-negative on the unit circle (zero phase, Eq. 25),
1 at DC and ``|B_u|^2 / B_u(1)^2`` in magnitude (Eq. 21-22).  The thesis
writes Eq. 19 in powers of z^-1 with ``B_u^*`` the reversed polynomial; the
two forms are the same filter.

Two rivals, for comparison (``controller.zpetc.method``): *NPZ-ignore*
drops ``B_u`` from the inverse (``G C z^d = B_u(z^-1) / B_u(1)``, preview
``d``: unit DC gain, a phase error) and *ZMETC* inverts the mirrored zeros
``1 / conj(u)`` (``G C z^d`` an all-pass of unit gain: no magnitude error, a
phase error).

A zero exactly at z = 1 makes ``B_u(1) = 0``: no inverse of that path has a
DC gain.  The PZT path always has two (the VCM's two DOB integrators make
``1 + L`` infinite at DC).  They are not inverted but handed to the
frequency split (:mod:`codegen.design.learning`): the PZT's share ``1 - F``
of the correction has a double zero at z = 1 of its own, so the PZT path's
inverse is that of ``G_m / (z - 2 + z^-1)``.

Reduced order (``controller.zpetc.vcm_model_order``, ``pzt_model_order``):
the closed loops are of order 25 to 30 (plant, DOB, coprime controller,
delay), and their exact inverse costs the ISR some 30 sections.  With an
order r the model inverted is the balanced residualisation
(:mod:`codegen.balance`) of ``G'`` to r states: its DC gain is ``G'``'s
exactly, its error within ``2 sum(discarded Hankel singular values)``
(both reported).  Residualisation
gives the model a direct term, so its relative degree, and with it the
preview ``d + s``, can be smaller than the full loop's.  Eq. 21-25 hold
exactly for the model; on the full loop ``G C z^P`` is 1 at DC and departs
from the model's shaping by what the reduction left, which the learning's
convergence check (made on the full loop, :mod:`codegen.design.learning`)
bounds and the memory absorbs.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import control as ct
import numpy as np

from ..balance import balance
from ..errors import DesignError
from ..lti import Zpk, cancel_common, invariant_zeros, zpk_matching, zpk_ss
from ..spec import ZpetcMethod, ZpetcSpec
from .loops import Path, paths_ss

__all__ = ["PathInverse", "closed_loop_paths", "invert_path", "reduce_model", "split_zeros", "zpk_of_ss"]

#: Relative distances at which a closed-loop pole and zero are taken to cancel (the best fit is kept).
CANCEL_TOLS = (1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4)

#: Largest relative mismatch accepted between the zpk and the state space of a closed loop.
ZPK_CHECK_TOL = 1e-4


@dataclass(frozen=True)
class PathInverse:
    """One path's feed-forward inverse.

    ``closed_loop`` is ``G_i`` (zpk), ``dc_zeros`` the zeros at z = 1 left to
    the split (0 or 2), ``model`` what was inverted (``G' = G / (z - 2 +
    z^-1)^(dc_zeros / 2)``, or its reduction), ``unacceptable`` the model's
    zeros not inverted (Eq. 17), ``causal`` the filter the ISR runs and
    ``preview`` the samples it is applied ahead of time.  ``shaping`` is what
    the model's ``G' C z^P`` (:meth:`model_tracking`; at full order the loop's
    too, :meth:`tracking`) equals on the unit circle by construction (for the
    invariants): ``|B_u|^2 / B_u(1)^2`` for ZPETC.  ``reduction`` says what the
    model reduction kept and its error (None at full order).
    """

    actuator: str
    method: ZpetcMethod
    closed_loop: Zpk
    zpk_error: float
    dc_zeros: int
    acceptable: tuple[complex, ...]
    unacceptable: tuple[complex, ...]
    causal: Zpk
    preview: int
    model: Zpk
    reduction: dict | None = None

    def tracking(self, z: np.ndarray) -> np.ndarray:
        """``G' C z^P`` on ``z`` with the full closed loop, ``G' = G / (z - 2 + z^-1)^(dc_zeros / 2)``."""
        z = np.asarray(z, dtype=complex)
        g = self.closed_loop.at(z) / ((z - 2.0 + 1.0 / z) ** (self.dc_zeros // 2))
        return g * self.causal.at(z) * z ** self.preview

    def model_tracking(self, z: np.ndarray) -> np.ndarray:
        """``G' C z^P`` with the model the inverse was computed from (:meth:`shaping` exactly)."""
        z = np.asarray(z, dtype=complex)
        return self.model.at(z) * self.causal.at(z) * z ** self.preview

    def shaping(self, z: np.ndarray) -> np.ndarray:
        """What :meth:`model_tracking` equals by construction (Eq. 21-22 for ZPETC)."""
        z = np.asarray(z, dtype=complex)
        u = np.array(self.unacceptable, dtype=complex)
        if self.method is ZpetcMethod.ZPETC:
            bu = np.prod(1 - u[:, None] / z[None, :], axis=0) if len(u) else np.ones_like(z)
            return np.abs(bu) ** 2 / abs(np.prod(1 - u)) ** 2
        if self.method is ZpetcMethod.NPZ_IGNORE:
            bu = np.prod(1 - u[:, None] / z[None, :], axis=0) if len(u) else np.ones_like(z)
            return bu / np.real(np.prod(1 - u))
        out = np.ones_like(z)
        for r in u:
            m = 1 / np.conj(r) if abs(r) > 1 else None
            if m is None:
                out = out * (1 - r / z) / (1 - r)
            else:
                out = out * ((z - r) / (z - m)) * ((1 - m) / (1 - r))
        return out

    def as_json(self) -> dict:
        roots = lambda v: [[float(np.real(x)), float(np.imag(x))] for x in v]   # noqa: E731
        return {"method": self.method.value, "preview_steps": self.preview,
                "closed_loop_order": len(self.closed_loop.poles),
                "model_order": len(self.model.poles), "reduction": self.reduction,
                "closed_loop_zpk_error": self.zpk_error,
                "closed_loop_zeros": roots(self.closed_loop.zeros),
                "zeros_at_dc_left_to_the_split": self.dc_zeros,
                "unacceptable_zeros": roots(self.unacceptable), "acceptable_zeros": roots(self.acceptable)}


def zpk_of_ss(sys: ct.StateSpace, dt: float, name: str) -> tuple[Zpk, float]:
    """The zpk of a SISO closed loop and its largest relative error against the state space.

    Eigenvalues and invariant zeros of a 30-state loop with clusters near
    z = 1 carry errors of order 1e-8 to 1e-6, so an uncontrollable mode's pole
    and zero do not coincide exactly.  Each cancellation tolerance in
    :data:`CANCEL_TOLS` is tried and the zpk that best matches the state
    space on a log grid (1e-4 rad to Nyquist) is kept.
    """
    a, b, c, d = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    eig, zer = np.linalg.eigvals(a), invariant_zeros(a, b, c, d)
    grid = np.exp(1j * np.geomspace(1e-4, math.pi * 0.999, 300))
    want = np.array([complex(np.asarray(sys(x)).ravel()[0]) for x in grid])
    probe = np.exp(0.0123j)
    ref = complex(np.asarray(sys(probe)).ravel()[0])
    best = None
    for tol in CANCEL_TOLS:
        poles, zeros = cancel_common(eig, zer, tol)
        zpk = zpk_matching(zeros, poles, ref, probe, dt)
        err = float(np.max(np.abs(zpk.at(grid) - want) / np.abs(want)))
        if best is None or err < best[1]:
            best = (zpk, err)
    assert best is not None
    if best[1] > ZPK_CHECK_TOL:
        raise DesignError("controller.zpetc", f"the {name} path's closed loop has no accurate zpk form "
                          f"(relative error {best[1]:.2e}): its zeros are too ill-conditioned to invert")
    return best


def closed_loop_paths(vcm: Path, pzt: Path, delay: int) -> dict[str, tuple[Zpk, float]]:
    """``G_i = L_i / (1 + L_v + L_m)`` of each path, as zpk, with its relative error (Eq. 54-55)."""
    dt = 1.0 / vcm[0].fs_hz
    lv, lm = paths_ss([vcm], delay), paths_ss([pzt], delay)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sens = ct.feedback(ct.ss([], [], [], [[1.0]], dt=dt), ct.parallel(lv, lm))
        return {name: zpk_of_ss(ct.series(sens, li), dt, name) for name, li in (("vcm", lv), ("pzt", lm))}


#: Slack on the reduction's error bound: the DC match and the zpk of the reduced model add rounding.
BOUND_SLACK = 1e-6


def reduce_model(g: Zpk, order: int, field: str) -> tuple[Zpk, dict]:
    """The balanced residualisation of ``g`` (stable) to ``order`` states.

    The DC gain is kept exactly; the report gives the Hankel singular values,
    the bound ``2 sum(discarded)`` on ``max |g - g_r|`` over the unit circle and
    that error as measured on a grid (both absolute, beside ``g``'s peak gain).

    Raises
    ------
    DesignError
        Naming ``field``: an order not below the loop's minimal order (but
        below its number of poles: the caller inverts those whole), a
        reduced model that is not stable, or one whose error breaks its bound
        (the singular values there are below what double precision resolves).
    """
    sys = zpk_ss(g)
    bal = balance(sys.A, sys.B, sys.C, sys.D, discrete=True)
    minimal = bal.a.shape[0]
    if order >= minimal:
        raise DesignError(field, f"{order} is not below the closed loop's minimal order {minimal} (of "
                          f"{len(g.poles)} poles): choose an order below {minimal}, or at least {len(g.poles)} "
                          "(or 0) to invert the full loop")
    a, b, c, d = bal.residualised(order)
    poles = np.linalg.eigvals(a)
    if np.max(np.abs(poles)) >= 1.0 - 1e-9:
        raise DesignError(field, f"the reduced model of order {order} has a pole at |z| = "
                          f"{np.max(np.abs(poles)):.6f}; choose another order")
    # Residualisation keeps the DC gain in exact arithmetic; (I - A22) has poles near z = 1 in it,
    # so the gain is matched to g's at DC (a correction of ~3e-8 on the shipped drive).
    probe = 1.0 + 0j
    model = zpk_matching(invariant_zeros(a, b, c, d), poles, complex(g.at(np.array([probe]))[0]), probe, g.dt)
    grid = np.exp(1j * np.linspace(0.0, math.pi, 4001))
    full = g.at(grid)
    error, bound, peak = float(np.max(np.abs(full - model.at(grid)))), bal.bound(order), float(np.max(np.abs(full)))
    if error > bound + BOUND_SLACK * peak:
        raise DesignError(field, f"the reduced model of order {order} is {error:.3g} from the loop, more than its "
                          f"bound {bound:.3g}: its Hankel singular values are below what double precision "
                          "resolves; choose a lower order or 0")
    return model, {"full_order": len(g.poles), "order": len(model.poles),
                   "hankel_singular_values": [float(f"{v:.4g}") for v in bal.hankel[:order + 4]],
                   "error_bound": bound, "error_max": error, "peak_gain": peak}


def split_zeros(zeros, spec: ZpetcSpec) -> tuple[list[complex], list[complex]]:
    """Acceptable and unacceptable zeros (Eq. 17), conjugate pairs kept together."""
    acc, bad = [], []
    for z in zeros:
        oscillatory = abs(z) >= spec.oscillatory_radius and abs(math.degrees(np.angle(z))) >= spec.oscillatory_angle_deg
        (bad if abs(z) >= 1.0 - 1e-12 or oscillatory else acc).append(complex(z))
    return acc, bad


def invert_path(actuator: str, g: Zpk, spec: ZpetcSpec, dc_zeros_allowed: int, zpk_error: float = 0.0) -> PathInverse:
    """The causal part and preview of the chosen inverse of ``g``.

    Raises
    ------
    DesignError
        For zeros at z = 1 beyond what the split removes, or a ZMETC of a
        zero on the unit circle.
    """
    zeros = list(g.zeros)
    dc = [i for i, z in enumerate(zeros) if abs(z - 1.0) <= 1e-6]
    if len(dc) not in (0, dc_zeros_allowed) or len(dc) % 2:
        raise DesignError("controller.zpetc.method",
                          f"the {actuator} path's closed loop has {len(dc)} zero(s) at z = 1, so its inverse has "
                          f"no DC gain; the VCM/PZT split removes exactly {dc_zeros_allowed} from this path")
    for i in reversed(dc):
        zeros.pop(i)
    # G' = G / (z - 2 + z^-1)^(m): m zeros at the origin, relative degree + m.
    m = len(dc) // 2
    model = Zpk.of(zeros + [0j] * m, g.poles, g.gain, g.dt)
    reduction = None
    order = spec.model_order(actuator)
    if order and order < len(model.poles):       # a loop of that order or less is inverted whole
        model, reduction = reduce_model(model, order, f"controller.zpetc.{actuator}_model_order")
    zeros, poles, gain_g = list(model.zeros), list(model.poles), model.gain
    acc, bad = split_zeros(zeros, spec)
    d = len(poles) - len(zeros)
    u = np.array(bad, dtype=complex)
    bu1 = float(np.real(np.prod(1 - u))) if len(u) else 1.0
    if abs(bu1) < 1e-9:
        raise DesignError("controller.zpetc.method", f"the {actuator} path has an unacceptable zero at z = 1")
    s = len(bad)
    if spec.method is ZpetcMethod.ZPETC:
        c_zeros = poles + [1 / x for x in bad]
        c_poles = acc + [0j] * (d + 2 * s)
        gain = float(np.real(np.prod(-u))) / (gain_g * bu1 ** 2) if s else 1.0 / gain_g
        preview = d + s
    elif spec.method is ZpetcMethod.NPZ_IGNORE:
        c_zeros, c_poles = poles, acc + [0j] * (d + s)
        gain, preview = 1.0 / (gain_g * bu1), d
    else:
        mirrored, kept = [], []
        for x in bad:
            if abs(abs(x) - 1.0) <= 1e-9:
                raise DesignError("controller.zpetc.method", f"the {actuator} path has a zero on the unit circle "
                                  f"({x.real:.6g}{x.imag:+.6g}j): ZMETC would put a pole there; use zpetc")
            (mirrored if abs(x) > 1 else kept).append(x)
        mir = [1 / np.conj(x) for x in mirrored]
        c_zeros, c_poles = poles, acc + mir + [0j] * (d + len(kept))
        mm = np.array(mir, dtype=complex)
        gain = float(np.real(np.prod(1 - mm))) / (gain_g * bu1) if s else 1.0 / gain_g
        preview = d
    causal = Zpk.of(c_zeros, c_poles, gain, g.dt)
    return PathInverse(actuator=actuator, method=spec.method, closed_loop=g, zpk_error=zpk_error, dc_zeros=len(dc),
                       acceptable=tuple(acc), unacceptable=tuple(bad), causal=causal, preview=preview,
                       model=model, reduction=reduction)
