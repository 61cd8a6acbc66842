# jaxvl: every target sets up its own virtual environment when it is missing.
PY ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
EXTRAS ?= dev,llm,gui

.PHONY: setup demo solve test test-quick lint bench bench-full bench-status clean

$(STAMP): pyproject.toml
	test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip
	$(VPY) -m pip install -q -e ".[$(EXTRAS)]"
	touch $(STAMP)

setup: $(STAMP)

# The main job: solve a small sample task on the CPU and write results + pictures.
demo: $(STAMP)
	$(VPY) -m jaxvl demo --out runs/demo

# The browser tests use Debian's chromium (installed here when missing and root).
# One test process per core, at most 4 (each holds a few GB); a file's tests share one
# process, so module fixtures are built once, and the files that solve the same small
# tasks share one too (tests/conftest.py orders and groups them). The processes share
# one compile cache.
# Quick run without the tests marked slow: make test-quick.
test: $(STAMP)
	bash scripts/ensure_browser.sh
	JAX_PLATFORMS=cpu $(VPY) -m pytest tests -q --durations=25 -n auto --maxprocesses=4 --dist loadgroup --no-loadscope-reorder

# The same without the tests marked slow (a few minutes less; not what CI runs).
test-quick: $(STAMP)
	bash scripts/ensure_browser.sh
	JAX_PLATFORMS=cpu $(VPY) -m pytest tests -q -m "not slow" -n auto --maxprocesses=4 --dist loadgroup --no-loadscope-reorder

lint: $(STAMP)
	$(VPY) -m ruff check src tests benchmarks dataset

bench: $(STAMP)
	$(VPY) -m pip install -q -e ".[bench]"
	$(VPY) benchmarks/run_all.py --quick

bench-full: $(STAMP)
	$(VPY) -m pip install -q -e ".[bench]"
	$(VPY) benchmarks/run_all.py --full

# What of the full run is stored, being solved, stopped part-way or not started, and
# about how long the rest takes (solves nothing).
bench-status: $(STAMP)
	$(VPY) benchmarks/bench_solve.py --full --status

clean:
	rm -rf $(VENV) runs .pytest_cache
