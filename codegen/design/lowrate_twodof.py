"""Stage 3, the 2DOF reference path at the learning's rate (thesis section 2.4 at fs / R).

The 2DOF's two filters (:mod:`codegen.design.twodof`) act on the focus reference alone, an
exogenous signal, so they can run at fs / R (``controller.robust.vcm.reference_model.decimation``,
the learning's R) and be read at the full rate as the memories are: each is a chain of low-rate
sections whose output the ISR interpolates (README contract item 8, a section's read).  What the
VCM then sees is a low-rate value interpolated, exactly what :func:`codegen.design.lifting.lifted`
lifts, so the design is the thesis' on the lifted VCM ``P_L`` (the delayed ZOH VCM with the
interpolating hold, sampled at fs / R: no approximation):

* ``N_rL``: ``P_L``'s delay and its zeros outside the unit circle (unit DC gain);
* ``R_mL``: the config's reference model at fs / R;
* the feed-forward ``D R_L = R_mL N_rL / P_L``: its zeros ``P_L``'s poles (the plant's, mapped
  exactly, ``exp(p R T)``) and its poles ``P_L``'s zeros inside the unit circle and ``R_mL``'s;
* the model, one low-rate step ahead, ``z N_rL R_mL`` (proper: ``P_L`` has a delay), whose read
  reaches each value at the low-rate instant the VCM's sampled response does.

The ISR's timing (module :mod:`codegen.fixedpoint.schedule` pins it): both chains read the
reference at the period's first call, ``r[mR]``; the feed-forward's last section computes at
phase ``p`` (:data:`FEEDFORWARD_PHASE`, 1), the model's at ``p + 1``.  A section's read reaches its
newest value at the call before the section's next computation, so the feed-forward's read is the
lifted hold written at ``mR + p`` and the model's read reaches ``Y[m + 1]`` at ``(m + 1) R + p``:
the lifted relation of phase 0, shifted by ``p`` calls.  The reference response is then the
lifted design's, ``p`` samples late, and the feedback acts on ``model - y`` as at the full rate
(``fb_error = error + model - reference``: the ``- reference`` is the full-rate part of
``N_r R_m - 1``).  Between the low-rate instants ``y`` is the VCM's response and the model a
straight line, so the feedback sees a small model-following error (:func:`reference_response`).
"""
from __future__ import annotations

from dataclasses import dataclass

import control as ct
import numpy as np

from ..errors import DesignError
from ..lti import Ss, Zpk, cancel_at_zero, zpk_ss
from ..numerics import exact
from ..plant import ConditionedPlant
from ..spec import ReferenceModelSpec
from .lifting import lifted
from .loops import delayed_plant_ss
from .twodof import reference_model

__all__ = ["LowRateTwoDof", "FEEDFORWARD_PHASE", "design_lowrate_2dof", "phases", "interpolated_reads",
           "reference_response", "reference_loop", "step_figures", "response_figures"]

#: The call of its period at which the feed-forward's last section computes (the model's: one later).
#: Each phase of it delays the reference response a sample; the chains' sections share phases 0 .. p + 1
#: with the learning's.  The shipped drive's worst call (``servogen pil --samples 20000``) for p = 0, 1,
#: 2, 3, 5, 7: 516, 448, 462, 455, 472, 459 (at 0 every section shares phase 0 with the VCM memory).
FEEDFORWARD_PHASE = 1

#: Zeros of the lifted VCM within this of z = 0 are the exact zeros its delay states make (40-digit
#: zeros of a float realisation: 1e-40 where exact, against 1e-3 for the nearest true zero).
ZERO_AT_ORIGIN = 1e-20


@dataclass(frozen=True)
class LowRateTwoDof:
    """The 2DOF at fs / ``rate``: its filters on the sampled reference (z at fs / rate) and phases."""

    rate: int
    feedforward: Zpk        #: D R_L, reference (m) -> VCM command, its value written at ``phase_ff``
    model_ahead: Zpk        #: z N_rL R_mL, reference -> the model's next low-rate value, at ``phase_ff + 1``
    phase_ff: int


def phases(rate: int) -> tuple[int, int]:
    """The feed-forward's and the model's phases at ``rate``: (p, p + 1), within the period."""
    p = min(FEEDFORWARD_PHASE, rate - 2)
    return p, p + 1


def lifted_vcm(plant: ConditionedPlant, delay: int, rate: int) -> Ss:
    """``P_L``: the delayed ZOH VCM behind the interpolating hold, sampled at fs / ``rate``."""
    pv = delayed_plant_ss(plant, delay)
    return lifted(Ss(np.asarray(pv.A), np.asarray(pv.B), np.asarray(pv.C), np.asarray(pv.D), pv.dt), rate)


def design_lowrate_2dof(plant: ConditionedPlant, spec: ReferenceModelSpec, delay: int, rate: int,
                        latency: int = 0) -> LowRateTwoDof:
    """The 2DOF of ``plant`` (the VCM's design model) at fs / ``rate`` (module doc).  ``latency``:
    extra low-rate delays in ``N_rL`` (0 in the ISR; :mod:`examples.lowrate_2dof_study` compares)."""
    field = "controller.robust.vcm.reference_model.decimation"
    if plant.rigid_body:
        raise DesignError(field, f"{rate}: a rigid-body VCM's D R is not fixed by a DC gain; the 2DOF at "
                          "fs / decimation needs a VCM with a spring (or decimation = 1)")
    dt_l = rate / plant.fs_hz
    pl = lifted_vcm(plant, delay, rate)
    # P_L's poles: the plant's, mapped exactly, and the realisation's delay states at z = 0
    plant_poles = [exact.exp_complex(p * dt_l) for p in plant.poles]
    n_zero_poles = pl.a.shape[0] - len(plant_poles)
    zeros = [0j if abs(z) < ZERO_AT_ORIGIN else complex(z) for z in exact.siso_zeros(pl.a, pl.b, pl.c, pl.d)]
    outside = [z for z in zeros if abs(z) >= 1.0]
    inside = [z for z in zeros if abs(z) < 1.0]
    excess = pl.a.shape[0] - len(zeros)
    if excess < 1:
        raise AssertionError("the lifted VCM has no delay: its model a step ahead would be improper")
    n_delay = excess + len(outside) + latency
    rm = reference_model(spec, dt_l)
    nr_gain = 1.0 / complex(np.prod([1.0 - z for z in outside])).real if outside else 1.0
    # D R_L = N_rL R_mL / P_L
    f_zeros = plant_poles + [0j] * n_zero_poles + list(rm.z)
    f_poles = inside + list(rm.p) + [0j] * n_delay
    f_zeros, f_poles = cancel_at_zero(f_zeros, f_poles)
    shape = Zpk.of(f_zeros, f_poles, 1.0, dt_l).at_exact(1.0).real
    feedforward = Zpk.of(f_zeros, f_poles, 1.0 / (plant.dc_gain * shape), dt_l)
    # z N_rL R_mL: the model's value a low-rate step ahead
    m_zeros, m_poles = cancel_at_zero(outside + list(rm.z) + [0j], list(rm.p) + [0j] * n_delay)
    if len(m_zeros) > len(m_poles):
        raise AssertionError("the model a step ahead is improper")
    model = Zpk.of(m_zeros, m_poles, nr_gain * rm.gain, dt_l)
    return LowRateTwoDof(rate=rate, feedforward=feedforward, model_ahead=model,
                         phase_ff=phases(rate)[0])


def interpolated_reads(values: np.ndarray, rate: int, phase: int, n: int) -> np.ndarray:
    """A low-rate section's read at the full rate (README contract item 8, exact arithmetic): with
    ``values[m]`` computed at call ``mR + phase``, ``b + (q + 1) (a - b) / R`` at the call ``q`` calls
    after, ``a`` its newest value and ``b`` the one before (0 before the first)."""
    calls = np.arange(n)
    m = (calls - phase) // rate                 # the newest computation at each call (-1: none yet)
    q = (calls - phase) % rate
    padded = np.concatenate([[0.0, 0.0], np.asarray(values, dtype=float)])
    a, b = padded[m + 2], padded[m + 1]
    return b + (q + 1) * (a - b) / rate


def _filter(zpk: Zpk, u: np.ndarray) -> np.ndarray:
    """``u`` through ``zpk``, realised as sections (:func:`codegen.lti.zpk_ss`: no polynomial formed)."""
    return np.ravel(ct.forced_response(zpk_ss(zpk), U=u).outputs)


def reference_response(two_dof: LowRateTwoDof, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The model (the full-rate signal the ISR adds to the error, plus the reference) and the VCM
    feed-forward (the VCM's input unit) for ``reference`` (metres, full rate), as the ISR computes
    them in exact arithmetic (module doc)."""
    r, n = two_dof.rate, len(reference)
    r_l = np.asarray(reference, dtype=float)[::r]       # r[mR], read at the period's first call
    ff = interpolated_reads(_filter(two_dof.feedforward, r_l), r, two_dof.phase_ff, n)
    model = interpolated_reads(_filter(two_dof.model_ahead, r_l), r, two_dof.phase_ff + 1, n)
    return model, ff


def step_figures(two_dof: LowRateTwoDof, loop: ct.StateSpace, fs: float, step: float = 1e-6,
                 length_s: float = 0.05) -> dict:
    """The reference step's figures in the dual loop ``loop`` (inputs: model, feed-forward; output:
    the focus position), :func:`response_figures` from the step's sample on."""
    k0 = two_dof.rate
    n = k0 + int(length_s * fs)
    r = np.where(np.arange(n) >= k0, step, 0.0)
    model, ff = reference_response(two_dof, r)
    y = np.ravel(ct.forced_response(loop, U=np.vstack([model, ff])).outputs)
    return response_figures(model[k0:], ff[k0:], y[k0:], fs, step)


def response_figures(model: np.ndarray, ff: np.ndarray, y: np.ndarray, fs: float, step: float) -> dict:
    """A reference step's figures from its model position, feed-forward and focus position, each from the
    step's sample on: settling (2 %), overshoot, the largest model-following error ``|model - y|`` and
    the feed-forward's peak, each per metre of step where it scales."""
    from .robustdual import settling_time     # robustdual designs with this module: imported when used
    return {"settling_s": settling_time(y, fs),
            "overshoot": max(0.0, (float(np.max(y)) - step) / step),
            "model_error": float(np.max(np.abs(model - y))) / step,
            "feedforward_peak_per_m": float(np.max(np.abs(ff))) / step}


def reference_loop(plants, vcm_fb, pzt_fb, delay: int) -> ct.StateSpace:
    """The dual loop with inputs (the model position, the VCM feed-forward) and output the focus
    position (metres, as the design's blocks and conditioned plants take them): ``model - y`` into
    both feedbacks, the feed-forward added to the VCM's command (float, linear, nominal)."""
    pv = delayed_plant_ss(plants.vcm, delay)
    pm = delayed_plant_ss(plants.pzt, delay)
    cv, cm = vcm_fb.ss(), pzt_fb.ss()
    dt = pv.dt
    systems = [
        ct.ss(pv.A, pv.B, pv.C, pv.D, dt=dt, inputs=["uv"], outputs=["yv"], name="pv"),
        ct.ss(pm.A, pm.B, pm.C, pm.D, dt=dt, inputs=["um"], outputs=["ym"], name="pm"),
        ct.ss(cv.A, cv.B, cv.C, cv.D, dt=dt, inputs=["e"], outputs=["cv"], name="cv"),
        ct.ss(cm.A, cm.B, cm.C, cm.D, dt=dt, inputs=["e"], outputs=["um"], name="cm"),
        ct.summing_junction(inputs=["cv", "ff"], output="uv", dt=dt, name="sum_v"),
        ct.summing_junction(inputs=["yv", "ym"], output="y", dt=dt, name="sum_y"),
        ct.summing_junction(inputs=["rm", "-y"], output="e", dt=dt, name="sum_e"),
    ]
    return ct.interconnect(systems, inplist=["rm", "ff"], outlist=["y"], dt=dt)
