"""Fault injection: killed trainers, a full disk, torn and corrupt files, flipped checkpoint bits, two
writers. Every case ends in a clear message (exit code != 0, no traceback) or in a run that is, after
--resume, identical to one that was never interrupted."""

import dataclasses
import errno
import json
import os
import random
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import run_train, small_config

from uavbs_marl import checkpoint, experiment, rundir
from uavbs_marl.agents import registry
from uavbs_marl.config import load_config
from uavbs_marl.evaluate import main as evaluate_main

ROOT = Path(__file__).parent.parent
EPISODES = 512


def config(tmp_path: Path) -> Path:
    # no figures: what a fault may tear is the checkpoint, the metrics and the summary (the figures are drawn from
    # them afterwards, tests/test_plots.py's and test_fuzz.py's); two PNGs cost about a second of each run here
    return small_config(tmp_path, "[train]\ncheckpoint_every = 64\nfigures = false\n")


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory) -> Path:
    """One uninterrupted run of both learners: what every interrupted run must end up as."""
    tmp = tmp_path_factory.mktemp("reference")
    out = tmp / "run"
    assert run_train("--config", config(tmp), "--episodes", EPISODES, "--out", out) == 0
    return out


def deep_equal(a, b) -> bool:
    import torch

    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(deep_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(deep_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, torch.Tensor):
        return torch.equal(a, b)
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b, equal_nan=True)
    return a == b or (isinstance(a, float) and np.isnan(a) and np.isnan(b))


def assert_same_run(a: Path, b: Path) -> None:
    """metrics.csv byte for byte; checkpoints' states and headers and summary.json equal except the wall time."""
    assert (a / "metrics.csv").read_bytes() == (b / "metrics.csv").read_bytes()

    def no_wall(summary):
        for s in summary["learners"].values():
            s.pop("wall_time_s")
        return summary

    sa, sb = (no_wall(json.loads((d / "summary.json").read_text())) for d in (a, b))
    assert sa == sb
    cfg = load_config(a / "config.toml").to_dict()
    for kind in ("tabular", "dqn"):
        (state_a, head_a), (state_b, head_b) = (checkpoint.load(d, kind, cfg) for d in (a, b))
        head_a.pop("wall_time_s"), head_b.pop("wall_time_s")
        assert head_a == head_b and deep_equal(state_a, state_b), kind
    assert not list(b.glob("*.tmp"))


# ------------------------------------------------------------------------------------------ SIGKILL

KILLABLE = """
import os, signal, sys
import uavbs_marl.rundir as R
import uavbs_marl.experiment as E
import uavbs_marl.train as T

import dataclasses, uavbs_marl.agents.registry as REG
for k in ('tabular', 'dqn'):  # many appends and checkpoints: many moments to be cut in
    REG.LEARNERS[k] = dataclasses.replace(REG.LEARNERS[k], chunk=32)
left = [int(os.environ.get('KILL_AT', '0'))]

def tick():  # SIGKILL at the KILL_AT-th moment
    left[0] -= 1
    if left[0] == 0:
        os.kill(os.getpid(), signal.SIGKILL)

append = E.MetricsFile.append
def cut_append(self, kind, first, m):
    tick()  # before the rows
    if left[0] == 1:  # in the middle of the rows: half of them and a torn line reach the file
        append(self, kind, first, {k: v[: len(v) // 2] for k, v in m.items()})
        with self.path.open('a') as fh:
            fh.write(kind + ',%d,0.4' % (first + len(m['epsilon']) // 2))
        tick()
    append(self, kind, first, m)
E.MetricsFile.append = cut_append

replace = os.replace
def cut_replace(src, dst):  # an atomic write whose temporary file is complete, not yet renamed
    tick()
    replace(src, dst)
R.os.replace = cut_replace
sys.exit(T.main(sys.argv[1:] + ['--quiet']))
"""


def start_trainer(*args, kill_at: int = 0) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", KILLABLE] + [str(a) for a in args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, KILL_AT=str(kill_at)))


@pytest.mark.slow
def test_sigkill_at_random_moments_then_resume_is_identical(tmp_path, reference_run):
    rng = random.Random(9)
    run = tmp_path / "run"
    args = ["--config", config(tmp_path), "--episodes", EPISODES, "--out", run]
    for attempt in range(3):
        kill_at = rng.randint(1, 20)  # a run has about 55 such moments (chunks and files written)
        proc = start_trainer(*args, kill_at=kill_at)
        proc.communicate()
        assert proc.returncode == -signal.SIGKILL, (kill_at, proc.returncode)
        # as the sweep does: resume a run with config.toml, replace a marked leftover without it
        args = ["--resume", run] if (run / "config.toml").exists() else args + ["--force"] * ("--force" not in args)
    assert run_train("--resume", run) == 0
    assert_same_run(reference_run, run)


def test_two_writers_are_refused_and_a_killed_holder_does_not_block(tmp_path, capsys):
    run = tmp_path / "run"
    cfg = config(tmp_path)
    proc = start_trainer("--config", cfg, "--agent", "dqn", "--episodes", 10**6, "--out", run)
    try:
        assert proc.stdout.readline().startswith("run directory:")  # printed once the lock is held
        assert rundir.holder_pid(run) == proc.pid
        assert run_train("--resume", run) == 2
        assert f"in use by process {proc.pid}" in capsys.readouterr().err
        assert run_train("--config", cfg, "--agent", "dqn", "--episodes", 8, "--out", run, "--force") == 2
        assert f"in use by process {proc.pid}" in capsys.readouterr().err
        assert evaluate_main([str(run), "--episodes", "10"]) == 2
        assert f"in use by process {proc.pid}" in capsys.readouterr().err
        assert (run / "config.toml").exists() and not (run / "evaluation.json").exists()
    finally:
        proc.kill()
        proc.communicate()
    assert (run / rundir.LOCK).read_text().strip() == str(proc.pid)  # the dead holder's PID stays in the file
    assert rundir.holder_pid(run) is None
    rundir.open_existing(str(run), "--resume").close()  # what --resume does first: the lock is free


# ---------------------------------------------------------------------------------------- full disk


def small_chunks(monkeypatch, n: int):
    for kind in ("tabular", "dqn"):
        monkeypatch.setitem(registry.LEARNERS, kind, dataclasses.replace(registry.LEARNERS[kind], chunk=n))


def interrupt_at(monkeypatch, kind: str, first: int):
    """SIGINT to this process after metrics of `kind` from episode `first` are appended (chunks of 64)."""
    small_chunks(monkeypatch, 64)
    orig = experiment.MetricsFile.append

    def append(self, k, f, m):
        orig(self, k, f, m)
        if (k, f) == (kind, first):
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(experiment.MetricsFile, "append", append)


def test_full_disk_while_appending_metrics(tmp_path, monkeypatch, capsys, reference_run):
    run = tmp_path / "run"
    orig = experiment.MetricsFile.append
    calls = {"dqn": 0}

    def append(self, kind, first, m):
        if kind == "dqn":
            calls["dqn"] += 1
            if calls["dqn"] == 3:  # the disk fills up in the middle of a row
                with self.path.open("a") as fh:
                    fh.write("dqn,%d,0.51" % first)
                raise OSError(errno.ENOSPC, "No space left on device", str(self.path))
        orig(self, kind, first, m)

    monkeypatch.setattr(experiment.MetricsFile, "append", append)
    small_chunks(monkeypatch, 64)
    assert run_train("--config", config(tmp_path), "--episodes", EPISODES, "--out", run) == 1
    err = capsys.readouterr().err
    assert "disk is full" in err and "--resume" in err and "Traceback" not in err
    assert not (run / "summary.json").exists()
    monkeypatch.undo()
    assert run_train("--resume", run) == 0
    assert "torn last line" in capsys.readouterr().err
    assert_same_run(reference_run, run)


def test_full_disk_while_writing_a_checkpoint(tmp_path, monkeypatch, capsys, reference_run):
    run = tmp_path / "run"
    real_replace = os.replace
    fail = {"left": 2}

    def replace(src, dst):
        if str(dst).endswith("dqn.pt") and Path(dst).exists():
            fail["left"] -= 1
            if fail["left"] == 0:
                raise OSError(errno.ENOSPC, "No space left on device", str(src))
        real_replace(src, dst)

    monkeypatch.setattr(rundir.os, "replace", replace)
    small_chunks(monkeypatch, 64)  # a checkpoint every 64 episodes
    assert run_train("--config", config(tmp_path), "--episodes", EPISODES, "--out", run) == 1
    err = capsys.readouterr().err
    assert "disk is full" in err and "Traceback" not in err
    assert not list(run.glob("*.tmp"))
    monkeypatch.undo()
    checkpoint.load(run, "dqn", load_config(run / "config.toml").to_dict())  # the older one is intact
    assert run_train("--resume", run) == 0
    assert_same_run(reference_run, run)


# ------------------------------------------------------------------------------------ metrics.csv


@pytest.mark.parametrize("torn", ["dqn,400,0.5", "dqn,400\n", "tabular,3"])
def test_torn_metrics_line_is_dropped_on_resume(tmp_path, monkeypatch, capsys, reference_run, torn):
    run = tmp_path / "run"
    interrupt_at(monkeypatch, "dqn", 128)
    assert run_train("--config", config(tmp_path), "--episodes", EPISODES, "--out", run) == 130
    monkeypatch.undo()
    with (run / "metrics.csv").open("a") as fh:
        fh.write(torn)
    assert run_train("--resume", run) == 0
    assert "torn last line" in capsys.readouterr().err
    assert_same_run(reference_run, run)


def interrupted_run(tmp_path, monkeypatch) -> Path:
    run = tmp_path / "run"
    interrupt_at(monkeypatch, "dqn", 128)
    assert run_train("--config", config(tmp_path), "--episodes", EPISODES, "--out", run) == 130
    monkeypatch.undo()
    return run


def test_missing_metrics_is_refused_when_checkpoints_exist(tmp_path, monkeypatch, capsys):
    run = interrupted_run(tmp_path, monkeypatch)
    summary = (run / "summary.json").read_bytes()
    (run / "metrics.csv").unlink()
    assert run_train("--resume", run) == 2
    err = capsys.readouterr().err
    assert "metrics.csv is missing" in err and "--force" in err
    assert not (run / "metrics.csv").exists() and (run / "summary.json").read_bytes() == summary


@pytest.mark.parametrize("damage, message", [
    (lambda lines: lines[:5] + ["tabular,5,x,1,2,3,4,5,6,7\n"] + lines[6:], "line 6: unreadable row"),
    (lambda lines: lines[:5] + lines[15:], "where episode 4 comes next"),
    (lambda lines: lines[:5] + [lines[5].replace("tabular", "other")] + lines[6:], "not one of this run's"),
    (lambda lines: ["a,b\n"] + lines[1:], "header"),
    (lambda lines: [ln for ln in lines if not (ln.startswith("dqn,") and int(ln.split(",")[1]) >= 150)],
     "rows are missing"),
])
def test_corrupt_metrics_is_refused_and_left_alone(tmp_path, monkeypatch, capsys, damage, message):
    run = interrupted_run(tmp_path, monkeypatch)
    lines = (run / "metrics.csv").read_text().splitlines(keepends=True)
    bad = "".join(damage(lines))
    (run / "metrics.csv").write_text(bad)
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.name != rundir.LOCK}
    assert run_train("--resume", run) == 2
    err = capsys.readouterr().err
    assert message in err and ("--force" in err or "restore" in err) and "Traceback" not in err
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.name != rundir.LOCK} == before  # no stray .tmp


def test_binary_metrics_is_refused(tmp_path, monkeypatch, capsys):
    run = interrupted_run(tmp_path, monkeypatch)
    (run / "metrics.csv").write_bytes(b"\xff\xfe\x00garbage\n" * 10)
    assert run_train("--resume", run) == 2
    assert "metrics.csv" in capsys.readouterr().err
    assert not list(run.glob("*.tmp"))


# ------------------------------------------------------------------------------------ checkpoints


def flip_positions(data: bytes) -> list[int]:
    """Every byte of the checksum line, the payload's first and last 256 bytes, and 400 spread between."""
    head = data.index(b"\n") + 1
    n = len(data)
    spread = np.linspace(head, n - 1, 400).astype(int).tolist()
    return sorted(set(range(head + 1)) | set(range(head, min(n, head + 256))) | set(range(max(head, n - 256), n))
                  | set(spread))


@pytest.mark.parametrize("kind", ["tabular", "dqn"])  # the reference run's learners: one format each
def test_a_flipped_bit_anywhere_in_a_checkpoint_is_refused(reference_run, kind):
    path = checkpoint.checkpoint_path(reference_run, kind)
    data = path.read_bytes()
    assert checkpoint.unframe(data, path, kind)  # intact: verified
    positions = flip_positions(data)
    for i in positions:
        flipped = bytearray(data)
        flipped[i] ^= 1 << (i % 8)
        with pytest.raises(checkpoint.CheckpointError, match=path.name):
            checkpoint.unframe(bytes(flipped), path, kind)
    for cut in (data[:-1], data + b"\x00", data[: len(data) // 2]):
        with pytest.raises(checkpoint.CheckpointError):
            checkpoint.unframe(cut, path, kind)


@pytest.mark.parametrize("kind", ["tabular", "dqn"])
def test_flipped_checkpoint_is_refused_by_resume_and_evaluate(tmp_path, reference_run, capsys, kind):
    run = tmp_path / "run"
    run.mkdir()
    for p in reference_run.iterdir():
        if p.is_file() and p.name != rundir.LOCK:
            (run / p.name).write_bytes(p.read_bytes())
    path = checkpoint.checkpoint_path(run, kind)
    data = bytearray(path.read_bytes())
    data[len(data) * 2 // 3] ^= 0x10  # inside the payload: a tensor's or a table's bytes
    path.write_bytes(bytes(data))
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.name != rundir.LOCK}
    assert run_train("--resume", run) == 2
    err = capsys.readouterr().err
    assert "checksum" in err and path.name in err
    assert evaluate_main([str(run), "--episodes", "20"]) == 2
    assert "checksum" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.name != rundir.LOCK} == before  # summary.json kept


def test_checksum_scheme_serves_any_registered_format(tmp_path):
    checkpoint.register("toy", "toy.json", lambda header, state: json.dumps([header, state]).encode(),
                        lambda payload: tuple(json.loads(payload)))
    try:
        cfg = {"scenario": {"a": 1}, "env": {}, "toy": {"b": 2}}
        path = checkpoint.save(tmp_path, "toy", {"w": [1, 2]}, cfg, {"episode": 3})
        state, header = checkpoint.load(tmp_path, "toy", cfg)
        assert state == {"w": [1, 2]} and header["episode"] == 3
        data = bytearray(path.read_bytes())
        data[-3] ^= 1
        path.write_bytes(bytes(data))
        with pytest.raises(checkpoint.CheckpointError, match="checksum"):
            checkpoint.load(tmp_path, "toy", cfg)
    finally:
        checkpoint.unregister("toy")


def test_checkpoint_without_checksum_is_refused(tmp_path, reference_run):
    path = checkpoint.checkpoint_path(reference_run, "tabular")
    bare = checkpoint.unframe(path.read_bytes(), path, "tabular")  # what older versions wrote: the bare .npz
    (tmp_path / "tabular.npz").write_bytes(bare)
    with pytest.raises(checkpoint.CheckpointError, match="no checksum"):
        checkpoint.load(tmp_path, "tabular", {})


# ------------------------------------------------------------------------------ stop inside a chunk

STOP_INSIDE = (
    "import os, signal, sys\n"
    "import uavbs_marl.train as T\n"
    "from uavbs_marl.agents import dqn\n"
    "import dataclasses, uavbs_marl.agents.registry as R\n"
    "for k in ('tabular', 'dqn'): R.LEARNERS[k] = dataclasses.replace(R.LEARNERS[k], chunk=10**9)\n"  # one chunk
    # for the whole run: only a check inside can stop it
    "orig = dqn.DQNLearner.gradient_step\n"
    "def step(self, *a):\n"
    "    if self.grad_steps == 300: os.kill(os.getpid(), signal.SIGTERM)\n"
    "    return orig(self, *a)\n"
    "dqn.DQNLearner.gradient_step = step\n"
    "sys.exit(T.main(sys.argv[1:] + ['--quiet']))\n"
)


def test_stop_request_inside_a_chunk_is_honoured_and_resume_is_identical(tmp_path, reference_run):
    run = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-c", STOP_INSIDE, "--config", str(config(tmp_path)), "--episodes",
                           str(EPISODES), "--out", str(run)], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 130, proc.stderr
    assert "SIGTERM" in proc.stderr and "Traceback" not in proc.stderr
    dqn_summary = json.loads((run / "summary.json").read_text())["learners"]["dqn"]
    assert not dqn_summary["finished"] and dqn_summary["episodes"] < EPISODES  # stopped inside the one chunk
    assert run_train("--resume", run) == 0
    assert_same_run(reference_run, run)
