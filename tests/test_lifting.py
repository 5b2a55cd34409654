"""The closed loops as a learning at fs / R sees them (codegen/design/lifting.py): exact, and
keeping the PZT path's double zero at z = 1 that the VCM/PZT split cancels."""
import math

import numpy as np
import pytest
from scipy.signal import dlsim

from codegen.design.lifting import lifted
from codegen.design.zpetc import PathLoop, closed_loops, divide_dc_zeros, invert_path
from codegen.errors import DesignError
from conftest import example_script


@pytest.fixture(scope="module")
def paths(built):
    c = built.design.controller
    fb = {a: c.feedback(a) for a in ("vcm", "pzt")}
    return closed_loops((fb["vcm"], built.plants.vcm), (fb["pzt"], built.plants.pzt), built.drive.computation_delay)


@pytest.mark.parametrize("actuator", ["vcm", "pzt"])
@pytest.mark.parametrize("r, phase", [(1, 0), (4, 0), (10, 0), (4, 1), (6, 3), (10, 5)])
def test_the_lifted_loop_is_the_interpolated_loop_subsampled(paths, actuator, r, phase):
    """A low-rate input changing at calls mR + phase, linearly interpolated to the full rate, through
    the full-rate loop and taken at calls mR, is the lifted loop's response to it (a random input)."""
    g = paths[actuator].sys
    m = 400
    v = np.random.default_rng(5).standard_normal(m)
    u = np.zeros(m * r + phase)   # u[mR + p + q] = ((q + 1) v[m] + (R - 1 - q) v[m - 1]) / R
    for q in range(r):
        u[phase + q::r][:m] = ((q + 1) * v + (r - 1 - q) * np.concatenate([[0.0], v[:-1]])) / r
    full = dlsim((g.a, g.b, g.c, g.d, g.dt), u)[1][:, 0]
    low = lifted(g, r, phase=phase)
    assert math.isclose(low.dt, r * g.dt)
    got = dlsim((low.a, low.b, low.c, low.d, low.dt), v)[1][:, 0]
    assert np.allclose(got, full[: m * r: r], rtol=0, atol=1e-10 * np.max(np.abs(full)))


@pytest.mark.parametrize("r", [2, 4, 10])
def test_interpolation_keeps_the_pzt_paths_double_zero_at_one(built, paths, r):
    """Interpolated, the lifted PZT loop has both zeros at z = 1 (G(1) and (G / (z - 1))(1) vanish to
    rounding; its ZPETC inverts the rest, the split's 1 - F cancelling the two); held, the second
    leaves z = 1 and dividing it out is refused."""
    spec = built.drive.controller.zpetc
    loop = PathLoop("pzt", lifted(paths["pzt"].sys, r), paths["pzt"].dc_zeros)
    assert loop.dc_zeros == 2
    inv = invert_path("pzt", loop, spec, 2)
    z = np.exp(1j * np.linspace(0.01, math.pi, 400))
    shaped = inv.model_tracking(z)          # Eq. 21-25 at fs / R, on the model that was inverted
    assert np.max(np.abs(shaped.imag)) <= 1e-6 * np.max(np.abs(shaped)) and np.min(shaped.real) > 0
    assert abs(inv.model_tracking(np.array([1.0 + 1e-9j]))[0] - 1.0) < 1e-6
    held = lifted(paths["pzt"].sys, r, hold=True)
    one = np.array([1.0 + 0j])
    assert abs(held.at(one)[0]) < 1e-12 * np.max(np.abs(held.at(z)))    # the first zero stays ...
    with pytest.raises(DesignError, match="zero 2 is not there"):     # ... the second does not
        divide_dc_zeros(held, 2, "held")


def test_a_rate_divisor_below_one_or_a_phase_outside_the_period_is_refused(paths):
    with pytest.raises(ValueError, match="at least 1"):
        lifted(paths["vcm"].sys, 0)
    with pytest.raises(ValueError, match="phase in 0..3"):
        lifted(paths["vcm"].sys, 4, phase=4)


def test_the_2dof_designed_at_the_learnings_rate_keeps_its_settling_target(built):
    """examples/lowrate_2dof_study.py (README, "The ISR's cost against the 12.5 % target"): at the full rate
    it reproduces that design (the position follows the model exactly; its 1.46 ms), and at fs / 10 it is
    the shipped design's figure, within issue [2/5]'s 2 ms and faster than the feedback, with the full
    rate's orders (6 and 4 poles); a period more of latency costs settling time."""
    from codegen.pipeline import build
    study = example_script("lowrate_2dof_study")
    full_rate = build(study._at_rate(built.drive, 1)).design
    full, low = study.study(full_rate, [10])
    settling = built.design.robust["linear_settling_s"]
    assert full["model_error"] < 1e-9
    assert full["settling_s"] == pytest.approx(full_rate.robust["linear_settling_s"]["two_dof"],
                                               abs=1.5 / built.drive.sample_rate_hz)
    assert low["settling_s"] == settling["two_dof"]
    assert full["settling_s"] < low["settling_s"] <= 2e-3 < settling["feedback"]
    assert low["overshoot"] < 0.01 and 0 < low["model_error"] < 0.05
    assert low["orders"] == full["orders"] == {"feed-forward": 6, "model": 4}
    assert study.study(full_rate, [10], latency=1)[1]["settling_s"] > low["settling_s"]
