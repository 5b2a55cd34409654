"""A production line's drives: the swept parameters, their seeded draws, and each variant's plants.

Every parameter is a factor on a nominal physical value (``[sweep]``, :class:`~codegen.spec.Spread`):

* ``<a>_spring``: the dominant mode's spring constant ``Ks`` (the lowest-frequency complex pole
  pair ``M s^2 + D s + Ks``, or the VCM's ``robustness.dominant_mode_hz``): ``w0^2`` scales by
  the factor and ``D / M`` stays, as in the robust sweep of thesis Eq. 8 (``codegen.design.robust``).
  A rigid body has no spring: there the factor scales its gain (force constant / mass).
* ``<a>_mode<i>_freq`` / ``<a>_mode<i>_damping``: mode ``i``'s natural frequency and damping
  ratio, each mode its own draw (modes numbered from the lowest frequency; a real pole is a mode
  with a frequency only).  Frequency scaling is a change of stiffness: the zpk gain (mass and
  coupling) stays, so the DC gain moves by ``1 / freq^2`` per pair, as ``[robustness] cases`` do.
* ``<a>_gain``: the whole actuator gain.  ``sensor_gain``: the focus-error sensor's gain
  (the error the ADC sees is ``sensor_gain * (target - position)``).  ``delay``: the computation
  delay, drawn among ``[sweep] delays``.

Zeros stay where they are: the swept physics is the modes'.  Draws are a Latin hypercube
(``scipy.stats.qmc.LatinHypercube``) or plain uniform draws, from ``numpy.random.default_rng(seed)``,
mapped through each spread's inverse CDF; variant ``i`` is row ``i`` whatever the worker count.
Each variant's plants are conditioned and discretised by :func:`codegen.plant.condition` with the
40-digit ZOH, so a variant's reference plant is the same to the last bit on every machine.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc, truncnorm

from ..design.robust import dominant_mode
from ..plant import ConditionedPlant, condition
from ..spec import ACTUATORS, DriveSpec, PerActuator, PlantSpec, Spread, ZpkModel

__all__ = ["Parameter", "Variant", "parameters", "draw", "variant_plants"]


@dataclass(frozen=True)
class Parameter:
    """One swept factor: ``name`` (a table column), its spread, and what it moves."""

    name: str
    spread: Spread
    actuator: str | None = None     #: None: the sensor gain or the delay
    kind: str = ""                  #: "spring", "freq", "damping", "gain", "sensor_gain", "delay"
    mode: int | None = None         #: index into :func:`_modes` for "freq" / "damping"


@dataclass(frozen=True)
class Variant:
    """Variant ``index``: its factors (one per :func:`parameters` entry, in order) and delay."""

    index: int
    factors: tuple[float, ...]
    delay: int | None = None        #: None: the drive's


def _modes(plant: ConditionedPlant) -> list[complex]:
    """The plant's moving modes, lowest first: the upper pole of each complex pair, and each real
    pole off s = 0."""
    poles = [complex(p) for p in plant.poles if p != 0 and p.imag >= 0]
    return sorted(poles, key=lambda p: (abs(p), p.imag))


def _dominant(drive: DriveSpec, actuator: str, plant: ConditionedPlant) -> complex | None:
    if plant.rigid_body or not any(p.imag > 0 for p in plant.poles):
        return None
    hint = None
    robust = drive.controller.robust
    if actuator == "vcm" and robust is not None:
        hint = robust.robustness.dominant_mode_hz
    return dominant_mode(plant, hint)


def parameters(drive: DriveSpec, plants: PerActuator[ConditionedPlant]) -> tuple[Parameter, ...]:
    """Every swept factor of the drive, in table order (a fixed spread is kept, at 1)."""
    spec = drive.sweep
    out: list[Parameter] = []
    for a in ACTUATORS:
        spread = spec.vcm if a == "vcm" else spec.pzt
        out.append(Parameter(f"{a}_spring", spread.spring, a, "spring"))
        for i, p in enumerate(_modes(plants[a])):
            out.append(Parameter(f"{a}_mode{i + 1}_freq", spread.freq, a, "freq", i))
            if p.imag > 0:
                out.append(Parameter(f"{a}_mode{i + 1}_damping", spread.damping, a, "damping", i))
        out.append(Parameter(f"{a}_gain", spread.gain, a, "gain"))
    out.append(Parameter("sensor_gain", spec.sensor_gain, None, "sensor_gain"))
    return tuple(out)


def _factor(spread: Spread, u: np.ndarray) -> np.ndarray:
    if spread.kind == "uniform":
        return spread.lo + u * (spread.hi - spread.lo)
    a, b = (spread.lo - spread.mean) / spread.sigma, (spread.hi - spread.mean) / spread.sigma
    return truncnorm.ppf(u, a, b, loc=spread.mean, scale=spread.sigma)


def draw(drive: DriveSpec, params: tuple[Parameter, ...], count: int, seed: int) -> list[Variant]:
    """``count`` variants from ``seed`` (module doc): one unit-cube dimension per varying parameter,
    and one for the delay when ``[sweep] delays`` lists several."""
    spec = drive.sweep
    varying = [i for i, p in enumerate(params) if p.spread.varies]
    dims = len(varying) + (1 if len(spec.delays) > 1 else 0)
    rng = np.random.default_rng(seed)
    if dims == 0:
        unit = np.zeros((count, 0))
    elif spec.method == "lhs":
        unit = qmc.LatinHypercube(d=dims, seed=rng).random(count)
    else:
        unit = rng.random((count, dims))
    factors = np.ones((count, len(params)))
    for col, i in enumerate(varying):
        factors[:, i] = _factor(params[i].spread, unit[:, col])
    if len(spec.delays) > 1:
        pick = np.minimum((unit[:, -1] * len(spec.delays)).astype(int), len(spec.delays) - 1)
        delays = [spec.delays[k] for k in pick]
    else:
        delays = [spec.delays[0] if spec.delays else None] * count
    return [Variant(i, tuple(float(x) for x in factors[i]), delays[i]) for i in range(count)]


def _moved(p: complex, w_scale: float, zeta_scale: float) -> list[complex]:
    """A mode's poles with its frequency and damping ratio scaled (a pair, or one real pole)."""
    if p.imag == 0.0:
        return [complex(p.real * w_scale, 0.0)]
    w = abs(p)
    zeta = -p.real / w
    w, zeta = w * w_scale, zeta * zeta_scale
    if zeta < 1.0:
        top = complex(-zeta * w, w * math.sqrt(1.0 - zeta * zeta))
        return [top, top.conjugate()]
    root = w * math.sqrt(zeta * zeta - 1.0)     # damped past critical: two real poles
    return [complex(-zeta * w + root, 0.0), complex(-zeta * w - root, 0.0)]


def _plant(drive: DriveSpec, actuator: str, nominal: ConditionedPlant, params: tuple[Parameter, ...],
           factors: tuple[float, ...]) -> ConditionedPlant:
    spec: PlantSpec = drive.plants[actuator]
    mine = {(p.kind, p.mode): f for p, f in zip(params, factors) if p.actuator == actuator}
    if all(f == 1.0 for f in mine.values()):
        return nominal
    dominant = _dominant(drive, actuator, nominal)
    spring = mine.get(("spring", None), 1.0)
    gain = nominal.gain * mine.get(("gain", None), 1.0) * (spring if nominal.rigid_body else 1.0)
    poles: list[complex] = [0j] * nominal.rigid_body
    for i, p in enumerate(_modes(nominal)):
        w_scale, zeta_scale = mine.get(("freq", i), 1.0), mine.get(("damping", i), 1.0)
        if dominant is not None and abs(p - dominant) <= 1e-12 * abs(p):
            # Ks s: w0^2 -> s w0^2 with D / M (= 2 zeta w0) kept, so zeta -> zeta / sqrt(s)
            w_scale *= math.sqrt(spring)
            zeta_scale /= math.sqrt(spring)
        poles.extend(_moved(p, w_scale, zeta_scale))
    unit = spec.output_unit_m
    model = ZpkModel(tuple(complex(z) for z in nominal.zeros), tuple(poles), gain / unit)
    return condition(PlantSpec(spec.name, model, unit, spec.input_unit), drive.sample_rate_hz)


def variant_plants(drive: DriveSpec, nominal: PerActuator[ConditionedPlant], params: tuple[Parameter, ...],
                   variant: Variant) -> PerActuator[ConditionedPlant]:
    """The variant's two plants (the nominal ones where nothing of theirs moves)."""
    return PerActuator(*(_plant(drive, a, nominal[a], params, variant.factors) for a in ACTUATORS))


def sensor_gain(params: tuple[Parameter, ...], variant: Variant) -> float:
    return next(f for p, f in zip(params, variant.factors) if p.kind == "sensor_gain")
