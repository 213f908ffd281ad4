# The two commands a new user needs (see README):
#   make run    create .venv, install doa-daemon, run the demo: the real service
#               dodging simulated throws (simulated PX4 and radar, no hardware)
#   make test   create .venv with the test extras and run the whole test suite
# and more:
#   make replay        replay the bundled sample throw through the pipeline
#   make readme        rewrite the README's example of make replay's output
#   make compile       compile the Numba kernels into the cache (parallel)
#   make test-timing   the timing thresholds (200 Hz period, latency, stream gaps under
#                      faults): an idle machine
#   make fuzz          the long fuzzing campaign (10^6 inputs per parser)
#   make acceptance    the avoidance's closed-loop acceptance, 100 throws a row, as a result
#                      file (benchmarks/results/sim_acceptance.md)
#   make test-campaign the same criteria as tests (-m campaign)
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
# The Numba cache is the one every entry point uses ($NUMBA_CACHE_DIR, else
# ~/.cache/doa-daemon/numba), keyed by the kernel sources and shared by every
# install of them: `make` does not set it (src/doa_daemon/_numba_cache.py).

.PHONY: run replay readme compile test test-timing test-campaign soak fuzz bench acceptance clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@ $(VENV)/.installed

run: $(VENV)/.installed
	$(BIN)/doa-daemon demo

replay: $(VENV)/.installed
	$(BIN)/doa-daemon --replay src/doa_daemon/data/sample-throw.tlv

# rewrite README.md's example output of `make replay` (tests/test_readme.py checks it)
readme: $(VENV)/.installed
	$(BIN)/python tests/readme_example.py --write

compile: $(VENV)/.installed
	$(BIN)/doa-daemon compile --with-sim

# the suite on TEST_JOBS workers (one test file each at a time: a module's fixtures are
# built once); the timing tier below runs alone, on an idle machine
TEST_JOBS ?= 2
test: $(VENV)/.installed-test
	$(BIN)/doa-daemon compile --with-sim
	$(BIN)/python -m pytest -n $(TEST_JOBS) --dist loadfile

test-timing: $(VENV)/.installed-test
	$(BIN)/doa-daemon compile --with-sim
	$(BIN)/python -m pytest -m timing

soak: $(VENV)/.installed-test
	HYPOTHESIS_PROFILE=explore $(BIN)/python -m pytest -m soak

# the long fuzzing campaign: FUZZ_RUNS inputs per parser (tests/fuzz_main.py)
FUZZ_RUNS ?= 1000000
fuzz: $(VENV)/.installed-test
	for target in radar_tlv mavlink recording config; do \
	    $(BIN)/python tests/fuzz_main.py $$target -runs=$(FUZZ_RUNS) -seed=1 || exit 1; \
	done

bench: $(VENV)/.installed-test
	$(BIN)/python -m benchmarks

# the avoidance's acceptance in closed loop (100 throws a row): benchmarks/results/sim_acceptance.*
acceptance: $(VENV)/.installed-test
	$(BIN)/doa-daemon compile --with-sim
	$(BIN)/python -m benchmarks.sim_acceptance

# the same criteria as tests (100 throws a row, about 5 minutes on 2 cores)
test-campaign: $(VENV)/.installed-test
	$(BIN)/doa-daemon compile --with-sim
	$(BIN)/python -m pytest -m campaign

clean:
	rm -rf $(VENV) .numba_cache .pytest_cache .hypothesis
