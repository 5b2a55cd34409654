"""Cross-compile the generated ISR, the runtime and the test image for a Cortex-M4.

The image is the generated ``<prefix>.c``, the hand-written runtime header and
``firmware/targets/cortex-m4/`` (vector table and reset handler, linker script,
and the PIL ``main``).  The flags are the issue's: ``-mcpu=cortex-m4 -mthumb
-O2 -mfloat-abi=soft -ffreestanding``, with the project's strict warnings as
errors, no C library (``-nostdlib``; libgcc only).
"""
from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from elftools.common.exceptions import ELFError
from elftools.elf.elffile import ELFFile

from ..errors import ConfigError, ToolchainError
from ..harness.build import STRICT_FLAGS
from ..resources import data_dir, runtime_dir

__all__ = ["CPU_FLAGS", "INSTALL_HINT", "CrossImage", "cross_compiler", "build_image", "image_from_elf",
           "image_sizes"]

CPU_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-O2", "-mfloat-abi=soft", "-ffreestanding")
# No libc: keep gcc from turning the state-clearing loops into memset calls.
# -g adds the DWARF line table the PIL's profile reads; it changes no instruction.
_IMAGE_FLAGS = ("-fno-tree-loop-distribute-patterns", "-ffunction-sections", "-fdata-sections", "-g")
INSTALL_HINT = "apt-get install gcc-arm-none-eabi"
#: The image's objects that only the emulator uses (firmware/targets/cortex-m4/pil_main.c).
PIL_OBJECTS = ("sg_pil_in", "sg_pil_out", "sg_pil_halt")


@dataclass(frozen=True)
class CrossImage:
    """A linked test image and what it occupies on the MCU."""

    elf: Path
    compiler: str        # e.g. "arm-none-eabi-gcc 12.2.1"
    flags: tuple[str, ...]
    flash_bytes: int     # vector table, code, constants and .data's initial values
    ram_bytes: int       # .data + .bss (the servo state, its input and output)
    stack_reserve_bytes: int


def targets_dir() -> Path:
    return data_dir("firmware/targets/cortex-m4")


def cross_compiler() -> str:
    """The cross compiler's command (``$SERVOGEN_ARM_CC`` or arm-none-eabi-gcc), or exit 2 with the install command."""
    cc = os.environ.get("SERVOGEN_ARM_CC", "arm-none-eabi-gcc")
    if shutil.which(cc) is None:
        raise ToolchainError(f"the Cortex-M cross compiler '{cc}' is not installed; install it with: {INSTALL_HINT} "
                             "(or run `make cross` as root)")
    return cc


def _version(cc: str) -> str:
    out = subprocess.run([cc, "-dumpversion"], capture_output=True, text=True).stdout.strip()
    return f"{Path(cc).name} {out}"


def build_image(files: dict[str, str], prefix: str, out_dir: Path) -> CrossImage:
    """Write the generated files and link ``out_dir/<prefix>.elf``."""
    cc = cross_compiler()
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (out_dir / name).write_text(text, encoding="utf-8")
    here = targets_dir()
    elf = out_dir / f"{prefix}.elf"
    flags = (*STRICT_FLAGS, *CPU_FLAGS, *_IMAGE_FLAGS)
    cmd = [cc, *flags, f"-I{out_dir}", f"-I{runtime_dir()}", f"-DSG_PREFIX={prefix}", f'-DSG_HEADER="{prefix}.h"',
           str(here / "startup.c"), str(here / "pil_main.c"), str(out_dir / f"{prefix}.c"),
           "-nostdlib", "-T", str(here / "link.ld"), "-Wl,--gc-sections",
           # what only the emulator (or a board's interrupt handler) calls must survive --gc-sections
           *(f"-Wl,--undefined={name}" for name in (f"{prefix}_step", *PIL_OBJECTS)),
           "-lgcc", "-o", str(elf)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        first = (proc.stderr.strip().splitlines() or ["(no message)"])[0]
        raise ToolchainError(f"{Path(cc).name} rejected the Cortex-M4 image: {first}")
    flash, ram, stack = image_sizes(elf)
    return CrossImage(elf, _version(cc), flags, flash, ram, stack)


def image_sizes(elf: Path) -> tuple[int, int, int]:
    """(flash, RAM, stack reserve) in bytes, from the ELF's allocated sections."""
    flash = ram = 0
    stack = 0
    try:
        fh = open(elf, "rb")
        f = ELFFile(fh)
    except (OSError, ValueError, ELFError) as exc:
        raise ConfigError("--elf", str(elf), f"cannot be read as an ELF file ({exc})") from None
    with fh:
        for sec in f.iter_sections():
            if not sec["sh_flags"] & 0x2 or sec["sh_size"] == 0:   # SHF_ALLOC
                continue
            size = sec["sh_size"]
            if sec.name == ".bss":
                ram += size
            elif sec.name == ".data":
                ram += size
                flash += size
            else:
                flash += size
        symtab = f.get_section_by_name(".symtab")
        if symtab is not None:
            found = symtab.get_symbol_by_name("_stack_reserve")
            if found:
                stack = int(found[0]["st_value"])
    return flash, ram, stack


def image_from_elf(elf: Path) -> CrossImage:
    """An image built elsewhere (``pil --elf``): its sizes, and its compiler from ``.comment`` when kept."""
    flash, ram, stack = image_sizes(elf)
    compiler = "unknown"
    try:
        with open(elf, "rb") as fh:
            comment = ELFFile(fh).get_section_by_name(".comment")
            if comment is not None:
                compiler = comment.data().split(b"\0")[0].decode("ascii", "replace").strip() or compiler
    except (OSError, ValueError):
        pass
    return CrossImage(Path(elf), compiler, (), flash, ram, stack)
