"""A measurement: the change of the integrators after a shock, in the compiled closed loop (issue [3/4]).

    .venv/bin/python examples/shock_ivc_compiled.py                 # the README's table (about 20 s here)
    .venv/bin/python examples/shock_ivc_compiled.py --lag 90
    .venv/bin/python examples/shock_ivc_compiled.py --others        # where else its trigger fires
    .venv/bin/python examples/shock_ivc_compiled.py --others --arm clip

``examples/shock_ivc_study.py`` measures a one-off change of the VCM DOB's integrators once a shock
is over, in the linear loop.  This measures it in the loop ``verify`` runs: the generated fixed-point
ISR, compiled for the host, against the float reference plant, in ``verify``'s ``shock`` scenario (the
runout learned for 0.5 s, then the 7 V pulse) and in the same pulse at 6.3 V without the runout.

The change is made by a *prototype* wrapped around the generated ``servo_step`` (double precision,
outside the arithmetic contract, not shipped): once a DAC has been at a rail or the ADC has clipped,
and then ``lag`` calls have passed with neither (``status``), it adds ``dI = K x_hat`` to the integrators
``I_1``, ``I_2`` (``I_2``'s history with it) before the call, once.  ``K`` minimises the study's cost
on the nominal loop for the call at which it fires (taken from a run without the change), and
``x_hat`` is the loop's state, estimated three ways:

- ``state``: from the last 30 errors (every second call) and the controller's state, as the linear study
  does, in the ISR's own coordinates (the network's histories, ``feedback_ss``);
- ``plant``: the plant's state from the same errors and the ISR's own commands over the window (its
  DAC codes: the host plant is the model's ZOH, so the estimate is exact but for the ADC's rounding),
  the controller's state as it is;
- ``plant, a revolution back``: the same on the differences against one revolution earlier (errors,
  commands and controller state), which takes out the periodic steady state of the runout and of the
  learned feed-forward that the controller's state carries (``vcm_in`` = error + memory read).  It needs
  the window a revolution back to be before the shock, so ``lag`` at most about 90 calls here.

It prints, for each, the error RMS in the revolutions after the pulse, ``verify``'s ``residual_ratio``
(the third revolution against the one before the pulse; issue [3/4] asks at most 2) and the change.
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

from codegen.config import load
from codegen.design.loops import delayed_plant_ss
from codegen.design.robust import perturbed_family
from codegen.design.transient import shock_pulse
from codegen.fixedpoint.network import OpKind
from codegen.harness.build import build_harness
from codegen.harness.loop import replay_status, run_closed_loop
from codegen.pipeline import build
from codegen.spec import ACTUATORS, Shape
from codegen.supervisor_lowering import STATUS_BITS
from codegen.verify import metrics
from codegen.verify.scenarios import sample

#: ``status`` bits (servo.h, ``STATUS_BITS``): a DAC at a rail (VCM, PZT) or the ADC clipped; the clip alone
_BIT = {name: bit for name, bit, _ in STATUS_BITS}
CLIP_BIT = _BIT["ADC_CLIPPED"]
QUIET_MASK = _BIT["VCM_SATURATED"] | _BIT["PZT_SATURATED"] | CLIP_BIT


def _study():
    """examples/shock_ivc_study.py, the linear study this one builds on."""
    if "shock_ivc_study" not in sys.modules:
        spec = importlib.util.spec_from_file_location("shock_ivc_study", Path(__file__).with_name("shock_ivc_study.py"))
        module = importlib.util.module_from_spec(spec)
        sys.modules["shock_ivc_study"] = module
        spec.loader.exec_module(module)
    return sys.modules["shock_ivc_study"]


def feedback_ss(network) -> tuple[np.ndarray, np.ndarray, dict, list[tuple[str, int]]]:
    """The network's full-rate feedback as the ISR holds it: ``x[n+1] = A x[n] + B e[n]``,
    ``u_a[n] = C_a x[n] + D_a e[n]``, ``x[n]`` the histories before call ``n`` (``(signal, delay)``:
    ``signal[n - delay]``, an integrator's own value at delay 1), ``e`` the error in ADC full scales,
    ``u_a`` in DAC full scales; the reference, the memory reads and the low-rate ops are zero (they are
    superposed, and the shock scenario's reference is 0)."""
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
    value: dict[str, np.ndarray] = {}        # each op's value at call n, a row on [x[n], e[n]]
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
    return a, b, outputs, states


def dual_loop(study, drive, plants, fb) -> "study.Loop":
    """The dual loop with the delayed plants (in m and V) and the network's feedback (``feedback_ss``), its
    values scaled from the converters' full scales."""
    a_c, b_c, outputs, states = fb
    full_scale = drive.adc.full_scale_m
    c_rows = np.array([drive.dac[a].full_scale * outputs[a][0] for a in ACTUATORS])
    d = np.array([drive.dac[a].full_scale * outputs[a][1] / full_scale for a in ACTUATORS])
    integrators = [states.index((name, 1)) for name in ("vcm_dob_i1", "vcm_dob_i2")]
    return study.assemble(plants, drive.computation_delay, a_c, b_c / full_scale, c_rows, d, integrators)


def plant_estimator(drive, plants, back: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """``(W_y, W_u, n_p)``: the delayed plants' state at ``k0``, ``W_y Y + W_u U``, from the errors ``Y``
    at ``k0 - back`` (ADC codes) and the ISR's commands ``U`` (DAC codes, VCM and PZT interleaved) of the
    calls ``k0 - span .. k0 - 1``, ``span = max(back)``: least squares on the model, the plant free of
    disturbances over the window."""
    span = int(back.max())
    systems = [delayed_plant_ss(plants[a], drive.computation_delay) for a in ACTUATORS]
    sizes = [s.nstates for s in systems]
    n = sum(sizes)
    a = np.zeros((n, n))
    b = np.zeros((n, 2))
    c = np.zeros(n)
    at = 0
    for i, (s, k) in enumerate(zip(systems, sizes)):
        a[at:at + k, at:at + k] = np.asarray(s.A)
        b[at:at + k, i] = np.asarray(s.B)[:, 0] * drive.dac[ACTUATORS[i]].lsb
        c[at:at + k] = np.asarray(s.C)[0]
        at += k
    powers = [np.eye(n)]
    for _ in range(span + 1):
        powers.append(a @ powers[-1])
    lsb = drive.adc.lsb_m
    observe = np.array([c @ powers[span - j] for j in back])         # y(k0 - j) on x(k0 - span)
    forced = np.zeros((len(back), 2 * span))                          # ... on the commands in the window
    for r, j in enumerate(back):
        for l in range(span - j):
            forced[r, 2 * l:2 * l + 2] = c @ powers[span - j - 1 - l] @ b
    carry = np.zeros((n, 2 * span))                                   # x(k0) on the commands
    for l in range(span):
        carry[:, 2 * l:2 * l + 2] = powers[span - 1 - l] @ b
    inverse = np.linalg.pinv(observe / lsb, rcond=1e-12) / lsb
    # y = -lsb * code (the ISR's error is target - y)
    return -lsb * (powers[span] @ inverse), carry - powers[span] @ inverse @ forced, n


def wrapped_isr(c_text: str, states, frac, lag: int, back, gains: dict | None, rev: int, difference: bool,
                arm: int = QUIET_MASK) -> str:
    """The generated ``servo.c`` with the prototype change around ``servo_step`` (module doc).
    ``gains``: ``G_y`` (2 x taps, per error code), ``G_u`` (2 x 2 span, per DAC code), ``G_c`` (2 x states,
    per history in its own full-scale units), or None for the ISR as it is (the wrapper only records).
    ``arm``: the ``status`` bits that arm the trigger (any of the three by default, or ``CLIP_BIT``)."""
    span = int(back.max())
    ring = 1 << int(math.ceil(math.log2(rev + span + 2)))
    field = {("vcm_dob_i1", 1): "s->vcm_dob_i1", ("vcm_dob_i2", 1): "s->vcm_dob_i2"}
    for name, d in states:
        field.setdefault((name, d), f"s->{name}_h[{d - 1}]")
    rows = lambda m: ", ".join("{ " + ", ".join(repr(float(v)) for v in r) + " }" for r in m)
    zero = {"G_y": np.zeros((2, len(back))), "G_u": np.zeros((2, 2 * span)), "G_c": np.zeros((2, len(states)))}
    g = zero if gains is None else gains
    read = "\n".join(f"        x[{i}] = (double){field[k]} / {float(2 ** frac[k[0]])!r};" for i, k in enumerate(states))
    for name in ("void servo_step(", "void servo_init(servo_state_t *s)"):
        if c_text.count(name) != 1:
            raise ValueError(f"the generated C has {c_text.count(name)} of {name!r}")
    text = c_text.replace("void servo_step(", "static void servo_step_isr(").replace(
        "void servo_init(servo_state_t *s)", "static void servo_init_isr(servo_state_t *s)")
    return text + f"""
/* ---- a prototype (examples/shock_ivc_compiled.py): a change of the integrators after a shock */
#define IVC_RING {ring}u
#define IVC_REV {rev}u
#define IVC_SPAN {span}u
static int16_t ivc_e[IVC_RING];
static int16_t ivc_u[IVC_RING][2];
static double ivc_x[IVC_REV][{len(states)}];
static unsigned ivc_k;
static long ivc_quiet;
static int ivc_armed;
static int ivc_done;
static const double ivc_gy[2][{len(back)}] = {{ {rows(g["G_y"])} }};
static const double ivc_gu[2][{2 * span}] = {{ {rows(g["G_u"])} }};
static const double ivc_gc[2][{len(states)}] = {{ {rows(g["G_c"])} }};
static const unsigned ivc_back[{len(back)}] = {{ {", ".join(f"{int(j)}u" for j in back)} }};

void servo_init(servo_state_t *s)
{{
    servo_init_isr(s);
    ivc_k = 0u;
    ivc_quiet = 0;
    ivc_armed = 0;
    ivc_done = 0;
}}

static int64_t ivc_add(int64_t v, double d)
{{
    double r = (double)v + d * 2305843009213693952.0;
    r = r > 2305843009213693952.0 ? 2305843009213693952.0 : (r < -2305843009213693952.0 ? -2305843009213693952.0 : r);
    return (int64_t)r;
}}

void servo_step(servo_state_t *s, const servo_in_t *in, servo_out_t *out)
{{
    const unsigned now = ivc_k % IVC_RING, slot = ivc_k % IVC_REV;
    double x[{len(states)}];
{read}
    ivc_e[now] = in->error;
    if ({0 if gains is None else 1} && ivc_armed && !ivc_done && ivc_quiet == {lag} && ivc_k >= IVC_RING) {{
        const int back_rev = {1 if difference else 0};
        double d[2] = {{ 0.0, 0.0 }};
        for (int r = 0; r < 2; ++r) {{
            for (unsigned j = 0u; j < {len(back)}u; ++j) {{
                const unsigned at = (ivc_k - ivc_back[j]) % IVC_RING;
                d[r] += ivc_gy[r][j] * ((double)ivc_e[at] - (back_rev ? (double)ivc_e[(ivc_k - ivc_back[j] - IVC_REV) % IVC_RING] : 0.0));
            }}
            for (unsigned l = 0u; l < IVC_SPAN; ++l) {{
                const unsigned at = (ivc_k - IVC_SPAN + l) % IVC_RING, old = (ivc_k - IVC_SPAN + l - IVC_REV) % IVC_RING;
                for (unsigned a = 0u; a < 2u; ++a) {{
                    d[r] += ivc_gu[r][2u * l + a] * ((double)ivc_u[at][a] - (back_rev ? (double)ivc_u[old][a] : 0.0));
                }}
            }}
            for (unsigned j = 0u; j < {len(states)}u; ++j) {{
                d[r] += ivc_gc[r][j] * (x[j] - (back_rev ? ivc_x[slot][j] : 0.0));
            }}
        }}
        s->vcm_dob_i1 = ivc_add(s->vcm_dob_i1, d[0]);
        s->vcm_dob_i2 = ivc_add(s->vcm_dob_i2, d[1]);
        s->vcm_dob_i2_h[0] = s->vcm_dob_i2;
        ivc_done = 1;
    }}
    for (unsigned j = 0u; j < {len(states)}u; ++j) {{
        ivc_x[slot][j] = x[j];
    }}
    servo_step_isr(s, in, out);
    ivc_u[now][0] = out->vcm;
    ivc_u[now][1] = out->pzt;
    if (out->status & {arm}u) {{
        ivc_armed = 1;
    }}
    ivc_quiet = (out->status & {QUIET_MASK}u) ? 0 : ivc_quiet + 1;
    ++ivc_k;
}}
"""


def _scenarios(drive) -> list:
    shock = next(s for s in drive.scenarios if "shock" in s.metrics)
    bare = tuple(dataclasses.replace(g, amplitudes=tuple(0.9 * a for a in g.amplitudes))
                 for g in shock.signals if g.shape is Shape.HALF_SINE)
    return [shock, dataclasses.replace(shock, name="shock at 0.9 x, no runout", signals=bare)]


@dataclasses.dataclass(frozen=True)
class Row:
    scenario: str
    label: str             #: "without", or the estimator's (module doc)
    ks_scale: float        #: the host plant's VCM spring constant, over the nominal
    fire_after_end: int    #: the call of the change after the pulse's end
    shock: dict            #: verify's ``shock`` metrics of the run


class Setup:
    """What both measurements share: the drive's nominal loop in the ISR's coordinates, the error taps,
    the plant estimator, and harnesses of the wrapped ISR (compiled once per set of gains)."""

    def __init__(self, b, lag: int, arm: int = QUIET_MASK):
        self.b, self.lag, self.arm, self.study = b, lag, arm, _study()
        drive = self.drive = b.drive
        self.fs = drive.sample_rate_hz
        self.rev = int(round(drive.samples_per_revolution))
        self.lsb = drive.adc.lsb_m
        self.back = self.study.taps(2, 30, None, 10, 100)
        self.span = int(self.back.max())
        self.fb = feedback_ss(b.network)
        plants = {a: b.plants[a] for a in ACTUATORS}
        self.loop = dual_loop(self.study, drive, plants, self.fb)
        self.full_scale = np.array([drive.dac[a].full_scale for a in ACTUATORS])
        self.width = max(1, int(round(shock_pulse(drive)[0] * self.fs)))
        self.tail = range(self.width + 2 * self.rev, self.width + 3 * self.rev)
        self.w_y, self.w_u, self.n_p = plant_estimator(drive, plants, self.back)
        self.cache = Path(tempfile.mkdtemp())

    def harness(self, gains: dict | None, difference: bool):
        files = dict(self.b.files)
        files["servo.c"] = wrapped_isr(self.b.files["servo.c"], self.fb[3], self.b.fixed.frac(), self.lag,
                                       self.back, gains, self.rev, difference, self.arm)
        return build_harness(files, self.drive.prefix, self.cache)

    def change(self, fire_after_end: int) -> np.ndarray:
        """``K`` for a change ``fire_after_end`` calls after the pulse's end (the model's pulse is one call
        later than the host loop's: its delay)."""
        return self.study.change_gain(self.loop, self.loop.integrators, self.width + fire_after_end + 1,
                                      self.tail, self.lsb, self.full_scale, 1e6, 1e6)

    def plant_gains(self, change: np.ndarray) -> dict:
        """The ``plant`` estimator's gains for ``change`` (module doc)."""
        n_p = self.n_p
        return {"G_y": change[:, :n_p] @ self.w_y, "G_u": change[:, :n_p] @ self.w_u, "G_c": change[:, n_p:]}


def _calls(plain, rec, start: int, lag: int) -> tuple[int, int | None]:
    """The call at which the trigger's change comes in ``rec`` (``lag`` quiet calls after the last, from
    ``start`` on, with a rail or a clip), and the first call from ``start`` with the ADC clipped (None)."""
    status = replay_status(plain, rec.isr_in)[start:]
    loud, clips = np.flatnonzero(status & QUIET_MASK), np.flatnonzero(status & CLIP_BIT)
    return start + int(loud[-1]) + lag + 1, start + int(clips[0]) if len(clips) else None


def measure(b, lag: int = 60, estimators: tuple[str, ...] = ("state", "plant", "plant, a revolution back"),
            spread: bool = True, bare: bool = True) -> list[Row]:
    """Each scenario (the drive's shock; the same pulse at 0.9 x without the runout if ``bare``) without the
    change and with it for each estimator (the revolution-back one only where its window a revolution back
    is before the pulse), and, if ``spread``, the drive's shock on the VCM with its spring constant at the
    ends of the robust sweep's range, without and with the revolution-back change designed on the nominal
    plant: ``K`` for the nominal plant's call, and ``K`` for the call the change comes at on that plant,
    counted from its first ADC clip (the pulse's end taken as many calls before it as on the nominal plant):
    what an ISR that keys ``K`` on the calls since the clip would do."""
    setup = Setup(b, lag)
    drive, fs, rev, span = setup.drive, setup.fs, setup.rev, setup.span
    harness = setup.harness
    plain = harness(None, False)            # the ISR as it is, the wrapper recording
    rows = []
    for index, scenario in enumerate(_scenarios(drive)[:2 if bare else 1]):
        sig = sample(scenario, fs)
        pulse = next(g for g in scenario.signals if g.shape is Shape.HALF_SINE)
        start, end = int(math.ceil(pulse.at_s * fs)), int(math.ceil(pulse.until_s * fs))
        rec = run_closed_loop(plain, drive, b.plants.vcm, b.plants.pzt, sig)
        fire, clip = _calls(plain, rec, start, lag)         # the call at which the change comes; the first clip
        clip_after_end = None if clip is None else clip - end
        result = lambda label, r, scale=1.0: Row(scenario.name, label, scale, fire - end,
                                                 metrics.shock(metrics.MetricInput(drive, scenario, sig, r,
                                                                                   np.zeros((sig.n, 2)))))
        rows.append(result("without", rec))
        k0 = setup.width + (fire - end) + 1                 # the model's pulse is one call later (its delay)
        g_y, g_c = setup.study.correction(setup.loop, setup.loop.integrators, k0, setup.back, setup.tail, setup.lsb,
                                          setup.full_scale, 1e6, 1e6, True, 1e-12)
        plant_part = setup.plant_gains(setup.change(fire - end))
        variants = {"state": ({"G_y": -g_y * setup.lsb, "G_u": np.zeros((2, 2 * span)), "G_c": g_c}, False),
                    "plant": (plant_part, False)}
        if fire - rev - span - 1 < start:
            variants["plant, a revolution back"] = (plant_part, True)
        built = {}
        for label in estimators:
            if label in variants:
                built[label] = harness(*variants[label])
                rows.append(result(label, run_closed_loop(built[label], drive, b.plants.vcm, b.plants.pzt, sig)))
        if not spread or index > 0 or "plant, a revolution back" not in built:
            continue
        robust = drive.controller.robust
        for scale, vcm in perturbed_family(b.plants.vcm, robust.robustness, drive.plants.vcm.output_unit_m, 3):
            if abs(scale - 1.0) < 1e-9:
                continue
            alone = run_closed_loop(plain, drive, vcm, b.plants.pzt, sig)
            rows.append(result("without", alone, scale))
            rows.append(result("plant, a revolution back",
                               run_closed_loop(built["plant, a revolution back"], drive, vcm, b.plants.pzt, sig), scale))
            there, clip = _calls(plain, alone, start, lag)
            if clip is not None and clip_after_end is not None and there < end + 2 * setup.rev:
                # K for the call it comes at, counted from the first clip as the ISR could (the pulse's end
                # taken where it is on the nominal plant, clip_after_end calls before the first clip)
                at = there - (clip - clip_after_end)
                h = harness(setup.plant_gains(setup.change(at)), True)
                rows.append(dataclasses.replace(result("plant, a revolution back", run_closed_loop(
                    h, drive, vcm, b.plants.pzt, sig), scale), fire_after_end=at))
    return rows


def other_scenarios(b, lag: int = 60, arm: int = QUIET_MASK) -> list[dict]:
    """The drive's other ``verify`` scenarios with the revolution-back change designed for its shock: where
    the trigger fires (the first call whose outputs differ from the ISR's alone, None if never) and each
    scenario's own metrics without and with it (what a trigger on "a rail or a clip, then ``lag`` quiet
    calls" does where there is no shock; with ``arm`` = ``CLIP_BIT``, "a clip, then ...")."""
    setup = Setup(b, lag, arm)
    drive = setup.drive
    fire = next(r.fire_after_end for r in measure(b, lag, (), spread=False, bare=False))
    plain, changed = setup.harness(None, True), setup.harness(setup.plant_gains(setup.change(fire)), True)
    out = []
    for scenario in drive.scenarios:
        if "shock" in scenario.metrics:
            continue
        sig = sample(scenario, setup.fs)
        recs = [run_closed_loop(h, drive, b.plants.vcm, b.plants.pzt, sig) for h in (plain, changed)]
        differ = np.flatnonzero(np.any(recs[0].isr_out != recs[1].isr_out, axis=1))
        found = [metrics.compute(metrics.MetricInput(drive, scenario, sig, r, np.zeros((sig.n, 2)))) for r in recs]
        out.append({"scenario": scenario.name, "first_changed_call": int(differ[0]) if len(differ) else None,
                    "without": found[0], "with": found[1]})
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("config", nargs="?", default="examples/mini_odd.toml")
    parser.add_argument("--lag", type=int, default=60, help="quiet calls after the last rail or clip")
    parser.add_argument("--others", action="store_true",
                        help="instead: the other scenarios with the shock's change (where its trigger fires)")
    parser.add_argument("--arm", choices=("any", "clip"), default="any",
                        help="with --others: what arms the trigger, a rail or a clip (any) or a clip only")
    args = parser.parse_args(argv)
    b = build(load(args.config))
    if args.others:
        for row in other_scenarios(b, args.lag, CLIP_BIT if args.arm == "clip" else QUIET_MASK):
            keys = [k for k in row["without"] if isinstance(row["without"][k], (int, float)) and row["without"][k] != row["with"][k]]
            at = row["first_changed_call"]
            print(f"  {row['scenario']}: " + ("the trigger never fires" if at is None else
                  f"fires, outputs change from call {at}; " + ", ".join(
                      f"{k} {row['without'][k]:.4g} -> {row['with'][k]:.4g}" for k in keys)))
        return
    print(f"the shock's tail with a change of the integrators, compiled loop: drive {b.drive.name!r}, "
          f"30 errors over 59 calls, the change {args.lag} calls after the last rail or clip; "
          f"error RMS per revolution after the pulse (nm), verify's residual_ratio")
    last = None
    for row in measure(b, args.lag):
        head = (row.scenario, row.ks_scale)
        if head != last:
            if row.ks_scale == 1.0:
                print(f"  {row.scenario}: the change at call {row.fire_after_end} after the pulse's end")
            else:
                print(f"  {row.scenario}, the VCM's spring constant x {row.ks_scale:g} (the change designed on the "
                      f"nominal plant, K for the nominal plant's call or for the call since the first clip)")
            last = head
        revs = "  ".join(f"{v * 1e9:9.3g}" for v in row.shock["first_revolutions_after_pulse_rms"][:5])
        ratio = row.shock["residual_ratio"]
        at = f" (K for call {row.fire_after_end})" if row.ks_scale != 1.0 and row.label != "without" else ""
        print(f"    {row.label + at:44s} {revs}   residual_ratio {ratio if ratio is not None else '-'}")


if __name__ == "__main__":
    main()
