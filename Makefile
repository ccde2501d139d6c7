# Two commands: `make run` and `make test`. Both set everything up first and are cheap the second time.
# `make check` (ruff, mypy, the fast tier: no process, port or sleep; under 90 s) is what to run before a
# commit; `make test` is everything (real ptys, PostgreSQL, Chromium, simavr) on both cores.
# `make run` needs no root and no database server: it installs the station's Python packages into .venv
# and nothing else. `make test` (and `make setup`) add the test tools and, with apt-get, PostgreSQL.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
CKSUM  := $(shell cat pyproject.toml | cksum | cut -d' ' -f1)
RUN_STAMP  := $(VENV)/.installed-run-$(CKSUM)
TEST_STAMP := $(VENV)/.installed-test-$(CKSUM)
PIP    := $(PY) -m pip install -q --disable-pip-version-check
DATA   ?= $(or $(STATION_DATA_DIR),data)
PORT   ?= /dev/ttyACM0

.PHONY: setup setup-run setup-python system-test firmware-tools firmware flash-pedal flash-buttons run check test lint bench soak clean

setup: $(TEST_STAMP) system-test

setup-run: $(RUN_STAMP)

setup-python: $(TEST_STAMP)

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(PIP) --upgrade pip

# what running needs: the station's own dependencies (a test install already has them)
$(RUN_STAMP): pyproject.toml | $(VENV)/bin/python
	@if [ ! -f $(TEST_STAMP) ]; then $(PIP) -e . && rm -f $(VENV)/.installed-run-*; fi
	@touch $@

# what the tests need on top: pytest, ruff, the browser driver...
$(TEST_STAMP): pyproject.toml | $(VENV)/bin/python
	$(PIP) -e '.[test]'
	@rm -f $(VENV)/.installed-*
	@touch $@ $(RUN_STAMP)

system-test:
	@bash scripts/setup-test-system.sh

# The Mega firmware: avr-gcc and simavr come from scripts/setup-firmware.sh (docs/FIRMWARE.md).
firmware-tools:
	@bash scripts/setup-firmware.sh

firmware: firmware-tools
	@$(MAKE) -s -C hardware/firmware all

flash-pedal flash-buttons: firmware-tools
	$(MAKE) -C hardware/firmware $@ PORT=$(PORT)

run: setup-run
	@mkdir -p $(DATA)
	$(PY) -m app

lint: setup-python
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

# the fast tier: every test not marked integration (tests/conftest.py refuses a process, a pty, a socket
# or a sleep in it), on both cores; needs the Python packages only
check: lint
	$(PY) -m pytest -m "not integration" -p no:cacheprovider -n 2

# everything, the two workers sharing the two cores (TEST_WORKERS=0 runs in this process alone)
TEST_WORKERS ?= 2
test: setup firmware-tools lint
	@bash scripts/setup-browser.sh
	$(PY) -m pytest $(if $(filter 0,$(TEST_WORKERS)),,-n $(TEST_WORKERS) --dist loadgroup --no-loadscope-reorder)

bench: setup
	$(PY) -m tests.benchmarks

# 30 minutes at 1 kHz with a recorded trial (not in CI; SOAK_S=<seconds> shortens it)
soak: setup
	$(PY) -m tests.benchmarks.soak_loop

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
