"""The ``servogen report`` command: ``DIR/index.html`` and ``DIR/figures/<name>.png``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .. import config
from ..errors import ConfigError
from ..harness.build import default_cache_dir
from ..output import staged_dir
from ..pipeline import checked_build

__all__ = ["add_report_parser", "report_command"]


def add_report_parser(sub) -> None:
    sp = sub.add_parser("report", help="an HTML report: loops, sensitivity, every scenario, fixed vs float, learning, "
                                       "PIL profile, and a sweep's distributions")
    sp.add_argument("config", nargs="?", default=None,
                    help="drive config (TOML); default: the shipped examples/mini_odd.toml")
    sp.add_argument("--sweep", metavar="DIR", default=None, help="a servogen sweep output directory to include")
    sp.add_argument("-o", "--output", metavar="DIR", required=True, help="directory for index.html and figures/")
    sp.add_argument("--cache-dir", metavar="DIR", help="compiled-harness cache (default: ~/.cache/servogen)")


def report_command(args: argparse.Namespace) -> int:
    from .page import read_sweep, render_page, report_sections   # matplotlib: only when a report is asked for
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise ConfigError("--output", str(out), "exists and is not a directory")
    sweep_dir = Path(args.sweep) if args.sweep else None
    if sweep_dir is not None:
        read_sweep(sweep_dir)            # refuse a wrong directory before any work

    def progress(stage: str) -> None:
        print(f"servogen report: {stage}", flush=True)

    progress("design")
    build, numerics = checked_build(config.load(args.config))
    numerics.check()
    sections, sources = report_sections(build, numerics, Path(args.cache_dir) if args.cache_dir else default_cache_dir(),
                                        sweep_dir, progress)
    progress("page")
    with staged_dir(out) as work:
        (work / "figures").mkdir()
        for s in sections:
            if s.png is not None:
                (work / "figures" / f"{s.key}.png").write_bytes(s.png)
        (work / "index.html").write_text(render_page(build.drive.name, sections, sources), encoding="utf-8")
    shown = sum(s.png is not None for s in sections)
    print(f"  wrote {out}/index.html ({shown} plots, {len(sections) - shown} without: "
          f"{'; '.join(s.note for s in sections if s.png is None) or 'none'}) and figures/", file=sys.stdout)
    return 0
