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

SCENARIOS = ["step", "sudden_disturbance", "periodic_disturbance", "noise", "saturation", "shock", "slow_bias"]


def test_bit_exact_over_half_a_million_samples(report):
    assert [s.name for s in report.scenarios] == SCENARIOS
    assert report.total_samples >= 500_000
    assert report.total_mismatches == 0
    for s in report.scenarios:
        assert s.first_mismatch is None
        for actuator in ("vcm", "pzt"):
            assert s.dac_error_lsb[actuator]["max"] <= 1, (s.name, actuator)
    assert report.passed


def test_the_state_layout_is_the_compilers(built, harness, pid_built, pid_harness):
    """The header's byte count is the size gcc laid out.  (The member offsets are checked by every
    verify run: a wrong one reads another member's bytes, a state mismatch.)"""
    for b, h in ((built, harness), (pid_built, pid_harness)):
        assert int(h.lib.sg_state_size()) == b.program.state_bytes
        assert f"State: {b.program.state_bytes} bytes of RAM" in b.files["servo.h"]


def test_the_pid_baseline_is_bit_exact_too(pid_report):
    assert pid_report.total_mismatches == 0 and pid_report.passed
    assert pid_report.max_lsb <= 1


def _clips_without_wrapping(report, actuators=("vcm", "pzt")):
    """The DACs clip, and no output ever sits off the rail its float twin is beyond (with the
    supervisor, only until it releases them: a few hundred calls)."""
    sat = next(s for s in report.scenarios if s.name == "saturation")
    for a in actuators:
        assert sat.metrics[f"{a}_saturated_fraction"] > 2e-4, a
    assert sat.metrics["wrapped_samples"] == 0
    return sat


def test_saturation_clips_and_never_wraps(report, pid_report):
    _clips_without_wrapping(report)
    # The PID (its PZT on the rails; its VCM, released by the supervisor first, never) never even
    # swings rail to rail in one sample (a wrap would).
    jumps = np.abs(np.diff(_clips_without_wrapping(pid_report, ("pzt",)).record.isr_out.astype(np.int64), axis=0))
    assert np.max(jumps[:, 0]) < 16383 and np.max(jumps[:, 1]) < 16383
    # Both recover once the disturbances end, the robust servo within issue 14's 10 ms (the error
    # within 1% of the ADC range for good): the supervisor releases the actuators while the error
    # sits at an ADC rail (the loop is blind there, and without it the robust servo limit-cycles
    # between the rails), and servos again from zero state once the error is back in range.
    robust = _clips_without_wrapping(report).metrics
    assert robust["recovery_time_s"] is not None and robust["recovery_time_s"] <= 10e-3
    pid = _clips_without_wrapping(pid_report, ("pzt",)).metrics
    assert pid["recovery_time_s"] is not None
    for m in (robust, pid):
        assert 0 < m["recovery_mode_fraction"] < 1


def test_the_issue_targets_in_the_same_run(report):
    """2DOF settling <= 2 ms and faster than the feedback alone; sudden-disturbance
    peak: proposed < robust < PID (thesis Fig. 6.9, 6.11)."""
    by = {s.name: s.metrics for s in report.scenarios}
    settle = by["step"]["settling_time_s"]
    assert settle["two_dof"] is not None and settle["two_dof"] <= 2e-3
    assert settle["feedback"] is not None and settle["two_dof"] < settle["feedback"]
    peak = by["sudden_disturbance"]["peak_error_m"]
    assert peak["proposed"] < peak["robust"] < peak["pid"]
    assert set(by["sudden_disturbance"]["recovery_time_s"]) == {"proposed", "robust", "pid"}
    assert set(by["step"]["overshoot"]) == {"two_dof", "feedback"}
    # Issue [3/4]: the ZPET converges within the thesis' 7 ms of the learning's start (the gate at two
    # revolutions from reset), well before it does from rest.
    after = by["periodic_disturbance"]["converged_after_learning_s"]["zpet_ff"]
    assert after is not None and 0 < after <= 7e-3 < by["periodic_disturbance"]["converged_time_s"]["zpet_ff"]


def test_scenarios_exercise_what_they_claim(report, built):
    by = {s.name: s for s in report.scenarios}
    assert by["sudden_disturbance"].metrics["peak_error_m"]["proposed"] > 10 * built.drive.adc.lsb_m
    assert by["sudden_disturbance"].metrics["recovery_time_s"]["proposed"] is not None
    assert by["periodic_disturbance"].metrics["residual_rms"]["zpet_ff"] > 0
    # The step is taken by the 2DOF feed-forward without saturating the VCM.
    step_out = by["step"].record.isr_out[:, 0].astype(np.int64)
    assert np.max(np.abs(step_out)) < (1 << (built.drive.dac.vcm.bits - 1)) - 1
    # The closed loop stays inside the ADC range except in the faults that throw the spot out of it;
    # slow_bias is the fault inside it: the VCM DAC on its rail with the ADC in range.
    beyond = {"saturation", "shock"}
    for s in built.drive.scenarios:
        inside = np.max(np.abs(by[s.name].record.isr_in[:, 0])) < (1 << (built.drive.adc.bits - 1)) - 1
        assert inside != (s.name in beyond), s.name
    assert {s.name for s in built.drive.scenarios if s.fault} == beyond | {"slow_bias"}
    assert by["slow_bias"].metrics["vcm_saturated_fraction"] > 0.05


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


def test_a_convergence_must_hold_for_its_window():
    """The periodic residual's convergence time counts only if the error then stays within its band
    for a whole revolution to the end of the record: the feedback alone, entering the 1 % band in
    its last samples, has not converged (it printed 'feedback 4', the record's end, before)."""
    from codegen.verify.metrics import _settle_index
    err = np.ones(1000)
    err[-5:] = 0.0
    assert _settle_index(err, 0.5, 0) == 995                    # the steps' and recoveries' rule
    assert _settle_index(err, 0.5, 0, hold=100) is None         # the periodic residual's
    err[-200:] = 0.0
    assert _settle_index(err, 0.5, 0, hold=100) == 800
