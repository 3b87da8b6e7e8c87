# torchbr: `make run` runs the default experiment, `make test` the whole test suite, `make test-fast` its
# fast tier, `make lint` ruff.
# Both create .venv with pip and constraints.txt (torch==2.13.0, the CPU build) if it is missing.

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: run test test-fast lint bench clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/torchbr

test: $(STAMP)
	$(PY) -m pytest

test-fast: $(STAMP)
	$(PY) -m pytest -m "not slow"

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

bench: $(STAMP)
	$(PY) scripts/bench.py --json docs/bench/cpu.json

clean:
	rm -rf $(VENV) outputs multirun .pytest_cache .hypothesis
