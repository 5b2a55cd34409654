"""The pipeline, top to bottom.  Each stage is a function of frozen values.

    config.load        TOML           -> DriveSpec
    plant.condition    PlantSpec      -> ConditionedPlant     (per actuator)
    design             DriveSpec      -> Design               (continuous + discrete blocks, margins)
    realize            Design         -> Network              (float ops, normalised units)
    quantize           Network        -> FixedNetwork         (Q formats, integer coefficients, proof)
    design_shock       FixedNetwork   -> ShockCompensation    (the shock compensation's gains, on the
                                                               realised loop; carried by the network)
    numerics           Build          -> Numerics             (the design redone on ulp-perturbed plants:
                                                               coefficient sensitivity, decision margins;
                                                               ``checked_build`` runs those designs in
                                                               worker processes beside the nominal one)
    lower              FixedNetwork   -> IsrProgram           (the one description of the ISR)
    render             IsrProgram     -> {<prefix>.h, <prefix>.c}
    build_harness      C files        -> compiled closed loop (cffi)
    verify             Build          -> VerifyReport         (bit-exact, fixed vs float, metrics)
"""
from __future__ import annotations

import dataclasses
import multiprocessing
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator

from threadpoolctl import threadpool_limits

from .design import design
from .design.model import Design
from .fixedpoint.network import Network, realize
from .fixedpoint.quantize import FixedNetwork, quantize
from .lower import IsrProgram, lower
from .numerics import DecisionLog, recording
from .numerics.sensitivity import Numerics, measure, perturbed_drives
from .plant import ConditionedPlant, condition
from .render import render
from .shock_design import design_shock
from .spec import ACTUATORS, DriveSpec, PerActuator, SupervisorSpec
from .supervisor import supervision

__all__ = ["Build", "build", "relowered", "numerics", "checked_build"]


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
        shock = design_shock(network, fixed, plants, drive)
        if shock is not None:
            network = dataclasses.replace(network, shock=shock)
            fixed = dataclasses.replace(fixed, network=network)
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


def relowered(b: Build, supervisor: SupervisorSpec, ops: tuple | None = None) -> Build:
    """``b`` with another ``[supervisor]``, re-lowered from the same quantised network: the design,
    its realisation and every Q format are the supervisor's inputs, not its outputs, so only its
    integers (``supervision``), the lowering and the C change.  ``ops``: the network's ops to lower
    instead (the integrators' hold is in them: ``hold_on``).  A study that varies the supervisor
    (``examples/recovery_brake_study.py``) and the tests' variants of the shipped ISR use it instead
    of a whole ``build``.  The shock compensation's gains are the supervisor's too: designed again on
    the same loop (the hold does not enter them)."""
    drive = dataclasses.replace(b.drive, supervisor=supervisor)
    network = dataclasses.replace(b.network, supervision=supervision(drive), ops=ops or b.network.ops, shock=None)
    fixed = dataclasses.replace(b.fixed, network=network)
    if supervisor.shock_compensation:
        network = dataclasses.replace(network, shock=design_shock(network, fixed, b.plants, drive))
        fixed = dataclasses.replace(fixed, network=network)
    program = lower(fixed, drive)
    return dataclasses.replace(b, drive=drive, network=network, fixed=fixed, program=program,
                               files=render(program))


def _redo(drive: DriveSpec) -> tuple[Network, DecisionLog]:
    """A perturbed design, as the numerics stage needs it: its network and its decisions."""
    _plants, _design, network, _fixed, log = _designed(drive)
    return network, log


def numerics(b: Build) -> Numerics:
    """The numerics stage (:mod:`codegen.numerics.sensitivity`) of a build, in this process."""
    return measure(b.network, b.decisions, [_redo(d) for d in perturbed_drives(b.drive)])


@contextmanager
def _workers(count: int) -> Iterator[multiprocessing.pool.Pool | None]:
    """``count`` forked worker processes, or None where forking is not possible or not worth it
    (one core, a daemon process such as a sweep's worker, a platform without fork)."""
    if (count < 1 or (os.cpu_count() or 1) < 2 or multiprocessing.current_process().daemon
            or "fork" not in multiprocessing.get_all_start_methods()):
        yield None
        return
    pool = multiprocessing.get_context("fork").Pool(count, initializer=_one_blas_thread)
    try:
        yield pool
    finally:
        pool.terminate()     # an error in the nominal design does not wait for the others
        pool.join()


def _one_blas_thread() -> None:
    """A worker's BLAS runs one thread: the matrices are small, and spinning BLAS threads of four
    processes on two cores made the stage 1.4x slower.  (The nominal design keeps the caller's
    setting, which ``make kernels`` varies.)"""
    threadpool_limits(limits=1)


def checked_build(drive: DriveSpec) -> tuple[Build, Numerics]:
    """:func:`build` and its :func:`numerics`, the perturbed designs run in worker processes while
    the nominal one runs here: the same computations, so the same figures, in about half the time
    on two cores."""
    perturbed = perturbed_drives(drive)
    with _workers(len(perturbed)) as pool:
        pending = pool.map_async(_redo, perturbed, chunksize=1) if pool is not None else None
        b = build(drive)
        runs = pending.get() if pending is not None else [_redo(d) for d in perturbed]
    return b, measure(b.network, b.decisions, runs)
