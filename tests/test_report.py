"""servogen report (issue 15 item 5): one self-contained HTML page, rendered by a headless browser.

The page is opened by Debian's chromium (``--dump-dom``); a script in the page marks each plot
with its decoded size once loaded, so the check is the browser's: every plot is there and decodes
to a non-empty image.  The numbers beside the plots are the commands' JSON.
"""
from __future__ import annotations

import dataclasses
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from codegen.sweep.run import sweep, table_csv

from conftest import needs


@pytest.fixture(scope="module")
def page(built, cache_dir, tmp_path_factory):
    """A small sweep written as ``servogen sweep`` writes it, then ``servogen report --sweep`` of it."""
    root = tmp_path_factory.mktemp("report")
    job = dataclasses.replace(built, drive=dataclasses.replace(
        built.drive, sweep=dataclasses.replace(built.drive.sweep, scenarios=("step",))))
    result = sweep(job, 12, 1, workers=0, cache_dir=str(cache_dir))
    (root / "sweep").mkdir()
    (root / "sweep" / "variants.csv").write_text(table_csv(result.rows))
    (root / "sweep" / "summary.json").write_text(json.dumps(result.summary))
    proc = subprocess.run([sys.executable, "-m", "codegen", "report", "--sweep", str(root / "sweep"), "-o",
                           str(root / "out"), "--cache-dir", str(cache_dir)], cwd=root, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    return root / "out", proc.stdout, result.summary


def _expected(built) -> list[str]:
    keys = ["loops", "sensitivity", *(f"scenario-{s.name}" for s in built.drive.scenarios), "lsb", "learning"]
    if shutil.which("arm-none-eabi-gcc"):
        keys.append("pil")
    return keys + ["sweep", "sweep-worst"]


def test_every_plot_is_in_the_page_and_on_disk(page, built) -> None:
    """A progress line per stage; every plot the issue lists, embedded (data: URI, no file it needs
    beside it) and written to figures/; the PIL plot, or a line saying why not."""
    out, stdout, _ = page
    for stage in ("design", "verify", "pil", "plots", "page"):
        assert f"servogen report: {stage}" in stdout
    html = (out / "index.html").read_text(encoding="utf-8")
    keys = re.findall(r'data-plot="([^"]+)" src="data:image/png;base64,', html)
    assert keys == _expected(built)
    assert "src=\"http" not in html and "src=\"figures" not in html        # self-contained
    for key in keys:
        png = (out / "figures" / f"{key}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000, key
    if not shutil.which("arm-none-eabi-gcc"):
        assert "not run: " in html and "arm-none-eabi-gcc" in html


def test_the_numbers_beside_the_plots_are_the_commands_json(page, built) -> None:
    out, _, summary = page
    html = (out / "index.html").read_text(encoding="utf-8")
    dual = built.design.loops["dual"]
    assert f"{dual.crossover_hz:.4g} Hz / {abs(dual.phase_margin_deg):.4g} deg / {dual.gain_margin_db:.4g} dB" in html
    assert f"{built.design.sensitivity_db_at_100_rad_s:.4g} dB (spec -60 dB)" in html
    assert f"{summary['yield']:.4g} (floor" in html
    assert f"variant {summary['worst']['dual_phase_margin_deg']['index']} (" in html


def test_a_headless_browser_decodes_every_plot(page, built, tmp_path) -> None:
    """Debian's chromium loads the page from disk and decodes every image to a non-empty size."""
    needs("chromium")
    out, _, _ = page
    proc = subprocess.run(["chromium", "--headless", "--no-sandbox", "--disable-gpu", f"--user-data-dir={tmp_path}",
                           "--dump-dom", (out / "index.html").as_uri()], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    dom = proc.stdout
    assert 'data-loaded="true"' in dom
    sizes = re.findall(r'<img[^>]*data-plot="([^"]+)"[^>]*data-natural-width="(\d+)" data-natural-height="(\d+)"', dom)
    assert [k for k, _, _ in sizes] == _expected(built)
    assert all(int(w) > 200 and int(h) > 100 for _, w, h in sizes), sizes
