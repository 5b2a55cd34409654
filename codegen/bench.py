"""``servogen bench``: how fast the pipeline's stages and the simulations are, measured in one run.

Figures, not tests: the machines are shared and noisy, so nothing asserts a
time.  Every rate is the best of a few repetitions (the least disturbed).

* ``closed_loop_samples_per_s``: the compiled closed loop (fixed-point ISR,
  float64 ZOH plants, converters, delay) over the longest verify scenario;
* ``python_control_samples_per_s``: python-control's ``forced_response`` on
  the discrete VCM plant *alone* (4 states), over the same number of samples;
* ``ratio``: the first over the second (target >= 100);
* ``sweep_samples_per_s``: closed-loop plant-samples per second of the batched loop
  (``sg_closed_loop_lanes``: ``SWEEP_BATCH`` drawn plant variants, ``LANES`` of them stepped together
  by the lane-parallel ISR, vectorised across plants, one core),
  against ``python_control_closed_loop_samples_per_s``: ``forced_response`` of the same work in
  python-control, one variant's linear closed loop (its feedback and delayed plants), over the
  same samples; ``sweep_ratio`` the first over the second (target >= 200); and what bounds it:
  ``isr_replay_calls_per_s`` (the ISR alone, replaying the recorded inputs) and
  ``plants_samples_per_s`` (both reference plants alone);
* ``integer_model_samples_per_s``: the bit-true Python model of the ISR;
* ``stages_s``: wall time of design, generate (realise, quantise, lower,
  render), compile (the cffi harness, in a fresh cache) and verify.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import control as ct
import numpy as np

from . import intmodel
from .harness.build import build_harness
from .harness.lanes import LANES
from .design.loops import paths_ss
from .harness.loop import BatchRecords, LoopVariant, replay, run_closed_loop, run_closed_loop_batch, run_plant
from .pipeline import build
from .spec import ACTUATORS, DriveSpec
from .verify.run import verify
from .verify.scenarios import sample

__all__ = ["bench"]

#: Samples of the integer model's run (it is the slow one).
INTMODEL_SAMPLES = 20000
#: Plant variants per batched closed loop in the sweep figure (two lane groups of the host's loop).
SWEEP_BATCH = 2 * LANES


def _sweep_figures(b, harness, sig) -> dict:
    from .sweep.variants import draw, parameters, variant_plants
    params = parameters(b.drive, b.plants)
    plants = [variant_plants(b.drive, b.plants, params, v) for v in draw(b.drive, params, SWEEP_BATCH, 0)]
    loops = [LoopVariant(p.vcm, p.pzt) for p in plants]
    paths = [(b.design.controller.feedback(a), plants[0][a]) for a in ACTUATORS]
    closed = ct.feedback(paths_ss(paths, b.drive.computation_delay), 1)   # target -> position
    target = np.ascontiguousarray(sig.target_m + 1e-9 * np.sin(np.arange(sig.n) * 0.01))
    # the two alternate, each the best of its repetitions: a disturbance of the shared machine then
    # reaches both, not the one that happened to run in it
    records = BatchRecords()    # written anew by every repetition; not zero-filled by the kernel each time
    batch_s, pc_s = _best_interleaved(lambda: run_closed_loop_batch(harness, b.drive, loops, sig, reuse=records),
                                      lambda: ct.forced_response(closed, U=target), 5)
    rate, pc_rate = SWEEP_BATCH * sig.n / batch_s, sig.n / pc_s
    return {"sweep_batch": SWEEP_BATCH, "sweep_lanes": LANES if harness.lanes else 1, "sweep_samples_per_s": rate,
            "python_control_closed_loop_samples_per_s": pc_rate, "python_control_closed_loop_states": closed.nstates,
            "sweep_ratio": rate / pc_rate}


def _best_interleaved(first, second, repeat: int) -> tuple[float, float]:
    best = [float("inf"), float("inf")]
    for _ in range(repeat):
        for i, fn in enumerate((first, second)):
            t0 = time.perf_counter()
            fn()
            best[i] = min(best[i], time.perf_counter() - t0)
    return best[0], best[1]


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench(drive: DriveSpec) -> dict:
    b = build(drive)
    with tempfile.TemporaryDirectory(prefix="servogen-bench-") as cache:
        t0 = time.perf_counter()
        harness = build_harness(b.files, drive.prefix, Path(cache))
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        verify(b, harness)
        verify_s = time.perf_counter() - t0
        scenario = max(drive.scenarios, key=lambda s: s.duration_s)
        sig = sample(scenario, drive.sample_rate_hz)
        rec = run_closed_loop(harness, drive, b.plants.vcm, b.plants.pzt, sig)
        loop_s = _best(lambda: run_closed_loop(harness, drive, b.plants.vcm, b.plants.pzt, sig), 5)
        sweep_figures = _sweep_figures(b, harness, sig)
        replay_s = _best(lambda: replay(harness, rec.isr_in), 5)
        noise = np.random.default_rng(1).standard_normal(sig.n)
        plants_s = _best(lambda: [run_plant(harness, b.plants[a], noise) for a in ACTUATORS], 5)
    p = b.plants.vcm
    plant = ct.ss(p.ad, p.bd, p.cd, p.dd, dt=1.0 / drive.sample_rate_hz)
    u = sig.vcm_input + 1e-3 * np.sin(np.arange(sig.n) * 0.01)
    pc_s = _best(lambda: ct.forced_response(plant, U=u), 3)
    inputs = rec.isr_in[:INTMODEL_SAMPLES]
    im_s = _best(lambda: intmodel.run(b.program, inputs), 1)
    closed = sig.n / loop_s
    pyc = sig.n / pc_s
    return {
        "drive": drive.name,
        "scenario": scenario.name,
        "samples": sig.n,
        "closed_loop_samples_per_s": closed,
        "python_control_samples_per_s": pyc,
        "ratio": closed / pyc,
        **sweep_figures,
        "isr_replay_calls_per_s": sig.n / replay_s,
        "plants_samples_per_s": sig.n / plants_s,
        "integer_model_samples_per_s": len(inputs) / im_s,
        "stages_s": {"design": b.seconds["design"], "generate": b.seconds["generate"], "compile": compile_s,
                     "verify": verify_s},
    }
