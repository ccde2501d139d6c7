# Two commands: `make run` and `make test`. Both set everything up first and are cheap the second time.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-$(shell cat pyproject.toml | cksum | cut -d' ' -f1)
DATA   ?= $(or $(STATION_DATA_DIR),data)
PORT   ?= /dev/ttyACM0

.PHONY: setup system firmware-tools firmware flash-pedal flash-buttons run test lint bench clean

setup: $(STAMP) system

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check --upgrade pip
	$(PY) -m pip install -q --disable-pip-version-check -e '.[test]'
	@rm -f $(VENV)/.installed-*
	@touch $@

system:
	@bash scripts/setup-system.sh

# The Mega firmware: avr-gcc and simavr come from scripts/setup-firmware.sh (docs/FIRMWARE.md).
firmware-tools:
	@bash scripts/setup-firmware.sh

firmware: firmware-tools
	@$(MAKE) -s -C hardware/firmware all

flash-pedal flash-buttons: firmware-tools
	$(MAKE) -C hardware/firmware $@ PORT=$(PORT)

run: setup
	@mkdir -p $(DATA)
	$(PY) -m app

lint: setup
	$(VENV)/bin/ruff check .

test: setup firmware-tools lint
	$(PY) -m pytest

bench: setup
	$(PY) -m tests.benchmarks

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
