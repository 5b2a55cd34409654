"""The identification figures of the README ("From measurements to the plant section"), measured.

    .venv/bin/python examples/identify_thesis.py

The same simulated experiments (and seeds) as tests/test_identify.py, which
asserts the issue's targets on them: the thesis' 4th-order VCM and PZT (the
shipped drive's plants) from a 300-point FRF with 1% complex noise and from a
20 kHz random-binary record with 2% output noise; then balanced truncation of
the printed 9th-order VCM and 14th-order PZT to 4th order.
"""
import numpy as np

from codegen import config
from codegen.identify.experiments import PZT14, VCM9, errors_against, frf_experiment, modal_of, time_experiment
from codegen.identify.frf import fit_frf
from codegen.identify.reduce import Reduced, balanced_truncation
from codegen.identify.timedomain import identify_time

plants = {a: config.load().plants[a].model for a in ("vcm", "pzt")}
print("| experiment | worst magnitude / phase error | resonances | fit |")
print("|---|---|---|---|")
for actuator, band, num_order in (("vcm", (10, 5000), 1), ("pzt", (100, 20000), 4)):
    model = fit_frf(frf_experiment(plants[actuator], *band, points=300, noise=0.01, seed=7), 4, num_order)
    db, deg, res = errors_against(model, plants[actuator], *band)
    print(f"| {actuator.upper()}, FRF {band[0]:g}-{band[1]:g} Hz, 300 points, 1% complex noise | {db:.3f} dB / "
          f"{deg:.2f} deg | {100 * res:.3f}% | {model.fit_percent:.2f}% |")
for actuator in ("vcm", "pzt"):
    rec = time_experiment(plants[actuator], 20000.0, 40000, seed=3, hold=4 if actuator == "vcm" else 1)
    model = identify_time(rec, 4)
    lo, hi = model.extra["band_hz"]
    db, deg, res = errors_against(model, plants[actuator], lo, hi)
    print(f"| {actuator.upper()}, 20 kHz random binary, 2% output noise (coherent band {lo:.1f}-{hi:.0f} Hz) | "
          f"{db:.3f} dB / {deg:.2f} deg | {100 * res:.3f}% | {model.fit_percent:.2f}% |")
w = 2 * np.pi * np.geomspace(1, 2e5, 600)
for name, printed, reflect in (("9th-order VCM", VCM9, False), ("14th-order PZT", PZT14, True)):
    (a, b, c, d), changed = modal_of(printed, reflect)
    red = balanced_truncation(a, b, c, d, 4)
    err = np.max(np.abs(Reduced(a, b, c, d, red.hankel, 0.0).response(w) - red.response(w)))
    mirrored = "".join(f", unstable pair at {p['frequency_hz']:.0f} Hz mirrored" for p in changed)
    print(f"{name} -> 4th order{mirrored}: H-infinity error {err:.3g} (on 1 Hz-200 kHz), bound {red.bound:.3g}")
