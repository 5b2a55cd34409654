"""examples/shock_ivc_study.py (README, "What a supervisor could do about the tail"): a one-off change of
the controller's integrators once a shock is over, estimated from the errors and the controller's state,
takes the linear tail two revolutions after the shipped shock within issue [3/4]'s 2x over the robust
sweep's spring-constant range, with the commands inside their DACs; from the errors alone it does not."""
from __future__ import annotations

import numpy as np
import pytest

from codegen.design.blocks import IntegratorChain
from codegen.spec import ACTUATORS

from conftest import example_script

#: issue [3/4]'s bound: twice the residual before the shock, verify's 1.65 nm on the shipped drive
TARGET_M = 2 * 1.65e-9


@pytest.fixture(scope="module")
def study():
    return example_script("shock_ivc_study")


def test_the_integrators_in_the_isrs_coordinates_are_the_blocks_transfer_function(study, built):
    """The realisation the study changes states in is the block's own transfer function, and its
    integrator states are the chain's (the ISR's ``I_1`` is the output: a unit change there is a unit step)."""
    for a in ACTUATORS:
        block = built.design.controller.feedback(a)
        sys, integrators = study.isr_block_ss(block)
        z = np.exp(1j * 2 * np.pi * np.array([3.0, 90.0, 700.0, 4000.0]) / block.fs_hz)
        h = np.array([complex(np.asarray(sys(v)).ravel()[0]) for v in z])
        assert np.allclose(h, block.at(z), rtol=1e-9, atol=0)
        assert len(integrators) == block.integrators
    sys, integrators = study.isr_block_ss(built.design.controller.feedback("vcm"))
    assert integrators and any(isinstance(b, IntegratorChain) for b in built.design.controller.feedback("vcm").branches)
    c, a = np.asarray(sys.C), np.asarray(sys.A)
    x = np.zeros(a.shape[0])
    x[integrators[0]] = 1.0
    assert [float((c @ np.linalg.matrix_power(a, k) @ x)[0]) for k in (0, 1, 50)] == [1.0, 1.0, 1.0]


def test_a_change_of_the_integrators_after_the_shock_meets_the_tail_target_over_the_spread(study, built):
    back = study.taps(2, 30, None, 10, 100)
    rows = study.study(built.design, [120], back, "integrators", controller_state=True, points=3)
    assert [r["ks_scale"] for r in rows] == pytest.approx([0.8, 1.0, 1.2])
    for r in rows:
        before, after = r["rms"][2], r["rms_corrected"][2]
        assert before > 30 * TARGET_M                     # the feedback alone: about 140 nm
        assert after <= TARGET_M
        assert max(r["peaks_corrected"]) < 0.5             # the change's kick stays well inside both DACs


def test_from_the_errors_alone_the_estimate_misses_over_the_spread(study, built):
    """Without the controller's state the plant's is backed out of the model's dynamics alone, and the
    spring constant's spread then leaves several times the target (in the compiled loop the plant's own
    inputs take that place: examples/shock_ivc_compiled.py)."""
    back = study.taps(2, 30, None, 10, 100)
    rows = study.study(built.design, [120], back, "integrators", controller_state=False, points=3)
    assert max(r["rms_corrected"][2] for r in rows) > 3 * TARGET_M


def test_a_window_that_reaches_into_the_pulse_is_refused(study, built):
    with pytest.raises(ValueError, match="reach into the pulse"):
        study.study(built.design, [20], study.taps(2, 30, None, 10, 100), points=2)
