"""A Cortex-M4 in Unicorn (QEMU's CPU models), running the test image.

The image is loaded as a board would hold it: every PT_LOAD segment at its
*load* address (``.data``'s initial values in flash), then the reset handler
runs from the vector table (it copies ``.data``, zeroes ``.bss`` and calls
``main``) until ``main`` waits in ``sg_pil_idle``.  :meth:`call` then makes an
AAPCS call (arguments in r0-r3, the return address in lr) and stops when the
function returns into ``sg_pil_halt``.

Instructions are counted per translated basic block (one Python callback per
block, not per instruction): a block's count comes from its bytes, where a
Thumb-2 halfword whose top five bits are 0b11101, 0b11110 or 0b11111 starts a
32-bit instruction and every other halfword is a 16-bit one (ARM DDI 0403,
A5.1).  Instructions skipped inside an IT block are counted, as the core
spends a cycle on them.
"""
from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import unicorn
from elftools.elf.elffile import ELFFile
from unicorn import arm_const as arm

from ..errors import ConfigError

__all__ = ["FLASH", "RAM", "Symbols", "CortexM4", "thumb_lengths"]

FLASH = (0x08000000, 1 << 20)
RAM = (0x20000000, 128 << 10)
_PT_LOAD = "PT_LOAD"


def thumb_lengths(code: bytes) -> list[int]:
    """The byte length (2 or 4) of each Thumb-2 instruction in ``code``."""
    out = []
    i = 0
    while i + 1 < len(code):
        top = code[i + 1] >> 3   # little-endian: the high byte of the halfword
        n = 4 if top in (0b11101, 0b11110, 0b11111) else 2
        out.append(n)
        i += n
    return out



@dataclass(frozen=True)
class Symbols:
    """The addresses the PIL run needs, read from the ELF's symbol table."""

    init: int
    step: int
    state: int
    state_size: int
    inp: int
    out: int
    idle: int
    halt: int


def _symbols(elf: ELFFile, path: Path, prefix: str) -> Symbols:
    want = {"init": f"{prefix}_init", "step": f"{prefix}_step", "state": "sg_pil_state", "inp": "sg_pil_in",
            "out": "sg_pil_out", "idle": "sg_pil_idle", "halt": "sg_pil_halt"}
    table = elf.get_section_by_name(".symtab")
    found: dict[str, tuple[int, int]] = {}
    missing = []
    for key, name in want.items():
        sym = table.get_symbol_by_name(name) if table is not None else None
        if not sym:
            missing.append(name)
        else:
            found[key] = (int(sym[0]["st_value"]), int(sym[0]["st_size"]))
    if missing:
        raise ConfigError("--elf", str(path), f"lacks the symbols {', '.join(missing)} "
                          "(build it with `servogen cross`, which links firmware/targets/cortex-m4/pil_main.c)")
    return Symbols(init=found["init"][0] & ~1, step=found["step"][0] & ~1, state=found["state"][0],
                   state_size=found["state"][1], inp=found["inp"][0], out=found["out"][0],
                   idle=found["idle"][0] & ~1, halt=found["halt"][0] & ~1)


class CortexM4:
    """The test image on an emulated Cortex-M4; see the module docstring."""

    def __init__(self, elf_path: Path, prefix: str, profile=None):
        path = Path(elf_path)
        try:
            with open(path, "rb") as fh:
                elf = ELFFile(fh)
                if elf["e_machine"] != "EM_ARM" or elf.elfclass != 32:
                    raise ConfigError("--elf", str(path), f"is not a 32-bit ARM ELF (machine {elf['e_machine']})")
                self.symbols = _symbols(elf, path, prefix)
                # Loaded at the physical (load) address: .data's initial values sit in flash, as on a board.
                segments = [(s["p_paddr"], s.data()) for s in elf.iter_segments() if s["p_type"] == _PT_LOAD]
        except (OSError, ValueError) as exc:
            raise ConfigError("--elf", str(path), f"cannot be read as an ELF file ({exc})") from None
        uc = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB | unicorn.UC_MODE_MCLASS)
        uc.ctl_set_cpu_model(arm.UC_CPU_ARM_CORTEX_M4)
        for base, size in (FLASH, RAM):
            uc.mem_map(base, size)
        for addr, data in segments:
            if not _inside(addr, len(data)):
                raise ConfigError("--elf", str(path), f"has a segment at 0x{addr:08x} outside the "
                                  "Cortex-M4 map (flash 0x08000000, RAM 0x20000000)")
            if data:
                uc.mem_write(addr, data)
        self.uc = uc
        self.instructions = 0
        self._blocks: dict[tuple[int, int], int] = {}
        #: With a :class:`.profile.LineProfile`: instructions per op of the generated C, summed over calls.
        self.profile = profile
        self.charged: Counter = Counter()
        self._charges: dict[tuple[int, int], Counter] = {}
        self._counting = False   # charge the profile only inside step()
        uc.hook_add(unicorn.UC_HOOK_BLOCK, self._count)
        self._reset()

    def _count(self, uc, address: int, size: int, _user) -> None:
        key = (address, size)
        n = self._blocks.get(key)
        if n is None:
            lengths = thumb_lengths(bytes(uc.mem_read(address, size)))
            n = self._blocks[key] = len(lengths)
            if self.profile is not None:
                self._charges[key] = self.profile.block(address, lengths)
        self.instructions += n
        if self.profile is not None and self._counting:
            self.charged.update(self._charges[key])

    def _reset(self) -> None:
        sp, reset = struct.unpack("<II", bytes(self.uc.mem_read(FLASH[0], 8)))
        self._sp = sp
        self.uc.reg_write(arm.UC_ARM_REG_SP, sp)
        self.uc.emu_start(reset | 1, self.symbols.idle, count=50_000_000)
        if self.uc.reg_read(arm.UC_ARM_REG_PC) != self.symbols.idle:
            raise ConfigError("--elf", "image", "the reset handler did not reach main's idle loop")

    def call(self, function: int, *args: int) -> int:
        """Call ``function(args...)``; return the instructions it executed."""
        uc = self.uc
        for reg, value in zip((arm.UC_ARM_REG_R0, arm.UC_ARM_REG_R1, arm.UC_ARM_REG_R2, arm.UC_ARM_REG_R3), args):
            uc.reg_write(reg, value)
        uc.reg_write(arm.UC_ARM_REG_SP, self._sp)
        uc.reg_write(arm.UC_ARM_REG_LR, self.symbols.halt | 1)
        before = self.instructions
        uc.emu_start(function | 1, self.symbols.halt, count=100_000_000)
        return self.instructions - before

    def init(self) -> int:
        return self.call(self.symbols.init, self.symbols.state)

    def step(self, error: int, reference: int) -> tuple[int, int, int]:
        """One ``servo_step``: (vcm code, pzt code, instructions)."""
        s = self.symbols
        self.uc.mem_write(s.inp, struct.pack("<hh", error, reference))
        self._counting = True
        try:
            n = self.call(s.step, s.state, s.inp, s.out)
        finally:
            self._counting = False
        vcm, pzt = struct.unpack("<hh", bytes(self.uc.mem_read(s.out, 4)))
        return vcm, pzt, n

    def state_bytes(self) -> bytes:
        return bytes(self.uc.mem_read(self.symbols.state, self.symbols.state_size))


def _inside(addr: int, size: int) -> bool:
    return any(base <= addr and addr + size <= base + length for base, length in (FLASH, RAM))
