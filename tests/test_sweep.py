"""servogen sweep (issue 15): variants, the batched closed loop, the linear checks, Dask.

The sweep's promises: a variant's row depends on the variant only (not on the batch, the worker,
the worker count or a worker lost mid-run), its plants move as the physics says, its linear
figures are the design's, and its closed loop is bit for bit the single-plant loop's.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from codegen.design.loops import analyze_loop
from codegen.errors import ConfigError
from codegen.harness.loop import LoopVariant, run_closed_loop, run_closed_loop_batch
from codegen.spec import ACTUATORS, PerActuator, Spread
from codegen.sweep.linear import linear_figures, loop_grid_for
from codegen.sweep.run import sweep, table_csv
from codegen.sweep.variants import Variant, draw, parameters, variant_plants
from codegen.verify.scenarios import sample

ROOT = Path(__file__).resolve().parents[1]


def _with_sweep(built, **changes):
    """The shipped build with its drive's [sweep] changed (the C and the design are the same)."""
    drive = dataclasses.replace(built.drive, sweep=dataclasses.replace(built.drive.sweep, **changes))
    return dataclasses.replace(built, drive=drive)


def _factors(params, **named) -> tuple[float, ...]:
    return tuple(named.get(p.name, 1.0) for p in params)


def test_variant_plants_move_as_the_physics_says(built) -> None:
    """Factor 1 is the nominal plant; the spring constant scales the dominant mode's w0^2 with D/M
    kept; a mode's frequency moves its pole pair and keeps the zpk gain (DC gain / f^2); the gain
    scales the response."""
    drive, nominal = built.drive, built.plants
    params = parameters(drive, nominal)
    names = [p.name for p in params]
    assert names[:6] == ["vcm_spring", "vcm_mode1_freq", "vcm_mode1_damping", "vcm_mode2_freq",
                         "vcm_mode2_damping", "vcm_gain"]
    w = np.geomspace(2 * np.pi * 5, 2 * np.pi * 20000, 400)
    same = variant_plants(drive, nominal, params, Variant(0, _factors(params, vcm_gain=1.0 + 1e-15)))
    assert np.max(np.abs(same.vcm.dresponse(w) / nominal.vcm.dresponse(w) - 1)) < 1e-9
    top = sorted((p for p in nominal.vcm.poles if p.imag > 0), key=abs)[0]
    sprung = variant_plants(drive, nominal, params, Variant(0, _factors(params, vcm_spring=1.2))).vcm
    moved = sorted((p for p in sprung.poles if p.imag > 0), key=abs)[0]
    assert abs(abs(moved) ** 2 / abs(top) ** 2 - 1.2) < 1e-12           # w0^2 -> 1.2 w0^2
    assert abs(moved.real / top.real - 1.0) < 1e-12                     # D / M = -2 Re p kept
    assert sprung.dc_gain == pytest.approx(nominal.vcm.dc_gain / 1.2, rel=1e-9)
    stiff = variant_plants(drive, nominal, params, Variant(0, _factors(params, pzt_mode2_freq=1.05))).pzt
    assert stiff.gain == pytest.approx(nominal.pzt.gain, rel=1e-12)
    assert sorted(abs(p) for p in stiff.poles)[-1] == pytest.approx(sorted(abs(p) for p in nominal.pzt.poles)[-1] * 1.05)
    louder = variant_plants(drive, nominal, params, Variant(0, _factors(params, pzt_gain=0.9))).pzt
    assert np.allclose(louder.dresponse(w) / nominal.pzt.dresponse(w), 0.9, rtol=1e-9)


def test_draws_are_seeded_stratified_and_within_their_spreads(built) -> None:
    """The same seed gives the same variants; a Latin hypercube puts one variant in each of the n
    strata of every varying factor; every factor lies within its spread; another seed differs."""
    drive, nominal = built.drive, built.plants
    params = parameters(drive, nominal)
    a, b = draw(drive, params, 50, 7), draw(drive, params, 50, 7)
    assert a == b
    assert draw(drive, params, 50, 8) != a
    factors = np.array([v.factors for v in a])
    for i, p in enumerate(params):
        col = factors[:, i]
        if not p.spread.varies:
            assert np.all(col == 1.0)
            continue
        assert np.all((col >= p.spread.lo) & (col <= p.spread.hi)), p.name
        strata = np.floor((col - p.spread.lo) / (p.spread.hi - p.spread.lo) * 50).astype(int)
        assert sorted(strata) == list(range(50)), p.name
    normal = dataclasses.replace(drive, sweep=dataclasses.replace(
        drive.sweep, method="random", sensor_gain=Spread("normal", 0.9, 1.1, 1.0, 0.03)))
    gains = np.array([v.factors[-1] for v in draw(normal, parameters(normal, nominal), 400, 1)])
    assert np.all((gains >= 0.9) & (gains <= 1.1)) and abs(np.std(gains) - 0.03) < 0.005


def test_batched_closed_loop_is_the_single_loop_bit_for_bit(built, harness) -> None:
    """K different plants stepped together give, plant by plant, exactly what each gives alone:
    codes, positions, errors; the status is the open-loop replay's."""
    from codegen.harness.loop import replay_status
    drive = built.drive
    params = parameters(drive, built.plants)
    variants = draw(drive, params, 3, 11)
    plants = [variant_plants(drive, built.plants, params, v) for v in variants]
    scenario = next(s for s in drive.scenarios if s.name == "sudden_disturbance")
    sig = sample(scenario, drive.sample_rate_hz)
    loops = [LoopVariant(p.vcm, p.pzt) for p in plants] + [LoopVariant(built.plants.vcm, built.plants.pzt)]
    batch = run_closed_loop_batch(harness, drive, loops, sig)
    for loop, rec in zip(loops, batch):
        alone = run_closed_loop(harness, drive, loop.vcm, loop.pzt, sig)
        for field in ("isr_in", "isr_out", "position_m", "error_m"):
            assert np.array_equal(getattr(rec, field), getattr(alone, field)), field
        assert np.array_equal(rec.status, replay_status(harness, rec.isr_in))
    assert not np.array_equal(batch[0].isr_out, batch[1].isr_out)     # the plants do differ


def test_sensor_gain_and_delay_change_the_loop(built, harness) -> None:
    """A variant's sensor gain scales the error the ADC sees; its own delay is its own."""
    drive = built.drive
    scenario = next(s for s in drive.scenarios if s.name == "step")
    sig = sample(scenario, drive.sample_rate_hz)
    v, p = built.plants.vcm, built.plants.pzt
    nominal, hot, late = run_closed_loop_batch(harness, drive, [LoopVariant(v, p), LoopVariant(v, p, 1.1),
                                                                LoopVariant(v, p, 1.0, 2)], sig)
    k = int(np.ceil(0.01 * drive.sample_rate_hz))       # the step's first sample: the error is the step
    assert hot.error_m[k] == pytest.approx(1.1 * nominal.error_m[k], rel=1e-12)
    assert not np.array_equal(late.isr_out, nominal.isr_out)


def test_linear_figures_are_the_designs(built) -> None:
    """On the nominal plants the sweep's margins are the design's; on drawn variants they equal
    analyze_loop's (python-control's FRD margins united with the dense grid) to 1e-9."""
    drive = built.drive
    blocks = PerActuator(*(built.design.controller.feedback(a) for a in ACTUATORS))
    grid = loop_grid_for(blocks, drive.computation_delay, drive.sample_rate_hz)
    figures = linear_figures(grid, built.plants)
    for loop, m in built.design.loops.items():
        assert figures[f"{loop}_phase_margin_deg"] == pytest.approx(abs(m.phase_margin_deg), abs=1e-9)
        assert figures[f"{loop}_gain_margin_db"] == pytest.approx(m.gain_margin_db, abs=1e-9)
        assert figures[f"{loop}_crossover_hz"] == pytest.approx(m.crossover_hz, rel=1e-9)
        assert figures[f"{loop}_stable"] is m.closed_loop_stable
    assert figures["s100_db"] == pytest.approx(built.design.sensitivity_db_at_100_rad_s, abs=1e-9)
    params = parameters(drive, built.plants)
    for variant in draw(drive, params, 3, 5):
        plants = variant_plants(drive, built.plants, params, variant)
        figures = linear_figures(grid, plants)
        paths = {"vcm": [(blocks.vcm, plants.vcm)], "pzt": [(blocks.pzt, plants.pzt)],
                 "dual": [(blocks.vcm, plants.vcm), (blocks.pzt, plants.pzt)]}
        for loop, p in paths.items():
            m = analyze_loop(p, drive.computation_delay, drive.sample_rate_hz)
            assert figures[f"{loop}_phase_margin_deg"] == pytest.approx(abs(m.phase_margin_deg), abs=1e-9)
            assert figures[f"{loop}_gain_margin_db"] == pytest.approx(m.gain_margin_db, abs=1e-9)
            assert figures[f"{loop}_max_closed_loop_pole"] == pytest.approx(m.max_closed_loop_pole, abs=1e-12)


@pytest.fixture(scope="module")
def serial(built, cache_dir):
    """The shipped [sweep] (its spread and its scenarios), 200 variants in this process: the
    reference every other run must equal."""
    return sweep(_with_sweep(built, batch=4), 200, 3, workers=0, cache_dir=str(cache_dir))


def test_sweep_rows_and_summary(serial, built) -> None:
    """Every variant has its row, in index order; the nominal's figures are the design's; the
    summary's yields count the rows' criteria and its worst variant is the table's extreme."""
    rows = serial.rows
    assert [r["index"] for r in rows] == list(range(200))
    assert serial.nominal["dual_phase_margin_deg"] == pytest.approx(abs(built.design.loops["dual"].phase_margin_deg),
                                                                    rel=1e-11)
    assert serial.nominal["passes"]
    s = serial.summary
    assert s["yields"]["passes"] == sum(r["passes"] for r in rows) / 200
    assert 0.0 < s["yields"]["passes"] < 1.0      # the spread does reach past the margins' floors
    worst = s["worst"]["dual_phase_margin_deg"]
    assert worst["value"] == min(r["dual_phase_margin_deg"] for r in rows)
    assert rows[worst["index"]]["dual_phase_margin_deg"] == worst["value"]
    failing = [r for r in rows if not r["meets_floors"]]
    assert all(r["dual_phase_margin_deg"] < 30 or r["vcm_phase_margin_deg"] < 30 or r["dual_gain_margin_db"] < 6
               or r["vcm_gain_margin_db"] < 6 or r["pzt_gain_margin_db"] < 6 or r["s100_db"] > -60 for r in failing)
    assert all(r[f"{name}.overflows"] == 0 for r in rows for name in built.drive.sweep.scenarios)   # the wrap check
    text = table_csv(rows)
    assert text.count("\n") == 201 and text.splitlines()[0].startswith("index,vcm_spring,")


def test_two_workers_give_the_serial_table(serial, built, cache_dir) -> None:
    """An embedded 2-worker LocalCluster, other batches: the same table, byte for byte."""
    parallel = sweep(_with_sweep(built, batch=16), 200, 3, workers=2, cache_dir=str(cache_dir))
    assert table_csv(parallel.rows) == table_csv(serial.rows)
    assert parallel.summary["workers"] == 2


def test_without_the_wrap_check_the_lanes_give_the_same_rows(serial, built, cache_dir) -> None:
    """[sweep] wrap_check = false runs the lane-parallel loop (two lane groups, the second partly
    filled): every row is the checked serial run's, but for the overflow counts it no longer has."""
    unchecked = sweep(_with_sweep(built, batch=40, wrap_check=False), 200, 3, workers=0, cache_dir=str(cache_dir))
    assert unchecked.summary["wrap_check"] is False and serial.summary["wrap_check"] is True
    for a, b in zip(unchecked.rows, serial.rows, strict=True):
        assert a == {k: v for k, v in b.items() if not k.endswith(".overflows")}


def test_a_worker_killed_mid_run_loses_and_duplicates_nothing(serial, built, cache_dir) -> None:
    """A worker process killed (SIGKILL) while the sweep runs on a cluster given by --scheduler:
    Dask runs its tasks again elsewhere, and the table is still the serial one."""
    from distributed import Client, LocalCluster
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        pids = client.run(os.getpid)
        out: dict = {}
        job = _with_sweep(built, batch=2)    # 100 tasks: the kill lands mid-run
        thread = threading.Thread(target=lambda: out.update(result=sweep(
            job, 200, 3, scheduler=cluster.scheduler_address, cache_dir=str(cache_dir))))
        thread.start()

        def done() -> int:
            return client.run_on_scheduler(lambda dask_scheduler: sum(
                1 for key, ts in dask_scheduler.tasks.items() if "servogen-sweep-batch" in str(key)
                and ts.state == "memory"))
        deadline = time.monotonic() + 300
        while done() < 5 and time.monotonic() < deadline:
            time.sleep(0.05)
        at_kill = done()
        os.kill(next(iter(pids.values())), signal.SIGKILL)
        thread.join(timeout=600)
        assert "result" in out, "the sweep did not finish after the worker was killed"
        assert 5 <= at_kill < 100, at_kill
        assert set(client.run(os.getpid).values()) != set(pids.values())    # the nanny started a new one
    assert table_csv(out["result"].rows) == table_csv(serial.rows)


def test_the_wrap_check_counts_every_signed_overflow(built, harness, cache_dir) -> None:
    """The sweep's harness (built with the overflow check) runs the shipped ISR to the same codes
    with 0 overflows, also in the saturation scenario; an ISR with an injected int32 overflow is
    counted, for its own plant only."""
    from codegen.harness.build import build_harness
    drive = built.drive
    checked = build_harness(built.files, drive.prefix, cache_dir, overflow_check=True)
    assert checked.overflow_checked and checked.key != harness.key
    sig = sample(next(s for s in drive.scenarios if s.name == "saturation"), drive.sample_rate_hz)
    loops = [LoopVariant(built.plants.vcm, built.plants.pzt), LoopVariant(built.plants.vcm, built.plants.pzt, 0.0)]
    plain, counted = (run_closed_loop_batch(h, drive, loops, sig) for h in (harness, checked))
    assert plain[0].overflows is None
    for a, b in zip(plain, counted):
        assert np.array_equal(a.isr_out, b.isr_out) and b.overflows == 0
    line = "    const int32_t reference = sg_clamp32((int32_t)in->reference"
    assert built.files["servo.c"].count(line) == 1
    wrapping = dict(built.files, **{"servo.c": built.files["servo.c"].replace(
        line, "    volatile int32_t wrapped = (int32_t)(in->error * 300000);   /* beyond int32 from |e| = 7159 */\n"
              "    (void)wrapped;\n" + line)})
    bad = build_harness(wrapping, drive.prefix, cache_dir, overflow_check=True)
    railed, blind = run_closed_loop_batch(bad, drive, loops, sig)      # sensor gain 0: the error stays 0
    assert railed.overflows == int(np.sum(np.abs(railed.isr_in[:, 0].astype(int)) * 300000 > 2 ** 31 - 1)) > 0
    assert blind.overflows == 0


def test_named_robustness_cases_are_run_as_variants(built, cache_dir) -> None:
    """[robustness] cases join the sweep by name: a case with the VCM's gain 5 % up has the VCM
    loop's gain margin 20 log10(1.05) dB below the nominal's, its crossover above it."""
    from codegen.spec import PlantVariation, RobustnessCase
    hot = RobustnessCase(name="hot", vcm=PlantVariation(gain_scale=1.05), pzt=PlantVariation())
    job = dataclasses.replace(built, drive=dataclasses.replace(
        built.drive, cases=(hot,), sweep=dataclasses.replace(built.drive.sweep, scenarios=("step",))))
    result = sweep(job, 2, 0, workers=0, cache_dir=str(cache_dir))
    case, nominal = result.summary["cases"]["hot"], result.nominal
    assert case["vcm_gain_margin_db"] == pytest.approx(nominal["vcm_gain_margin_db"] - 20 * math.log10(1.05), abs=1e-9)
    assert case["vcm_crossover_hz"] > nominal["vcm_crossover_hz"]
    assert {"stable", "meets_floors", "meets_targets", "passes", "step.settling_time_s"} <= set(case)


def test_a_target_naming_no_figure_is_refused(built, cache_dir) -> None:
    with pytest.raises(ConfigError, match=r"sweep.targets.step.setling_time_s.*names no figure"):
        sweep(_with_sweep(built, scenarios=("step",), targets=(("step.setling_time_s", 0.01),)), 2, 0, workers=0,
              cache_dir=str(cache_dir))


def test_the_table_is_the_same_under_another_blas_kernel(tmp_path: Path, cache_dir) -> None:
    """Another CPU's BLAS kernel moves LAPACK's eigenvalues and every numpy product by an ulp; the
    variants' plants (40-digit ZOH) do not move, and the figures, rounded to 12 digits, are the same:
    the table of a sweep under OpenBLAS's Prescott and Haswell kernels is byte for byte one."""
    tables = []
    for kernel in ("Prescott", "Haswell"):
        env = dict(os.environ, OPENBLAS_CORETYPE=kernel, OPENBLAS_NUM_THREADS="1")
        out = tmp_path / kernel
        proc = subprocess.run([sys.executable, "-m", "codegen", "sweep", "--variants", "12", "--workers", "0",
                               "--scenarios", "step", "-o", str(out), "--cache-dir", str(cache_dir)],
                              cwd=tmp_path, capture_output=True, text=True, timeout=600, env=env)
        assert proc.returncode in (0, 1) and "Traceback" not in proc.stderr, proc.stderr
        tables.append((out / "variants.csv").read_bytes())
    assert tables[0] == tables[1]


def test_a_progress_bar_on_a_terminal_and_none_under_json(tmp_path: Path, cache_dir) -> None:
    """On a TTY (util-linux ``script`` gives the command one) the LocalCluster sweep shows Dask's
    progress bar; with ``--json -`` stdout is the summary alone."""
    if shutil.which("script") is None:
        pytest.skip("util-linux script is not installed (it gives the command a terminal)")
    args = [sys.executable, "-m", "codegen", "sweep", "--variants", "4", "--workers", "1", "--scenarios", "step",
            "--cache-dir", str(cache_dir)]
    tty = subprocess.run(["script", "-qec", shlex.join([*args, "-o", str(tmp_path / "tty")]), "/dev/null"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert "% Completed" in tty.stdout and "servogen sweep: drive 'mini_odd', 4 variants" in tty.stdout, tty.stdout
    quiet = subprocess.run([*args, "-o", str(tmp_path / "quiet"), "--json", "-"], cwd=tmp_path, capture_output=True,
                           text=True, timeout=600)
    assert json.loads(quiet.stdout)["variants"] == 4


def test_sweep_command_writes_the_table_and_gates_on_the_yield(tmp_path: Path, cache_dir) -> None:
    """The CLI: DIR/variants.csv and DIR/summary.json, --json - prints the summary alone; a yield
    floor the spread misses exits 1 (CI can gate on it), with the files still written."""
    text = (ROOT / "examples" / "mini_odd.toml").read_text(encoding="utf-8")
    cfg = tmp_path / "drive.toml"
    cfg.write_text(text + '\n[sweep]\nscenarios = ["step"]\nyield_floor = 0.99\n'
                   '[sweep.targets]\n"step.settling_time_s" = 0.05\n', encoding="utf-8")
    proc = subprocess.run([sys.executable, "-m", "codegen", "sweep", str(cfg), "--variants", "24", "--workers", "0",
                           "-o", str(tmp_path / "out"), "--json", "-", "--cache-dir", str(cache_dir)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert "Traceback" not in proc.stderr, proc.stderr
    summary = json.loads(proc.stdout)
    assert proc.returncode == (0 if summary["yield"] >= 0.99 else 1)
    assert summary["variants"] == 24 and summary["targets"] == {"step.settling_time_s": 0.05}
    assert summary["yield"] < 0.99 and proc.returncode == 1
    assert json.loads((tmp_path / "out" / "summary.json").read_text()) == summary
    lines = (tmp_path / "out" / "variants.csv").read_text().splitlines()
    assert len(lines) == 25 and "step.settling_time_s" in lines[0]
    assert math.isfinite(summary["wall_s"]) and summary["variants_per_s"] > 0
