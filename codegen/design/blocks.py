"""Controller blocks, continuous (as designed) and discrete (as the ISR runs them).

A block maps one ISR signal to another (an actuator command, or a sum that
feeds further blocks).  Its transfer function is kept split as
``integrator / s + rest(s)`` (continuous) or
``sum_m r_m / (z - 1)^m + rest(z)`` (discrete), where ``rest`` is stable.
The split is exact and made analytically by the designer, not found
numerically: poles at exactly z = 1 are what let the fixed-point stage give
the integrators exact, clamped accumulators, while everything in ``rest``
has a finite l1 norm and gets worst-case scaling.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Union

import control as ct
import numpy as np

from ..lti import PoleResidue, Zpk, zpk_ss
from ..spec import ACTUATORS, Discretization

__all__ = ["ControllerBlock", "DiscreteBlock", "Rest", "add_constant", "split_integrator", "join_integrator"]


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


Rest = Union[Zpk, PoleResidue]


@dataclass(frozen=True)
class DiscreteBlock:
    """A block as the ISR runs it: ``sum_m integrators[m-1] / (z - 1)^m + rest(z)``.

    ``rest`` is stable: a :class:`Zpk` (realised as a cascade of sections) or
    a :class:`PoleResidue` (realised as parallel sections).  ``input`` and
    ``output`` name ISR signals: ``error``/``reference``, an actuator, or an
    intermediate sum (see :class:`codegen.design.Design`).  ``method`` is how
    it was discretised (None: designed in discrete time).
    """

    name: str
    kind: str
    input: str
    output: str
    fs_hz: float
    integrators: tuple[float, ...]
    rest: Rest
    clamp: float
    method: Discretization | None

    @property
    def input_domain(self) -> str:
        """Full scale the input is normalised to: the ADC's for error/reference/sums."""
        return "adc"

    @property
    def output_domain(self) -> str:
        return self.output if self.output in ACTUATORS else "adc"

    def response(self, w: np.ndarray) -> np.ndarray:
        w = np.asarray(w, dtype=float)
        z = np.exp(1j * w / self.fs_hz)
        out = self.rest.at(z)
        for m, r in enumerate(self.integrators, start=1):
            out = out + r / (z - 1.0) ** m
        return out

    def ss(self) -> ct.StateSpace:
        """A well-conditioned state space: the integrator chain in parallel with ``rest``."""
        t = 1.0 / self.fs_hz
        rest = zpk_ss(self.rest) if isinstance(self.rest, Zpk) else self.rest.ss()
        k = len(self.integrators)
        if k == 0:
            return rest
        # x_m[n+1] = x_m[n] + x_{m+1}[n] (x_{k+1} = input): x_m = u / (z - 1)^(k - m + 1)
        a = np.eye(k) + np.diag(np.ones(k - 1), 1)
        b = np.zeros((k, 1))
        b[-1, 0] = 1.0
        c = np.array([[self.integrators[k - m] for m in range(1, k + 1)]])
        return ct.parallel(ct.ss(a, b, c, [[0.0]], dt=t), rest)

    def total(self) -> Zpk:
        """The whole transfer function as one zpk (for reports, not for realisation)."""
        if isinstance(self.rest, Zpk) and len(self.integrators) <= 1:
            return join_integrator(self.integrators[0] if self.integrators else 0.0, self.rest, pole=1.0)
        sys = self.ss()
        poles = np.concatenate([np.ones(len(self.integrators)), _rest_poles(self.rest)])
        zeros = np.asarray(sys.zeros(), dtype=complex)
        probe = np.exp(0.731j)
        shape = Zpk.of(zeros, poles, 1.0, 1.0 / self.fs_hz).at(np.array([probe]))[0]
        gain = np.real(self.response(np.array([0.731 * self.fs_hz]))[0] / shape)
        return Zpk.of(zeros, poles, gain, 1.0 / self.fs_hz)


def _rest_poles(rest: Rest) -> np.ndarray:
    return rest.p if isinstance(rest, Zpk) else rest.all_poles()


def _poly(roots: tuple[complex, ...]) -> np.ndarray:
    return np.real_if_close(np.poly(np.array(roots, dtype=complex))) if roots else np.array([1.0])


def add_constant(zpk: Zpk, constant: float) -> Zpk:
    """``zpk + constant`` as a zpk (low-order polynomial arithmetic)."""
    if constant == 0.0:
        return zpk
    num = zpk.gain * _poly(zpk.zeros)
    den = _poly(zpk.poles)
    num = np.polyadd(num, constant * den)
    num = np.trim_zeros(np.real(num), "f")
    return Zpk.of(np.roots(num), zpk.poles, num[0] / den[0], zpk.dt)


def join_integrator(residue: float, rest: Zpk, pole: float) -> Zpk:
    """``residue / (x - pole) + rest`` as one zpk."""
    if residue == 0.0:
        return rest
    num = rest.gain * _poly(rest.zeros)
    den = _poly(rest.poles)
    total_num = np.polyadd(np.polymul(num, [1.0, -pole]), residue * den)
    total_num = np.trim_zeros(np.real(total_num), "f")
    return Zpk.of(np.roots(total_num), rest.poles + (complex(pole),), total_num[0], rest.dt)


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
    return residue, Zpk.of(np.roots(quotient), poles, quotient[0], total.dt)
