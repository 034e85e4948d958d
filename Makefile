PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PYTEST_ARGS ?=
TEST_WORKERS ?= auto

.PHONY: demo test lint typecheck venv clean bench

venv: $(STAMP)

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/formation demo

lint: $(STAMP)
	$(BIN)/ruff check .

typecheck: $(STAMP)
	$(BIN)/mypy

# The suite in two passes: the tests that need no machine to themselves in parallel, one
# worker per core (pytest-xdist); then those marked `serial` (real-time swarms, simulators,
# network sessions, MAVLink: tests/test_suite_marks.py) one at a time. PYTEST_ARGS go to both;
# a pass that selects no test (exit 5) is no failure.
test: $(STAMP)
	$(BIN)/mypy
	$(BIN)/ruff check .
	$(BIN)/pytest -m "not serial" -n $(TEST_WORKERS) --dist worksteal $(PYTEST_ARGS); \
	parallel=$$?; \
	$(BIN)/pytest -m serial $(PYTEST_ARGS); \
	serial=$$?; \
	for rc in $$parallel $$serial; do [ $$rc -eq 0 ] || [ $$rc -eq 5 ] || exit $$rc; done

bench: $(STAMP)
	$(BIN)/formation bench mpc

clean:
	rm -rf $(VENV) build *.egg-info
