"""Where a call's Cortex-M4 instructions go, op by op, against another call of the same scenario.

    .venv/bin/python examples/fault_call_profile.py                               # the shipped drive's fault
    .venv/bin/python examples/fault_call_profile.py CONFIG SCENARIO CALL OTHER     # any two calls
    .venv/bin/python examples/fault_call_profile.py --phases [CONFIG SCENARIO [START:STOP]]   # each phase's mean / max

`servogen pil` reports each scenario's worst call and the mean split per op; this says what makes
one call dearer than another.  It records the scenario's closed loop on the host (as `servogen pil`
does), runs its ISR inputs from reset through the emulated image built with -g, and prints both
calls' instruction counts and every op whose share differs (codegen.target.profile: an instruction
is charged to the op of the generated C line it comes from).  The default compares the shipped
drive's `shock` call 27084 (the error at an ADC rail, phase 4, the worst call over all samples)
with 26994, the same phase a revolution earlier (README, "The worst call").  ``--phases``
prints instead each low-rate phase's (n mod rate) mean and largest count over the scenario's calls
``START`` to ``STOP - 1`` (default ``periodic_disturbance``, its first 3000): how evenly the learning's
work is spread (``shock 27000:30000``: the shock compensation's calls, at phase 9).  Each takes
about ten seconds here once the harness is cached.
"""
from __future__ import annotations

import sys
import tempfile
from collections import Counter
from pathlib import Path

from codegen import config
from codegen.harness.build import build_harness, default_cache_dir
from codegen.harness.loop import run_closed_loop
from codegen.pipeline import build
from codegen.target.cross import build_image
from codegen.target.emulator import CortexM4
from codegen.target.profile import LineProfile
from codegen.verify.scenarios import sample


def _setup(path: str, scenario: str):
    b = build(config.load(path))
    harness = build_harness(b.files, b.drive.prefix, default_cache_dir())
    image = build_image(b.files, b.drive.prefix, Path(tempfile.mkdtemp()))
    c_name = f"{b.drive.prefix}.c"
    lines = LineProfile(image.elf, c_name, b.files[c_name], {op.name for op in b.program.ops + b.program.carries})
    cpu = CortexM4(image.elf, b.drive.prefix, profile=lines)
    sc = next(s for s in b.drive.scenarios if s.name == scenario)
    record = run_closed_loop(harness, b.drive, b.plants.vcm, b.plants.pzt, sample(sc, b.drive.sample_rate_hz))
    return b, cpu, record


def phases(argv: list[str]) -> None:
    path, scenario, calls = (argv + ["examples/mini_odd.toml", "periodic_disturbance", "0:3000"][len(argv):])[:3]
    start, stop = (int(v) for v in calls.split(":"))
    b, cpu, record = _setup(path, scenario)
    rate = max(b.program.rate, 1)
    cpu.init()
    used: list[list[int]] = [[] for _ in range(rate)]
    for k, (e, r) in enumerate(record.isr_in[:stop].tolist()):
        count = cpu.step(e, r)[2]
        if k >= start:
            used[k % rate].append(count)
    print(f"{scenario}: instructions by phase (n mod {rate}), mean / max over calls {start} to "
          f"{min(stop, len(record.isr_in)) - 1}")
    for phase, counts in enumerate(used):
        print(f"  {phase}: {sum(counts) / len(counts):.1f} / {max(counts)}")


def main(argv: list[str]) -> None:
    if argv[:1] == ["--phases"]:
        phases(argv[1:])
        return
    path, scenario, call, other = (argv + ["examples/mini_odd.toml", "shock", "27084", "26994"][len(argv):])[:4]
    b, cpu, record = _setup(path, scenario)
    wanted = {int(call), int(other)}
    cpu.init()
    seen: dict[int, tuple[int, Counter]] = {}
    for k, (e, r) in enumerate(record.isr_in[:max(wanted) + 1].tolist()):
        before = Counter(cpu.charged)
        used = cpu.step(e, r)[2]
        if k in wanted:
            share = Counter(cpu.charged)
            share.subtract(before)
            seen[k] = (used, share)
    (n1, a), (n2, b_) = seen[int(call)], seen[int(other)]
    print(f"{scenario}: call {call} {n1} instructions, call {other} {n2}")
    for op in sorted(set(a) | set(b_)):
        if a[op] != b_[op]:
            print(f"  {op:28s} {a[op]:4d} {b_[op]:4d}")


if __name__ == "__main__":
    main(sys.argv[1:])
