"""Stage 6, a low-rate signal's read (README contract item 8): its C statements and its knot.

A low-rate memory's read at the full rate is the linear interpolation between its slots ``a`` (newer)
and ``b``: ``b + (q + 1) step`` at the call ``q`` calls after the memory's write, and ``a`` at the
period's last call, its *knot*, where ``step = round_shift(C a - C b, S)`` is made for the next period
(``codegen.fixedpoint.quantize.interp_shape``; the integer model, ``codegen.intmodel._interp``).
A low-rate section's read is the same interpolation between its two newest computations, with its
knot at the section's own call (``q = 0``), right after it computes: the value there is
``b + step``.  Its C adds the step before it stores (``<read>_v`` holds this call's value, set to
``b`` at the knot), so the value it stores at the period's last call is ``b + R step``, within the
proved bound, where the memory's order (store the value plus the step) would store one step beyond.  The C
keeps the next value and the step in the state (``<read>_v``, ``<read>_dv``) and at every call loads
the value and stores it plus the step: a load, an add and a store, where a table row per phase cost
two products and a 64-bit rounding (``servogen pil``, the shipped drive: 553 -> 519 worst case).
Called by :func:`codegen.lower.lower`; every literal is prepared here, the templates only place the
lines.
"""
from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

from .cformat import c32

if TYPE_CHECKING:
    from .lower import IsrOp

__all__ = ["interp_read", "interp_knot", "interp_members"]


def interp_read(op, rate: int, rshift: str, section: bool = False) -> tuple[str, tuple[str, ...]]:
    """The read's documentation line and its statements (a FixedOp of kind INTERP); ``section``: it
    reads a low-rate section, not a memory."""
    what, last = (("the section's two newest computations a, b", "b + step at its own call")
                  if section else ("the memory's slots a (newer), b", "a at the period's last"))
    line = (f"  {what}: b + (q + 1) step at the call q calls after its write, "
            f"{last} (n = {op.knot} (mod {rate})), where step = {rshift}(C a - C b, "
            f"{op.shift}), C = {op.coefs[0]} ~ 2^{op.shift} / {rate}, is made "
            + ("there" if section else "for the next period"))
    if section:
        statements = (f"const int32_t {op.name} = s->{op.name}_v + s->{op.name}_dv;   /* |{op.name}| <= "
                      f"{op.bound}: proved */",
                      f"s->{op.name}_v = {op.name};")
    else:
        statements = (f"const int32_t {op.name} = s->{op.name}_v;",
                      f"s->{op.name}_v = {op.name} + s->{op.name}_dv;   /* the next call's, "
                      f"|{op.name}_v| <= {op.bound}: proved */")
    return line, statements


def interp_members(interps, rate: int) -> list[tuple]:
    """The state rows (member, ctype, depth, signal, comment, role) of each read's next value and step."""
    rows = []
    for op in interps:
        if op.terms[0].delay == 0:     # a low-rate section's read (codegen.fixedpoint.quantize.interp_shape)
            rows.append((f"{op.name}_v", "int32_t", 0, op.name, f"{op.name} at this call (b at its knot)",
                         "interp_last"))
        else:
            rows.append((f"{op.name}_v", "int32_t", 0, op.name, f"{op.name} at the next call (its value plus "
                         "its step)", "interp_value"))
        rows.append((f"{op.name}_dv", "int32_t", 0, op.name, f"{op.name}'s step this period, made at calls "
                     f"n = {op.knot} (mod {rate})", "interp_step"))
    return rows


def interp_knot(op: IsrOp, rate: int, rshift: str, operand, section: bool = False) -> IsrOp:
    """An interpolation's knot (README contract item 8).

    A memory's: at the period's last call before its write, the value is the newer slot ``a``
    exactly, and the next period's step is made from the slot after it (one computation newer, then
    ``a``) and ``a``: the memory's ring, written only at its phase, holds them from its last write on.
    A section's (``section``): at its own call, after it computes, the step is made from its newest
    computation ``a`` and the one before, ``b``, and ``<read>_v`` is ``b``: the read, after it, adds
    the step."""
    newer, older = op.terms
    signal = newer.signal
    name = f"{op.name}_knot"
    if section:
        a, b = operand(signal, newer.delay), operand(signal, older.delay)
        doc = (f"{name}: {op.name}'s step for this period, from the older of its two slots (block {op.block})",
               f"  computed at calls n = {op.knot} (mod {rate}), right after {signal} computes")
        statements = (f"acc = sg_mac(0, {c32(newer.coef)}, {a});   /* {signal}, its newest computation */",
                      f"acc = sg_mac(acc, {c32(older.coef)}, {b});   /* {signal}, the one before */",
                      f"s->{op.name}_dv = (int32_t){rshift}(acc, {op.shift}u);",
                      f"s->{op.name}_v = {b};")
    else:
        after = operand(signal, newer.delay - rate)
        now = operand(signal, newer.delay)
        doc = (f"{name}: {op.name} at its knot, and its step for the next period (block {op.block})",
               f"  computed at calls n = {op.knot} (mod {rate}); {signal}'s ring is written only at its phase: "
               "it holds both slots from its last write on")
        statements = (f"acc = sg_mac(0, {c32(newer.coef)}, {after});   /* {signal}, the next period's newer slot */",
                      f"acc = sg_mac(acc, {c32(older.coef)}, {now});   /* {signal}, its older slot (this period's newer) */",
                      f"s->{op.name}_dv = (int32_t){rshift}(acc, {op.shift}u);",
                      f"s->{op.name}_v = {now};")
    return replace(op, name=name, kind="knot", rate=rate, phase=op.knot, terms=(), doc=doc,
                   statements_c=statements, history_update=(), follow_c=())
