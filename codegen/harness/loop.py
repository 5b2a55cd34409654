"""Whole scenarios in C: the closed loop, replay, and the plant alone.

One call per scenario runs every sample inside the extension; Python only
hands over arrays.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..plant import ConditionedPlant
from ..spec import DriveSpec
from .build import BuiltHarness

__all__ = ["LoopRecord", "ScenarioSignals", "LoopVariant", "BatchRecords", "run_closed_loop",
           "run_closed_loop_batch",
           "run_closed_loop_float", "replay", "replay_states",
           "replay_status", "reset_state",
           "run_plant"]


@dataclass(frozen=True)
class ScenarioSignals:
    """The five channels of a scenario, float64 arrays of equal length."""

    target_m: np.ndarray
    command_m: np.ndarray
    vcm_input: np.ndarray
    pzt_input: np.ndarray
    sensor_m: np.ndarray

    @property
    def n(self) -> int:
        return len(self.target_m)


@dataclass(frozen=True)
class LoopRecord:
    isr_in: np.ndarray      #: int16 [n, 2] error, reference codes
    isr_out: np.ndarray     #: int16 [n, 2] vcm, pzt codes
    position_m: np.ndarray
    error_m: np.ndarray
    status: np.ndarray | None = None    #: uint16 [n] out.status of each call (batched loops only)
    #: signed overflows the ISR committed (batched loops in a harness built with ``overflow_check``)
    overflows: int | None = None


@dataclass(frozen=True)
class LoopVariant:
    """One plant pair of a batched closed loop, with its own sensor gain and computation delay."""

    vcm: ConditionedPlant
    pzt: ConditionedPlant
    sensor_gain: float = 1.0
    delay: int | None = None        #: None: the drive's


def _fill_plant(ffi, struct, plant: ConditionedPlant, keep: list) -> None:
    arrays = [np.ascontiguousarray(m, dtype=np.float64).ravel() for m in (plant.ad, plant.bd, plant.cd)]
    keep.extend(arrays)
    struct.n = plant.ad.shape[0]
    struct.a, struct.b, struct.c = (ffi.cast("const double *", ffi.from_buffer(a)) for a in arrays)
    struct.d = float(plant.dd[0, 0])


class _Plant:
    """Keeps the arrays alive as long as the C struct points at them."""

    def __init__(self, ffi, plant: ConditionedPlant):
        self.arrays: list = []
        self.struct = ffi.new("sg_plant_t *")
        _fill_plant(ffi, self.struct, plant, self.arrays)


def _ptr(ffi, ctype: str, arr: np.ndarray):
    return ffi.cast(ctype, ffi.from_buffer(arr))


class _Buffers:
    def __init__(self, n: int):
        self.isr_in = np.zeros((n, 2), dtype=np.int16)
        self.isr_out = np.zeros((n, 2), dtype=np.int16)
        self.pos = np.zeros(n)
        self.err = np.zeros(n)

    def pointers(self, ffi):
        return (_ptr(ffi, "int16_t *", self.isr_in), _ptr(ffi, "int16_t *", self.isr_out),
                _ptr(ffi, "double *", self.pos), _ptr(ffi, "double *", self.err))

    def record(self) -> LoopRecord:
        return LoopRecord(isr_in=self.isr_in, isr_out=self.isr_out, position_m=self.pos, error_m=self.err)


def _record(n: int) -> _Buffers:
    return _Buffers(n)


def _fill_converters(conv, drive: DriveSpec, sensor_gain: float = 1.0, delay: int | None = None) -> None:
    conv.adc_lsb_m = drive.adc.lsb_m
    conv.adc_bits = drive.adc.bits
    conv.dac_lsb_vcm = drive.dac.vcm.lsb
    conv.dac_lsb_pzt = drive.dac.pzt.lsb
    conv.delay = drive.computation_delay if delay is None else delay
    conv.sensor_gain = sensor_gain


def _converters(ffi, drive: DriveSpec):
    conv = ffi.new("sg_converters_t *")
    _fill_converters(conv, drive)
    return conv


def _signals(ffi, sig: ScenarioSignals):
    chans = [np.ascontiguousarray(x, dtype=np.float64) for x in
             (sig.target_m, sig.command_m, sig.vcm_input, sig.pzt_input, sig.sensor_m)]
    s = ffi.new("sg_signals_t *")
    s.n = sig.n
    s.target_m, s.command_m, s.vcm_input, s.pzt_input, s.sensor_m = (_ptr(ffi, "const double *", c) for c in chans)
    return s, chans


def run_closed_loop(h: BuiltHarness, drive: DriveSpec, vcm: ConditionedPlant, pzt: ConditionedPlant,
                    sig: ScenarioSignals) -> LoopRecord:
    """The closed loop with the compiled fixed-point ISR."""
    ffi, lib = h.ffi, h.lib
    pv, pp = _Plant(ffi, vcm), _Plant(ffi, pzt)
    conv = _converters(ffi, drive)
    s, chans = _signals(ffi, sig)
    out = _record(sig.n)
    rc = lib.sg_closed_loop(pv.struct, pp.struct, conv, s, *out.pointers(ffi))
    if rc != 0:
        raise ValueError("sg_closed_loop rejected its arguments (plant order or delay out of range)")
    del chans
    return out.record()


class BatchRecords:
    """Record arrays that :func:`run_closed_loop_batch` writes into, kept from one call to the next of
    the same shape.  Fresh arrays cost the kernel's zero-filling of their pages, about a fifth of a
    large batch's time (``servogen bench`` repeats one); a call's records are views of these arrays,
    so the next call that reuses them overwrites them."""

    def __init__(self) -> None:
        self._arrays: dict[tuple, dict[str, np.ndarray]] = {}

    def arrays(self, shape: tuple[int, int]) -> dict[str, np.ndarray]:
        if shape not in self._arrays:
            self._arrays[shape] = _record_arrays(shape)
        return self._arrays[shape]


def _record_arrays(shape: tuple[int, int]) -> dict[str, np.ndarray]:
    return {"isr_in": np.empty((*shape, 2), dtype=np.int16), "isr_out": np.empty((*shape, 2), dtype=np.int16),
            "position_m": np.empty(shape), "error_m": np.empty(shape), "status": np.empty(shape, dtype=np.uint16)}


def run_closed_loop_batch(h: BuiltHarness, drive: DriveSpec, variants: list[LoopVariant],
                          sig: ScenarioSignals, lanes: bool = True,
                          reuse: BatchRecords | None = None) -> list[LoopRecord]:
    """:func:`run_closed_loop` for each variant, all stepped in one C loop; bit for bit what each
    gives alone.  ``sg_closed_loop_lanes`` (the lane-parallel ISR, vectorised across plants) where
    the harness has it and ``lanes``, else ``sg_closed_loop_batch`` (one plant after another in each
    sample: the ISRs' latencies overlap).  The records are written into ``reuse``'s arrays if given
    (:class:`BatchRecords`), else into new ones."""
    make = reuse.arrays if reuse is not None else _record_arrays
    ffi, lib = h.ffi, h.lib
    count = len(variants)
    keep: list = []
    vcm, pzt = ffi.new("sg_plant_t[]", count), ffi.new("sg_plant_t[]", count)
    conv = ffi.new("sg_converters_t[]", count)
    for j, v in enumerate(variants):
        _fill_plant(ffi, vcm[j], v.vcm, keep)
        _fill_plant(ffi, pzt[j], v.pzt, keep)
        _fill_converters(conv[j], drive, v.sensor_gain, v.delay)
    s, chans = _signals(ffi, sig)
    n = sig.n
    if lanes and h.lanes:   # records sample-major (n x count): each plant's is a view of its column
        rc, arrays, _ = _batch_call(ffi, lib.sg_closed_loop_lanes, make((n, count)), count, vcm, pzt, conv, s)
        if rc == 0:
            return [LoopRecord(**{k: a[:, j] for k, a in arrays.items()}) for j in range(count)]
    rc, arrays, overflows = _batch_call(ffi, lib.sg_closed_loop_batch, make((count, n)), count, vcm, pzt, conv, s,
                                        overflow=True)
    if rc != 0:
        raise ValueError("sg_closed_loop_batch rejected its arguments (plant order or delay out of range)"
                         if rc == -1 else "sg_closed_loop_batch ran out of memory")
    del chans, keep
    return [LoopRecord(**{k: a[j] for k, a in arrays.items()},
                       overflows=int(overflows[j]) if h.overflow_checked else None) for j in range(count)]


def _batch_call(ffi, fn, arrays: dict, count: int, vcm, pzt, conv, s, overflow: bool = False):
    """(return code, the record arrays it wrote, overflow counts or None) of one batched C loop."""
    pointers = (_ptr(ffi, "int16_t *", arrays["isr_in"]), _ptr(ffi, "int16_t *", arrays["isr_out"]),
                _ptr(ffi, "double *", arrays["position_m"]), _ptr(ffi, "double *", arrays["error_m"]),
                _ptr(ffi, "uint16_t *", arrays["status"]))
    if not overflow:
        return fn(count, vcm, pzt, conv, s, *pointers), arrays, None
    overflows = ffi.new("unsigned long[]", count)
    return fn(count, vcm, pzt, conv, s, *pointers, overflows), arrays, overflows


def run_closed_loop_float(h: BuiltHarness, drive: DriveSpec, vcm: ConditionedPlant, pzt: ConditionedPlant,
                          sig: ScenarioSignals, controller) -> LoopRecord:
    """The closed loop with a float64 comparison controller (a MIMO python-control
    state space: inputs error and reference in m, outputs vcm and pzt), with
    the same converters and delay as the ISR's loop."""
    ffi, lib = h.ffi, h.lib
    pv, pp = _Plant(ffi, vcm), _Plant(ffi, pzt)
    conv = _converters(ffi, drive)
    keep = [np.ascontiguousarray(np.asarray(m, dtype=np.float64)).ravel()
            for m in (controller.A, controller.B, controller.C, controller.D)]
    ctrl = ffi.new("sg_float_controller_t *")
    ctrl.n = controller.nstates
    ctrl.a, ctrl.b, ctrl.c, ctrl.d = (_ptr(ffi, "const double *", x) for x in keep)
    s, chans = _signals(ffi, sig)
    out = _record(sig.n)
    rc = lib.sg_closed_loop_float(pv.struct, pp.struct, conv, s, ctrl, drive.dac.vcm.bits, drive.dac.pzt.bits,
                                  *out.pointers(ffi))
    if rc != 0:
        raise ValueError("sg_closed_loop_float rejected its arguments (too many states)")
    del keep, chans
    return out.record()


def replay(h: BuiltHarness, isr_in: np.ndarray) -> np.ndarray:
    """The compiled ISR over recorded inputs, open loop, from reset."""
    ffi = h.ffi
    data = np.ascontiguousarray(isr_in, dtype=np.int16)
    out = np.zeros_like(data)
    h.lib.sg_replay(len(data), _ptr(ffi, "const int16_t *", data), _ptr(ffi, "int16_t *", out))
    return out


def replay_final_state(h: BuiltHarness, isr_in: np.ndarray) -> bytes:
    """The raw bytes of the C state struct after :func:`replay` of ``isr_in`` from reset."""
    ffi = h.ffi
    state = np.zeros(int(h.lib.sg_state_size()), dtype=np.uint8)
    h.lib.sg_state_init(_ptr(ffi, "unsigned char *", state))
    data = np.ascontiguousarray(isr_in, dtype=np.int16)
    out = np.zeros_like(data)
    h.lib.sg_replay_from(_ptr(ffi, "unsigned char *", state), len(data), _ptr(ffi, "const int16_t *", data),
                         _ptr(ffi, "int16_t *", out), ffi.NULL)
    return state.tobytes()


def replay_states(h: BuiltHarness, program, isr_in: np.ndarray, block: int = 8192):
    """:func:`replay`, a block of samples at a time, with the C state struct
    after every sample decoded by the program's layout
    (:class:`codegen.lower.StateMember`).

    Yields ``(start, outputs, {member: int64 array [len, max(depth, 1)]})``
    per block: a ring buffer makes the state a few kB, too much to keep for
    every sample of a long scenario at once.
    """
    ffi = h.ffi
    size = int(h.lib.sg_state_size())
    if size != program.state_bytes:
        raise ValueError(f"the compiled state struct has {size} bytes, the program's layout "
                         f"{program.state_bytes}: the layout is not what servogen assumes")
    members = [m for m in program.state_members if m.signal or m.role in ("counter", "phase", "supervisor", "shock")]
    dtype = np.dtype({"names": [m.member for m in members],
                      "formats": [(np.int64 if m.ctype == "int64_t" else np.int32, (max(m.depth, 1),))
                                  for m in members],
                      "offsets": [m.offset for m in members], "itemsize": size})
    state = np.zeros(size, dtype=np.uint8)
    h.lib.sg_state_init(_ptr(ffi, "unsigned char *", state))
    data = np.ascontiguousarray(isr_in, dtype=np.int16)
    for start in range(0, len(data), block):
        chunk = np.ascontiguousarray(data[start:start + block])
        out = np.zeros_like(chunk)
        raw = np.zeros(len(chunk) * size, dtype=np.uint8)
        h.lib.sg_replay_from(_ptr(ffi, "unsigned char *", state), len(chunk), _ptr(ffi, "const int16_t *", chunk),
                             _ptr(ffi, "int16_t *", out), _ptr(ffi, "unsigned char *", raw))
        rows = raw.view(dtype)
        yield start, out, {m.member: rows[m.member].astype(np.int64).reshape(len(chunk), -1) for m in members}


def replay_status(h: BuiltHarness, isr_in: np.ndarray) -> np.ndarray:
    """``out.status`` of every call of an open-loop replay from ``servo_init`` (uint16 [n])."""
    data = np.ascontiguousarray(isr_in, dtype=np.int16)
    status = np.zeros(len(data), dtype=np.uint16)
    h.lib.sg_replay_status(len(data), _ptr(h.ffi, "const int16_t *", data), _ptr(h.ffi, "uint16_t *", status))
    return status


def reset_state(h: BuiltHarness, state: bytes) -> bytes:
    """The generated ``<prefix>_reset`` applied to a state struct (its bytes)."""
    buf = np.frombuffer(bytearray(state), dtype=np.uint8).copy()
    h.lib.sg_state_reset(_ptr(h.ffi, "unsigned char *", buf))
    return buf.tobytes()


def run_plant(h: BuiltHarness, plant: ConditionedPlant, u: np.ndarray) -> np.ndarray:
    """The C reference plant alone, from rest."""
    ffi = h.ffi
    p = _Plant(ffi, plant)
    uu = np.ascontiguousarray(u, dtype=np.float64)
    y = np.zeros_like(uu)
    if h.lib.sg_plant_run(p.struct, len(uu), _ptr(ffi, "const double *", uu), _ptr(ffi, "double *", y)) != 0:
        raise ValueError("plant order out of range for the C harness")
    return y
