"""The generated C under every OpenBLAS kernel: the same bytes, or a failure (CI, ``make kernels``).

A BLAS kernel changes only the order of floating-point operations, so a
different CPU is reproduced on one machine by choosing OpenBLAS's kernel
(``OPENBLAS_CORETYPE``) and its thread count (``OPENBLAS_NUM_THREADS``), and
numpy's own dispatch reduced to a CPU without AVX2 and FMA
(``NPY_DISABLE_CPU_FEATURES``: numpy's complex arithmetic fuses with FMA there).  Each
combination generates the drive's C in a fresh process; every result must equal
the reference (``firmware/generated/`` for the shipped drive, else the first
kernel's) byte for byte.  A kernel the CPU cannot run (SkylakeX without
AVX-512 dies of an illegal instruction) is skipped with a printed line.

    python -m codegen.numerics.kernels [CONFIG] [--reference DIR] [--jobs N]

Exit 0 when every kernel that runs gives the same bytes, 1 otherwise, 2 for bad
input.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

__all__ = ["KERNELS", "THREADS", "main"]

#: The kernels of issue [1/4], item 3 (SkylakeX where the CPU runs it).
KERNELS = ("Prescott", "Nehalem", "Sandybridge", "Haswell", "Zen", "SkylakeX")

#: ``OPENBLAS_NUM_THREADS``: one, and unset (OpenBLAS's own choice: the machine's cores).
THREADS = ("1", None)

#: numpy's own CPU dispatch, reduced as on a CPU without AVX2 and FMA (``NPY_DISABLE_CPU_FEATURES``):
#: numpy's complex multiply, powers and transcendental functions take other code paths (its AVX2
#: complex multiply fuses with FMA), which BLAS kernels do not reproduce.  Run with the default kernel.
NUMPY_DISPATCH = ("X86_V3 X86_V4 AVX2 FMA3 AVX512F AVX512CD AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL AVX512_SPR",)

_PROBE = "import numpy as np; a = np.arange(256.0).reshape(16, 16); print(float((a @ a).sum()))"

_GENERATE = """
import sys
from codegen import config
from codegen.pipeline import build
b = build(config.load(sys.argv[1]))
for name, text in sorted(b.files.items()):
    open(sys.argv[2] + "/" + name, "w", encoding="utf-8").write(text)
"""


def _env(kernel: str | None, threads: str | None, disabled: str | None = None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OPENBLAS_", "NPY_"))}
    if kernel is not None:
        env["OPENBLAS_CORETYPE"] = kernel
    if threads is not None:
        env["OPENBLAS_NUM_THREADS"] = threads
    if disabled is not None:
        env["NPY_DISABLE_CPU_FEATURES"] = _supported(disabled)
    return env


def _supported(features: str) -> str:
    """The features of ``features`` that numpy dispatches to here (it refuses to disable others)."""
    try:                            # numpy 2 (its features grouped: X86_V3 ...), numpy 1 (AVX2, FMA3 ...)
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:
        from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    return " ".join(f for f in features.split() if f in __cpu_dispatch__ and __cpu_features__.get(f))


def _runs(kernel: str) -> bool:
    """Whether numpy can run on this kernel here (a kernel the CPU lacks the instructions for dies)."""
    proc = subprocess.run([sys.executable, "-c", _PROBE], env=_env(kernel, "1"), capture_output=True, text=True)
    return proc.returncode == 0


def _generate(config: str, kernel: str | None, threads: str | None, out: Path,
              disabled: str | None = None) -> tuple[dict[str, bytes], str]:
    out.mkdir(parents=True)
    proc = subprocess.run([sys.executable, "-c", _GENERATE, config, str(out)], env=_env(kernel, threads, disabled),
                          capture_output=True, text=True)
    if proc.returncode != 0:
        return {}, (proc.stderr.strip().splitlines() or ["failed"])[-1]
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}, ""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m codegen.numerics.kernels", description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", default=None, help="drive config (default: the shipped drive)")
    parser.add_argument("--reference", default=None,
                        help="directory holding the expected servo.c/servo.h (default: firmware/generated for "
                             "the shipped drive, else the first kernel's output)")
    parser.add_argument("--jobs", type=int, default=2, help="generations run at once (default 2)")
    args = parser.parse_args(argv)
    from ..resources import default_config
    config = str(Path(args.config) if args.config else default_config())
    if not Path(config).is_file():
        print(f"servogen: error: {config}: no such config file", file=sys.stderr)
        return 2
    reference: dict[str, bytes] | None = None
    ref_dir = Path(args.reference) if args.reference else None
    if ref_dir is None and args.config is None:
        ref_dir = Path(__file__).resolve().parents[2] / "firmware" / "generated"
    if ref_dir is not None:
        reference = {p.name: p.read_bytes() for p in sorted(ref_dir.glob("servo.[ch]"))}
        if not reference:
            print(f"servogen: error: --reference {ref_dir}: holds no servo.c or servo.h", file=sys.stderr)
            return 2
    kernels = []
    for k in KERNELS:
        if _runs(k):
            kernels.append(k)
        else:
            print(f"  {k:12s} skipped: numpy does not run on this kernel here (the CPU lacks its instructions)")
    cases: list[tuple[str | None, str | None, str | None]] = [(k, t, None) for k in kernels for t in THREADS]
    for disabled in NUMPY_DISPATCH:
        if _supported(disabled):
            cases.append((None, "1", disabled))
        else:
            print("  numpy dispatch skipped: this CPU has none of the features to disable")
    with tempfile.TemporaryDirectory(prefix="servogen-kernels-") as tmp:
        with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            results = list(pool.map(lambda case: _generate(config, case[0], case[1],
                                                           Path(tmp) / f"{case[0]}-{case[1] or 'auto'}-{bool(case[2])}",
                                                           case[2]), cases))
    failed = False
    for (kernel, threads, disabled), (files, error) in zip(cases, results):
        label = (f"{kernel:12s} threads {threads or 'auto':4s}" if disabled is None else
                 f"numpy without {_supported(disabled)}")
        if error:
            print(f"  {label} FAILED to generate: {error}")
            failed = True
            continue
        if reference is None:
            reference = files
        differing = sorted(name for name in set(reference) | set(files) if reference.get(name) != files.get(name))
        print(f"  {label} {'identical' if not differing else 'DIFFERS in ' + ', '.join(differing)}")
        failed |= bool(differing)
    print(f"servogen kernels: {config}: {len(cases)} generations on {len(kernels)} kernels and numpy's reduced "
          "dispatch, "
          f"{'FAIL: the generated C depends on the BLAS kernel' if failed else 'all byte-identical'}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
