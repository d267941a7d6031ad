# Every target makes its own virtual environment: a fresh machine needs only python3.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench lint mutation clean

$(STAMP): pyproject.toml setup.py src/mmteleop/channel/_wire.c
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,experiments,live,cluster]'
	# compile the simulation's kernels into numba's cache now, once, not in the first run
	$(BIN)/mmteleop warmup
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/mmteleop demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	-$(BIN)/python -m pip install --quiet -e '.[bench]'
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b || exit 1; done

# Planted-bug check of the safety and result modules (tests/mutation/); not part of test.
mutation: $(STAMP)
	$(BIN)/python tests/mutation/planted.py

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/mypy src

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
