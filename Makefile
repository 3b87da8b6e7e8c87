# torchbr: `make run` runs the default experiment, `make test` the test suite (what CI runs), `make
# test-fast` its fast tier, `make test-all` every test (the slow tier too), `make lint` ruff.
# Both create .venv with pip and constraints.txt (torch==2.13.0, the CPU build) if it is missing.

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

# Two test processes (one torch thread each) on the two cores, tests dealt out one by one; the tests
# of a file that share a module fixture are one xdist_group and stay in one process.
PARALLEL := -n 2 --dist loadgroup

.PHONY: run test test-fast test-all lint bench clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/torchbr

test: $(STAMP)
	$(PY) -m pytest $(PARALLEL) -m "not slow"

test-fast: $(STAMP)
	$(PY) -m pytest $(PARALLEL) -m "not integration and not slow"

test-all: $(STAMP)
	$(PY) -m pytest $(PARALLEL)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

bench: $(STAMP)
	$(PY) scripts/bench.py --json docs/bench/cpu.json

clean:
	rm -rf $(VENV) outputs multirun .pytest_cache .hypothesis
