# servogen: two commands for a fresh machine.
#   make run    create the venv, install servogen, run the main job on the shipped drive
#   make test   the whole test suite, in the same venv
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: run test generate design clean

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

# Refresh the committed C for the shipped drive (a test fails when it is stale).
generate: $(STAMP)
	$(BIN)/servogen generate examples/mini_odd.toml -o firmware/generated

clean:
	rm -rf build $(VENV)
