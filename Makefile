# make demo | make test | make check | make bench | make lint -- each sets up .venv from this repo's own files.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo test check bench lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[figures,sweep,test,dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/snake-hil hil scenarios/paper_n6_case2.toml --out runs

# numba's kernels compiled once into their cache before the workers start (tests/conftest.py)
WARM = $(BIN)/python -c "from tests.conftest import warm_kernels; warm_kernels()"

# the whole suite on three pytest-xdist workers, each taking the next test when it is free:
# most of the suite waits (real-time runs, timeouts), and one worker per core left a core idle
test: $(STAMP)
	$(WARM)
	$(BIN)/python -m pytest -n 3 --dist worksteal

# the fast tier: everything but the tests marked slow (physics runs, processes, sweeps)
check: $(STAMP)
	$(WARM)
	$(BIN)/python -m pytest -n 3 --dist worksteal -m "not slow"

bench: $(STAMP)
	$(BIN)/python benchmarks/kinematic.py
	$(BIN)/python benchmarks/mode_selection.py
	$(BIN)/python benchmarks/reference.py
	$(BIN)/python benchmarks/lockstep.py
	$(BIN)/python benchmarks/bus.py
	$(BIN)/python benchmarks/canopen.py
	$(BIN)/python benchmarks/mocap.py
	$(BIN)/python benchmarks/faults.py
	$(BIN)/python benchmarks/sweep.py

lint: $(STAMP)
	$(BIN)/ruff check snake_hil tests benchmarks examples
	$(BIN)/mypy
	$(BIN)/mypy --strict examples

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
