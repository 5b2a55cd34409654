"""The lane-parallel host ISR (codegen/harness/lanes.py, firmware/host/closed_loop_lanes.c), issue 15.

Its promise: derived from the generated ISR by a rewrite, vectorised across plants, it gives every
plant's records bit for bit as the scalar batch and the single-plant loop do, whatever the ISR's
modes (recovery, the learning gate), delays, sensor gains and batch sizes; and an ISR the rewrite
does not know falls back to the scalar batch instead of running wrong.
"""
from __future__ import annotations

import re

import numpy as np
import pytest

from codegen.harness.build import build_harness
from codegen.harness.lanes import LANES, LanesUnsupported, lanes_sources
from codegen.harness.loop import LoopVariant, run_closed_loop, run_closed_loop_batch
from codegen.sweep.variants import draw, parameters, variant_plants
from codegen.verify.scenarios import sample

FIELDS = ("isr_in", "isr_out", "position_m", "error_m", "status")


def _variants(built, count: int, seed: int) -> list[LoopVariant]:
    drive = built.drive
    params = parameters(drive, built.plants)
    plants = [variant_plants(drive, built.plants, params, v) for v in draw(drive, params, count, seed)]
    loops = [LoopVariant(p.vcm, p.pzt) for p in plants]
    loops[1] = LoopVariant(loops[1].vcm, loops[1].pzt, 1.08)             # its own sensor gain
    loops[LANES + 2] = LoopVariant(loops[2].vcm, loops[2].pzt, 1.0, 2)    # a longer delay, second group
    return loops


@pytest.mark.parametrize("which", ["robust", "pid"])
def test_lanes_give_the_scalar_batch_bit_for_bit(request, which) -> None:
    """Two lane groups, the second one partly filled and with a lane of another delay: every record of
    every plant is the scalar batch's, over the scenarios that reach the supervisor's recovery and the
    learning gate (saturation, shock) and the learning itself (periodic)."""
    built = request.getfixturevalue("robust_built" if which == "robust" else "pid_built")
    harness = request.getfixturevalue("harness" if which == "robust" else "pid_harness")
    assert harness.lanes
    drive = built.drive
    loops = _variants(built, LANES + 5, 3)
    names = [s.name for s in drive.scenarios if s.name in ("saturation", "shock", "periodic_disturbance")]
    assert names
    for name in names:
        sig = sample(next(s for s in drive.scenarios if s.name == name), drive.sample_rate_hz)
        lanes = run_closed_loop_batch(harness, drive, loops, sig)
        scalar = run_closed_loop_batch(harness, drive, loops, sig, lanes=False)
        for j, (a, b) in enumerate(zip(lanes, scalar)):
            for field in FIELDS:
                assert np.array_equal(getattr(a, field), getattr(b, field)), (name, j, field)
        if name == "saturation":   # the recovery mode is reached, in some lanes at least
            assert any(np.any(rec.status & 0x10) for rec in lanes)
    alone = run_closed_loop(harness, drive, loops[LANES + 2].vcm, loops[LANES + 2].pzt,
                            sample(drive.scenarios[0], drive.sample_rate_hz))
    late = run_closed_loop_batch(harness, drive, loops, sample(drive.scenarios[0], drive.sample_rate_hz))[LANES + 2]
    assert not np.array_equal(alone.isr_out, late.isr_out)   # the delay of 2 is its own, not lane 0's


def test_what_is_one_value_for_all_lanes(built) -> None:
    """The phase, the ring buffers' slots and the revolution counter (advanced unconditionally from
    reset) are one value for all lanes; every other member, the supervisor's counter and the learning
    counter included, has a lane dimension."""
    h = lanes_sources(built.files, built.drive.prefix)["servo_lanes.h"]
    scalar = set(re.findall(r"^\s+int\w+ (\w+);", h, flags=re.M))
    assert {"phase", "sv_rev_n", "fb_error_p", "vcm_memory_p", "pzt_memory_p"} <= scalar
    assert re.search(r"int32_t learn_n\[SG_LANES\];", h) and re.search(r"int32_t sv_n\[SG_LANES\];", h)
    assert re.search(r"int32_t fb_error_r\[326\]\[SG_LANES\];", h)


def test_an_isr_the_rewrite_does_not_know_falls_back_to_the_scalar_batch(built, tmp_path) -> None:
    """A statement form the rewrite has no rule for is refused (never guessed), and the harness then
    runs the scalar batch, with the same records."""
    files = dict(built.files)
    prefix = built.drive.prefix
    step = files[f"{prefix}.c"].index(f"void {prefix}_step(")
    body = files[f"{prefix}.c"].index("\n{\n", step) + 3
    files[f"{prefix}.c"] = files[f"{prefix}.c"][:body] + "    do { } while (0);\n" + files[f"{prefix}.c"][body:]
    with pytest.raises(LanesUnsupported):
        lanes_sources(files, prefix)
    h = build_harness(files, prefix, tmp_path)
    assert not h.lanes
    drive = built.drive
    loops = [_variants(built, LANES + 3, 5)[j] for j in (0, 2, 3)]     # sensor gain 1, delay as designed
    sig = sample(drive.scenarios[0], drive.sample_rate_hz)
    for loop, rec in zip(loops, run_closed_loop_batch(h, drive, loops, sig)):
        alone = run_closed_loop(h, drive, loop.vcm, loop.pzt, sig)
        assert all(np.array_equal(getattr(rec, f), getattr(alone, f)) for f in FIELDS[:4])


def test_an_overflow_checked_harness_has_no_lanes(built, cache_dir) -> None:
    """The wrap check counts each plant's overflows, which a vectorised ISR could not tell apart."""
    assert not build_harness(built.files, built.drive.prefix, cache_dir, overflow_check=True).lanes


def test_a_rewrite_gcc_refuses_is_said_and_falls_back(built, tmp_path, monkeypatch, capsys) -> None:
    """Should the rewrite produce C that gcc refuses (a bug of lanes.py), the harness says so on
    stderr and keeps the scalar batch rather than failing the user's build."""
    import codegen.harness.build as build_module
    real = build_module.lanes_sources

    def broken(generated, prefix):
        out = real(generated, prefix)
        out[f"{prefix}_lanes.c"] += "\nint broken(void) { return undeclared; }\n"
        return out

    monkeypatch.setattr(build_module, "lanes_sources", broken)
    h = build_harness(built.files, built.drive.prefix, tmp_path)
    assert not h.lanes and h.lib.sg_lanes() == 0
    assert "the lane-parallel ISR did not compile" in capsys.readouterr().err
    drive = built.drive
    sig = sample(drive.scenarios[0], drive.sample_rate_hz)
    loop = LoopVariant(built.plants.vcm, built.plants.pzt)
    alone = run_closed_loop(h, drive, loop.vcm, loop.pzt, sig)
    assert np.array_equal(run_closed_loop_batch(h, drive, [loop, loop], sig)[1].isr_out, alone.isr_out)


def test_a_lane_condition_that_moves_a_shared_member_is_refused(built) -> None:
    """A ring slot or the phase advanced under a lane's own condition would no longer be one value
    for all lanes: the rewrite refuses it rather than step the lanes apart wrongly."""
    prefix = built.drive.prefix
    source = built.files[f"{prefix}.c"]
    marker = "    if (sv_mode != 0) {\n"
    assert marker in source
    moved = source.replace(marker, marker + "        s->phase = sg_ring_next(s->phase, INT32_C(10));\n", 1)
    with pytest.raises(LanesUnsupported, match="one for all lanes"):
        lanes_sources({**built.files, f"{prefix}.c": moved}, prefix)
