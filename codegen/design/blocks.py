"""Controller blocks, continuous (as designed) and discrete (as the ISR runs them).

A block maps one ISR signal to another (an actuator command, or a sum that
feeds further blocks).  A continuous block is kept split as
``integrator / s + rest(s)``; a discrete block is a sum of stable *branches*
and an integrator chain ``sum_m r_m / (z - 1)^m`` fed by the block's input.
The split is exact and made by the designer (analytically, or by a
block-diagonalising similarity transform), not by fitting: poles at exactly
z = 1 are what let the fixed-point stage give the integrators exact, clamped
accumulators driven by exact codes, while every stable part has a finite l1
norm and gets worst-case scaling.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Union

import control as ct
import mpmath as mp
import numpy as np

from ..lti import PoleResidue, Zpk, cancel_common, invariant_zeros, zpk_matching, zpk_ss
from ..numerics import exact
from ..spec import ACTUATORS, Discretization

__all__ = ["ControllerBlock", "DiscreteBlock", "Branch", "IntegratorChain", "Part", "part_ss", "add_constant",
           "split_integrator", "join_integrator"]


@dataclass(frozen=True)
class ControllerBlock:
    """A continuous controller block, in SI units (input m, output actuator units).

    Attributes
    ----------
    name : str
        Block name, also the C name stem (``<prefix>_<name>_...``).
    kind : str
        What designed it (``"pid"``...).
    input, output : str
        ISR signal read (``"error"``) and actuator driven (``"vcm"``/``"pzt"``).
    integrator : float
        Residue ``r`` of the term ``r / s``; 0 for none.
    rest : Zpk
        The stable remainder (continuous).
    method : Discretization
        How the block is discretised.
    prewarp_hz : float
        Tustin prewarp and matched-gain frequency.
    clamp : float
        Anti-windup: the integrator's output is held within +-clamp (output units).
    params : dict
        Designer's parameters, for the report (Kp, corner frequencies...).
    """

    name: str
    kind: str
    input: str
    output: str
    integrator: float
    rest: Zpk
    method: Discretization
    prewarp_hz: float
    clamp: float
    params: dict

    def response(self, w: np.ndarray) -> np.ndarray:
        w = np.asarray(w, dtype=float)
        out = self.rest.response(w)
        if self.integrator:
            out = out + self.integrator / (1j * w)
        return out


Part = Union[Zpk, PoleResidue]


def part_ss(part: Part) -> ct.StateSpace:
    return zpk_ss(part) if isinstance(part, Zpk) else part.ss()


@dataclass(frozen=True)
class Branch:
    """A stable part: a :class:`Zpk` (realised as a cascade of sections) or a
    :class:`PoleResidue` (parallel sections)."""

    part: Part

    def at(self, z: np.ndarray) -> np.ndarray:
        return self.part.at(np.asarray(z, dtype=complex))

    def at_mp(self, z):
        return self.part.at_mp(z)

    def ss(self, dt: float) -> ct.StateSpace:
        return part_ss(self.part)

    def poles(self) -> np.ndarray:
        return self.part.p if isinstance(self.part, Zpk) else self.part.all_poles()


@dataclass(frozen=True)
class IntegratorChain:
    """``sum_m residues[m-1] / (z - 1)^m``, fed by the block's input.

    Realised as nested accumulators driven by the exact input codes,
    ``I_m[n] = clamp(I_m[n-1] + r_m x[n-1] + I_{m+1}[n-1])``, so nothing is
    rounded before it is integrated (a rounding error integrated k times would
    drift as n^k).
    """

    residues: tuple[float, ...]

    def at(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=complex)
        return sum((r / (z - 1.0) ** m for m, r in enumerate(self.residues, start=1)),
                   np.zeros(z.shape, dtype=complex))

    def at_mp(self, z):
        return mp.fsum(mp.mpf(float(r)) / (z - 1) ** m for m, r in enumerate(self.residues, start=1))

    def ss(self, dt: float) -> ct.StateSpace:
        k = len(self.residues)
        # x_m[n+1] = x_m[n] + x_{m+1}[n] (x_{k+1} = input): x_m = u / (z - 1)^(k - m + 1)
        a = np.eye(k) + np.diag(np.ones(k - 1), 1)
        b = np.zeros((k, 1))
        b[-1, 0] = 1.0
        c = np.array([[self.residues[k - m] for m in range(1, k + 1)]])
        return ct.ss(a, b, c, [[0.0]], dt=dt)

    def poles(self) -> np.ndarray:
        return np.ones(len(self.residues))


@dataclass(frozen=True)
class DiscreteBlock:
    """A block as the ISR runs it: the sum of its branches.

    ``input`` and ``output`` name ISR signals: ``error``/``reference``, an
    actuator, or an intermediate sum (see :class:`codegen.design.Controller`).
    ``method`` is how it was discretised (None: designed in discrete time).
    ``prefilter`` is an FIR, ``sum_j taps[j] z^-j``, applied to the input
    before the branches (the ZPETC's band split: a long FIR whose zeros
    would be ill-conditioned as sections); :meth:`at` includes it,
    :meth:`ss` and :meth:`total` describe the branches only.
    """

    name: str
    kind: str
    input: str
    output: str
    fs_hz: float
    branches: tuple[Branch | IntegratorChain, ...]
    clamp: float
    method: Discretization | None
    params: dict = field(default_factory=dict, compare=False)
    prefilter: tuple[float, ...] = ()
    #: a block at fs / R whose output a full-rate signal takes (the 2DOF at the learning's rate,
    #: codegen.design.lowrate_twodof): the phase at which its last section computes; the ISR reads
    #: it interpolated (README contract item 8).  None: a full-rate block, or one the learning reads.
    read_phase: int | None = None

    @property
    def input_domain(self) -> str:
        """Full scale the input is normalised to: the ADC's for error/reference/sums."""
        return "adc"

    @property
    def output_domain(self) -> str:
        return self.output if self.output in ACTUATORS else "adc"

    @property
    def integrators(self) -> int:
        return sum(len(b.residues) for b in self.branches if isinstance(b, IntegratorChain))

    def at(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=complex)
        out = self.branches_at(z)
        if self.prefilter:
            out = out * sum((c * z ** -j for j, c in enumerate(self.prefilter)), np.zeros(z.shape, dtype=complex))
        return out

    def branches_at(self, z: np.ndarray) -> np.ndarray:
        """The branches alone (without the prefilter), as :meth:`ss` and :meth:`total` describe them."""
        z = np.asarray(z, dtype=complex)
        return sum((b.at(z) for b in self.branches), np.zeros(z.shape, dtype=complex))

    def response(self, w: np.ndarray) -> np.ndarray:
        return self.at(np.exp(1j * np.asarray(w, dtype=float) / self.fs_hz))

    def response_exact(self, w: float) -> complex:
        """:meth:`response` at one frequency in 40 digits, rounded once: what a design is tuned on
        (the same on every machine; numpy's complex arithmetic and exp are not)."""
        with mp.workdps(exact.DPS):
            z = mp.exp(mp.mpc(0, float(w) / self.fs_hz))
            out = mp.fsum(b.at_mp(z) for b in self.branches)
            if self.prefilter:
                out *= mp.fsum(mp.mpf(float(c)) * z ** -j for j, c in enumerate(self.prefilter))
            return complex(out)

    def ss(self) -> ct.StateSpace:
        t = 1.0 / self.fs_hz
        systems = [b.ss(t) for b in self.branches]
        total = systems[0]
        for sys in systems[1:]:
            total = ct.parallel(total, sys)
        return total

    def total(self) -> Zpk:
        """The whole transfer function as one zpk (for reports, not for realisation;
        without the prefilter).  A single zpk branch is returned as it is.

        Poles are the branches' own; zeros are the invariant zeros of the
        parallel state space; roots common to both (the z^-1 of a folded
        delay against the z of an accumulator) cancel.
        """
        dt = 1.0 / self.fs_hz
        if len(self.branches) == 1 and isinstance(self.branches[0], Branch) and isinstance(self.branches[0].part, Zpk):
            return self.branches[0].part
        sys = self.ss()
        poles, zeros = cancel_common(np.concatenate([b.poles() for b in self.branches]),
                                     invariant_zeros(*(np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))),
                                     1e-8)
        probe = np.exp(0.731j)
        return zpk_matching(zeros, poles, self.branches_at(np.array([probe]))[0], probe, dt)


def _poly(roots: tuple[complex, ...]) -> np.ndarray:
    return exact.poly(roots) if roots else np.array([1.0])


def add_constant(zpk: Zpk, constant: float) -> Zpk:
    """``zpk + constant`` as a zpk (low-order polynomial arithmetic)."""
    if constant == 0.0:
        return zpk
    num = zpk.gain * _poly(zpk.zeros)
    den = _poly(zpk.poles)
    num = np.polyadd(num, constant * den)
    num = np.trim_zeros(np.real(num), "f")
    return Zpk.of(exact.roots(num), zpk.poles, num[0] / den[0], zpk.dt)


def join_integrator(residue: float, rest: Zpk, pole: float) -> Zpk:
    """``residue / (x - pole) + rest`` as one zpk."""
    if residue == 0.0:
        return rest
    num = rest.gain * _poly(rest.zeros)
    den = _poly(rest.poles)
    total_num = np.polyadd(exact.polymul(num, [1.0, -pole]), residue * den)
    total_num = np.trim_zeros(np.real(total_num), "f")
    return Zpk.of(exact.roots(total_num), rest.poles + (complex(pole),), total_num[0], rest.dt)


def split_integrator(total: Zpk, pole: float) -> tuple[float, Zpk]:
    """Split a zpk with one simple pole at ``pole`` into ``r / (x - pole) + rest``."""
    poles = list(total.poles)
    idx = int(np.argmin([abs(p - pole) for p in poles]))
    if abs(poles[idx] - pole) > 1e-12 * max(1.0, abs(pole)):
        return 0.0, total
    poles.pop(idx)
    others = np.array(poles, dtype=complex)
    residue = float(np.real(total.gain * np.prod(pole - total.z) / np.prod(pole - others)))
    num = np.polysub(total.gain * _poly(total.zeros), residue * _poly(tuple(poles)))
    quotient, remainder = np.polydiv(np.real(num), [1.0, -pole])
    scale = np.max(np.abs(num)) if len(num) else 1.0
    if np.max(np.abs(remainder)) > 1e-9 * scale:
        raise ArithmeticError("integrator split left a remainder: the pole is not simple")
    quotient = np.trim_zeros(quotient, "f")
    if len(quotient) == 0:
        return residue, Zpk.of([], poles, 0.0, total.dt)
    return residue, Zpk.of(exact.roots(quotient), poles, quotient[0], total.dt)
