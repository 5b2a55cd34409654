"""``servogen pil``: the cross-compiled ISR on an emulated Cortex-M4, against the host build.

For every verify scenario the host closed loop (fixed-point ISR compiled for
the host, float64 plants) records the ISR's inputs and outputs.  The image
built by :mod:`.cross` is then run in :class:`.emulator.CortexM4`:
``<prefix>_init`` once per scenario, then ``<prefix>_step`` once per recorded
sample, and every output is compared with the host's, bit for bit; so is the
whole state after the last sample (the two ABIs lay the struct out alike: all
members are int32/int64, naturally aligned, little-endian).

Instructions stand in for cycles: a Cortex-M4 retires most of the ISR's
instructions (MOV, ADD, LDR, SMLAL, shifts) in one cycle, a load in two and a
taken branch in two to four, so the true cycle count is somewhat higher;
``cpu_load`` is the worst call's instructions over the cycles of one sample
period, ``max * fs / (mhz * 1e6)``.  The interrupt entry and exit (12 + 10
cycles on an M4 without FPU state) are not included.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from ..harness.build import BuiltHarness
from ..harness.loop import replay_final_state, run_closed_loop
from ..pipeline import Build
from ..verify.scenarios import sample
from .cross import CrossImage
from .emulator import CortexM4
from .profile import LineProfile

__all__ = ["MIN_SAMPLES", "PilScenario", "PilReport", "pil"]

#: The fewest samples a run emulates (the issue's floor); more when the scenarios are longer.
MIN_SAMPLES = 10_000


@dataclass(frozen=True)
class PilScenario:
    name: str
    samples: int
    mismatches: int
    first_mismatch: int | None
    state_equal: bool
    instructions_mean: float
    instructions_max: int


@dataclass(frozen=True)
class PilReport:
    compiler: str
    fs_hz: float
    image: CrossImage
    scenarios: tuple[PilScenario, ...]
    init_instructions: int
    mhz: float
    budget: float
    profile: dict[str, float]         #: mean instructions per call charged to each op (profile.py)
    labels: dict[str, str]            #: each op's label ("second-order DF-I section 3 of 9", ...)
    coefficients: dict[str, int]      #: each op's products per call
    rates: dict[str, int] | None = None   #: each op's rate divisor (a low-rate op runs every rate-th call)

    @property
    def samples(self) -> int:
        return sum(s.samples for s in self.scenarios)

    @property
    def mismatches(self) -> int:
        return sum(s.mismatches for s in self.scenarios) + sum(not s.state_equal for s in self.scenarios)

    @property
    def instructions_max(self) -> int:
        return max(s.instructions_max for s in self.scenarios)

    @property
    def instructions_mean(self) -> float:
        return sum(s.instructions_mean * s.samples for s in self.scenarios) / self.samples

    @property
    def cpu_fraction(self) -> float:
        return self.instructions_max * self.fs_hz / (self.mhz * 1e6)

    @property
    def passed(self) -> bool:
        return self.mismatches == 0 and self.cpu_fraction <= self.budget

    def per_kind(self) -> dict[str, dict]:
        """Instructions per call by kind of op (the label without its numbering), e.g. per second-order section."""
        kinds: dict[str, list[float]] = {}
        for op, n in self.profile.items():
            kinds.setdefault(_kind(self.labels.get(op, op)), []).append(n)
        return {k: {"ops": len(v), "instructions_per_op": round(sum(v) / len(v), 1), "instructions": round(sum(v), 1)}
                for k, v in sorted(kinds.items(), key=lambda kv: -sum(kv[1]))}

    @property
    def biquad_instructions(self) -> float | None:
        """Mean instructions of a full second-order DF-I section (5 products, with its rounding) each time
        it runs (a low-rate one's mean per call times its rate)."""
        rates = self.rates or {}
        full = [n * rates.get(op, 1) for op, n in self.profile.items()
                if self.labels.get(op, "").startswith("second-order DF-I section") and self.coefficients.get(op) == 5]
        return round(sum(full) / len(full), 1) if full else None

    def as_json(self) -> dict:
        return {
            "target": "cortex-m4", "compiler": self.compiler, "fs_hz": self.fs_hz, "samples": self.samples,
            "mismatches": self.mismatches,
            "isr_instructions": {"mean": round(self.instructions_mean, 1), "max": self.instructions_max},
            "init_instructions": self.init_instructions,
            "flash_bytes": self.image.flash_bytes, "ram_bytes": self.image.ram_bytes,
            "cpu_load": {"mhz": self.mhz, "fraction": self.cpu_fraction, "budget": self.budget},
            "passed": self.passed,
            "instructions_per_second_order_section": self.biquad_instructions,
            "profile_by_kind": self.per_kind(),
            "profile_by_op": {k: round(v, 1) for k, v in sorted(self.profile.items(), key=lambda kv: -kv[1])},
            "scenarios": [{"name": s.name, "samples": s.samples, "mismatches": s.mismatches,
                           "first_mismatch": s.first_mismatch, "state_equal": s.state_equal,
                           "isr_instructions": {"mean": round(s.instructions_mean, 1), "max": s.instructions_max}}
                          for s in self.scenarios],
        }


def _per_scenario(lengths: list[int], total: int | None) -> list[int]:
    """Samples to emulate from each scenario: all of them, or an even share of ``total`` (>= MIN_SAMPLES)."""
    if total is None:
        return lengths
    share = math.ceil(max(total, MIN_SAMPLES) / len(lengths))
    return [min(n, share) for n in lengths]


def pil(b: Build, harness: BuiltHarness, image: CrossImage, samples: int | None = None) -> PilReport:
    """Run every scenario's recorded inputs through the emulated image; see the module docstring.

    ``samples`` caps the total (shared evenly among the scenarios, never under
    :data:`MIN_SAMPLES`); None runs every recorded sample.
    """
    drive = b.drive
    records = []
    for scenario in drive.scenarios:
        rec = run_closed_loop(harness, drive, b.plants.vcm, b.plants.pzt, sample(scenario, drive.sample_rate_hz))
        records.append((scenario.name, rec))
    counts = _per_scenario([len(r.isr_in) for _, r in records], samples)
    op_names = {op.name for op in b.program.ops + b.program.carries}
    c_name = f"{drive.prefix}.c"
    try:
        lines = LineProfile(image.elf, c_name, b.files[c_name], op_names)
    except ValueError:   # an --elf image without -g: no profile, the counts stand
        lines = None
    cpu = CortexM4(image.elf, drive.prefix, profile=lines)
    # The members' bytes; the struct's tail padding (to 8 bytes) holds whatever the copies left there.
    member_bytes = max(m.offset + m.bytes for m in b.program.state_members)
    results = []
    init_instructions = 0
    for (name, rec), n in zip(records, counts):
        init_instructions = cpu.init()
        inputs = np.ascontiguousarray(rec.isr_in[:n], dtype=np.int16)
        outputs = np.empty((n, 2), dtype=np.int16)
        used = np.empty(n, dtype=np.int64)
        for k, (error, reference) in enumerate(inputs.tolist()):
            vcm, pzt, used[k] = cpu.step(error, reference)
            outputs[k] = vcm, pzt
        bad = np.flatnonzero(np.any(outputs != rec.isr_out[:n], axis=1))
        results.append(PilScenario(name, n, int(bad.size), int(bad[0]) if bad.size else None,
                                   cpu.state_bytes()[:member_bytes] == replay_final_state(harness, inputs)[:member_bytes],
                                   float(used.mean()), int(used.max())))
    calls = sum(r.samples for r in results)
    return PilReport(compiler=image.compiler, fs_hz=drive.sample_rate_hz, image=image, scenarios=tuple(results),
                     init_instructions=init_instructions, mhz=drive.target.mcu_clock_mhz,
                     budget=drive.target.cpu_budget,
                     profile={op: n / calls for op, n in cpu.charged.items()},
                     labels={op.name: op.label for op in b.fixed.ops},
                     coefficients={op.name: len(op.terms) for op in b.program.ops},
                     rates={op.name: op.rate for op in b.program.ops})


def _kind(label: str) -> str:
    """'second-order DF-I section 3 of 9' -> 'second-order DF-I section'."""
    label = label.split(",")[0]
    label = re.sub(r" \(\d+ (samples|slots)\b.*$", "", label)
    return re.sub(r" \d+ of \d+$", "", label)

