# The two set-up commands of a fresh machine with only Python 3.11: `make sim` and `make test`.
# `make check` (lint and the fast tests, about 2 minutes) is for every commit; `make test` is the
# whole suite, what CI runs: the tests in parallel, then those that time themselves against the
# wall clock on their own (tests/conftest.py says which are which).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: sim test check lint bench install report-check

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -e '.[dev,pylon]'
	# the planner's rollouts compiled once into numba's cache: no process pays the compile later
	$(PY) -c "import ttbot.physics.flight_jit"
	touch $(STAMP)

install: $(STAMP)

sim: $(STAMP)
	$(VENV)/bin/ttbot sim

WORKERS ?= 2

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q -n $(WORKERS) -m "not alone"
	$(PY) -m pytest -q -m alone

check: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(PY) -m pytest -q -n $(WORKERS) -m "not slow"

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

bench: $(STAMP)
	$(VENV)/bin/ttbot bench

# The report in a real browser: installs Debian's chromium if it is missing (as root), then renders a
# session's report headless and fails on a script error or an image that does not decode; the
# screenshot goes to var/report-check.png. `make test` skips that check where chromium is absent.
report-check: $(STAMP)
	command -v chromium >/dev/null || (apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium)
	REPORT_CHECK_REQUIRED=1 REPORT_SCREENSHOT=$(CURDIR)/var/report-check.png $(PY) -m pytest -q tests/record/test_report.py
