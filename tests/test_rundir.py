"""The run directory is the project's own: what --force may replace, the lock, atomic writes, names,
and the command-line errors of train and evaluate (each a message and exit code 2, never a traceback)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import NO_FIGURES, SMALL, run_train, small_config

from uavbs_marl import rundir
from uavbs_marl.evaluate import main as evaluate_main

ROOT = Path(__file__).parent.parent


def snapshot(folder: Path) -> dict:
    """Every file under folder with its bytes (links as their targets)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_symlink():
            out[str(p.relative_to(folder))] = ("link", os.readlink(p))
        elif p.is_file():
            out[str(p.relative_to(folder))] = p.read_bytes()
    return out


@pytest.fixture
def scratch(tmp_path, monkeypatch):
    """A current directory holding a user's files (and a home directory elsewhere)."""
    cwd = tmp_path / "scratch"
    (cwd / "sub").mkdir(parents=True)
    (cwd / "notes.txt").write_text("mine")
    (cwd / "sub" / "data.bin").write_bytes(b"\x00\x01")
    monkeypatch.chdir(cwd)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    (tmp_path / "home").mkdir()
    (tmp_path / "home" / "dotfile").write_text("x")
    return cwd


@pytest.mark.parametrize("out, message", [
    ("", "is empty"),
    (".", "current directory"),
    ("sub/..", "current directory"),
    ("..", "current directory or one of its parents"),
    ("/", "root directory"),
    ("HOME", "home directory"),
    ("notes.txt", "is a file"),
    ("sub", "not a uavbs-marl run directory"),
])
def test_force_refuses_what_is_not_a_run_directory(scratch, capsys, out, message):
    before = snapshot(scratch.parent)
    out = os.environ["HOME"] if out == "HOME" else out
    assert run_train("--config", small_config(scratch.parent, NO_FIGURES), "--agent", "tabular", "--episodes", 8,
                     "--out", out, "--force") == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    after = snapshot(scratch.parent)
    after.pop("small.toml"), before.pop("small.toml", None)
    assert after == before  # nothing deleted, nothing written


def test_force_refuses_a_symlink_to_a_run_directory(tmp_path, capsys):
    run = tmp_path / "run"
    cfg = small_config(tmp_path, NO_FIGURES)
    assert run_train("--config", cfg, "--agent", "tabular", "--episodes", 8, "--out", run) == 0
    (tmp_path / "link").symlink_to(run)
    before = snapshot(run)
    assert run_train("--config", cfg, "--agent", "tabular", "--episodes", 8, "--out", tmp_path / "link", "--force") == 2
    assert "symbolic link" in capsys.readouterr().err
    assert snapshot(run) == before


def test_force_replaces_a_run_directory_without_following_links_out(tmp_path):
    run, outside = tmp_path / "run", tmp_path / "outside"
    outside.mkdir()
    (outside / "keep.txt").write_text("keep")
    cfg = small_config(tmp_path, NO_FIGURES)
    assert run_train("--config", cfg, "--agent", "tabular", "--episodes", 16, "--out", run) == 0
    assert rundir.is_marked(run)
    (run / "link_to_outside").symlink_to(outside)
    (run / "nested").mkdir()
    (run / "nested" / "link").symlink_to(outside / "keep.txt")
    assert run_train("--config", cfg, "--agent", "tabular", "--episodes", 8, "--out", run, "--force") == 0
    assert (outside / "keep.txt").read_text() == "keep"
    assert not (run / "link_to_outside").exists() and not (run / "nested").exists()
    assert json.loads((run / "summary.json").read_text())["learners"]["tabular"]["episodes"] == 8


def test_marker_is_written_first_and_a_crash_leftover_may_be_replaced(tmp_path):
    # What the sweep relies on: a marked directory without config.toml is replaced by --force.
    leftover = tmp_path / "run"
    rundir.create(str(leftover), force=False).close()
    assert [p.name for p in leftover.iterdir() if p.name != rundir.LOCK] == [rundir.MARKER]
    marker = json.loads((leftover / rundir.MARKER).read_text())
    assert marker["format"] == rundir.MARKER_FORMAT and "version" in marker and "created" in marker
    (leftover / "metrics.csv").write_text("half")
    assert run_train("--config", small_config(tmp_path, NO_FIGURES), "--agent", "tabular", "--episodes", 8,
                     "--out", leftover, "--force") == 0


def test_scenario_name_cannot_lead_out_of_runs(scratch):
    cfg = small_config(scratch.parent, NO_FIGURES).read_text().replace('name = "small"', 'name = "../../../x/y"')
    (scratch / "evil.toml").write_text(cfg)
    assert run_train("--config", "evil.toml", "--agent", "tabular", "--episodes", 8) == 0
    made = [p for p in (scratch / "runs").iterdir()]
    assert len(made) == 1 and made[0].parent == scratch / "runs" and ".." not in made[0].name
    assert not (scratch.parent.parent / "x").exists() and not (scratch.parent / "x").exists()
    for name in ("..", ".", "a/b", "/abs", "x\x00y", ""):
        part = rundir.default_path(name, 1, 0)
        assert part.parent == Path("runs") and part.name not in ("", ".", "..") and "/" not in part.name


def test_out_that_is_unwritable_is_a_message(tmp_path, capsys):
    target = Path("/proc/uavbs-marl-test/run")  # even root cannot create a folder in /proc
    if not Path("/proc/self").exists():
        pytest.skip("no /proc")
    assert run_train("--config", small_config(tmp_path, NO_FIGURES), "--agent", "tabular", "--episodes", 8, "--out", target) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "cannot be created" in err and "Traceback" not in err


# ------------------------------------------------------------------------------------------ the lock


def test_a_locked_run_directory_is_refused_naming_the_holder(tmp_path, capsys):
    run = tmp_path / "run"
    cfg = small_config(tmp_path, NO_FIGURES)
    assert run_train("--config", cfg, "--agent", "tabular", "--episodes", 16, "--out", run) == 0
    before = snapshot(run)
    lock = rundir.RunLock(run, "test")  # another open file description: flock conflicts as between processes
    try:
        assert rundir.holder_pid(run) == os.getpid()
        assert run_train("--resume", run) == 2
        assert f"in use by process {os.getpid()}" in capsys.readouterr().err
        assert run_train("--config", cfg, "--agent", "tabular", "--episodes", 8, "--out", run, "--force") == 2
        assert f"process {os.getpid()}" in capsys.readouterr().err
        assert evaluate_main([str(run), "--episodes", "10"]) == 2
        assert f"process {os.getpid()}" in capsys.readouterr().err
        del before[rundir.LOCK]
        now = snapshot(run)
        del now[rundir.LOCK]
        assert now == before
    finally:
        lock.release()
    assert rundir.holder_pid(run) is None
    assert evaluate_main([str(run), "--episodes", "10"]) == 0


def test_a_stale_lock_file_does_not_block(tmp_path):
    run = tmp_path / "run"
    cfg = small_config(tmp_path, NO_FIGURES)
    assert run_train("--config", cfg, "--agent", "tabular", "--episodes", 16, "--out", run) == 0
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (run / rundir.LOCK).write_text(dead.stdout)  # the PID of a process that is gone
    assert rundir.holder_pid(run) is None
    assert run_train("--resume", run) == 0
    assert (run / rundir.LOCK).read_text().strip() == str(os.getpid())


def test_status_is_running_while_the_lock_is_held_and_finished_wins(tmp_path):
    run = tmp_path / "run"
    assert rundir.status(run) == rundir.NEW
    run.mkdir()
    (run / rundir.CONFIG).write_text("")
    assert rundir.status(run) == rundir.INTERRUPTED
    lock = rundir.RunLock(run, "test")
    try:
        assert rundir.status(run) == rundir.RUNNING and rundir.holder_pid(run) == os.getpid()
        os.ftruncate(lock.fd, 0)  # a holder that has not written its PID yet: held all the same
        assert rundir.status(run) == rundir.RUNNING and rundir.holder_pid(run) == rundir.NO_PID
        # a trainer draws a finished run's figures under its lock: the run is finished, not running
        (run / rundir.SUMMARY).write_text(json.dumps({"learners": {"dqn": {"finished": True}}}))
        assert rundir.status(run) == rundir.FINISHED
    finally:
        lock.release()
    (run / rundir.SUMMARY).write_text(json.dumps({"learners": {"dqn": {"finished": False}}}))
    assert rundir.status(run) == rundir.INTERRUPTED


# ------------------------------------------------------------------------- the files, from the registry


@pytest.fixture
def plugin_learner():
    """A learner registered from outside the package (as an entry point's would be), unregistered after."""
    from uavbs_marl.agents import registry

    spec = registry.register(registry.LearnerSpec("toyfile", registry.get("tabular").config, lambda *a: None, 8,
                                                  "torch", "toy"))
    yield spec
    registry.unregister(spec.name)


def test_every_registered_learners_checkpoint_is_a_run_file_and_travels(tmp_path, plugin_learner):
    from uavbs_marl import checkpoint, distributed

    ours = ("tabular.npz", "dqn.pt", "vdn.pt", "qmix.pt", "toyfile.pt")
    assert set(ours) <= set(rundir.checkpoint_files())
    assert {k: f.filename for k, f in checkpoint.FORMATS.items()} == rundir.CHECKPOINT_FILES  # one registration
    assert set(ours) <= set(rundir.run_files()) and set(ours) <= set(rundir.resume_files())
    snap = distributed.snapshot_files()
    assert snap[0] == rundir.CONFIG and snap[-1] == rundir.SUMMARY and set(ours) <= set(snap)

    # a killed writer's leftovers of every learner's checkpoint go when the directory is opened
    run = tmp_path / "run"
    rundir.create(str(run), force=False).close()
    (run / rundir.CONFIG).write_text("")
    for name in ours:
        (run / f"{name}.tmp").write_bytes(b"torn")
    rundir.open_existing(str(run), "--resume").close()
    assert not list(run.glob("*.tmp"))

    # the Ray backend streams a new checkpoint of any learner, and a resume elsewhere gets it
    for name in ours:
        (run / name).write_bytes(name.encode())
    watcher = distributed._Watcher(run)
    (run / "vdn.pt").write_bytes(b"newer")
    assert watcher.checkpoint_written() and set(watcher.snapshot()["files"]) == {"vdn.pt"}
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    distributed._unpack(distributed.pack(run), elsewhere)
    assert {p.name: p.read_bytes() for p in elsewhere.iterdir()} == {
        p.name: p.read_bytes() for p in run.iterdir() if p.name in (rundir.CONFIG, *ours)}


# ------------------------------------------------------------------------------------ atomic writes


def test_atomic_write_leaves_the_old_file_on_failure(tmp_path):
    path = tmp_path / "summary.json"
    rundir.atomic_write(path, "old")

    class Boom(Exception):
        pass

    with pytest.raises(Boom):
        with rundir.atomic_open(path, "w") as fh:
            fh.write("new, half")
            raise Boom
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]
    rundir.atomic_write(path, b"new")
    assert path.read_bytes() == b"new" and sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


def test_leftover_temporary_files_are_removed_on_resume(tmp_path):
    run = tmp_path / "run"
    assert run_train("--config", small_config(tmp_path, NO_FIGURES), "--agent", "tabular", "--episodes", 16, "--out", run) == 0
    for name in ("metrics.csv.tmp", "tabular.npz.tmp", "metrics.tmp"):  # a SIGKILL during a write
        (run / name).write_text("half")
    (run / "user.tmp").write_text("not ours")
    assert run_train("--resume", run) == 0
    assert sorted(p.name for p in run.glob("*tmp")) == ["user.tmp"]


# ---------------------------------------------------------------------------------- input errors


def test_device_cuda_without_gpu_is_refused_before_training(tmp_path, capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    out = tmp_path / "run"
    assert run_train("--config", small_config(tmp_path, NO_FIGURES), "--agent", "dqn", "--episodes", 8, "--device", "cuda",
                     "--out", out) == 2
    err = capsys.readouterr().err
    assert "--device" in err and "cuda" in err and "Traceback" not in err
    assert not out.exists()  # checked before anything was made
    # evaluate: --device, and a run trained elsewhere (here: config says cuda) evaluates on the CPU
    assert run_train("--config", small_config(tmp_path, NO_FIGURES), "--agent", "dqn", "--episodes", 16, "--out", out) == 0
    text = (out / "config.toml").read_text().replace('device = "cpu"', 'device = "cuda"')
    (out / "config.toml").write_text(text)
    assert evaluate_main([str(out), "--episodes", "20", "--device", "cuda"]) == 2
    assert "--device" in capsys.readouterr().err
    assert evaluate_main([str(out), "--episodes", "20"]) == 0  # default cpu


@pytest.mark.parametrize("args, message", [
    (["--seed", "-1"], "--seed = -1"),
    (["--seed", str(2**63)], "--seed"),
    (["--episodes", "1000000000"], "--episodes = 1000000000"),
    (["--episodes", "0"], "--episodes = 0"),
])
def test_evaluate_flags_are_checked_and_named(tmp_path, capsys, args, message):
    out = tmp_path / "run"
    assert run_train("--config", small_config(tmp_path, NO_FIGURES), "--agent", "tabular", "--episodes", 8, "--out", out) == 0
    capsys.readouterr()
    assert evaluate_main([str(out)] + args) == 2
    err = capsys.readouterr().err
    assert message in err and "n_envs" not in err and "Traceback" not in err
    assert not (out / "evaluation.json").exists()


def test_reference_equal_to_random_gives_an_undefined_score(tmp_path):
    # No path loss and no shadow: every position has the same rate, so the optimum equals random moves.
    flat = SMALL.replace("cell_size = 3.0", "cell_size = 3.0\npathloss_exponent = 0.0\nshadow_attenuation = 1.0")
    flat += NO_FIGURES
    (tmp_path / "flat.toml").write_text(flat)
    out = tmp_path / "run"
    assert run_train("--config", tmp_path / "flat.toml", "--episodes", 16, "--out", out) == 0
    summary = json.loads((out / "summary.json").read_text())
    ref = summary["reference"]
    assert ref["lower"] == pytest.approx(ref["random_mean_sum_rate"], rel=1e-12)
    for s in summary["learners"].values():
        assert s["normalised_score"] is None and s["certified_score"] is None
        assert s["fraction_of_reference"] == pytest.approx(1.0)
