"""Numba's cache is keyed by the compiled sources, so an edit of the physics is never run stale.

Numba only checks a cached function's own file: the tabular loop inlines the world's step from
another file, and once kept running the old step after world.py changed (a new reward mode was
silently the old one in the table's runs). The cache folder now carries a hash of every such file.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numba

import uavbs_marl
from uavbs_marl import _numba_cache

PACKAGE = Path(uavbs_marl.__file__).parent


def test_every_module_with_cached_compiled_code_is_in_the_key():
    cached = sorted(str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py") if "cache=True" in p.read_text()
                    and p.name != "_numba_cache.py")
    assert cached == sorted(_numba_cache.SOURCES)


def test_cache_folder_is_named_by_the_sources(tmp_path):
    assert numba.config.CACHE_DIR.endswith("numba-" + _numba_cache.source_key())
    for name in _numba_cache.SOURCES:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(PACKAGE / name, tmp_path / name)
    assert _numba_cache.source_key(tmp_path) == _numba_cache.source_key()
    world = tmp_path / "envs" / "world.py"
    world.write_text(world.read_text() + "\n# an edit of the physics only\n")
    assert _numba_cache.source_key(tmp_path) != _numba_cache.source_key()


# a cached function compiled in a fresh process: how many of its signatures came from the cache, how many were compiled
HITS = """
import numpy as np
from uavbs_marl.references.optimal import single_path
single_path(np.zeros((2, 3, 3), dtype=np.int8), 1, 1)
print(sum(single_path.stats.cache_hits.values()), sum(single_path.stats.cache_misses.values()))
"""


def test_a_second_clone_of_the_same_sources_reads_the_first_ones_compiled_code(tmp_path):
    """CI clones main afresh: numba's own locator names a module's cache by its absolute path, so every clone
    compiled everything again. Two copies of the package at different paths share one cache folder."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    counts = []
    for clone in ("a", "b"):
        shutil.copytree(PACKAGE, tmp_path / clone / "uavbs_marl", ignore=shutil.ignore_patterns("__pycache__"))
        out = subprocess.run([sys.executable, "-c", HITS], cwd=tmp_path / clone, env={**env, "PYTHONPATH": "."},
                             capture_output=True, text=True, check=True).stdout
        counts.append(tuple(int(v) for v in out.split()))
    assert counts == [(0, 1), (1, 0)]
    assert [p.name for p in (tmp_path / "cache").iterdir()] == [f"numba-{_numba_cache.source_key()}"]


def test_a_user_cache_dir_is_kept_as_the_base(monkeypatch, tmp_path):
    old = numba.config.CACHE_DIR
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    try:
        assert _numba_cache.configure() == str(tmp_path / f"numba-{_numba_cache.source_key()}")
    finally:
        numba.config.CACHE_DIR = old
