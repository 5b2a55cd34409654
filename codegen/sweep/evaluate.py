"""One batch of variants, as a worker runs it: linear checks, then the generated ISR in closed loop.

:class:`SweepJob` is everything a worker needs, shipped once (Dask scatters it): the drive, the
generated C text (the worker compiles its harness from these bytes through the content-hash cache,
or finds it there; a loaded extension is never pickled), the nominal plants and the designed
feedback blocks.  :func:`evaluate_batch` returns one row per variant, keyed by its index: its
factors, the linear figures (:mod:`.linear`), and per swept scenario the ISR's metrics
(:mod:`codegen.verify.metrics`) against the variant's float64 plants, all K variants of the batch
stepped together in one C loop (``sg_closed_loop_batch``), and the wrap check: the harness is built
with the overflow check (``codegen.harness.build.OVERFLOW_CHECK_FLAGS``), so ``<scenario>.overflows``
counts every signed overflow and out-of-range shift the variant's ISR committed; the proof says 0.
With ``[sweep] wrap_check = false`` the harness has no overflow check and the batch runs on the
lane-parallel loop (``sg_closed_loop_lanes``), with the same figures and no ``overflows``.

Figures are rounded to 12 significant digits: they are computed in floating point (LAPACK for
the eigenvalues), and a row must read the same on every machine.  A periodic scenario is run on
its synchronous part, what the one-revolution memory learns (as ``verify`` does).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..design.blocks import DiscreteBlock
from ..harness.build import BuiltHarness, build_harness
from ..harness.loop import LoopVariant, run_closed_loop_batch
from ..plant import ConditionedPlant
from ..spec import ACTUATORS, DriveSpec, PerActuator
from ..verify.metrics import MetricInput, compute, rail_fraction
from ..verify.run import synchronous
from ..verify.scenarios import sample
from .linear import LoopGrid, linear_figures, loop_grid_for
from .variants import Parameter, Variant, sensor_gain, variant_plants

__all__ = ["SweepJob", "evaluate_batch", "swept_scenario"]

#: Significant digits a figure is stored with.
DIGITS = 12


@dataclass(frozen=True)
class SweepJob:
    drive: DriveSpec
    files: dict[str, str]
    nominal: PerActuator[ConditionedPlant]
    feedback: PerActuator[DiscreteBlock]
    parameters: tuple[Parameter, ...]
    cache_dir: str | None = None


#: Per process, by the generated C (which fixes the feedback): the loaded harness and the loop grid.
_HARNESS: dict[str, BuiltHarness] = {}
_GRID: dict[str, LoopGrid] = {}


def _key(job: SweepJob) -> str:
    return "\0".join(f"{k}\0{v}" for k, v in sorted(job.files.items()))


def _harness(job: SweepJob) -> BuiltHarness:
    """The job's compiled harness, built (or found in the cache) once per process."""
    key = f"{_key(job)}\0wrap_check={job.drive.sweep.wrap_check}"
    if key not in _HARNESS:
        _HARNESS[key] = build_harness(job.files, job.drive.prefix, Path(job.cache_dir) if job.cache_dir else None,
                                      overflow_check=job.drive.sweep.wrap_check)
    return _HARNESS[key]


def _grid(job: SweepJob) -> LoopGrid:
    key = _key(job)
    if key not in _GRID:
        _GRID[key] = loop_grid_for(job.feedback, job.drive.computation_delay, job.drive.sample_rate_hz)
    return _GRID[key]


def swept_scenario(drive: DriveSpec, name: str):
    """The scenario as swept: a periodic one reduced to its spindle harmonics (module doc)."""
    scenario = next(s for s in drive.scenarios if s.name == name)
    if "residual" in scenario.metrics:
        scenario = dataclasses.replace(scenario, signals=tuple(s for s in scenario.signals
                                                               if synchronous(s, drive.spindle_hz)))
    return scenario


def _round(value):
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if value is None:
        return None
    value = float(value)
    if not math.isfinite(value) or value == 0.0:
        return value
    return float(f"{value:.{DIGITS}g}")


def _scalars(prefix: str, metrics: dict) -> dict:
    return {f"{prefix}.{k}": _round(v) for k, v in metrics.items()
            if v is None or isinstance(v, (bool, int, float, np.integer, np.floating))}


def evaluate_batch(job: SweepJob, variants: list[Variant],
                   plants: list[PerActuator[ConditionedPlant]] | None = None) -> dict[int, dict]:
    """``{variant index: row}`` for the batch (module doc); ``plants``, if given, instead of the
    variants' own (a named robustness case's)."""
    drive = job.drive
    grid = _grid(job)
    if plants is None:
        plants = [variant_plants(drive, job.nominal, job.parameters, v) for v in variants]
    rows: dict[int, dict] = {}
    for v, pl in zip(variants, plants):
        row: dict = {"index": v.index}
        row.update({p.name: _round(f) for p, f in zip(job.parameters, v.factors)})
        row["delay"] = v.delay if v.delay is not None else drive.computation_delay
        row.update({k: _round(x) for k, x in linear_figures(grid, pl, v.delay).items()})
        rows[v.index] = row
    harness = _harness(job)
    loops = [LoopVariant(pl.vcm, pl.pzt, sensor_gain(job.parameters, v), v.delay) for v, pl in zip(variants, plants)]
    for name in drive.sweep.scenarios:
        scenario = swept_scenario(drive, name)
        sig = sample(scenario, drive.sample_rate_hz)
        plain = dataclasses.replace(scenario, compare=())
        for v, rec in zip(variants, run_closed_loop_batch(harness, drive, loops, sig)):
            given = MetricInput(drive, plain, sig, rec, np.zeros((sig.n, 2)))
            metrics = compute(given)
            metrics.pop("wrapped_samples", None)    # needs the float twin: the sweep counts overflows instead
            if rec.overflows is not None:           # [sweep] wrap_check
                metrics["overflows"] = rec.overflows
            for a in ACTUATORS:
                metrics.setdefault(f"{a}_saturated_fraction", rail_fraction(given, a))
            rows[v.index].update(_scalars(name, metrics))
    return rows

