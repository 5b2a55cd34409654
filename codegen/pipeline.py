"""The pipeline, top to bottom.  Each stage is a function of frozen values.

    config.load        TOML           -> DriveSpec
    plant.condition    PlantSpec      -> ConditionedPlant     (per actuator)
    design             DriveSpec      -> Design               (continuous + discrete blocks, margins)
    realize            Design         -> Network              (float ops, normalised units)
    quantize           Network        -> FixedNetwork         (Q formats, integer coefficients, proof)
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
from .plant import ConditionedPlant, condition
from .render import render
from .spec import ACTUATORS, DriveSpec, PerActuator

__all__ = ["Build", "build"]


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


def build(drive: DriveSpec) -> Build:
    """Design, realise, quantise, lower and render one drive."""
    t0 = time.perf_counter()
    plants = PerActuator(*(condition(drive.plants[a], drive.sample_rate_hz) for a in ACTUATORS))
    designed = design(drive, plants)
    t1 = time.perf_counter()
    network = realize(designed.controller, drive)
    fixed = quantize(network, drive.fixed_point)
    program = lower(fixed, drive)
    files = render(program)
    t2 = time.perf_counter()
    return Build(drive=drive, plants=plants, design=designed, network=network, fixed=fixed,
                 program=program, files=files, seconds={"design": t1 - t0, "generate": t2 - t1})
