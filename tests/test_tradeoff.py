"""The sensor-noise drive (codegen/design/noise.py) and `servogen tradeoff` (issue [3/4])."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from codegen.design import design
from codegen.design.noise import qfilter_tradeoff, sensor_noise_drive, sensor_noise_rms
from codegen.design.transient import linear_shock, pulse_tail, shock_pulse
from codegen.harness.loop import run_closed_loop
from codegen.spec import PoleTarget, Shape
from codegen.tradeoff import best
from codegen.verify.scenarios import sample
from conftest import ROOT


def test_the_analytic_noise_drive_is_what_the_compiled_loop_measures(built, report):
    """sigma ||K_a S||_2 against the ISR's DAC RMS with the noise scenario's sensor noise alone in its
    own closed loop: within 5% (the ISR adds its ZPET feed-forward and its quantisation)."""
    sigma, scenario = sensor_noise_rms(built.drive)
    assert scenario == "noise" and sigma == pytest.approx(100e-9)
    analytic = sensor_noise_drive(built.design, sigma)
    measured = next(s for s in report.scenarios if s.name == "noise").metrics
    for a in ("vcm", "pzt"):
        assert analytic[a] == pytest.approx(measured[f"sensor_noise_{a}_drive_rms"], rel=0.05), a


def test_a_lower_qfilter_cutoff_trades_drive_for_rejection(built):
    """Down the Q-filter cutoff the VCM drive falls and |S(j100)| rises; at 2 kHz a floor is missed
    and the row says which; the least drive meeting everything is chosen."""
    rows = qfilter_tradeoff(built.drive, built.plants, (1400.0, 1500.0, 2000.0), design)
    low, shipped, refused = rows
    assert low["designed"] and shipped["designed"] and not refused["designed"]
    assert "controller.robust.gain_margin_db" in refused["reason"]
    assert low["vcm_drive_rms"] < shipped["vcm_drive_rms"] and low["s_100_db"] > shipped["s_100_db"]
    assert shipped["loops"]["vcm"]["crossover_hz"] == pytest.approx(
        built.design.loops["vcm"].crossover_hz, abs=0.1)
    assert best(rows) is low


def test_the_linear_shock_tail_is_what_the_compiled_loop_does(built, harness):
    """pulse_tail against the ISR in closed loop with the shock scenario's pulse alone, small enough that
    the ADC does not clip (2.5 V, half the shipped pulse's DAC full scale): the third revolution after the pulse over the first, within 3%; and
    the slowest closed-loop pole bounds it (its decay over two revolutions is no faster than the tail)."""
    drive = built.drive
    tail = pulse_tail(built.design, shock_pulse(drive)[0])
    scenario = next(s for s in drive.scenarios if s.name == "shock")
    pulse = next(s for s in scenario.signals if s.shape is Shape.HALF_SINE)
    assert shock_pulse(drive)[0] == pytest.approx(1e-3)
    sig = sample(dataclasses.replace(scenario, signals=(dataclasses.replace(pulse, amplitudes=(2.5,)),)),
                 drive.sample_rate_hz)
    err = run_closed_loop(harness, drive, built.plants.vcm, built.plants.pzt, sig).error_m
    fs, rev = drive.sample_rate_hz, int(round(drive.samples_per_revolution))
    end = int(np.ceil(pulse.until_s * fs))
    rms = [np.sqrt(np.mean(err[end + j * rev:end + (j + 1) * rev] ** 2)) for j in (0, 2)]
    assert 1e-6 < rms[0] < 0.5 * drive.adc.full_scale_m   # far above the 2.44 nm LSB, in range
    assert tail["tail_ratio"] == pytest.approx(rms[1] / rms[0], rel=0.03)
    assert 0 < tail["slowest_pole_radius"] < 1
    assert tail["slowest_pole_radius"] ** (2 * rev) < 3 * tail["tail_ratio"]
    assert tail["slowest_pole_tau_s"] == pytest.approx(-1 / (fs * np.log(tail["slowest_pole_radius"])))


def test_the_linear_shock_command_peaks_are_what_the_compiled_loop_drives(built, harness):
    """pulse_tail's command peaks (the stroke a design asks of each actuator in a shock) against the ISR's
    DAC codes with the same unclipped 2.5 V pulse: within 3% on both actuators, and nothing saturated.  For
    the shipped 7.0 V pulse the VCM's linear command is beyond its 5 V and the PZT's within its 60 V, which
    is what `verify` sees (the VCM on its rail, pzt_saturated_fraction 0)."""
    drive = built.drive
    scenario = next(s for s in drive.scenarios if s.name == "shock")
    pulse = next(s for s in scenario.signals if s.shape is Shape.HALF_SINE)
    linear = pulse_tail(built.design, shock_pulse(drive)[0], amplitude=2.5)
    sig = sample(dataclasses.replace(scenario, signals=(dataclasses.replace(pulse, amplitudes=(2.5,)),)),
                 drive.sample_rate_hz)
    codes = run_closed_loop(harness, drive, built.plants.vcm, built.plants.pzt, sig).isr_out
    for i, a in enumerate(("vcm", "pzt")):
        peak = float(np.max(np.abs(codes[:, i]))) * drive.dac[a].lsb
        assert peak < 0.9 * drive.dac[a].full_scale
        assert linear["command_peak"][a] == pytest.approx(peak, rel=0.03), a
        assert linear["command_peak_fs"][a] == pytest.approx(linear["command_peak"][a] / drive.dac[a].full_scale)
    shipped = linear_shock(built.design)["command_peak_fs"]
    assert pulse.amplitudes[0] == pytest.approx(7.0)
    assert shipped["vcm"] > 1.0 > shipped["pzt"]


def test_the_tradeoff_varies_the_feedback_pole(built):
    """--vcm-feedback-poles / --vcm-observer-poles: each F pole with each L pole at each cutoff; the
    config's poles give the config's design; a better damped F pole misses a margin floor at 1.5 kHz."""
    shipped = built.drive.controller.robust.vcm.feedback.poles[0]
    rows = qfilter_tradeoff(built.drive, built.plants, (1500.0,), design,
                            (shipped, PoleTarget(150.0, 0.7)), (None, PoleTarget(300.0, 0.6)))
    same, _, damped, _ = rows
    assert [r.get("observer_pole") for r in rows] == [None, {"freq_hz": 300.0, "damping": 0.6}] * 2
    assert same["feedback_pole"] == {"freq_hz": 150.0, "damping": 0.5} and same["designed"]
    assert same["shock_tail"]["tail_ratio"] == pytest.approx(pulse_tail(built.design, 1e-3)["tail_ratio"])
    assert same["loops"]["dual"]["crossover_hz"] == pytest.approx(built.design.loops["dual"].crossover_hz, abs=0.1)
    assert not damped["designed"] and "phase_margin_deg" in damped["reason"]


def test_tradeoff_cli_refuses_bad_cutoffs(tmp_path):
    run = subprocess.run([sys.executable, "-m", "codegen", "tradeoff", "--cutoffs", "1400,abc"],
                         capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 2 and run.stderr.count("\n") == 1 and "--cutoffs" in run.stderr
    run = subprocess.run([sys.executable, "-m", "codegen", "tradeoff", "--cutoffs", "30000"],
                         capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 2 and "--cutoffs" in run.stderr and "Traceback" not in run.stderr
    for flag, bad in (("--vcm-feedback-poles", "150"), ("--vcm-feedback-poles", "150:1.2"),
                      ("--vcm-observer-poles", "x:0.5"), ("--vcm-observer-poles", "-200:0.5"),
                      ("--pzt-crossovers", "1500,abc"), ("--pzt-crossovers", "0"), ("--pzt-crossovers", "27000")):
        run = subprocess.run([sys.executable, "-m", "codegen", "tradeoff", flag, bad],
                             capture_output=True, text=True, cwd=tmp_path)
        assert run.returncode == 2 and run.stderr.count("\n") == 1 and flag in run.stderr, bad


def test_tradeoff_json(tmp_path):
    run = subprocess.run([sys.executable, "-m", "codegen", "tradeoff", str(ROOT / "examples" / "mini_odd.toml"),
                          "--cutoffs", "1500", "--json", "-"], capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    doc = json.loads(run.stdout)
    assert doc["best_cutoff_hz"] == 1500.0 and doc["rows"][0]["vcm_drive_rms"] > 0
    assert doc["best_feedback_pole"] is None and doc["best_observer_pole"] is None and 0 < doc["rows"][0]["shock_tail"]["tail_ratio"] < 1
    assert doc["best_pzt_crossover_hz"] is None and "pzt_crossover_hz" not in doc["rows"][0]
    assert 0 < doc["rows"][0]["shock_tail"]["command_peak_fs"]["pzt"] < 1 < doc["rows"][0]["shock_tail"]["command_peak_fs"]["vcm"]
