"""The pipeline, top to bottom.  Each stage is a function of frozen values.

    config.load        TOML           -> DriveSpec
    plant.condition    PlantSpec      -> ConditionedPlant     (per actuator)
    design             DriveSpec      -> Design               (continuous + discrete blocks, margins)
    realize            Design         -> Network              (float ops, normalised units)
    quantize           Network        -> FixedNetwork         (Q formats, integer coefficients, proof)
    numerics           Build          -> Numerics             (the design redone on ulp-perturbed plants:
                                                               coefficient sensitivity, decision margins)
    lower              FixedNetwork   -> IsrProgram           (the one description of the ISR)
    render             IsrProgram     -> {<prefix>.h, <prefix>.c}
    build_harness      C files        -> compiled closed loop (cffi)
    verify             Build          -> VerifyReport         (bit-exact, fixed vs float, metrics)
"""
from __future__ import annotations

import time
from dataclasses import dataclass

from .design import design
from .design.model import Design
from .fixedpoint.network import Network, realize
from .fixedpoint.quantize import FixedNetwork, quantize
from .lower import IsrProgram, lower
from .numerics import DecisionLog, recording
from .numerics.sensitivity import Numerics, measure
from .plant import ConditionedPlant, condition
from .render import render
from .spec import ACTUATORS, DriveSpec, PerActuator

__all__ = ["Build", "build", "numerics"]


@dataclass(frozen=True)
class Build:
    """Everything from a drive config up to the generated C text."""

    drive: DriveSpec
    plants: PerActuator[ConditionedPlant]
    design: Design
    network: Network
    fixed: FixedNetwork
    program: IsrProgram
    files: dict[str, str]
    seconds: dict[str, float]
    decisions: DecisionLog


def _designed(drive: DriveSpec) -> tuple[PerActuator[ConditionedPlant], Design, Network, FixedNetwork, DecisionLog]:
    """Condition, design, realise and quantise, recording every decision taken on the way."""
    with recording() as log:
        plants = PerActuator(*(condition(drive.plants[a], drive.sample_rate_hz) for a in ACTUATORS))
        designed = design(drive, plants)
        network = realize(designed.controller, drive)
        fixed = quantize(network, drive.fixed_point)
    return plants, designed, network, fixed, log


def build(drive: DriveSpec) -> Build:
    """Design, realise, quantise, lower and render one drive."""
    t0 = time.perf_counter()
    plants, designed, network, fixed, log = _designed(drive)
    t1 = time.perf_counter()
    program = lower(fixed, drive)
    files = render(program)
    t2 = time.perf_counter()
    return Build(drive=drive, plants=plants, design=designed, network=network, fixed=fixed,
                 program=program, files=files, seconds={"design": t1 - t0, "generate": t2 - t1}, decisions=log)


def numerics(b: Build) -> Numerics:
    """The numerics stage (:mod:`codegen.numerics.sensitivity`) of a build."""
    def redo(perturbed: DriveSpec):
        _plants, _design, network, _fixed, log = _designed(perturbed)
        return network, log
    return measure(b.drive, b.network, b.decisions, redo)
