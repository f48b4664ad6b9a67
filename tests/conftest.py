"""What pytest collects: tests/test_benchmarl.py only where BenchMARL imports (its own venv,
.venv-benchmarl; `make test` runs it there after the main suite). Before pytest-xdist starts its workers, numba's
cache is compiled once (tests/warm_caches.py). The helpers that test files share, the test deadlines' knob
(UAVBS_TEST_TIMEOUT_SCALE) among them, are in tests/helpers.py."""

import importlib.util
import os
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

# One thread per torch and BLAS: the suite runs 2 pytest-xdist workers (and BenchMARL's tests beside them) on
# the 2 cores here, and each torch spinning 2 threads made the processes fight for the cores: BenchMARL's quick
# MAPPO run took 38 s instead of 8. Set before any test module imports torch; the trainers the tests start inherit it.
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

collect_ignore = [] if importlib.util.find_spec("benchmarl") else ["test_benchmarl.py"]
WARM_NOTE = pytest.StashKey[str]()
SLOW_SECONDS = 30  # what a test marked slow without `seconds` counts for in the order


def pytest_configure(config):
    """On the xdist controller (`pytest -n N`), before the workers start: compile the cached numba code once, so
    that the workers and the trainers they start read it instead of each compiling it. Only a speed-up: a failure
    is said and the suite goes on."""
    # pytest-xdist (3.9) reorders --dist loadfile's files by their number of tests unless told not to: the Ray files
    # (few tests, the longest) then came last, and one worker ran test_ray_faults.py alone for 36 s at the end.
    # pytest_collection_modifyitems below orders them instead.
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False
    if hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None):
        return
    if getattr(config.option, "collectonly", False):
        return
    from helpers import numba_warm_marker, scaled

    if numba_warm_marker().exists():
        return
    t0 = time.monotonic()
    script = Path(__file__).parent / "warm_caches.py"
    try:
        proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=scaled(1800))
        failed = "" if proc.returncode == 0 else f"exit {proc.returncode}:\n{proc.stderr[-2000:]}"
    except subprocess.TimeoutExpired:
        failed = f"still compiling after {scaled(1800):.0f} s"
    config.stash[WARM_NOTE] = (f"numba cache warmed in {time.monotonic() - t0:.0f} s" if not failed else
                               f"warning: warming numba's cache failed, the tests compile it themselves ({failed})")


def pytest_collection_modifyitems(session, config, items):
    """The longest files first (the order within a file kept): pytest-xdist's --dist loadfile hands files out in
    this order, so the long ones start at once and the short ones fill the end. A file's length is the sum of its
    slow tests' `seconds` (@pytest.mark.slow(seconds=190): about what the test took in a suite on this 2-core
    machine; 30 where unsaid). It orders the work, it is no deadline. In collection order a Ray file came last and ran
    alone for minutes while the other worker waited."""
    cost = Counter()
    for item in items:
        mark = item.get_closest_marker("slow")
        if mark is not None:
            cost[item.path] += mark.kwargs.get("seconds", SLOW_SECONDS)
    items.sort(key=lambda item: -cost[item.path])


def pytest_report_header(config):
    return config.stash.get(WARM_NOTE, None)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """The warming's line again at the end, where a log's tail shows it (a cold cache costs a minute here)."""
    note = config.stash.get(WARM_NOTE, None)
    if note:
        terminalreporter.write_line(note)
