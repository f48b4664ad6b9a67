"""Numba's on-disk cache, in a folder keyed by the compiled sources.

Numba invalidates a cached function when its own file changes, not when a function it calls or
inlines from another file does. The tabular training loop (agents/tabular.py) inlines the world's
step (envs/world.py): after an edit of the physics alone, the loop would go on running the old step
from the cache, silently. So the cache lives in a folder named after a hash of every file with
cached compiled code, and any edit of one of them compiles everything afresh.

`configure()` runs when `uavbs_marl` is imported, before any compiled function is defined. The
folder is `NUMBA_CACHE_DIR` (if set) or the package's `__pycache__`, plus `numba-<hash>`; if that is
not writable, numba falls back to its own default locations.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

HERE = Path(__file__).resolve().parent
# Every module with @njit(cache=True), and so every source the cached machine code depends on.
SOURCES = ("envs/world.py", "envs/channel.py", "agents/tabular.py", "agents/schedules.py", "references/optimal.py",
           "references/joint.py", "references/bound.py")


def source_key(root: Path = HERE, sources=SOURCES) -> str:
    h = hashlib.sha256()
    for name in sources:
        h.update(name.encode() + b"\0" + (root / name).read_bytes() + b"\0")
    return h.hexdigest()[:16]


def configure() -> str:
    from numba.core import config

    base = os.environ.get("NUMBA_CACHE_DIR") or str(HERE / "__pycache__")
    config.CACHE_DIR = os.path.join(base, f"numba-{source_key()}")
    return config.CACHE_DIR
