# make demo | make test | make check | make docs | make bench | make lint -- each sets up .venv from this repo's own files.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo test check docs bench lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[figures,sweep,test,dev,docs]'
	touch $(STAMP)

# the paper's n = 6 Case 2 as real-time HIL: 100 s of wall-clock time (DEMO_ARGS: more flags, e.g. --duration 10)
demo: $(STAMP)
	$(BIN)/snake-hil hil scenarios/paper_n6_case2.toml --out runs $(DEMO_ARGS)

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

# the documentation site in docs/_build/html, every warning an error (a broken link, a missing page)
# (docutils' own messages from a docstring or a help text are not Sphinx warnings: the grep fails on them too)
docs: $(STAMP)
	$(BIN)/sphinx-build -W --keep-going -q -b html docs docs/_build/html > docs/_build.log 2>&1; \
		status=$$?; cat docs/_build.log; test $$status -eq 0
	! grep -q "(ERROR/\|(WARNING/\|(SEVERE/" docs/_build.log

bench: $(STAMP)
	$(BIN)/python benchmarks/kinematic.py
	$(BIN)/python benchmarks/mode_selection.py
	$(BIN)/python benchmarks/reference.py
	$(BIN)/python benchmarks/lockstep.py
	$(BIN)/python benchmarks/bus.py
	$(BIN)/python benchmarks/can_cycles.py
	$(BIN)/python benchmarks/cli_help.py
	$(BIN)/python benchmarks/mocap.py
	$(BIN)/python benchmarks/faults.py
	$(BIN)/python benchmarks/sweep.py

lint: $(STAMP)
	$(BIN)/ruff check snake_hil tests benchmarks examples docs
	$(BIN)/mypy
	$(BIN)/mypy --strict examples

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache docs/_build docs/_generated
