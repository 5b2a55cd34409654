"""The validated drive description: frozen dataclasses, produced only by
:func:`codegen.config.load`.

Nothing downstream re-validates: if a value is in a ``DriveSpec`` it has
been checked (type, finiteness, range, cross-field consistency) once, at the
edge.  Units are SI unless a field name says otherwise; plant models keep the
units the thesis prints them in and carry ``output_unit_m`` to reach metres.
"""
from __future__ import annotations


import enum
from dataclasses import dataclass, replace
from typing import Generic, Iterator, TypeVar, Union

__all__ = [
    "Discretization", "Rounding", "ControllerType", "Channel", "Shape",
    "TfModel", "ZpkModel", "Mode", "ModalModel", "SsModel", "PlantModel", "PlantSpec",
    "AdcSpec", "DacSpec", "PidLoopSpec", "PidSpec", "ControllerSpec", "FixedPointSpec",
    "QFilterType", "GainMethod", "PoleTarget", "GainSpec", "QFilterSpec", "ReferenceModelSpec",
    "RobustLoopSpec", "RobustnessSpec", "RobustSpec", "ZpetcMethod", "ZpetcSpec",
    "SignalSpec", "ScenarioSpec", "DriveSpec", "Spread", "ActuatorSpread", "SweepSpec", "MAX_VARIANTS", "ACTUATORS", "PerActuator", "NotchSpec", "AUTO_NOTCHES", "NOTCHES_IF_NEEDED", "PlantVariation", "RobustnessCase",
]

#: The two actuators of the dual-stage loop, in the order used everywhere.
ACTUATORS: tuple[str, str] = ("vcm", "pzt")

T = TypeVar("T")


@dataclass(frozen=True)
class PerActuator(Generic[T]):
    """One value per actuator, indexable by name (``pair["pzt"]``)."""

    vcm: T
    pzt: T

    def __getitem__(self, name: str) -> T:
        if name not in ACTUATORS:
            raise KeyError(name)
        return getattr(self, name)

    def items(self) -> Iterator[tuple[str, T]]:
        return iter(((name, getattr(self, name)) for name in ACTUATORS))


class Discretization(enum.Enum):
    """Continuous-to-discrete mapping of a controller block."""

    TUSTIN = "tustin"    #: bilinear, prewarped to the block's prewarp frequency
    ZOH = "zoh"          #: zero-order-hold equivalent (step invariant)
    MATCHED = "matched"  #: matched pole-zero, gain matched at the prewarp frequency


class Rounding(enum.Enum):
    """How a right shift of an accumulator rounds (the arithmetic contract)."""

    HALF_UP = "half_up"      #: floor((x + 2^(s-1)) / 2^s)
    FLOOR = "floor"          #: floor(x / 2^s), a plain arithmetic shift
    HALF_EVEN = "half_even"  #: nearest, ties to even (convergent rounding)


class ControllerType(enum.Enum):
    PID = "pid"        #: the thesis' conventional baseline in the dual-stage loop (§4.1)
    ROBUST = "robust"  #: coprime-factorisation DOB + 2DOF on the VCM, robust PZT (ch. 2, §4)


class QFilterType(enum.Enum):
    """Shape of the DOB's Q-filter g (thesis Eq. 4)."""

    LOWPASS = "lowpass"    #: 1 - g N_r has one zero at z = 1 (s = 0)
    BINOMIAL = "binomial"  #: 1 - g N_r has ``zeros_at_dc`` zeros at z = 1, for low-frequency rejection


class GainMethod(enum.Enum):
    POLES = "poles"  #: pole placement to continuous-equivalent targets
    LQR = "lqr"      #: discrete LQR (feedback) or its dual (observer)


class Channel(enum.Enum):
    """Where a scenario signal enters the closed loop."""

    TARGET = "target_m"      #: disc surface position the spot must follow (unknown to the ISR)
    COMMAND = "command_m"    #: known position command: moves the target and is fed to in->reference
    VCM_INPUT = "vcm_input"  #: additive disturbance at the VCM input (plant input units)
    PZT_INPUT = "pzt_input"  #: additive disturbance at the PZT input (plant input units)
    SENSOR = "sensor_m"      #: additive focus-error sensor noise


class Shape(enum.Enum):
    """Signal shapes; every signal is on over [at_s, until_s) (until_s: to the end if absent)."""

    STEP = "step"            #: a constant amplitude
    HARMONICS = "harmonics"  #: sum of sines at k * base_hz, k = 1..len(amplitudes)
    NOISE = "noise"          #: Gaussian, unit RMS times amplitude, optionally low-passed (Butterworth, 2nd order)
    HALF_SINE = "half_sine"  #: one pulse amplitude * sin(pi (t - at_s) / (until_s - at_s)) (a shock)


# --------------------------------------------------------------------------- plants
@dataclass(frozen=True)
class TfModel:
    """Transfer function, coefficients in descending powers of s, as printed."""

    num: tuple[float, ...]
    den: tuple[float, ...]


@dataclass(frozen=True)
class ZpkModel:
    """Zeros and poles in rad/s (conjugate pairs complete) and the gain k."""

    zeros: tuple[complex, ...]
    poles: tuple[complex, ...]
    gain: float


@dataclass(frozen=True)
class Mode:
    """One second-order mode: g * w^2 / (s^2 + 2 zeta w s + w^2), w = 2 pi freq_hz."""

    freq_hz: float
    damping: float
    gain: float


@dataclass(frozen=True)
class ModalModel:
    """P(s) = gain * sum(mode_i) + feedthrough."""

    modes: tuple[Mode, ...]
    gain: float
    feedthrough: float

    def up_to(self, max_hz: float) -> "ModalModel":
        """The modes at or below ``max_hz`` alone (a rigid body's included), feedthrough kept."""
        return replace(self, modes=tuple(m for m in self.modes if m.freq_hz <= max_hz))


@dataclass(frozen=True)
class SsModel:
    """Single-input single-output state space (A, B, C, D), time in seconds."""

    a: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]
    c: tuple[float, ...]
    d: float


PlantModel = Union[TfModel, ZpkModel, ModalModel, SsModel]


@dataclass(frozen=True)
class PlantSpec:
    """One actuator model.  Output in model units; ``output_unit_m`` metres each."""

    name: str
    model: PlantModel
    output_unit_m: float
    input_unit: str


# --------------------------------------------------------------------------- converters
@dataclass(frozen=True)
class AdcSpec:
    """Focus-error ADC: ``bits`` two's-complement code covering +-full_scale_m."""

    bits: int
    full_scale_m: float

    @property
    def lsb_m(self) -> float:
        return self.full_scale_m / 2 ** (self.bits - 1)


@dataclass(frozen=True)
class DacSpec:
    """Actuator DAC: ``bits`` two's-complement code covering +-full_scale (input units)."""

    bits: int
    full_scale: float

    @property
    def lsb(self) -> float:
        return self.full_scale / 2 ** (self.bits - 1)


# --------------------------------------------------------------------------- controller
@dataclass(frozen=True)
class PidLoopSpec:
    """Tuning targets of one actuator's PID (series PI x lead form).

    For the VCM the targets apply to its own loop Cv*Pv; for the PZT they apply
    to the dual open loop Cv*Pv + Cm*Pm (thesis Eq. 50).
    """

    crossover_hz: float
    phase_margin_deg: float
    gain_margin_db: float
    integrator_ratio: float    #: integrator corner = crossover / ratio; 0 means no integrator
    max_phase_deg: float       #: largest phase the lead/lag network may add or remove
    discretization: Discretization
    prewarp_hz: float          #: Tustin prewarp / matched gain frequency (defaults to crossover)
    anti_windup: float         #: integrator clamp as a fraction of the DAC full scale
    lead_sections: int = 1     #: identical lead/lag sections sharing the phase (2: a flat actuator's lag)


@dataclass(frozen=True)
class LagLoopSpec:
    """The robust servo's PZT as a low-pass ``K w_l / (s + w_l)`` tuned on the dual loop
    (:mod:`codegen.design.lag`): the fine stage of a flat actuator."""

    crossover_hz: float        #: where the dual loop Cv*Pv + Cm*Pm crosses 0 dB
    corner_ratio: float = 10.0   #: low-pass corner w_l = crossover / corner_ratio
    washout_ratio: float = 0.0   #: washout corner w_h = crossover / washout_ratio; 0: no washout


@dataclass(frozen=True)
class PidSpec:
    loops: PerActuator[PidLoopSpec]


@dataclass(frozen=True)
class PoleTarget:
    """A continuous-equivalent closed-loop pole: a pair at freq_hz with damping < 1,
    or a real pole at -2 pi freq_hz when ``damping`` is None.  Mapped by z = exp(sT)."""

    freq_hz: float
    damping: float | None


@dataclass(frozen=True)
class GainSpec:
    """State-feedback gain F or observer gain L (thesis Fig. 2.2).

    ``poles``: targets for the plant's own states (as many as its order); the
    computation-delay states are always placed at z = 0 (their values are the
    ISR's own past outputs, known exactly).  ``lqr``: Q = q C'C, R = r for
    the feedback; process noise q B B', measurement noise r for the observer.
    """

    method: GainMethod
    poles: tuple[PoleTarget, ...] = ()
    q: float = 0.0
    r: float = 1.0


@dataclass(frozen=True)
class QFilterSpec:
    """The DOB's Q-filter g = (1 + z^-1)^r b(z^-1) / (1 - p z^-1)^order, p = exp(-2 pi cutoff T).

    b is solved so that g(1) = 1 and 1 - g N_r has ``zeros_at_dc`` zeros at
    z = 1; the relative degree r (continuous-time sense: zeros at the Nyquist
    frequency) must be at least that of N (None: exactly that of N).
    """

    type: QFilterType
    order: int
    zeros_at_dc: int
    cutoff_hz: float
    relative_degree: int | None


@dataclass(frozen=True)
class ReferenceModelSpec:
    """R_m(s) = w^n / (s + w)^n, w = 2 pi bandwidth_hz (the 2DOF target response).

    ``decimation`` R > 1: the 2DOF's filters run at fs / R, the learning's rate, their outputs
    interpolated to the full rate (:mod:`codegen.design.lowrate_twodof`)."""

    bandwidth_hz: float
    order: int
    decimation: int = 1


@dataclass(frozen=True)
class ReductionSpec:
    """Order reduction of a robust feedback block (:mod:`codegen.design.reduce`).

    ``order``: ``"auto"`` (the lowest order whose error, seen through the closed loops, stays
    within ``tolerance``), ``"full"`` (no reduction), or a number of stable states to keep.
    ``feedforward_tolerance``: the 2DOF feed-forward's reduction (under ``"auto"`` or a number;
    none under ``"full"``) may change the reference response by at most this much per unit of
    reference.
    """

    order: Union[str, int] = "auto"
    tolerance: float = 0.1
    feedforward_tolerance: float = 0.02


@dataclass(frozen=True)
class RobustLoopSpec:
    feedback: GainSpec
    observer: GainSpec
    q_filter: QFilterSpec | None
    reference_model: ReferenceModelSpec | None
    anti_windup: float
    reduction: ReductionSpec = ReductionSpec()
    #: design on the plant's modes at or below this frequency (modal plants; None: the whole plant)
    design_model_max_hz: float | None = None


@dataclass(frozen=True)
class RobustnessSpec:
    """Checks of thesis Eq. 8-13 and the margin floors of the robust design."""

    ks_scale: tuple[float, float]
    ks_points: int
    dominant_mode_hz: float | None   #: None: the VCM's lowest-frequency complex pole pair
    epsilon: float
    gain_margin_db: float
    phase_margin_deg: float
    #: what ``ks_scale`` scales: "spring" (the dominant mode's spring constant), "gain" (the whole
    #: VCM gain: force constant / mass), "auto" (gain for a rigid body, else spring)
    perturb: str = "auto"


@dataclass(frozen=True)
class RobustSpec:
    """The VCM gets the coprime design (DOB + 2DOF); the PZT either the coprime
    design too, a lead compensator tuned on the dual loop with the robust
    VCM (``PidLoopSpec``, the baseline's rule), or a low-pass tuned there
    (``LagLoopSpec``, a flat actuator's)."""

    vcm: RobustLoopSpec
    pzt: Union[RobustLoopSpec, PidLoopSpec, LagLoopSpec]
    robustness: RobustnessSpec

    def loop(self, actuator: str):
        return self.vcm if actuator == "vcm" else self.pzt


class ZpetcMethod(enum.Enum):
    """How a path's closed loop is inverted (Tomizuka 1987 and its two usual rivals)."""

    ZPETC = "zpetc"            #: zero phase: G C = |B_u|^2 / B_u(1)^2 (thesis Eq. 19-28)
    NPZ_IGNORE = "npz_ignore"  #: the unacceptable zeros ignored: G C = B_u(z^-1) / B_u(1)
    ZMETC = "zmetc"            #: zero magnitude error: G C an all-pass of unit gain


@dataclass(frozen=True)
class ZpetcSpec:
    """The ZPET feed-forward fed by a one-revolution memory (thesis ch. 3, §5.2).

    ``memory_cutoff_hz`` is the -3 dB frequency of the learning filter Q
    (zero phase, maximally flat), ``vcm_cutoff_hz`` that of the VCM's share F
    (the PZT takes 1 - F).  ``memory_limit`` clamps the memory, as a fraction
    of the ADC full scale.  Zeros of a path's closed loop on or outside the
    unit circle, or with ``|z| >= oscillatory_radius`` and ``|arg z| >=
    oscillatory_angle_deg``, are unacceptable (not inverted).  The memories
    learn nothing during the first ``learn_after_revolutions`` revolutions
    after reset (the loop's start-up transient is not periodic).
    ``vcm_model_order`` and ``pzt_model_order`` (0: the full closed loop)
    are the orders of the reduced models of the paths' closed loops that the
    ZPETC inverts.  With ``decimation`` R > 1 the learning (the filters, the
    inverses and the memories) runs at fs / R, on the closed loops as it sees
    them there (:mod:`codegen.design.lifting`), and its output is interpolated
    to the full rate; ``memory_cutoff_hz`` and ``vcm_cutoff_hz`` are then below
    fs / 4R, and a revolution is N / R memory slots.
    """

    method: ZpetcMethod
    learning_gain: float
    memory_cutoff_hz: float
    vcm_cutoff_hz: float
    memory_limit: float
    oscillatory_radius: float
    oscillatory_angle_deg: float
    ram_budget_bytes: int
    samples_per_revolution: int
    learn_after_revolutions: int = 0
    vcm_model_order: int = 0
    pzt_model_order: int = 0
    decimation: int = 1

    @property
    def learn_after_samples(self) -> int:
        """The memories' gate: samples after reset (or after a fault's hold-off) before they learn."""
        return self.learn_after_revolutions * self.samples_per_revolution

    @property
    def slots_per_revolution(self) -> int:
        """Memory slots per revolution: one per learning sample."""
        return self.samples_per_revolution // self.decimation

    def model_order(self, actuator: str) -> int:
        return self.vcm_model_order if actuator == "vcm" else self.pzt_model_order


@dataclass(frozen=True)
class NotchSpec:
    """A notch on a feedback path (:mod:`codegen.design.notch`): its centre, its gain there
    (dB, negative) and its -3 dB width."""

    freq_hz: float
    depth_db: float
    width_hz: float


#: ``notches = "auto"``: placed from the plant's lightly damped modes.
AUTO_NOTCHES = "auto"
#: A newcomer's notches (``controller.defaults``): none, each costing the ISR a section, or "auto" on
#: both paths when the design misses a floor without them (:func:`codegen.design.design`).
NOTCHES_IF_NEEDED = ('controller.notches: none, or "auto" on both paths if the loops miss their floors '
                     'without them')


@dataclass(frozen=True)
class ControllerSpec:
    """``type`` selects the controller emitted as C; the PID baseline is always
    designed too (it is the comparison of ``verify``).  ``zpetc`` adds the
    repetitive ZPET feed-forward on top of either."""

    type: ControllerType
    pid: PidSpec
    robust: RobustSpec | None
    zpetc: ZpetcSpec | None = None
    #: per actuator: the notches of its feedback (every design's), or ``AUTO_NOTCHES``
    notches: PerActuator[tuple[NotchSpec, ...] | str] = PerActuator((), ())
    #: the dual loop's target crossover, from which absent tables are derived
    bandwidth_hz: float | None = None
    #: what was derived from it, and how (``servogen design`` prints them)
    defaults: tuple[str, ...] = ()


@dataclass(frozen=True)
class FixedPointSpec:
    """Word lengths and rounding of the emitted arithmetic (see README, contract)."""

    coef_bits: int
    state_bits: int
    acc_bits: int
    rounding: Rounding
    output_saturation: bool
    headroom_bits: int


@dataclass(frozen=True)
class TargetSpec:
    """The drive MCU, for ``servogen pil``: its clock and the ISR's share of it."""

    mcu_clock_mhz: float   # instructions per second = clock (the PIL's stand-in for cycles)
    cpu_budget: float      # the most of one sample period the worst-case servo_step may take


@dataclass(frozen=True)
class SupervisorSpec:
    """The ISR's focus-loss supervisor (``[supervisor]``; README "The supervisor").

    The ADC error code at a rail for ``enter_s`` (the loop is blind: the
    error beyond the range reads as the rail) puts the ISR in *recovery*: both
    DAC codes 0 (the actuators released to their rest; the VCM's the brake's
    with ``brake_gain``) and the feedback state zeroed; it returns to servo once ``|error|`` has stayed within
    ``exit_fraction`` of the ADC full scale for ``exit_s``, from zero state
    (bumpless: the release and the first servo output are both near 0).  The
    memories learn only after their gate's count of healthy samples in a
    row, and not before ``learn_holdoff_s`` after a recovery (the capture
    transient is not a disturbance to learn).  A sample is healthy when
    ``|error|`` is within the *learning window*: ``learn_error_fraction`` of
    the ADC range until ``learn_window_revolutions`` revolutions have been
    seen, then ``learn_window_ratio`` times the smallest peak ``|error|`` of
    the last that many revolutions (not below ``learn_floor_fraction``, not
    above ``learn_error_fraction``): a converged memory leaves a small
    residual, and a shock far above it is not learned.  A memory whose
    learning stays held off by the window for ``learn_forget_revolutions``
    revolutions in a row (each of them saw an error beyond it, outside
    recovery) is *forgotten*: it writes 0 for two revolutions and learns again
    from empty.  A memory that learned a fault replays it, and the error it
    replays keeps its own learning frozen: without this it never recovers
    (README "The supervisor").  0: never forgotten.  With ``hold_integrators`` an
    integrator of a feedback block does not integrate at a call that follows one whose DAC
    code of its actuator was at a rail (conditional integration, README "Anti-windup"): the
    saturated loop's integrators see that the command was not applied.
    """

    enabled: bool = True
    #: "release" (recovery as above), "none" (never: the learning gate and the status only), or None:
    #: "release" unless the VCM is a rigid body (nothing brings a released rigid body back to rest)
    recovery: str | None = None
    enter_s: float = 1e-3
    exit_s: float = 1e-3
    exit_fraction: float = 0.25
    learn_error_fraction: float = 0.25
    learn_holdoff_s: float = 0.1
    learn_window_ratio: int = 4
    learn_window_revolutions: int = 3
    learn_floor_fraction: float = 0.0005
    learn_forget_revolutions: int = 8
    hold_integrators: bool = True
    #: The recovery's brake (README "The brake"): in recovery the VCM code is
    #: ``clamp(brake_gain * (e[n] - e[n-1]), +-brake_limit_fraction of the DAC range)``, 0 when either
    #: error code is at an ADC rail; 0: the VCM code 0, as the PZT's
    brake_gain: int = 0
    brake_limit_fraction: float = 0.5
    #: The shock compensation (README "The shock compensation"): once a fault that clipped the ADC is
    #: over, the VCM feedback's integrators are changed twice by gains on the error's free response, so
    #: that the loop's slow modes do not ring out after it (codegen.shock)
    shock_compensation: bool = False


# --------------------------------------------------------------------------- production sweep
@dataclass(frozen=True)
class Spread:
    """One physical parameter's unit-to-unit spread, as a factor on its nominal value: ``"uniform"``
    on [lo, hi], ``"normal"`` (mean, sigma) truncated to [lo, hi], or ``"fixed"`` (always 1)."""

    kind: str = "fixed"
    lo: float = 1.0
    hi: float = 1.0
    mean: float = 1.0
    sigma: float = 0.0

    @property
    def varies(self) -> bool:
        return self.kind != "fixed"


@dataclass(frozen=True)
class ActuatorSpread:
    """``[sweep.vcm]`` / ``[sweep.pzt]``: ``spring`` scales the dominant mode's spring constant (for a
    rigid body: its gain, force constant / mass); ``freq`` and ``damping`` every mode's, each mode
    its own draw; ``gain`` the whole actuator gain (codegen.sweep.variants)."""

    spring: Spread = Spread()
    freq: Spread = Spread()
    damping: Spread = Spread()
    gain: Spread = Spread()


def _uniform(half_width: float) -> Spread:
    return Spread("uniform", 1.0 - half_width, 1.0 + half_width)


#: The default spread (issue 15): spring constant +-20 % (the VCM's), every mode's frequency +-5 %
#: and damping +-30 %, each actuator's gain +-10 %.
DEFAULT_VCM_SPREAD = ActuatorSpread(spring=_uniform(0.2), freq=_uniform(0.05), damping=_uniform(0.3),
                                    gain=_uniform(0.1))
DEFAULT_PZT_SPREAD = ActuatorSpread(freq=_uniform(0.05), damping=_uniform(0.3), gain=_uniform(0.1))


#: The most variants one sweep draws (``[sweep] variants``, ``--variants``).
MAX_VARIANTS = 10_000_000


@dataclass(frozen=True)
class SweepSpec:
    """``[sweep]``: a production line's spread of drives, run against the generated ISR
    (``servogen sweep``; README "Production sweep").  ``targets`` are upper bounds on scenario
    figures (``"scenario.metric"``) every variant must meet; ``yield_floor`` the fraction of
    variants meeting everything below which the sweep exits 1."""

    variants: int = 200
    seed: int = 0
    method: str = "lhs"                  #: "lhs" (Latin hypercube) or "random"
    scenarios: tuple[str, ...] = ("step", "sudden_disturbance", "periodic_disturbance")
    vcm: ActuatorSpread = DEFAULT_VCM_SPREAD
    pzt: ActuatorSpread = DEFAULT_PZT_SPREAD
    sensor_gain: Spread = Spread()
    delays: tuple[int, ...] = ()         #: computation delays drawn among, equally likely (): the drive's
    targets: tuple[tuple[str, float], ...] = ()
    yield_floor: float = 0.0
    batch: int = 16                      #: variants per task (and per batched C loop)
    #: the wrap check: the ISR built with counting UBSan handlers, stepped plant by plant
    #: (``<scenario>.overflows`` per variant); false: the lane-parallel loop, faster, no such column
    wrap_check: bool = True


# --------------------------------------------------------------------------- verification
@dataclass(frozen=True)
class SignalSpec:
    """One additive component of a scenario signal, amplitudes in channel units."""

    channel: Channel
    shape: Shape
    amplitudes: tuple[float, ...]   #: one value, or one per harmonic
    at_s: float = 0.0
    until_s: float | None = None
    base_hz: float = 0.0
    phases_deg: tuple[float, ...] = ()
    seed: int = 0
    bandwidth_hz: float | None = None


@dataclass(frozen=True)
class ScenarioSpec:
    """A verification scenario.  ``compare`` names float comparison controllers
    run in the same closed loop (``pid``, ``robust``, ``feedback``, where the
    design has them); the fixed-point ISR's metrics are then reported under
    ``label`` beside theirs.  ``fault``: a fault scenario (the spot thrown out
    of the sensor's range, an actuator driven beyond its DAC), where even the
    fine actuator may sit on its rail; elsewhere that is a design error."""

    name: str
    duration_s: float
    signals: tuple[SignalSpec, ...]
    metrics: tuple[str, ...]
    compare: tuple[str, ...] = ()
    label: str = "proposed"
    fault: bool = False


# --------------------------------------------------------------------------- the drive
@dataclass(frozen=True)
class PlantVariation:
    """How one plant differs in a robustness case: every mode's frequency and damping scaled
    (its stiffness: the residue ``g w^2`` kept, so the DC gain moves by ``1 / freq_scale^2``,
    unless ``keep_dc_gain``), and the whole gain scaled."""

    freq_scale: float = 1.0
    damping_scale: float = 1.0
    gain_scale: float = 1.0
    keep_dc_gain: bool = False


@dataclass(frozen=True)
class RobustnessCase:
    """A named plant case of ``[robustness] cases`` (a temperature, a production corner): the
    designed controller must keep every loop stable with its margin floors on it."""

    name: str
    vcm: PlantVariation
    pzt: PlantVariation


@dataclass(frozen=True)
class DriveSpec:
    name: str
    sample_rate_hz: float
    computation_delay: int
    spindle_rpm: float
    adc: AdcSpec
    dac: PerActuator[DacSpec]
    plants: PerActuator[PlantSpec]
    controller: ControllerSpec
    fixed_point: FixedPointSpec
    prefix: str
    scenarios: tuple[ScenarioSpec, ...]
    target: TargetSpec = TargetSpec(mcu_clock_mhz=168.0, cpu_budget=0.25)
    cases: tuple[RobustnessCase, ...] = ()
    supervisor: SupervisorSpec = SupervisorSpec()
    sweep: SweepSpec = SweepSpec()

    @property
    def sample_time_s(self) -> float:
        return 1.0 / self.sample_rate_hz

    @property
    def spindle_hz(self) -> float:
        return self.spindle_rpm / 60.0

    @property
    def samples_per_revolution(self) -> float:
        return self.sample_rate_hz / self.spindle_hz
