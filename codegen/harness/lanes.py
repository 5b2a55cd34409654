"""The generated ISR, rewritten for the host to step ``SG_LANES`` independent servos in lock step.

Host-only, never built for the MCU, and derived mechanically from the generated ``<prefix>.c`` /
``<prefix>.h`` (the C the MCU runs), so it cannot drift from it: every state member gets a last
dimension of ``SG_LANES`` (structure of arrays), every statement of ``<prefix>_step`` runs in a loop
over the lanes, and gcc vectorises those loops (the arithmetic is the runtime's, integer and exact,
so vectorised it is the same integers).  What stays one value for all lanes is what the ISR advances
unconditionally from reset, and so is the same in every lane stepped from ``<prefix>_init``: the
multirate phase, the ring buffers' slots and the revolution counter (a scalar member whose every
assignment is ``s->x = sg_ring_next(s->x, N)``).  The phase ``switch`` and every ``if`` on those
stays outside the lane loops; an ``if`` on a lane's state goes inside them.  A helper function the
generated file defines before ``<prefix>_init`` on one servo's state (the shock compensation's,
``static ... void f(<prefix>_state_t *s, ...)``) is rewritten to one lane's, ``f(s, l, ...)``, and
its calls in the step with it.

The rewrite accepts the statement forms ``templates/servo.c.j2`` emits and raises
:class:`LanesUnsupported` on anything else, in which case the harness keeps the scalar batch.  That
the result equals the scalar ISR bit for bit is a test (``tests/test_lanes.py``), as is the batched
loop that uses it (``sg_closed_loop_batch`` on lanes vs the single-plant loop).
"""
from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["LANES", "LanesUnsupported", "lanes_sources"]

#: Servos stepped together: 32 was the fastest of 8, 16, 32 and 64 in a one-off perf measurement here
#: of the ISR alone (78, 48, 43 and 48 cycles a servo-call).
LANES = 32

_MEMBER = re.compile(r"^\s+(int64_t|int32_t|int16_t|uint16_t|uint32_t)\s+(\w+)((?:\[\d+\])*);")
_TOKEN = re.compile(r"(s->\w+|in->\w+|out->\w+|\b[A-Za-z_]\w*\b)")
_LOCAL = re.compile(r"^const int32_t (\w+) = (.*);$")
_WINDOW = re.compile(r"^const int32_t \*(const )?(\w+) = (&s->\w+\[s->\w+\]);$")
_REWINDOW = re.compile(r"^(\w+) = (&s->\w+\[s->\w+\]);$")
_RING = re.compile(r"^s->(\w+) = sg_ring_next\(s->(\w+), [^;]*\);$")
#: The one statement form of a lane's code: an assignment (of the accumulator, a member, an output
#: field or a block's scalar local, perhaps declared there).
_ASSIGNMENT = re.compile(r"^(?:int32_t |int64_t )?(?:acc|s->\w+(?:\[[^\]]*\])*|out->\w+|[a-z_]\w*) = [^;]+;$")
_KEYWORDS = re.compile(r"^(?:do|while|for|goto|return|else)\b")
#: A helper on one servo's state, defined before ``<prefix>_init``: its name, and its body's braces
_HELPER = re.compile(r"^static (\w+ )?void (\w+)\((\w+)_state_t \*s, ([^)]*)\)\n\{\n", re.M)


class LanesUnsupported(ValueError):
    """The generated ISR holds a form the lane rewrite does not know (the scalar batch is used)."""


@dataclass(frozen=True)
class _Member:
    ctype: str
    name: str
    dims: str           #: "[3]" or "" (a scalar)


def _members(header: str, prefix: str) -> list[_Member]:
    start = header.find("typedef struct {\n    int")
    body = header[start:header.index(f"}} {prefix}_state_t;", start)]
    members = []
    for line in body.splitlines()[1:]:
        m = _MEMBER.match(line)
        if m is None:
            if line.strip():
                raise LanesUnsupported(f"state member line {line.strip()!r}")
            continue
        members.append(_Member(m.group(1), m.group(2), m.group(3)))
    return members


def _strip_comments(text: str) -> str:
    return re.sub(r"/\*.*?\*/", "", text, flags=re.S)


def _statements(body: str) -> list[str]:
    """The step's body as statements: one per line, a statement split over lines joined."""
    out, pending = [], ""
    for raw in _strip_comments(body).splitlines():
        line = raw.strip()
        if not line:
            continue
        pending = f"{pending} {line}" if pending else line
        if pending.endswith((";", "{", "}", ":")):
            out.append(pending)
            pending = ""
    if pending:
        raise LanesUnsupported(f"unterminated statement {pending!r}")
    return out


def _closing(text: str, start: int, pair: str = "[]") -> int:
    """Index just past the bracket (``pair``: its opening and closing characters) that closes the one at
    ``start``."""
    depth = 0
    for i in range(start, len(text)):
        depth += {pair[0]: 1, pair[1]: -1}.get(text[i], 0)
        if depth == 0:
            return i + 1
    raise LanesUnsupported(f"unbalanced {pair} in {text[start:start + 60]!r}")


class _Rewriter:
    def __init__(self, members: list[_Member], uniform: set[str], locals_: set[str]):
        self.members = {m.name: m for m in members}
        self.uniform = uniform
        self.locals = locals_
        self.windows: set[str] = set()

    def expr(self, text: str) -> str:
        """``text`` for lane ``l``: per-lane members, windows and locals indexed, in/out by lane."""
        out, i = [], 0
        while i < len(text):
            m = _TOKEN.search(text, i)
            if m is None:
                out.append(text[i:])
                break
            out.append(text[i:m.start()])
            tok, end = m.group(1), m.end()
            if tok.startswith(("in->", "out->")):
                side, field = tok.split("->")
                out.append(f"{side}[l].{field}")
            elif tok.startswith("s->"):
                name = tok[3:]
                if name not in self.members:
                    raise LanesUnsupported(f"unknown state member {name!r}")
                if name in self.uniform:
                    out.append(tok)
                elif self.members[name].dims:
                    if end >= len(text) or text[end] != "[":
                        raise LanesUnsupported(f"array member {name!r} used without an index")
                    close = _closing(text, end)
                    out.append(f"{tok}[{self.expr(text[end + 1:close - 1])}][l]")
                    end = close
                else:
                    out.append(f"{tok}[l]")
            elif tok in self.windows:
                close = _closing(text, end)
                out.append(f"{tok}[{self.expr(text[end + 1:close - 1])}][l]")
                end = close
            elif tok in self.locals and (m.start() < 1 or text[m.start() - 1] not in ".>"):
                out.append(f"{tok}[l]")
            else:
                out.append(tok)
            i = end
        return "".join(out)

    def is_uniform_condition(self, cond: str) -> bool:
        names = {t[3:] for t in re.findall(r"s->\w+", cond)}
        return (names <= self.uniform and not re.search(r"\b(in|out)->", cond)
                and not any(re.search(rf"\b{n}\b", cond) for n in self.locals))


def _uniform_members(members: list[_Member], statements: list[str]) -> set[str]:
    assigned: dict[str, bool] = {}
    for st in statements:
        for name in re.findall(r"s->(\w+)(?:\[[^=]*\])? =(?!=)", st):
            m = _RING.match(st)
            ring = m is not None and m.group(1) == name == m.group(2)
            assigned[name] = assigned.get(name, True) and ring
    return {m.name for m in members if not m.dims and assigned.get(m.name) is True}


def _step_body(source: str, prefix: str) -> tuple[str, str]:
    """(what precedes ``<prefix>_init``: includes, version check, tables; the step's body)."""
    head = source[:source.index(f"void {prefix}_init(")]
    open_brace = source.index("\n{\n", source.index(f"void {prefix}_step("))
    return head, source[open_brace + 3:source.rindex("\n}")]


def _lane_loop(lines: list[str], indent: str) -> list[str]:
    inner = indent + "    "
    out = [f"{indent}for (l = 0u; l < SG_LANES; ++l) {{"]
    if any(re.search(r"\bacc\b", ln) for ln in lines):
        out.append(f"{inner}int64_t acc;")
    out += [inner + ln for ln in lines]
    out.append(f"{indent}}}")
    return out


def _rewrite_helpers(head: str, prefix: str, members: list[_Member], uniform: set[str]) -> tuple[str, set[str]]:
    """``head`` with each helper on one servo's state rewritten to one lane's (module doc), and the
    helpers' names.  Its locals stay scalars (it runs for one lane); its members are indexed by ``l``."""
    rw = _Rewriter(members, uniform, set())
    names: set[str] = set()
    while (m := next((x for x in _HELPER.finditer(head) if x.group(3) == prefix and x.group(2) not in names), None)):
        close = _closing(head, m.end() - 2, "{}")
        body = _strip_comments(head[m.end():close - 1])
        lines = [rw.expr(line) for line in body.split("\n")]
        signature = (f"static {m.group(1) or ''}void {m.group(2)}({prefix}_lanes_state_t *restrict s, unsigned l, "
                     f"{m.group(4)})\n{{\n")
        head = head[:m.start()] + signature + "\n".join(lines) + "\n}" + head[close:]
        names.add(m.group(2))
    return head, names


def _helper_call(st: str, helpers: set[str], rw: "_Rewriter") -> str | None:
    """A statement calling a helper, ``f(s, args);``, for lane ``l``: ``f(s, l, args);`` (None: not one)."""
    m = re.match(r"^(\w+)\(s, (.*)\);$", st)
    if m is None or m.group(1) not in helpers:
        return None
    return f"{m.group(1)}(s, l, {rw.expr(m.group(2))});"


def _rewrite_step(members: list[_Member], statements: list[str], uniform: set[str],
                  helpers: set[str] = frozenset()) -> list[str]:
    locals_ = {m.group(1) for st in statements if (m := _LOCAL.match(st))}
    rw = _Rewriter(members, uniform, locals_)
    out: list[str] = [f"    int32_t {name}[SG_LANES];" for name in sorted(locals_)]
    out.append("    unsigned l;")
    pending: list[str] = []
    depth = 1                                  # brace depth of the emitted code (1: the function's)
    lane_block: list[str] | None = None        # statements of an if on a lane's state, being gathered
    lane_depth = 0

    def flush():
        nonlocal pending
        if pending:
            out.extend(_lane_loop(pending, "    " * depth))
            pending = []

    for st in statements:
        if lane_block is not None:             # inside an if on a lane's own state: all of it per lane
            lane_depth += st.count("{") - st.count("}")
            if _helper_call(st, helpers, rw) is None and not (st == "}" or st.startswith("if (") and st.endswith("{")):
                _check_assignment(st)
                if (m := re.match(r"^s->(\w+) =", st)) and m.group(1) in uniform:
                    raise LanesUnsupported(f"{st!r}: a lane's own condition moves a member kept one for all lanes")
            lane_block.append(st)
            if lane_depth == 0:
                pending.extend(_indent_block([_helper_call(x, helpers, rw) or rw.expr(x) for x in lane_block]))
                lane_block = None
            continue
        if st == "int64_t acc;":
            continue
        if (m := _WINDOW.match(st)):
            flush()
            rw.windows.add(m.group(2))
            const = "const " if m.group(1) else ""     # (ISO C99 has no pointer to const array)
            out.append(f"{'    ' * depth}int32_t (*{const}{m.group(2)})[SG_LANES] = {m.group(3)};")
            continue
        if (m := _REWINDOW.match(st)) and m.group(1) in rw.windows:
            flush()
            out.append(f"{'    ' * depth}{st}")
            continue
        if (m := _RING.match(st)) and m.group(1) in uniform:
            flush()
            out.append(f"{'    ' * depth}{st}")
            continue
        if st.startswith(("switch (", "case ", "default:")) or st in ("break;", "}"):
            flush()
            if st == "}":
                depth -= 1
            out.append(f"{'    ' * depth}{st}")
            if st.endswith("{"):
                depth += 1
            continue
        if st.startswith("if (") and st.endswith("{"):
            cond = st[len("if ("):st.rindex(")")]
            if rw.is_uniform_condition(cond):
                flush()
                out.append(f"{'    ' * depth}{st}")
                depth += 1
            else:
                lane_block, lane_depth = [st], 1
            continue
        if st.endswith(("{", "}")) and not st.endswith(";"):
            raise LanesUnsupported(f"control statement {st!r}")
        if (m := _LOCAL.match(st)):
            pending.append(f"{m.group(1)}[l] = {rw.expr(m.group(2))};")
            continue
        if st.startswith("const ") or re.match(r"^(int64_t|int32_t|unsigned)\b", st) and depth == 1:
            raise LanesUnsupported(f"declaration {st!r}")
        _check_assignment(st)
        pending.append(rw.expr(st))
    flush()
    if depth != 1 or lane_block is not None:
        raise LanesUnsupported("unbalanced braces in the step")
    return out


def _check_assignment(st: str) -> None:
    if _KEYWORDS.match(st) or not _ASSIGNMENT.match(st):
        raise LanesUnsupported(f"statement {st!r}")


def _indent_block(lines: list[str]) -> list[str]:
    out, depth = [], 0
    for ln in lines:
        if ln.startswith("}"):
            depth -= 1
        out.append("    " * depth + ln)
        if ln.endswith("{"):
            depth += 1
    return out


def lanes_sources(generated: dict[str, str], prefix: str) -> dict[str, str]:
    """``{"<prefix>_lanes.h": ..., "<prefix>_lanes.c": ...}``: the lane-parallel ISR (module doc).

    Raises :class:`LanesUnsupported` when the generated ISR holds a form this rewrite does not know.
    """
    header, source = generated[f"{prefix}.h"], generated[f"{prefix}.c"]
    members = _members(header, prefix)
    head, body = _step_body(source, prefix)
    statements = _statements(body)
    uniform = _uniform_members(members, statements)
    head, helpers = _rewrite_helpers(head, prefix, members, uniform)
    step = _rewrite_step(members, statements, uniform, helpers)
    guard = f"{prefix.upper()}_LANES_H"
    fields = [f"    {m.ctype} {m.name}{m.dims}{'' if m.name in uniform else '[SG_LANES]'};" for m in members]
    lanes_h = "\n".join([
        f"/* {prefix}_lanes.h - derived by servogen from {prefix}.c for the host (codegen/harness/lanes.py). */",
        f"#ifndef {guard}", f"#define {guard}", "", f'#include "{prefix}.h"', "",
        f"#define SG_LANES {LANES}u", "",
        "/* SG_LANES servo states, member by member: lane l of x is x[...][l]. */",
        "typedef struct {", *fields, f"}} {prefix}_lanes_state_t;", "",
        f"void {prefix}_lanes_init({prefix}_lanes_state_t *s);",
        f"/* One sample of every lane: in[l] and out[l] are lane l's (as {prefix}_step's *in, *out). */",
        f"void {prefix}_lanes_step({prefix}_lanes_state_t *restrict s, const {prefix}_in_t *restrict in,",
        f"                         {prefix}_out_t *restrict out);", "", f"#endif /* {guard} */", ""])
    head = head.replace(f'#include "{prefix}.h"', f'#include "{prefix}_lanes.h"')
    lanes_c = "\n".join([
        head.rstrip("\n"), "",
        f"void {prefix}_lanes_init({prefix}_lanes_state_t *s)", "{",
        "    unsigned char *b = (unsigned char *)s;", "    unsigned char *const end = b + sizeof *s;",
        "    while (b < end) {", "        *b++ = 0u;", "    }", "}", "",
        f"void {prefix}_lanes_step({prefix}_lanes_state_t *restrict s, const {prefix}_in_t *restrict in,",
        f"                         {prefix}_out_t *restrict out)", "{", *step, "}", ""])
    return {f"{prefix}_lanes.h": lanes_h, f"{prefix}_lanes.c": lanes_c}
