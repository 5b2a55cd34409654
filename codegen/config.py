"""Stage 1: drive config (TOML) -> :class:`~codegen.spec.DriveSpec`.

This is the only place input is validated.  Every rejection is a
:class:`~codegen.errors.ConfigError` that names the dotted field and its value,
for example ``plants.pzt.den[0] = 0.0: the leading denominator coefficient must
be non-zero``.  The reference for every key is the README's config section.
"""
from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from .defaults import (DESIGN_MODEL_RATIO, FLAT_VCM_RATIO, pzt_is_flat, robust_pzt_table,
                       robust_vcm_table)
from .errors import NO_VALUE, ConfigError
from .numerics import decide
from .plant import model_poles, model_poles_zeros
from .resources import default_config
from .spec import (ACTUATORS, AUTO_NOTCHES, NOTCHES_IF_NEEDED, AdcSpec, Channel, ControllerSpec, ControllerType, DacSpec,
                   Discretization, DriveSpec, FixedPointSpec, GainMethod, GainSpec, ModalModel, Mode, NotchSpec, PlantVariation, RobustnessCase,
                   LagLoopSpec, PerActuator, PidLoopSpec, PidSpec, PlantModel, PlantSpec, PoleTarget, QFilterSpec,
                   QFilterType, ReductionSpec, ReferenceModelSpec, RobustLoopSpec, RobustnessSpec, RobustSpec, Rounding,
                   MAX_VARIANTS, ActuatorSpread, ScenarioSpec, Shape, SignalSpec, Spread, SsModel, SupervisorSpec, SweepSpec, TargetSpec, TfModel, ZpetcMethod, ZpetcSpec, ZpkModel)
from .supervisor import releases
from .tomlreader import MISSING, Table, check_float
from .verify.metrics import METRIC_NAMES
from .verify.scenarios import default_scenarios_toml

__all__ = ["load", "loads"]

_C_IDENT = r"[A-Za-z_][A-Za-z0-9_]{0,30}"
_DRIVE_NAME = r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}"


def load(path: str | Path | None = None) -> DriveSpec:
    """Read and validate a drive config file (None: the shipped drive, ``examples/mini_odd.toml``).

    Raises
    ------
    ConfigError
        For a missing file, invalid TOML, or any invalid field.
    """
    path = Path(path) if path is not None else default_config()
    try:
        text = path.read_text(encoding="utf-8-sig")  # a byte-order mark is not an error
    except OSError as exc:
        raise ConfigError("config", str(path), f"cannot read the file ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ConfigError("config", str(path), "is not UTF-8 text") from None
    return loads(text, source=str(path))


def loads(text: str, source: str = "<string>") -> DriveSpec:
    """Validate a drive config given as TOML text."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("config", source, f"is not valid TOML ({exc})") from None
    root = Table(doc, "")
    drive_t = root.take_table("drive")
    name = drive_t.take_str("name", pattern=_DRIVE_NAME,
                            what="a name of letters, digits, '_', '-' or '.' (it names build/<drive>/)")
    fs = drive_t.take_float("sample_rate_hz", positive=True, lo=1.0, hi=1e8)
    # At least one sample: with a biproper plant (the PZT) a zero delay is an algebraic loop.
    delay = drive_t.take_int("computation_delay_samples", lo=1, hi=16)
    rpm = drive_t.take_float("spindle_rpm", positive=True, hi=1e6)
    drive_t.done()

    adc = _adc(root.take_table("adc"))
    dac_t = root.take_table("dac")
    dac = PerActuator(*(_dac(dac_t.take_table(a)) for a in ACTUATORS))
    dac_t.done()

    plants_t = root.take_table("plants")
    plants = PerActuator(*(_plant(plants_t.take_table(a), a, fs) for a in ACTUATORS))
    plants_t.done()

    controller = _controller(root.take_table("controller"), fs, rpm, plants)
    fixed = _fixed_point(root.take_table("fixed_point", {}))
    codegen_t = root.take_table("codegen", {})
    prefix = codegen_t.take_str("prefix", "servo", pattern=_C_IDENT, what="a C identifier")
    codegen_t.done()
    target_t = root.take_table("target", {})
    target = TargetSpec(mcu_clock_mhz=target_t.take_float("mcu_clock_mhz", 168.0, positive=True, hi=10000.0),
                        cpu_budget=target_t.take_float("cpu_budget", 0.25, positive=True, hi=1.0))
    target_t.done()
    supervisor = _supervisor(root.take_table("supervisor", {}), fs)
    if supervisor.brake_gain and not releases(supervisor, plants.vcm.model):
        raise ConfigError("supervisor.brake_gain", supervisor.brake_gain, 'brakes in recovery, which this drive never '
                          'enters (recovery = "none", or a rigid-body VCM without recovery = "release")')

    scenarios = _scenarios(root.take_table("verify", {}), adc, dac, rpm)
    cases = _cases(root.take_table("robustness", {}), plants)
    sweep = _sweep(root.take_table("sweep", {}), scenarios)
    root.done()

    for actuator, loop in controller.pid.loops.items():
        nyquist = fs / 2
        for key in ("crossover_hz", "prewarp_hz"):
            value = getattr(loop, key)
            if value >= nyquist:
                raise ConfigError(f"controller.pid.{actuator}.{key}", value,
                                  f"must be below the Nyquist frequency {nyquist:g} Hz")
    return DriveSpec(name=name, sample_rate_hz=fs, computation_delay=delay, spindle_rpm=rpm,
                     adc=adc, dac=dac, plants=plants, controller=controller,
                     fixed_point=fixed, prefix=prefix, scenarios=scenarios, target=target, cases=cases,
                     supervisor=supervisor, sweep=sweep)


#: ``[supervisor] brake_gain`` at most this: the step of two error codes (|de| < 2^14) times it stays
#: far inside int32_t (2^14 * 1024 = 2^24), which the brake's C computes it in.
MAX_BRAKE_GAIN = 1024


def _supervisor(t: Table, fs: float) -> SupervisorSpec:
    """``[supervisor]``: each time at least one sample and at most a second."""
    d = SupervisorSpec()
    spec = SupervisorSpec(
        enabled=t.take_bool("enabled", d.enabled),
        recovery=t.take_str("recovery", pattern=r"release|none", what='"release" or "none"') if t.has("recovery")
        else None,
        enter_s=t.take_float("enter_s", d.enter_s, positive=True, lo=1.0 / fs, hi=1.0),
        exit_s=t.take_float("exit_s", d.exit_s, positive=True, lo=1.0 / fs, hi=1.0),
        exit_fraction=t.take_float("exit_fraction", d.exit_fraction, positive=True, hi=1.0),
        learn_error_fraction=t.take_float("learn_error_fraction", d.learn_error_fraction, positive=True, hi=1.0),
        learn_holdoff_s=t.take_float("learn_holdoff_s", d.learn_holdoff_s, nonneg=True, hi=10.0),
        learn_window_ratio=t.take_int("learn_window_ratio", d.learn_window_ratio, lo=1, hi=1000),
        learn_window_revolutions=t.take_int("learn_window_revolutions", d.learn_window_revolutions, lo=1, hi=16),
        learn_floor_fraction=t.take_float("learn_floor_fraction", d.learn_floor_fraction, positive=True, hi=1.0),
        learn_forget_revolutions=t.take_int("learn_forget_revolutions", d.learn_forget_revolutions, lo=0, hi=1000),
        hold_integrators=t.take_bool("hold_integrators", d.hold_integrators),
        brake_gain=t.take_int("brake_gain", d.brake_gain, lo=0, hi=MAX_BRAKE_GAIN),
        brake_limit_fraction=t.take_float("brake_limit_fraction", d.brake_limit_fraction, positive=True, hi=1.0),
        shock_compensation=t.take_bool("shock_compensation", d.shock_compensation))
    if spec.brake_limit_fraction >= 1.0:
        # the limit would be the DAC's upper rail, which the integrators' hold reads as a saturated servo
        raise ConfigError("supervisor.brake_limit_fraction", spec.brake_limit_fraction,
                          "must be below 1: the brake's code stays off the DAC's rails")
    if spec.exit_fraction >= 1.0:
        # exit_code would be the upper rail: a clipped (blind) error would count as back in range, and
        # the one counter would no longer decide as two (codegen.supervisor)
        raise ConfigError("supervisor.exit_fraction", spec.exit_fraction,
                          "must be below 1: an error at the ADC's rail is not back in range")
    if spec.learn_floor_fraction > spec.learn_error_fraction:
        raise ConfigError("supervisor.learn_floor_fraction", spec.learn_floor_fraction,
                          f"must not exceed learn_error_fraction = {spec.learn_error_fraction:g}")
    t.done()
    return spec


def _cases(t: Table, plants: PerActuator[PlantSpec]) -> tuple[RobustnessCase, ...]:
    """``[robustness] cases = [{name, vcm = {freq_scale, damping_scale, gain_scale, keep_dc_gain},
    pzt = {...}}]``: named plant cases every loop is checked on (``codegen.design.cases``)."""
    out, names = [], set()
    for item in t.take_tables("cases", []):
        name = item.take_str("name", pattern=_DRIVE_NAME, what="a name of letters, digits, '_', '.', '-'")
        if name in names:
            raise ConfigError(item.field("name"), name, "names a case already given")
        names.add(name)
        variations = []
        for a in ACTUATORS:
            v = item.take_table(a, {})
            var = PlantVariation(freq_scale=v.take_float("freq_scale", 1.0, lo=0.2, hi=5.0),
                                 damping_scale=v.take_float("damping_scale", 1.0, lo=0.1, hi=10.0),
                                 gain_scale=v.take_float("gain_scale", 1.0, lo=0.1, hi=10.0),
                                 keep_dc_gain=v.take_bool("keep_dc_gain", False))
            v.done()
            moved = var.freq_scale != 1.0 or var.damping_scale != 1.0
            if moved and not isinstance(plants[a].model, ModalModel):
                raise ConfigError(v.field("freq_scale" if var.freq_scale != 1.0 else "damping_scale"),
                                  var.freq_scale if var.freq_scale != 1.0 else var.damping_scale,
                                  f"scales the modes of a modal plant; plants.{a} is given as "
                                  f"{_FORM_NAMES[type(plants[a].model)]} (its gain_scale applies to any form)")
            variations.append(var)
        item.done()
        out.append(RobustnessCase(name=name, vcm=variations[0], pzt=variations[1]))
    t.done()
    return tuple(out)


def _sweep(t: Table, scenarios: tuple[ScenarioSpec, ...]) -> SweepSpec:
    """``[sweep]``: the production spread ``servogen sweep`` draws from (codegen.sweep)."""
    d = SweepSpec()
    names = [s.name for s in scenarios]
    chosen = t.take_strs("scenarios", d.scenarios, allowed=frozenset(names)) if t.has("scenarios") else \
        tuple(n for n in d.scenarios if n in names)
    if not chosen:
        raise ConfigError(t.field("scenarios"), [], f"names no scenario; the drive has {', '.join(names)}")
    spreads = {}
    for a, default in (("vcm", d.vcm), ("pzt", d.pzt)):
        at = t.take_table(a, {})
        spreads[a] = ActuatorSpread(**{k: _spread(at, k, getattr(default, k)) for k in ("spring", "freq", "damping",
                                                                                       "gain")})
        at.done()
    delays = tuple(t.take_floats("delays", ())) if t.has("delays") else ()
    for i, v in enumerate(delays):
        if v != int(v) or not 1 <= v <= 16:
            raise ConfigError(f"{t.field('delays')}[{i}]", v, "must be a whole number of samples in 1..16")
    targets_t = t.take_table("targets", {})
    targets = []
    for key in list(targets_t.data):
        scenario, _, metric = key.partition(".")
        if scenario not in chosen or not metric:
            raise ConfigError(targets_t.field(key), targets_t.data[key],
                              f"must be '<scenario>.<metric>' with a swept scenario ({', '.join(chosen)})")
        targets.append((key, targets_t.take_float(key)))
    targets_t.done()
    spec = SweepSpec(
        variants=t.take_int("variants", d.variants, lo=1, hi=MAX_VARIANTS), seed=t.take_int("seed", d.seed, lo=0),
        method=t.take_str("method", d.method, pattern=r"lhs|random", what='"lhs" or "random"'),
        scenarios=chosen, vcm=spreads["vcm"], pzt=spreads["pzt"],
        sensor_gain=_spread(t, "sensor_gain", d.sensor_gain), delays=tuple(int(v) for v in delays),
        targets=tuple(targets), yield_floor=t.take_float("yield_floor", d.yield_floor, nonneg=True, hi=1.0),
        batch=t.take_int("batch", d.batch, lo=1, hi=1024), wrap_check=t.take_bool("wrap_check", d.wrap_check))
    t.done()
    return spec


def _spread(t: Table, key: str, default: Spread) -> Spread:
    """``{distribution = "uniform", lo, hi}``, ``{distribution = "normal", mean, sigma, lo, hi}`` or
    ``{distribution = "fixed"}``: a factor on the nominal value, within [0.05, 20]."""
    if not t.has(key):
        t.take_raw(key, None)
        return default
    st = t.take_table(key)
    kind = st.take_str("distribution", pattern=r"uniform|normal|fixed", what='"uniform", "normal" or "fixed"')
    if kind == "fixed":
        st.done()
        return Spread()
    mean = st.take_float("mean", 1.0, lo=0.05, hi=20.0) if kind == "normal" else 1.0
    sigma = st.take_float("sigma", positive=True, hi=10.0) if kind == "normal" else 0.0
    lo = st.take_float("lo", lo=0.05, hi=20.0)
    hi = st.take_float("hi", lo=0.05, hi=20.0)
    st.done()
    if hi <= lo:
        raise ConfigError(st.field("hi"), hi, f"must exceed lo = {lo:g}")
    if kind == "normal" and not lo <= mean <= hi:
        raise ConfigError(st.field("mean"), mean, f"must lie in [lo, hi] = [{lo:g}, {hi:g}]")
    return Spread(kind, lo, hi, mean, sigma)


_FORM_NAMES = {TfModel: "tf", ZpkModel: "zpk", ModalModel: "modal", SsModel: "ss"}


# --------------------------------------------------------------------------- converters
def _adc(t: Table) -> AdcSpec:
    bits = t.take_int("bits", lo=4, hi=16)
    fs = t.take_float("full_scale_m", positive=True, lo=1e-12, hi=1.0)
    t.done()
    return AdcSpec(bits=bits, full_scale_m=fs)


def _dac(t: Table) -> DacSpec:
    bits = t.take_int("bits", lo=4, hi=16)
    fs = t.take_float("full_scale", positive=True, lo=1e-9, hi=1e6)
    t.done()
    return DacSpec(bits=bits, full_scale=fs)


# --------------------------------------------------------------------------- plants
def _plant(t: Table, name: str, fs: float) -> PlantSpec:
    form = t.take_str("form", pattern="tf|zpk|modal|ss", what="one of 'tf', 'zpk', 'modal', 'ss'")
    model: PlantModel
    if form == "tf":
        model = _tf(t)
    elif form == "zpk":
        model = _zpk(t)
    elif form == "modal":
        model = _modal(t)
    else:
        model = _ss(t)
    unit = t.take_float("output_unit_m", 1.0, positive=True, lo=1e-15, hi=1e3)
    input_unit = t.take_str("input_unit", "V", pattern=r"[^\s].{0,15}", what="a short unit name")
    t.done()
    _check_poles_zeros(model, t.path, form, fs)
    return PlantSpec(name=name, model=model, output_unit_m=unit, input_unit=input_unit)


def _tf(t: Table) -> TfModel:
    num = t.take_floats("num")
    den = t.take_floats("den")
    if den[0] == 0.0:
        raise ConfigError(t.field("den") + "[0]", den[0], "the leading denominator coefficient must be non-zero")
    if len(den) < 2:
        raise ConfigError(t.field("den"), list(den), "a plant needs at least one pole")
    first = next((i for i, v in enumerate(num) if v != 0.0), None)
    if first is None:
        raise ConfigError(t.field("num"), list(num), "the numerator is identically zero")
    num = num[first:]
    if len(num) > len(den):
        raise ConfigError(t.field("num"), list(num),
                          f"the plant is improper: numerator degree {len(num) - 1} exceeds "
                          f"denominator degree {len(den) - 1}")
    return TfModel(num=num, den=den)


def _zpk(t: Table) -> ZpkModel:
    zeros = t.take_complexes("zeros", [])
    poles = t.take_complexes("poles")
    gain = t.take_float("gain")
    if gain == 0.0:
        raise ConfigError(t.field("gain"), gain, "must be non-zero")
    if not poles:
        raise ConfigError(t.field("poles"), [], "a plant needs at least one pole")
    if len(zeros) > len(poles):
        raise ConfigError(t.field("zeros"), len(zeros),
                          f"the plant is improper: {len(zeros)} zeros but {len(poles)} poles")
    for key, roots in (("zeros", zeros), ("poles", poles)):
        _check_conjugates(roots, t.field(key))
    return ZpkModel(zeros=zeros, poles=poles, gain=gain)


def _check_conjugates(roots: tuple[complex, ...], name: str) -> None:
    """Complex roots must come with their conjugates, so the model is real."""
    unmatched = [r for r in roots if r.imag != 0.0]
    while unmatched:
        r = unmatched.pop(0)
        tol = 1e-9 * max(abs(r), 1.0)
        match = next((i for i, q in enumerate(unmatched) if abs(q - r.conjugate()) <= tol), None)
        if match is None:
            raise ConfigError(name, [r.real, r.imag], "complex root without its conjugate: the model must be real")
        unmatched.pop(match)


def _modal(t: Table) -> ModalModel:
    modes = []
    for mt in t.take_tables("modes"):
        f = mt.take_float("freq_hz", nonneg=True)
        if f == 0.0:       # the rigid-body mode, gain / s^2
            damping = mt.take_float("damping", 0.0)
            if damping != 0.0:
                raise ConfigError(mt.field("damping"), damping, "a rigid-body mode (freq_hz = 0) is gain / s^2 and "
                                  "has no damping; give friction as a real pole in a tf or zpk model")
        else:
            damping = mt.take_float("damping", positive=True)
        modes.append(Mode(freq_hz=f, damping=damping, gain=mt.take_float("gain")))
        mt.done()
    if sum(m.freq_hz == 0.0 for m in modes) > 1:
        raise ConfigError(t.field("modes"), NO_VALUE, "at most one rigid-body mode (freq_hz = 0)")
    if not modes:
        raise ConfigError(t.field("modes"), [], "a modal plant needs at least one mode")
    gain = t.take_float("gain", 1.0)
    if gain == 0.0:
        raise ConfigError(t.field("gain"), gain, "must be non-zero")
    d = t.take_float("feedthrough", 0.0)
    if all(m.gain == 0.0 for m in modes) and d == 0.0:
        raise ConfigError(t.field("modes"), "all gains 0", "the plant is identically zero")
    return ModalModel(modes=tuple(modes), gain=gain, feedthrough=d)


def _ss(t: Table) -> SsModel:
    a = t.take_matrix("a")
    n = len(a)
    for i, row in enumerate(a):
        if len(row) != n:
            raise ConfigError(f"{t.field('a')}[{i}]", list(row), f"A must be square: expected {n} columns")
    b = _vector(t, "b", n)
    c = _vector(t, "c", n)
    d_rows = t.take_matrix("d", [[0.0]])
    if len(d_rows) != 1 or len(d_rows[0]) != 1:
        raise ConfigError(t.field("d"), d_rows, "D must be 1x1 (single input, single output)")
    if not any(b) or not any(c):
        raise ConfigError(t.field("b" if not any(b) else "c"), "all zeros", "the plant is identically zero")
    return SsModel(a=a, b=b, c=c, d=d_rows[0][0])


def _vector(t: Table, key: str, n: int) -> tuple[float, ...]:
    rows = t.take_matrix(key)
    flat = tuple(v for row in rows for v in row)
    if len(flat) != n:
        raise ConfigError(t.field(key), [list(r) for r in rows],
                          f"expected {n} entries to match A ({n} states)")
    return flat


def _check_poles_zeros(model: PlantModel, path: str, form: str, fs: float) -> None:
    """Every pole strictly in the left half plane, or one or two exactly at s = 0 (a rigid body),
    and within the range a ZOH at ``fs`` can represent; report unstable mode pairs by frequency."""
    field = f"{path}.{ {'tf': 'den', 'zpk': 'poles', 'modal': 'modes', 'ss': 'a'}[form] }"
    plant = path.split(".")[-1].upper()
    try:
        with np.errstate(all="raise"):
            poles, zeros = model_poles_zeros(model)
    except (FloatingPointError, np.linalg.LinAlgError, ValueError, OverflowError) as exc:
        raise ConfigError(field, NO_VALUE, f"the {plant} model cannot be analysed numerically ({exc}); "
                          "its coefficients span too many decades") from None
    if not (np.all(np.isfinite(poles)) and np.all(np.isfinite(zeros))):
        raise ConfigError(field, NO_VALUE, f"the {plant} model has non-finite poles or zeros")
    ordered = sorted((complex(p) for p in poles), key=lambda p: (abs(p), -p.imag))
    # A pole at exactly s = 0 is structural (a zero trailing coefficient, a zero in the list, a
    # rigid-body mode): no decision.  One or two of them are a rigid body (an integrator or a
    # double integrator), which the coprime factorisation and every loop handle; more are refused.
    at_zero = sum(1 for p in ordered if p == 0)
    if at_zero > 2:
        raise ConfigError(field, NO_VALUE, f"the {plant} model has {at_zero} poles at s = 0; servogen takes a rigid "
                          "body (one or two, as a force-driven mass is), not more")
    if at_zero and any(z == 0 for z in zeros):
        raise ConfigError(field, NO_VALUE, f"the {plant} model has a pole and a zero at s = 0; cancel them")
    bad = [p for i, p in enumerate(ordered) if p.imag >= 0.0 and p != 0 and (not decide(
        f"{path}: pole {i + 1} of {len(ordered)}, real part against 0 (stable)", field, p.real, 0.0, scale=abs(p),
        above=False))]
    if bad:
        p = max(bad, key=lambda q: q.real)
        f_hz = abs(p) / (2 * math.pi)
        if p.imag > 0 and p.real > 0:
            what = (f"has an unstable mode pair at {f_hz:.2f} Hz (poles {p.real:.6g} +/- {p.imag:.6g}j rad/s, "
                    f"damping {-p.real / abs(p):.4f})")
        elif p.imag > 0:
            what = f"has an undamped mode pair at {f_hz:.2f} Hz (poles on the imaginary axis)"
        else:
            what = f"has an unstable real pole at s = {p.real:.6g} rad/s ({f_hz:.2f} Hz)"
        raise ConfigError(field, NO_VALUE, f"the {plant} model {what}; servogen needs a stable plant, or a "
                          "rigid body (poles at s = 0) with stable modes (refit it, or mirror the pole into the left "
                          "half plane)")
    w_fs = 2 * math.pi * fs
    for p in poles:
        if p != 0 and not 1e-9 * w_fs <= abs(p) <= 1e6 * w_fs:
            raise ConfigError(field, NO_VALUE, f"the {plant} model has a pole at {abs(p) / (2 * math.pi):.4g} Hz, "
                              f"outside what a {fs:g} Hz loop can represent (1e-9 to 1e6 times the sample rate)")


# --------------------------------------------------------------------------- controller
def _controller(t: Table, fs: float, rpm: float, plants: PerActuator[PlantSpec]) -> ControllerSpec:
    ctype = t.take_enum("type", ControllerType)
    bandwidth = t.take_optional_float("bandwidth_hz", positive=True, hi=fs / 2)
    pid_t = t.take_table("pid", {})
    chosen: list[str] = []
    loops_list = []
    for a in ACTUATORS:
        if pid_t.has(a):
            loops_list.append(_pid_loop(pid_t.take_table(a), a))
            continue
        if bandwidth is None:
            raise ConfigError(pid_t.field(a), NO_VALUE, "required without controller.bandwidth_hz: give the PID "
                              "baseline's table, or a target bandwidth to derive it from")
        table, why = _pid_defaults(a, bandwidth)
        loops_list.append(_pid_loop(Table(table, pid_t.field(a)), a))
        chosen.append(why)
    loops = PerActuator(*loops_list)
    pid_t.done()
    robust = None
    zpetc = _zpetc(t.take_table("zpetc"), fs, rpm) if t.has("zpetc") else None
    if ctype is ControllerType.ROBUST or t.has("robust"):
        robust = _robust(t.take_table("robust", {} if bandwidth is not None else MISSING), fs, plants, bandwidth,
                         chosen, zpetc.decimation if zpetc is not None else 1)
    if t.has("notches") or bandwidth is None:
        notches = _notches(t.take_table("notches", {}), fs)
    else:
        notches = PerActuator((), ())
        chosen.append(NOTCHES_IF_NEEDED)
    t.done()
    two_dof = robust.vcm.reference_model if robust is not None else None
    if two_dof is not None and two_dof.decimation > 1:
        # one rate divisor per ISR (codegen.fixedpoint.network.Network.rate)
        if zpetc is not None and zpetc.decimation not in (1, two_dof.decimation):
            raise ConfigError("controller.robust.vcm.reference_model.decimation", two_dof.decimation,
                              f"must equal controller.zpetc.decimation ({zpetc.decimation}): the ISR has one "
                              "low rate")
    if loops.pzt.crossover_hz <= loops.vcm.crossover_hz:
        raise ConfigError("controller.pid.pzt.crossover_hz", loops.pzt.crossover_hz,
                          f"the dual-loop crossover must lie above the VCM crossover "
                          f"({loops.vcm.crossover_hz:g} Hz): the PZT takes the high frequencies")
    return ControllerSpec(type=ctype, pid=PidSpec(loops=loops), robust=robust, zpetc=zpetc, notches=notches,
                          bandwidth_hz=bandwidth, defaults=tuple(chosen))


#: The PID baseline derived from ``controller.bandwidth_hz`` (the dual loop's crossover): the VCM
#: a decade below it (the shipped drive's 150 Hz under 1.5 kHz), the phase margins of the shipped
#: tables, the VCM with its integrator an octave under its crossover, the PZT without one.
PID_DEFAULTS = {"vcm": {"ratio": 0.1, "phase_margin_deg": 40.0, "integrator_ratio": 8.0},
                "pzt": {"ratio": 1.0, "phase_margin_deg": 45.0, "integrator_ratio": 0.0}}


def _pid_defaults(actuator: str, bandwidth: float) -> tuple[dict, str]:
    d = PID_DEFAULTS[actuator]
    table = {"crossover_hz": d["ratio"] * bandwidth, "phase_margin_deg": d["phase_margin_deg"],
             "integrator_ratio": d["integrator_ratio"]}
    what = "the VCM loop" if actuator == "vcm" else "the dual loop"
    why = (f"controller.pid.{actuator}: {what} at {table['crossover_hz']:g} Hz "
           f"({d['ratio']:g} x bandwidth_hz), phase margin {d['phase_margin_deg']:g} deg, "
           + (f"integrator at crossover / {d['integrator_ratio']:g}" if d["integrator_ratio"] else "no integrator"))
    return table, why


def _notches(t: Table, fs: float) -> PerActuator:
    """``[controller.notches]``: per actuator, ``"auto"`` or a list of ``{freq_hz, depth_db,
    width_hz}`` (every feedback design of that actuator gets them)."""
    out = []
    for a in ACTUATORS:
        raw = t.take_raw(a, [])
        if isinstance(raw, str):
            if raw != AUTO_NOTCHES:
                raise ConfigError(t.field(a), raw, f'expected "{AUTO_NOTCHES}" or an array of '
                                  "{ freq_hz, depth_db, width_hz } tables")
            out.append(AUTO_NOTCHES)
            continue
        items = []
        for item in t.take_tables(a, []):
            f = item.take_float("freq_hz", positive=True)
            if f >= 0.5 * fs:
                raise ConfigError(item.field("freq_hz"), f, f"must lie below Nyquist ({0.5 * fs:g} Hz): notch a "
                                  f"mode above it at its alias |f - k fs|")
            depth = item.take_float("depth_db", lo=-80.0, hi=-1.0)
            width = item.take_float("width_hz", positive=True)
            if width >= f:
                raise ConfigError(item.field("width_hz"), width, f"must be less than freq_hz ({f:g} Hz): a wider "
                                  "notch is not a resonant section")
            item.done()
            items.append(NotchSpec(freq_hz=f, depth_db=depth, width_hz=width))
        out.append(tuple(items))
    t.done()
    return PerActuator(*out)


def _zpetc(t: Table, fs: float, rpm: float) -> ZpetcSpec:
    decimation = t.take_int("decimation", 1, lo=1, hi=64)
    rate = fs / decimation
    method = t.take_enum("method", ZpetcMethod, ZpetcMethod.ZPETC)
    gain = t.take_float("learning_gain", 1.0, positive=True, hi=2.0)
    cutoffs = {}
    for key, default in (("memory_cutoff_hz", 5000.0), ("vcm_cutoff_hz", 1500.0)):
        value = t.take_float(key, default, positive=True)
        if value >= rate / 4:
            where = "the sample rate" if decimation == 1 else f"the learning's rate (fs / decimation = {rate:g} Hz)"
            raise ConfigError(t.field(key), value, f"must be below a quarter of {where}, {rate / 4:g} Hz: "
                              "the zero-phase filter needs at least a few taps per period")
        cutoffs[key] = value
    limit = t.take_float("memory_limit", 1.0, positive=True, hi=4.0)
    ot = t.take_table("oscillatory_zeros", {})
    radius = ot.take_float("radius", 0.9, positive=True, hi=1.0)
    angle = ot.take_float("angle_deg", 120.0, nonneg=True, hi=180.0)
    ot.done()
    budget = t.take_int("ram_budget_bytes", 16384, lo=64, hi=1 << 24)
    learn_after = t.take_int("learn_after_revolutions", 0, lo=0, hi=10000)
    orders = {a: t.take_int(f"{a}_model_order", 0, lo=0, hi=1000) for a in ("vcm", "pzt")}
    fractional = t.take_str("fractional_revolution", "refuse", pattern="refuse|round", what="'refuse' or 'round'")
    t.done()
    per_rev = fs * 60.0 / rpm
    n = round(per_rev)
    if abs(per_rev - n) > 1e-9 * per_rev and fractional == "refuse":
        raise ConfigError("drive.sample_rate_hz", fs, f"with drive.spindle_rpm = {rpm:g}, one revolution is "
                          f"{per_rev:.6g} samples, not a whole number, so the one-revolution memory of "
                          "controller.zpetc would slip every revolution; choose them so it is, or set "
                          "controller.zpetc.fractional_revolution = \"round\"")
    if n < 16:
        raise ConfigError("drive.spindle_rpm", rpm, f"one revolution is only {per_rev:.4g} samples; the memory "
                          "of controller.zpetc needs at least 16")
    if n % decimation or n // decimation < 16:
        raise ConfigError(t.field("decimation"), decimation, f"one revolution is {n} samples: the learning at "
                          "fs / decimation needs a whole number of memory slots per revolution, at least 16")
    return ZpetcSpec(method=method, learning_gain=gain, memory_cutoff_hz=cutoffs["memory_cutoff_hz"],
                     vcm_cutoff_hz=cutoffs["vcm_cutoff_hz"], memory_limit=limit, oscillatory_radius=radius,
                     oscillatory_angle_deg=angle, ram_budget_bytes=budget, samples_per_revolution=int(n),
                     learn_after_revolutions=learn_after, vcm_model_order=orders["vcm"],
                     pzt_model_order=orders["pzt"], decimation=decimation)


def _robust(t: Table, fs: float, plants: PerActuator[PlantSpec], bandwidth: float | None,
            chosen: list[str], learning_decimation: int = 1) -> RobustSpec:
    """``[controller.robust]``; its ``vcm`` and ``pzt`` tables derived from ``bandwidth`` when left
    out (:mod:`codegen.defaults`; what was derived appended to ``chosen``)."""
    gm = t.take_float("gain_margin_db", 6.0, lo=0.0, hi=40.0)
    pm = t.take_float("phase_margin_deg", 30.0, lo=5.0, hi=89.0)
    rt = t.take_table("robustness", {})
    ks = rt.take_floats("ks_scale", [0.8, 1.2])
    if len(ks) != 2 or not 0.0 < ks[0] <= 1.0 <= ks[1] <= 10.0:
        raise ConfigError(rt.field("ks_scale"), list(ks), "expected [low, high] with 0 < low <= 1 <= high <= 10")
    robustness = RobustnessSpec(
        ks_scale=(ks[0], ks[1]), ks_points=rt.take_int("ks_points", 41, lo=3, hi=1001),
        dominant_mode_hz=rt.take_optional_float("dominant_mode_hz", positive=True, hi=fs / 2),
        epsilon=rt.take_float("epsilon", 0.01, positive=True), gain_margin_db=gm, phase_margin_deg=pm,
        perturb=rt.take_str("perturb", "auto", pattern="auto|spring|gain", what="'auto', 'spring' or 'gain'"))
    rt.done()
    # decided only where a table is derived from it (a recorded decision must matter)
    flat = (bandwidth is not None and not (t.has("vcm") and t.has("pzt"))
            and pzt_is_flat(model_poles(plants.pzt.model), bandwidth))
    if t.has("vcm") or bandwidth is None:
        vt = t.take_table("vcm")
    else:
        band = FLAT_VCM_RATIO * bandwidth if flat else bandwidth
        model, cut = plants.vcm.model, DESIGN_MODEL_RATIO * band
        if isinstance(model, ModalModel) and any(m.freq_hz > cut for m in model.modes):
            model = model.up_to(cut)
        else:
            cut = None
        poles, zeros = model_poles_zeros(model)
        table, why = robust_vcm_table(poles, zeros, band, fs, learning_decimation)
        if flat:
            why = why.replace("bandwidth_hz", f"{FLAT_VCM_RATIO:g} x bandwidth_hz")
        if cut is not None:
            table["design_model_max_hz"] = cut
            why += (f"; designed on the modes at or below {cut:g} Hz ({len(model.modes)} of "
                    f"{len(plants.vcm.model.modes)}), the others left to the notches")
        vt = Table(table, t.field("vcm"))
        chosen.append(why)
    vcm = _robust_loop(vt, "vcm", fs, plants.vcm)
    if t.has("pzt") or bandwidth is None:
        pt = t.take_table("pzt")
    else:
        table, why = robust_pzt_table(flat, bandwidth)
        pt = Table(table, t.field("pzt"))
        chosen.append(why)
    design = pt.take_str("design", "coprime", pattern="coprime|lead|lag", what="'coprime', 'lead' or 'lag'")
    pzt = {"coprime": lambda: _robust_loop(pt, "pzt", fs, plants.pzt), "lead": lambda: _pid_loop(pt, "pzt"),
           "lag": lambda: _lag_loop(pt, fs)}[design]()
    t.done()
    return RobustSpec(vcm=vcm, pzt=pzt, robustness=robustness)


def _robust_loop(t: Table, actuator: str, fs: float, plant: PlantSpec) -> RobustLoopSpec:
    feedback = _gain(t, "feedback", fs)
    observer = _gain(t, "observer", fs)
    q = None
    if t.has("q_filter"):
        qt = t.take_table("q_filter")
        qtype = qt.take_enum("type", QFilterType)
        order = qt.take_int("order", lo=1, hi=8)
        if qtype is QFilterType.LOWPASS:
            zeros = qt.take_int("zeros_at_dc", 1, lo=1, hi=1)
        else:
            zeros = qt.take_int("zeros_at_dc", lo=1, hi=6)
        cutoff = qt.take_float("cutoff_hz", positive=True)
        if cutoff >= fs / 2:
            raise ConfigError(qt.field("cutoff_hz"), cutoff, f"must be below the Nyquist frequency {fs / 2:g} Hz")
        rel = qt.take_int("relative_degree", lo=0, hi=16) if qt.has("relative_degree") else None
        qt.done()
        q = QFilterSpec(type=qtype, order=order, zeros_at_dc=zeros, cutoff_hz=cutoff, relative_degree=rel)
    ref = None
    if t.has("reference_model"):
        if actuator != "vcm":
            raise ConfigError(t.field("reference_model"), NO_VALUE,
                              "the 2DOF reference model belongs to the VCM path (thesis §4.2)")
        rmt = t.take_table("reference_model")
        bw = rmt.take_float("bandwidth_hz", positive=True)
        if bw >= fs / 2:
            raise ConfigError(rmt.field("bandwidth_hz"), bw,
                              f"the reference model is faster than the sample rate allows: it must be below "
                              f"the Nyquist frequency {fs / 2:g} Hz")
        ref = ReferenceModelSpec(bandwidth_hz=bw, order=rmt.take_int("order", 4, lo=1, hi=8),
                                 decimation=rmt.take_int("decimation", 1, lo=1, hi=64))
        if bw >= fs / (2 * ref.decimation):
            raise ConfigError(rmt.field("decimation"), ref.decimation,
                              f"the reference model ({bw:g} Hz) is beyond the Nyquist frequency of fs / "
                              f"{ref.decimation} ({fs / (2 * ref.decimation):g} Hz)")
        rmt.done()
    anti_windup = t.take_float("anti_windup", 1.0, lo=1e-3, hi=4.0)
    reduction = _reduction(t)
    max_hz = t.take_optional_float("design_model_max_hz", nonneg=True)
    if max_hz is not None and not isinstance(plant.model, ModalModel):
        raise ConfigError(t.field("design_model_max_hz"), max_hz,
                          f"a design model by frequency needs plants.{actuator}.form = \"modal\"")
    if max_hz is not None and not any(m.freq_hz <= max_hz for m in plant.model.modes):
        raise ConfigError(t.field("design_model_max_hz"), max_hz,
                          f"keeps none of plants.{actuator}'s modes (the lowest is at "
                          f"{min(m.freq_hz for m in plant.model.modes):g} Hz)")
    t.done()
    return RobustLoopSpec(feedback=feedback, observer=observer, q_filter=q, reference_model=ref,
                          anti_windup=anti_windup, reduction=reduction, design_model_max_hz=max_hz)


def _reduction(t: Table) -> ReductionSpec:
    """``reduced_order = "auto" | "full" | N``, ``reduction_tolerance`` and
    ``feedforward_reduction_tolerance`` of a robust loop."""
    raw = t.take_raw("reduced_order", "auto")
    if isinstance(raw, bool) or not (raw in ("auto", "full") or (isinstance(raw, int) and 1 <= raw <= 40)):
        raise ConfigError(t.field("reduced_order"), raw, "expected \"auto\", \"full\" or a number of states "
                          "from 1 to 40")
    tol = t.take_float("reduction_tolerance", 0.1, positive=True, hi=0.5)
    ff = t.take_float("feedforward_reduction_tolerance", 0.02, positive=True, hi=0.5)
    return ReductionSpec(order=raw, tolerance=tol, feedforward_tolerance=ff)


def _gain(t: Table, what: str, fs: float) -> GainSpec:
    poles_key, lqr_key = f"{what}_poles", f"{what}_lqr"
    if t.has(poles_key) == t.has(lqr_key):
        raise ConfigError(t.field(poles_key), NO_VALUE, f"give exactly one of '{poles_key}' (pole targets) "
                          f"or '{lqr_key}' (LQR weights)")
    if t.has(lqr_key):
        lt = t.take_table(lqr_key)
        spec = GainSpec(method=GainMethod.LQR, q=lt.take_float("q", positive=True),
                        r=lt.take_float("r", 1.0, positive=True))
        lt.done()
        return spec
    targets = []
    for pt in t.take_tables(poles_key):
        freq = pt.take_float("freq_hz", positive=True)
        if freq >= fs / 2:
            raise ConfigError(pt.field("freq_hz"), freq, f"must be below the Nyquist frequency {fs / 2:g} Hz")
        damping = pt.take_optional_float("damping", positive=True, hi=0.999)
        pt.done()
        targets.append(PoleTarget(freq_hz=freq, damping=damping))
    if not targets:
        raise ConfigError(t.field(poles_key), [], "needs one target per plant pole (pairs count as two)")
    return GainSpec(method=GainMethod.POLES, poles=tuple(targets))


def _pid_loop(t: Table, actuator: str) -> PidLoopSpec:
    crossover = t.take_float("crossover_hz", positive=True)
    pm = t.take_float("phase_margin_deg", lo=5.0, hi=89.0)
    gm = t.take_float("gain_margin_db", 6.0, lo=0.0, hi=40.0)
    ratio = t.take_float("integrator_ratio", 8.0 if actuator == "vcm" else 0.0, nonneg=True)
    if 0.0 < ratio < 1.0:
        raise ConfigError(t.field("integrator_ratio"), ratio,
                          "must be 0 (no integrator) or at least 1 (corner at or below the crossover)")
    max_phase = t.take_float("max_phase_deg", 70.0, positive=True, hi=85.0)
    disc = t.take_enum("discretization", Discretization, Discretization.TUSTIN.value)
    prewarp = t.take_float("prewarp_hz", crossover, positive=True)
    anti_windup = t.take_float("anti_windup", 1.0, lo=1e-3, hi=4.0)
    sections = t.take_int("lead_sections", 1, lo=1, hi=2)
    t.done()
    return PidLoopSpec(crossover_hz=crossover, phase_margin_deg=pm, gain_margin_db=gm,
                       integrator_ratio=ratio, max_phase_deg=max_phase, discretization=disc,
                       prewarp_hz=prewarp, anti_windup=anti_windup, lead_sections=sections)


def _lag_loop(t: Table, fs: float) -> LagLoopSpec:
    crossover = t.take_float("crossover_hz", positive=True)
    if crossover >= fs / 2:
        raise ConfigError(t.field("crossover_hz"), crossover, f"must be below the Nyquist frequency {fs / 2:g} Hz")
    ratio = t.take_float("corner_ratio", 10.0, lo=1.0, hi=1000.0)
    washout = t.take_float("washout_ratio", 0.0, nonneg=True, hi=1000.0)
    if 0.0 < washout <= ratio:
        raise ConfigError(t.field("washout_ratio"), washout, f"must be 0 (no washout) or above corner_ratio = "
                          f"{ratio:g} (the washout corner below the low-pass's)")
    t.done()
    return LagLoopSpec(crossover_hz=crossover, corner_ratio=ratio, washout_ratio=washout)


def _fixed_point(t: Table) -> FixedPointSpec:
    coef = t.take_int("coef_bits", 32, lo=8, hi=32)
    state = t.take_int("state_bits", 32, lo=16, hi=32)
    acc = t.take_int("acc_bits", 64, lo=32, hi=64)
    if acc < coef + state - 1:
        raise ConfigError(t.field("acc_bits"), acc,
                          f"must hold one full product: at least coef_bits + state_bits - 1 = {coef + state - 1}")
    rounding = t.take_enum("rounding", Rounding, Rounding.HALF_UP.value)
    sat = t.take_bool("output_saturation", True)
    headroom = t.take_int("headroom_bits", 0, lo=0, hi=8)
    t.done()
    return FixedPointSpec(coef_bits=coef, state_bits=state, acc_bits=acc, rounding=rounding,
                          output_saturation=sat, headroom_bits=headroom)


# --------------------------------------------------------------------------- scenarios
def _scenarios(t: Table, adc: AdcSpec, dac: PerActuator[DacSpec], rpm: float) -> tuple[ScenarioSpec, ...]:
    """Built-in scenarios (codegen/verify/scenarios.toml), each replaceable by the config."""
    defaults = Table(tomllib.loads(default_scenarios_toml()), "verify.scenarios")
    given = t.take_table("scenarios", {})
    t.done()
    full_scale = {Channel.TARGET: adc.full_scale_m, Channel.COMMAND: adc.full_scale_m,
                  Channel.SENSOR: adc.full_scale_m, Channel.VCM_INPUT: dac.vcm.full_scale,
                  Channel.PZT_INPUT: dac.pzt.full_scale}
    names = list(defaults.data) + [n for n in given.data if n not in defaults.data]
    out = []
    for name in names:
        source = given if name in given.data else defaults
        out.append(_scenario(source.take_table(name), name, full_scale, rpm / 60.0))
    given.done()
    return tuple(out)


def _scenario(t: Table, name: str, full_scale: dict[Channel, float], spindle_hz: float) -> ScenarioSpec:
    duration = t.take_float("duration_s", positive=True, hi=600.0)
    signals = tuple(_signal(st, full_scale, spindle_hz, duration) for st in t.take_tables("signals", []))
    metrics = t.take_strs("metrics", [], allowed=METRIC_NAMES)
    compare = t.take_strs("compare", [], allowed=frozenset({"pid", "robust", "feedback"}))
    label = t.take_str("label", "proposed", pattern=r"[a-z][a-z0-9_]{0,31}", what="a lower-case name")
    fault = t.take_bool("fault", False)
    t.done()
    return ScenarioSpec(name=name, duration_s=duration, signals=signals, metrics=metrics, compare=compare,
                        label=label, fault=fault)


def _signal(t: Table, full_scale: dict[Channel, float], spindle_hz: float, duration: float) -> SignalSpec:
    channel = t.take_enum("channel", Channel)
    shape = t.take_enum("shape", Shape)
    scale = full_scale[channel]
    plural = shape is Shape.HARMONICS
    key = "amplitudes" if plural else "amplitude"
    if t.has(key) == t.has(key + "_fs"):
        raise ConfigError(t.field(key), NO_VALUE, f"give exactly one of '{key}' (channel units) "
                          f"or '{key}_fs' (fraction of the channel's full scale)")
    if plural:
        raw = t.take_floats(key) if t.has(key) else tuple(v * scale for v in t.take_floats(key + "_fs"))
    else:
        raw = (t.take_float(key) if t.has(key) else t.take_float(key + "_fs") * scale,)
    kw: dict[str, Any] = {}
    kw["at_s"] = t.take_float("at_s", 0.0, nonneg=True, hi=duration)
    until = t.take_optional_float("until_s", positive=True)
    if until is not None and until <= kw["at_s"]:
        raise ConfigError(t.field("until_s"), until, f"must be after at_s = {kw['at_s']:g}")
    kw["until_s"] = until
    if shape is Shape.HALF_SINE and until is None:
        raise ConfigError(t.field("until_s"), NO_VALUE, "a half_sine pulse needs its end (until_s > at_s)")
    if shape in (Shape.STEP, Shape.HALF_SINE):
        pass
    elif shape is Shape.HARMONICS:
        base = t.take_raw("base_hz", "spindle")
        kw["base_hz"] = spindle_hz if base == "spindle" else check_float(base, t.field("base_hz"), positive=True)
        phases = t.take_floats("phases_deg", [0.0] * len(raw), nonempty=False)
        if len(phases) != len(raw):
            raise ConfigError(t.field("phases_deg"), list(phases), f"expected {len(raw)} phases, one per harmonic")
        kw["phases_deg"] = phases
    else:
        kw["seed"] = t.take_int("seed", 0, lo=0)
        kw["bandwidth_hz"] = t.take_optional_float("bandwidth_hz", positive=True)
    t.done()
    return SignalSpec(channel=channel, shape=shape, amplitudes=raw, **kw)
