# Quick start: `make demo` (the paper's experiment end to end) and `make test` (the default test
# suite). Both bootstrap a virtual environment in .venv by themselves; when it is already there
# and pyproject.toml has not changed since, they go straight to work.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.swarmpid-installed
# pytest-xdist spreads the suite over the machine's cores; set JOBS=0 to run in one process.
JOBS   ?= auto

.PHONY: demo test test-slow bench formal coverage venv clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/swarmpid demo

test: $(STAMP)
	$(BIN)/python -m pytest -n $(JOBS)

test-slow: $(STAMP)
	$(BIN)/python -m pytest -n $(JOBS) -m slow

# Formal proofs (SymbiYosys, k-induction) of every property set at 3x1, 4x2 and 16x4, their
# covers and the mutants that must fail; one solver process at a time.
formal: $(STAMP)
	$(BIN)/swarmpid formal

# The coverage report of the core in build/coverage/report.md: the functional bins of the random
# invariant runs, and Verilator line/toggle coverage under the Verilator cross-simulation tests
# (coverage builds, cached in sim_build/xsim). COV_JOBS pytest-xdist workers for those tests
# (default 0: one process; each coverage build is a long C++ compile).
COV_JOBS ?= 0
coverage: $(STAMP)
	$(BIN)/python -m tb.app.coverage_report --jobs $(COV_JOBS)

bench: $(STAMP)
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache sim_build waves/*.vcd waves/*.gtkw waves/*.png waves/*.json
