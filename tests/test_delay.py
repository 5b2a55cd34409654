"""Computation delays of more than one sample (``[drive] computation_delay_samples``, 1 to 16): the
delay states' pole targets are one root at z = 0 of the delay's multiplicity, which pole placement
must place and check (README, "Doubly coprime factorisation"). Before, a delay of 2 was refused as
"two pole targets coincide" and 3 as "could not reach the targets accurately", whatever the targets."""
from __future__ import annotations

import numpy as np
import pytest

from codegen import config
from codegen.design.coprime import _placement_miss, delayed_plant, feedback_gain, observer_gain
from codegen.errors import DesignError
from codegen.pipeline import build
from conftest import ROOT, needs


def _char_poly_error(m: np.ndarray, poles: np.ndarray) -> float:
    """How far det(zI - m) is from prod(z - p) on a circle through the targets' region (relative):
    the characteristic polynomial itself, well conditioned where a multiple root's eigenvalues are not."""
    worst = 0.0
    for z in 1.05 * np.exp(2j * np.pi * np.arange(16) / 16):
        want = np.prod(z - poles)
        got = np.linalg.det(z * np.eye(m.shape[0]) - m)
        worst = max(worst, abs(got - want) / abs(want))
    return float(worst)


@pytest.mark.parametrize("delay", [1, 2, 3])
def test_pole_placement_puts_a_delay_chain_at_z_0(built, delay):
    spec = built.drive.controller.robust.vcm
    p = delayed_plant(built.plants.vcm, delay)
    order = built.plants.vcm.order
    f, f_poles = feedback_gain(p, spec.feedback, order, delay, "f")
    l, l_poles = observer_gain(p, spec.observer, order, delay, "l")
    assert np.count_nonzero(f_poles == 0) == delay and np.count_nonzero(l_poles == 0) == delay
    assert _char_poly_error(p.a + p.b @ f, f_poles) < 1e-9
    assert _char_poly_error(p.a + l @ p.c, l_poles) < 1e-9
    # the d delay eigenvalues scatter around 0 by the d-th root of the rounding: their plain distance
    # is far above the 1e-6 a simple root is held to for d = 3, their d-th power is not
    got = np.linalg.eigvals(p.a + p.b @ f)
    assert _placement_miss(got, f_poles, delay) < 1e-9


def test_the_miss_of_one_delay_state_is_the_plain_largest_distance():
    poles = np.array([0.9 + 0.1j, 0.9 - 0.1j, 0.5, 0.0])
    got = np.array([0.9 - 0.1j + 2e-9, 0.5 - 3e-9, 4e-9j, 0.9 + 0.1j])
    assert _placement_miss(got, poles, 1) == pytest.approx(4e-9)
    # a wrong placement is still caught: a delay eigenvalue at 1e-2 is (1e-2)^2 = 1e-4 > 1e-6
    assert _placement_miss(np.array([0.5, 1e-2, -1e-2]), np.array([0.5, 0.0, 0.0]), 2) == pytest.approx(1e-4)


def test_an_hdd_drive_with_two_samples_of_delay_designs_and_is_bit_exact(cache_dir):
    """The HDD example with d = 2 keeps every floor and verifies, 0 mismatches and 1 LSB, through the
    whole chain (the delayed plant's factors, the DOB, the harness's delay line); d = 3 then misses the
    dual loop's gain margin, refused with the field (the derived defaults do not allow for delay)."""
    needs("gcc")
    from codegen.harness.build import build_harness
    from codegen.verify.run import verify
    text = (ROOT / "examples" / "hdd_dual.toml").read_text(encoding="utf-8")
    assert text.count("computation_delay_samples = 1") == 1
    b = build(config.loads(text.replace("computation_delay_samples = 1", "computation_delay_samples = 2")))
    assert b.drive.computation_delay == 2
    dual = b.design.loops["dual"]
    assert dual.closed_loop_stable and dual.gain_margin_db >= 6.0 and abs(dual.phase_margin_deg) >= 30.0
    assert dual.crossover_hz >= 2.0 * b.design.loops["vcm"].crossover_hz
    report = verify(b, build_harness(b.files, b.drive.prefix, cache_dir))
    assert report.total_mismatches == 0 and report.max_lsb <= 1
    with pytest.raises(DesignError, match="gain_margin_db"):
        build(config.loads(text.replace("computation_delay_samples = 1", "computation_delay_samples = 3")))


def test_the_plants_own_targets_must_still_be_distinct(built):
    """Only the delay chain's root may repeat: two equal targets of the plant's are refused, naming them."""
    import dataclasses
    spec = built.drive.controller.robust.vcm.feedback
    twice = dataclasses.replace(spec, poles=(spec.poles[0],) * 2 + spec.poles[2:])
    assert sum(1 if p.damping is None else 2 for p in twice.poles) == built.plants.vcm.order
    with pytest.raises(DesignError, match=r"two pole targets coincide \(z = .*\); the plant's targets must be distinct"):
        feedback_gain(delayed_plant(built.plants.vcm, 2), twice, built.plants.vcm.order, 2, "f")
