"""``servogen cross`` and ``servogen pil``: the commands, their summaries and exit codes."""
from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

from .. import config
from ..errors import ConfigError
from ..harness.build import build_harness, default_cache_dir
from ..output import staged_dir, write_json
from ..pipeline import Build, build
from .cross import CPU_FLAGS, CrossImage, build_image, cross_compiler, image_from_elf
from .pil import MIN_SAMPLES, PilReport, pil

__all__ = ["cross_command", "pil_command"]

EXIT_OK, EXIT_FAILED = 0, 1


def _load(path: str | None) -> Build:
    return build(config.load(path))


def _summary_cross(image: CrossImage) -> str:
    return (f"servogen cross: {image.elf} ({image.compiler}, {' '.join(CPU_FLAGS)})\n"
            f"  flash {image.flash_bytes} bytes, RAM {image.ram_bytes} bytes "
            f"(+ {image.stack_reserve_bytes} bytes reserved for the stack)")


def _summary_pil(r: PilReport) -> str:
    verdict = "PASS" if r.passed else "FAIL"
    lines = [f"servogen pil: cortex-m4 ({r.compiler}), {r.samples} samples in {len(r.scenarios)} scenarios, "
             f"{r.mismatches} mismatches against the host build (outputs and final state): {verdict}",
             f"  servo_step: {r.instructions_mean:.0f} instructions mean, {r.instructions_max} max; "
             f"CPU load {100 * r.cpu_fraction:.1f}% of {r.mhz:g} MHz at {r.fs_hz:g} Hz "
             f"(budget {100 * r.budget:g}%, instructions as cycles)",
             f"  flash {r.image.flash_bytes} bytes, RAM {r.image.ram_bytes} bytes"]
    if r.profile:
        kinds = r.per_kind()
        top = ", ".join(f"{k} {v['instructions']:.0f} ({v['ops']})" for k, v in list(kinds.items())[:6])
        lines.append(f"  where they go (instructions per call, number of ops): {top}")
        if r.biquad_instructions is not None:
            lines.append(f"  one second-order DF-I section (5 products, 64-bit accumulator, rounding): "
                         f"{r.biquad_instructions:g} instructions")
    for s in r.scenarios:
        first = f" (first at sample {s.first_mismatch})" if s.first_mismatch is not None else ""
        lines.append(f"    {s.name:21s} {s.samples:7d} samples, {s.mismatches} mismatches{first}, state "
                     f"{'equal' if s.state_equal else 'DIFFERS'}, {s.instructions_mean:.0f} / {s.instructions_max} "
                     "instructions mean / max")
    return "\n".join(lines)


def cross_command(args: argparse.Namespace) -> int:
    b = _load(args.config)
    out = Path(args.output) if args.output else Path("build") / "cortex-m4" / b.drive.name
    if out.exists() and not out.is_dir():
        raise ConfigError("--output", str(out), "exists and is not a directory")
    with staged_dir(out) as work:
        image = build_image(b.files, b.drive.prefix, work)
    image = dataclasses.replace(image, elf=out / image.elf.name)
    if args.json:
        write_json(args.json, {"target": "cortex-m4", "compiler": image.compiler, "elf": str(image.elf),
                               "flags": list(image.flags), "flash_bytes": image.flash_bytes,
                               "ram_bytes": image.ram_bytes, "stack_reserve_bytes": image.stack_reserve_bytes})
    if args.json != "-":
        print(_summary_cross(image))
    return EXIT_OK


def pil_command(args: argparse.Namespace) -> int:
    if args.samples is not None and args.samples < MIN_SAMPLES:
        raise ConfigError("--samples", args.samples, f"must be at least {MIN_SAMPLES}")
    if args.elf and not Path(args.elf).is_file():
        raise ConfigError("--elf", args.elf, "is not a file")
    b = _load(args.config)
    harness = build_harness(b.files, b.drive.prefix, Path(args.cache_dir) if args.cache_dir else default_cache_dir())
    with tempfile.TemporaryDirectory(prefix="servogen-pil-") as tmp:
        if args.elf:
            image = image_from_elf(Path(args.elf))
        else:
            cross_compiler()
            image = build_image(b.files, b.drive.prefix, Path(tmp))
        report = pil(b, harness, image, args.samples)
    if args.json:
        write_json(args.json, report.as_json())
    if args.json != "-":
        print(_summary_pil(report))
    if not report.passed:
        why = [f"{report.mismatches} mismatches"] if report.mismatches else []
        if report.cpu_fraction > report.budget:
            why.append(f"worst-case servo_step {report.instructions_max} instructions = "
                       f"{100 * report.cpu_fraction:.1f}% of {report.mhz:g} MHz at {report.fs_hz:g} Hz, over the "
                       f"budget target.cpu_budget = {report.budget:g}")
        print(f"servogen: pil failed: {'; '.join(why)}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK
