"""Stage 8: compile the generated ISR, the runtime and the float64 reference
plant into a CPython extension (cffi), cached by a hash of its content.

The project's C (generated ``<prefix>.c``, ``firmware/host/closed_loop.c``)
is compiled by gcc directly with the strict flags below, so no warning in it
can hide; cffi then compiles only its own wrapper, which links those objects.
The cache key covers every source byte, the flags, the compiler and the
Python/cffi versions, so a stale build is never reused.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from ..errors import ToolchainError
from ..resources import host_dir, runtime_dir
from .lanes import LanesUnsupported, lanes_sources

__all__ = ["STRICT_FLAGS", "BuiltHarness", "build_harness", "default_cache_dir", "compile_strict"]

STRICT_FLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Wconversion", "-pedantic", "-Werror")

#: The host build's optimisation (after STRICT_FLAGS' -O2, so it wins): -O3 lets gcc unroll and
#: vectorise the reference plants' fixed-order products, a third off the closed loop's time per
#: sample (``servogen bench``).  It changes no result: -std=c99 keeps floating-point contraction off
#: and gcc reassociates no floating-point sum without -ffast-math.
HOST_FLAGS = ("-O3",)

#: The lane-parallel ISR and loop (``closed_loop_lanes.c``, :mod:`codegen.harness.lanes`) are built for
#: the host's own vector unit: integer arithmetic vectorised is the same integers, and the plants'
#: floating point keeps its order and rounding (no contraction under -std=c99, no reassociation), so
#: the records do not depend on the instruction set (a test compares them with the scalar loop's).
#: What ``-march=native`` resolves to is part of the cache key.
LANES_FLAGS = ("-march=native",)

_CDEF = """
typedef struct { int n; const double *a; const double *b; const double *c; double d; } sg_plant_t;
typedef struct { long n; const double *target_m; const double *command_m; const double *vcm_input;
                 const double *pzt_input; const double *sensor_m; } sg_signals_t;
typedef struct { double adc_lsb_m; int adc_bits; double dac_lsb_vcm; double dac_lsb_pzt; int delay;
                 double sensor_gain; } sg_converters_t;
int sg_closed_loop(const sg_plant_t *vcm, const sg_plant_t *pzt, const sg_converters_t *conv,
                   const sg_signals_t *sig, int16_t *isr_in, int16_t *isr_out,
                   double *position_m, double *error_m);
int sg_closed_loop_batch(int count, const sg_plant_t *vcm, const sg_plant_t *pzt, const sg_converters_t *conv,
                         const sg_signals_t *sig, int16_t *isr_in, int16_t *isr_out, double *position_m,
                         double *error_m, uint16_t *status, unsigned long *overflows);
int sg_closed_loop_lanes(int count, const sg_plant_t *vcm, const sg_plant_t *pzt, const sg_converters_t *conv,
                         const sg_signals_t *sig, int16_t *isr_in, int16_t *isr_out, double *position_m,
                         double *error_m, uint16_t *status);
int sg_lanes(void);
typedef struct { int n; const double *a; const double *b; const double *c; const double *d; } sg_float_controller_t;
int sg_closed_loop_float(const sg_plant_t *vcm, const sg_plant_t *pzt, const sg_converters_t *conv,
                         const sg_signals_t *sig, const sg_float_controller_t *ctrl, int dac_bits_vcm,
                         int dac_bits_pzt, int16_t *isr_in, int16_t *isr_out, double *position_m,
                         double *error_m);
void sg_replay(long n, const int16_t *isr_in, int16_t *isr_out);
unsigned long sg_state_size(void);
void sg_state_init(unsigned char *state);
void sg_replay_from(unsigned char *state, long n, const int16_t *isr_in, int16_t *isr_out, unsigned char *states);
void sg_state_reset(unsigned char *state);
void sg_replay_status(long n, const int16_t *isr_in, uint16_t *status);
int sg_plant_run(const sg_plant_t *p, long n, const double *u, double *y);
"""

#: The ISR's extra flags in a harness built with ``overflow_check``: every signed overflow and
#: out-of-range shift calls a handler of ``firmware/host/overflow_count.c``, which counts it.
OVERFLOW_CHECK_FLAGS = ("-fsanitize=signed-integer-overflow,shift",)


@dataclass(frozen=True)
class BuiltHarness:
    """A loaded extension: ``lib`` (the C functions) and ``ffi``."""

    module: ModuleType
    directory: Path
    key: str
    overflow_checked: bool = False      #: the ISR counts its signed overflows (``sg_closed_loop_batch``)
    lanes: bool = False                 #: ``sg_closed_loop_lanes`` runs (else it returns -3)

    @property
    def lib(self):
        return self.module.lib

    @property
    def ffi(self):
        return self.module.ffi


def default_cache_dir() -> Path:
    """``$SERVOGEN_CACHE_DIR``, else ``$XDG_CACHE_HOME/servogen``, else ``~/.cache/servogen``."""
    env = os.environ.get("SERVOGEN_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "servogen"


def _compiler() -> str:
    cc = os.environ.get("CC", "gcc")
    if shutil.which(cc) is None:
        raise ToolchainError(f"the C compiler '{cc}' is not installed (apt-get install gcc)")
    return cc


def compile_strict(cc: str, source: Path, obj: Path, include: list[Path], defines: list[str],
                   extra: tuple[str, ...] = ()) -> None:
    """Compile one C file with the strict flags; raise with gcc's message on failure."""
    cmd = [cc, *STRICT_FLAGS, *extra, "-fPIC", *(f"-I{p}" for p in include), *defines,
           "-c", str(source), "-o", str(obj)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        first = (proc.stderr.strip().splitlines() or ["(no message)"])[0]
        raise ToolchainError(f"gcc rejected {source.name} under {' '.join(STRICT_FLAGS)}: {first}")


def build_harness(generated: dict[str, str], prefix: str, cache_dir: Path | None = None,
                  overflow_check: bool = False) -> BuiltHarness:
    """Build (or reuse) the extension for the given generated files.

    Parameters
    ----------
    generated : dict
        ``{"<prefix>.h": text, "<prefix>.c": text}`` from :func:`codegen.render.render`.
    prefix : str
        The C prefix of the generated API.
    cache_dir : Path, optional
        Where builds are kept; :func:`default_cache_dir` by default.
    overflow_check : bool
        Compile the ISR with :data:`OVERFLOW_CHECK_FLAGS`: ``sg_closed_loop_batch`` then counts every
        signed overflow each plant's ISR commits (the sweep's wrap check; a little slower).  Such a
        harness has no lane-parallel loop (its overflows could not be told apart by plant).
    """
    cc = _compiler()
    runtime = runtime_dir() / "servogen_fixed.h"
    host_c, host_h = host_dir() / "closed_loop.c", host_dir() / "closed_loop.h"
    counter_c, counter_h = host_dir() / "overflow_count.c", host_dir() / "overflow_count.h"
    lanes_c, common_h = host_dir() / "closed_loop_lanes.c", host_dir() / "harness_common.h"
    generated = dict(generated)
    has_lanes = False
    if not overflow_check:
        try:
            generated.update(lanes_sources(generated, prefix))
            has_lanes = True
        except LanesUnsupported:
            pass
    digest = hashlib.sha256()
    for name in sorted(generated):
        digest.update(name.encode() + b"\0" + generated[name].encode() + b"\0")
    for path in (runtime, host_c, host_h, counter_c, counter_h, lanes_c, common_h):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    cc_version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout
    cc_version += subprocess.run([cc, *LANES_FLAGS, "-E", "-dM", "-x", "c", "-"], input="", capture_output=True,
                                 text=True).stdout
    import cffi
    isr_flags = HOST_FLAGS + (OVERFLOW_CHECK_FLAGS if overflow_check else ())
    digest.update(" ".join(STRICT_FLAGS + isr_flags).encode() + cc_version.encode() + sys.version.encode()
                  + cffi.__version__.encode() + prefix.encode())
    key = digest.hexdigest()[:20]
    root = (cache_dir or default_cache_dir()) / "cffi" / key
    module_name = f"_servogen_harness_{key}"
    found = list(root.glob(f"{module_name}*.so")) if root.is_dir() else []
    if not found:
        root.parent.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=f".{key}-", dir=root.parent))
        try:
            _compile(cc, work, generated, prefix, module_name, isr_flags, has_lanes)
            try:
                work.rename(root)
            except OSError:
                shutil.rmtree(work, ignore_errors=True)  # another process won the race
        finally:
            if work.exists():
                shutil.rmtree(work, ignore_errors=True)
        found = list(root.glob(f"{module_name}*.so"))
        if not found:
            raise ToolchainError(f"cffi produced no extension in {root}")
    spec = importlib.util.spec_from_file_location(module_name, found[0])
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return BuiltHarness(module=module, directory=root, key=key, overflow_checked=overflow_check,
                        lanes=module.lib.sg_lanes() > 0)


def _lanes_objects(cc: str, work: Path, prefix: str, include: list[Path], defines: list[str],
                   has_lanes: bool) -> list[str]:
    """The lane-parallel ISR and loop, or, without them (or should gcc refuse the rewrite, a bug of
    :mod:`.lanes`: said on stderr, and the harness keeps the scalar batch), the loop's stub."""
    loop = host_dir() / "closed_loop_lanes.c"
    if has_lanes:
        try:
            objs = []
            for src, extra in ((work / f"{prefix}_lanes.c", []),
                               (loop, [f'-DSG_LANES_HEADER="{prefix}_lanes.h"'])):
                obj = work / (src.stem + ".o")
                compile_strict(cc, src, obj, include, defines + extra, HOST_FLAGS + LANES_FLAGS)
                objs.append(str(obj))
            return objs
        except ToolchainError as exc:
            print(f"servogen: the lane-parallel ISR did not compile ({exc}); batches run one plant at a time",
                  file=sys.stderr)
    obj = work / "closed_loop_lanes.o"
    compile_strict(cc, loop, obj, include, defines + ["-DSG_NO_LANES"], HOST_FLAGS)
    return [str(obj)]


def _compile(cc: str, work: Path, generated: dict[str, str], prefix: str, module_name: str,
             isr_flags: tuple[str, ...], has_lanes: bool) -> None:
    import cffi
    for name, text in generated.items():
        (work / name).write_text(text)
    include = [work, runtime_dir(), host_dir()]
    defines = [f"-DSG_PREFIX={prefix}", f'-DSG_HEADER="{prefix}.h"']
    objects = []
    sources = [(work / f"{prefix}.c", isr_flags, []), (host_dir() / "closed_loop.c", HOST_FLAGS, []),
               (host_dir() / "overflow_count.c", HOST_FLAGS, [])]
    for src, flags, extra in sources:
        obj = work / (src.stem + ".o")
        compile_strict(cc, src, obj, include, defines + extra, flags)
        objects.append(str(obj))
    objects += _lanes_objects(cc, work, prefix, include, defines, has_lanes)
    ffi = cffi.FFI()
    ffi.cdef(_CDEF)
    ffi.set_source(module_name, '#include "closed_loop.h"', include_dirs=[str(host_dir())],
                   extra_objects=objects, libraries=["m"])
    try:
        ffi.compile(tmpdir=str(work), verbose=False)
    except Exception as exc:  # distutils/setuptools raise several types
        raise ToolchainError(f"cffi could not build the harness extension: {exc}") from None
