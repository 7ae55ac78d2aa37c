# The two commands of the README. Each creates the environment in .venv when it is missing.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench docs

$(STAMP): pyproject.toml
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install -q --upgrade pip
	$(VENV)/bin/python -m pip install -q -e ".[test]"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/mixioc reproduce pendulum --quick --out runs/pendulum-quick

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check mixioc tests benchmarks

bench: $(STAMP)
	$(VENV)/bin/python benchmarks/bench_fit.py

docs: $(STAMP)
	$(VENV)/bin/mkdocs build --strict
