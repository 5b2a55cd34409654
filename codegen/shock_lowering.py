"""Stage 6, the shock compensation's part: its members, its function and its call (codegen.shock
states the rule; both Python models follow it there).  Called by :func:`codegen.lower.lower`.

The compensation is one function, kept out of line (``<PREFIX>_NOINLINE``), called at the end of a
low-rate period's last call when it is armed, the ADC clipped or the error is beyond its arming bound.  Inlined, its 64-bit sums took
registers from the whole ISR: every call cost 10 to 30 instructions more, its work or not (measured
with ``servogen pil`` on the shipped drive while this was built).  Its tap is the newest slot of the
tap signal's ring, which the ISR has written by then, so no value of the call is kept live for it."""
from __future__ import annotations

from typing import TYPE_CHECKING

from .cformat import c32
from .errors import ConfigError
from .shock import ShockCompensation

if TYPE_CHECKING:
    from .lower import History

__all__ = ["members", "function_c", "call_c"]


def members(comp: ShockCompensation | None) -> list[tuple[str, str, int, str, str, str]]:
    """The compensation's state members, as :func:`codegen.lower._state_layout` rows."""
    if comp is None:
        return []
    return [("iv_z", "int64_t", len(comp.gains), "", "the shock compensation's accumulators (one per change and "
             "integrator)", "shock"),
            ("iv_n", "int32_t", 0, "", f"the shock compensation: 0 idle, 1..{comp.taps} its window's next tap, "
             f"then the slots to its changes (codegen.shock)", "shock")]


def _tap_read(comp: ShockCompensation, histories: list[History]) -> str:
    ring = next((h for h in histories if h.signal == comp.tap_signal and h.ring and h.rate == 1), None)
    if ring is None or not ring.written_after:
        raise ConfigError("supervisor.shock_compensation", True,
                          f"needs a ring of {comp.tap_signal} written before the period's end (the one-revolution "
                          "learning's error history)")
    # the ring is written at pos and pos + depth, then pos steps: the newest is at pos + depth - 1
    return f"s->{ring.member}[s->{ring.position} + INT32_C({ring.depth - 1})]"


def function_c(comp: ShockCompensation | None, prefix: str, histories: list[History],
               rshift: str) -> tuple[str, ...]:
    """The gain table and the compensation's function (before ``<prefix>_step``)."""
    if comp is None:
        return ()
    macro = f"{prefix.upper()}_NOINLINE"
    rows = len(comp.gains)
    table = f"{prefix}_iv_g"
    lines = [
        "#if defined(__GNUC__)",
        f"#define {macro} __attribute__((noinline))",
        "#else",
        f"#define {macro}",
        "#endif",
        "",
        f"/* the shock compensation's gains (codegen.shock_design): row j * {len(comp.integrators)} + m changes "
        f"integrator m at change j */",
        f"static const int32_t {table}[{rows}][{comp.taps}] = {{",
        *(f"    {{ {', '.join(c32(v) for v in row)} }}," for row in comp.gains),
        "};",
        "",
        f"/* the shock compensation (README \"The shock compensation\", codegen.shock): at a period's last call "
        f"when armed or the error is beyond its bound */",
        f"static {macro} void {prefix}_shock({prefix}_state_t *s, uint32_t status)",
        "{",
        "    const int32_t iv = s->iv_n;",
        f"    if ((status & {comp.loud_bits:#04x}u) != 0u) {{   /* a DAC saturated, the ADC clipped, or recovery */",
        f"        s->iv_n = ((status & {comp.recovery_bit:#04x}u) != 0u) ? INT32_C(0) : INT32_C(1);",
        f"    }} else if (iv == 0) {{   /* |error| beyond {comp.arm_code}: armed */",
        "        s->iv_n = INT32_C(1);",
        "    } else if ((s->sv_rev_n & INT32_C(1)) == 0) {   /* a slot: every second period, never a revolution's end */",
        f"        if (iv <= INT32_C({comp.taps})) {{   /* a tap: |iv_z| <= {comp.z_bound}, proved */",
        f"            const int32_t x = {_tap_read(comp, histories)};   /* {comp.tap_signal}, this call's */",
    ]
    for r in range(rows):
        lines.append(f"            s->iv_z[{r}] = sg_mac(iv != INT32_C(1) ? s->iv_z[{r}] : INT64_C(0), "
                     f"{table}[{r}][iv - 1], x);")
    for j, f in enumerate(comp.fires):
        lines.append(f"        }} else if (iv == INT32_C({comp.taps + 1 + f})) {{   /* change {j + 1} of "
                     f"{len(comp.fires)} */")
        for m, name in enumerate(comp.integrators):
            r, k = comp.row(j, m), comp.clamps[m]
            z, s = f"s->iv_z[{r}]", comp.shifts[r]
            if s >= 0:
                change = f"sg_add(s->{name}, sg_sat64_pow2({rshift}({z}, {s}u), {k}u))"
            else:
                change = f"sg_add_shl(s->{name}, sg_sat64_pow2({z}, {k + s}u), {-s}u)"
            lines.append(f"            s->{name} = sg_sat64_pow2({change}, {k}u);")
            history = next((h for h in histories if h.signal == name), None)
            if history is not None:
                lines.append(f"            s->{history.member}[0] = s->{name};")
    lines += [
        "        }",
        f"        s->iv_n = (iv == INT32_C({comp.last})) ? INT32_C(0) : iv + INT32_C(1);",
        "    }",
        "}",
    ]
    return tuple(lines)


def call_c(comp: ShockCompensation | None, prefix: str) -> tuple[str, ...]:
    """The call, first in the period's last call's block (the counters' updates)."""
    if comp is None:
        return ()
    # an error at an ADC rail is beyond the arming bound too (|e| >= 2^(bits-1) - 1 > arm_code), so the
    # size alone decides both (one compare less on every period's last call: the worst call is one)
    assert comp.arm_code < comp.rail_size, "the arming bound must be below the ADC's rails"
    return (f"if (s->iv_n != 0 || sv_size > {c32(comp.arm_code)}) {{   /* the shock compensation: armed, or "
            "the error beyond its bound (a clip among them) */",
            f"    {prefix}_shock(s, out->status);",
            "}")
