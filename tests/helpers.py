"""What more than one test file uses: the tiny scenarios and configs (each written once, here), the trainer's
command line in-process, a made-up finished run directory and its damages, and the scaled test deadline.

Imported as `from helpers import ...` (pytest puts tests/ on sys.path: the folder has no __init__.py)."""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).parent.parent

# ------------------------------------------------------------------ deadlines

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


def numba_warm_marker() -> Path:
    """Written by tests/warm_caches.py once numba's cache is warm, in the cache folder of the package's compiled
    sources (an edit of one of them: another folder, and a cold cache)."""
    import numba

    import uavbs_marl  # noqa: F401  (its import sets numba's cache folder)

    return Path(numba.config.CACHE_DIR) / ".warmed"


# ------------------------------------------------------------------ tiny configs (TOML) and scenarios

# The trainer's small config: 6 x 6, two users, one obstacle, T = 12 (a tabular run of 256 episodes: a second).
SMALL = """
[scenario]
name = "small"
width = 6
height = 6
flight_time = 12
users = [[1.0, 5.0], [5.0, 2.0]]
obstacles = [[2.0, 1.0, 4.0, 3.0, 20.0]]
landing = [[0, 0]]
cell_size = 3.0
[dqn]
n_envs = 8
"""

# The sweeps' tiny config: 4 x 4, two users, two landing cells, T = 6 (the sweep's --configs tiny).
TINY = """
[scenario]
name = "tiny"
width = 4
height = 4
flight_time = 6
users = [[1.0, 3.0], [3.0, 1.0]]
obstacles = []
landing = [[0, 0], [1, 0]]
cell_size = 3.0
"""


# SMALL's extra table for a run whose figures no test looks at: two PNGs cost about a second of each run here
NO_FIGURES = "[train]\nfigures = false\n"


def small_config(tmp_path: Path, extra: str = "") -> Path:
    """SMALL (and `extra`) written to tmp_path/small.toml."""
    path = tmp_path / "small.toml"
    path.write_text(SMALL + extra)
    return path


def tiny_config_dir(folder: Path) -> Path:
    """A --config-dir holding TINY as tiny.toml."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "tiny.toml").write_text(TINY)
    return folder


def small_scenario(**kw):
    """8 x 8 cells, two users, one obstacle, T = 20 (optimum 5.61, random flight 3.29)."""
    from uavbs_marl import Scenario

    base = dict(width=8, height=8, flight_time=20, users=[[2.0, 7.0], [7.0, 4.0]], obstacles=[[4, 1, 5, 3, 20.0]],
                altitude=5.0, name="small")
    base.update(kw)
    return Scenario(**base)


def tiny_3x3(T=4, landing=((0, 0), (1, 0)), **kw):
    """3 x 3 cells of 10 m, two users in opposite corners, no obstacle: small enough for brute force."""
    from uavbs_marl import Scenario

    return Scenario(width=3, height=3, flight_time=T, users=np.array([[0.2, 2.8], [2.9, 0.4]]),
                    obstacles=np.zeros((0, 5)), landing=np.array(landing), cell_size=10.0, snr_db=40.0,
                    name="tiny", **kw)


# ------------------------------------------------------------------ the trainer


def run_train(*args) -> int:
    """`python -m uavbs_marl.train ARGS --quiet`, in this process: its exit code."""
    from uavbs_marl.train import main as train_main

    return train_main([str(a) for a in args] + ["--quiet"])


# ------------------------------------------------------------------ a made-up run directory and its damages

def stopped_and_resumed(cfg, tmp_path: Path, monkeypatch, stop_at: int) -> Path:
    """Train `cfg` whole (into tmp_path/whole), and again (tmp_path/part) with a Ctrl-C once a chunk ends at
    `stop_at` episodes, then resume that run: returns the resumed run directory, after checking that its
    metrics.csv is byte-identical to the whole run's."""
    import signal

    from uavbs_marl import experiment

    assert experiment.run(cfg, tmp_path / "whole") is True
    real = experiment.LearnerRun.train

    def train_then_stop(self, n, **kw):  # the stop request Ctrl-C makes, after the chunk that ends at stop_at
        out = real(self, n, **kw)
        if self.learner.episode == stop_at:
            os.kill(os.getpid(), signal.SIGINT)
        return out

    monkeypatch.setattr(experiment.LearnerRun, "train", train_then_stop)
    assert experiment.run(cfg, tmp_path / "part") is False
    monkeypatch.setattr(experiment.LearnerRun, "train", real)
    assert experiment.resume(tmp_path / "part") is True
    assert (tmp_path / "part" / "metrics.csv").read_bytes() == (tmp_path / "whole" / "metrics.csv").read_bytes()
    return tmp_path / "part"


TRAJECTORY = [[0, 0], [0, 1], [0, 2], [0, 3], [0, 4], [1, 4], [2, 4], [1, 4], [0, 4], [0, 3], [0, 2], [0, 1], [0, 0]]


def fake_run(run_dir: Path, seed: int = 0) -> Path:
    """A finished run directory of the small config as the trainer writes it (its numbers made up, its files'
    formats the trainer's), in milliseconds instead of a training's minute."""
    from uavbs_marl import rundir

    run_dir.mkdir(parents=True)
    text = SMALL + f"[train]\nseed = {seed}\nagent = \"tabular\"\n"
    (run_dir / "config.toml").write_text(text)
    learner = {"episodes": 64, "env_steps": 768, "finished": True, "wall_time_s": 1.5, "mean_sum_rate": 0.79 + seed / 100,
               "reference_lower": 0.81, "reference_upper": 0.81, "fraction_of_reference": 0.97,
               "random_mean_sum_rate": 0.61, "normalised_score": 0.9, "certified_score": 0.9, "safety_activations": 3, "boundary_hits": 0, "collisions": 0, "landed": True,
               "trajectory": {"uav_0": TRAJECTORY}}
    summary = {"run": {"scenario": "small", "n_uavs": 1, "learners": ["tabular"], "variant": "-", "seed": seed,
                       "version": "0.1.0"},
               "reference": {"lower": 0.81, "upper": 0.81, "gap": 0.0, "lower_method": "single optimum",
                             "upper_method": "single optimum", "seconds": 0.1, "iterations": 0,
                             "trajectory": {"uav_0": TRAJECTORY}, "random_mean_sum_rate": 0.61},
               "learners": {"tabular": learner}}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    rows = "".join(f"tabular,{e},0.7,1.8,2,4,0,0.9,0.3,29.1\n" for e in range(64))
    (run_dir / "metrics.csv").write_text("learner,episode,mean_sum_rate,return,safety,bumps,collisions,epsilon,"
                                         "step_size,loss\n" + rows)
    (run_dir / rundir.MARKER).write_text(json.dumps({"format": rundir.MARKER_FORMAT}))
    return run_dir


DAMAGE = {
    "torn": lambda p, rnd: p.write_bytes(p.read_bytes()[: rnd.randrange(max(1, p.stat().st_size))]),
    "missing": lambda p, rnd: p.unlink(),
    "empty": lambda p, rnd: p.write_bytes(b""),
    "junk": lambda p, rnd: p.write_bytes(rnd.randbytes(rnd.randrange(1, 200))),
    "json junk": lambda p, rnd: p.write_text(rnd.choice(["[]", "{}", "null", '{"learners": 3}', '"x"', "1e999",
                                                         '{"reference": {}, "learners": {}}'])),
    "a folder": lambda p, rnd: (p.unlink(), p.mkdir()),
}


def damage(path: Path, kind: str, rnd) -> None:
    """A file's damage; a path made a folder by an earlier damage stays one (it has no bytes to tear)."""
    if path.is_file():
        DAMAGE[kind](path, rnd)


# ------------------------------------------------------------------ one result shared by the session's workers


def shared_root(tmp_path_factory) -> Path:
    """A folder every xdist worker of this session sees (the parent of the workers' own basetemps), or this
    process's basetemp without xdist."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


def made_once(tmp_path_factory, name: str, make) -> Path:
    """shared_root/name, made by make(path) once per session whichever worker asks first (the others wait on a
    lock, then read it). What make writes there is read only by the tests that share it. A make that fails is
    tried again by the next asker (no done mark), so each failing test still says why."""
    import fcntl

    root = shared_root(tmp_path_factory)
    path, done = root / name, root / f"{name}.done"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            if path.exists():
                import shutil

                shutil.rmtree(path)
            make(path)
            done.touch()
    return path


def plan_with_variants(folder: Path, keep: tuple[str, ...]) -> Path:
    """configs/sweep.toml with only the variants `keep`: a --plan of fewer runs."""
    text = (ROOT / "configs" / "sweep.toml").read_text()
    start = text.index("[variants]\n")
    end = text.index("\n[", start + 1)
    lines = [line for line in text[start:end].splitlines() if line == "[variants]" or line.split(" =")[0] in keep]
    assert len(lines) == 1 + len(keep), lines
    path = folder / "plan.toml"
    path.write_text(text[:start] + "\n".join(lines) + "\n" + text[end:])
    return path


# ------------------------------------------------------------------ the tiny sweep (tests/test_ray*.py, test_sweep_signals.py)

TINY_EPISODES = 200_000  # 10 checkpoints per run: a fault or a signal lands between two of them
TINY_ARGS = ["--configs", "tiny", "--learners", "tabular", "--quick", "--episodes", str(TINY_EPISODES),
             "--workers", "2"]
TINY_RUNS = [f"tiny__tabular__{v}__s0" for v in ("base", "assoc_all", "reward_own", "shared")]


def tiny_configs(tmp_path_factory) -> Path:
    """The session's --config-dir of TINY (one folder: the run directories' config.toml are then alike)."""
    return made_once(tmp_path_factory, "tiny_configs", tiny_config_dir)


def tiny_sweep(tmp_path_factory) -> tuple[Path, Path]:
    """(config dir, out) of the tiny sweep on the local backend, uninterrupted: run once a session (its four
    runs of 200,000 episodes are about a minute on a loaded machine) for every test that compares against it."""
    import subprocess
    import sys

    config_dir = tiny_configs(tmp_path_factory)

    def make(out: Path) -> None:
        cmd = [sys.executable, "-m", "uavbs_marl.sweep", *TINY_ARGS, "--config-dir", str(config_dir), "--out", str(out)]
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=scaled(900))
        assert proc.returncode == 0, proc.stdout + proc.stderr

    return config_dir, made_once(tmp_path_factory, "tiny_sweep", make)


# ------------------------------------------------------------------ commands, and run directories compared bit for bit

COMMAND_TIMEOUT = scaled(900)  # a generous limit of any one command (the tune test's took 240 s at a load of 4 to 6)


def sweep_cmd(*args) -> list[str]:
    import sys

    return [sys.executable, "-m", "uavbs_marl.sweep", *map(str, args)]


def run_command(cmd, **kw):
    """The command (its arguments made strings) in the repository, its output captured: the CompletedProcess."""
    import subprocess

    return subprocess.run(list(map(str, cmd)), cwd=ROOT, capture_output=True, text=True, timeout=COMMAND_TIMEOUT,
                          **kw)


def run_lines(stdout: str) -> list[str]:
    """The sweep's progress lines: one per run."""
    return [line for line in stdout.splitlines() if line.startswith("[")]


def state_of(path: Path) -> dict:
    """A checkpoint's learner state and episode (its wall time aside: it differs from run to run)."""
    from uavbs_marl import checkpoint
    from uavbs_marl.config import load_config

    kind = next(k for k, f in checkpoint.FORMATS.items() if f.filename == path.name)
    state, header = checkpoint.load(path.parent, kind, load_config(path.parent / "config.toml").to_dict())
    return {"episode": header["episode"], **state}


def same(x, y) -> bool:
    """Equal, bit for bit, through dicts, lists, arrays and tensors."""
    import torch

    if isinstance(x, dict):
        return isinstance(y, dict) and x.keys() == y.keys() and all(same(x[k], y[k]) for k in x)
    if isinstance(x, (list, tuple)):
        return type(x) is type(y) and len(x) == len(y) and all(map(same, x, y))
    if isinstance(x, torch.Tensor):
        return isinstance(y, torch.Tensor) and x.dtype == y.dtype and torch.equal(x, y)
    if isinstance(x, np.ndarray):
        return isinstance(y, np.ndarray) and x.dtype == y.dtype and np.array_equal(x, y)
    return x == y


def _differences(x, y, where="") -> list[str]:
    """Where two JSON values differ: a list of "path: x != y" (for an assertion's message)."""
    if isinstance(x, dict) and isinstance(y, dict):
        return [d for k in sorted(x.keys() | y.keys(), key=str)
                for d in _differences(x.get(k), y.get(k), f"{where}/{k}")]
    if isinstance(x, list) and isinstance(y, list) and len(x) == len(y):
        return [d for i, (u, v) in enumerate(zip(x, y)) for d in _differences(u, v, f"{where}[{i}]")]
    return [] if x == y else [f"{where}: {str(x)[:200]} != {str(y)[:200]}"]


def assert_same_runs(out: Path, ref: Path, names) -> None:
    """Bit for bit: config.toml and metrics.csv; the summary's results and the checkpoint's state (their wall
    times aside); each (learner, episode) row once."""
    for name in names:
        a, b = out / name, ref / name
        assert (a / ".uavbs-run").is_file() and not list(a.glob("*.tmp")), name
        for f in ("config.toml", "metrics.csv"):
            assert (a / f).read_bytes() == (b / f).read_bytes(), f"{name}/{f}"
        rows = [tuple(line.split(",")[:2]) for line in (a / "metrics.csv").read_text().splitlines()[1:]]
        assert len(rows) == len(set(rows)), name
        sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
        for s in (sa, sb):
            for v in s["learners"].values():
                assert v.pop("wall_time_s") > 0 and v["finished"] is True
        assert sa == sb, (name, _differences(sa, sb))
        assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir()), name
        for ckpt in [p for p in b.iterdir() if p.suffix in (".npz", ".pt")]:
            assert same(state_of(a / ckpt.name), state_of(ckpt)), f"{name}/{ckpt.name}"


# ------------------------------------------------------------------ PettingZoo's own tests

# Warnings PettingZoo's tests raise that are expected here, and why:
EXPECTED_WARNINGS = (
    # at t = 0 a UAV landing at (0, 0) observes (0, 0, 0): a real observation, not a bug
    "Observation numpy array is all zeros",
    # the API tests pass options={"options": 1} to check that reset takes options; we warn on unknown keys
    "unknown options ['options'] ignored",
)


def run_checked(fn, *args, **kwargs):
    """Run a PettingZoo test function and fail on any warning it raises that is not expected:
    PettingZoo reports most API problems as warnings, not errors."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fn(*args, **kwargs)
    bad = [str(w.message) for w in caught if not any(e in str(w.message) for e in EXPECTED_WARNINGS)]
    assert not bad, bad
