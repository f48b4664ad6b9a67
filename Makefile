# One command sets up and runs: `make run` (the paper's reproduction), `make test` (the test suite).
# The virtual environment is made once; torch is pinned to the CPU build that installs fast here.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
TORCH ?= torch==2.13.0
# pytest-xdist's workers: the suite is CPU-bound (trainers, Ray clusters), but its Ray tests wait on clusters and
# subprocesses, and --dist loadfile keeps each long file on one worker. A fresh-clone .ci/run on the 2 cores here
# (2026-12-23, one after the other, BenchMARL's tests beside them) took 7 min 27 s with 2 workers, 7 min 10 s with
# 3, 6 min 52 s, 7 min 10 s and 7 min 40 s with 4. (Before tests/conftest.py set one thread per torch, 4 took 15 min 45 s where 2 took 12.)
TEST_WORKERS ?= 4

.PHONY: setup setup-interop setup-benchmarl test test-fast run bench clean

setup: $(VENV)/.installed

# One install call per venv (each call resolves the whole set again), no byte-compiling of every installed file
# (torch and Ray are tens of thousands of them: Python compiles what it imports, once), no version check.
PIP = -m pip install -q --no-compile --disable-pip-version-check
# uv installs what pip does (the same versions: `pip freeze` of both venvs compared): the main venv in 12.6 s
# through `make setup-interop` (uv alone: 6 s with its cache warm, 10 s cold), where pip took 52 s here. pip puts uv into the venv (2 s); uv takes torch's CPU
# build from the folder where it lies on disk, named with its local version (+cpu: uv would otherwise prefer
# PyPI's CUDA build of that version). Where uv cannot be had or fails, pip installs the same list.
WHEELS ?= /opt/wheels
TORCH_LOCAL ?= +cpu
UV_FIND := $(if $(wildcard $(WHEELS)),--find-links $(WHEELS))
# $(call install,VENV,ARGS...): ARGS as pip takes them, torch's pin among them as $(TORCH)
define install
{ $(TAKE_TURNS) { $(1)/bin/python $(PIP) uv > /dev/null 2>&1 && \
  $(1)/bin/uv pip install -q --python $(1)/bin/python $(UV_FIND) $(subst $(TORCH),$(TORCH)$(TORCH_LOCAL),$(2)); } || \
  { echo "uv did not install it: pip instead"; $(1)/bin/python $(PIP) $(2); }; } 9> $(CURDIR)/.venv-pip.lock
endef
# The two venvs are built at once (make test); their editable installs of this project both write its egg-info
# into the source tree, so the installs take turns (flock on fd 9, where the system has it).
TAKE_TURNS := $(if $(shell command -v flock),flock 9;)

# ...and then Python compiles each module the first time it is imported, once, into the venv: without bytecode
# every process compiled torch, Ray and matplotlib from source again (importing torch: 6 to 8 s instead of 3 s),
# which is what a shell with PYTHONDONTWRITEBYTECODE set and pip's --no-compile give. The source tree stays clean.
export PYTHONPYCACHEPREFIX := $(abspath $(VENV))/pycache
export PYTHONDONTWRITEBYTECODE :=

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(call install,$(VENV),"$(TORCH)" -e ".[dev]")
	touch $@

# the MARL libraries of tests/test_interop.py and examples/, Ray for tests/test_ray*.py and TensorBoard for
# tests/test_loggers.py (the log extra: tianshou requires it already, so it adds no package; alone, 13 packages
# in 6 s) (torch is pinned as in setup; the core runs without any: `make run` needs only setup). It is setup and more.
setup-interop: $(VENV)/.interop
INTEROP_EXTRAS := dev,interop,ray,log,offline# a variable: a comma in $(call install,...)'s arguments would split them
# d3rlpy pins gymnasium==1.0.0 (the interop extra pins 1.2.2): installed after the extras without its dependencies,
# which the offline extra lists (pyproject.toml). The two add 20 packages and 5 to 10 s to an install from a warm uv
# cache here (17 s without them, 22 to 27 s with them).
OFFLINE_NO_DEPS ?= d3rlpy==2.8.1

$(VENV)/.interop: pyproject.toml
	[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	$(call install,$(VENV),"$(TORCH)" -e ".[$(INTEROP_EXTRAS)]")
	$(call install,$(VENV),--no-deps $(OFFLINE_NO_DEPS))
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
	$(call install,$(BM_VENV),"$(TORCH)" $(BM_PINS))
	$(call install,$(BM_VENV),--no-deps benchmarl==1.5.2 -e .)
	touch $@

# BenchMARL's venv is built while the main venv is, and its 7 tests run on one core beside the main suite; their
# output comes at the end. They train on the world, so they first wait for numba's cache of its code, which one of
# the two warms (tests/warm_caches.py: cold, the suite's warming and theirs had compiled the same code at once).
test:
	@{ $(MAKE) --no-print-directory setup-benchmarl > $(BM_VENV).log 2>&1 || { echo "make setup-benchmarl failed:"; \
	   cat $(BM_VENV).log; exit 1; }; \
	   $(BM_PY) tests/warm_caches.py; $(BM_PY) -m pytest -p no:cacheprovider --durations=5 tests/test_benchmarl.py; } \
	   > $(BM_VENV)-tests.log 2>&1 & \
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
