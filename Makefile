# One command sets up and runs: `make run` (the paper's reproduction), `make test` (the test suite).
# The virtual environment is made once; torch is pinned to the CPU build that installs fast here.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
TORCH ?= torch==2.13.0
# pytest-xdist's workers: the suite is CPU-bound (trainers, Ray clusters): 3 workers on the 2 cores here took
# 6 min 0 s where 2 took 6 min 2 s (BenchMARL's tests beside them), 4 took 15 min 45 s where 2 took 12 (with torch's
# threads unset, before tests/conftest.py set one thread per torch)
TEST_WORKERS ?= 2

.PHONY: setup setup-interop setup-benchmarl test test-fast run bench clean

setup: $(VENV)/.installed

# One pip call per venv (each call resolves the whole set again), no byte-compiling of every installed file
# (torch and Ray are tens of thousands of them: Python compiles what it imports, once), no version check:
# a fresh clone's setup takes about a minute here instead of two.
PIP = -m pip install -q --no-compile --disable-pip-version-check
# The two venvs are built at once (make test); their editable installs of this project both write its egg-info
# into the source tree, so those steps take turns (flock, where the system has it).
ONE_AT_A_TIME := $(shell command -v flock > /dev/null && echo flock $(CURDIR)/.venv-pip.lock)

# ...and then Python compiles each module the first time it is imported, once, into the venv: without bytecode
# every process compiled torch, Ray and matplotlib from source again (importing torch: 6 to 8 s instead of 3 s),
# which is what a shell with PYTHONDONTWRITEBYTECODE set and pip's --no-compile give. The source tree stays clean.
export PYTHONPYCACHEPREFIX := $(abspath $(VENV))/pycache
export PYTHONDONTWRITEBYTECODE :=

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(ONE_AT_A_TIME) $(PY) $(PIP) "$(TORCH)" -e ".[dev]"
	touch $@

# the MARL libraries of tests/test_interop.py and examples/, and Ray for tests/test_ray*.py (torch is
# pinned as in setup; the core runs without either: `make run` needs only setup). It is setup and more.
setup-interop: $(VENV)/.interop

$(VENV)/.interop: pyproject.toml
	[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	$(ONE_AT_A_TIME) $(PY) $(PIP) "$(TORCH)" -e ".[dev,interop,ray]"
	touch $(VENV)/.installed $@

# BenchMARL 1.5.2 needs torchrl 0.11 (the interop extra has 0.15) and lists torchvision, which does not import
# beside torch 2.13.0 CPU and which BenchMARL's experiments do not use: its own venv, BenchMARL and the project
# installed without their dependencies after these pins (docs/interop.md). tests/test_benchmarl.py runs there.
BM_VENV ?= .venv-benchmarl
BM_PY := $(BM_VENV)/bin/python
BM_PINS ?= torchrl==0.11.1 tensordict==0.11.0 hydra-core==1.3.8 av==13.1.0 pettingzoo==1.28.0 gymnasium==1.2.2 \
	numpy==2.4.6 numba==0.68.1 matplotlib==3.11.2 tqdm==4.70.1 tomli-w==1.2.0 pytest==9.2.0

setup-benchmarl: $(BM_VENV)/.installed

$(BM_VENV)/.installed: pyproject.toml Makefile
	$(PYTHON) -m venv $(BM_VENV)
	$(BM_PY) $(PIP) "$(TORCH)" $(BM_PINS)
	$(ONE_AT_A_TIME) $(BM_PY) $(PIP) --no-deps benchmarl==1.5.2 -e .
	touch $@

# BenchMARL's venv is built while the main venv is (pip spends much of its time on the disk and the network), and
# its 7 tests run on one core beside the main suite (they wait for nothing of it); their output comes at the end.
test:
	@{ $(MAKE) --no-print-directory setup-benchmarl > $(BM_VENV).log 2>&1 || { echo "make setup-benchmarl failed:"; \
	   cat $(BM_VENV).log; exit 1; }; \
	   $(BM_PY) -m pytest -p no:cacheprovider --durations=5 tests/test_benchmarl.py; } > $(BM_VENV)-tests.log 2>&1 & \
	bm=$$!; \
	$(MAKE) --no-print-directory setup-interop && $(PY) -m pytest -n $(TEST_WORKERS) --dist loadfile --durations=15; \
	status=$$?; wait $$bm; bm_status=$$?; \
	echo "== tests/test_benchmarl.py, in $(BM_VENV)"; cat $(BM_VENV)-tests.log; \
	[ $$status -eq 0 ] && [ $$bm_status -eq 0 ]

# The suite without the tests marked slow (over about 30 s each: the Ray clusters, the README's commands in quick
# mode, the end-to-end sweeps and long training runs; pyproject.toml registers the marker), nor BenchMARL's venv.
test-fast: setup-interop
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadfile -m "not slow" --durations=15

run: setup
	$(PY) -m uavbs_marl.train --n-uavs 1

bench: setup
	$(PY) -m benchmarks.run

clean:
	rm -rf $(VENV) $(BM_VENV) .venv-pip.lock $(BM_VENV).log $(BM_VENV)-tests.log .pytest_cache .hypothesis
