# The two commands of the README. Each creates the environment in .venv when it is missing.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench docs results

$(STAMP): pyproject.toml
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install -q --upgrade pip
	$(VENV)/bin/python -m pip install -q -e ".[test]"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/mixioc reproduce pendulum --quick --out runs/pendulum-quick

# Two pytest-xdist workers: much of a test's time is single-threaded (compiling, stepping
# episodes), so two share the two cores well. The Ray tests stay on one worker (loadgroup).
TEST_WORKERS ?= 2

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup

lint: $(STAMP)
	$(VENV)/bin/ruff check mixioc tests benchmarks

bench: $(STAMP)
	$(VENV)/bin/python benchmarks/bench_fit.py

# The results pages (docs/results/*.md and their figures), rebuilt from docs/results/data.
results: $(STAMP)
	$(VENV)/bin/mixioc report

docs: $(STAMP)
	$(VENV)/bin/mkdocs build --strict
