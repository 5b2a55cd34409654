"""C build helpers for tests that run the ISR outside Python (sanitizers)."""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from codegen.harness.build import STRICT_FLAGS
from codegen.pipeline import relowered
from codegen.resources import host_dir, runtime_dir

SANITIZE = ("-fsanitize=undefined,address", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g")


def needs(tool: str) -> None:
    if shutil.which(tool) is None:
        pytest.skip(f"{tool} is not installed (CI installs it; see .ci/run)")


def build_replay(files: dict[str, str], prefix: str, where: Path, flags: tuple[str, ...] = SANITIZE) -> Path:
    """Compile the standalone replay driver with the generated ISR (sanitizers on)."""
    needs("gcc")
    where.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (where / name).write_text(text)
    exe = where / "replay"
    cmd = ["gcc", *STRICT_FLAGS, *flags, f"-DSG_PREFIX={prefix}", f'-DSG_HEADER="{prefix}.h"',
           f"-I{where}", f"-I{runtime_dir()}", str(host_dir() / "replay_main.c"), str(where / f"{prefix}.c"),
           "-o", str(exe)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return exe


def run_replay(exe: Path, inputs: np.ndarray, where: Path) -> np.ndarray:
    src, dst = where / "in.bin", where / "out.bin"
    np.ascontiguousarray(inputs, dtype=np.int16).tofile(src)
    proc = subprocess.run([str(exe), str(src), str(dst)], capture_output=True, text=True)
    assert proc.returncode == 0, f"replay failed (sanitizer?):\n{proc.stderr[-3000:]}"
    assert "runtime error" not in proc.stderr, proc.stderr[-3000:]
    return np.fromfile(dst, dtype=np.int16).reshape(-1, 2)


def never_forgetting(built):
    """The same ISR with its memories never forgotten ([supervisor] learn_forget_revolutions = 0)."""
    import dataclasses
    return relowered(built, dataclasses.replace(built.drive.supervisor, learn_forget_revolutions=0))


def _unheld_ops(built) -> tuple:
    """The network's ops with no integrator holding at a DAC rail (what realize builds without the hold)."""
    import dataclasses
    return tuple(dataclasses.replace(op, hold_on="") for op in built.network.ops)


def without_hold(built):
    """The same ISR with its integrators never held at a DAC rail ([supervisor] hold_integrators = false)."""
    import dataclasses
    b = relowered(built, dataclasses.replace(built.drive.supervisor, hold_integrators=False), ops=_unheld_ops(built))
    assert not any(op.hold_on for op in b.program.ops)
    return b


def unsupervised(built):
    """The same ISR without its supervisor ([supervisor] enabled = false), re-lowered from the same
    quantised network: no recovery, no learning window (the memories learn after their gate)."""
    from codegen.spec import SupervisorSpec
    return relowered(built, SupervisorSpec(enabled=False), ops=_unheld_ops(built))


def dual_loop_radius(built):
    """``radius(kv, km)``: the largest closed-loop pole radius of ``built``'s dual loop (delay included)
    with its VCM path's gain scaled by ``kv`` and its PZT path's by ``km`` (above 1: unstable)."""
    import control as ct
    from codegen.design.loops import block_ss, delayed_plant_ss
    d, delay = built.design, built.drive.computation_delay
    path = {a: ct.series(block_ss(d.controller.feedback(a)), delayed_plant_ss(d.plants[a], delay))
            for a in ("vcm", "pzt")}

    def radius(kv: float, km: float) -> float:
        loop = ct.parallel(kv * path["vcm"], km * path["pzt"])
        return float(np.max(np.abs(np.linalg.eigvals(np.asarray(ct.feedback(loop, 1).A, dtype=float)))))
    return radius


def error_inputs(codes) -> np.ndarray:
    """ISR inputs (int16 [n, 2]) with these error codes and a zero reference."""
    codes = np.asarray(codes, dtype=np.int64)
    return np.stack([codes, np.zeros(len(codes), dtype=np.int64)], axis=1).astype(np.int16)


def bit_exact(built, harness, inputs):
    """The C and the integer model over ``inputs``: outputs, status and the whole state after every call
    equal (the model's run returned)."""
    from types import SimpleNamespace

    from codegen import intmodel
    from codegen.harness.loop import replay
    from codegen.verify.run import _compare
    model = intmodel.run(built.program, inputs)
    rec = SimpleNamespace(isr_in=inputs, isr_out=replay(harness, inputs))
    count, first, where = _compare(built, harness, model, rec)
    assert count == 0, (first, where)
    return model


def without_brake(built):
    """The same ISR with the recovery's VCM code 0 ([supervisor] brake_gain = 0)."""
    import dataclasses
    return relowered(built, dataclasses.replace(built.drive.supervisor, brake_gain=0))
