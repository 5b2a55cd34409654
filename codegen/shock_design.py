"""Stage 5b, the shock compensation's gains (codegen.shock states the rule; README "The shock
compensation").  Runs on the realised network (its full-rate feedback, as the ISR holds it) and the
quantised one (the integers' formats), before the lowering.

The dual loop after a shock is linear and free: ``x[k+1] = A x[k]``, the tap ``y[k] = c x[k]``.  Its
state at the window's last tap is estimated from the window's ``taps`` taps, one a slot, by the
linear minimum-variance (Wiener) estimate with the prior of a state the VCM-input disturbance
reaches (the loop's Gramian from that input, scaled so that the error's prior RMS is
``PRIOR_FRACTION`` of the ADC range) and a white tap noise of ``NOISE_LSB`` ADC codes (the codes'
rounding and the periodic residual): unlike a pseudo-inverse it needs no rank to be chosen, so no
singular value near a cut decides the C.  The changes of the integrators ``integrators`` at the
slots ``fires`` minimise, on that estimate, the error over ``HORIZON_S`` from the window's end,
weighted ``TAIL_WEIGHT`` after ``SKIP_S`` (the tail a revolution or two later is what is
compensated), plus the commands' kick (``COMMAND_WEIGHT`` per full scale, in ADC LSB).  The product
of the two is one gain per tap and change: quantised to ``GAIN_BITS`` bits a row.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .design.loops import delayed_plant_ss
from .errors import ConfigError
from .fixedpoint.network import Network, OpKind
from .numerics import exact
from .fixedpoint.quantize import FixedNetwork
from .plant import ConditionedPlant
from .shock import ShockCompensation
from .spec import ACTUATORS, DriveSpec, PerActuator
from .supervisor_lowering import STATUS_BITS

__all__ = ["feedback_ss", "closed_loop", "assemble", "design_shock", "Loop"]

TAPS = 15                  #: taps a window, one a slot (a slot every two low-rate periods)
FIRES = (0, 2)             #: the changes, in slots after the window's last tap ((0, 3) until the sums' alignment: README)
PRIOR_FRACTION = 0.1       #: the error's prior RMS at the window's start, of the ADC full scale
NOISE_LSB = 0.16           #: the taps' noise, ADC codes RMS
SKIP_S = 200 / 54000       #: the cost weights the error by 1 for this long after the window's end ...
HORIZON_S = 1800 / 54000   #: ... and by TAIL_WEIGHT from then to this
TAIL_WEIGHT = 1e6
COMMAND_WEIGHT = 1e6
GAIN_BITS = 16             #: each row's largest gain at most 2^(GAIN_BITS - 1) - 1
ARM_FRACTION = 0.5         #: an error beyond this fraction of the ADC range at a period's end arms it (as a clip)


def feedback_ss(network: Network) -> tuple[np.ndarray, np.ndarray, dict, list[tuple[str, int]], dict]:
    """The network's full-rate feedback as the ISR holds it: ``x[n+1] = A x[n] + B e[n]``,
    ``u_a[n] = C_a x[n] + D_a e[n]``, ``x[n]`` the histories before call ``n`` (``(signal, delay)``:
    ``signal[n - delay]``, an integrator's own value at delay 1), ``e`` the error in ADC full scales,
    ``u_a`` in DAC full scales; the reference, the memory reads and the low-rate ops are zero (they are
    superposed, and a shock's reference is 0).  Returns ``(A, B, outputs, states, values)``,
    ``values`` each op's row on ``[x[n], e[n]]``."""
    ops = [op for op in network.ops if op.rate == 1 and op.kind is not OpKind.INTERP and op.name != "reference"]
    names = {op.name for op in ops}
    depth: dict[str, int] = {}
    for op in ops:
        if op.kind is OpKind.INTEGRATOR:
            depth[op.name] = max(depth.get(op.name, 0), 1)
        for t in op.taps:
            if t.signal in names and t.delay > 0:
                depth[t.signal] = max(depth.get(t.signal, 0), t.delay)
    states = [(op.name, d) for op in ops for d in range(1, depth.get(op.name, 0) + 1)]
    index = {k: i for i, k in enumerate(states)}
    n = len(states)
    value: dict[str, np.ndarray] = {}
    for op in ops:
        row = np.zeros(n + 1)
        if op.kind is OpKind.INPUT:
            row[n] = 1.0 if op.name == "error" else 0.0
        for t, c in zip(op.taps, op.coefs):
            if t.signal not in names:
                continue
            if t.delay == 0:
                row = row + c * value[t.signal]
            else:
                row[index[(t.signal, t.delay)]] += c
        if op.kind is OpKind.INTEGRATOR:
            row[index[(op.name, 1)]] += 1.0
        value[op.name] = row
    a, b = np.zeros((n, n)), np.zeros(n)
    for (name, d), i in index.items():
        if d == 1:
            a[i], b[i] = value[name][:n], value[name][n]
        else:
            a[i, index[(name, d - 1)]] = 1.0
    outputs = {op.source: (value[op.name][:n], float(value[op.name][n])) for op in ops if op.kind is OpKind.OUTPUT}
    return a, b, outputs, states, value


@dataclass(frozen=True)
class Loop:
    """The dual loop ``x[k+1] = a x[k] + b d[k]``, ``y = c x`` (m), ``u_a = commands[a] x``, state
    ``[x_vcm, x_pzt, x_c]`` (the delayed plants, then the controller's ``states`` from ``ctrl_start``)."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    commands: np.ndarray
    ctrl_start: int
    states: list

    def state(self, key: tuple[str, int]) -> int:
        return self.ctrl_start + self.states.index(key)


def closed_loop(plants: dict, delay: int, drive: DriveSpec, fb) -> Loop:
    """The dual loop of the delayed plants (in m and their input units) and the feedback ``fb``
    (:func:`feedback_ss`), scaled from the converters' full scales."""
    a_c, b_c, outputs, states, _ = fb
    full_scale = drive.adc.full_scale_m
    c_rows = np.array([drive.dac[a].full_scale * outputs[a][0] for a in ACTUATORS])
    d = np.array([drive.dac[a].full_scale * outputs[a][1] / full_scale for a in ACTUATORS])
    a_cl, b_d, c_y, commands, ctrl_start = assemble(plants, delay, a_c, b_c / full_scale, c_rows, d)
    return Loop(a_cl, b_d, c_y, commands, ctrl_start, states)


def assemble(plants: dict, delay: int, a_c: np.ndarray, b_c: np.ndarray, c_rows: np.ndarray,
             d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """The dual loop of the delayed plants and a controller ``x_c[k+1] = a_c x_c + b_c e``, ``u_a =
    c_rows[a] x_c + d[a] e`` (``e`` in m, ``u_a`` in the plant's input unit): ``(a, b, c, commands,
    ctrl_start)`` with state ``[x_vcm, x_pzt, x_c]`` (the controller's from ``ctrl_start``), ``e = -y``,
    ``y = y_vcm + y_pzt`` (each delayed plant strictly proper: no algebraic loop), a disturbance at the
    VCM input."""
    p = {a: [np.asarray(m, dtype=float) for m in (s.A, s.B, s.C, s.D)]
         for a, s in ((a, delayed_plant_ss(plants[a], delay)) for a in ACTUATORS)}
    edges = np.cumsum([0] + [p[a][0].shape[0] for a in ACTUATORS] + [a_c.shape[0]])
    part = [slice(edges[i], edges[i + 1]) for i in range(3)]
    n = int(edges[-1])
    a_cl, b_d, c_y = np.zeros((n, n)), np.zeros(n), np.zeros(n)
    for i, name in enumerate(ACTUATORS):
        if np.any(p[name][3]):
            raise ValueError(f"the delayed {name} model is not strictly proper")
        c_y[part[i]] = p[name][2][0]
    commands = np.zeros((len(ACTUATORS), n))
    for i, name in enumerate(ACTUATORS):
        ap, bp, _cp, _ = p[name]
        commands[i, part[2]] = c_rows[i]
        commands[i] -= d[i] * c_y
        a_cl[part[i]] += bp @ commands[i][None, :]
        a_cl[part[i], part[i]] += ap
    a_cl[part[2], part[2]] += a_c
    a_cl[part[2]] -= b_c[:, None] @ c_y[None, :]
    b_d[part[0]] = p["vcm"][1][:, 0]
    return a_cl, b_d, c_y, commands, int(edges[2])


def _refuse(reason: str) -> ConfigError:
    return ConfigError("supervisor.shock_compensation", True, reason)


def design_shock(network: Network, fixed: FixedNetwork, plants: PerActuator[ConditionedPlant],
                 drive: DriveSpec) -> ShockCompensation | None:
    """The gains for ``drive`` (module doc), or None without ``[supervisor] shock_compensation``."""
    if not drive.supervisor.shock_compensation:
        return None
    sup = network.supervision
    if sup is None or not sup.rev or sup.tick < 2 or sup.rev_steps % 2:
        raise _refuse("needs the supervisor and a one-revolution memory at a low rate whose revolution is "
                      "an even number of its periods (the compensation's slots are every second period)")
    names = {op.name: op for op in network.ops}
    tap = "fb_error" if "fb_error" in names else "error"
    integrators = tuple(op.name for op in network.ops if op.kind is OpKind.INTEGRATOR and op.block.startswith("vcm"))
    if not integrators:
        raise _refuse("the VCM feedback has no integrator to change")
    fb = feedback_ss(network)
    row = fb[4][tap]
    reached = _reached(fb[0], fb[1])
    if abs(row[-1] - 1.0) > 1e-12 or np.any(np.abs(row[:-1][reached]) > 1e-12):
        raise _refuse(f"its tap, {tap}, is not the error in the free loop")
    loop = closed_loop({a: plants[a] for a in ACTUATORS}, drive.computation_delay, drive, fb)
    fs = drive.sample_rate_hz
    slot = 2 * sup.tick
    gains = _gains(loop, [loop.state((m, 1)) for m in integrators], drive, slot, fs)
    fixed_ops = {op.name: op for op in fixed.ops}
    code_per_x = 2.0 ** (drive.adc.bits - 1) / 2.0 ** fixed_ops[tap].frac_bits   # ADC codes per tap integer
    qmax = (1 << (GAIN_BITS - 1)) - 1
    rows, shifts, clamps, scaled = [], [], [], []
    for m in integrators:
        op = fixed_ops[m]
        clamps.append(int(op.hi).bit_length() - 1)
        if op.hi != 1 << clamps[-1] or op.lo != -op.hi:
            raise _refuse(f"{m}'s clamp is not a power of two")
    for r, g in enumerate(gains):
        m = fixed_ops[integrators[r % len(integrators)]]
        per_x = g * code_per_x * 2.0 ** m.frac_bits          # integrator LSBs per tap integer
        peak = float(np.max(np.abs(per_x)))
        shift = int(math.floor(math.log2(qmax / peak)))      # gains = per_x * 2^shift, the largest <= qmax
        q = tuple(int(v) for v in np.rint(per_x * 2.0 ** shift).astype(np.int64))
        rows.append(q)
        shifts.append(shift)
        # the same integers as the float model applies them: per unit of the tap's normalised value, in
        # the integrator's full scale (powers of two: exact in double)
        scaled.append(tuple(v * 2.0 ** (fixed_ops[tap].frac_bits - shift - m.frac_bits) for v in q))
    bit = {name: b for name, b, _ in STATUS_BITS}
    comp = ShockCompensation(
        taps=TAPS, tick=sup.tick, fires=FIRES, tap_signal=tap, integrators=integrators, clamps=tuple(clamps),
        gains=tuple(rows), shifts=tuple(shifts), tap_bound=int(fixed_ops[tap].bound),
        loud_bits=bit["VCM_SATURATED"] | bit["PZT_SATURATED"] | bit["ADC_CLIPPED"] | bit["RECOVERY"],
        clip_bit=bit["ADC_CLIPPED"], recovery_bit=bit["RECOVERY"],
        arm_code=int(ARM_FRACTION * ((1 << (drive.adc.bits - 1)) - 1)), rail_size=(1 << (drive.adc.bits - 1)) - 1,
        real_gains=tuple(scaled))
    if comp.z_bound >= 1 << 62:
        raise _refuse(f"its accumulators' bound {comp.z_bound} reaches 2^62")
    return comp


def _reached(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """bool per state of ``x+ = a x + b e``: the error reaches it (the others, a full-rate 2DOF model's
    histories, which the reference drives, stay 0 in a free loop)."""
    reached = b != 0
    while True:
        more = reached | np.any(a[:, reached] != 0, axis=1)
        if np.array_equal(more, reached):
            return reached
        reached = more


def _gains(loop: Loop, moved: list[int], drive: DriveSpec, slot: int, fs: float) -> np.ndarray:
    """The changes' gains on the taps, one row per (change, integrator), in the integrators' full
    scales per ADC code (module doc).  In the coefficient path's kernels (codegen.numerics.exact), so
    the same on every machine: the estimate's solve has a condition number of about 1e7, and with a
    BLAS the gains moved by 3e-7 between two kernels, one of them by a unit of its 16 bits."""
    a, n = loop.a, loop.a.shape[0]
    horizon, skip = int(round(HORIZON_S * fs)), int(round(SKIP_S * fs))
    span = slot * (TAPS - 1)
    fire_at = [slot * (1 + f) + 1 for f in FIRES]        # after the slot's call: the state before the next
    lsb = drive.adc.lsb_m
    # rows[m] = [c; commands] A^m, m = 0 .. span + horizon: y and u m calls after a state
    rows = [np.vstack([loop.c, loop.commands])]
    for _ in range(span + horizon):
        rows.append(exact.matmul_pairwise(rows[-1], a))
    rows = np.array(rows)
    observe = rows[[slot * t for t in range(TAPS)], 0]           # tap t on the window's first state
    prior = exact.lyap_discrete(a, np.outer(loop.b, loop.b))
    prior *= (PRIOR_FRACTION * drive.adc.full_scale_m) ** 2 / float(exact.matmul(exact.matmul(loop.c[None], prior),
                                                                                 loop.c[:, None])[0, 0])
    spread = exact.matmul(observe, prior)                        # taps' covariance with the state
    taps_cov = exact.matmul(spread, observe.T) + (NOISE_LSB * lsb) ** 2 * np.eye(TAPS)
    # the window's first state per tap in m of y; the tap is the error, -y, in ADC codes
    estimate = exact.solve(taps_cov, spread).T * -lsb
    rho = math.sqrt(COMMAND_WEIGHT) * lsb / np.array([drive.dac[x].full_scale for x in ACTUATORS])
    weights = np.concatenate([[1.0], rho])
    free, changes = [], []                                       # on the window's first state; per change
    for m in range(horizon):
        w = math.sqrt(TAIL_WEIGHT) if m >= skip else 1.0
        free.append(w * weights[:, None] * rows[m + span])
        changes.append(np.hstack([w * weights[:, None] * rows[m - t][:, moved] if m >= t
                                  else np.zeros((len(weights), len(moved))) for t in fire_at]))
    free, changes = np.vstack(free), np.vstack(changes)
    # least squares by the SVD (the normal equations would square the columns' condition number)
    u, sv, vt = exact.svd(changes)
    change = -exact.matmul(vt.T / sv[None, :], exact.matmul_pairwise(u.T, free))
    return exact.matmul(change, estimate)
