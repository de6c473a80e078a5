# Two commands set everything up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
CORE := $(VENV)/.installed-core
TEST := $(VENV)/.installed-test

.PHONY: demo test test-fast lint bench clean

# (Re)install whenever the project's metadata changes.  The demo needs the core only (no torch);
# the tests install the extras too, training (torch) included.
$(CORE): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e .
	touch $(CORE)

$(TEST): $(CORE)
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(TEST)

demo: $(CORE)
	$(BIN)/handfusion demo

test: $(TEST)
	$(BIN)/python -m pytest -q

# All but the tests marked slow (training, whole sessions, soaks): the quick check while working.
test-fast: $(TEST)
	$(BIN)/python -m pytest -q -m "not slow"

lint: $(TEST)
	$(BIN)/ruff check handfusion tests benchmarks
	$(BIN)/ruff format --check handfusion tests benchmarks

bench: $(TEST)
	$(BIN)/python benchmarks/bench_geometry.py

clean:
	rm -rf $(VENV) build *.egg-info
