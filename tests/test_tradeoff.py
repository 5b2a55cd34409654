"""The sensor-noise drive (codegen/design/noise.py) and `servogen tradeoff` (issue [3/4])."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from codegen.design import design
from codegen.design.noise import qfilter_tradeoff, sensor_noise_drive, sensor_noise_rms
from codegen.tradeoff import best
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


def test_tradeoff_cli_refuses_bad_cutoffs(tmp_path):
    run = subprocess.run([sys.executable, "-m", "codegen", "tradeoff", "--cutoffs", "1400,abc"],
                         capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 2 and run.stderr.count("\n") == 1 and "--cutoffs" in run.stderr
    run = subprocess.run([sys.executable, "-m", "codegen", "tradeoff", "--cutoffs", "30000"],
                         capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 2 and "--cutoffs" in run.stderr and "Traceback" not in run.stderr


def test_tradeoff_json(tmp_path):
    run = subprocess.run([sys.executable, "-m", "codegen", "tradeoff", str(ROOT / "examples" / "mini_odd.toml"),
                          "--cutoffs", "1500", "--json", "-"], capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    doc = json.loads(run.stdout)
    assert doc["best_cutoff_hz"] == 1500.0 and doc["rows"][0]["vcm_drive_rms"] > 0
