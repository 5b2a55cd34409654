"""Stage 3, last step: the repetitive ZPET feed-forward on top of a designed feedback (Eq. 53-55).

Signal flow it adds (``e`` is the signal the feedback read: ``error``, or the
2DOF's ``fb_error``; :mod:`codegen.design.learning` for the memory):

    ff_error  = Q Q' e                               (one FIR, zero phase once centred)
    vcm_zpetc = C_v F ff_error                       pzt_zpetc = C_m' R ff_error   (share FIR, then sections)
    vcm_memory = clamp(k vcm_zpetc + Q vcm_memory[a revolution back]), and the same for the PZT
    vcm_in    = e + vcm_memory_read                  pzt_in    = e + pzt_memory_read  (a revolution later)
    vcm      += C1v vcm_in                           pzt      += C1m pzt_in      (the feedback, unchanged)

With ``controller.zpetc.decimation`` R > 1, everything from ``ff_error`` to the
memories runs at fs / R (the blocks' ``fs_hz``) on the loops lifted to that
rate (:mod:`codegen.design.lifting`), and each memory's read is its linear
interpolation back to the full rate.

The feedback blocks, their margins and the robustness figures are those of
the design underneath: the feed-forward sits outside the loop (the memory
is read one revolution late), and the learning's own stability is the
convergence check of :mod:`codegen.design.learning`.
"""
from __future__ import annotations

import dataclasses

from ..spec import DriveSpec
from .blocks import Branch, DiscreteBlock
from ..lti import Zpk
from .learning import design_memories
from .lifting import lifted
from .model import Controller, Design
from .zpetc import PathLoop, closed_loops, invert_path

__all__ = ["add_zpetc"]


def add_zpetc(base: Design, drive: DriveSpec) -> Design:
    """``base`` with the ZPET feed-forward and its memories in the controller."""
    spec = drive.controller.zpetc
    assert spec is not None
    c = base.controller
    fb = {a: c.feedback(a) for a in ("vcm", "pzt")}
    source = fb["vcm"].input
    if fb["pzt"].input != source:
        raise AssertionError("the VCM and PZT feedback read different signals")
    paths = closed_loops((fb["vcm"], base.plants.vcm), (fb["pzt"], base.plants.pzt), drive.computation_delay)
    rate = spec.decimation
    fs = drive.sample_rate_hz / rate      # the learning's rate
    # The calls (mod R) at which each memory is written: apart, so no call computes both.
    phases = {"vcm": 0, "pzt": rate // 2 if rate >= 3 else 0}
    if rate > 1:     # the loops as the learning sees them at fs / R: interpolated in, subsampled out
        paths = {a: PathLoop(a, lifted(p.sys, rate, phase=phases[a]), p.dc_zeros) for a, p in paths.items()}
    inverses = {a: invert_path(a, paths[a], spec, allowed) for a, allowed in (("vcm", 0), ("pzt", 2))}
    memories, prefilter, shares, report = design_memories(spec, inverses["vcm"], inverses["pzt"], source,
                                                          fs, drive.adc.full_scale_m, drive.spindle_rpm, phases)

    error_fir = DiscreteBlock(name="ff_error", kind="fir", input=source, output="ff_error", fs_hz=fs,
                              branches=(Branch(Zpk.of([], [], 1.0, 1.0 / fs)),), clamp=0.0,
                              method=None, params={"taps": len(prefilter), "prefilter": "learning filter Q Q'"},
                              prefilter=tuple(float(v) for v in prefilter))
    zpetc_blocks = (error_fir,) + tuple(
        DiscreteBlock(name=f"{a}_zpetc", kind=spec.method.value, input="ff_error", output=f"{a}_zpetc",
                      fs_hz=fs, branches=(Branch(inv.causal),), clamp=0.0, method=None,
                      params=inv.as_json(), prefilter=tuple(float(v) for v in shares[a]))
        for a, inv in inverses.items())
    blocks: list[DiscreteBlock] = []
    for b in c.blocks:
        if b is fb["vcm"]:
            blocks.extend(zpetc_blocks)
        blocks.append(dataclasses.replace(b, input=f"{b.output}_in") if any(b is x for x in fb.values()) else b)
    sums = c.sums + (("ff_error", ()),) + tuple((f"{a}_zpetc", ()) for a in ("vcm", "pzt")) + \
        tuple((f"{a}_in", (source, f"{a}_memory_read")) for a in ("vcm", "pzt"))
    controller = Controller(tuple(blocks), sums, memories)
    comparisons = dict(base.comparisons)
    comparisons.setdefault("feedback", Controller(tuple(dataclasses.replace(b, input="error")
                                                        for b in fb.values())))
    report["paths"] = {a: inv.as_json() for a, inv in inverses.items()}
    return dataclasses.replace(base, controller=controller, comparisons=comparisons, zpetc=report)
