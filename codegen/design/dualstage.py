"""Stage 3: the dual-stage parallel loop of thesis §4.1 with a PID per actuator.

Structure (Fig. 4.3): the focus error drives both controllers, and the spot
moves by the sum of both actuators,

    L(s) = Cv Pv + Cm Pm                      (Eq. 50)
    S(s) = 1 / (1 + Cm Pm + Cv Pv)            (Eq. 52)

Design order, following §4.2 (Eq. 51-52):

1. The VCM PID is tuned on its own loop ``Cv Pv`` and that loop must be
   closed-loop stable by itself (the drive must hold focus if the PZT is off).
2. The PZT PID has no integrator by default, so ``|Cm Pm| << |Cv Pv|`` as
   s -> 0 (Eq. 51): the VCM owns DC and the PZT stroke is not spent on it.
   It is tuned on the *dual* loop: ``Cv Pv + Cm Pm`` must cross 0 dB at the
   PZT crossover target with the PZT phase-margin floor.
3. Checks on the exact discrete loops (delay included): stability of the
   VCM-alone and dual closed loops, the phase- and gain-margin floors at
   every crossover, and that the PZT path dominates from the hand-off
   frequency upwards (Eq. 52: ``L -> Cm Pm`` at high frequency).
"""
from __future__ import annotations

import math

import numpy as np

from ..discretize import discretize_block
from ..errors import DesignError
from ..numerics import decide
from ..plant import ConditionedPlant
from ..spec import DriveSpec, PerActuator
from .loops import path_response_exact, LoopMargins, analyze_loop, loop_grid, path_response
from .model import Controller, Design
from .notch import AUTO_LOOP_GAIN, apply_notches, feedback_notches, is_auto, notches_response_exact, path_gain
from .pid import tune_pid

__all__ = ["design_pid_dual"]


def design_pid_dual(drive: DriveSpec, plants: PerActuator[ConditionedPlant]) -> Design:
    """Tune and check the PID baseline of the dual-stage loop.

    Raises
    ------
    DesignError
        Naming the config field whose target cannot be met.
    """
    loops_spec = drive.controller.pid.loops
    delay = drive.computation_delay
    fs = drive.sample_rate_hz
    clamp = PerActuator(*(loops_spec[a].anti_windup * drive.dac[a].full_scale for a in ("vcm", "pzt")))

    gains: dict[str, object] = {"vcm": None, "pzt": None}
    if is_auto(drive, "vcm") or is_auto(drive, "pzt"):
        # a first pass without the automatic notches tells them where the loop reaches a mode
        first = _tuned(drive, plants, clamp, {a: None for a in ("vcm", "pzt")})
        gains = _path_gains((first[1], plants.vcm), (first[3], plants.pzt), delay)
    vcm, vcm_d, pzt, pzt_d, info_v, info_m = _tuned(drive, plants, clamp, gains)
    vcm_path, pzt_path = (vcm_d, plants.vcm), (pzt_d, plants.pzt)

    grid = loop_grid(fs)
    loops = {
        "vcm": analyze_loop([vcm_path], delay, fs, grid),
        "pzt": analyze_loop([pzt_path], delay, fs, grid),
        "dual": analyze_loop([vcm_path, pzt_path], delay, fs, grid),
    }
    _check_floors("vcm", loops["vcm"], loops_spec.vcm.phase_margin_deg, loops_spec.vcm.gain_margin_db,
                  "the VCM loop alone")
    _check_floors("pzt", loops["dual"], loops_spec.pzt.phase_margin_deg, loops_spec.pzt.gain_margin_db,
                  "the dual loop Cv*Pv + Cm*Pm")

    lv = path_response(vcm_path, delay, grid)
    lm = path_response(pzt_path, delay, grid)
    handoff = _handoff(grid, lv, lm)
    if not decide("PID: hand-off frequency against the dual crossover (Hz)", "controller.pid.pzt.crossover_hz",
                  handoff, loops["dual"].crossover_hz, scale=loops["dual"].crossover_hz, above=False):
        raise DesignError("controller.pid.pzt.crossover_hz",
                          f"the PZT path does not take the high frequencies: |Cv*Pv| exceeds |Cm*Pm| "
                          f"up to {handoff:.1f} Hz, above the dual crossover "
                          f"{loops['dual'].crossover_hz:.1f} Hz")
    w100 = np.array([100.0])
    s100 = 1.0 / abs(1.0 + path_response(vcm_path, delay, w100)[0] + path_response(pzt_path, delay, w100)[0])
    return Design(drive=drive, plants=plants, controller=Controller((vcm_d, pzt_d)), loops=loops,
                  handoff_hz=handoff, handoff_crossings_hz=handoff_crossings(grid, lv, lm),
                  sensitivity_db_at_100_rad_s=20 * math.log10(s100), continuous=(vcm, pzt),
                  notches={"vcm": list(info_v), "pzt": list(info_m)})


def _path_gains(vcm_path, pzt_path, delay: int) -> dict:
    """What the PID's automatic notches are placed by (:func:`codegen.design.notch.feedback_notches`):
    the PZT path's loop gain; for the VCM path also its gain over the PZT path's, since the dual
    loop needs the PZT path on top above the dual crossover (the hand-off check)."""
    vcm_gain = path_gain(vcm_path, delay, "the VCM path's loop gain")
    pzt = path_gain(pzt_path, delay, "the PZT path's loop gain")

    def vcm(w: float) -> tuple[float, str]:
        lv, what = vcm_gain(w)
        lm, _ = pzt(w)
        over = AUTO_LOOP_GAIN * lv / lm if lm > 0 else math.inf
        return (lv, what) if lv >= over else (over, f"{AUTO_LOOP_GAIN:g} |Cv Pv| / |Cm Pm|")
    return {"vcm": vcm, "pzt": pzt}


def _tuned(drive: DriveSpec, plants: PerActuator[ConditionedPlant], clamp: PerActuator, gains: dict) -> tuple:
    """The two PIDs tuned with their notches (``gains``: each path's loop gain for the automatic
    ones, :func:`codegen.design.notch.feedback_notches`)."""
    loops_spec = drive.controller.pid.loops
    delay, fs = drive.computation_delay, drive.sample_rate_hz
    notch_v, info_v = feedback_notches(drive, plants.vcm, "vcm", loops_spec.vcm.crossover_hz, gains["vcm"])
    notch_m, info_m = feedback_notches(drive, plants.pzt, "pzt", loops_spec.pzt.crossover_hz, gains["pzt"])
    wc_v, wc_m = (2 * math.pi * loops_spec[a].crossover_hz for a in ("vcm", "pzt"))
    vcm = tune_pid("vcm", loops_spec.vcm, plants.vcm, delay, clamp.vcm, series=notches_response_exact(notch_v, wc_v))
    vcm_d = apply_notches(discretize_block(vcm, fs), notch_v, "controller.notches.vcm")
    vcm_path = (vcm_d, plants.vcm)
    pzt = tune_pid("pzt", loops_spec.pzt, plants.pzt, delay, clamp.pzt,
                   other=lambda w: np.array([path_response_exact(vcm_path, delay, float(w[0]))]),
                   series=notches_response_exact(notch_m, wc_m))
    pzt_d = apply_notches(discretize_block(pzt, fs), notch_m, "controller.notches.pzt")
    return vcm, vcm_d, pzt, pzt_d, info_v, info_m


#: The PID tuning meets its phase-margin target exactly (to 1e-12 deg): the floor holds to this.
PM_TOLERANCE_DEG = 1e-6


def _check_floors(actuator: str, m: LoopMargins, pm_floor: float, gm_floor: float, what: str) -> None:
    base = f"controller.pid.{actuator}"
    if not m.closed_loop_stable:
        raise DesignError(f"{base}.crossover_hz", f"{what} is unstable in closed loop (largest closed-loop "
                          f"pole |z| = {m.max_closed_loop_pole:.6f}); change the crossover or the margins")
    for i, (f_hz, pm) in enumerate(zip(m.crossovers_hz, m.phase_margins_deg)):
        if not decide(f"{what}: phase margin at crossover {i + 1} against its floor (deg)", f"{base}.phase_margin_deg",
                      abs(pm), pm_floor - PM_TOLERANCE_DEG, scale=180.0):
            raise DesignError(f"{base}.phase_margin_deg", f"{what} crosses 0 dB at {f_hz:.1f} Hz with "
                              f"{pm:.1f} deg of phase margin, below the floor of {pm_floor:g} deg")
    if math.isfinite(m.gain_margin_db) and not decide(f"{what}: gain margin against its floor (dB)",
                                                      f"{base}.gain_margin_db", m.gain_margin_db, gm_floor,
                                                      scale=max(abs(m.gain_margin_db), 1.0)):
        raise DesignError(f"{base}.gain_margin_db", f"{what} has {m.gain_margin_db:.1f} dB of gain margin, "
                          f"below the floor of {gm_floor:g} dB")
    if m.gain_reduction_margin_db is not None and not decide(
            f"{what}: gain reduction margin against its floor (dB)", f"{base}.gain_margin_db",
            m.gain_reduction_margin_db, gm_floor, scale=max(abs(m.gain_reduction_margin_db), 1.0)):
        raise DesignError(f"{base}.gain_margin_db", f"{what} is conditionally stable with only "
                          f"{m.gain_reduction_margin_db:.1f} dB of gain reduction margin, below the floor "
                          f"of {gm_floor:g} dB")


def handoff_crossings(w: np.ndarray, lv: np.ndarray, lm: np.ndarray) -> tuple[float, ...]:
    """Every frequency (Hz) where ``|Cv Pv| = |Cm Pm|``, ascending (log-interpolated on the grid)."""
    diff = np.abs(lv) - np.abs(lm)
    out = []
    for i in np.flatnonzero(np.diff(np.sign(diff))):
        x0, x1 = np.log(w[i]), np.log(w[i + 1])
        f = diff[i] / (diff[i] - diff[i + 1])
        out.append(float(np.exp(x0 + f * (x1 - x0)) / (2 * math.pi)))
    return tuple(out)


def _handoff(w: np.ndarray, lv: np.ndarray, lm: np.ndarray) -> float:
    """The highest crossing above which the PZT path dominates (the grid's top if the VCM still
    dominates there, 0 if the PZT dominates everywhere)."""
    diff = np.abs(lv) - np.abs(lm)
    crossings = handoff_crossings(w, lv, lm)
    if diff[-1] > 0:
        return float(w[-1] / (2 * math.pi))
    return crossings[-1] if crossings else 0.0
