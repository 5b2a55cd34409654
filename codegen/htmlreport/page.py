"""``servogen report``: the design, verify, PIL and sweep of a drive as one self-contained HTML page.

Stages, each announced by a progress line: design (the checked build), verify (the compiled ISR in
every scenario), PIL (the emulated Cortex-M4, when a cross compiler is installed; a line says why
not otherwise), the sweep's table (``--sweep DIR``, written by ``servogen sweep``), then the plots
(:mod:`.figures`).  Every number beside a plot is read from the JSON that ``design``, ``verify``,
``pil`` and ``sweep`` print; this module prepares each as a string, and ``templates/report.html.j2``
only places them.  Images are embedded (``data:`` URIs), so ``index.html`` reads anywhere without
servogen; each is also written to ``DIR/figures/<name>.png``.
"""
from __future__ import annotations

import base64
import csv
import json
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from jinja2 import Environment, FileSystemLoader, StrictUndefined

from .. import __version__
from ..errors import ConfigError, ToolchainError
from ..harness.build import build_harness
from ..harness.loop import run_closed_loop
from ..report import design_json
from ..resources import templates_dir
from ..verify.scenarios import sample
from . import figures

__all__ = ["Section", "report_sections", "render_page", "read_sweep"]


@dataclass(frozen=True)
class Section:
    """One plot of the page: its title, the PNG, the figures beside it (label, value), a note."""

    key: str
    title: str
    png: bytes | None
    numbers: tuple[tuple[str, str], ...] = ()
    note: str = ""


def _num(value, digits: int = 4) -> str:
    if value is None:
        return "never"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, float):
        return "inf" if math.isinf(value) else f"{value:.{digits}g}"
    return str(value)


def read_sweep(directory: Path) -> tuple[dict, list[dict]]:
    """``summary.json`` and the rows of ``variants.csv`` of a ``servogen sweep`` output directory."""
    summary_path, table_path = directory / "summary.json", directory / "variants.csv"
    if not summary_path.is_file() or not table_path.is_file():
        raise ConfigError("--sweep", str(directory), "has no summary.json and variants.csv (run servogen sweep -o DIR)")

    def cell(text: str):
        if text == "":
            return None
        if text in ("true", "false"):
            return text == "true"
        return float(text)

    summary = json.loads(summary_path.read_text(encoding="utf-8"))
    with table_path.open(encoding="utf-8", newline="") as fh:
        rows = [{k: cell(v) for k, v in row.items()} for row in csv.DictReader(fh)]
    return summary, rows


def _robust_family(build) -> list[tuple[float, object]]:
    """The VCM as the robust sweep perturbs it (thesis Eq. 8), at 9 points over its range; none for the PID."""
    from ..design.robust import perturbed_family
    robust = build.drive.controller.robust
    if build.design.robust is None or robust is None:
        return []
    return perturbed_family(build.plants.vcm, robust.robustness, build.drive.plants.vcm.output_unit_m, 9)


def _per_revolution(build, harness) -> dict[str, np.ndarray] | None:
    """RMS error per revolution of the periodic scenario's spindle harmonics: the ISR's, and each
    float comparison's (the feedback without the ZPET-FF)."""
    from ..sweep.evaluate import swept_scenario
    from ..verify.run import comparison_runs
    drive = build.drive
    periodic = [s for s in drive.scenarios if "residual" in s.metrics]
    if not periodic:
        return None
    scenario = swept_scenario(drive, periodic[0].name)
    sig = sample(scenario, drive.sample_rate_hz)
    runs = {"fixed-point ISR": run_closed_loop(harness, drive, build.plants.vcm, build.plants.pzt, sig),
            **{f"float {name}": r for name, r in comparison_runs(build, harness, scenario, sig).items()}}
    rev = int(round(drive.samples_per_revolution))
    return {label: np.sqrt(np.mean(r.error_m[:len(r.error_m) // rev * rev].reshape(-1, rev) ** 2, axis=1))
            for label, r in runs.items()}


def _pil(build, harness) -> tuple[dict | None, object, str]:
    from ..target.cross import build_image, cross_compiler
    from ..target.pil import MIN_SAMPLES, pil
    try:
        cross_compiler()
    except ToolchainError as exc:
        return None, None, f"not run: {exc}"
    with tempfile.TemporaryDirectory(prefix="servogen-report-pil-") as tmp:
        image = build_image(build.files, build.drive.prefix, Path(tmp))
        report = pil(build, harness, image, MIN_SAMPLES)
    return report.as_json(), report, f"{report.samples} samples emulated"


def report_sections(build, numerics, cache_dir: Path | None, sweep_dir: Path | None,
                    progress: Callable[[str], None]) -> tuple[list[Section], dict]:
    """Every section of the page, in order, and the JSON documents its numbers came from."""
    from ..verify.run import comparison_runs, verify
    drive = build.drive
    design = design_json(build, numerics)
    progress("verify: the compiled ISR in every scenario")
    harness = build_harness(build.files, drive.prefix, cache_dir)
    report = verify(build, harness)
    verified = report.as_json()
    progress("pil: the emulated Cortex-M4")
    pil_doc, pil_report, pil_note = _pil(build, harness)
    sweep = read_sweep(sweep_dir) if sweep_dir is not None else None
    progress("plots")
    sections: list[Section] = []
    loops = design["loops"]
    sections.append(Section(
        "loops", "Loops: VCM alone, PZT alone, dual (delay included)", figures.loops_bode(build),
        tuple((f"{name}: crossover / PM / GM / peak |S|",
               f"{_num(m['crossover_hz'])} Hz / {_num(abs(m['phase_margin_deg']))} deg / "
               f"{_num(m['gain_margin_db'])} dB / {_num(m['max_sensitivity_db'])} dB") for name, m in loops.items())
        + (("hand-off |Cv Pv| = |Cm Pm|", f"{_num(design['handoff_hz'])} Hz"),)))
    robust = design.get("robust") or {}
    family = _robust_family(build)
    sections.append(Section(
        "sensitivity", "Sensitivity and complementary sensitivity of the dual loop", figures.sensitivity(build, family),
        (("|S(j100 rad/s)|", f"{_num(design['sensitivity_db_at_100_rad_s'])} dB (spec -60 dB)"),)
        + ((("robust sweep", f"{robust.get('perturbed', '')} x {robust['ks_scale'][0]:g} .. {robust['ks_scale'][1]:g}, "
                             f"all stable: {_num(robust['all_stable'])}, ||E_in g N_r|| = {_num(robust['hinf_Ein_g'])}"),)
           if robust else ())))
    for result in report.scenarios:
        doc = verified["scenarios"][result.name]
        scenario = next(s for s in drive.scenarios if s.name == result.name)
        sig = sample(scenario, drive.sample_rate_hz)
        comparisons = comparison_runs(build, harness, scenario, sig)
        shown = [(k, v) for k, v in doc["metrics"].items() if not isinstance(v, list)]
        sections.append(Section(
            f"scenario-{result.name}", f"Scenario {result.name}", figures.scenario_response(drive, result, comparisons),
            (("samples / mismatches (C vs integer model)", f"{doc['samples']} / {doc['mismatches']}"),
             ("|fixed - float| max, DAC LSB", ", ".join(f"{a} {v['max']}" for a, v in doc["dac_error_lsb"].items())))
            + tuple((k, _num(v) if not isinstance(v, dict) else
                     ", ".join(f"{lab} {_num(x)}" for lab, x in v.items())) for k, v in shown)))
    sections.append(Section(
        "lsb", "Fixed-point against float: DAC code differences", figures.lsb_histograms(report.scenarios),
        tuple((name, ", ".join(f"{a} max {v['max']}, rms {_num(v['rms'])}" for a, v in s["dac_error_lsb"].items()))
              for name, s in verified["scenarios"].items())))
    per_rev = _per_revolution(build, harness)
    if per_rev is not None:
        periodic = next(s for s in verified["scenarios"].values() if "residual_rms" in s["metrics"])
        m = periodic["metrics"]
        sections.append(Section(
            "learning", "ZPET learning: RMS error revolution by revolution (spindle harmonics)",
            figures.learning_curve(per_rev, drive.sample_rate_hz, drive.samples_per_revolution),
            tuple((k, ", ".join(f"{lab} {_num(x)}" for lab, x in m[k].items()))
                  for k in ("residual_rms", "converged_time_s", "converged_after_learning_s") if k in m)))
    if pil_report is not None:
        sections.append(Section(
            "pil", "Cortex-M4 (emulated): instructions per call, by op",
            figures.pil_profile(pil_report.profile, pil_report.labels),
            (("servo_step instructions mean / max",
              f"{_num(pil_doc['isr_instructions']['mean'])} / {pil_doc['isr_instructions']['max']}"),
             ("CPU load", f"{100 * pil_doc['cpu_load']['fraction']:.1f} % of {pil_doc['cpu_load']['mhz']:g} MHz "
                          f"(budget {100 * pil_doc['cpu_load']['budget']:g} %)"),
             ("flash / RAM", f"{pil_doc['flash_bytes']} / {pil_doc['ram_bytes']} bytes"),
             ("mismatches against the host", str(pil_doc["mismatches"]))), pil_note))
    else:
        sections.append(Section("pil", "Cortex-M4 (emulated): instructions per call, by op", None, (), pil_note))
    if sweep is not None:
        sections.extend(_sweep_sections(build, *sweep))
    return sections, {"design": design, "verify": verified, "pil": pil_doc, "sweep": sweep[0] if sweep else None}


def _sweep_sections(build, summary: dict, rows: list[dict]) -> list[Section]:
    from ..design.cases import margin_floors
    from ..sweep.variants import Variant, parameters, variant_plants
    drive = build.drive
    params = parameters(drive, build.plants)
    if summary.get("drive") != drive.name or summary.get("parameters") != [p.name for p in params]:
        raise ConfigError("--sweep", summary.get("drive"), f"is a sweep of another drive or spread than '{drive.name}'")
    floors = margin_floors(drive)
    gm, pm = floors["dual"][0], floors["dual"][1]
    shown = [("dual_phase_margin_deg", pm), ("dual_gain_margin_db", gm), ("vcm_phase_margin_deg", floors["vcm"][1]),
             ("vcm_gain_margin_db", floors["vcm"][0]), ("dual_crossover_hz", None), ("s100_db", -60.0)]
    bounds = dict(summary.get("targets", {}))
    shown += [(k, bounds.get(k)) for k in summary["percentiles"] if "." in k and not k.endswith("overflows")
              and any(t in k for t in ("recovery_time_s", "settling_time_s", "converged_after_learning_s",
                                       "residual_rms"))]
    y = summary["yields"]
    out = [Section("sweep", f"Production sweep: {summary['variants']} variants", figures.sweep_distributions(rows, shown),
                   (("yield (margins, |S(j100)| and targets)", f"{_num(summary['yield'])} (floor {summary['yield_floor']:g})"),
                    ("stable / floors / targets", f"{_num(y['stable'])} / {_num(y['meets_floors'])} / "
                                                  f"{_num(y['meets_targets'])}"),
                    ("wall time", f"{summary['wall_s']:.1f} s on {summary['workers']} worker(s)"))
                   + tuple((f"{k}: p1 / p50 / p99", " / ".join(_num(summary['percentiles'][k][q]) for q in ("p1", "p50",
                                                                                                           "p99")))
                           for k, _ in shown if k in summary["percentiles"]))]
    worst = []
    by_index = {int(r["index"]): r for r in rows}
    for name in ("dual_phase_margin_deg", "dual_gain_margin_db", "s100_db"):
        w = summary["worst"].get(name)
        if w is None:
            continue
        row = by_index[int(w["index"])]
        variant = Variant(int(row["index"]), tuple(float(row[p.name]) for p in params), int(row["delay"]))
        worst.append((f"worst {name}: variant {variant.index} ({_num(w['value'])})",
                      variant_plants(drive, build.plants, params, variant)))
    out.append(Section("sweep-worst", "Production sweep: the worst variants' dual loop against the nominal",
                       figures.worst_bode(build, worst),
                       tuple((label.split(":")[0], label.split(": ", 1)[1]) for label, _ in worst)))
    return out


def render_page(drive_name: str, sections: list[Section], sources: dict) -> str:
    """The HTML text: images as data: URIs, numbers as prepared."""
    env = Environment(loader=FileSystemLoader(str(templates_dir())), undefined=StrictUndefined, autoescape=True,
                      keep_trailing_newline=True)
    items = [{"key": s.key, "title": s.title, "numbers": s.numbers, "note": s.note,
              "src": "data:image/png;base64," + base64.b64encode(s.png).decode("ascii") if s.png else None}
             for s in sections]
    passed = sources["verify"]["passed"]
    return env.get_template("report.html.j2").render(
        drive=drive_name, version=__version__, sections=items,
        verdict=f"verify {'PASS' if passed else 'FAIL'}: {sources['verify']['total_samples']} samples, "
                f"{sources['verify']['total_mismatches']} mismatches, max |fixed - float| "
                f"{sources['verify']['max_dac_error_lsb']} LSB")
