"""``identify --write-plant``: the identified model as a ``[plants.<actuator>]`` section of a drive config.

Written in the ``zpk`` form (poles and zeros in rad/s, conjugates present, and
the gain): roots keep their precision where polynomial coefficients of a
high-order model would not (the thesis' own print shows why).  The section is
checked by the config reader before it is written.
"""
from __future__ import annotations

import numpy as np

from ..errors import ConfigError
from .model import Identified

__all__ = ["plant_section"]


def _roots(values: np.ndarray) -> str:
    items = sorted(values, key=lambda x: (abs(x), x.imag))
    return "[" + ", ".join(f"[{float(x.real)!r}, {float(0.0 if abs(x.imag) < 1e-12 * abs(x) else x.imag)!r}]"
                           for x in items) + "]"


def plant_section(model: Identified, actuator: str, output_unit_m: float, input_unit: str, source: str) -> str:
    if np.any(model.poles.real >= 0):
        raise ConfigError("--write-plant", actuator, "the identified model has unstable poles, which a drive "
                          "config refuses; add --reflect-unstable")
    text = (f"# Identified by `servogen identify {source}`: {model.kind} data, {model.method}, "
            f"order {len(model.den) - 1}, fit {model.fit_percent:.2f} %.\n"
            f"[plants.{actuator}]\n"
            'form = "zpk"\n'
            f"zeros = {_roots(model.zeros)}\n"
            f"poles = {_roots(model.poles)}\n"
            f"gain = {float(model.gain)!r}\n"
            f"output_unit_m = {float(output_unit_m)!r}\n"
            f'input_unit = "{input_unit}"\n')
    return text
