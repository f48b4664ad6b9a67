"""What pytest collects: tests/test_benchmarl.py only where BenchMARL imports (its own venv,
.venv-benchmarl; `make test` runs it there after the main suite). And the one knob of every test deadline."""

import importlib.util
import os

collect_ignore = [] if importlib.util.find_spec("benchmarl") else ["test_benchmarl.py"]

# Tests wait on events (a file appearing, a process ending), never on the clock; where a wait still needs a
# limit, so that a hung test fails instead of hanging, the limit is generous and multiplied by this variable:
# UAVBS_TEST_TIMEOUT_SCALE=4 on a machine four times slower (or busier) than usual.
TIMEOUT_SCALE_VAR = "UAVBS_TEST_TIMEOUT_SCALE"


def timeout_scale() -> float:
    text = os.environ.get(TIMEOUT_SCALE_VAR, "1")
    try:
        scale = float(text)
    except ValueError:
        scale = 0.0
    if not scale > 0:
        raise SystemExit(f"error: {TIMEOUT_SCALE_VAR}={text!r}: must be a number above 0 (1: the usual limits)")
    return scale


def scaled(seconds: float) -> float:
    """A test deadline of `seconds` on a usual machine, times UAVBS_TEST_TIMEOUT_SCALE."""
    return seconds * timeout_scale()
