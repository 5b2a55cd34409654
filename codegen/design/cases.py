"""Robustness cases (``[robustness] cases``): the designed feedback checked on named plant cases.

A case moves the plants as a temperature or a production corner does (the IEEJ HDD benchmark's
nine: low, room and high temperature times the PZT gain -5/0/+5 %): every mode's frequency and
damping scaled, and the whole gain.  Frequency scaling is a change of stiffness: the mode's
residue ``g w^2`` (modal mass and input coupling) is kept, so its DC gain moves by
``1 / freq_scale^2``, unless ``keep_dc_gain`` (a calibrated actuator, as the benchmark's PZT,
normalised to unit DC gain in every case).  The case plants are checked against, never designed
on, so their ZOH is LAPACK's.

For each case, with the design's feedback blocks unchanged: the VCM loop alone and the dual
loop must be stable in closed loop and keep the design's margin floors (the robust servo's
``controller.robust`` floors, or the PID tables' for the baseline; a tuned phase margin sits on
its floor, which holds to ``PM_TOLERANCE_DEG``); the PZT loop alone is reported.  A case that fails is refused naming it, with its figures.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import DesignError
from ..numerics import decide
from ..plant import ConditionedPlant, condition
from ..spec import ControllerType, DriveSpec, ModalModel, Mode, PerActuator, PlantSpec, PlantVariation
from .dualstage import PM_TOLERANCE_DEG
from .loops import analyze_loop, loop_grid
from .model import Design
from .robust import gain_perturbed_plant

__all__ = ["varied_plant", "check_cases", "margin_floors"]


def varied_plant(spec: PlantSpec, variation: PlantVariation, fs_hz: float) -> ConditionedPlant:
    """``spec``'s plant moved by ``variation`` (module doc)."""
    model = spec.model
    if variation.freq_scale != 1.0 or variation.damping_scale != 1.0:
        assert isinstance(model, ModalModel)      # config refuses the others
        f, z = variation.freq_scale, variation.damping_scale
        modes = tuple(m if m.freq_hz == 0.0 else
                      Mode(m.freq_hz * f, m.damping * z, m.gain if variation.keep_dc_gain else m.gain / (f * f))
                      for m in model.modes)
        model = dataclasses.replace(model, modes=modes)
    plant = condition(dataclasses.replace(spec, model=model), fs_hz, exact_zoh=False)
    return gain_perturbed_plant(plant, variation.gain_scale) if variation.gain_scale != 1.0 else plant


def margin_floors(drive: DriveSpec) -> dict[str, tuple[float, float, str]]:
    """Per checked loop: (gain margin floor dB, phase margin floor deg, config field)."""
    if drive.controller.type is ControllerType.ROBUST and drive.controller.robust is not None:
        rob = drive.controller.robust.robustness
        return {"vcm": (rob.gain_margin_db, rob.phase_margin_deg, "controller.robust"),
                "dual": (rob.gain_margin_db, rob.phase_margin_deg, "controller.robust")}
    loops = drive.controller.pid.loops
    return {"vcm": (loops.vcm.gain_margin_db, loops.vcm.phase_margin_deg, "controller.pid.vcm"),
            "dual": (loops.pzt.gain_margin_db, loops.pzt.phase_margin_deg, "controller.pid.pzt")}


def check_cases(design: Design) -> tuple[dict, ...]:
    """Every case of ``design.drive.cases`` on the design's feedback (module doc).

    Raises
    ------
    DesignError
        Naming the case (``robustness.cases[i]``), the loop and the figure that fails.
    """
    drive = design.drive
    if not drive.cases:
        return ()
    fs, delay = drive.sample_rate_hz, drive.computation_delay
    grid = loop_grid(fs)
    vcm_block, pzt_block = (design.controller.feedback(a) for a in ("vcm", "pzt"))
    floors = margin_floors(drive)
    out = []
    for i, case in enumerate(drive.cases):
        field = f"robustness.cases[{i}]"
        plants = PerActuator(varied_plant(drive.plants.vcm, case.vcm, fs), varied_plant(drive.plants.pzt, case.pzt, fs))
        vcm_path, pzt_path = (vcm_block, plants.vcm), (pzt_block, plants.pzt)
        loops = {"vcm": analyze_loop([vcm_path], delay, fs, grid), "pzt": analyze_loop([pzt_path], delay, fs, grid),
                 "dual": analyze_loop([vcm_path, pzt_path], delay, fs, grid)}
        for name, (gm_floor, pm_floor, floor_field) in floors.items():
            m = loops[name]
            what = f"case '{case.name}', the {'VCM' if name == 'vcm' else 'dual'} loop"
            if not decide(f"{what}: largest closed-loop pole radius against 1", field, m.max_closed_loop_pole, 1.0,
                          above=False):
                raise DesignError(field, f"{what} is unstable (closed-loop pole at |z| = {m.max_closed_loop_pole:.6f})")
            for k, (f_hz, pm) in enumerate(zip(m.crossovers_hz, m.phase_margins_deg)):
                if not decide(f"{what}: phase margin at crossover {k + 1} against its floor (deg)",
                              f"{floor_field}.phase_margin_deg", abs(pm), pm_floor - PM_TOLERANCE_DEG, scale=180.0):
                    raise DesignError(field, f"{what} crosses 0 dB at {f_hz:.1f} Hz with {abs(pm):.1f} deg of phase "
                                      f"margin, below the floor of {pm_floor:g} deg")
            for label, margin in (("gain margin", m.gain_margin_db), ("gain reduction margin", m.gain_reduction_margin_db)):
                if margin is None or not np.isfinite(margin):
                    continue
                if not decide(f"{what}: {label} against its floor (dB)", f"{floor_field}.gain_margin_db", margin,
                              gm_floor, scale=max(abs(margin), 1.0)):
                    raise DesignError(field, f"{what} has {margin:.1f} dB of {label}, below the floor of {gm_floor:g} dB")
        out.append({"name": case.name, "loops": {k: v.as_json() for k, v in loops.items()}})
    return tuple(out)
