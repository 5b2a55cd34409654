"""From measurements to the plant section (issue [5/5]): identification, reduction, checks, the PZT calculator."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import scipy.signal as sig

from codegen import config
from codegen.identify.data import FrfRecord, TimeRecord
from codegen.identify.excite import excitation
from codegen.identify.experiments import (PZT14, VCM9, errors_against, frf_experiment, modal_of, resonances_hz,
                                          time_experiment)
from codegen.identify.frf import fit_frf
from codegen.identify.pzt import bimorph, materials
from codegen.identify.reduce import Reduced, balanced_truncation
from codegen.identify.timedomain import identify_time, rls, rls_recursion
from codegen.plant import model_poles_zeros, model_response

from conftest import EXAMPLE, example_text

def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "codegen", *args], capture_output=True, text=True, cwd=cwd)


@pytest.fixture(scope="module")
def plants():
    d = config.load(EXAMPLE)
    return {a: d.plants[a].model for a in ("vcm", "pzt")}


def _check_response(model, truth, f_lo, f_hi, db=1.5, deg=10.0):
    err_db, err_deg, _ = errors_against(model, truth, f_lo, f_hi)
    assert err_db <= db
    assert err_deg <= deg


def _check_resonances(model, truth):
    want = resonances_hz(model_poles_zeros(truth)[0])
    got = resonances_hz(model.poles)
    assert len(got) == len(want)
    assert np.all(np.abs(got / want - 1) <= 0.02)


# --------------------------------------------------------------------------- FRF
@pytest.mark.parametrize("actuator, band, num_order", [("vcm", (10, 5000), 1), ("pzt", (100, 20000), 4)])
def test_frf_fit_of_the_thesis_models(plants, actuator, band, num_order):
    """300 points, 1% complex noise: within 1.5 dB and 10 deg over the band, resonances within 2%."""
    rec = frf_experiment(plants[actuator], *band, points=300, noise=0.01, seed=7)
    for m in (num_order, None):   # the true numerator order, and the default (= order)
        model = fit_frf(rec, 4, m)
        _check_response(model, plants[actuator], *band)
        _check_resonances(model, plants[actuator])
        assert model.fit_percent > 95


def test_frf_coherence_weights_the_bad_points(plants):
    """Own case: a band of poor coherence with 30% errors; the weights keep the fit on the good data."""
    f = np.geomspace(100, 20000, 300)
    coh = np.where((f > 3000) & (f < 4000), 0.3, 0.999)
    err = np.where(coh < 0.5, 0.3, 0.005)
    weighted = fit_frf(frf_experiment(plants["pzt"], 100, 20000, points=300, noise=err, seed=8, coherence=coh), 4)
    _check_response(weighted, plants["pzt"], 100, 20000, db=0.5, deg=3.0)
    _check_resonances(weighted, plants["pzt"])


# --------------------------------------------------------------------------- time domain
@pytest.mark.parametrize("actuator", ["vcm", "pzt"])
def test_time_domain_identification_of_the_thesis_models(plants, actuator):
    """Random binary at 20 kHz, 2% output noise: within 1.5 dB and 10 deg where the data is coherent."""
    rec = time_experiment(plants[actuator], 20000.0, 40000, seed=3, hold=4 if actuator == "vcm" else 1)
    model = identify_time(rec, 4)
    lo, hi = model.extra["band_hz"]
    assert hi > 400
    _check_response(model, plants[actuator], lo, hi)
    _check_resonances(model, plants[actuator])
    assert model.extra["residual_whiteness"]["white"]
    assert model.fit_percent > 95


def test_fast_sampling_is_decimated_and_said(plants):
    rec = time_experiment(plants["vcm"], 20000.0, 40000, seed=4, hold=4)
    model = identify_time(rec, 4, method="arx")
    assert model.extra["decimation"] > 1
    assert any("decimated by" in n for n in model.notes)


def test_output_error_beats_arx_under_output_noise(plants):
    """Own case: 10% output noise biases ARX (its equation error is A(q)-coloured); OE is not biased."""
    rec = time_experiment(plants["pzt"], 20000.0, 40000, seed=5, noise=0.10)
    f = np.geomspace(100, 9000, 200)
    truth = model_response(plants["pzt"], 2 * np.pi * f)
    errors = {}
    for method in ("arx", "oe"):
        m = identify_time(rec, 4, method=method)
        errors[method] = np.max(np.abs(20 * np.log10(np.abs(m.response(2 * np.pi * f) / truth))))
    assert errors["oe"] < errors["arx"]
    assert errors["oe"] < 1.0


def test_armax_runs_and_reports_its_noise_model(plants):
    rec = time_experiment(plants["pzt"], 20000.0, 20000, seed=6)
    m = identify_time(rec, 4, method="armax")
    assert len(m.extra["c"]) == 5 and m.extra["c"][0] == 1.0
    _check_resonances(m, plants["pzt"])


def test_rls_tracks_a_drifting_plant(plants):
    """The plant's gain drops 20% halfway; RLS with forgetting (memory ~200 samples) ends at the new response,
    plain least squares (lambda = 1) between the two.  Compared at 1 kHz, the middle of the PZT's band."""
    rec = time_experiment(plants["pzt"], 20000.0, 40000, seed=9, noise=0.01, drift=0.8)
    z = np.exp(-1j * 2 * np.pi * 1000 / 20000)
    gain = lambda b, a: abs(np.polyval(b[::-1], z) / np.polyval(a[::-1], z))
    truth = 0.8 * abs(model_response(plants["pzt"], np.array([2 * np.pi * 1000]))[0])
    b, a, _ = rls(rec.y, rec.u, 4, forgetting=0.995)
    b1, a1, _ = rls(rec.y, rec.u, 4, forgetting=1.0)
    assert abs(gain(b, a) / truth - 1) < 0.03
    assert abs(gain(b1, a1) / truth - 1) > 0.05


def _nudged(x: np.ndarray, seed: int = 0) -> np.ndarray:
    """x with every value moved by 4 ulps, up or down at random: the size of another BLAS kernel's rounding."""
    return x * (1 + 4 * np.finfo(float).eps * np.random.default_rng(seed).choice([-1.0, 1.0], size=np.shape(x)))


def _coefficient_change(m1, m2) -> float:
    """The largest relative change of a numerator or denominator coefficient between two models."""
    c1, c2 = np.concatenate([m1.num, m1.den]), np.concatenate([m2.num, m2.den])
    return float(np.max(np.abs(c1 - c2) / np.maximum(np.abs(c1), 1e-300)))


def test_rls_covariance_stays_positive_definite_and_the_estimate_is_eq_47(plants):
    """The drifting record above, lambda = 0.995, 40000 samples.  P = U diag(d) U' stays symmetric positive
    definite and the inverse of the weighted information matrix, the last estimate is the minimiser of Eq. 47
    (plus the prior lambda^N |theta|^2 / p0), and data moved by a few ulps move it by less than 1e-9 relative.
    The update of Eq. 48 on P itself failed all of these: its rounding outside the symmetric matrices grew by
    1/lambda a sample, P ended near 1e77 and indefinite, and the gain at 1 kHz came out 12% to 116% off with
    the BLAS kernel (OPENBLAS_CORETYPE)."""
    rec = time_experiment(plants["pzt"], 20000.0, 40000, seed=9, noise=0.01, drift=0.8)
    lam, p0, n = 0.995, 1e6, 4
    k = np.arange(n, len(rec.y))
    phi = np.column_stack([-rec.y[k - i] for i in range(1, n + 1)] + [rec.u[k - j] for j in range(n + 1)])
    phi = phi / np.sqrt(np.mean(phi ** 2, axis=0))
    history, u, d = rls_recursion(phi, rec.y[n:], lam, p0)
    assert np.all(d > 0) and np.array_equal(np.tril(u), np.eye(len(d)))
    weights = lam ** ((len(phi) - 1 - np.arange(len(phi))) / 2)
    rows = np.vstack([phi * weights[:, None], np.sqrt(lam ** len(phi) / p0) * np.eye(len(d))])
    theta, *_ = np.linalg.lstsq(rows, np.concatenate([rec.y[n:] * weights, np.zeros(len(d))]), rcond=None)
    assert np.max(np.abs(history[-1] - theta)) <= 1e-9 * np.max(np.abs(theta))
    assert np.max(np.abs((u * d) @ u.T @ (rows.T @ rows) - np.eye(len(d)))) <= 1e-9
    b, a, _ = rls(rec.y, rec.u, n, forgetting=lam)
    b2, a2, _ = rls(_nudged(rec.y), rec.u, n, forgetting=lam)
    assert np.max(np.abs(np.concatenate([b2 - b, a2 - a]) / np.abs(np.concatenate([b, a])))) < 1e-9


@pytest.mark.parametrize("method", ["frf", "oe", "arx"])
def test_estimates_do_not_move_with_the_rounding(plants, method):
    """The VCM's FRF fit (numerator order 4: its top coefficients barely determined), its OE model and its
    decimated ARX model: data moved by a few ulps move no coefficient by more than 1e-9 relative.  With
    finite-difference Jacobians and the optimisers' stop on the cost they moved by 1e-8 (FRF), 3e-8 (OE) and
    2e-6 (ARX, through the FRF fit that makes it continuous), and by as much with the BLAS kernel."""
    if method == "frf":
        rec = frf_experiment(plants["vcm"], 10, 5000, points=300, noise=0.01, seed=7)
        moved = FrfRecord(rec.f_hz, _nudged(rec.h.real) + 1j * _nudged(rec.h.imag, 1), None)
        fit = lambda r: fit_frf(r, 4)
    else:
        rec = time_experiment(plants["vcm"], 20000.0, 40000, seed=3 if method == "oe" else 4, hold=4)
        moved = TimeRecord(rec.t, rec.u, _nudged(rec.y))
        fit = lambda r: identify_time(r, 4, method=method)
    assert _coefficient_change(fit(rec), fit(moved)) < 1e-9


# --------------------------------------------------------------------------- reduction and checks
@pytest.mark.parametrize("model, reflect", [(VCM9, False), (PZT14, True)])
def test_balanced_truncation_of_the_thesis_high_order_models(model, reflect):
    (a, b, c, d), changed = modal_of(model, reflect)
    if reflect:   # the 14th-order PZT's fitted pair near 10.45 kHz is unstable
        assert len(changed) == 1 and abs(changed[0]["frequency_hz"] - 10450) < 20
    red = balanced_truncation(a, b, c, d, 4)
    assert red.a.shape == (4, 4) and np.all(np.linalg.eigvals(red.a).real < 0)
    assert np.all(np.diff(red.hankel) <= 0)
    w = 2 * np.pi * np.geomspace(1, 2e5, 600)
    full = Reduced(a, b, c, d, red.hankel, 0.0)
    err = np.max(np.abs(full.response(w) - red.response(w)))
    assert err <= red.bound * (1 + 1e-6)
    with pytest.raises(ValueError):   # unstable: refused until reflected
        balanced_truncation(*modal_of(PZT14, False)[0], 4)


def test_unstable_fits_are_flagged_and_reflected_by_the_cli(tmp_path):
    f = np.geomspace(100, 30000, 400)
    h = model_response(PZT14, 2 * np.pi * f)
    csv = tmp_path / "pzt14.csv"
    csv.write_text("f_hz,mag_db,phase_deg\n" + "".join(
        f"{float(a)!r},{float(20 * np.log10(abs(x)))!r},{float(np.rad2deg(np.angle(x)))!r}\n" for a, x in zip(f, h)))
    out = tmp_path / "id.json"
    proc = _cli("identify", str(csv), "--order", "14", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["unstable_poles"], "the fit of an unstable model must flag it"
    proc = _cli("identify", str(csv), "--order", "14", "--write-plant", str(tmp_path / "p.toml"))
    assert proc.returncode == 2 and "--reflect-unstable" in proc.stderr and not (tmp_path / "p.toml").exists()
    # reflected alone: the magnitude is kept, the phase is not, and the figures say so
    proc = _cli("identify", str(csv), "--order", "14", "--reflect-unstable", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["reflected"] and doc["fit_percent"] < doc["fit_percent_before_reflection"]
    assert doc["max_mag_error_db"] < 0.1 and doc["max_phase_error_deg"] > 10
    proc = _cli("identify", str(csv), "--order", "14", "--reflect-unstable", "--reduce", "4", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["reflected"] and len(doc["den"]) == 5 and doc["reduction"]["hinf_error_bound"] > 0
    # the reduced model's fit is measured against the data again, not inherited
    assert doc["fit_percent"] != doc["reduction"]["fit_percent_before"] and doc["max_mag_error_db"] > 0
    assert all(p[0] < 0 for p in doc["poles"])


# --------------------------------------------------------------------------- CLI, the plant section, bad input
def test_identify_writes_a_plant_the_drive_runs(plants, tmp_path):
    """FRF of the thesis VCM -> --write-plant -> spliced into the shipped drive -> `servogen run` passes."""
    rng = np.random.default_rng(11)
    f = np.geomspace(10, 5000, 300)
    h = model_response(plants["vcm"], 2 * np.pi * f) * (1 + 0.01 * (rng.normal(size=300) + 1j * rng.normal(size=300)))
    csv = tmp_path / "vcm.csv"
    csv.write_text("f_hz,re,im\n" + "".join(f"{float(a)!r},{float(x.real)!r},{float(x.imag)!r}\n" for a, x in zip(f, h)))
    section = tmp_path / "vcm_plant.toml"
    out = tmp_path / "id.json"
    proc = _cli("identify", str(csv), "--order", "4", "--num-order", "1", "--output-unit-m", "1e-3",
                "--write-plant", str(section), "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["kind"] == "frf" and len(doc["den"]) == 5 and len(doc["poles"]) == 4 and doc["fit_percent"] > 95
    text = example_text()
    start = text.index("[plants.vcm]")
    end = text.index("\n[", start + 1)
    drive = tmp_path / "identified.toml"
    drive.write_text(text[:start] + section.read_text() + text[end + 1:])
    config.load(drive)   # accepted as it is
    proc = _cli("run", str(drive), "--out", str(tmp_path / "build"), "--cache-dir", str(tmp_path / "cache"))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr


@pytest.mark.parametrize("content, where", [
    ("x,u,y\n0,1,2\n", "header"),
    ("t,u,y\n" + "".join(f"{k * 1e-4},{(-1) ** k},0.5\n" for k in range(30)).replace("0.5\n", "abc\n", 1), "column y, row 2"),
    ("f_hz,re,im\n1,1,0\n2,nan,0\n3,1,0\n4,1,0\n5,1,0\n", "column re, row 3"),
    ("f_hz,mag_db,phase_deg\n1,0,0\n3,0,0\n2,0,0\n4,0,0\n5,0,0\n", "column f_hz, row 4"),
    ("t,u,y\n0,1,0\n1e-4,-1,0\n", "rows"),
    ("f_hz,re,im\n" + "".join(f"{k},1,0\n" for k in range(1, 8)), "--order"),
])
def test_bad_data_gets_one_line_naming_the_column_or_row(tmp_path, content, where):
    csv = tmp_path / "bad.csv"
    csv.write_text(content)
    out = tmp_path / "out.json"
    proc = _cli("identify", str(csv), "--order", "4", "--json", str(out), "--write-plant", str(tmp_path / "p.toml"))
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr and where in proc.stderr
    assert not out.exists() and not (tmp_path / "p.toml").exists()


# --------------------------------------------------------------------------- excitation
def test_excitation_signals(tmp_path):
    fs = 20000.0
    _, step = excitation("step", fs, 0.1)
    assert step[0] == 0 and step[-1] == 1
    _, binary = excitation("binary", fs, 0.1, amplitude=2.0, seed=1)
    assert set(np.unique(binary)) == {-2.0, 2.0}
    _, noise = excitation("noise", fs, 1.0, seed=2, band_hz=1000)
    f, p = sig.welch(noise, fs=fs)
    assert np.mean(p[f > 8000]) < 0.1 * np.mean(p[f < 200])   # the ARMA low-pass
    _, sines = excitation("sines", fs, 1.0, band_hz=5000, lines=20)
    # crest factor under 5; the 20 lines in phase would peak at sqrt(2 x 20) = 6.3 times their RMS
    assert np.max(np.abs(sines)) == pytest.approx(1.0) and np.sqrt(np.mean(sines ** 2)) > 0.2
    out = tmp_path / "u.csv"
    proc = _cli("excite", "--kind", "binary", "--fs", "20000", "--duration", "0.01", "-o", str(out))
    assert proc.returncode == 0 and out.read_text().startswith("t,u\n") and len(out.read_text().splitlines()) == 201


# --------------------------------------------------------------------------- PZT calculator
def test_pzt_calculator_against_eq_60_61(tmp_path):
    r = bimorph("S-2", 15, 1, 120)
    assert r.displacement_m == pytest.approx(3 * 460e-12 * 120 * 0.015 ** 2 / (2 * 0.001 ** 2))   # 18.63 um
    assert r.displacement_m == pytest.approx(18.63e-6, rel=1e-3)
    assert r.resonance_hz == pytest.approx(0.001 * 2020 / (3 * 0.015 ** 2))   # 2992.59 Hz
    out = tmp_path / "pzt.json"
    proc = _cli("pzt", "--material", "S-2", "--length-mm", "15", "--thickness-mm", "1", "--voltage", "120",
                "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert {"displacement_m", "resonance_hz"} <= set(doc)
    assert "1000 times" in doc["thesis_printed"]["slip"]
    half = bimorph("S-2", 15, 1, 120, d31_pm_per_v=230)
    assert half.displacement_m == pytest.approx(r.displacement_m / 2)


def test_the_material_table_reproduces_the_figure_rows():
    """Fig. 6.3's resonance and displacement rows are Eq. 61 and 60 at 15 mm x 1 mm, 120 V (the latter in um)."""
    rows = [m for m in materials().values() if m.printed_displacement_nm is not None]
    assert len(rows) == 9
    for m in rows:
        r = bimorph(m.name, 15, 1, 120)
        assert abs(r.resonance_hz - m.printed_resonance_hz) <= 1.0, m.name
        assert abs(r.displacement_m * 1e6 - m.printed_displacement_nm) <= 0.02, m.name


@pytest.mark.parametrize("args, field", [
    (["--material", "S-6"], "--material"),
    (["--material", "S-1"], "--material"),
    (["--material", "S-2", "--length-mm", "0"], "--length-mm"),
    (["--material", "S-2", "--thickness-mm", "20"], "--thickness-mm"),
])
def test_pzt_bad_input(args, field):
    base = {"--length-mm": "15", "--thickness-mm": "1", "--voltage": "120"}
    for k in list(base):
        if k in args:
            base.pop(k)
    flat = [x for kv in base.items() for x in kv]
    proc = _cli("pzt", *args, *flat)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and field in proc.stderr
