# Quick start: `make run` and `make test`; each sets up .venv on its own.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: run test lint bench bench-quick bench-speed setup clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[sim,test,bench]'
	touch $(STAMP)

run: $(STAMP)
	$(PY) -m harness.demo --out run-output

# Two workers (pytest-xdist; loadgroup keeps each xdist_group-marked module on one worker);
# XDIST= runs the suite serially (README).
XDIST ?= -n 2 --dist loadgroup
test: $(STAMP) lint
	$(PY) -m pytest -q --durations=12 $(XDIST)

# Style and types (pyproject.toml: [tool.ruff], [tool.mypy]); make test runs it first.
lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m mypy

# The experiments and the report (bench/out/results.json, report.md, plots; README headline).
bench: $(STAMP)
	$(PY) -m bench.report --readme README.md

bench-quick: $(STAMP)
	$(PY) -m bench.report --quick

# Every speed benchmark in turn, printing its figures.
bench-speed: $(STAMP)
	$(PY) -m bench.run_all

clean:
	rm -rf $(VENV) run-output bench/out .pytest_cache .hypothesis
