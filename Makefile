# holofc: one command sets up and runs the main job, one the tests.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-all check lint types test-numpy bench results firmware clean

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

# CI's habits (.ci/run runs `make check` beside `make test`): lint, types, numpy paths
check: lint types test-numpy

lint: $(STAMP)
	$(BIN)/ruff check holofc tests tools

# mypy on holofc/ (config and the per-module overrides: pyproject.toml [tool.mypy])
types: $(STAMP)
	$(BIN)/mypy

# a sampled pass on the numpy definitions the compiled holofc._native is held to
# (HOLOFC_NATIVE=0: holofc/native.py): the model, the law, the servo path, the mission.
# tests/test_control.py's 34 s linearization check is left to the default run (compiled).
# Replay on the numpy path: a lockstep log flown and replayed bit for bit (~13 s).
NUMPY_TESTS := tests/test_model.py tests/test_control.py tests/test_servo.py tests/test_mission.py tests/test_estimator.py
REPLAY_T := tests/test_replay_integrity.py
NUMPY_TESTS += $(REPLAY_T)::test_whole_log_replays_identically_and_completely \
  $(REPLAY_T)::test_state_is_data_and_round_trips $(REPLAY_T)::test_arrays_keep_their_memory_order \
  $(REPLAY_T)::test_restored_numpy_decoupling_computes_the_same_bits
test-numpy: $(STAMP)
	HOLOFC_NATIVE=0 $(BIN)/python -m pytest -q -p no:cacheprovider $(NUMPY_TESTS) \
	  --deselect tests/test_control.py::test_law_linearizes_the_output_dynamics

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
