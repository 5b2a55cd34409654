"""``servogen identify``: read, fit, check, optionally reflect and reduce, report and write."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..output import commit_files, json_text, write_json
from .data import FrfRecord, read_csv
from .frf import fit_frf, frf_figures
from .model import Identified
from .plantfile import plant_section
from .reduce import balanced_truncation, modal_ss, reduced_identified, reflect_unstable
from .timedomain import identify_time, time_figures

__all__ = ["identify", "identify_command"]


def _reflected(model: Identified) -> tuple[Identified, list[dict]]:
    poles, changed = reflect_unstable(model.poles)
    if not changed:
        return model, []
    # den stays monic; a mirrored pole keeps |jw - p|, so the numerator stands as it is.
    return Identified(model.kind, model.method, model.num, np.real(np.poly(poles)), model.fit_percent, model.notes,
                      dict(model.extra)), changed


def identify(data: Path, order: int, num_order: int | None = None, method: str = "oe", forgetting: float = 0.999,
             reflect: bool = False, reduce_to: int | None = None) -> Identified:
    rec = read_csv(data)
    if not 0 < forgetting <= 1:
        raise ConfigError("--forgetting", forgetting, "must be in (0, 1]")
    if isinstance(rec, FrfRecord):
        model = fit_frf(rec, order, num_order)
    else:
        if num_order is not None:
            raise ConfigError("--num-order", num_order, "applies to FRF data only (a time model has order + 1 "
                              "numerator coefficients)")
        model = identify_time(rec, order, method, forgetting)
    unstable = [[float(p.real), float(p.imag)] for p in model.poles if p.real >= 0]
    extra = dict(model.extra, unstable_poles=unstable)
    model = Identified(model.kind, model.method, model.num, model.den, model.fit_percent, model.notes, extra)
    measured = frf_figures if isinstance(rec, FrfRecord) else time_figures
    if unstable and reflect:
        before = model.fit_percent
        model, changed = _reflected(model)
        model.extra.update(reflected=changed, fit_percent_before_reflection=before)
        model = measured(model, rec)          # the phase changed: its fit is measured again
    if reduce_to is not None:
        n = len(model.den) - 1
        if not 1 <= reduce_to < n:
            raise ConfigError("--reduce", reduce_to, f"must be between 1 and the order - 1 ({n - 1})")
        if np.any(model.poles.real >= 0):
            raise ConfigError("--reduce", reduce_to, "balanced truncation needs a stable model; add "
                              "--reflect-unstable")
        a, b, c, d = modal_ss(model.zeros, model.poles, model.gain)
        red = balanced_truncation(a, b, c, d, reduce_to)
        reduced = reduced_identified(red, model, model.method + f"+balanced_truncation({n}->{reduce_to})")
        reduced.extra["reduction"] = {"from_order": n, "to_order": reduce_to,
                                      "hankel_singular_values": [float(v) for v in red.hankel],
                                      "hinf_error_bound": red.bound, "fit_percent_before": model.fit_percent}
        model = measured(reduced, rec)
    return model


def identify_command(args) -> int:
    data = Path(args.data)
    if not data.is_file():
        raise ConfigError("DATA", str(data), "is not a file")
    if not args.output_unit_m > 0:
        raise ConfigError("--output-unit-m", args.output_unit_m, "must be positive")
    model = identify(data, args.order, args.num_order, args.method, args.forgetting, args.reflect_unstable,
                     args.reduce)
    files = {}
    if args.write_plant:
        files[Path(args.write_plant)] = plant_section(model, args.actuator, args.output_unit_m, args.input_unit,
                                                      data.name)
    if args.json and args.json != "-":
        files[Path(args.json)] = json_text(model.as_json())
    commit_files(files)
    if args.json == "-":
        write_json("-", model.as_json())
        return 0
    poles = ", ".join(f"{abs(p) / (2 * np.pi):.5g} Hz (zeta {-p.real / abs(p):.3g})"
                      for p in sorted(model.poles, key=abs) if p.imag >= 0)
    print(f"servogen identify: {data.name}, {model.kind} data, {model.method}, order {len(model.den) - 1}: "
          f"fit {model.fit_percent:.2f} %")
    print(f"  poles: {poles}")
    for note in model.notes:
        print(f"  {note}")
    if model.extra.get("unstable_poles"):
        what = "reflected into the left half plane" if model.extra.get("reflected") else \
            "UNSTABLE (add --reflect-unstable)"
        print(f"  unstable fitted poles: {model.extra['unstable_poles']}: {what}")
    if "reduction" in model.extra:
        r = model.extra["reduction"]
        print(f"  balanced truncation {r['from_order']} -> {r['to_order']}, H-infinity error <= {r['hinf_error_bound']:.3g}")
    if "residual_whiteness" in model.extra:
        wt = model.extra["residual_whiteness"]
        print(f"  residuals {'white' if wt['white'] else 'NOT white'}: max |autocorrelation| "
              f"{wt['max_abs_autocorrelation']:.3g} (99% band {wt['bound']:.3g}, lags 1-{wt['lags']})")
    if args.write_plant:
        print(f"  wrote {args.write_plant}")
    return 0
