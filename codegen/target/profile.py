"""Where the ISR's instructions go: each executed instruction charged to the op of the generated C it came from.

The image is built with ``-g`` (which changes no code), and the DWARF line
table maps every instruction address to a line.  Lines of ``<prefix>.c`` are
charged to the op whose block of statements (from its ``/* <name>: ...``
comment to the next op's) holds them; the statements after the last op (the
history shifts and ring writes) to ``histories``; the function's entry and
exit to ``entry/exit``.  Instructions of the inlined runtime primitives carry
lines of ``servogen_fixed.h``: the DWARF ``DW_TAG_inlined_subroutine`` entries
give the line of ``<prefix>.c`` they were called from, and that line's op is
charged.  gcc interleaves neighbouring ops when it schedules, so the split
between adjacent ops is approximate; the total is exact.
"""
from __future__ import annotations

import bisect
import re
from collections import Counter
from pathlib import Path

from elftools.elf.elffile import ELFFile

__all__ = ["LineProfile", "HISTORIES", "ENTRY"]

HISTORIES = "histories"
ENTRY = "entry/exit"
_OP_COMMENT = re.compile(r"^ {4}(?: {4})?/\* (\w+): ")   # low-rate ops sit in a switch, 8 deep


def _op_starts(c_text: str, op_names: set[str]) -> tuple[list[int], list[str], int, int]:
    """(first line of each op, its name, first line of the history updates, line of servo_step's '{')."""
    lines = c_text.splitlines()
    starts, names = [], []
    step_open = histories = 0
    for number, text in enumerate(lines, start=1):
        if text.startswith("void ") and "_step(" in text:
            step_open = number
        if not step_open:
            continue
        m = _OP_COMMENT.match(text)
        if m and m.group(1) in op_names and (not names or names[-1] != m.group(1)):
            starts.append(number)
            names.append(m.group(1))
        if text.startswith("    /* histories:"):
            histories = number
    return starts, names, histories, step_open


class LineProfile:
    """Maps instruction addresses of an ELF built with -g to the ops of its generated C file."""

    def __init__(self, elf: Path, c_name: str, c_text: str, op_names: set[str]):
        self._starts, self._names, self._histories, self._open = _op_starts(c_text, op_names)
        rows: list[tuple[int, bool, int]] = []   # (address, line is in c_name, line)
        calls: list[tuple[int, int, int]] = []   # (low, high, line of c_name) of each inlined primitive
        with open(elf, "rb") as fh:
            f = ELFFile(fh)
            if not f.has_dwarf_info():
                raise ValueError(f"{elf} has no DWARF line table (build it with -g)")
            dwarf = f.get_dwarf_info()
            for cu in dwarf.iter_CUs():
                lp = dwarf.line_program_for_CU(cu)
                if lp is None:
                    continue
                base = 0 if lp.header["version"] >= 5 else 1
                names = [Path(_text(e.name)).name for e in lp["file_entry"]]
                ours = {i + base for i, n in enumerate(names) if n == c_name}
                if not ours:
                    continue
                for entry in lp.get_entries():
                    st = entry.state
                    if st is None or st.end_sequence:
                        continue
                    rows.append((st.address, st.file in ours, st.line))
                ranges = dwarf.range_lists()
                for die in cu.iter_DIEs():
                    if die.tag != "DW_TAG_inlined_subroutine" or "DW_AT_call_file" not in die.attributes:
                        continue
                    if die.attributes["DW_AT_call_file"].value not in ours:
                        continue
                    line = die.attributes["DW_AT_call_line"].value
                    calls.extend((lo, hi, line) for lo, hi in _die_ranges(die, ranges, cu))
        rows.sort()
        calls.sort()
        self._addresses = [r[0] for r in rows]
        self._rows = rows
        self._calls = calls
        self._call_starts = [c[0] for c in calls]

    def _op_of_line(self, line: int) -> str:
        if self._histories and line >= self._histories:
            return HISTORIES
        i = bisect.bisect_right(self._starts, line) - 1
        return self._names[i] if i >= 0 else ENTRY

    def line_of(self, address: int) -> int | None:
        """The line of <prefix>.c an instruction belongs to (its call site, for an inlined primitive)."""
        # The call sites' ranges are disjoint (each inlined instance has its own pieces; the primitives'
        # own nested calls are in servogen_fixed.h and not kept), so the latest start is the only candidate.
        i = bisect.bisect_right(self._call_starts, address) - 1
        if i >= 0 and address < self._calls[i][1]:
            return self._calls[i][2]
        i = bisect.bisect_right(self._addresses, address) - 1
        if i >= 0 and self._rows[i][1]:
            return self._rows[i][2]
        return None

    def block(self, address: int, lengths: list[int]) -> Counter:
        """The ops charged for one executed block of instructions of the given byte lengths."""
        out: Counter = Counter()
        current = ENTRY
        at = address
        for n in lengths:
            line = self.line_of(at)
            if line is not None:
                current = self._op_of_line(line) if line > self._open else ENTRY
            out[current] += 1
            at += n
        return out


def _text(name) -> str:
    return name.decode() if isinstance(name, bytes) else name


def _die_ranges(die, ranges, cu) -> list[tuple[int, int]]:
    attrs = die.attributes
    if "DW_AT_low_pc" in attrs and "DW_AT_high_pc" in attrs:
        lo = attrs["DW_AT_low_pc"].value
        hi = attrs["DW_AT_high_pc"]
        return [(lo, hi.value if hi.form == "DW_FORM_addr" else lo + hi.value)]
    if "DW_AT_ranges" in attrs and ranges is not None:
        low = cu.get_top_DIE().attributes.get("DW_AT_low_pc")
        base = low.value if low is not None else 0
        out = []
        for r in ranges.get_range_list_at_offset(attrs["DW_AT_ranges"].value, cu=cu):
            if hasattr(r, "base_address"):        # a base-address entry: the later offsets are from it
                base = r.base_address
            elif r.is_absolute:
                out.append((r.begin_offset, r.end_offset))
            else:
                out.append((base + r.begin_offset, base + r.end_offset))
        return out
    return []
