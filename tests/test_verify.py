"""Verification of the shipped drive: the issue's acceptance criteria."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from codegen import intmodel
from codegen.harness.build import build_harness
from codegen.verify.run import verify
from conftest import EXAMPLE

SCENARIOS = ["step", "sudden_disturbance", "periodic_disturbance", "noise", "saturation"]


def test_bit_exact_over_half_a_million_samples(report):
    assert [s.name for s in report.scenarios] == SCENARIOS
    assert report.total_samples >= 500_000
    assert report.total_mismatches == 0
    for s in report.scenarios:
        assert s.first_mismatch is None
        for actuator in ("vcm", "pzt"):
            assert s.dac_error_lsb[actuator]["max"] <= 1, (s.name, actuator)
    assert report.passed


def test_saturation_clips_and_never_wraps(report, built):
    sat = next(s for s in report.scenarios if s.name == "saturation")
    assert sat.metrics["vcm_saturated_fraction"] > 0.01
    assert sat.metrics["pzt_saturated_fraction"] > 0.01
    assert sat.metrics["wrapped_samples"] == 0
    assert sat.metrics["recovery_time_s"] is not None
    out = sat.record.isr_out.astype(np.int64)
    jumps = np.abs(np.diff(out, axis=0))
    assert np.max(jumps[:, 0]) < 8192 and np.max(jumps[:, 1]) < 16383  # no rail-to-rail wrap


def test_scenarios_exercise_what_they_claim(report, built):
    by = {s.name: s for s in report.scenarios}
    step = by["step"].metrics
    assert step["settling_time_s"]["pid"] is not None and step["settling_time_s"]["pid"] > 0
    sud = by["sudden_disturbance"].metrics
    assert sud["peak_error_m"]["pid"] > 10 * built.drive.adc.lsb_m and sud["recovery_time_s"]["pid"] is not None
    assert by["periodic_disturbance"].metrics["residual_rms_m"] > 0
    # The closed loop stays inside the ADC range except in the saturation scenario.
    for name in ("step", "sudden_disturbance", "periodic_disturbance", "noise"):
        assert np.max(np.abs(by[name].record.isr_in[:, 0])) < (1 << (built.drive.adc.bits - 1)) - 1, name


def test_a_corrupted_isr_is_caught(built, cache_dir):
    """The comparison can fail: flip one coefficient in the C and verification reports it."""
    files = dict(built.files)
    table = next(op.coef_table for op in built.program.ops if op.kind == "section")
    line = next(l for l in files["servo.c"].splitlines() if l.startswith(f"static const int32_t {table}"))
    first = line.split("INT32_C(")[1].split(")")[0]
    files["servo.c"] = files["servo.c"].replace(line, line.replace(f"INT32_C({first})", f"INT32_C({int(first) + 1})", 1))
    broken = build_harness(files, built.drive.prefix, cache_dir)
    bad = verify(built, broken)
    assert bad.total_mismatches > 0 and not bad.passed
    assert all(s.first_mismatch is not None and s.mismatch_in for s in bad.scenarios if s.mismatches)
    # A change of one part in 2^31 hides below the DAC's rounding; the state comparison sees it.
    assert any(s.mismatch_in.startswith("state") for s in bad.scenarios if s.mismatches)


def test_cli_verify_json_and_dumps(tmp_path, cache_dir):
    out = tmp_path / "verify.json"
    dump = tmp_path / "dump"
    proc = subprocess.run([sys.executable, "-m", "codegen", "verify", str(EXAMPLE), "--json", str(out),
                           "--dump", str(dump), "--cache-dir", str(cache_dir)],
                          capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert set(doc) >= {"drive", "fs_hz", "total_samples", "total_mismatches", "scenarios"}
    assert doc["drive"] == "mini_odd" and doc["fs_hz"] == 54000.0 and doc["total_mismatches"] == 0
    for name in SCENARIOS:
        s = doc["scenarios"][name]
        assert set(s) >= {"samples", "mismatches", "first_mismatch", "dac_error_lsb", "metrics"}
        assert set(s["dac_error_lsb"]) == {"vcm", "pzt"}
        assert set(s["dac_error_lsb"]["vcm"]) == {"max", "rms"}
        npz = np.load(dump / f"{name}.npz")
        assert npz["inputs"].dtype == np.int16 and npz["inputs"].shape == (s["samples"], 2)
        assert npz["outputs"].dtype == np.int16 and npz["outputs"].shape == (s["samples"], 2)


def test_dumps_replay_on_the_model(report, built):
    """What a dump holds is enough to replay the ISR elsewhere: the model reproduces it."""
    s = next(s for s in report.scenarios if s.name == "sudden_disturbance")
    assert np.array_equal(intmodel.run(built.program, s.record.isr_in).outputs, s.record.isr_out)
