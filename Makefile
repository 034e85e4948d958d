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

# The suite in two passes at once. The tests marked `serial` (real-time swarms and simulators,
# network sessions, MAVLink, wall-clock stamps; tests/test_suite_marks.py) run one at a time
# at normal priority; the others run beside them at `nice 19`, one pytest-xdist worker per
# core, on the CPU the real-time tests leave (their output goes to build/test-parallel.log,
# printed after). The NMPC library that both load is built first. PYTEST_ARGS go to both; a
# pass that selects no test (exit 5) is no failure.
test: $(STAMP)
	$(BIN)/mypy
	$(BIN)/ruff check .
	$(BIN)/python -c "from agent.nmpc import BearingNmpc, NmpcConfig; BearingNmpc(NmpcConfig())"
	@mkdir -p build
	nice -n 19 $(BIN)/pytest -m "not serial" -n $(TEST_WORKERS) --dist worksteal $(PYTEST_ARGS) \
	    > build/test-parallel.log 2>&1 & parallel_pid=$$!; \
	$(BIN)/pytest -m serial $(PYTEST_ARGS); serial=$$?; \
	wait $$parallel_pid; parallel=$$?; \
	echo "== the parallel pass (nice 19, build/test-parallel.log):"; cat build/test-parallel.log; \
	for rc in $$parallel $$serial; do [ $$rc -eq 0 ] || [ $$rc -eq 5 ] || exit $$rc; done

bench: $(STAMP)
	$(BIN)/formation bench mpc

clean:
	rm -rf $(VENV) build *.egg-info
