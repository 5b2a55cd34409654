"""On the target: the Cortex-M4 image, the emulated PIL run, the 16-bit-int
compile and the sanitizer runs over every scenario's recorded inputs."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from codegen.harness.build import STRICT_FLAGS
from codegen.harness.loop import replay, replay_final_state, run_closed_loop
from codegen.resources import runtime_dir
from codegen.target.cross import build_image, targets_dir
from codegen.target.emulator import CortexM4, thumb_lengths
from codegen.target.pil import MIN_SAMPLES, pil
from codegen.verify.scenarios import sample

from conftest import EXAMPLE, needs
from helpers import build_replay, run_replay


def _cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "codegen", *args], capture_output=True, text=True, env=env)


@pytest.fixture(scope="module")
def image(built, tmp_path_factory):
    needs("arm-none-eabi-gcc")
    return build_image(built.files, built.drive.prefix, tmp_path_factory.mktemp("m4"))


def test_thumb2_instruction_lengths():
    # nop (16-bit), smlal r0, r1, r2, r3 (32-bit: 0xfbc2 0x0103), adds r0, #1 (16-bit), bl (32-bit: 0xf000 0xf800)
    code = bytes.fromhex("00bf" "c2fb0301" "0130" "00f000f8")
    assert thumb_lengths(code) == [2, 4, 2, 4]
    assert thumb_lengths(bytes.fromhex("c2fb0301")) == [4]


def test_the_image_links_and_fits(built, image):
    assert 0 < image.flash_bytes < 1 << 20
    assert built.program.state_bytes <= image.ram_bytes <= built.program.state_bytes + 64
    assert image.compiler.startswith("arm-none-eabi-gcc")
    assert {"-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft", "-ffreestanding", "-Werror"} <= set(image.flags)


def test_the_reset_handler_runs_and_init_clears_the_state(built, image):
    cpu = CortexM4(image.elf, built.drive.prefix)
    cpu.uc.mem_write(cpu.symbols.state, b"\xa5" * cpu.symbols.state_size)
    assert cpu.init() > 0
    assert cpu.symbols.state_size == built.program.state_bytes
    assert cpu.state_bytes() == bytes(cpu.symbols.state_size)   # every member starts at 0


def test_pil_is_bit_exact_with_the_host(built, harness, image):
    report = pil(built, harness, image, samples=MIN_SAMPLES)
    assert report.samples >= MIN_SAMPLES
    assert report.mismatches == 0 and all(s.state_equal for s in report.scenarios)
    doc = report.as_json()
    assert set(doc) >= {"target", "compiler", "fs_hz", "samples", "mismatches", "isr_instructions", "flash_bytes",
                        "ram_bytes", "cpu_load"}
    assert doc["target"] == "cortex-m4" and doc["fs_hz"] == built.drive.sample_rate_hz
    assert 0 < doc["isr_instructions"]["mean"] <= doc["isr_instructions"]["max"]
    assert doc["cpu_load"]["mhz"] == built.drive.target.mcu_clock_mhz
    assert doc["cpu_load"]["fraction"] == pytest.approx(
        doc["isr_instructions"]["max"] * doc["fs_hz"] / (doc["cpu_load"]["mhz"] * 1e6))
    # the complete shipped controller (the ZPET learning at fs / 10) within the budget (issue [4/5])
    assert report.passed and doc["cpu_load"]["fraction"] <= built.drive.target.cpu_budget == 0.25
    # the low-rate ops (in the switch on the phase) are charged to themselves, a tenth of their cost per call
    assert {"vcm_memory", "pzt_memory", "ff_error_fir", "vcm_zpetc_s1"} <= set(doc["profile_by_op"])
    assert 10 < doc["instructions_per_second_order_section"] < 40


def test_pil_sees_a_wrong_image(built, harness, tmp_path):
    """The comparison can fail: an image whose one coefficient is off by one LSB disagrees with the host."""
    needs("arm-none-eabi-gcc")
    c_name = f"{built.drive.prefix}.c"
    text = built.files[c_name]
    marker = "static const int32_t servo_vcm_dob_i1_c[1] = { INT32_C("
    start = text.index(marker) + len(marker)
    end = text.index(")", start)
    wrong = dict(built.files, **{c_name: text[:start] + str(int(text[start:end]) + 1) + text[end:]})
    image = build_image(wrong, built.drive.prefix, tmp_path)
    cpu = CortexM4(image.elf, built.drive.prefix)
    cpu.init()
    rng = np.random.default_rng(5)
    inputs = np.stack([rng.integers(-40, 40, 3000), np.zeros(3000)], axis=1).astype(np.int16)
    emulated = np.array([cpu.step(int(e), int(r))[:2] for e, r in inputs], dtype=np.int16)
    assert np.any(emulated != replay(harness, inputs)) or cpu.state_bytes() != replay_final_state(harness, inputs)


def test_pil_cli_refuses_an_elf_without_the_symbols(tmp_path):
    needs("arm-none-eabi-gcc")
    src = tmp_path / "bare.c"
    src.write_text("int main(void) { for (;;) { } }\n")
    elf = tmp_path / "bare.elf"
    subprocess.run(["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb", "-O2", "-ffreestanding", "-nostdlib",
                    "-T", str(targets_dir() / "link.ld"), str(targets_dir() / "startup.c"), str(src), "-o", str(elf)],
                   check=True)
    proc = _cli("pil", str(EXAMPLE), "--elf", str(elf))
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert "--elf" in proc.stderr and "servo_step" in proc.stderr and "sg_pil_state" in proc.stderr


def test_no_cross_compiler_gets_the_install_command(tmp_path):
    import os
    env = dict(os.environ, SERVOGEN_ARM_CC="/nonexistent/arm-none-eabi-gcc")
    for args in (("cross", str(EXAMPLE), "-o", str(tmp_path / "out")), ("pil", str(EXAMPLE))):
        proc = _cli(*args, env=env)
        assert proc.returncode == 2, proc.stderr
        assert "apt-get install gcc-arm-none-eabi" in proc.stderr and proc.stderr.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_pil_samples_below_the_floor_is_refused():
    proc = _cli("pil", str(EXAMPLE), "--samples", "100")
    assert proc.returncode == 2 and "--samples = 100" in proc.stderr


# --------------------------------------------------------------------------- portability
@pytest.mark.parametrize("which", ["built", "pid_built", "feedback_built"])
def test_compiles_where_int_is_16_bits(which, request, tmp_path):
    """avr-gcc: int is 16 bits, so no arithmetic may rely on promotion to a 32-bit int."""
    needs("avr-gcc")
    b = request.getfixturevalue(which)
    for name, text in b.files.items():
        (tmp_path / name).write_text(text)
    probe = tmp_path / "int16.c"
    probe.write_text("typedef char int_is_16_bits[sizeof(int) == 2 ? 1 : -1];\n")
    flags = [f for f in STRICT_FLAGS if f != "-O2"] + ["-mmcu=atmega2560", "-Os"]
    for src in (probe, tmp_path / f"{b.drive.prefix}.c"):
        proc = subprocess.run(["avr-gcc", *flags, f"-I{tmp_path}", f"-I{runtime_dir()}", "-c", str(src),
                               "-o", str(tmp_path / "out.o")], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("which", ["robust", "pid"])
def test_every_scenario_under_ubsan_and_asan(which, request, tmp_path):
    """The standalone driver (no Python in the process) over every scenario's recorded ISR inputs."""
    b = request.getfixturevalue("built" if which == "robust" else "pid_built")
    h = request.getfixturevalue("harness" if which == "robust" else "pid_harness")
    exe = build_replay(b.files, b.drive.prefix, tmp_path / "san")
    for scenario in b.drive.scenarios:
        rec = run_closed_loop(h, b.drive, b.plants.vcm, b.plants.pzt, sample(scenario, b.drive.sample_rate_hz))
        assert np.array_equal(run_replay(exe, rec.isr_in, tmp_path), rec.isr_out), scenario.name


def test_pil_cli_budget(tmp_path):
    """Within the budget: exit 0 and the JSON; over it (the same image, a budget of 1%): exit 1 with the figures."""
    needs("arm-none-eabi-gcc")
    from conftest import pid_text
    ok = tmp_path / "pid.toml"
    ok.write_text(pid_text())
    over = tmp_path / "pid_over.toml"
    over.write_text(pid_text().replace("cpu_budget = 0.25", "cpu_budget = 0.01"))
    out = tmp_path / "pil.json"
    proc = _cli("pil", str(ok), "--samples", str(MIN_SAMPLES), "--json", str(out), "--cache-dir", str(tmp_path / "c"))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["mismatches"] == 0 and doc["samples"] >= MIN_SAMPLES and doc["cpu_load"]["fraction"] <= 0.25
    # a figure exactly when the PID's ISR has a full second-order section (5 products) to measure
    from codegen import config
    from codegen.pipeline import build
    b = build(config.load(ok))
    labels = {op.name: op.label for op in b.fixed.ops}
    full = [op for op in b.program.ops
            if labels.get(op.name, "").startswith("second-order DF-I section") and len(op.terms) == 5]
    per_section = doc["instructions_per_second_order_section"]
    assert (per_section is None) if not full else (10 < per_section < 60)
    assert sum(v["instructions"] for v in doc["profile_by_kind"].values()) == pytest.approx(
        doc["isr_instructions"]["mean"], abs=1.0)
    proc = _cli("pil", str(over), "--samples", str(MIN_SAMPLES), "--cache-dir", str(tmp_path / "c"))
    assert proc.returncode == 1
    assert "target.cpu_budget = 0.01" in proc.stderr and "instructions" in proc.stderr
