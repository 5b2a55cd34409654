# servogen: two commands for a fresh machine.
#   make run    create the venv, install servogen, run the main job on the shipped drive
#   make test   the whole test suite, in the same venv
#   make cross  the shipped ISR and its test image for a Cortex-M4 (flash and RAM printed)
#   make pil    that image in an emulated Cortex-M4 against the host build (exit 1 on a mismatch or over budget)
#   make kernels  the shipped drives' C generated under every OpenBLAS kernel: byte-identical, or exit 1
#   make pil-hdd  the HDD example (examples/hdd_dual.toml) in the emulated Cortex-M4, as make pil
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: run test generate design cross pil pil-hdd kernels toolchains clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/servogen run

test: $(STAMP)
	$(BIN)/python -m pytest

design: $(STAMP)
	$(BIN)/servogen design

# The shipped drive's C under each OpenBLAS kernel (Prescott ... Zen, SkylakeX where the CPU runs it),
# one thread and OpenBLAS's own count: every one equal to firmware/generated/, byte for byte; then the
# HDD example's, every one equal to the first.
kernels: $(STAMP)
	$(BIN)/python -m codegen.numerics.kernels
	$(BIN)/python -m codegen.numerics.kernels examples/hdd_dual.toml --jobs 2

# Refresh the committed C for the shipped drive (a test fails when it is stale).
generate: $(STAMP)
	$(BIN)/servogen generate examples/mini_odd.toml -o firmware/generated

# The cross compilers the target builds and tests need (gcc-avr: the 16-bit-int compile check), and
# chromium (the report's test opens the page in a headless browser).
# Installed through apt when missing and we are root (CI); otherwise say what to install.
TOOLCHAIN_PKGS := gcc-arm-none-eabi gcc-avr avr-libc chromium
toolchains:
	@if command -v arm-none-eabi-gcc >/dev/null 2>&1 && command -v avr-gcc >/dev/null 2>&1 && command -v chromium >/dev/null 2>&1; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $(TOOLCHAIN_PKGS); \
	else echo "make: the cross compilers are missing; install them with: sudo apt-get install $(TOOLCHAIN_PKGS)" >&2; exit 2; fi

cross: $(STAMP) toolchains
	$(BIN)/servogen cross

pil: $(STAMP) toolchains
	$(BIN)/servogen pil

# The second shipped drive (the HDD benchmark, 50.4 kHz) in the emulated Cortex-M4: the same checks.
pil-hdd: $(STAMP) toolchains
	$(BIN)/servogen pil examples/hdd_dual.toml

clean:
	rm -rf build $(VENV)
