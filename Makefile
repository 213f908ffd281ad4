# The two commands a new user needs (see README):
#   make run    create .venv, install doa-daemon, replay the bundled sample throw
#   make test   create .venv with the test extras and run the whole test suite
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
export NUMBA_CACHE_DIR ?= $(CURDIR)/.numba_cache

.PHONY: run test soak bench clean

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
	$(BIN)/doa-daemon --replay src/doa_daemon/data/sample-throw.tlv

test: $(VENV)/.installed-test
	$(BIN)/python -m pytest

soak: $(VENV)/.installed-test
	$(BIN)/python -m pytest -m soak

bench: $(VENV)/.installed-test
	$(BIN)/python -m benchmarks

clean:
	rm -rf $(VENV) .numba_cache .pytest_cache .hypothesis
