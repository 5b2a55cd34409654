"""Stage 3, robust: DOB + 2DOF on the VCM and a robust PZT in the dual loop (thesis ch. 2, §4).

For each actuator, on its delayed ZOH plant: the state feedback F and the
observer L of the config, the doubly coprime factorisation, and (where the
config gives a Q-filter) the DOB controller C1 of Eq. 5; without one, the
central controller X/Y.  The VCM also gets the 2DOF of §2.4.

Signal flow (Fig. 4.4, Eq. 53 with the feed-forward on the VCM only):

    fb_error = error + (N_r R_m - 1) reference        (model-following error r_m - y)
    vcm      = C1v fb_error + D R reference
    pzt      = C1m fb_error

so y follows ``r_m = N_r R_m r`` exactly for the nominal plant, whatever the
feedback does; both controllers act on the deviation from the model.

The PZT gets no DOB integrators by default: its right-half-plane zeros and
its few-micrometre stroke do not allow a DOB with g(1) = 1, whose integral
action would move the VCM's DC load onto the PZT.  It gets the coprime
(observer-based) robust controller, with no integrator, so the VCM owns DC
(Eq. 51) and the PZT command stays within its DAC full scale (its stroke).

Checks: both central controllers stable (the closed-form realisation needs
it), the VCM loop stable on its own, the dual loop stable, the margin floors
on the VCM, PZT and dual loops (computation delay included), and the robust
stability sweep of :mod:`codegen.design.robust`.
"""
from __future__ import annotations

import dataclasses
import math

import control as ct
import numpy as np

from ..errors import DesignError
from ..numerics import decide
from ..plant import ConditionedPlant
from ..discretize import discretize_block
from ..spec import DriveSpec, LagLoopSpec, PerActuator, ReductionSpec, RobustLoopSpec
from .blocks import Branch, DiscreteBlock
from .coprime import Coprime, delayed_plant, factorize, feedback_gain, observer_gain
from .designmodel import design_plant
from .dob import dob_branches
from .dualstage import _handoff, design_pid_dual, handoff_crossings
from .notch import apply_notches, feedback_notches, is_auto, notches_response_exact, path_gain
from .lag import tune_lag
from .pid import tune_pid
from .loops import path_response_exact, LoopMargins, analyze_loop, loop_grid, path_response, paths_ss
from .model import Controller, Design
from .qfilter import QFilter, design_q_filter
from .reduce import closed_loop_change, reduce_block, unreduced
from .robust import robust_report
from .lowrate_twodof import design_lowrate_2dof, reference_loop, step_figures
from .twodof import feedforward_block, model_error_block, reference_model

__all__ = ["design_robust_dual", "factor_actuator", "settling_time"]


def factor_actuator(drive: DriveSpec, plant: ConditionedPlant, spec: RobustLoopSpec,
                    actuator: str) -> tuple[Coprime, QFilter | None]:
    """F and L from the config, the doubly coprime factors of the delayed ZOH ``plant`` (the design
    model, :func:`codegen.design.designmodel.design_plant`), and the Q-filter (``None`` without one)."""
    base = f"controller.robust.{actuator}"
    delay = drive.computation_delay
    p = delayed_plant(plant, delay)
    f, f_poles = feedback_gain(p, spec.feedback, plant.order, delay, f"{base}.feedback_{spec.feedback.method.value}")
    l, l_poles = observer_gain(p, spec.observer, plant.order, delay, f"{base}.observer_{spec.observer.method.value}")
    cp = factorize(p, f, l, f_poles, l_poles)
    radius = float(np.max(np.abs(np.linalg.eigvals(cp.central.a))))
    if not decide(f"{base}: central controller X/Y's largest pole radius against 1", f"{base}.observer_"
                  f"{spec.observer.method.value}", radius, 1.0, above=False):
        raise DesignError(f"{base}.observer_{spec.observer.method.value}",
                          f"the central controller X/Y is unstable (pole at |z| = {radius:.4f}); its "
                          "closed form would have no worst-case bound: choose other feedback or observer poles")
    q = None
    if spec.q_filter is not None:
        continuous_rd = len(plant.poles) - len(plant.zeros)
        q = design_q_filter(spec.q_filter, cp.nr, continuous_rd, drive.sample_rate_hz, f"{base}.q_filter")
    return cp, q


def _branches(cp: Coprime, q: QFilter | None, actuator: str) -> tuple:
    """dob_branches, with a failure of its parallel form reported against the config."""
    try:
        return dob_branches(cp, q)
    except ArithmeticError as exc:
        raise DesignError(f"controller.robust.{actuator}",
                          f"the controller has no accurate parallel realisation ({exc}); choose other "
                          "feedback or observer poles") from None


def _block(name: str, kind: str, source: str, target: str, branches: tuple[Branch, ...], drive: DriveSpec,
           actuator: str, anti_windup: float, params: dict) -> DiscreteBlock:
    return DiscreteBlock(name=name, kind=kind, input=source, output=target, fs_hz=drive.sample_rate_hz,
                         branches=branches, clamp=anti_windup * drive.dac[actuator].full_scale, method=None,
                         params=params)


def _params(cp: Coprime, q: QFilter | None) -> dict:
    out = {
        "feedback_poles_z": [[float(v.real), float(v.imag)] for v in np.linalg.eigvals(cp.n.a)],
        "observer_poles_z": [[float(v.real), float(v.imag)] for v in np.linalg.eigvals(cp.x.a)],
        "central_poles_z": [[float(v.real), float(v.imag)] for v in np.linalg.eigvals(cp.central.a)],
        "n_relative_degree": cp.relative_degree,
        "n_zeros_inverted": [[float(v.real), float(v.imag)] for v in cp.zeros_inside],
        "n_zeros_not_inverted": [[float(v.real), float(v.imag)] for v in cp.zeros_outside],
        "n_r": [float(v) for v in cp.nr],
        "bezout_error": cp.bezout_error(np.exp(1j * np.linspace(1e-4, math.pi, 400))),
    }
    if q is not None:
        out["q_filter"] = {"b": [float(v) for v in q.b], "a": [float(v) for v in q.a],
                           "zeros_at_dc": q.zeros_at_dc, "cutoff_hz": q.cutoff_hz,
                           "c_hat_roots_z": [[float(v.real), float(v.imag)] for v in q.c_hat_roots()]}
    return out


#: The PID tuning meets its phase-margin target exactly (to 1e-12 deg): the floor holds to this.
PM_TOLERANCE_DEG = 1e-6


def _check(name: str, m: LoopMargins, gm_floor: float, pm_floor: float, need_stable: bool) -> None:
    if need_stable and not m.closed_loop_stable:
        raise DesignError("controller.robust", f"the {name} loop is unstable in closed loop (pole at |z| = "
                          f"{m.max_closed_loop_pole:.6f})")
    for i, (f_hz, pm) in enumerate(zip(m.crossovers_hz, m.phase_margins_deg)):
        if not decide(f"the {name} loop: phase margin at crossover {i + 1} against its floor (deg)",
                      "controller.robust.phase_margin_deg", abs(pm), pm_floor - PM_TOLERANCE_DEG, scale=180.0):
            raise DesignError("controller.robust.phase_margin_deg",
                              f"the {name} loop crosses 0 dB at {f_hz:.1f} Hz with {pm:.1f} deg of phase margin, "
                              f"below the floor of {pm_floor:g} deg")
    if math.isfinite(m.gain_margin_db) and not decide(f"the {name} loop: gain margin against its floor (dB)",
                                                      "controller.robust.gain_margin_db", m.gain_margin_db, gm_floor,
                                                      scale=max(abs(m.gain_margin_db), 1.0)):
        raise DesignError("controller.robust.gain_margin_db", f"the {name} loop has {m.gain_margin_db:.1f} dB "
                          f"of gain margin, below the floor of {gm_floor:g} dB")
    if m.gain_reduction_margin_db is not None and not decide(
            f"the {name} loop: gain reduction margin against its floor (dB)", "controller.robust.gain_margin_db",
            m.gain_reduction_margin_db, gm_floor, scale=max(abs(m.gain_reduction_margin_db), 1.0)):
        raise DesignError("controller.robust.gain_margin_db", f"the {name} loop is conditionally stable with "
                          f"{m.gain_reduction_margin_db:.1f} dB of gain reduction margin, below the floor of "
                          f"{gm_floor:g} dB")


def _settling(sys: ct.StateSpace, fs: float, band: float = 0.02) -> float | None:
    return settling_time(np.ravel(ct.forced_response(sys, U=np.ones(int(0.05 * fs))).outputs), fs, band)


def settling_time(y: np.ndarray, fs: float, band: float = 0.02) -> float | None:
    """The time from ``y[0]`` after which ``y`` stays within ``band`` of its last value (None: it is still
    outside at the record's last-but-one sample)."""
    final = y[-1]
    outside = np.flatnonzero(np.abs(y - final) > band * abs(final))
    if len(outside) == 0:
        return 0.0
    return None if outside[-1] >= len(y) - 1 else float((outside[-1] + 1) / fs)


def _pzt_block(drive: DriveSpec, plants: PerActuator[ConditionedPlant], vcm: DiscreteBlock, source: str,
               name_suffix: str = "") -> tuple[DiscreteBlock, Coprime | None, tuple[dict, ...]]:
    """The PZT controller, designed against the dual loop with ``vcm`` closing the VCM path, with
    its notches (and what they are)."""
    spec = drive.controller.robust
    assert spec is not None
    loop = spec.pzt
    field = "controller.notches.pzt"
    delay = drive.computation_delay
    crossover = loop.crossover_hz if not isinstance(loop, RobustLoopSpec) else drive.controller.pid.loops.pzt.crossover_hz
    if isinstance(loop, RobustLoopSpec):
        cp, q = factor_actuator(drive, design_plant(drive.plants.pzt, plants.pzt, loop.design_model_max_hz), loop,
                                "pzt")
        name = ("pzt_dob" if q is not None else "pzt_robust") + name_suffix
        block = _block(name, "dob" if q is not None else "coprime", source, "pzt", _branches(cp, q, "pzt"), drive,
                       "pzt", loop.anti_windup, _params(cp, q))
        notches, info = feedback_notches(drive, plants.pzt, "pzt", crossover, _path_gain(block, plants.pzt, delay))

        def finish(b: DiscreteBlock) -> DiscreteBlock:
            return apply_notches(b, notches, field)

        # reduced like the VCM's, judged in the PZT-alone and the dual loop it closes with ``vcm``
        full, grid = finish(block), loop_grid(drive.sample_rate_hz)

        def error(candidate: DiscreteBlock) -> tuple[float, float]:
            return closed_loop_change(full, finish(candidate), plants.pzt,
                                      ([(full, plants.pzt)], [(full, plants.pzt), (vcm, plants.vcm)]), delay, grid)

        reduced, reduction = reduce_block(block, error, loop.reduction, "controller.robust.pzt.reduced_order")
        out = finish(reduced)
        return dataclasses.replace(out, params={**out.params, "reduction": reduction}), cp, info

    # the lead (tune_pid) or the flat PZT's low-pass (tune_lag), both tuned on the dual loop
    lag = isinstance(loop, LagLoopSpec)
    wc = 2 * math.pi * crossover

    def tuned(gain):
        notches, info = feedback_notches(drive, plants.pzt, "pzt", crossover, gain)
        series = notches_response_exact(notches, wc)
        if lag:
            block = tune_lag("pzt_lag", loop, plants.pzt, delay, drive.dac.pzt.full_scale,
                             path_response_exact((vcm, plants.vcm), delay, wc), series, "controller.robust.pzt")
        else:
            cont = tune_pid("pzt", loop, plants.pzt, delay, loop.anti_windup * drive.dac.pzt.full_scale,
                            other=lambda w: np.array([path_response_exact((vcm, plants.vcm), delay, float(w[0]))]),
                            field_prefix="controller.robust.pzt", series=series)
            block = discretize_block(cont, drive.sample_rate_hz)
        return apply_notches(block, notches, field), info

    block, info = tuned(None)
    if is_auto(drive, "pzt"):      # a second pass, told where the first one's loop reaches a mode
        block, info = tuned(_path_gain(block, plants.pzt, delay))
    name, kind = ("pzt_lag", "lag") if lag else ("pzt_lead", "lead")
    return dataclasses.replace(block, name=name + name_suffix, kind=kind, input=source), None, info


def _path_gain(block: DiscreteBlock, plant: ConditionedPlant, delay: int):
    return path_gain((block, plant), delay, "the path's loop gain")


def _vcm_notches(drive: DriveSpec, plants: PerActuator[ConditionedPlant], q: QFilter | None,
                 block: DiscreteBlock) -> tuple[tuple, tuple[dict, ...]]:
    """The VCM feedback's notches; under "auto" for a loop crossing over near the Q-filter's
    cutoff (the DOB's bandwidth), or the PID's crossover without one, where the un-notched
    ``block``'s loop reaches the mode."""
    spec = drive.controller.robust
    assert spec is not None
    crossover = (spec.vcm.q_filter.cutoff_hz if q is not None and spec.vcm.q_filter is not None
                 else drive.controller.pid.loops.vcm.crossover_hz)
    return feedback_notches(drive, plants.vcm, "vcm", crossover,
                            _path_gain(block, plants.vcm, drive.computation_delay))


def design_robust_dual(drive: DriveSpec, plants: PerActuator[ConditionedPlant]) -> Design:
    """The robust dual-stage design and its comparisons.

    Raises
    ------
    DesignError
        Naming the config field behind a target that cannot be met.
    """
    spec = drive.controller.robust
    assert spec is not None
    delay = drive.computation_delay
    fs = drive.sample_rate_hz
    notes = []
    try:
        pid = design_pid_dual(drive, plants).controller
    except DesignError as exc:
        # a baseline the user did not ask for (derived from bandwidth_hz) is a comparison, not the
        # servo: its failure is reported, not fatal
        if not any(why.startswith("controller.pid.") for why in drive.controller.defaults):
            raise
        pid = None
        notes.append(f"no PID comparison (its tables derived from controller.bandwidth_hz): {exc}")
    rm_spec = spec.vcm.reference_model
    source = "fb_error" if rm_spec is not None else "error"
    reductions: dict[str, dict] = {}
    model_v = design_plant(drive.plants.vcm, plants.vcm, spec.vcm.design_model_max_hz)
    cp_v, q_v = factor_actuator(drive, model_v, spec.vcm, "vcm")
    vcm_plain = _block("vcm_dob" if q_v is not None else "vcm_robust", "dob" if q_v is not None else "coprime",
                       source, "vcm", _branches(cp_v, q_v, "vcm"), drive, "vcm", spec.vcm.anti_windup,
                       _params(cp_v, q_v))
    notch_v, info_v = _vcm_notches(drive, plants, q_v, vcm_plain)

    def finish_v(block: DiscreteBlock) -> DiscreteBlock:
        return apply_notches(block, notch_v, "controller.notches.vcm")

    grid = loop_grid(fs)
    vcm_fb = finish_v(vcm_plain)
    pzt_fb, _cp_m, info_m = _pzt_block(drive, plants, vcm_fb, source)
    # the reduction is judged in the loops the full design closes; the PZT is then designed
    # again against the reduced VCM, which is what it runs beside
    def loop_error(candidate: DiscreteBlock) -> tuple[float, float]:
        return closed_loop_change(vcm_fb, finish_v(candidate), plants.vcm,
                                  ([(vcm_fb, plants.vcm)], [(vcm_fb, plants.vcm), (pzt_fb, plants.pzt)]), delay, grid)

    reduced, reduction_v = reduce_block(vcm_plain, loop_error, spec.vcm.reduction,
                                        "controller.robust.vcm.reduced_order")
    if reduced is not vcm_plain:
        vcm_fb = finish_v(reduced)
        pzt_fb, _cp_m, info_m = _pzt_block(drive, plants, vcm_fb, source)
    if rm_spec is not None:
        _check_reference_order(rm_spec.order, plants.vcm)
        rm = reference_model(rm_spec, 1.0 / fs)
        info = {"reference_model_hz": rm_spec.bandwidth_hz, "order": rm_spec.order}
        if rm_spec.decimation > 1:
            # at the learning's rate, read interpolated (codegen.design.lowrate_twodof); not reduced
            two_dof = design_lowrate_2dof(model_v, rm_spec, delay, rm_spec.decimation)
            info = {**info, "decimation": two_dof.rate, "phase": two_dof.phase_ff}
            low = {"fs_hz": fs / two_dof.rate}
            model = dataclasses.replace(_block("vcm_2dof_model", "2dof_model", "reference", "fb_error",
                                               (Branch(two_dof.model_ahead),), drive, "vcm", 1.0, info),
                                        read_phase=two_dof.phase_ff + 1, **low)
            ff = dataclasses.replace(_block("vcm_2dof_ff", "2dof_feedforward", "reference", "vcm",
                                            (Branch(two_dof.feedforward),), drive, "vcm", 1.0, info),
                                     read_phase=two_dof.phase_ff, **low)
            reductions["vcm_2dof_ff"] = unreduced(ff)
            # the model's full-rate part: fb_error = error + model - reference (N_r R_m - 1)
            sums = (("fb_error", ("error", "-reference")),)
        else:
            two_dof = None
            model = _block("vcm_2dof_model", "2dof_model", "reference", "fb_error",
                           (Branch(model_error_block(cp_v, rm)),), drive, "vcm", 1.0, info)
            ff = _block("vcm_2dof_ff", "2dof_feedforward", "reference", "vcm",
                        (Branch(feedforward_block(cp_v, rm, model_v, delay)),), drive, "vcm", 1.0, info)
            ff, reductions["vcm_2dof_ff"] = _reduced_feedforward(ff, spec.vcm.reduction, plants,
                                                                 (vcm_fb, pzt_fb), delay, grid)
            sums = (("fb_error", ("error",)),)
        controller = Controller((model, vcm_fb, pzt_fb, ff), sums)
    else:
        controller = Controller((vcm_fb, pzt_fb))

    vcm_path = (vcm_fb, plants.vcm)
    pzt_path = (pzt_fb, plants.pzt)
    loops = {"vcm": analyze_loop([vcm_path], delay, fs, grid),
             "pzt": analyze_loop([pzt_path], delay, fs, grid),
             "dual": analyze_loop([vcm_path, pzt_path], delay, fs, grid)}
    rob = spec.robustness
    _check("VCM", loops["vcm"], rob.gain_margin_db, rob.phase_margin_deg, need_stable=True)
    _check("dual", loops["dual"], rob.gain_margin_db, rob.phase_margin_deg, need_stable=True)
    _check("PZT", loops["pzt"], rob.gain_margin_db, rob.phase_margin_deg, need_stable=False)

    w100 = np.array([100.0])
    s100 = 1.0 / abs(1.0 + path_response(vcm_path, delay, w100)[0] + path_response(pzt_path, delay, w100)[0])
    lv, lm = path_response(vcm_path, delay, grid), path_response(pzt_path, delay, grid)
    handoff, crossings = _handoff(grid, lv, lm), handoff_crossings(grid, lv, lm)
    robust = robust_report(plants.vcm, drive.plants.vcm.output_unit_m, cp_v, q_v, vcm_fb, pzt_path, delay, rob,
                           grid)
    robust["reduction"] = {"vcm": reduction_v, **reductions}
    if "reduction" in pzt_fb.params:
        robust["reduction"]["pzt"] = pzt_fb.params["reduction"]
    robust["pzt_stroke_m"] = abs(plants.pzt.dc_gain) * drive.dac.pzt.full_scale if not plants.pzt.rigid_body else None
    if not robust["all_stable"]:
        raise DesignError("controller.robust.robustness.ks_scale",
                          f"a closed loop with the VCM spring constant scaled within {list(rob.ks_scale)} is "
                          f"unstable (pole at |z| = {robust['max_closed_loop_pole']:.6f})")

    comparisons = {"feedback": Controller(tuple(dataclasses.replace(b, input="error") for b in (vcm_fb, pzt_fb)))}
    if pid is not None:
        comparisons = {"pid": pid, **comparisons}
    vcm_central = apply_notches(_block("vcm_central", "coprime", "error", "vcm", _branches(cp_v, None, "vcm"), drive,
                                       "vcm", spec.vcm.anti_windup, {}), notch_v, "controller.notches.vcm")
    try:
        pzt_central, _, _ = _pzt_block(drive, plants, vcm_central, "error", "_central")
        central_loop = analyze_loop([(vcm_central, plants.vcm), (pzt_central, plants.pzt)], delay, fs, grid)
        if central_loop.closed_loop_stable:
            comparisons["robust"] = Controller((vcm_central, pzt_central))
        else:
            notes.append("the robust comparison (central X/Y on the VCM) is unstable in the dual loop")
    except DesignError as exc:
        notes.append(f"no robust comparison: {exc}")
    robust["comparison_notes"] = notes

    ol = paths_ss([vcm_path, pzt_path], delay)
    settle_fb = _settling(ct.feedback(ol, 1), fs)
    settle_2dof = None
    if rm_spec is not None and two_dof is not None:
        # the closed loop's step response: between the low-rate instants the model is a straight line
        figures = step_figures(two_dof, reference_loop(plants, vcm_fb, pzt_fb, delay), fs)
        settle_2dof = figures["settling_s"]
        peak = figures["feedforward_peak_per_m"]
        robust["two_dof"] = {"feedforward_peak_per_m": peak, "max_unsaturated_step_m": drive.dac.vcm.full_scale / peak,
                             "decimation": two_dof.rate, "overshoot": figures["overshoot"],
                             "model_error": figures["model_error"]}
    elif rm_spec is not None:
        model_ss = controller.block("vcm_2dof_model").ss()
        settle_2dof = _settling(ct.parallel(model_ss, ct.ss([], [], [], [[1.0]], dt=1 / fs)), fs)  # N_r R_m
        robust["two_dof"] = _feedforward_reach(controller.block("vcm_2dof_ff").ss(), drive)
    robust["linear_settling_s"] = {"feedback": settle_fb, "two_dof": settle_2dof}
    table = (
        ("|S(j100 rad/s)|", "-60 dB (spec)", f"{20 * math.log10(s100):.1f} dB"),
        ("||E_in g||_inf, Ks +-20%", "< 1", f"{robust['hinf_Ein_g']:.3f}"),
        ("all Ks-perturbed loops stable", "yes", "yes" if robust["all_stable"] else "no"),
        ("||x_pd S||_inf (model units)", "< 0.01", f"{robust['disturbance_norm']:.3g}"),
        ("step settling, feedback (linear)", "6.2 ms", _ms(settle_fb)),
        ("step settling, 2DOF (linear)", "5.5 ms", _ms(settle_2dof)),
        ("VCM loop crossover", "114.57 Hz (seesaw bandwidth)", f"{loops['vcm'].crossover_hz:.1f} Hz"),
        ("dual loop crossover", "PZT works 1-4 kHz", f"{loops['dual'].crossover_hz:.1f} Hz"),
        ("dual loop gain / phase margin", ">= 6 dB / 30 deg (target)",
         f"{loops['dual'].gain_margin_db:.1f} dB / {loops['dual'].phase_margin_deg:.1f} deg"),
    )
    return Design(drive=drive, plants=plants, controller=controller, loops=loops, handoff_hz=handoff,
                  handoff_crossings_hz=crossings,
                  sensitivity_db_at_100_rad_s=20 * math.log10(s100), robust=robust, comparisons=comparisons,
                  thesis_table=table, notches={"vcm": list(info_v), "pzt": list(info_m)})


def _reduced_feedforward(ff: DiscreteBlock, spec: ReductionSpec, plants: PerActuator[ConditionedPlant],
                         feedback: tuple[DiscreteBlock, DiscreteBlock], delay: int,
                         grid: np.ndarray) -> tuple[DiscreteBlock, dict]:
    """The 2DOF feed-forward D R reduced like the feedback (:mod:`codegen.design.reduce`), judged by
    how much it changes the reference response (:func:`codegen.design.reduce.closed_loop_change` against
    ``spec.feedforward_tolerance``).  Not for a rigid body: its D R has zeros at exactly z = 1 (no
    response to a constant reference), which a residualised model keeps only to rounding."""
    order = "full" if spec.order == "full" or plants.vcm.rigid_body else "auto"
    loop = ((feedback[0], plants.vcm), (feedback[1], plants.pzt))

    def error(candidate: DiscreteBlock) -> tuple[float, float]:
        return closed_loop_change(ff, candidate, plants.vcm, (loop,), delay, grid)

    return reduce_block(ff, error, ReductionSpec(order=order, tolerance=spec.feedforward_tolerance),
                        "controller.robust.vcm.feedforward_reduction_tolerance")


def _check_reference_order(order: int, plant: ConditionedPlant) -> None:
    """R_m / P must be proper in continuous time, or D R is an impulse train.

    The feed-forward ``D R = R_m N_r / P`` inverts the plant: with a
    reference model of order below the plant's relative degree it
    differentiates the reference (for the mini-ODD VCM, relative degree 3,
    a 2nd-order 600 Hz model asks 48 V of a 5 V driver for a 2 um step).
    """
    rd = len(plant.poles) - len(plant.zeros)
    if order < rd:
        raise DesignError("controller.robust.vcm.reference_model.order",
                          f"{order} is below the VCM plant's relative degree, {rd}: the feed-forward R_m / P "
                          "would differentiate the reference (an impulse per step, far beyond the DAC)")


def _feedforward_reach(ff: ct.StateSpace, drive: DriveSpec) -> dict:
    """The feed-forward's peak command per metre of reference step, and the
    largest step it can take without saturating the VCM DAC."""
    n = int(0.05 * drive.sample_rate_hz)
    u = np.asarray(ct.forced_response(ff, U=np.ones(n)).outputs).ravel()
    peak = float(np.max(np.abs(u)))
    return {"feedforward_peak_per_m": peak, "max_unsaturated_step_m": drive.dac.vcm.full_scale / peak}


def _ms(t: float | None) -> str:
    return "never within 50 ms" if t is None else f"{1e3 * t:.2f} ms"
