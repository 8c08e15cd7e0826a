# holofc: one command sets up and runs the main job, one the tests.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-all lint bench results firmware clean

$(STAMP): pyproject.toml setup.py $(wildcard holofc/_native_src/*.c) holofc/_codec.c holofc/_world.c holofc/_flightlog.c holofc/_shell.c holofc/_probe.c \
          firmware/common/protocol.c firmware/common/protocol.h
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

# The main job: emulated boards + the daemon + a ground client fly one lap of the
# eight-shape (~75 s); report on stdout, config, logs, flight log and figures in out/demo.
# --shared-machine: the failsafe bounds widened for a machine that stalls (README)
demo: $(STAMP)
	$(BIN)/holofc demo --keep out/demo --shared-machine

# The firmware-in-the-loop tests need gcc-avr, avr-libc, simavr, libsimavr-dev, libelf-dev
# (.ci/run installs them); without them one line says so, and how many skip, first.
test: $(STAMP)
	@$(BIN)/python tools/firmware_env.py
	$(BIN)/python -m pytest -q

# also the slow sweeps and soak runs
test-all: $(STAMP)
	@$(BIN)/python tools/firmware_env.py
	$(BIN)/python -m pytest -q --run-slow

lint: $(STAMP)
	$(BIN)/ruff check holofc tests tools

bench: $(STAMP)
	$(BIN)/holofc bench

# regenerate docs/results.md (paper vs holofc, every number measured)
results: $(STAMP)
	$(BIN)/python tools/reproduce.py --out docs/results.md --fig-dir docs/figures

# host unit tests of the firmware (ASan/UBSan), then the AVR images and the co-simulation
firmware:
	$(MAKE) -C firmware test sim

clean:
	rm -rf $(VENV) out .pytest_cache
