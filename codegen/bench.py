"""``servogen bench``: how fast the pipeline's stages and the simulations are, measured in one run.

Figures, not tests: the machines are shared and noisy, so nothing asserts a
time.  Every rate is the best of a few repetitions (the least disturbed).

* ``closed_loop_samples_per_s``: the compiled closed loop (fixed-point ISR,
  float64 ZOH plants, converters, delay) over the longest verify scenario;
* ``python_control_samples_per_s``: python-control's ``forced_response`` on
  the discrete VCM plant *alone* (4 states), over the same number of samples;
* ``ratio``: the first over the second (target >= 100);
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
from .harness.loop import run_closed_loop
from .pipeline import build
from .spec import DriveSpec
from .verify.run import verify
from .verify.scenarios import sample

__all__ = ["bench"]

#: Samples of the integer model's run (it is the slow one).
INTMODEL_SAMPLES = 20000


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
        "integer_model_samples_per_s": len(inputs) / im_s,
        "stages_s": {"design": b.seconds["design"], "generate": b.seconds["generate"], "compile": compile_s,
                     "verify": verify_s},
    }
