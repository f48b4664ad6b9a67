"""Numba's on-disk cache, in a folder keyed by the compiled sources, shared by every copy of them.

Numba invalidates a cached function when its own file changes, not when a function it calls or
inlines from another file does. The tabular training loop (agents/tabular.py) inlines the world's
step (envs/world.py): after an edit of the physics alone, the loop would go on running the old step
from the cache, silently. So the cache lives in a folder named after a hash of every file with
cached compiled code and numba's version, and any edit of one of them compiles everything afresh.

Inside that folder numba would name each module's subfolder by a hash of its absolute path, so a
fresh clone of the same sources (CI's, a second worktree) compiled everything again, minutes of CPU
on a 2-core laptop. `PackageLocator` names it by the module's path inside the package instead: the
same sources find the same compiled code wherever they are checked out (a checkout's tests too).
Numba still checks each entry against a hash of its own source file's content.

`configure()` runs when `uavbs_marl` is imported, before any compiled function is defined. The
folder is `NUMBA_CACHE_DIR` (if set), else the user's cache (`$XDG_CACHE_HOME` or `~/.cache`, then
`uavbs_marl/numba`), plus `numba-<hash>`. Where that is not writable, numba falls back to the
package's `__pycache__` and then to its own user-wide folder.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba
import numpy as np
from numba.core import config
from numba.core.caching import UserProvidedCacheLocator

HERE = Path(__file__).resolve().parent
# Every module with @njit(cache=True), and so every source the cached machine code depends on.
SOURCES = ("envs/world.py", "envs/channel.py", "envs/shadow.py", "envs/scenario.py", "agents/tabular.py", "agents/schedules.py", "references/optimal.py",
           "references/joint.py", "references/bound.py")
# numba's own locators, tried in this order after ours where its folder cannot be written
FALLBACKS = ("InTreeCacheLocator", "UserWideCacheLocator")


def source_key(root: Path = HERE, sources=SOURCES) -> str:
    h = hashlib.sha256(numba.__version__.encode() + b"\0")
    for name in sources:
        h.update(name.encode() + b"\0" + (root / name).read_bytes() + b"\0")
    return h.hexdigest()[:16]


def user_cache() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "uavbs_marl" / "numba"


class PackageLocator(UserProvidedCacheLocator):
    """numba's locator for `NUMBA_CACHE_DIR`, with each module's subfolder named by its path from the folder
    that holds this package (`uavbs_marl_envs`, ..., and a checkout's `tests`) rather than by a hash of its
    absolute path. Files elsewhere keep numba's naming."""

    @classmethod
    def get_suitable_cache_subpath(cls, py_file):
        try:
            inside = Path(py_file).resolve().parent.relative_to(HERE.parent)
        except ValueError:
            return super().get_suitable_cache_subpath(py_file)
        return "_".join(inside.parts)


def configure() -> str:
    base = os.environ.get("NUMBA_CACHE_DIR") or str(user_cache())
    config.CACHE_DIR = os.path.join(base, f"numba-{source_key()}")
    config.CACHE_LOCATOR_CLASSES = ",".join((f"{__name__}.PackageLocator",) + FALLBACKS)
    return config.CACHE_DIR


def readonly(a, dtype) -> np.ndarray:
    """`a` as a C-contiguous, read-only array of `dtype` (a view where no copy is needed): the one form in which
    the package hands the arrays a compiled function only reads. numba compiles a function once for every distinct
    type of its arguments, and an array's layout and its read-only flag are part of its type. The world's step
    alone took 15 s to compile, and with its inputs in whatever form callers had (a scenario's read-only maps, a
    fresh writable table, a transposed action array), a test suite compiled it nine times."""
    view = np.ascontiguousarray(a, dtype=dtype).view()
    view.setflags(write=False)
    return view
