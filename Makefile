# One command sets up and runs: `make run` (the paper's reproduction), `make test` (the test suite).
# The virtual environment is made once; torch is pinned to the CPU build that installs fast here.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
TORCH ?= torch==2.13.0

.PHONY: setup setup-interop test test-fast run bench clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH)"
	$(PY) -m pip install -q -e ".[dev]"
	touch $@

# the MARL libraries of tests/test_interop.py and examples/, and Ray for tests/test_ray.py (torch is
# already pinned by setup; the core runs without either: `make run` needs only setup)
setup-interop: $(VENV)/.interop

$(VENV)/.interop: $(VENV)/.installed
	$(PY) -m pip install -q "$(TORCH)" -e ".[dev,interop,ray]"
	touch $@

test: setup-interop
	$(PY) -m pytest -n 2 --dist loadfile

run: setup
	$(PY) -m uavbs_marl.train --n-uavs 1

bench: setup
	$(PY) -m benchmarks.run

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
