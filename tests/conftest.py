"""What pytest collects: tests/test_benchmarl.py only where BenchMARL imports (its own venv,
.venv-benchmarl; `make test` runs it there after the main suite)."""

import importlib.util

collect_ignore = [] if importlib.util.find_spec("benchmarl") else ["test_benchmarl.py"]
