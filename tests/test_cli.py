"""The command line: JSON contracts, exit codes, the main job."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from conftest import EXAMPLE
from codegen.harness.lanes import LANES


def servogen(*args, cwd):
    return subprocess.run([sys.executable, "-m", "codegen", *args], capture_output=True, text=True, cwd=cwd)


def _blocks_are_well_formed(doc):
    for block in doc["blocks"].values():
        assert {"kind", "fs_hz", "zpk", "sos"} <= set(block)
        assert set(block["zpk"]) == {"z", "p", "k"}
        assert all(len(r) == 2 for r in block["zpk"]["z"] + block["zpk"]["p"])
        assert all(len(row) == 6 for row in block["sos"])


def test_design_json_contract(tmp_path):
    proc = servogen("design", "--json", "-", cwd=tmp_path)   # default CONFIG is the shipped drive
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["drive"] == "mini_odd" and doc["fs_hz"] == 54000.0
    assert set(doc["loops"]) == {"vcm", "pzt", "dual"}
    for loop in doc["loops"].values():
        assert {"gain_margin_db", "phase_margin_deg", "crossover_hz"} <= set(loop)
        assert loop["gain_margin_db"] >= 6.0 and loop["phase_margin_deg"] >= 30.0
    assert set(doc["blocks"]) == {"vcm_2dof_model", "vcm_dob", "pzt_lead", "vcm_2dof_ff", "ff_error", "vcm_zpetc",
                                  "pzt_zpetc"}
    # the error's learning FIR Q Q', shared by both ZPETCs: the two Herrmann filters the report names
    from codegen.design.learning import herrmann_taps
    z = doc["zpetc"]
    taps = doc["blocks"]["ff_error"]["prefilter_taps"]
    want = np.convolve(herrmann_taps(z["q_filter"]["herrmann_k"], z["q_filter"]["herrmann_l"]),
                       herrmann_taps(z["increment_filter"]["herrmann_k"], z["increment_filter"]["herrmann_l"]))
    assert len(taps) == z["error_filter_taps"] == len(want) and abs(sum(taps) - 1) < 1e-12
    np.testing.assert_allclose(taps, want, rtol=0, atol=1e-15)
    _blocks_are_well_formed(doc)
    # the ZPET feed-forward (issue 4), of the reduced closed-loop models (vcm/pzt_model_order)
    for name, preview in (("vcm_zpetc", 2), ("pzt_zpetc", 3)):     # learning samples at fs / 10
        block = doc["blocks"][name]
        assert block["preview_steps"] == preview and isinstance(block["preview_steps"], int)
        assert block["unacceptable_zeros"] and all(math.hypot(*z) >= 1.0 for z in block["unacceptable_zeros"])
    assert doc["zpetc"]["paths"]["vcm"]["preview_steps"] == 2
    assert doc["zpetc"]["decimation"] == 10 and doc["zpetc"]["slots_per_revolution"] == 30
    assert doc["zpetc"]["paths"]["vcm"]["reduction"]["error_max"] <= doc["zpetc"]["paths"]["vcm"]["reduction"]["error_bound"]
    # The DOB's two zeros of 1 - g N_r at DC are two poles at exactly z = 1 (a double integrator).
    assert doc["blocks"]["vcm_dob"]["zpk"]["p"].count([1.0, 0.0]) == 2
    assert doc["sensitivity_db_at_100_rad_s"] <= -60.0
    robust = doc["robust"]
    assert robust["ks_scale"] == [0.8, 1.2] and robust["all_stable"] is True
    assert 0 < robust["hinf_Ein_g"] < 1
    assert 0 < robust["disturbance_norm"] < robust["disturbance_eps"] == 0.01
    assert [row["quantity"] for row in doc["thesis_comparison"]][0] == "|S(j100 rad/s)|"
    # the linear shock (codegen.design.transient): the shock scenario's 7.0 V, 1 ms pulse, the VCM beyond its
    # DAC and the PZT within its own, the tail's slowest pole inside the unit circle
    shock = doc["shock_linear"]
    assert shock["amplitude"] == 7.0 and shock["width_s"] == 1e-3 and 0 < shock["slowest_pole_radius"] < 1
    assert shock["command_peak_fs"]["vcm"] > 1.0 > shock["command_peak_fs"]["pzt"] > 0
    assert shock["command_peak"]["pzt"] == pytest.approx(shock["command_peak_fs"]["pzt"] * 60.0)


def test_design_json_of_the_pid_baseline(tmp_path):
    from conftest import pid_text
    cfg = tmp_path / "pid.toml"
    cfg.write_text(pid_text(), encoding="utf-8")
    proc = servogen("design", str(cfg), "--json", "-", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["loops"]["vcm"]["crossover_hz"] == 150.0
    assert doc["loops"]["dual"]["crossover_hz"] == 1500.0
    assert set(doc["blocks"]) == {"vcm_pid", "pzt_pid"}
    _blocks_are_well_formed(doc)
    # The VCM PID has its integrator: a pole at exactly z = 1.
    assert [1.0, 0.0] in doc["blocks"]["vcm_pid"]["zpk"]["p"]
    assert "robust" not in doc


def test_design_sos_and_zpk_describe_the_same_filter(tmp_path):
    import numpy as np
    import scipy.signal as sig
    doc = json.loads(servogen("design", str(EXAMPLE), "--json", "-", cwd=tmp_path).stdout)
    for block in doc["blocks"].values():
        z = np.array([complex(*r) for r in block["zpk"]["z"]])
        p = np.array([complex(*r) for r in block["zpk"]["p"]])
        w, h_zpk = sig.freqz_zpk(z, p, block["zpk"]["k"], worN=np.linspace(0.01, 3.1, 200))
        _, h_sos = sig.sosfreqz(np.array(block["sos"]), worN=w)
        assert np.allclose(h_zpk, h_sos, rtol=1e-8)


def test_run_writes_everything_under_build_drive(tmp_path):
    proc = servogen("run", "--cache-dir", str(tmp_path / "cache"), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "build" / "mini_odd"
    assert {p.name for p in out.iterdir()} >= {"servo.h", "servo.c", "servogen_fixed.h", "design.json",
                                              "verify.json", "dump"}
    assert "PASS" in proc.stdout and "0 mismatches" in proc.stdout
    verify = json.loads((out / "verify.json").read_text())
    assert verify["total_mismatches"] == 0 and verify["passed"]
    leftovers = [p.name for p in (tmp_path / "build").iterdir() if p.name != "mini_odd"]
    assert not leftovers


def test_version_and_usage_errors(tmp_path):
    proc = servogen("--version", cwd=tmp_path)
    assert proc.returncode == 0 and proc.stdout.startswith("servogen ")
    proc = servogen("frobnicate", cwd=tmp_path)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    proc = servogen("generate", cwd=tmp_path)   # -o is required
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def test_bench_json_contract(tmp_path):
    """servogen bench prints figures measured in one run; the test checks the contract, never a time."""
    proc = servogen("bench", "--json", "-", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert {"closed_loop_samples_per_s", "python_control_samples_per_s", "ratio", "integer_model_samples_per_s",
            "stages_s"} <= set(doc)
    assert set(doc["stages_s"]) == {"design", "generate", "compile", "verify"}
    assert all(v > 0 for v in doc["stages_s"].values())
    assert doc["closed_loop_samples_per_s"] > 0 and doc["python_control_samples_per_s"] > 0
    assert doc["ratio"] == doc["closed_loop_samples_per_s"] / doc["python_control_samples_per_s"]
    assert doc["samples"] == 216000 and doc["scenario"] == "periodic_disturbance"
    assert doc["sweep_batch"] >= 2 and doc["sweep_samples_per_s"] > 0
    assert doc["sweep_lanes"] in (1, LANES) and doc["sweep_batch"] % doc["sweep_lanes"] == 0
    assert doc["sweep_ratio"] == doc["sweep_samples_per_s"] / doc["python_control_closed_loop_samples_per_s"]
    assert doc["python_control_closed_loop_states"] > 8      # controller and both delayed plants
    assert doc["isr_replay_calls_per_s"] > 0 and doc["plants_samples_per_s"] > 0
