"""Bad input gets a clear answer.

Exit code 2, one line on stderr naming the config field and its value, no
traceback, and nothing written.  Every bad config is examples/mini_odd.toml
with one targeted edit, run through the real CLI (``python -m codegen``) in a
subprocess whose working directory is the test's tmp_path.
"""
from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest

from conftest import with_supervisor

ROOT = Path(__file__).resolve().parents[1]
BASE_PATH = ROOT / "examples" / "mini_odd.toml"
FULL_PATH = ROOT / "examples" / "mini_odd_full.toml"
BASE = BASE_PATH.read_text(encoding="utf-8")

PZT_NUM = "num = [3.585e-27, 6.445e-22, 1.334e-17, 3.402e-13, 1.937e-8]"
PZT_DEN = "den = [1.63e-21, 6.053e-18, 4.709e-12, 2.635e-9, 3.038e-4]"

#: argv templates; {cfg} is the config path and {tmp} the test's tmp_path.
GENERATE = ("generate", "{cfg}", "-o", "{tmp}/out")
DESIGN = ("design", "{cfg}", "--json", "{tmp}/design.json")
VERIFY = ("verify", "{cfg}", "--cache-dir", "{tmp}/cache", "--dump", "{tmp}/dump")
RUN = ("run", "{cfg}", "--out", "{tmp}/run", "--cache-dir", "{tmp}/cache")
RUN_DEFAULT_DIR = ("run", "{cfg}", "--cache-dir", "{tmp}/cache")  # would write {tmp}/build/<drive>


# --------------------------------------------------------------------------- config edits
def _span(text: str, table: str) -> tuple[int, int]:
    """Where ``[table]`` starts and where the next table header begins."""
    start = text.index(f"\n[{table}]\n") + 1
    end = text.find("\n[", start)
    return start, len(text) if end < 0 else end + 1


def edited(old: str, new: str, table: str | None = None) -> str:
    """The base config with its one ``old`` (inside ``[table]`` if given) replaced by ``new``."""
    start, end = _span(BASE, table) if table else (0, len(BASE))
    body = BASE[start:end]
    assert body.count(old) == 1, f"{old!r} must occur exactly once in [{table or 'the config'}]"
    return BASE[:start] + body.replace(old, new) + BASE[end:]


def without(*tables: str) -> str:
    """The base config with whole tables removed."""
    text = BASE
    for table in tables:
        start, end = _span(text, table)
        text = text[:start] + text[end:]
    return text


def pzt_as(body: str) -> str:
    """The base config with [plants.pzt] replaced by another model."""
    start, end = _span(BASE, "plants.pzt")
    return f"{BASE[:start]}[plants.pzt]\n{body.strip()}\noutput_unit_m = 1e-3\n\n{BASE[end:]}"


def with_scenario(name: str, body: str) -> str:
    """The base config plus a [verify.scenarios.<name>] table replacing the built-in one."""
    return f"{BASE}\n[verify.scenarios.{name}]\n{body.strip()}\n"


# --------------------------------------------------------------------------- running the CLI
class Bad(NamedTuple):
    """A bad config, the command run on it, and what the error line must say."""

    config: str | Path | None    #: TOML text, a shipped file, or None for a missing file (a relative path)
    field: str                   #: the line must name this field
    value: str | None = None     #: if given, the line must contain "<field> = <value>"
    pattern: str | None = None   #: if given, the line must match this regex
    argv: tuple[str, ...] = GENERATE


def run_cli(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """``python -m codegen ARGS`` in ``cwd``."""
    return subprocess.run([sys.executable, "-m", "codegen", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def config_file(tmp: Path, config: str | Path | None) -> Path:
    if config is None:
        return Path("missing.toml")  # relative to cwd = tmp, so the message can show it whole
    if isinstance(config, Path):
        return config
    path = tmp / "config.toml"
    path.write_text(config, encoding="utf-8")
    return path


def run_bad(tmp: Path, bad: Bad) -> subprocess.CompletedProcess:
    """Run ``bad.argv`` on ``bad.config`` in ``tmp``."""
    cfg = config_file(tmp, bad.config)
    return run_cli([a.format(cfg=cfg, tmp=tmp) for a in bad.argv], tmp)


def assert_refused(proc: subprocess.CompletedProcess, field: str, value: str | None = None,
                   pattern: str | None = None) -> str:
    """Exit 2, no traceback, empty stdout, one stderr line naming ``field``; returns the line."""
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""
    lines = proc.stderr.rstrip("\n").split("\n")
    assert len(lines) == 1 and lines[0].strip(), f"expected one line on stderr, got:\n{proc.stderr}"
    line = lines[0]
    assert line.startswith("servogen: error: "), line
    assert field in line, line
    if value is not None:
        assert f"{field} = {value}" in line, line
    if pattern is not None:
        assert re.search(pattern, line), line
    return line


def assert_only(directory: Path, *names: str) -> None:
    """``directory`` holds exactly ``names``: nothing else was written."""
    assert sorted(p.name for p in directory.iterdir()) == sorted(names)


# --------------------------------------------------------------------------- bad configs
UNSTABLE = edited(PZT_DEN, PZT_DEN.replace("6.053e-18", "-6.053e-18"))
UNSTABLE_DEN = (1.63e-21, -6.053e-18, 4.709e-12, 2.635e-9, 3.038e-4)  # the PZT den of UNSTABLE

UNSTABLE_CENTRAL = edited(
    "feedback_poles = [{ freq_hz = 150.0, damping = 0.5 }, { freq_hz = 600.0, damping = 0.5 }]\n"
    "observer_poles = [{ freq_hz = 200.0, damping = 0.5 }, { freq_hz = 600.0, damping = 0.9 }]",
    "feedback_poles = [{ freq_hz = 150.0, damping = 0.05 }, { freq_hz = 600.0, damping = 0.05 }]\n"
    "observer_poles = [{ freq_hz = 200.0, damping = 0.05 }, { freq_hz = 600.0, damping = 0.05 }]",
    "controller.robust.vcm")


def _vcm_with_a_cancelled_mode() -> str:
    """A 3-state VCM whose third mode (-3000 rad/s) no output sees, and pole targets for 3 states."""
    w, zeta, k = 2 * math.pi * 112.0, 0.1, (2 * math.pi * 112.0) ** 2 * 3.9e-2
    start, end = _span(BASE, "plants.vcm")
    vcm = (f"[plants.vcm]\nform = \"ss\"\na = [[0.0, 1.0, 0.0], [{-w * w!r}, {-2 * zeta * w!r}, 0.0], "
           f"[0.0, 0.0, -3000.0]]\nb = [0.0, {k!r}, 1.0]\nc = [1.0, 0.0, 0.0]\noutput_unit_m = 1e-3\n"
           f"input_unit = \"V\"\n\n")
    text = BASE[:start] + vcm + BASE[end:]
    return (text.replace("{ freq_hz = 600.0, damping = 0.5 }]", "{ freq_hz = 600.0 }]")
                .replace("{ freq_hz = 600.0, damping = 0.9 }]", "{ freq_hz = 700.0 }]"))


CANCELLED_MODE = _vcm_with_a_cancelled_mode()

BAD_CONFIGS = [
    # the file itself
    pytest.param(Bad(edited("[adc]\n", "[adc\n"), "config", pattern=r"is not valid TOML \(.*line \d+",
                     argv=DESIGN), id="not-toml"),
    pytest.param(Bad(None, "config", "'missing.toml'", "cannot read the file", argv=VERIFY),
                 id="missing-file"),
    # unknown and missing keys
    pytest.param(Bad("speed = 1.0\n" + BASE, "speed", "1.0", "unknown key"), id="unknown-top-level-key"),
    pytest.param(Bad(edited("crossover_hz = 150.0", "crossover_hz = 150.0\ncrossover_hzz = 150.0"),
                     "controller.pid.vcm.crossover_hzz", "150.0", "unknown key"), id="unknown-nested-key"),
    pytest.param(Bad(without("plants.pzt"), "plants.pzt", pattern="missing"), id="missing-pzt-plant"),
    pytest.param(Bad(without("plants.vcm", "plants.pzt"), "plants", pattern="missing"), id="missing-plants"),
    # wrong types
    pytest.param(Bad(edited("sample_rate_hz = 54000.0", 'sample_rate_hz = "54000.0"'),
                     "drive.sample_rate_hz", "'54000.0'", "expected a number"), id="string-for-number"),
    pytest.param(Bad(edited("bits = 14", "bits = 14.0", "adc"), "adc.bits", "14.0", "integer"),
                 id="float-for-int"),
    pytest.param(Bad(edited("spindle_rpm = 10800.0", "spindle_rpm = true"), "drive.spindle_rpm", "true",
                     "expected a number"), id="bool-for-number"),
    # drive
    pytest.param(Bad(edited("sample_rate_hz = 54000.0", "sample_rate_hz = 0.0"),
                     "drive.sample_rate_hz", "0.0", "positive"), id="sample-rate-zero"),
    pytest.param(Bad(edited("sample_rate_hz = 54000.0", "sample_rate_hz = -54000.0"),
                     "drive.sample_rate_hz", "-54000.0", "positive"), id="sample-rate-negative"),
    pytest.param(Bad(edited("computation_delay_samples = 1", "computation_delay_samples = 0"),
                     "drive.computation_delay_samples", "0", "at least 1"), id="delay-zero"),
    # converters
    pytest.param(Bad(edited("bits = 14", "bits = 17", "adc"), "adc.bits", "17", "at most 16"),
                 id="adc-bits-17"),
    pytest.param(Bad(edited("bits = 14", "bits = 3", "adc"), "adc.bits", "3", "at least 4"), id="adc-bits-3"),
    pytest.param(Bad(edited("full_scale = 5.0", "full_scale = 0.0", "dac.vcm"), "dac.vcm.full_scale", "0.0",
                     "positive"), id="dac-full-scale-zero"),
    # tf plants
    pytest.param(Bad(edited(PZT_NUM, PZT_NUM.replace("6.445e-22", "nan")), "plants.pzt.num[1]", "nan",
                     "finite"), id="nan-in-num"),
    pytest.param(Bad(edited(PZT_DEN, PZT_DEN.replace("2.635e-9", "inf")), "plants.pzt.den[3]", "inf",
                     "finite"), id="inf-in-den"),
    pytest.param(Bad(edited(PZT_DEN, PZT_DEN.replace("1.63e-21", "0.0")), "plants.pzt.den[0]", "0.0",
                     "non-zero"), id="den0-zero"),
    pytest.param(Bad(edited(PZT_DEN, "den = []"), "plants.pzt.den", "[]", "empty"), id="den-empty"),
    pytest.param(Bad(edited(PZT_DEN, "den = [3.038e-4]"), "plants.pzt.den", "[0.0003038]", "pole"),
                 id="den-length-1"),
    pytest.param(Bad(edited(PZT_NUM, PZT_NUM.replace("[", "[1e-30, ")), "plants.pzt.num",
                     pattern="improper: numerator degree 5 exceeds denominator degree 4"), id="improper-plant"),
    pytest.param(Bad(edited(PZT_NUM, "num = [0.0, 0.0, 0.0]"), "plants.pzt.num", "[0.0, 0.0, 0.0]",
                     "identically zero"), id="zero-numerator"),
    pytest.param(Bad(FULL_PATH, "plants.pzt.den",
                     pattern=r"PZT model has an unstable mode pair at (10453(\.\d+)? Hz|10\.45\d* kHz)"),
                 id="shipped-mini-odd-full"),
    # other plant forms
    pytest.param(Bad(pzt_as('form = "zpk"\npoles = [[-500.0, 53000.0], [-3000.0, 0.0]]\ngain = 1e9'),
                     "plants.pzt.poles", "[-500.0, 53000.0]", "conjugate"), id="zpk-missing-conjugate"),
    pytest.param(Bad(pzt_as('form = "ss"\na = [[-1.0, 0.0], [0.0]]\nb = [1.0, 1.0]\nc = [1.0, 0.0]'),
                     "plants.pzt.a[1]", "[0.0]", "square"), id="ss-non-square-a"),
    pytest.param(Bad(pzt_as('form = "ss"\na = [[-1.0, 0.0], [0.0, -2.0]]\nb = [1.0, 1.0, 1.0]\nc = [1.0, 0.0]'),
                     "plants.pzt.b", pattern="expected 2 entries"), id="ss-b-wrong-length"),
    pytest.param(Bad(pzt_as('form = "modal"\nmodes = [{ freq_hz = 8450.0, damping = -0.05, gain = 6.38e-5 }]'),
                     "plants.pzt.modes[0].damping", "-0.05", "positive"), id="modal-negative-damping"),
    # fixed point and codegen
    pytest.param(Bad(edited('rounding = "half_up"', 'rounding = "nearest"'), "fixed_point.rounding",
                     "'nearest'", "half_up"), id="bad-rounding"),
    pytest.param(Bad(edited('prefix = "servo"', 'prefix = "9servo"'), "codegen.prefix", "'9servo'",
                     "C identifier"), id="prefix-not-c-identifier"),
    # controller
    pytest.param(Bad(edited("crossover_hz = 1500.0", "crossover_hz = 27000.0", "controller.pid.pzt"),
                     "controller.pid.pzt.crossover_hz", "27000.0", "Nyquist"), id="crossover-at-nyquist"),
    pytest.param(Bad(edited("crossover_hz = 1500.0", "crossover_hz = 100.0", "controller.pid.pzt"),
                     "controller.pid.pzt.crossover_hz", "100.0", "VCM crossover"), id="pzt-below-vcm"),
    pytest.param(Bad(edited("phase_margin_deg = 40.0", "phase_margin_deg = 85.0", "controller.pid.vcm"),
                     "controller.pid.vcm.phase_margin_deg", pattern="85 deg .*max_phase_deg = 70", argv=RUN),
                 id="unreachable-phase-margin"),
    # the robust design (issue 3)
    pytest.param(Bad(edited("relative_degree = 3,", "relative_degree = 2,", "controller.robust.vcm"),
                     "controller.robust.vcm.q_filter.relative_degree", pattern="2 is below the relative degree of N, 3",
                     argv=DESIGN), id="q-filter-relative-degree-below-n"),
    pytest.param(Bad(edited("order = 4,", "order = 2,", "controller.robust.vcm"),
                     "controller.robust.vcm.reference_model.order",
                     pattern="2 is below the VCM plant's relative degree, 3", argv=DESIGN),
                 id="reference-model-order-below-plant"),
    pytest.param(Bad(edited("bandwidth_hz = 1000.0", "bandwidth_hz = 27000.0", "controller.robust.vcm"),
                     "controller.robust.vcm.reference_model.bandwidth_hz", "27000.0", "faster than the sample rate"),
                 id="reference-model-beyond-nyquist"),
    pytest.param(Bad(edited("decimation = 10 }", "decimation = 30 }", "controller.robust.vcm"),
                     "controller.robust.vcm.reference_model.decimation", "30", "Nyquist frequency of fs / 30"),
                 id="reference-model-beyond-the-low-rates-nyquist"),
    pytest.param(Bad(edited("decimation = 10 }", "decimation = 5 }", "controller.robust.vcm"),
                     "controller.robust.vcm.reference_model.decimation", "5",
                     r"must equal controller.zpetc.decimation \(10\)"),
                 id="two-dof-and-learning-at-two-rates"),
    pytest.param(Bad(edited("feedback_poles = [{ freq_hz = 150.0, damping = 0.5 }, { freq_hz = 600.0, damping = 0.5 }]",
                            "feedback_poles = [{ freq_hz = 150.0, damping = 0.5 }]", "controller.robust.vcm"),
                     "controller.robust.vcm.feedback_poles", pattern="needs 4 pole targets", argv=DESIGN),
                 id="too-few-pole-targets"),
    pytest.param(Bad(edited("{ freq_hz = 600.0, damping = 0.9 }", "{ freq_hz = 600.0, damping = -0.9 }",
                            "controller.robust.vcm"),
                     "controller.robust.vcm.observer_poles[1].damping", "-0.9", "positive"),
                 id="unstable-observer-target"),
    pytest.param(Bad(UNSTABLE_CENTRAL, "controller.robust.vcm.observer_poles",
                     pattern=r"central controller X/Y is unstable \(pole at \|z\| = 1\.04", argv=DESIGN),
                 id="unstable-central-controller"),
    pytest.param(Bad(CANCELLED_MODE, "controller.robust.vcm.observer_poles",
                     pattern=r"477\.5 Hz\) is unobservable", argv=DESIGN), id="pole-zero-cancellation"),
    # the ZPET feed-forward and its memory (issue 4)
    pytest.param(Bad(edited("spindle_rpm = 10800.0", "spindle_rpm = 10801.0"), "drive.sample_rate_hz", "54000.0",
                     r"299\.972 samples, not a whole number.*fractional_revolution", argv=DESIGN),
                 id="fractional-revolution"),
    pytest.param(Bad(edited("vcm_cutoff_hz = 1300.0", "vcm_cutoff_hz = 150.0"), "drive.spindle_rpm", "10800.0",
                     r"needs \d+ slots ahead .* more than the one-revolution memory of 30 slots \(one per 10",
                     argv=DESIGN), id="preview-longer-than-memory"),
    pytest.param(Bad(edited("ram_budget_bytes = 16384", "ram_budget_bytes = 1024"),
                     "controller.zpetc.ram_budget_bytes", "1024", r"the memories need \d+ bytes", argv=DESIGN),
                 id="memory-over-ram-budget"),
    pytest.param(Bad(edited('type = "robust"', 'type = "pid"'), "controller.zpetc.method",
                     pattern=r"pzt path's closed loop has 1 zero\(s\) at z = 1", argv=DESIGN),
                 id="unit-circle-zero-the-split-cannot-remove"),
    pytest.param(Bad(edited("learning_gain = 1.0", "learning_gain = 2.5"), "controller.zpetc.learning_gain", "2.5"),
                 id="learning-gain-too-high"),
    pytest.param(Bad(edited("memory_cutoff_hz = 1300.0", "memory_cutoff_hz = 2000.0"),
                     "controller.zpetc.memory_cutoff_hz", "2000.0",
                     r"quarter of the learning's rate \(fs / decimation = 5400 Hz\), 1350 Hz"),
                 id="memory-cutoff-too-high"),
    pytest.param(Bad(edited("decimation = 10", "decimation = 7", "controller.zpetc"), "controller.zpetc.decimation", "7",
                     "one revolution is 300 samples: the learning at fs / decimation needs a whole number"),
                 id="decimation-not-dividing-the-revolution"),
    pytest.param(Bad(edited('method = "zpetc"', 'method = "zpetx"'), "controller.zpetc.method", "'zpetx'"),
                 id="unknown-zpetc-method"),
    pytest.param(Bad(edited("reduction_tolerance = 0.1", "reduction_tolerance = 0.1\ndesign_model_max_hz = 500.0"),
                     "controller.robust.vcm.design_model_max_hz", "500.0", "needs plants.vcm.form = \"modal\""),
                 id="design-model-of-a-tf-plant"),
    pytest.param(Bad(edited('design = "lead"', 'design = "lag"\ncorner_ratio = 4.0\nwashout_ratio = 2.0', "controller.robust.pzt")
                     .replace("phase_margin_deg = 40.0\nmax_phase_deg = 80.0\n", ""),
                     "controller.robust.pzt.washout_ratio", "2.0", "above corner_ratio"), id="washout-above-the-lag-corner"),
    pytest.param(Bad(with_supervisor(BASE, 'recovery = "hold"'), "supervisor.recovery", "'hold'",
                     '"release" or "none"'), id="unknown-recovery"),
    pytest.param(Bad(with_supervisor(BASE, "learn_floor_fraction = 0.5"), "supervisor.learn_floor_fraction", "0.5",
                     "learn_error_fraction"), id="learning-floor-above-the-bound"),
    pytest.param(Bad(with_supervisor(BASE, "exit_fraction = 1.0"), "supervisor.exit_fraction", "1.0",
                     "rail is not back in range"), id="recovery-exit-at-the-rail"),
    pytest.param(Bad(with_supervisor(BASE, "learn_forget_revolutions = -1"), "supervisor.learn_forget_revolutions",
                     "-1"), id="negative-forget-revolutions"),
    pytest.param(Bad(with_supervisor(BASE, 'hold_integrators = "yes"'), "supervisor.hold_integrators", "'yes'"),
                 id="hold-integrators-not-a-boolean"),
    pytest.param(Bad(BASE.replace("brake_limit_fraction = 0.5", "brake_limit_fraction = 1.0"),
                     "supervisor.brake_limit_fraction", "1.0", "off the DAC's rails"), id="brake-limit-at-the-rail"),
    pytest.param(Bad(with_scenario("shock", 'duration_s = 1.0\nmetrics = ["shock"]\nsignals = [{ channel = "vcm_input", '
                                   'shape = "half_sine", at_s = 0.5, amplitude_fs = 1.0 }]'),
                     "verify.scenarios.shock.signals[0].until_s", pattern="half_sine pulse needs its end"),
                 id="half-sine-without-an-end"),
    pytest.param(Bad(edited('design = "lead"', 'design = "lagg"', "controller.robust.pzt"),
                     "controller.robust.pzt.design", "'lagg'", "'coprime', 'lead' or 'lag'"), id="unknown-pzt-design"),
    pytest.param(Bad(edited("reduction_tolerance = 0.1", "reduction_tolerance = 0.9"),
                     "controller.robust.vcm.reduction_tolerance", "0.9"), id="reduction-tolerance-too-loose"),
    pytest.param(Bad(edited("pzt_model_order = 6", "pzt_model_order = -1"), "controller.zpetc.pzt_model_order", "-1",
                     "at least 0"), id="negative-model-order"),
    pytest.param(Bad(edited("vcm_model_order = 8", "vcm_model_order = 1"), "controller.zpetc.vcm_model_order",
                     pattern=r"does not converge .*, from the vcm path's reduced model \(1 states\)", argv=DESIGN),
                 id="model-order-too-low-to-converge"),
    pytest.param(Bad(edited("learning_gain = 1.0", "learning_gain = 2.0"), "controller.zpetc.learning_gain",
                     pattern=r"does not converge .*; lower the gain.*full closed loop\)$", argv=DESIGN),
                 id="learning-gain-too-high-to-converge"),
    pytest.param(Bad(edited("vcm_model_order = 8", "vcm_model_order = 15"), "controller.zpetc.vcm_model_order",
                     pattern=r"15 is above the closed loop's resolvable order 12 \(its Hankel singular values above 1e-06 of "
                             r"the largest; 20 states\)", argv=DESIGN),
                 id="model-order-not-a-reduction"),
    # scenarios
    pytest.param(Bad(with_scenario("sudden_disturbance", 'duration_s = 0.5\nsignals = [\n  { channel = '
                                   '"vcm_input", shape = "step", at_s = 0.02, until_s = 0.02, amplitude_fs = 0.04 },\n]'),
                     "verify.scenarios.sudden_disturbance.signals[0].until_s", "0.02", "after at_s"),
                 id="until-not-after-at"),
    pytest.param(Bad(with_scenario("step", 'duration_s = 0.5\nmetrics = ["setling"]'),
                     "verify.scenarios.step.metrics[0]", "'setling'", "settling"), id="unknown-metric"),
    pytest.param(Bad(with_scenario("step", 'duration_s = 0.5\nsignals = [\n  { channel = "command_m", '
                                   'shape = "step", amplitude = 1e-6, amplitude_fs = 0.1 },\n]'),
                     "verify.scenarios.step.signals[0].amplitude", pattern="exactly one of"),
                 id="amplitude-and-amplitude-fs"),
    # finite, well-typed values outside any physical range: still a one-line refusal
    pytest.param(Bad(edited(PZT_DEN, "den = [1e-200, 1e-100, 1.0, 1e100, 1e200]"), "plants.pzt"),
                 id="tf-wide-coefficient-range"),
    pytest.param(Bad(pzt_as('form = "modal"\nmodes = [{ freq_hz = 1e-300, damping = 0.05, gain = 6.38e-5 }]'),
                     "plants.pzt"), id="pole-far-below-the-sample-rate"),
    pytest.param(Bad(edited("anti_windup = 1.0", "anti_windup = 1e-300"), "controller.pid.vcm.anti_windup"),
                 id="anti-windup-tiny"),
    pytest.param(Bad(edited("full_scale = 60.0", "full_scale = 1e300", "dac.pzt"), "dac.pzt.full_scale",
                     "1e+300", "at most"), id="dac-full-scale-absurd"),
    pytest.param(Bad(edited("sample_rate_hz = 54000.0", "sample_rate_hz = 1e12"), "drive.sample_rate_hz",
                     "1000000000000.0", "at most"), id="sample-rate-absurd"),
    pytest.param(Bad(pzt_as('form = "modal"\nmodes = [{ freq_hz = 1e50, damping = 0.05, gain = 6.38e-5 }]'),
                     "plants.pzt.modes", pattern="outside what a 54000 Hz loop can represent"),
                 id="modal-frequency-absurd"),
    pytest.param(Bad(pzt_as('form = "ss"\na = [[-1e300]]\nb = [1.0]\nc = [1.0]'), "plants.pzt.a"),
                 id="ss-pole-absurd"),
    pytest.param(Bad(edited("crossover_hz = 150.0", "crossover_hzz = 150.0"), "controller.pid.vcm.crossover_hz",
                     pattern="is 'crossover_hzz' a misspelling"), id="misspelt-required-key"),
    # [sweep] (servogen sweep)
    pytest.param(Bad(BASE + '\n[sweep]\nscenarios = ["stepp"]\n', "sweep.scenarios[0]", "'stepp'"),
                 id="sweep-unknown-scenario"),
    pytest.param(Bad(BASE + '\n[sweep.vcm]\nspring = { distribution = "uniform", lo = 1.2, hi = 0.8 }\n',
                     "sweep.vcm.spring.hi", "0.8", "must exceed lo"), id="sweep-spread-empty"),
    pytest.param(Bad(BASE + '\n[sweep.pzt]\ngain = { distribution = "gauss", lo = 0.9, hi = 1.1 }\n',
                     "sweep.pzt.gain.distribution", "'gauss'"), id="sweep-unknown-distribution"),
    pytest.param(Bad(BASE + '\n[sweep.vcm]\ngain = { distribution = "normal", mean = 1.0, lo = 0.9, hi = 1.1 }\n',
                     "sweep.vcm.gain.sigma", pattern="missing"), id="sweep-normal-without-sigma"),
    pytest.param(Bad(BASE + '\n[sweep.targets]\n"shock.recovery_time_s" = 0.01\n', "sweep.targets.shock.recovery_time_s",
                     pattern="swept scenario"), id="sweep-target-of-an-unswept-scenario"),
    pytest.param(Bad(BASE + '\n[sweep]\ndelays = [1, 1.5]\n', "sweep.delays[1]", "1.5"), id="sweep-fractional-delay"),
    pytest.param(Bad(BASE + '\n[sweep]\nwrap_check = "no"\n', "sweep.wrap_check", "'no'"), id="sweep-wrap-check-not-bool"),
    pytest.param(Bad(BASE, "--scenarios", "'bogus'", argv=("sweep", "{cfg}", "--scenarios", "bogus",
                                                                           "-o", "{tmp}/sweep")),
                 id="sweep-cli-unknown-scenario"),
    pytest.param(Bad(BASE, "--sweep", argv=("report", "{cfg}", "--sweep", "{tmp}/nosuch", "-o", "{tmp}/report")),
                 id="report-sweep-dir-missing"),
]


@pytest.mark.parametrize("bad", BAD_CONFIGS)
def test_bad_config_is_refused(tmp_path: Path, bad: Bad) -> None:
    """Exit 2, one line naming the field (and value), nothing written."""
    proc = run_bad(tmp_path, bad)
    assert_refused(proc, bad.field, bad.value, bad.pattern)
    assert_only(tmp_path, *(["config.toml"] if isinstance(bad.config, str) else []))


def test_unstable_plant_names_the_plant_and_pole_frequency(tmp_path: Path) -> None:
    """The RHP pair's |p| / 2 pi is reported in Hz, as numpy finds it; run builds nothing."""
    proc = run_bad(tmp_path, Bad(UNSTABLE, "plants.pzt.den", argv=RUN_DEFAULT_DIR))
    line = assert_refused(proc, "plants.pzt.den", pattern=r"PZT model has an unstable mode pair at [\d.]+ Hz")
    reported = float(re.search(r"at ([\d.]+) Hz", line).group(1))
    rhp = [p for p in np.roots(UNSTABLE_DEN) if p.real > 0]
    assert rhp, "the edit should put a pole pair in the right half plane"
    assert reported == pytest.approx(abs(rhp[0]) / (2 * math.pi), rel=1e-3)
    assert_only(tmp_path, "config.toml")


# --------------------------------------------------------------------------- existing output
def test_existing_output_dir_is_untouched(tmp_path: Path) -> None:
    """A failed generate leaves a pre-existing -o directory exactly as it was."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("keep me\n")
    proc = run_bad(tmp_path, Bad(UNSTABLE, "plants.pzt.den"))
    assert_refused(proc, "plants.pzt.den")
    assert_only(tmp_path, "config.toml", "out")
    assert_only(out, "keep.txt")
    assert (out / "keep.txt").read_text() == "keep me\n"


# --------------------------------------------------------------------------- output paths
def test_missing_file_with_a_long_path_is_named(tmp_path: Path) -> None:
    """The missing file's name survives in the line, however deep its directory."""
    missing = tmp_path / "a-rather-long-directory-name" / "missing-drive-config.toml"
    proc = run_cli(["generate", str(missing), "-o", str(tmp_path / "out")], tmp_path)
    assert_refused(proc, "config", pattern="missing-drive-config.toml")
    assert_only(tmp_path)


def test_output_path_is_a_file(tmp_path: Path) -> None:
    """-o naming a regular file is bad input, not a crash."""
    (tmp_path / "c-out").write_text("not a directory\n")
    proc = run_cli(["generate", str(BASE_PATH), "-o", "c-out"], tmp_path)
    assert_refused(proc, "c-out")
    assert_only(tmp_path, "c-out")
    assert (tmp_path / "c-out").read_text() == "not a directory\n"


def test_json_path_is_a_directory(tmp_path: Path) -> None:
    """--json naming a directory fails cleanly and writes no C files."""
    (tmp_path / "report.json").mkdir()
    proc = run_cli(["generate", str(BASE_PATH), "-o", "c-out", "--json", "report.json"], tmp_path)
    assert_refused(proc, "report.json")
    assert_only(tmp_path, "report.json")
    assert_only(tmp_path / "report.json")


def test_a_byte_order_mark_is_accepted(tmp_path: Path) -> None:
    """Editors on some platforms write a UTF-8 BOM: that is still a valid config."""
    cfg = tmp_path / "bom.toml"
    cfg.write_bytes(b"\xef\xbb\xbf" + BASE.encode("utf-8"))
    proc = run_cli(["design", str(cfg)], tmp_path)
    assert proc.returncode == 0, proc.stderr
