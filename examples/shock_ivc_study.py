"""A float study: can the supervisor, not the loop, shorten the shock's tail?  (issue [3/4])

    .venv/bin/python examples/shock_ivc_study.py                       # the README's table (about 15 s here)
    .venv/bin/python examples/shock_ivc_study.py CONFIG                # another drive with a `shock` scenario
    .venv/bin/python examples/shock_ivc_study.py --errors-only --taps 60     # without the controller's state
    .venv/bin/python examples/shock_ivc_study.py --states all --lags 60 --command-weight 1e8

The error a shock leaves is the dual loop's free response (``codegen/design/transient.py``); on the
shipped drive its slowest poles (F's 150 Hz pair, 2.63 ms) leave 71 nm in the third revolution after
the pulse, against the 3.3 nm that issue [3/4] asks (2x the 1.65 nm before, ``verify``'s shock row).
Retuning the poles does not get there within the margin floors (README, "What sets the tail").

This measures the other way out, *initial value compensation* as HDD mode-switching servos use it
(Yamaguchi et al.): once the pulse is over the loop is linear, and its future error a linear function
of its state, so a one-off change of the *controller's* state (the part the ISR owns) can cancel what
the slow modes hold.  The plant's state is not measured: it is estimated, by least squares on the
nominal model, from errors the ISR already keeps (its ``fb_error`` history) and from the controller's
own state (``--errors-only``: without it).  Everything is the linear dual loop of Eq. 50 (delay included, float, the
drive's own shock pulse at the VCM input), with the errors rounded to ADC codes:

- at the call ``k0`` = the pulse's end + ``lag``, the errors ``Y`` at the calls ``k0 - j`` for the
  ``j`` of ``taps_back`` and the controller's state ``x_c`` give the change ``dx = G Y + G_c x_c``
  that minimises ``sum w_k y_k^2 + rho sum (u_a / FS_a)^2 LSB^2`` from ``k0`` to the end of the third
  revolution after the pulse, ``w_k`` = ``tail_weight`` in that revolution (the residual ``verify``
  measures) and 1 before it, ``rho`` = ``command_weight`` (the change's own kick on the DACs);
- ``--states integrators`` (the default) changes only the integrators the ISR clamps (the VCM DOB's
  ``I_1, I_2``, in the ISR's own coordinates: ``I_m[n] = I_m[n-1] + r_m x[n-1] + I_{m+1}[n-1]``, the
  VCM command's units), so the overflow proof holds as it is; ``all`` changes every controller state;
- ``--phases 2,7,9 --period 10 --window 100`` takes the errors only at calls whose ``n mod 10`` is
  one of those (k0 at phase 9): the phases whose low-rate work leaves room in the ISR's budget
  (README, "The ISR's cost"); by default every second call over the last 58;
- the estimator is the nominal one; the plant is the nominal one or the VCM with its spring constant
  scaled over the robust sweep's range: a production line's spread.

It prints the error RMS in the three revolutions after the pulse and each command's peak from ``k0``
on, with and without the change.  What it does not model: the ADC's clipping and the DACs' saturation
during the pulse (the change comes after them), the learned feed-forward (it cancels the runout in
both cases), and how the ISR would decide that a shock is over (README).
"""
from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import control as ct
import numpy as np

from codegen.config import load
from codegen.design import design
from codegen.design.blocks import IntegratorChain
from codegen.design.robust import perturbed_family
from codegen.design.transient import shock_pulse
from codegen.plant import condition
from codegen.shock_design import assemble as shock_assemble
from codegen.spec import ACTUATORS, PerActuator


def isr_block_ss(block) -> tuple[ct.StateSpace, list[int]]:
    """``block`` as the ISR holds it: its branches' realisations stacked in order, each integrator
    chain as the ISR's accumulators (``I_1`` is the output, ``I_m`` integrates ``r_m x + I_{m+1}``),
    and the indices of those accumulators' states."""
    dt = 1.0 / block.fs_hz
    systems, integrators, start = [], [], 0
    for branch in block.branches:
        if isinstance(branch, IntegratorChain):
            k = len(branch.residues)
            a = np.eye(k) + np.diag(np.ones(k - 1), 1)
            b = np.array(branch.residues, dtype=float).reshape(k, 1)
            c = np.eye(1, k)
            sys = ct.ss(a, b, c, [[0.0]], dt=dt)
            integrators.extend(range(start, start + k))
        else:
            sys = branch.ss(dt)
        systems.append(sys)
        start += sys.nstates
    total = systems[0]
    for sys in systems[1:]:
        total = ct.parallel(total, sys)
    return total, integrators


@dataclass(frozen=True)
class Loop:
    """The dual loop, ``x[k+1] = a x[k] + b d[k]``, ``y = c x``, ``u_a = commands[a] x``; ``ctrl``: the
    controllers' states, ``integrators``: the ISR's integrator accumulators among them."""
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    commands: np.ndarray
    ctrl: np.ndarray
    integrators: np.ndarray


def closed_loop(plants: dict, controllers: dict, delay: int) -> Loop:
    """The dual loop with each block as the ISR holds it (:func:`isr_block_ss`, stacked VCM then PZT)."""
    mats = lambda sys: [np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D)]
    blocks = [isr_block_ss(controllers[a]) for a in ACTUATORS]
    k = [mats(sys) for sys, _ in blocks]
    sizes = [m[0].shape[0] for m in k]
    starts = np.cumsum([0] + sizes)
    n_c = int(starts[-1])
    a_c, b_c, c_rows = np.zeros((n_c, n_c)), np.zeros(n_c), np.zeros((len(ACTUATORS), n_c))
    for i, (ak, bk, ck, _dk) in enumerate(k):
        part = slice(starts[i], starts[i + 1])
        a_c[part, part], b_c[part], c_rows[i, part] = ak, bk[:, 0], ck[0]
    integrators = [starts[i] + j for i, (_sys, chain) in enumerate(blocks) for j in chain]
    return assemble(plants, delay, a_c, b_c, c_rows, np.array([m[3][0, 0] for m in k]), integrators)


def assemble(plants: dict, delay: int, a_c: np.ndarray, b_c: np.ndarray, c_rows: np.ndarray, d: np.ndarray,
             integrators) -> Loop:
    """The dual loop of the delayed plants and a controller (``codegen.shock_design.assemble``, the
    shipped shock compensation's), with the indices of its integrator accumulators (``integrators``)."""
    a, b, c, commands, start = shock_assemble(plants, delay, a_c, b_c, c_rows, d)
    return Loop(a, b, c, commands, np.arange(start, a.shape[0]), start + np.array(integrators, dtype=int))


def correction(loop: Loop, moved: np.ndarray, k0: int, taps_back: np.ndarray, tail: range, lsb: float,
               full_scale: np.ndarray, tail_weight: float, command_weight: float,
               controller_state: bool, rcond: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
    """``(G, G_c)``: the change of the states ``moved`` at ``k0``, ``G Y + G_c x_c`` with ``Y`` the errors
    at the calls ``k0 - taps_back`` (``G_c`` zero unless ``controller_state``), the minimiser of the
    module doc's cost on the nominal ``loop``, the loop free from ``k0 - max(taps_back)`` on."""
    a, n = loop.a, loop.a.shape[0]
    span = int(np.max(taps_back))
    powers = [np.eye(n)]
    for _ in range(span):
        powers.append(a @ powers[-1])
    # y(k0 - j) = c a^(span - j) x(k0 - span); x(k0) = a^span x(k0 - span)
    rows = np.array([loop.c @ powers[span - j] for j in taps_back]) / lsb
    known = [rows]
    if controller_state:
        select = np.zeros((len(loop.ctrl), n))
        select[np.arange(len(loop.ctrl)), loop.ctrl] = 1.0
        known.append(1e6 * select @ powers[span])          # x_c(k0), known exactly: weighted up
    estimate = powers[span] @ np.linalg.pinv(np.vstack(known), rcond=rcond)
    gain = change_gain(loop, moved, k0, tail, lsb, full_scale, tail_weight, command_weight) @ estimate
    g_y = gain[:, :len(taps_back)] / lsb
    g_c = gain[:, len(taps_back):] * 1e6 if controller_state else np.zeros((len(moved), len(loop.ctrl)))
    return g_y, g_c


def change_gain(loop: Loop, moved: np.ndarray, k0: int, tail: range, lsb: float, full_scale: np.ndarray,
                tail_weight: float, command_weight: float) -> np.ndarray:
    """``K``: the change of the states ``moved`` at ``k0``, ``K x(k0)``, that minimises the module doc's cost
    for the loop's state ``x(k0)``: ``sum w_k y_k^2 + rho sum (u_a / FS_a)^2 LSB^2`` from ``k0`` to the end
    of ``tail``."""
    a, n = loop.a, loop.a.shape[0]
    cost, row_y, row_u = [], loop.c.copy(), loop.commands.copy()
    rho = math.sqrt(command_weight) * lsb / full_scale
    for k in range(k0, tail[-1] + 1):
        cost.append(row_y * (math.sqrt(tail_weight) if k in tail else 1.0))
        cost.extend(rho[:, None] * row_u)
        row_y, row_u = row_y @ a, row_u @ a
    cost = np.array(cost)
    shift = np.zeros((n, len(moved)))
    shift[moved, np.arange(len(moved))] = 1.0
    return -np.linalg.pinv(cost @ shift) @ cost


def simulate(loop: Loop, pulse: np.ndarray, total: int, lsb: float, k0: int | None = None,
             moved: np.ndarray | None = None, taps_back: np.ndarray | None = None,
             gains: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The error and the commands, a sample a call; at ``k0`` (if given) the states ``moved`` change by
    ``G Y + G_c x_c`` (``Y``: the errors as ADC codes times ``lsb``)."""
    x = np.zeros(loop.a.shape[0])
    ys, codes, us = np.zeros(total), np.zeros(total), np.zeros((total, len(loop.commands)))
    for k in range(total):
        ys[k] = loop.c @ x
        codes[k] = np.round(ys[k] / lsb) * lsb
        if k == k0:
            x[moved] += gains[0] @ codes[k0 - taps_back] + gains[1] @ x[loop.ctrl]
        us[k] = loop.commands @ x
        x = loop.a @ x + loop.b * (pulse[k] if k < len(pulse) else 0.0)
    return ys, us


def taps(spacing: int, count: int, phases: list[int] | None, period: int, window: int) -> np.ndarray:
    """Calls back from ``k0``: every ``spacing``-th of ``count``, or (``phases``, with ``k0`` at the
    last of them) every call within ``window`` whose phase ``(k0 - j) mod period`` is one of them."""
    if phases is None:
        return np.arange(count) * spacing
    last = max(phases)
    return np.array([j for j in range(window) if (last - j) % period in phases])


def study(designed, lags: list[int], taps_back: np.ndarray, states: str = "integrators",
          controller_state: bool = False, tail_weight: float = 1e6, command_weight: float = 1e6,
          points: int = 5) -> list[dict]:
    """One row per lag and spring-constant scale (module doc): ``rms`` and ``rms_corrected`` (the error's
    RMS in each of the three revolutions after the pulse, m), ``peaks`` and ``peaks_corrected`` (each
    command's largest ``|u|`` from ``k0`` on over its DAC's full scale)."""
    drive = designed.drive
    fs = drive.sample_rate_hz
    rev = int(round(drive.samples_per_revolution))
    lsb = drive.adc.lsb_m
    width_s, amplitude = shock_pulse(drive)
    if amplitude is None:
        raise ValueError(f"drive {drive.name!r} has no shock scenario")
    width = max(1, int(round(width_s * fs)))
    pulse = amplitude * np.sin(np.pi * np.arange(width) / width)
    total = width + 3 * rev
    tail = range(width + 2 * rev, total)
    full_scale = np.array([drive.dac[a].full_scale for a in ACTUATORS])
    controllers = {a: designed.controller.feedback(a) for a in ACTUATORS}
    nominal = closed_loop({a: designed.plants[a] for a in ACTUATORS}, controllers, drive.computation_delay)
    moved = nominal.integrators if states == "integrators" else nominal.ctrl
    family = perturbed_family(designed.plants.vcm, drive.controller.robust.robustness,
                              drive.plants.vcm.output_unit_m, points)
    rows = []
    for lag in lags:
        if lag < int(np.max(taps_back)):
            raise ValueError(f"lag {lag}: the errors {int(np.max(taps_back))} calls back reach into the pulse")
        k0 = width + lag
        gains = correction(nominal, moved, k0, taps_back, tail, lsb, full_scale, tail_weight, command_weight,
                           controller_state)
        for scale, vcm in family:
            loop = closed_loop({"vcm": vcm, "pzt": designed.plants.pzt}, controllers, drive.computation_delay)
            runs = [simulate(loop, pulse, total, lsb),
                    simulate(loop, pulse, total, lsb, k0, moved, taps_back, gains)]
            rms = [[math.sqrt(float(np.mean(y[width + j * rev:width + (j + 1) * rev] ** 2))) for j in range(3)]
                   for y, _u in runs]
            peaks = [[float(v) for v in np.max(np.abs(u[k0:]), axis=0) / full_scale] for _y, u in runs]
            rows.append({"lag": lag, "ks_scale": scale, "rms": rms[0], "rms_corrected": rms[1],
                         "peaks": peaks[0], "peaks_corrected": peaks[1]})
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("config", nargs="?", default="examples/mini_odd.toml")
    parser.add_argument("--lags", default="60,120", help="calls from the pulse's end to the change")
    parser.add_argument("--states", choices=("integrators", "all"), default="integrators")
    parser.add_argument("--errors-only", action="store_true",
                        help="estimate from the errors alone, without the controller's state")
    parser.add_argument("--taps", type=int, default=30)
    parser.add_argument("--spacing", type=int, default=2)
    parser.add_argument("--phases", default=None, help="take the errors only at these phases (n mod PERIOD)")
    parser.add_argument("--period", type=int, default=10)
    parser.add_argument("--window", type=int, default=100)
    parser.add_argument("--tail-weight", type=float, default=1e6)
    parser.add_argument("--command-weight", type=float, default=1e6)
    parser.add_argument("--points", type=int, default=5, help="spring-constant scales over the sweep's range")
    args = parser.parse_args(argv)
    drive = load(args.config)
    plants = PerActuator(*(condition(drive.plants[a], drive.sample_rate_hz) for a in ACTUATORS))
    designed = design(drive, plants)
    phases = None if args.phases is None else [int(v) for v in args.phases.split(",")]
    back = taps(args.spacing, args.taps, phases, args.period, args.window)
    try:
        rows = study(designed, [int(v) for v in args.lags.split(",")], back, args.states, not args.errors_only,
                     args.tail_weight, args.command_weight, args.points)
    except ValueError as exc:
        raise SystemExit(f"shock_ivc_study: {exc}")
    controllers = {a: designed.controller.feedback(a) for a in ACTUATORS}
    loop = closed_loop({a: designed.plants[a] for a in ACTUATORS}, controllers, drive.computation_delay)
    moved = len(loop.integrators) if args.states == "integrators" else len(loop.ctrl)
    products = (len(back) + (0 if args.errors_only else len(loop.ctrl))) * moved
    width_s, amplitude = shock_pulse(drive)
    print(f"shock tail with a one-off controller-state change: drive {drive.name!r}, {amplitude:g} V for "
          f"{width_s * 1e3:g} ms at the VCM input, linear, errors in ADC codes ({drive.adc.lsb_m * 1e9:.3g} nm); "
          f"{moved} of {len(loop.ctrl)} controller states changed ({args.states}), from {len(back)} errors "
          f"(the last {int(back.max()) + 1} calls){'' if args.errors_only else ' and the controller state'}: "
          f"{products} products, once")
    print("  Ks scale  lag  error RMS in revolutions 1, 2, 3 after the pulse; VCM and PZT peaks from the change's "
          "call on (of full scale): without  |  with the change")
    for row in rows:
        cells = ["  ".join(f"{v * 1e9:9.3g} nm" for v in rms) + "  " + " ".join(f"{100 * v:4.0f}%" for v in pk)
                 for rms, pk in ((row["rms"], row["peaks"]), (row["rms_corrected"], row["peaks_corrected"]))]
        print(f"  {row['ks_scale']:8.2f}  {row['lag']:3d}  {cells[0]}  |  {cells[1]}")


if __name__ == "__main__":
    main()
