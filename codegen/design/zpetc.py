"""Stage 3, feed-forward: the zero-phase-error tracking inverse of each path (thesis ch. 3, Eq. 14-28).

In the dual loop (Eq. 50, 53) a feed-forward ``v_i`` injected at the input of
path ``i``'s controller reaches the spot through the path's closed loop

    G_i = L_i / (1 + L_v + L_m),      L_i = C_i z^-d P_i          (Eq. 14, 54-55)

(the actuator input is no place for it: there ``P_i S`` has the VCM DOB's
double zero at z = 1, which nothing can invert).

Numerics.  ``G_i`` is never put in zpk form: a closed loop of 30 states with
poles clustered near z = 1 has no well-conditioned zeros, and cancelling its
uncontrollable modes' poles against zeros by a tolerance picked another
design on another BLAS kernel (issue [1/4]).  Instead, in state space
throughout: the interconnection of both paths (one realisation, the states
of the two controllers and plants once each), balanced (two square-root
passes, :mod:`codegen.balance`: the uncontrollable and unobservable modes go,
and ``A^R`` of a balanced realisation does not grow), lifted to the
learning's rate (:mod:`codegen.design.lifting`), its zeros at z = 1 divided
out exactly (:func:`divide_dc_zeros`), balanced again and reduced.  Zeros are
computed only of the small model that is inverted.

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
``1 + L`` infinite at DC): their number is structural (the integrators of
the other path's controller less this path's own), and checked on the state
space.  They are not inverted but handed to the
frequency split (:mod:`codegen.design.learning`): the PZT's share ``1 - F``
of the correction has a double zero at z = 1 of its own, so the PZT path's
inverse is that of ``G_m / (z - 2 + z^-1)``.

Reduced order (``controller.zpetc.vcm_model_order``, ``pzt_model_order``):
the closed loops are of order 20 to 30 once minimal (plant, DOB, coprime
controller, delay), and their exact inverse costs the ISR some 30 sections.
With an order r the model inverted is the balanced residualisation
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
from dataclasses import dataclass

import numpy as np

from ..balance import RESOLVED, Balanced, balance
from ..errors import DesignError
from ..lti import Ss, Zpk, invariant_zeros
from ..numerics import decide, exact
from ..spec import ZpetcMethod, ZpetcSpec
from .blocks import IntegratorChain
from .loops import Path, block_ss, delayed_plant_ss

__all__ = ["PathLoop", "PathInverse", "closed_loops", "divide_dc_zeros", "invert_path", "split_zeros"]

#: Largest ``|G(1)|`` (relative to the size of its terms) taken as the structural zero it must be.
DC_ZERO_TOL = 1e-9

#: A direct term below this (relative to |C| |B|) is the zero it is by structure (a model that is not
#: a residualisation: the full loop); above it every zero of the model is finite.
DIRECT_TERM_TOL = 1e-9

#: Smallest Hankel singular value (relative to the largest) a reduced model may keep: the balancing
#: keeps only the states above ``codegen.balance.RESOLVED`` (1e-6), which double precision resolves.
ORDER_FLOOR = RESOLVED

#: The "full loop" (model order 0) keeps every state whose Hankel singular value is above
#: ``FULL_FLOOR`` of the largest and ``FULL_FLOOR_FACTOR`` times the Gramians' resolution floor
#: (``eps ||Wc|| ||Wo|| / sigma_1^2``: 2.5e-12 and 3.9e-12 on the shipped drive's lifted loops,
#: 9.1e-11 and 4.1e-11 on its 54 kHz loops).  Below that the singular values are not resolved (the
#: full-rate PZT loop's 22nd, 8.8e-11, moved from 5.1e-11 with a change of the design's last digits),
#: so which states are kept would not be a decision with margin.  The cuts fall between 1.65e-8 and
#: 1.5e-10 (VCM) and 7.7e-10 and 4.0e-11 (PZT) lifted, 6.1e-8 and 1.7e-9, 5.9e-8 and 9.8e-10 at
#: 54 kHz.  A cut at ``RESOLVED`` would move the inverse's zeros (two spurious unacceptable zeros on
#: the shipped VCM path); one at 1e-9 leaves the lifted PZT inverse 1.4e-9 of its peak off zero phase.
FULL_FLOOR = 1e-10
FULL_FLOOR_FACTOR = 100.0


@dataclass(frozen=True)
class PathLoop:
    """``G_i`` of one path as a (balanced) state space, and its zeros at z = 1 (by structure)."""

    actuator: str
    sys: Ss
    dc_zeros: int

    def at(self, z: np.ndarray) -> np.ndarray:
        return self.sys.at(z)


@dataclass(frozen=True)
class PathInverse:
    """One path's feed-forward inverse.

    ``closed_loop`` is ``G_i`` (at the learning's rate), ``dc_zeros`` its zeros at z = 1 left
    to the split (0 or 2), ``model`` what was inverted (``G' = G / (z - 2 + z^-1)^(dc_zeros /
    2)``, or its reduction), ``unacceptable`` the model's zeros not inverted (Eq. 17),
    ``causal`` the filter the ISR runs and ``preview`` the samples it is applied ahead of time.
    ``shaping`` is what the model's ``G' C z^P`` (:meth:`model_tracking`; at full order the
    loop's too, :meth:`tracking`) equals on the unit circle by construction (for the
    invariants): ``|B_u|^2 / B_u(1)^2`` for ZPETC.  ``reduction`` says what the model
    reduction kept and its error (None at full order); ``minimal_order`` is the loop's.
    """

    actuator: str
    method: ZpetcMethod
    closed_loop: PathLoop
    dc_zeros: int
    acceptable: tuple[complex, ...]
    unacceptable: tuple[complex, ...]
    causal: Zpk
    preview: int
    model: Zpk
    minimal_order: int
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
                "closed_loop_states": self.closed_loop.sys.n, "closed_loop_minimal_order": self.minimal_order,
                "model_order": len(self.model.poles), "reduction": self.reduction,
                "zeros_at_dc_left_to_the_split": self.dc_zeros,
                "model_poles": roots(self.model.poles), "model_zeros": roots(self.model.zeros),
                "unacceptable_zeros": roots(self.unacceptable), "acceptable_zeros": roots(self.acceptable)}


# --------------------------------------------------------------------------- the closed loops
def _ss(sys) -> tuple[np.ndarray, ...]:
    return tuple(np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))


def _integrators(block) -> int:
    return sum(len(b.residues) for b in block.branches if isinstance(b, IntegratorChain))


def closed_loops(vcm: Path, pzt: Path, delay: int) -> dict[str, PathLoop]:
    """``G_i = L_i / (1 + L_v + L_m)`` of each path (Eq. 54-55), one realisation for both.

    One interconnection carries both: path i's controller reads ``e + v_i`` with ``e = -y``,
    ``y`` the sum of both delayed plants' outputs; its states are each controller's and each
    plant's, once.  The loop is strictly proper (the computation delay), so ``D = 0``.  Each
    path's zeros at z = 1 are the other path's integrators less its own (``1 + L`` is infinite
    at DC as ``(z - 1)^-k``).
    """
    dt = 1.0 / vcm[0].fs_hz
    parts = []
    for block, plant in (vcm, pzt):
        import control as ct
        parts.append(_ss(ct.series(block_ss(block), delayed_plant_ss(plant, delay))))
    (av, bv, cv, dv), (am, bm, cm, dm) = parts
    if dv[0, 0] != 0.0 or dm[0, 0] != 0.0:
        raise AssertionError("a delayed path has a direct feedthrough")
    nv, nm = av.shape[0], am.shape[0]
    a = np.block([[av, np.zeros((nv, nm))], [np.zeros((nm, nv)), am]])
    b_all = np.vstack([bv, bm])
    c = np.hstack([cv, cm])
    a = a - np.outer(b_all[:, 0], c[0])        # elementwise: one rounded product per entry
    inputs = {"vcm": np.vstack([bv, np.zeros((nm, 1))]), "pzt": np.vstack([np.zeros((nv, 1)), bm])}
    ints = {"vcm": _integrators(vcm[0]), "pzt": _integrators(pzt[0])}
    other = {"vcm": "pzt", "pzt": "vcm"}
    # power-of-two (exact) state scaling: the plants' states in metres beside the controllers'
    scale = exact.power_of_two_scaling(a)
    a, c = a * scale[None, :] / scale[:, None], c * scale[None, :]
    return {name: PathLoop(name, Ss(a, b / scale[:, None], c, np.zeros((1, 1)), dt),
                           max(0, ints[other[name]] - ints[name])) for name, b in inputs.items()}


def divide_dc_zeros(sys: Ss, count: int, what: str) -> Ss:
    """``G z^m / (z - 1)^(2m)`` for ``count = 2m`` zeros of G at z = 1, exactly.

    For any ``G = (A, B, C, D)`` with its poles off z = 1 and ``M = (I - A)^-1``,
    ``(G(z) - G(1)) / (z - 1) = (A, -M B, C, 0)``: where ``G(1) = 0`` (checked, relative to
    the size of its terms) that is ``G / (z - 1)``, on the same A.  And ``z (A, B, C, 0) =
    (A, B, C A, C B)``.  The result is strictly proper like G with one more delay per pair:
    its D, a combination that is zero by structure, is set to 0.
    """
    a, b, c, d = sys.a, sys.b, sys.c, sys.d
    m = exact.inv(np.eye(sys.n) - a)
    for i in range(count):
        v = exact.matmul(m, b)
        value = float((d + exact.matmul(c, v))[0, 0])
        size = abs(float(d[0, 0])) + float(np.linalg.norm(c)) * float(np.linalg.norm(v))
        if not decide(f"{what}: zero {i + 1} of {count} at z = 1, |G(1)| against its terms' size",
                      "controller.zpetc", abs(value) / size, DC_ZERO_TOL, above=False):
            raise DesignError("controller.zpetc.method", f"{what}: the closed loop should have {count} zeros at "
                              f"z = 1 (its controllers' integrators) but zero {i + 1} is not there (|G(1)| = "
                              f"{abs(value) / size:.3g} of its terms)")
        b, d = -v, np.zeros((1, 1))
        if i % 2 == 1:           # a pair divided out: times z
            b, c, d = b, exact.matmul(c, a), np.zeros((1, 1))
    return Ss(a, b, c, d, sys.dt)


# --------------------------------------------------------------------------- the model
def _zpk(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, dc: float, dt: float, what: str) -> Zpk:
    """Poles, zeros and gain of a small model; the gain matches the DC gain ``dc`` exactly.

    A direct term that is not negligible (it is not where the model is a residualisation) makes
    every zero finite: the eigenvalues of ``A - B C / D``.  Otherwise the invariant zeros of the
    pencil, the infinite ones counted off (the relative degree).
    """
    size = float(np.linalg.norm(c)) * float(np.linalg.norm(b))
    biproper = decide(f"{what}: direct term against |C| |B|", "controller.zpetc", abs(float(d[0, 0])) / size,
                      DIRECT_TERM_TOL)
    # in 40 digits (codegen.numerics.exact): these roots are the inverse's sections
    zeros = exact.eigvals(a - np.outer(b[:, 0], c[0]) / d[0, 0]) if biproper else invariant_zeros(a, b, c, d)
    poles = exact.eigvals(a)
    shape = Zpk.of(zeros, poles, 1.0, dt).at_exact(1.0)
    return Zpk.of(zeros, poles, float(np.real(dc / shape)), dt)


def _model(g: Ss, order: int, field: str, what: str) -> tuple[Zpk, dict | None, Balanced]:
    """The model to invert: ``g`` balanced (minimal), whole or residualised to ``order`` states.

    An order is resolvable when its last Hankel singular value is above ``ORDER_FLOOR`` of the
    largest: the residualisation runs over those states only (module ``codegen.balance``,
    ``RESOLVED``).  The whole loop keeps its states down to ``FULL_FLOOR``.  Neither count rests
    on the Gramians' resolution floor (the minimal order to rounding, which moves with the
    rounding): both cuts are decisions with margin, recorded by :func:`codegen.balance.balance`.
    """
    whole = not order or order >= g.n
    bal = (balance(g.a, g.b, g.c, g.d, discrete=True, keep_above=FULL_FLOOR, floor_factor=FULL_FLOOR_FACTOR)
           if whole else balance(g.a, g.b, g.c, g.d, discrete=True, keep_above=RESOLVED))
    dc = g.dc_gain()
    if whole:
        return _zpk(bal.a, bal.b, bal.c, bal.d, dc, g.dt, what), None, bal
    rel = bal.hankel / bal.hankel[0]
    resolvable = int(np.sum(rel > ORDER_FLOOR))        # (for the message; the decision is the order's own)
    if order > len(rel) or not decide(f"{what}: Hankel singular value {order} (the model's last), relative to the "
                                      "largest, against the order floor", field, rel[order - 1], ORDER_FLOOR):
        raise DesignError(field, f"{order} is above the closed loop's resolvable order {resolvable} (its Hankel "
                          f"singular values above {ORDER_FLOOR:g} of the largest; {g.n} states): choose an order "
                          f"of at most {resolvable}, or at least {g.n} (or 0) to invert the full loop")
    a, b, c, d = bal.residualised(order)
    radius = float(np.max(np.abs(np.linalg.eigvals(a))))
    if not decide(f"{what}: reduced model's largest pole radius", field, radius, 1.0, above=False):
        raise DesignError(field, f"the reduced model of order {order} has a pole at |z| = {radius:.6f}; choose "
                          "another order")
    model = _zpk(a, b, c, d, dc, g.dt, what)
    grid = np.exp(1j * np.linspace(0.0, math.pi, 4001))
    full = g.at(grid)
    error, bound, peak = float(np.max(np.abs(full - model.at(grid)))), bal.bound(order), float(np.max(np.abs(full)))
    if not decide(f"{what}: reduction error against its bound 2 sum(discarded), of the peak gain", field,
                  (error - bound) / peak, BOUND_SLACK, above=False):
        raise DesignError(field, f"the reduced model of order {order} is {error:.3g} from the loop, more than its "
                          f"bound {bound:.3g}: its Hankel singular values are below what double precision "
                          "resolves; choose a lower order or 0")
    return model, {"resolvable_order": resolvable, "order": order,
                   "hankel_singular_values": [float(f"{v:.4g}") for v in bal.hankel[:order + 4]],
                   "error_bound": bound, "error_max": error, "peak_gain": peak}, bal


#: Slack on the reduction's error bound (relative to the peak gain): the DC match and the zpk add rounding.
BOUND_SLACK = 1e-6


def split_zeros(zeros, spec: ZpetcSpec, what: str = "zpetc") -> tuple[list[complex], list[complex]]:
    """Acceptable and unacceptable zeros (Eq. 17), conjugate pairs kept together."""
    acc, bad = [], []
    for i, z in enumerate(_ordered(zeros)):
        key = f"{what}: zero {i + 1} of {len(zeros)}"
        outside = decide(f"{key}, |z| against the unit circle", "controller.zpetc.method", abs(z), 1.0, scale=abs(z))
        oscillatory = (decide(f"{key}, |z| against oscillatory_zeros.radius",
                              "controller.zpetc.oscillatory_zeros.radius", abs(z), spec.oscillatory_radius,
                              scale=abs(z))
                       and decide(f"{key}, |arg z| against oscillatory_zeros.angle_deg",
                                  "controller.zpetc.oscillatory_zeros.angle_deg", abs(math.degrees(np.angle(z))),
                                  spec.oscillatory_angle_deg, scale=180.0))
        (bad if outside or oscillatory else acc).append(complex(z))
    return acc, bad


def _ordered(zeros) -> list[complex]:
    """Roots in a deterministic order: by magnitude, then the upper member of a pair first."""
    return sorted((complex(z) for z in zeros), key=lambda z: (abs(z), -z.imag, z.real))


# --------------------------------------------------------------------------- the inverse
def invert_path(actuator: str, loop: PathLoop, spec: ZpetcSpec, dc_zeros_allowed: int) -> PathInverse:
    """The causal part and preview of the chosen inverse of the path's closed loop.

    Raises
    ------
    DesignError
        For zeros at z = 1 beyond what the split removes, or a ZMETC of a
        zero on the unit circle.
    """
    what = f"zpetc {actuator} path"
    dc = loop.dc_zeros
    if dc not in (0, dc_zeros_allowed) or dc % 2:
        raise DesignError("controller.zpetc.method",
                          f"the {actuator} path's closed loop has {dc} zero(s) at z = 1, so its inverse has "
                          f"no DC gain; the VCM/PZT split removes exactly {dc_zeros_allowed} from this path")
    # Divided before any balancing: a balanced realisation reaches G's double zero at z = 1 by
    # cancellation, and its G(1) = 0 only to 1e-4 of the terms (measured), where the structure of
    # the interconnection's own realisation gives it to 1e-16.
    g = divide_dc_zeros(loop.sys, dc, what) if dc else loop.sys
    model, reduction, bal = _model(g, spec.model_order(actuator), f"controller.zpetc.{actuator}_model_order", what)
    zeros, poles = list(model.zeros), list(model.poles)
    acc, bad = split_zeros(zeros, spec, what)
    d = len(poles) - len(zeros)
    s = len(bad)
    if spec.method is ZpetcMethod.ZPETC:
        c_zeros, c_poles, preview = poles + [1 / x for x in bad], acc + [0j] * (d + 2 * s), d + s
    elif spec.method is ZpetcMethod.NPZ_IGNORE:
        c_zeros, c_poles, preview = poles, acc + [0j] * (d + s), d
    else:
        mirrored, kept = [], []
        for x in bad:
            if not decide(f"{what}: |{x.real:.4g}{x.imag:+.4g}j| against the unit circle (ZMETC mirrors it)",
                          "controller.zpetc.method", abs(abs(x) - 1.0), 1e-9, scale=abs(x)):
                raise DesignError("controller.zpetc.method", f"the {actuator} path has a zero on the unit circle "
                                  f"({x.real:.6g}{x.imag:+.6g}j): ZMETC would put a pole there; use zpetc")
            (mirrored if abs(x) > 1 else kept).append(x)
        c_zeros, c_poles, preview = poles, acc + [1 / complex(x).conjugate() for x in mirrored] + [0j] * (d + len(kept)), d
    # All three have G' C z^P = 1 at DC (Eq. 21): the gain is that, from G''s DC gain, which the
    # state space gives accurately (the model's zpk gain carries the error of a zero near infinity:
    # the VCM model's u = -4936, 1e-11 relative, from its small direct term).
    gain = 1.0 / (g.dc_gain() * Zpk.of(c_zeros, c_poles, 1.0, g.dt).at_exact(1.0).real)
    causal = Zpk.of(c_zeros, c_poles, gain, g.dt)
    return PathInverse(actuator=actuator, method=spec.method, closed_loop=loop, dc_zeros=dc,
                       acceptable=tuple(acc), unacceptable=tuple(bad), causal=causal, preview=preview,
                       model=model, minimal_order=bal.order, reduction=reduction)
