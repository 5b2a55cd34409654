"""``servogen design|generate|verify|run|bench|tradeoff|sweep|report|cross|pil [CONFIG]``, ``identify``, ``excite``, ``pzt``.

Exit codes: 0 ok, 1 verification failed, 2 bad input (one line on stderr
naming the field and its value; no traceback, and nothing written).
"""
from __future__ import annotations

import argparse
import shutil
import sys
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np

from . import __version__, config
from .errors import ConfigError, ServogenError
from .harness.build import build_harness, default_cache_dir
from .output import commit_files, json_text, staged_dir, write_json
from .numerics.sensitivity import Numerics
from .pipeline import Build, checked_build
from .report import design_json
from .resources import runtime_dir

__all__ = ["main"]

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse's own exit code is 2 as well, keep it one line
        self.exit(EXIT_BAD_INPUT, f"servogen: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="servogen", description="Dual-stage focus servo: design -> verified fixed-point C.")
    p.add_argument("--version", action="version", version=f"servogen {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("config", nargs="?", default=None,
                        help="drive config (TOML); default: the shipped examples/mini_odd.toml")
        sp.add_argument("--json", metavar="FILE", help="write the JSON report to FILE ('-' for stdout)")

    sp = sub.add_parser("design", help="tune the controller and report loops, margins and blocks")
    common(sp)
    sp = sub.add_parser("generate", help="write <prefix>.h and <prefix>.c")
    common(sp)
    sp.add_argument("-o", "--output", metavar="DIR", required=True, help="directory for the C files")
    sp.add_argument("--with-runtime", action="store_true", help="also copy the runtime header servogen_fixed.h")
    for name, text in (("verify", "compile, run every scenario in closed loop and check bit-exactness"),
                       ("run", "design, generate, build and verify; everything under build/<drive>/")):
        sp = sub.add_parser(name, help=text)
        common(sp)
        sp.add_argument("--cache-dir", metavar="DIR", help="compiled-harness cache (default: ~/.cache/servogen)")
        if name == "verify":
            sp.add_argument("--dump", metavar="DIR", help="write DIR/<scenario>.npz (inputs, outputs int16 [n, 2])")
        else:
            sp.add_argument("--out", metavar="DIR", help="output directory (default: build/<drive>)")
    sp = sub.add_parser("bench", help="time the stages and the compiled closed loop against python-control")
    common(sp)
    sp = sub.add_parser("tradeoff", help="the sensor-noise drive against |S(j100)| and the margins, over the "
                                         "VCM Q-filter cutoff")
    common(sp)
    sp.add_argument("--cutoffs", metavar="HZ,HZ,...", default=None,
                    help="Q-filter cutoffs to design at (default: the config's x 0.8, 0.87, 0.93, 1, 1.17)")
    sp.add_argument("--vcm-feedback-poles", metavar="HZ:ZETA,...", default=None,
                    help="also vary the VCM state feedback's first pole target over these pairs "
                         "(every cutoff at every pair; default: the config's)")
    sp.add_argument("--vcm-observer-poles", metavar="HZ:ZETA,...", default=None,
                    help="also vary the VCM observer's first pole target over these pairs (default: the config's)")
    sp.add_argument("--pzt-crossovers", metavar="HZ,HZ,...", default=None,
                    help="also vary the PZT's dual-loop crossover target over these (a 'lead' or 'lag' PZT; "
                         "default: the config's)")
    from .sweep.command import add_sweep_parser
    from .htmlreport.command import add_report_parser
    add_sweep_parser(sub)
    add_report_parser(sub)
    sp = sub.add_parser("cross", help="cross-compile the ISR and the test image for a Cortex-M4; print flash and RAM")
    common(sp)
    sp.add_argument("-o", "--output", metavar="DIR", help="directory for the image (default: build/cortex-m4/<drive>)")
    sp = sub.add_parser("pil", help="run the Cortex-M4 image in an emulator over every scenario, against the host")
    common(sp)
    sp.add_argument("--elf", metavar="FILE", help="an image built by `servogen cross` (default: build one now)")
    sp.add_argument("--samples", metavar="N", type=int, default=None,
                    help="emulate at most N samples in all, shared among the scenarios (at least 10000; "
                         "default: every recorded sample)")
    sp.add_argument("--cache-dir", metavar="DIR", help="compiled-harness cache (default: ~/.cache/servogen)")
    sp = sub.add_parser("identify", help="fit a plant model to a time record (t,u,y) or an FRF; write a plant section")
    sp.add_argument("data", metavar="DATA.csv", help="t,u,y or f_hz,mag_db,phase_deg or f_hz,re,im [,coherence]")
    sp.add_argument("--order", type=int, required=True, help="model order (the denominator's)")
    sp.add_argument("--num-order", type=int, default=None, help="FRF only: numerator order (default: the order)")
    sp.add_argument("--method", choices=("oe", "arx", "armax", "rls"), default="oe",
                    help="time records: the estimator (default oe: ARX start, output-error refinement)")
    sp.add_argument("--forgetting", type=float, default=0.999, help="RLS forgetting factor lambda, (0, 1]")
    sp.add_argument("--reflect-unstable", action="store_true", help="mirror unstable fitted poles into the LHP")
    sp.add_argument("--reduce", type=int, metavar="R", default=None, help="balanced truncation to order R")
    sp.add_argument("--actuator", choices=("vcm", "pzt"), default="vcm", help="the section --write-plant names")
    sp.add_argument("--output-unit-m", type=float, default=1.0, help="metres per unit of y (default 1)")
    sp.add_argument("--input-unit", default="V", help="the unit of u (default V)")
    sp.add_argument("--json", metavar="FILE", help="write the JSON to FILE ('-' for stdout)")
    sp.add_argument("--write-plant", metavar="FILE.toml", help="write a [plants.<actuator>] section")
    sp = sub.add_parser("excite", help="write an excitation signal (t,u CSV) for an identification experiment")
    sp.add_argument("--kind", choices=("step", "noise", "binary", "sines"), required=True)
    sp.add_argument("--fs", type=float, required=True, help="sample rate, Hz")
    sp.add_argument("--duration", type=float, required=True, help="seconds")
    sp.add_argument("--amplitude", type=float, default=1.0)
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--band-hz", type=float, default=None, help="noise: ARMA low-pass corner; sines: top frequency")
    sp.add_argument("--lines", type=int, default=32, help="sines: number of log-spaced frequencies")
    sp.add_argument("-o", "--output", metavar="FILE.csv", required=True)
    sp = sub.add_parser("pzt", help="bimorph stroke and resonance (thesis Eq. 60-61, materials of Fig. 6.3)")
    sp.add_argument("--material", required=True, help="a material of Fig. 6.3, e.g. S-2")
    sp.add_argument("--length-mm", type=float, required=True)
    sp.add_argument("--thickness-mm", type=float, required=True)
    sp.add_argument("--voltage", type=float, required=True, help="operating voltage, V")
    sp.add_argument("--d31-pm-per-v", type=float, default=None,
                    help="a measured d31 (default: the table's d33, as the thesis uses it)")
    sp.add_argument("--json", metavar="FILE", help="write the JSON to FILE ('-' for stdout)")
    return p


def _load(path: str | None) -> tuple[Build, Numerics]:
    """Build the drive and measure its numerics; refuse it (exit 2) where a decision could flip."""
    b, measured = checked_build(config.load(path))
    measured.check()
    return b, measured


def _summary_numerics(n: Numerics) -> str:
    closest, rounding = n.closest, n.closest_rounding
    text = (f"  numerics: block coefficients move by at most {n.max_coefficient_sensitivity:.2g} (relative, {n.worst_op})"
            f" when the plants move by {n.ulps} ulps; {len(n.decisions)} decisions")
    if closest is not None:
        text += f", the closest {closest.margin:.3g} times its error from its threshold ({closest.what})"
    if rounding is not None:
        text += (f"; the coefficient nearest its rounding boundary is {abs(rounding.value - rounding.threshold):.2g} LSB"
                 f" from it, {rounding.margin:.3g} times its spread")
        if rounding.margin < 1.0:
            text += (" (within its spread: a change of the plants in their last digits changes the C; the same "
                     "plants give the same C on every machine)")
    return text


def _summary_shock(b: Build) -> str:
    """The feedback's linear response to the ``shock`` scenario's pulse (codegen.design.transient): what
    it asks of each actuator, and how fast it forgets it."""
    from .design.transient import linear_shock
    tail = linear_shock(b.design)
    width, amplitude = tail["width_s"], tail["amplitude"]
    tau = tail["slowest_pole_tau_s"]
    text = (f"  shock (linear): tail {tail['tail_ratio']:.2e} after {tail['revolutions']} revolutions, slowest pole "
            f"{tail['slowest_pole_hz']:.0f} Hz, |z| = {tail['slowest_pole_radius']:.5f}"
            + (f", tau {tau * 1e3:.2f} ms" if tau is not None else ""))
    if amplitude is None:
        return text + f" (a {width * 1e3:.3g} ms pulse; no shock scenario)"
    unit = b.drive.plants.vcm.input_unit
    peaks = ", ".join(f"{a.upper()} {tail['command_peak'][a]:.3g} {b.drive.plants[a].input_unit} "
                      f"({100 * tail['command_peak_fs'][a]:.0f}% of its DAC)" for a in ("vcm", "pzt"))
    return text + f"; the {amplitude:.3g} {unit}, {width * 1e3:.3g} ms pulse asks {peaks}"


def _summary_design(b: Build, n: Numerics | None = None) -> str:
    lines = [f"servogen {__version__}: drive '{b.drive.name}', {b.drive.sample_rate_hz:g} Hz, "
             f"delay {b.drive.computation_delay} sample(s), controller {b.drive.controller.type.value}"]
    for name, m in b.design.loops.items():
        gm = f"{m.gain_margin_db:.1f} dB" if np.isfinite(m.gain_margin_db) else "inf"
        lines.append(f"  {name:5s} loop: crossover {m.crossover_hz:8.1f} Hz, phase margin {m.phase_margin_deg:6.1f} deg, "
                     f"gain margin {gm}, peak |S| {m.max_sensitivity_db:.1f} dB, "
                     f"{'stable' if m.closed_loop_stable else 'UNSTABLE'}")
    crossings = ", ".join(f"{f:.0f}" for f in b.design.handoff_crossings_hz) or "none"
    lines.append(f"  VCM/PZT hand-off {b.design.handoff_hz:.1f} Hz (|Cv Pv| = |Cm Pm| at {crossings} Hz); "
                 f"|S(j100 rad/s)| = "
                 f"{b.design.sensitivity_db_at_100_rad_s:.1f} dB")
    lines.append(_summary_shock(b))
    comp = b.program.shock
    if comp is not None:
        lines.append(f"  shock compensation: armed by an ADC clip or |error| > {comp.arm_code} codes; {comp.taps} taps of "
                     f"{comp.tap_signal}, one every "
                     f"{comp.slot} calls from the first period to end off every rail, then {len(comp.fires)} changes of "
                     f"{', '.join(comp.integrators)} "
                     f"{' and '.join(str(comp.slot * (1 + f)) for f in comp.fires)} calls after the window")
    for why in b.design.drive.controller.defaults:
        lines.append(f"  default {why}")
    for actuator, chosen in b.design.notches.items():
        for notch in chosen:
            lines.append(f"  {actuator} notch at {notch['freq_hz']:.5g} Hz, {notch['measured_depth_db']:.1f} dB, "
                         f"{notch['width_hz']:.4g} Hz wide: {notch['why']}")
    for note in (b.design.robust or {}).get("comparison_notes", []):
        lines.append(f"  note: {note}")
    for actuator, red in (b.design.robust or {}).get("reduction", {}).items():
        if red["states_after"] < red["states_before"]:
            what = (f"{actuator} feedback" if actuator in ("vcm", "pzt") else actuator) + " reduced"
            chain = f" (+{red['integrators']} integrators)" if red["integrators"] else ""
            weight = "loop-weighted" if actuator in ("vcm", "pzt") else "reference-response"
            lines.append(f"  {what} from {red['states_before']} to {red['states_after']} stable states{chain}: "
                         f"{weight} error {red['rho']:.3f} at {red['rho_at_hz']:.0f} Hz (tolerance {red['tolerance']:g})")
    for case in b.design.cases:
        figures = "; ".join(
            f"{name} {m['crossover_hz']:.0f} Hz / {abs(m['phase_margin_deg']):.1f} deg / "
            + (f"{m['gain_margin_db']:.1f} dB" if m["gain_margin_db"] is not None else "inf")
            for name, m in case["loops"].items() if name != "pzt")
        lines.append(f"  case {case['name']}: {figures}, stable")
    if b.design.thesis_table:
        width = max(len(q) for q, _, _ in b.design.thesis_table)
        lines.append(f"  {'thesis figure'.ljust(width)}  {'thesis':28s}  servogen")
        for q, t, s in b.design.thesis_table:
            lines.append(f"  {q.ljust(width)}  {t:28s}  {s}")
    z = b.design.zpetc
    if z is not None:
        paths = "; ".join(f"{a} preview {p['preview_steps']} ({len(p['unacceptable_zeros'])} zeros not inverted)"
                          for a, p in z["paths"].items())
        memory = (f"memory {z['samples_per_revolution']} samples/rev" if z["decimation"] == 1 else
                  f"learning at {z['learning_rate_hz']:g} Hz (fs / {z['decimation']}), memory "
                  f"{z['slots_per_revolution']} slots/rev")
        lines.append(f"  ZPET-FF ({z['paths']['vcm']['method']}): {paths}; {memory}, VCM below "
                     f"{z['vcm_share']['cutoff_hz']:g} Hz, learning |Q(1 - kQ'H)| <= "
                     f"{z['convergence_factor_max']:.2f}, {z['memory_bytes']} bytes")
    bound = max(b.fixed.error_bound_lsb.values())
    lines.append(f"  fixed point: {len(b.program.ops)} ops, {b.program.state_bytes} bytes of state, "
                 f"worst-case fixed-vs-float error {bound:.2e} LSB before the DAC rounding")
    if n is not None:
        lines.append(_summary_numerics(n))
    return "\n".join(lines)


def _verify(b: Build, cache: str | None, dump: Path | None):
    from .verify.run import verify
    harness = build_harness(b.files, b.drive.prefix, Path(cache) if cache else default_cache_dir())
    return verify(b, harness, dump)


def _summary_verify(report) -> str:
    lines = [f"  verify: {report.total_samples} samples in {len(report.scenarios)} scenarios, "
             f"{report.total_mismatches} mismatches (C vs integer model: outputs, status and state), "
             f"max |fixed - float| {report.max_lsb} DAC LSB: {'PASS' if report.passed else 'FAIL'}"]
    for s in report.scenarios:
        # Per-revolution lists are in the JSON only; the line shows the figures.
        shown = ", ".join(f"{k} {_fmt(v)}" for k, v in s.metrics.items() if "first_revolutions" not in k)
        first = f" (first at sample {s.first_mismatch}, in {s.mismatch_in})" if s.mismatches else ""
        lines.append(f"    {s.name:21s} {s.mismatches} mismatches{first}; {shown}")
    return "\n".join(lines)


def _summary_bench(f: dict) -> str:
    st = f["stages_s"]
    return "\n".join([
        f"servogen bench: drive '{f['drive']}', scenario {f['scenario']} ({f['samples']} samples), best of several runs",
        f"  compiled closed loop (fixed-point ISR + float64 plants): {f['closed_loop_samples_per_s']:.3g} samples/s",
        f"  python-control forced_response, VCM plant alone:        {f['python_control_samples_per_s']:.3g} samples/s",
        f"  ratio {f['ratio']:.1f}; integer model {f['integer_model_samples_per_s']:.3g} samples/s",
        f"  sweep: {f['sweep_batch']} plant variants in one batched loop, {f['sweep_lanes']} a step, "
        f"{f['sweep_samples_per_s']:.3g} plant-samples/s; "
        f"python-control forced_response, one variant's closed loop ({f['python_control_closed_loop_states']} states): "
        f"{f['python_control_closed_loop_samples_per_s']:.3g} samples/s; ratio {f['sweep_ratio']:.1f}",
        f"  what bounds it: the ISR alone {f['isr_replay_calls_per_s']:.3g} calls/s, both plants alone "
        f"{f['plants_samples_per_s']:.3g} samples/s",
        f"  stages: design {st['design']:.2f} s, generate {st['generate']:.2f} s, compile {st['compile']:.2f} s, "
        f"verify {st['verify']:.2f} s"])


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict):   # a metric per controller: the ISR's and the float comparisons'
        return "(" + ", ".join(f"{k} {_fmt(x)}" for k, x in v.items()) + ")"
    if v is None:
        return "never"
    return str(v)


def _check_paths(args: argparse.Namespace) -> None:
    """Refuse output paths that cannot be written, before any work is done."""
    def not_a_dir(flag: str, value: str | None) -> None:
        if value and value != "-" and Path(value).is_dir():
            raise ConfigError(flag, value, "is a directory; expected a file name")

    def a_dir(flag: str, value: str | None) -> None:
        if value and Path(value).exists() and not Path(value).is_dir():
            raise ConfigError(flag, value, "exists and is not a directory")

    not_a_dir("--json", getattr(args, "json", None))
    not_a_dir("--write-plant", getattr(args, "write_plant", None))
    if getattr(args, "command", "") == "excite":
        not_a_dir("--output", args.output)
    for flag in (("dump", "out", "cache_dir") if getattr(args, "command", "") == "excite"
                 else ("output", "dump", "out", "cache_dir")):
        a_dir("--" + flag.replace("_", "-"), getattr(args, flag, None))


def _run(args: argparse.Namespace) -> int:
    _check_paths(args)
    if args.command == "design":
        b, n = _load(args.config)
        if args.json:
            write_json(args.json, design_json(b, n))
        if args.json != "-":
            print(_summary_design(b, n))
        return EXIT_OK
    if args.command == "generate":
        b, n = _load(args.config)
        files: dict[Path, str | bytes] = {Path(args.output) / name: text for name, text in b.files.items()}
        if args.with_runtime:
            files[Path(args.output) / "servogen_fixed.h"] = (runtime_dir() / "servogen_fixed.h").read_bytes()
        if args.json and args.json != "-":
            files[Path(args.json)] = json_text(design_json(b, n))
        commit_files(files)   # all of them, or none
        if args.json == "-":
            write_json("-", design_json(b, n))
        else:
            print(f"wrote {', '.join(sorted(p.name for p in files))} to {args.output}")
        return EXIT_OK
    if args.command == "verify":
        b, n = _load(args.config)
        if args.dump:
            with staged_dir(Path(args.dump)) as work:
                report = _verify(b, args.cache_dir, work)
                if args.json:
                    write_json(args.json, report.as_json())
        else:
            report = _verify(b, args.cache_dir, None)
            if args.json:
                write_json(args.json, report.as_json())
        if args.json != "-":
            print(_summary_design(b, n))
            print(_summary_verify(report))
        return EXIT_OK if report.passed else EXIT_FAILED
    if args.command == "bench":
        from .bench import bench
        figures = bench(config.load(args.config))
        if args.json:
            write_json(args.json, figures)
        if args.json != "-":
            print(_summary_bench(figures))
        return EXIT_OK
    if args.command == "tradeoff":
        from .tradeoff import tradeoff_command
        return tradeoff_command(args)
    if args.command == "sweep":
        from .sweep.command import sweep_command
        return sweep_command(args)
    if args.command == "report":
        from .htmlreport.command import report_command
        return report_command(args)
    if args.command in ("cross", "pil"):
        from .target.commands import cross_command, pil_command
        return (cross_command if args.command == "cross" else pil_command)(args)
    if args.command == "pzt":
        from .identify.pzt import pzt_command
        return pzt_command(args)
    if args.command == "identify":
        from .identify.run import identify_command
        return identify_command(args)
    if args.command == "excite":
        from .identify.excite import excite_command
        return excite_command(args)
    # run
    b, n = _load(args.config)
    out = Path(args.out) if args.out else Path("build") / b.drive.name
    if out.exists() and not out.is_dir():   # the default build/<drive> is known only now
        raise ConfigError("--out", str(out), "exists and is not a directory")
    with staged_dir(out) as work:
        for name, text in b.files.items():
            (work / name).write_text(text, encoding="utf-8")
        shutil.copy(runtime_dir() / "servogen_fixed.h", work / "servogen_fixed.h")
        write_json(str(work / "design.json"), design_json(b, n))
        (work / "dump").mkdir()
        report = _verify(b, args.cache_dir, work / "dump")
        write_json(str(work / "verify.json"), report.as_json())
    print(_summary_design(b, n))
    print(_summary_verify(report))
    print(f"  wrote {out}/: {', '.join(sorted(b.files))}, servogen_fixed.h, design.json, verify.json, dump/")
    return EXIT_OK if report.passed else EXIT_FAILED


_NUMERICAL = (FloatingPointError, OverflowError, ZeroDivisionError, np.linalg.LinAlgError)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        try:
            code = _run(args)
        except ServogenError as exc:
            print(f"servogen: error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        except _NUMERICAL as exc:
            print(f"servogen: error: the computation failed numerically ({type(exc).__name__}: {exc}); "
                  "a config value is probably outside any physical range", file=sys.stderr)
            return EXIT_BAD_INPUT
    numeric = [w for w in caught if issubclass(w.category, RuntimeWarning)]
    if numeric:
        print(f"servogen: warning: {len(numeric)} numerical warning(s), the first: {numeric[0].message}",
              file=sys.stderr)
    return code
