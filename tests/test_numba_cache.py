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
import numpy as np
import pytest

import uavbs_marl
from uavbs_marl import Scenario, _numba_cache
from uavbs_marl.envs.world import World, action_masks, reset_batch, step_batch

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


def test_the_worlds_kernels_compile_once_whatever_form_their_arrays_come_in():
    """numba compiles a function again for each new argument type, an array's layout and read-only flag included
    (the world's step: 15 s each). Actions sliced, transposed, read-only or of another integer type, and scenarios
    whose tables are read-only or fresh (standing or walking users, shared links), all reach one compiled form."""
    def fly(world, actions):
        world.reset(seed=0)
        world.step(actions)
        world.action_masks()

    fly(World(Scenario.paper(), 2), np.zeros((2, 1), dtype=np.int64))
    kernels = (step_batch, reset_batch, action_masks)
    compiled = [len(k.signatures) for k in kernels]
    read_only = np.zeros((2, 1), dtype=np.int64)
    read_only.setflags(write=False)
    for actions in (np.zeros((1, 2), dtype=np.int32).T, read_only, np.zeros((2, 3), dtype=np.int64)[:, 1:2]):
        fly(World(Scenario.paper(), 2), actions)
    for sc in (Scenario.load(PACKAGE.parent / "configs" / "street_n2.toml"), Scenario.paper().with_n_uavs(2).replace(links="shared")):
        fly(World(sc, 2), np.zeros((2, 2), dtype=np.int64))
    assert [len(k.signatures) for k in kernels] == compiled


# Two ways in: an index that does not unpickle (cut short: both files half written) and an index that reads with data
# that does not (random .nbc). Random bytes in the index too fail where cut short does, in the index's unpickling.
@pytest.mark.parametrize("damage", ["random .nbc", "cut short"])
def test_an_unreadable_cache_entry_is_dropped_said_and_compiled_again(tmp_path, damage):
    """Issue 42: .nbc/.nbi files of random bytes stopped a run with an UnpicklingError traceback. Each unreadable
    entry is dropped with one line, the function compiled again and cached anew; no temporary file is left."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def hits():
        proc = subprocess.run([sys.executable, "-c", HITS], env=env, capture_output=True, text=True)
        assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
        return tuple(int(v) for v in proc.stdout.split()), proc.stderr

    assert hits() == ((0, 1), "")
    files = sorted(p for p in (tmp_path / "cache").rglob("*.single_path-*") if p.suffix in (".nbi", ".nbc"))
    assert {p.suffix for p in files} == {".nbi", ".nbc"}
    rng = np.random.default_rng(0)
    for path in files:
        if damage == "cut short":
            path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
        elif path.suffix == ".nbc":
            path.write_bytes(rng.integers(0, 256, path.stat().st_size, dtype=np.uint8).tobytes())
    counts, err = hits()
    assert counts == (0, 1)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("numba cache: ") and "compiling" in lines[0] and "single_path" in lines[0]
    assert hits() == ((1, 0), "")  # cached anew
    assert not [p for p in (tmp_path / "cache").rglob("*") if ".tmp" in p.name]


def test_a_failed_cache_write_leaves_no_temporary_file(tmp_path):
    from numba.core.caching import IndexDataCacheFile

    cache_file = IndexDataCacheFile(str(tmp_path), "f-1.py311", ("stamp", 1))
    with pytest.raises(KeyboardInterrupt), cache_file._open_for_write(str(tmp_path / "f-1.py311.nbi")) as f:
        f.write(b"half")
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []
