"""The ``servogen sweep`` command: arguments, the run, ``DIR/variants.csv`` and ``DIR/summary.json``."""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from .. import config
from ..errors import ConfigError
from ..output import json_text, staged_dir, write_json
from ..pipeline import checked_build
from ..spec import MAX_VARIANTS

__all__ = ["add_sweep_parser", "sweep_command"]


def add_sweep_parser(sub) -> None:
    sp = sub.add_parser("sweep", help="the generated ISR against a production spread of plants ([sweep]), on Dask")
    sp.add_argument("config", nargs="?", default=None,
                    help="drive config (TOML); default: the shipped examples/mini_odd.toml")
    sp.add_argument("--variants", metavar="N", type=int, default=None, help="variants to draw (default: [sweep] variants)")
    sp.add_argument("--seed", metavar="S", type=int, default=None, help="seed of the draws (default: [sweep] seed)")
    sp.add_argument("--scenarios", metavar="NAME,NAME", default=None,
                    help="scenarios to run each variant through (default: [sweep] scenarios)")
    sp.add_argument("--scheduler", metavar="ADDRESS", default=None,
                    help="a Dask scheduler, e.g. tcp://host:8786 (default: an embedded LocalCluster)")
    sp.add_argument("--workers", metavar="N", type=int, default=None,
                    help="LocalCluster worker processes (default: the machine's cores; 0: in this process)")
    sp.add_argument("-o", "--output", metavar="DIR", required=True, help="directory for variants.csv, summary.json")
    sp.add_argument("--json", metavar="FILE", help="also write the summary to FILE ('-' for stdout)")
    sp.add_argument("--cache-dir", metavar="DIR", help="compiled-harness cache (default: ~/.cache/servogen)")


def _drive(args: argparse.Namespace):
    drive = config.load(args.config)
    spec = drive.sweep
    if args.variants is not None:
        if not 1 <= args.variants <= MAX_VARIANTS:
            raise ConfigError("--variants", args.variants, f"must be between 1 and {MAX_VARIANTS}")
        spec = dataclasses.replace(spec, variants=args.variants)
    if args.seed is not None:
        if args.seed < 0:
            raise ConfigError("--seed", args.seed, "must be a non-negative integer")
        spec = dataclasses.replace(spec, seed=args.seed)
    if args.scenarios is not None:
        names = tuple(n.strip() for n in args.scenarios.split(",") if n.strip())
        known = [s.name for s in drive.scenarios]
        bad = [n for n in names if n not in known]
        if bad or not names:
            raise ConfigError("--scenarios", args.scenarios, f"must name scenarios of the drive ({', '.join(known)})")
        dropped = [k for k, _ in spec.targets if k.partition(".")[0] not in names]
        spec = dataclasses.replace(spec, scenarios=names,
                                   targets=tuple(t for t in spec.targets if t[0] not in dropped))
    if args.workers is not None and args.workers < 0:
        raise ConfigError("--workers", args.workers, "must be 0 (in this process) or more")
    return dataclasses.replace(drive, sweep=spec)


def _summary_text(result) -> str:
    s = result.summary
    y = s["yields"]
    lines = [f"servogen sweep: drive '{s['drive']}', {s['variants']} variants (seed {s['seed']}, {s['method']}), "
             f"scenarios {', '.join(s['scenarios'])}; {s['workers'] or 'in-process'} worker(s), {s['wall_s']:.1f} s "
             f"({s['variants_per_s']:.3g} variants/s)",
             f"  yield {s['yield']:.4f} (floor {s['yield_floor']:g}): stable {y['stable']:.4f}, margins and |S(j100)| "
             f"{y['meets_floors']:.4f}, scenario targets {y['meets_targets']:.4f}: {'PASS' if s['passed'] else 'FAIL'}"]
    if s.get("cases"):
        lines.append("  robustness cases: " + ", ".join(f"{name} {'passes' if c['passes'] else 'FAILS'}"
                                                      for name, c in s["cases"].items()))
    missed = sorted(((f, v) for f, v in s["misses"].items() if v > 0), key=lambda kv: -kv[1])
    if missed:
        lines.append("  misses: " + ", ".join(f"{f} in {100 * v:.1f} %" for f, v in missed))
    for name in ("dual_phase_margin_deg", "dual_gain_margin_db", "vcm_phase_margin_deg", "s100_db"):
        w = s["worst"].get(name)
        if w is None:
            continue
        moved = ", ".join(f"{k} {v:.3f}" for k, v in w["parameters"].items() if isinstance(v, float) and v != 1.0)
        lines.append(f"  worst {name} {w['value']:.4g} (nominal {s['nominal'][name]:.4g}): variant {w['index']} ({moved})")
        if name in s["drivers"]:
            lines.append("    driven by " + ", ".join(f"{p} (r = {c:+.2f})" for p, c in s["drivers"][name]))
    return "\n".join(lines)


def sweep_command(args: argparse.Namespace) -> int:
    from .run import sweep, table_csv
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise ConfigError("--output", str(out), "exists and is not a directory")
    drive = _drive(args)
    build, numerics = checked_build(drive)
    numerics.check()
    quiet = args.json == "-"
    result = sweep(build, drive.sweep.variants, drive.sweep.seed, scheduler=args.scheduler, workers=args.workers,
                   cache_dir=args.cache_dir, show_progress=sys.stdout.isatty() and not quiet)
    with staged_dir(out) as work:
        (work / "variants.csv").write_text(table_csv(result.rows), encoding="utf-8")
        (work / "summary.json").write_text(json_text(result.summary), encoding="utf-8")
    if args.json:
        write_json(args.json, result.summary)
    if not quiet:
        print(_summary_text(result))
        print(f"  wrote {out}/: variants.csv, summary.json")
    return 0 if result.summary["passed"] else 1
