"""Numba's cache is keyed by the compiled sources, so an edit of the physics is never run stale.

Numba only checks a cached function's own file: the tabular loop inlines the world's step from
another file, and once kept running the old step after world.py changed (a new reward mode was
silently the old one in the table's runs). The cache folder now carries a hash of every such file.
"""

import shutil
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


def test_a_user_cache_dir_is_kept_as_the_base(monkeypatch, tmp_path):
    old = numba.config.CACHE_DIR
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    try:
        assert _numba_cache.configure() == str(tmp_path / f"numba-{_numba_cache.source_key()}")
    finally:
        numba.config.CACHE_DIR = old
