"""Shared, session-scoped fixtures: the shipped drive built once, its harness
compiled once into a pytest temporary directory (never the working tree)."""
from __future__ import annotations

import os

# One BLAS thread a process, set before numpy loads: the suite runs CLI subprocesses and sweep workers
# on machines of two cores, where OpenBLAS's threads spin when oversubscribed (a 6 s `servogen design`
# subprocess once ran past its 300 s timeout with three jobs on the two cores).  No result depends on
# the count (`make kernels` checks one thread and OpenBLAS's own); a caller's own setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import shutil  # noqa: E402  (after the environment, like the imports below)
from pathlib import Path

import pytest

from codegen import config
from codegen.harness.build import build_harness
from codegen.pipeline import build

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "mini_odd.toml"


def example_script(name: str):
    """``examples/<name>.py`` imported as a module (the studies the README's tables come from)."""
    import importlib.util
    import sys
    if name not in sys.modules:      # registered before it runs: its dataclasses look themselves up there
        spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def example_text() -> str:
    return EXAMPLE.read_text(encoding="utf-8")


def without_brake_text(text: str) -> str:
    """The config ``text`` without the shipped recovery's brake: what a drive whose VCM is a rigid body
    (recovery off, so a brake refused) derived from the shipped config needs."""
    assert text.count("brake_gain = 10\n") == 1
    return text.replace("brake_gain = 10\n", "")


def with_supervisor(text: str, lines: str) -> str:
    """``text`` with ``lines`` first in its ``[supervisor]`` table (appended as one if it has none)."""
    if "\n[supervisor]\n" not in text:
        return text + f"\n[supervisor]\n{lines}\n"
    return text.replace("\n[supervisor]\n", f"\n[supervisor]\n{lines}\n", 1)


def without_shock_compensation(text: str) -> str:
    """The config ``text`` without the shipped shock compensation: what a drive without its slots (no
    one-revolution memory at a low rate) derived from the shipped config needs."""
    return text.replace("shock_compensation = true\n", "")


def without_zpetc(text: str) -> str:
    """A drive config with its [controller.zpetc] table removed (and so the shock compensation, which
    runs on the memory's revolution counter)."""
    start = text.index("[controller.zpetc]")
    end = text.index("\n[", start + 1)
    return without_shock_compensation(text[:start] + text[end + 1:])


def pid_text() -> str:
    """The shipped drive with the PID baseline selected instead of the robust servo
    (and no ZPET feed-forward: the PID's single integrator leaves the PZT path
    one zero at z = 1, which the VCM/PZT split cannot remove)."""
    text = without_zpetc(example_text())
    assert text.count('type = "robust"') == 1
    return text.replace('type = "robust"', 'type = "pid"')


def full_order_text() -> str:
    """The shipped drive with its VCM controller at full order (Eq. 5 as designed, not reduced)."""
    text = example_text()
    assert text.count('reduced_order = "auto"') == 1
    return text.replace('reduced_order = "auto"', 'reduced_order = "full"')


def full_rate_text() -> str:
    """The shipped drive with its ZPET learning at the full rate (decimation = 1), as it shipped before
    commit d538eb6: Q at 5 kHz, the split at 1.5 kHz, models of 12 and 8 states, the VCM feedback at
    full order (with the reduced one the PZT path's 8-state model no longer converges at 5 kHz), and
    its 2DOF at the full rate too (the ISR has one low rate)."""
    text = example_text()
    for old, new in (('reduced_order = "auto"', 'reduced_order = "full"'), ("order = 4, decimation = 10 }", "order = 4 }"),
                     ("decimation = 10", "decimation = 1"), ("vcm_cutoff_hz = 1300.0", "vcm_cutoff_hz = 1500.0"),
                     ("memory_cutoff_hz = 1300.0", "memory_cutoff_hz = 5000.0"),
                     ("vcm_model_order = 8", "vcm_model_order = 12"), ("pzt_model_order = 6", "pzt_model_order = 8")):
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    return without_shock_compensation(text)


def needs(tool: str) -> None:
    """Skip the calling test, with the reason, when a toolchain binary is missing."""
    if shutil.which(tool) is None:
        pytest.skip(f"{tool} is not installed (CI installs it; see .ci/run)")


@pytest.fixture(scope="session")
def drive():
    return config.load(EXAMPLE)


@pytest.fixture(scope="session")
def robust_built(drive):
    return build(drive)


@pytest.fixture(scope="session")
def built(robust_built):
    """The shipped drive (its robust servo), built once."""
    return robust_built


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("servogen-cache")


def _drive_from_text(tmp_path_factory, name: str, text: str):
    """A drive config written to a session temporary directory (as a user would have it) and loaded."""
    path = tmp_path_factory.mktemp(name) / f"mini_odd_{name}.toml"
    path.write_text(text, encoding="utf-8")
    return config.load(path)


def _compiled(built, cache_dir):
    needs("gcc")
    return build_harness(built.files, built.drive.prefix, cache_dir)


@pytest.fixture(scope="session")
def harness(built, cache_dir):
    return _compiled(built, cache_dir)


@pytest.fixture(scope="session")
def report(built, harness):
    from codegen.verify.run import verify
    return verify(built, harness)


@pytest.fixture(scope="session")
def pid_drive(tmp_path_factory):
    return _drive_from_text(tmp_path_factory, "pid", pid_text())


@pytest.fixture(scope="session")
def pid_built(pid_drive):
    return build(pid_drive)


@pytest.fixture(scope="session")
def pid_harness(pid_built, cache_dir):
    return _compiled(pid_built, cache_dir)


@pytest.fixture(scope="session")
def pid_report(pid_built, pid_harness):
    from codegen.verify.run import verify
    return verify(pid_built, pid_harness)


@pytest.fixture(scope="session")
def feedback_built(tmp_path_factory):
    """The shipped robust servo without its ZPET feed-forward: the loop the design's S(z) describes."""
    return build(_drive_from_text(tmp_path_factory, "feedback", without_zpetc(example_text())))


@pytest.fixture(scope="session")
def feedback_harness(feedback_built, cache_dir):
    return _compiled(feedback_built, cache_dir)


@pytest.fixture(scope="session", params=["robust", "pid"])
def each_built(request):
    """Both controllers of the shipped drive, for the tests every ISR must pass."""
    return request.getfixturevalue("robust_built" if request.param == "robust" else "pid_built")
