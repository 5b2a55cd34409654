"""``servogen pzt``: the bimorph calculator of thesis §6.2 (Eq. 60-61) over the material table of Fig. 6.3.

Eq. 60, the free tip deflection of a series bimorph of length L and total
thickness t at voltage V::

    delta = 3 d31 V L^2 / (2 t^2)

d31 V is a length (m/V times V) and L^2 / t^2 is a pure number, so delta is
in metres.  The thesis evaluates it for S-2 (15 mm x 1 mm, 120 V) as
``3 * 460e-12 * 120 * (15 mm)^2 / (2 * (1 mm)^2)`` and prints 18.63e-9 m;
the same arithmetic is 1.863e-5 m, 18.63 um (the figure's displacement row
carries the same slip, "nm").  The table gives only the piezoelectric
constant d33; the thesis puts it in for d31, and so does this calculator by
default (``--d31-pm-per-v`` takes a measured d31, which for PZT ceramics is about
0.45 d33 in magnitude and gives a proportionally smaller stroke).

Eq. 61, the resonance::

    f_r = t N / (3 L^2)

with N the frequency constant in Hz*m (the thesis writes "2020 Hz/m"; only
Hz*m makes f_r a frequency).  The thesis takes the planar constant N_p and
prints 2992.2592 Hz for S-2; the arithmetic gives 2992.59 Hz (its table:
2992).
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from ..errors import ConfigError
from ..output import write_json

__all__ = ["Material", "BimorphResult", "deflection_m", "materials", "bimorph", "pzt_command"]

_TABLE = Path(__file__).with_name("pzt_materials.toml")


@dataclass(frozen=True)
class Material:
    name: str
    d33_m_per_v: float | None
    frequency_constant_hz_m: float | None   # N_p, the constant Eq. 61 uses
    density_kg_m3: float
    printed_resonance_hz: float | None
    printed_displacement_nm: float | None
    properties: dict


@dataclass(frozen=True)
class BimorphResult:
    material: Material
    length_m: float
    thickness_m: float
    voltage_v: float
    coefficient_m_per_v: float
    coefficient_source: str
    displacement_m: float
    resonance_hz: float

    def as_json(self) -> dict:
        m = self.material
        doc = {
            "material": m.name, "length_m": self.length_m, "thickness_m": self.thickness_m,
            "voltage_v": self.voltage_v, "coefficient_m_per_v": self.coefficient_m_per_v,
            "coefficient_source": self.coefficient_source,
            "displacement_m": self.displacement_m, "resonance_hz": self.resonance_hz,
            "frequency_constant_hz_m": m.frequency_constant_hz_m,
            "equations": {"displacement": "3 d31 V L^2 / (2 t^2)  (Eq. 60)",
                          "resonance": "t N_p / (3 L^2)  (Eq. 61, N_p in Hz*m)"},
            "material_properties": m.properties,
        }
        if m.printed_displacement_nm is not None:
            # The figure's rows are Eq. 60/61 at 15 mm x 1 mm and 120 V: scale them to this geometry.
            ref = deflection_m(m.d33_m_per_v or 0.0, 120.0, 15e-3, 1e-3)
            doc["thesis_printed"] = {
                "displacement_nm_at_15x1mm_120v": m.printed_displacement_nm,
                "resonance_hz_at_15x1mm": m.printed_resonance_hz,
                "what_the_formula_gives_at_15x1mm_120v_m": ref,
                "slip": "the figure prints the displacement in nm; Eq. 60's units give metres, "
                        f"{ref * 1e6:.4g} um: 1000 times the printed number",
            }
        return doc


def deflection_m(coefficient_m_per_v: float, voltage_v: float, length_m: float, thickness_m: float) -> float:
    """Eq. 60: the free tip deflection of a series bimorph, ``3 d31 V L^2 / (2 t^2)``."""
    return 3.0 * coefficient_m_per_v * abs(voltage_v) * length_m ** 2 / (2.0 * thickness_m ** 2)


def materials() -> dict[str, Material]:
    """The table of Fig. 6.3, from ``pzt_materials.toml``."""
    with open(_TABLE, "rb") as fh:
        doc = tomllib.load(fh)
    out = {}
    for name, row in doc["materials"].items():
        printed = row.get("printed", {})
        out[name] = Material(
            name=name,
            d33_m_per_v=row["d33_pm_per_v"] * 1e-12 if "d33_pm_per_v" in row else None,
            frequency_constant_hz_m=row.get("frequency_constant_planar_hz_m"),
            density_kg_m3=row["density_kg_m3"],
            printed_resonance_hz=printed.get("resonance_hz"),
            printed_displacement_nm=printed.get("displacement_nm_at_120v"),
            properties={k: v for k, v in row.items() if k != "printed"})
    return out


def bimorph(material: str, length_mm: float, thickness_mm: float, voltage_v: float,
            d31_pm_per_v: float | None = None) -> BimorphResult:
    """Eq. 60 and 61 for one bimorph; bad values raise ConfigError naming the option."""
    table = materials()
    if material not in table:
        raise ConfigError("--material", material, f"is not in the table of Fig. 6.3 ({', '.join(table)})")
    m = table[material]
    for flag, value in (("--length-mm", length_mm), ("--thickness-mm", thickness_mm)):
        if not value > 0 or value != value or value == float("inf"):
            raise ConfigError(flag, value, "must be a positive length")
    if not thickness_mm < length_mm:
        raise ConfigError("--thickness-mm", thickness_mm, f"must be below the length ({length_mm} mm): "
                          "Eq. 60 is the bending of a thin beam")
    if not abs(voltage_v) < 1e5 or voltage_v != voltage_v:
        raise ConfigError("--voltage", voltage_v, "must be a finite voltage")
    if d31_pm_per_v is not None:
        if not 0 < abs(d31_pm_per_v) < 1e4:
            raise ConfigError("--d31-pm-per-v", d31_pm_per_v, "must be a non-zero coefficient in pm/V")
        coef, source = abs(d31_pm_per_v) * 1e-12, "d31 given (--d31-pm-per-v)"
    elif m.d33_m_per_v is None:
        raise ConfigError("--material", material, "has no piezoelectric constant in Fig. 6.3; give --d31-pm-per-v")
    else:
        coef, source = m.d33_m_per_v, ("d33 of Fig. 6.3, used for d31 as the thesis does (a measured d31, "
                                       "about 0.45 d33 for PZT, gives a proportionally smaller stroke)")
    if m.frequency_constant_hz_m is None:
        raise ConfigError("--material", material, "has no frequency constant in Fig. 6.3")
    length, thickness = length_mm * 1e-3, thickness_mm * 1e-3
    displacement = deflection_m(coef, voltage_v, length, thickness)
    resonance = thickness * m.frequency_constant_hz_m / (3.0 * length ** 2)
    return BimorphResult(m, length, thickness, voltage_v, coef, source, displacement, resonance)


def pzt_command(args) -> int:
    """``servogen pzt``: print the result, and write it with ``--json``."""
    r = bimorph(args.material, args.length_mm, args.thickness_mm, args.voltage, args.d31_pm_per_v)
    if args.json:
        write_json(args.json, r.as_json())
    if args.json != "-":
        print(f"servogen pzt: {r.material.name}, {r.length_m * 1e3:g} mm x {r.thickness_m * 1e3:g} mm bimorph "
              f"at {r.voltage_v:g} V\n"
              f"  displacement {r.displacement_m:.4g} m ({r.displacement_m * 1e6:.4g} um; Eq. 60 with "
              f"{r.coefficient_m_per_v * 1e12:g} pm/V, {r.coefficient_source})\n"
              f"  resonance {r.resonance_hz:.6g} Hz (Eq. 61, N_p = {r.material.frequency_constant_hz_m:g} Hz*m)")
        if r.material.printed_displacement_nm is not None:
            print(f"  Fig. 6.3 prints {r.material.printed_displacement_nm:g} 'nm' at 15 mm x 1 mm and 120 V; "
                  "the formula's units give micrometres (x1000)")
    return 0
