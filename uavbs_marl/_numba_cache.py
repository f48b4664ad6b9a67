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

A cache file on disk is nothing to trust. numba unpickles its index (`.nbi`) and machine code (`.nbc`) files as
they are, and one of random bytes or cut short stopped the program with an `UnpicklingError` traceback.
`guard_cache_files()` (run by `configure`) makes an entry that cannot be read, or rebuilt, count as no entry: its
files are dropped, one line says so on stderr, and the function is compiled again (and cached anew). A cache write
that fails, or is interrupted (Ctrl-C), removes its temporary file: numba's own write removed it on errors only.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import sys
import uuid
from pathlib import Path

import numba
import numpy as np
from numba.core import config
from numba.core.caching import Cache, IndexDataCacheFile, UserProvidedCacheLocator

HERE = Path(__file__).resolve().parent
# Every module with @njit(cache=True), and so every source the cached machine code depends on.
SOURCES = ("envs/world.py", "envs/energy.py", "envs/channel.py", "envs/shadow.py", "envs/scenario.py", "agents/tabular.py", "agents/schedules.py", "references/optimal.py",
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
    guard_cache_files()
    return config.CACHE_DIR


def guard_cache_files() -> None:
    """numba's cache, made to treat an unreadable entry as a miss and to leave no temporary file (module docstring).
    Idempotent: it wraps numba's methods once per process."""
    if getattr(Cache, "_uavbs_guarded", False):
        return
    load = Cache._load_overload

    def _load_overload(self, sig, target_context):
        try:
            return load(self, sig, target_context)
        except SystemError:  # numba's wrapping of a KeyboardInterrupt inside compiled code: not the file's fault
            raise
        except Exception as err:  # noqa: BLE001 (random bytes unpickle into any error, and rebuild into any other)
            dropped = drop_entry(self._cache_file)
            print(f"numba cache: {dropped or self._cache_path} could not be read ({type(err).__name__}); dropped, "
                  f"compiling {self._py_func.__qualname__} again", file=sys.stderr, flush=True)
            return None

    Cache._load_overload = _load_overload
    IndexDataCacheFile._open_for_write = _open_for_write
    Cache._uavbs_guarded = True


def drop_entry(cache_file: IndexDataCacheFile) -> str:
    """Remove one function's index and machine-code files (another process may be reading them: it then only
    misses); the index's path, or "" where nothing could be removed."""
    index = Path(cache_file._index_path)
    removed = ""
    for path in [index, *index.parent.glob(cache_file._data_name_pattern.replace("{number:d}", "*"))]:
        with contextlib.suppress(OSError):
            path.unlink()
            removed = removed or str(index)
    return removed


@contextlib.contextmanager
def _open_for_write(self, filepath):
    """numba's `IndexDataCacheFile._open_for_write` (a uniquely named temporary file, then a rename), with the
    temporary file removed on any exit that is not the rename, a KeyboardInterrupt included."""
    tmpname = f"{filepath}.tmp.{uuid.uuid4().hex[:16]}"
    try:
        with open(tmpname, "wb") as f:
            yield f
        os.replace(tmpname, filepath)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmpname)
        raise


def readonly(a, dtype) -> np.ndarray:
    """`a` as a C-contiguous, read-only array of `dtype` (a view where no copy is needed): the one form in which
    the package hands the arrays a compiled function only reads. numba compiles a function once for every distinct
    type of its arguments, and an array's layout and its read-only flag are part of its type. The world's step
    alone took 15 s to compile, and with its inputs in whatever form callers had (a scenario's read-only maps, a
    fresh writable table, a transposed action array), a test suite compiled it nine times."""
    view = np.ascontiguousarray(a, dtype=dtype).view()
    view.setflags(write=False)
    return view
