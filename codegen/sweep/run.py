"""``servogen sweep``: the generated ISR against a production line's spread of drives, on Dask.

The variants (:mod:`.variants`) are cut into batches of ``[sweep] batch``; each batch is one task
(:func:`.evaluate.evaluate_batch`), keyed by its number, so a task a lost worker was running is run
again by Dask (``retries``) and its rows, keyed by variant index, are taken once.  The default is an
embedded ``dask.distributed.LocalCluster`` with one single-threaded worker process per core;
``scheduler`` runs the same tasks on a user's cluster; ``workers = 0`` runs them in this process.
Every row depends on its variant only, so the table is the same whichever runs it.

Criteria per variant (the summary's yields):

* ``stable``: the VCM, PZT and dual loops stable in closed loop (delay included);
* ``meets_floors``: stable, and each loop's gain and phase margins at the design's floors
  (``controller.robust``, or the PID tables'), and ``|S(j100 rad/s)|`` at most -60 dB;
* ``meets_targets``: every ``[sweep.targets]`` figure at most its bound (a figure that never
  settles fails), the PZT off its rails in every swept scenario that is not a fault, and no
  signed overflow in the ISR (``<scenario>.overflows``, the wrap check);
* ``passes``: both.  ``yield`` is the fraction that passes; below ``yield_floor`` the command
  exits 1.
"""
from __future__ import annotations

import csv
import io
import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from ..design.cases import margin_floors
from ..design.dualstage import PM_TOLERANCE_DEG
from ..errors import ConfigError
from ..pipeline import Build
from ..spec import ACTUATORS, DriveSpec, PerActuator
from ..tradeoff import S100_SPEC_DB
from .evaluate import SweepJob, evaluate_batch
from .linear import LOOPS
from .variants import Variant, draw, parameters

__all__ = ["SweepResult", "sweep", "table_csv"]

#: Percentiles the summary gives of every figure.
PERCENTILES = (1, 5, 50, 95, 99)


@dataclass(frozen=True)
class SweepResult:
    rows: tuple[dict, ...]        #: one per variant, by index
    nominal: dict
    summary: dict


def _batches(variants: list[Variant], size: int) -> list[list[Variant]]:
    return [variants[i:i + size] for i in range(0, len(variants), size)]


def _serial(job: SweepJob, batches: list[list[Variant]], progress) -> dict[int, dict]:
    rows: dict[int, dict] = {}
    for i, batch in enumerate(batches):
        rows.update(evaluate_batch(job, batch))
        progress(i + 1, len(batches))
    return rows


def _on_dask(job: SweepJob, batches: list[list[Variant]], scheduler: str | None, workers: int,
             show_progress: bool) -> dict[int, dict]:
    import logging

    from distributed import Client, LocalCluster, as_completed, progress

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
    client = Client(cluster if cluster is not None else scheduler)
    try:
        shared = client.scatter(job, broadcast=True, hash=False)
        futures = [client.submit(evaluate_batch, shared, batch, key=f"servogen-sweep-batch-{i}", retries=3, pure=False)
                   for i, batch in enumerate(batches)]
        if show_progress:
            progress(futures)
            sys.stdout.write("\n")
        rows: dict[int, dict] = {}
        for future in as_completed(futures):
            for index, row in future.result().items():
                rows.setdefault(index, row)
        return rows
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _checks(drive: DriveSpec) -> list[tuple[str, str, float]]:
    """The floors a variant is held to: (figure, "min" | "max", bound)."""
    floors = margin_floors(drive)
    out = [("s100_db", "max", S100_SPEC_DB)]
    for loop in LOOPS:
        gm_floor, pm_floor, _ = floors["dual" if loop == "pzt" else loop]
        out += [(f"{loop}_gain_margin_db", "min", gm_floor), (f"{loop}_phase_margin_deg", "min", pm_floor - PM_TOLERANCE_DEG)]
    return out


def _criteria(drive: DriveSpec, row: dict) -> dict:
    stable = all(row[f"{loop}_stable"] for loop in LOOPS)
    ok = stable and all(row[k] >= bound if side == "min" else row[k] <= bound for k, side, bound in _checks(drive))
    targets = True
    for key, bound in drive.sweep.targets:
        value = row.get(key)
        targets = targets and value is not None and value <= bound
    fault = {s.name: s.fault for s in drive.scenarios}
    for name in drive.sweep.scenarios:
        if drive.sweep.wrap_check:
            targets = targets and row[f"{name}.overflows"] == 0
        if not fault[name]:
            targets = targets and row[f"{name}.pzt_saturated_fraction"] == 0.0
    return {"stable": stable, "meets_floors": ok, "meets_targets": targets, "passes": ok and targets}


def _lower_is_worse(name: str) -> bool:
    return name.endswith(("_margin_db", "_margin_deg", "_crossover_hz"))


def _figures(rows: list[dict], params: set[str]) -> list[str]:
    first = rows[0]
    skip = params | {"index", "delay", "stable", "meets_floors", "meets_targets", "passes"}
    return [k for k in first if k not in skip and not isinstance(first[k], bool) and not k.endswith("_stable")]


def _summary(drive: DriveSpec, rows: list[dict], nominal: dict, params: list[str], wall_s: float, workers: int,
             seed: int) -> dict:
    n = len(rows)
    yields = {k: sum(r[k] for r in rows) / n for k in ("stable", "meets_floors", "meets_targets", "passes")}
    worst, spread = {}, {}
    for name in _figures(rows, set(params)):
        values = [(r[name], r["index"]) for r in rows if isinstance(r.get(name), (int, float)) and r[name] is not None
                  and math.isfinite(r[name])]
        never = sum(1 for r in rows if r.get(name) is None)
        if not values:
            continue
        if never and not _lower_is_worse(name):     # a time that never settles is the worst there is
            value, index = None, next(r["index"] for r in rows if r.get(name) is None)
        else:
            sign = 1.0 if _lower_is_worse(name) else -1.0
            value, index = min(values, key=lambda t: (sign * t[0], t[1]))
        arr = np.array([v for v, _ in values])
        by_index = next(r for r in rows if r["index"] == index)
        worst[name] = {"value": value, "index": index, "parameters": {p: by_index[p] for p in params}}
        spread[name] = {"min": float(arr.min()), **{f"p{q}": float(np.percentile(arr, q)) for q in PERCENTILES},
                        "max": float(arr.max()), "never": never}
    failing = {}
    for key in ("stable", "meets_floors", "meets_targets"):
        failing[key] = [r["index"] for r in rows if not r[key]][:20]
    # which floor fails, how often, and which parameters drive each figure (what fails first)
    misses = {f"{k} {'<' if side == 'min' else '>'} {bound:g}":
              sum(1 for r in rows if (r[k] < bound if side == "min" else r[k] > bound)) / n
              for k, side, bound in _checks(drive)}
    misses.update({f"{k} > {bound:g}": sum(1 for r in rows if r.get(k) is None or r[k] > bound) / n
                   for k, bound in drive.sweep.targets})
    varying = [p for p in params if len({r[p] for r in rows}) > 1]
    drivers = {}
    for name in spread:
        y = np.array([r[name] if isinstance(r.get(name), (int, float)) and r[name] is not None else np.nan
                      for r in rows], dtype=float)
        ok_rows = np.isfinite(y)
        if ok_rows.sum() < 3 or np.std(y[ok_rows]) == 0:
            continue
        corr = {p: float(np.corrcoef(np.array([r[p] for r in rows], dtype=float)[ok_rows], y[ok_rows])[0, 1])
                for p in varying}
        drivers[name] = [[p, round(c, 3)] for p, c in sorted(corr.items(), key=lambda kv: -abs(kv[1]))[:3]]
    return {"drive": drive.name, "variants": n, "seed": seed, "method": drive.sweep.method,
            "scenarios": list(drive.sweep.scenarios), "workers": workers, "wrap_check": drive.sweep.wrap_check,
            "wall_s": round(wall_s, 3), "variants_per_s": round(n / wall_s, 3) if wall_s > 0 else None,
            "yield": yields["passes"], "yields": yields, "yield_floor": drive.sweep.yield_floor,
            "passed": yields["passes"] >= drive.sweep.yield_floor,
            "targets": dict(drive.sweep.targets), "parameters": params,
            "nominal": {k: v for k, v in nominal.items() if k not in params and k != "index"},
            "worst": worst, "percentiles": spread, "misses": misses, "drivers": drivers, "first_failing": failing}


def sweep(build: Build, count: int, seed: int, scheduler: str | None = None, workers: int | None = None,
          cache_dir: str | None = None, show_progress: bool = False) -> SweepResult:
    """Run the sweep of ``build``'s drive (module doc)."""
    drive = build.drive
    params = parameters(drive, build.plants)
    job = SweepJob(drive=drive, files=dict(build.files), nominal=build.plants,
                   feedback=PerActuator(*(build.design.controller.feedback(a) for a in ACTUATORS)),
                   parameters=params, cache_dir=cache_dir)
    names = [p.name for p in params]
    nominal = evaluate_batch(job, [Variant(-1, tuple(1.0 for _ in params))])[-1]
    for key, _ in drive.sweep.targets:
        if key not in nominal:
            known = ", ".join(k for k in nominal if k.startswith(key.partition(".")[0] + "."))
            raise ConfigError(f"sweep.targets.{key}", dict(drive.sweep.targets)[key],
                              f"names no figure of the swept scenario (it has: {known})")
    nominal.update(_criteria(drive, nominal))
    cases = _cases(job)
    variants = draw(drive, params, count, seed)
    batches = _batches(variants, drive.sweep.batch)
    workers = (os.cpu_count() or 1) if workers is None else workers
    t0 = time.perf_counter()
    if workers == 0 and scheduler is None:
        def report(done: int, total: int) -> None:
            if show_progress:
                sys.stdout.write(f"\r  sweep: {done}/{total} batches")
                sys.stdout.flush()
        rows = _serial(job, batches, report)
        if show_progress:
            sys.stdout.write("\n")
    else:
        rows = _on_dask(job, batches, scheduler, workers, show_progress)
    wall = time.perf_counter() - t0
    missing = [v.index for v in variants if v.index not in rows]
    if missing:
        raise RuntimeError(f"the sweep lost {len(missing)} variants (first: {missing[0]})")
    ordered = [rows[v.index] for v in variants]
    for row in ordered:
        row.update(_criteria(drive, row))
    summary = _summary(drive, ordered, nominal, names, wall, workers, seed)
    summary["cases"] = cases
    return SweepResult(rows=tuple(ordered), nominal=nominal, summary=summary)


def _cases(job: SweepJob) -> dict[str, dict]:
    """The drive's named ``[robustness] cases`` (issue [2/4]) run as the variants are: each case's
    plants (``codegen.design.cases.varied_plant``), its row and its criteria, by name."""
    from ..design.cases import varied_plant
    drive = job.drive
    if not drive.cases:
        return {}
    fs = drive.sample_rate_hz
    plants = [PerActuator(varied_plant(drive.plants.vcm, c.vcm, fs), varied_plant(drive.plants.pzt, c.pzt, fs))
              for c in drive.cases]
    unit = tuple(1.0 for _ in job.parameters)
    rows = evaluate_batch(job, [Variant(-2 - i, unit) for i in range(len(drive.cases))], plants)
    out = {}
    for i, case in enumerate(drive.cases):
        row = {k: v for k, v in rows[-2 - i].items() if k not in {p.name for p in job.parameters} and k != "index"}
        row.update(_criteria(drive, row))
        out[case.name] = row
    return out


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def table_csv(rows: tuple[dict, ...]) -> str:
    """One row per variant, every parameter and figure; floats as Python's shortest exact repr,
    an empty cell for a figure that never settles."""
    columns = list(rows[0])
    for row in rows[1:]:
        columns.extend(k for k in row if k not in columns)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in columns])
    return buf.getvalue()
