"""The scheduler's load estimate, fitted to measured calls (README, "The ISR's cost", *The schedule*).

    .venv/bin/python examples/schedule_fit.py            # about 3 minutes here

`codegen.fixedpoint.schedule` places the learning's low-rate ops and their carries so that the largest
estimated load of a phase (n mod R) is least.  This measures, for the shipped mini-ODD and its
2x-crossover candidate, each under five placements (the scheduler run with five settings of its
constants), every phase's worst call over the first 3000 calls of `periodic_disturbance` on the emulated
Cortex-M4 (as `examples/fault_call_profile.py --phases`), and fits the worst call to the phase's counts:
products, history stores, sections, memories, carries and their products, knots, the revolution's end,
with one constant per drive (its full-rate part).  It prints each placement's phases and the fit; the
scheduler's constants are the fit's, rounded.
"""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

from codegen import config
from codegen.fixedpoint import schedule
from codegen.fixedpoint.network import OpKind
from codegen.harness.build import build_harness, default_cache_dir
from codegen.harness.loop import run_closed_loop
from codegen.pipeline import build
from codegen.target.cross import build_image
from codegen.target.emulator import CortexM4
from codegen.verify.scenarios import sample

DRIVES = ("examples/mini_odd.toml", "examples/mini_odd_2x.toml")
SHIPPED = {name: getattr(schedule, name) for name in (
    "PRODUCT_INSTRUCTIONS", "HISTORY_INSTRUCTIONS", "SECTION_INSTRUCTIONS", "MEMORY_INSTRUCTIONS",
    "CARRY_INSTRUCTIONS", "CARRY_PRODUCT_HALVES", "KNOT_INSTRUCTIONS", "REVOLUTION_END_INSTRUCTIONS")}
#: the placements: the shipped constants, then four others (the estimate before the fit, with and without
#: the revolution's end; a heavier knot and end)
SETTINGS = (
    {},
    {"REVOLUTION_END_INSTRUCTIONS": 0},
    {"PRODUCT_INSTRUCTIONS": 3, "HISTORY_INSTRUCTIONS": 0, "SECTION_INSTRUCTIONS": 8, "MEMORY_INSTRUCTIONS": 20,
     "CARRY_INSTRUCTIONS": 8, "CARRY_PRODUCT_HALVES": 6, "KNOT_INSTRUCTIONS": 12, "REVOLUTION_END_INSTRUCTIONS": 0},
    {"PRODUCT_INSTRUCTIONS": 3, "HISTORY_INSTRUCTIONS": 0, "SECTION_INSTRUCTIONS": 8, "MEMORY_INSTRUCTIONS": 20,
     "CARRY_INSTRUCTIONS": 8, "CARRY_PRODUCT_HALVES": 6, "KNOT_INSTRUCTIONS": 12, "REVOLUTION_END_INSTRUCTIONS": 40},
    {"SECTION_INSTRUCTIONS": 0, "KNOT_INSTRUCTIONS": 20, "REVOLUTION_END_INSTRUCTIONS": 60},
)
FEATURES = ("products", "stores", "sections", "memories", "carries", "carry products", "knots", "revolution end")
CALLS = 3000


def _counts(b) -> list[list[int]]:
    """Each phase's counts (FEATURES), from the network the scheduler placed."""
    net, rate = b.network, b.network.rate
    full_rate = {op.name for op in net.ops if op.rate == 1}
    stores = schedule._stores(list(net.ops), rate)
    moved = {c.op: c.terms for c in net.carries}
    rows = [[0] * len(FEATURES) for _ in range(rate)]
    for op in net.ops:
        if op.rate > 1:
            row = rows[op.phase]
            row[0] += len(op.taps) - moved.get(op.name, 0)
            row[1] += stores[op.name]
            row[2 if op.kind is not OpKind.MEMORY else 3] += 1
            assert moved.get(op.name, 0) == schedule.carried_terms(op, full_rate)
        if op.kind is OpKind.MEMORY:
            rows[(op.phase - 1) % rate][6] += 1
    for read in (op for op in net.ops if op.kind is OpKind.INTERP):   # a pinned section's read: its knot
        source = net.op(read.taps[0].signal)
        if source.kind is OpKind.SECTION:
            rows[source.phase][6] += 1
    for c in net.carries:
        rows[c.phase][4] += 1
        rows[c.phase][5] += c.terms
    sup = net.supervision
    if sup and sup.rev and sup.tick > 1:
        rows[sup.tick - 1][7] += 1
    return rows


def _worst_calls(b) -> list[int]:
    harness = build_harness(b.files, b.drive.prefix, default_cache_dir())
    image = build_image(b.files, b.drive.prefix, Path(tempfile.mkdtemp()))
    cpu = CortexM4(image.elf, b.drive.prefix)
    scenario = next(s for s in b.drive.scenarios if s.name == "periodic_disturbance")
    record = run_closed_loop(harness, b.drive, b.plants.vcm, b.plants.pzt, sample(scenario, b.drive.sample_rate_hz))
    cpu.init()
    worst = [0] * b.network.rate
    for k, (e, r) in enumerate(record.isr_in[:CALLS].tolist()):
        worst[k % len(worst)] = max(worst[k % len(worst)], cpu.step(e, r)[2])
    return worst


def main() -> None:
    X, y, drive_of = [], [], []
    for d, path in enumerate(DRIVES):
        for settings in SETTINGS:
            for name, value in {**SHIPPED, **settings}.items():
                setattr(schedule, name, value)
            b = build(config.load(path))
            worst = _worst_calls(b)
            print(f"{b.drive.name:12s} {settings or 'shipped constants'}\n    worst call by phase {worst}, "
                  f"largest {max(worst)}", flush=True)
            X += _counts(b)
            y += worst
            drive_of += [d] * len(worst)
    for name, value in SHIPPED.items():
        setattr(schedule, name, value)
    A = np.column_stack([np.array(X, float)] + [np.array(drive_of) == d for d in range(len(DRIVES))])
    coef, *_ = np.linalg.lstsq(A, np.array(y, float), rcond=None)
    res = np.array(y) - A @ coef
    print(f"fit over {len(y)} phases: rms {np.sqrt(np.mean(res ** 2)):.1f}, largest {np.max(np.abs(res)):.1f} "
          "instructions off")
    for name, c in zip(FEATURES + tuple(f"the rest of {Path(p).stem}'s call" for p in DRIVES), coef):
        print(f"    {name:32s} {c:7.1f}")


if __name__ == "__main__":
    sys.exit(main())
