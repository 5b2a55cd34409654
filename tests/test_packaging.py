"""A non-editable install into a fresh venv carries the templates and the runtime."""
from __future__ import annotations

import os
import subprocess
import sys

from conftest import EXAMPLE, ROOT


def test_wheel_install_in_a_fresh_venv(tmp_path, built):
    wheels = tmp_path / "wheels"
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(wheels),
                           str(ROOT)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    wheel = next(wheels.glob("servogen-*.whl"))
    import zipfile
    names = zipfile.ZipFile(wheel).namelist()
    assert "codegen/_data/templates/servo.c.j2" in names
    assert "codegen/_data/firmware/runtime/servogen_fixed.h" in names
    assert "codegen/_data/firmware/host/closed_loop.c" in names
    assert "codegen/_data/examples/mini_odd.toml" in names
    assert "codegen/_data/firmware/targets/cortex-m4/link.ld" in names
    assert "codegen/identify/pzt_materials.toml" in names

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    proc = subprocess.run([str(py), "-m", "pip", "install", "--quiet", str(wheel)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    where = subprocess.run([str(py), "-c", "import codegen, sys; print(codegen.__file__)"], capture_output=True,
                           text=True, cwd=tmp_path, env=env)
    assert str(venv) in where.stdout, where.stdout + where.stderr
    out = tmp_path / "gen"
    proc = subprocess.run([str(venv / "bin" / "servogen"), "generate", "-o", str(out)], capture_output=True,
                          text=True, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr
    for name, text in built.files.items():
        assert (out / name).read_text() == text
    proc = subprocess.run([str(py), "-m", "codegen", "design", str(EXAMPLE)], capture_output=True, text=True,
                          cwd=tmp_path, env=env)
    assert proc.returncode == 0 and "dual" in proc.stdout
    proc = subprocess.run([str(venv / "bin" / "servogen"), "pzt", "--material", "S-2", "--length-mm", "15",
                           "--thickness-mm", "1", "--voltage", "120"], capture_output=True, text=True, cwd=tmp_path,
                          env=env)
    assert proc.returncode == 0 and "18.63 um" in proc.stdout, proc.stderr
