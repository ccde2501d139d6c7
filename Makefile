# Two commands: `make run` and `make test`. Both set everything up first and are cheap the second time.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-$(shell cat pyproject.toml | cksum | cut -d' ' -f1)
DATA   ?= $(or $(STATION_DATA_DIR),data)

.PHONY: setup system run test lint bench clean

setup: $(STAMP) system

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check --upgrade pip
	$(PY) -m pip install -q --disable-pip-version-check -e '.[test]'
	@rm -f $(VENV)/.installed-*
	@touch $@

system:
	@bash scripts/setup-system.sh

run: setup
	@mkdir -p $(DATA)
	$(PY) -m app

lint: setup
	$(VENV)/bin/ruff check .

test: setup lint
	@bash scripts/setup-browser.sh
	$(PY) -m pytest

bench: setup
	$(PY) -m tests.benchmarks

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
