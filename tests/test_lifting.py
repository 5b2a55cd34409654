"""The closed loops as a learning at fs / R sees them (codegen/design/lifting.py): exact, and
keeping the PZT path's double zero at z = 1 that the VCM/PZT split cancels."""
import math

import numpy as np
import pytest
from scipy.signal import dlsim

from codegen.design.lifting import lifted, lifted_zpk
from codegen.design.zpetc import closed_loop_paths, invert_path, zpk_of_ss
from codegen.lti import zpk_ss


@pytest.fixture(scope="module")
def paths(built):
    c = built.design.controller
    fb = {a: c.feedback(a) for a in ("vcm", "pzt")}
    return {a: zpk for a, (zpk, _) in closed_loop_paths((fb["vcm"], built.plants.vcm), (fb["pzt"], built.plants.pzt),
                                                       built.drive.computation_delay).items()}


@pytest.mark.parametrize("actuator", ["vcm", "pzt"])
@pytest.mark.parametrize("r, phase", [(1, 0), (4, 0), (10, 0), (4, 1), (6, 3), (10, 5)])
def test_the_lifted_loop_is_the_interpolated_loop_subsampled(paths, actuator, r, phase):
    """A low-rate input changing at calls mR + phase, linearly interpolated to the full rate, through
    the full-rate loop and taken at calls mR, is the lifted loop's response to it (a random input)."""
    g = paths[actuator]
    m = 400
    v = np.random.default_rng(5).standard_normal(m)
    u = np.zeros(m * r + phase)   # u[mR + p + q] = ((q + 1) v[m] + (R - 1 - q) v[m - 1]) / R
    for q in range(r):
        u[phase + q::r][:m] = ((q + 1) * v + (r - 1 - q) * np.concatenate([[0.0], v[:-1]])) / r
    s = zpk_ss(g)
    full = dlsim((s.A, s.B, s.C, s.D, g.dt), u)[1][:, 0]
    low = lifted(g, r, phase=phase)
    assert math.isclose(low.dt, r * g.dt)
    got = dlsim((low.A, low.B, low.C, low.D, low.dt), v)[1][:, 0]
    assert np.allclose(got, full[: m * r: r], rtol=0, atol=1e-10 * np.max(np.abs(full)))


@pytest.mark.parametrize("r", [2, 4, 10])
def test_interpolation_keeps_the_pzt_paths_double_zero_at_one(built, paths, r):
    """Interpolated, the lifted PZT loop has both zeros at z = 1 (its ZPETC inverts the rest, with the
    split's 1 - F cancelling the two); held, one of them leaves z = 1 and no inverse has a DC gain."""
    spec = built.drive.controller.zpetc
    g, err = lifted_zpk(paths["pzt"], r, "pzt")
    assert err < 1e-4
    assert sum(abs(z - 1) <= 1e-6 for z in g.zeros) == 2
    inv = invert_path("pzt", g, spec, 2, zpk_error=err)
    z = np.exp(1j * np.linspace(0.01, math.pi, 400))
    shaped = inv.model_tracking(z)          # Eq. 21-25 at fs / R, on the model that was inverted
    assert np.max(np.abs(shaped.imag)) <= 1e-6 * np.max(np.abs(shaped)) and np.min(shaped.real) > 0
    assert abs(inv.model_tracking(np.array([1.0 + 1e-9j]))[0] - 1.0) < 1e-6
    held, _ = zpk_of_ss(lifted(paths["pzt"], r, hold=True), r * paths["pzt"].dt, "pzt")
    near = sorted(abs(x - 1) for x in held.zeros)
    assert near[0] <= 1e-9 and near[1] > 1e-3


def test_a_rate_divisor_below_one_or_a_phase_outside_the_period_is_refused(paths):
    with pytest.raises(ValueError, match="at least 1"):
        lifted(paths["vcm"], 0)
    with pytest.raises(ValueError, match="phase in 0..3"):
        lifted(paths["vcm"], 4, phase=4)
