"""The plant a robust loop is designed on: the modes the loop sees.

``[controller.robust.vcm] design_model_max_hz = f`` (modal plants): the coprime factorisation
(F, L), the Q-filter's nominal ``N`` and the 2DOF feed-forward are built on the plant's modes
at or below ``f`` (a rigid body's included); the modes above it are dropped (modal truncation:
their static contribution is dropped with them, not turned into a feedthrough, so the design
model keeps the plant's relative degree).  Every loop, margin, robust sweep, robustness case and
simulation still runs on the full plant: the dropped modes are model error the design must
tolerate, and the notches (``controller.notches``) are what keep the loop off them.

Why: a DOB's order is about twice its design model's (X/Y, then the DOB term).  On the IEEJ
HDD benchmark's VCM (a rigid body and 15 modes from 5.3 to 44.8 kHz, 32 states) the full-model
DOB has some 70 states, every one of them balanced in 40 digits by the order reduction (minutes
per design), and the 15 modes the loop does not need to see are better notched than inverted.
"""
from __future__ import annotations

import dataclasses

from ..plant import ConditionedPlant, condition
from ..spec import ModalModel, PlantSpec

__all__ = ["design_plant", "truncated"]


def truncated(spec: PlantSpec, max_hz: float) -> PlantSpec:
    """``spec`` with its modes above ``max_hz`` dropped (config checks it is modal and keeps one)."""
    assert isinstance(spec.model, ModalModel)
    return dataclasses.replace(spec, model=spec.model.up_to(max_hz))


def design_plant(spec: PlantSpec, plant: ConditionedPlant, max_hz: float | None) -> ConditionedPlant:
    """The conditioned design model: ``plant`` itself without ``max_hz``."""
    if max_hz is None:
        return plant
    return condition(truncated(spec, max_hz), plant.fs_hz)
