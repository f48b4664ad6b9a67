"""A sweep under signals, end to end: SIGTERM, Ctrl-C (once and twice) and SIGKILL to a running sweep stop every
trainer it started, and a rerun ends with every run's metrics.csv byte-identical to an uninterrupted sweep's, each
(learner, episode) once. Also: a run directory locked by a live trainer is left alone, a corrupt summary.json is
resumed from, and bad flags get messages. Tiny config, 10 chunks of tabular episodes per run: seconds per sweep."""

import fcntl
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import TINY_ARGS, TINY_EPISODES, TINY_RUNS, scaled, tiny_configs, tiny_sweep

from uavbs_marl import executor, plans, rundir, sweep

ROOT = Path(__file__).parent.parent
EPISODES = TINY_EPISODES  # 10 chunks of the trainer's: a signal lands mid-run, between two checkpoints
ARGS = TINY_ARGS
RUNS = TINY_RUNS
TIMEOUT = scaled(120)  # UAVBS_TEST_TIMEOUT_SCALE multiplies it on a slow machine


def sweep_args(config_dir: Path, out: Path) -> list[str]:
    return ARGS + ["--config-dir", str(config_dir), "--out", str(out)]


def run_sweep(config_dir: Path, out: Path) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "uavbs_marl.sweep", *sweep_args(config_dir, out)]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=TIMEOUT)


@pytest.fixture(scope="module")
def config_dir(tmp_path_factory) -> Path:
    return tiny_configs(tmp_path_factory)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> Path:
    """The tiny sweep uninterrupted: made once a session, and shared with tests/test_ray_faults.py."""
    out = tiny_sweep(tmp_path_factory)[1]
    assert_rows_once(out)
    return out


def _stat(pid: int) -> list[str] | None:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text[text.rindex(")") + 2:].split()  # state, ppid, pgrp, ...


def alive(pid: int) -> bool:
    """Running (a zombie is not: it is only waiting for its parent to read its exit status)."""
    fields = _stat(pid)
    return fields is not None and fields[0] not in ("Z", "X")


def children(pid: int) -> list[int]:
    return [int(p.name) for p in Path("/proc").iterdir()
            if p.name.isdigit() and (f := _stat(int(p.name))) and int(f[1]) == pid]


def launched(pid: int) -> set[str]:
    """The runs whose trainers the sweep `pid` has started: one just launched may not have made its run directory
    yet on a busy machine, but its command line names it."""
    names = set()
    for child in children(pid):
        try:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        names |= {name for name in RUNS if name in cmdline}
    return names


def processes_naming(path: Path) -> list[int]:
    """Live processes whose command line names `path` (a trainer of that sweep, wherever it was reparented)."""
    found = []
    for p in Path("/proc").iterdir():
        try:
            cmdline = (p / "cmdline").read_bytes() if p.name.isdigit() else b""
        except OSError:
            continue
        if str(path).encode() in cmdline and int(p.name) != os.getpid() and alive(int(p.name)):
            found.append(int(p.name))
    return found


def start_until_training(config_dir: Path, out: Path) -> tuple[subprocess.Popen, list[int]]:
    """A sweep in the background, returned once a trainer has written its first chunk's rows; with the PIDs of
    the trainers it runs then."""
    cmd = [sys.executable, "-m", "uavbs_marl.sweep", *sweep_args(config_dir, out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + TIMEOUT
    while not any(p.stat().st_size > 4096 for p in out.glob("*/metrics.csv")):
        assert proc.poll() is None and time.monotonic() < deadline, "the sweep ended before any training"
        time.sleep(0.02)
    trainers = children(proc.pid)
    assert trainers and all(b"uavbs_marl.train" in Path(f"/proc/{p}/cmdline").read_bytes() for p in trainers)
    # each in a process group of its own, which the sweep signals as a whole
    assert all(int(_stat(p)[2]) == p for p in trainers)
    return proc, trainers


def assert_rows_once(out: Path) -> None:
    for name in RUNS:
        lines = (out / name / "metrics.csv").read_text().splitlines()
        assert [tuple(line.split(",")[:2]) for line in lines[1:]] == [("tabular", str(e)) for e in range(EPISODES)]


def assert_same_as(out: Path, reference: Path) -> None:
    assert_rows_once(out)
    for name in RUNS:
        assert (out / name / "metrics.csv").read_bytes() == (reference / name / "metrics.csv").read_bytes(), name
        ours, theirs = (json.loads((d / name / "summary.json").read_text())["learners"]["tabular"]
                        for d in (out, reference))
        assert (ours["episodes"], ours["mean_sum_rate"], ours["finished"]) == (
            theirs["episodes"], theirs["mean_sum_rate"], True)


def assert_none_left(trainers: list[int], out: Path) -> None:
    assert not [p for p in trainers if alive(p)], "a trainer outlived its sweep"
    assert not processes_naming(out), "a trainer of the sweep still runs"


def midway(out: Path) -> list[str]:
    """Runs stopped between their start and their end, with a checkpoint to resume from."""
    found = []
    for name in RUNS:
        summary, _ = rundir.read_summary(out / name)
        s = (summary or {"learners": {}})["learners"].get("tabular", {})
        if 0 < s.get("episodes", 0) < EPISODES and (out / name / "tabular.npz").exists():
            found.append(name)
    return found


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
@pytest.mark.slow
def test_a_stop_signal_checkpoints_every_trainer_and_the_rerun_matches(sig, config_dir, uninterrupted, tmp_path):
    out = tmp_path / "sweep"
    proc, trainers = start_until_training(config_dir, out)
    # the sweep frozen while the runs it has started are listed and the signal is sent: it can start nothing in
    # between (its trainers go on: on a loaded machine one may finish meanwhile, and that is no error)
    os.kill(proc.pid, signal.SIGSTOP)
    started = {p.name for p in out.iterdir() if p.name in RUNS} | launched(proc.pid)
    proc.send_signal(sig)
    os.kill(proc.pid, signal.SIGCONT)
    stdout, stderr = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == 128 + sig, stdout + stderr
    assert "Traceback" not in stdout + stderr
    assert f"{sig.name}: sweep stopped" in stderr
    assert "Resume with: " + shlex.join(["python", "-m", "uavbs_marl.sweep", *sweep_args(config_dir, out)]) in stderr
    assert "stopped at episode" in stdout
    assert_none_left(trainers, out)
    entry = executor.timings(out)[-1]
    assert entry["interrupted"] == sig.name and entry["done"] + entry["left"] == len(RUNS) and entry["left"] > 0
    assert set(midway(out)) <= set(entry["stopped"]) and midway(out)  # the rerun resumes these, not restarts them
    # nothing was started after the signal: the runs that had not started have no directory
    # (a trainer launched just before it may have been stopped before it made its run directory)
    assert {p.name for p in out.iterdir() if p.name in RUNS} <= started and set(entry["stopped"]) <= started
    if sig == signal.SIGINT:
        return  # the same state as after SIGTERM; a rerun after Ctrl-C is the next test's
    rerun = run_sweep(config_dir, out)
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    assert_same_as(out, uninterrupted)


@pytest.mark.slow
def test_a_second_ctrl_c_kills_the_trainers_and_the_rerun_matches(config_dir, uninterrupted, tmp_path):
    out = tmp_path / "sweep"
    proc, trainers = start_until_training(config_dir, out)
    for pid in trainers:  # frozen: the first Ctrl-C's SIGTERM waits, as in a trainer that does not stop
        os.kill(pid, signal.SIGSTOP)
    proc.send_signal(signal.SIGINT)
    first = [proc.stderr.readline() for _ in range(2)]  # Python merges a signal into one still being handled
    assert "starting no new run; 2 running trainer(s)" in first[1]
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == 130 and "Traceback" not in stdout + stderr
    assert "asked again: killing 2 trainer(s) (SIGKILL to each process group)" in stderr
    assert stdout.count("stopped by SIGKILL") == 2
    assert_none_left(trainers, out)
    rerun = run_sweep(config_dir, out)  # from each run's last checkpoint; rows past it are dropped
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    assert_same_as(out, uninterrupted)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_trainers_of_a_killed_sweep_checkpoint_and_stop(config_dir, tmp_path):
    out = tmp_path / "sweep"
    proc, trainers = start_until_training(config_dir, out)
    proc.kill()
    proc.communicate(timeout=TIMEOUT)
    deadline = time.monotonic() + 60
    while [p for p in trainers if alive(p)] and time.monotonic() < deadline:
        time.sleep(0.05)
    assert_none_left(trainers, out)
    assert midway(out)  # they stopped as on SIGTERM, with a checkpoint: the first test's rerun resumes from that
    assert all("SIGTERM: stopping and writing a checkpoint" in (out / "_logs" / f"{name}.log").read_text()
               for name in midway(out))


@pytest.mark.slow
def test_a_locked_run_is_left_alone_and_a_corrupt_summary_is_resumed_from(config_dir, uninterrupted, tmp_path):
    out = tmp_path / "sweep"
    locked, corrupt = out / RUNS[0], out / RUNS[1]
    locked.mkdir(parents=True)
    (locked / "config.toml").write_text("# another trainer's run\n")
    (locked / ".lock").write_text(f"{os.getpid()}\n")
    fd = os.open(locked / ".lock", os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)  # as the trainer holding it would
    before = {p.name: p.read_bytes() for p in locked.iterdir()}
    shutil.copytree(uninterrupted / RUNS[1], corrupt)
    (corrupt / "summary.json").write_text('{"learners": {"tabular": {"epis')  # torn mid-write
    try:
        proc = run_sweep(config_dir, out)
    finally:
        os.close(fd)
    assert proc.returncode == 1 and "Traceback" not in proc.stdout + proc.stderr
    assert f"LOCKED by a running trainer (PID {os.getpid()})" in proc.stdout
    assert "1 locked by another trainer" in proc.stdout
    assert {p.name: p.read_bytes() for p in locked.iterdir()} == before  # not raced: untouched
    assert "summary.json is unreadable" in proc.stdout and "resumed from the checkpoint" in proc.stdout
    assert all(rundir.status(out / name) == "finished" for name in RUNS[1:])
    for name in RUNS[1:]:
        assert (out / name / "metrics.csv").read_bytes() == (uninterrupted / name / "metrics.csv").read_bytes()
    assert executor.timings(out)[-1]["locked"] == 1


def test_holder_pid_names_the_live_holder(tmp_path):
    assert rundir.holder_pid(tmp_path / "none") is None
    (tmp_path / ".lock").write_text("4242\n")
    assert rundir.holder_pid(tmp_path) is None  # a stale lock file: its trainer is gone
    fd = os.open(tmp_path / ".lock", os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        assert rundir.holder_pid(tmp_path) == 4242
        assert rundir.holder_pid(tmp_path) == 4242  # asking took nothing
    finally:
        os.close(fd)
    assert rundir.holder_pid(tmp_path) is None


@pytest.mark.parametrize("text", ['{"learners": {"tab', "[]", '{"learners": {"tabular": 3}}', "\xff\xfe"])
def test_status_of_a_corrupt_summary_is_interrupted_with_a_message(tmp_path, text):
    d = tmp_path / "r"
    d.mkdir()
    (d / "summary.json").write_bytes(text.encode("latin-1"))
    assert rundir.status(d) == "new"
    (d / "config.toml").write_text("")
    assert rundir.status(d) == "interrupted"
    summary, problem = rundir.read_summary(d)
    assert summary is None and "summary.json" in problem


def test_bad_flags_and_inputs_get_messages(tmp_path, capsys):
    (tmp_path / "bad.toml").write_text("[scenario]\nwidth = -3\n")
    (tmp_path / "file").write_text("")
    for args, message in ((["--episodes", "0"], "--episodes"),
                          (["--configs", "bad", "--config-dir", str(tmp_path)], "width"),
                          (["--quick", "--out", str(tmp_path / "file")], "--out")):
        assert sweep.main(args) == 2
        assert message in capsys.readouterr().err
    assert (tmp_path / "file").read_text() == ""


def test_a_trainer_that_ignores_the_stop_is_killed_after_the_grace_and_nothing_new_starts(monkeypatch, tmp_path,
                                                                                           capsys):
    """The loop itself on the local backend, with stand-ins for trainers that ignore SIGTERM: the stop comes once two
    have started."""
    interrupt, started = executor.Interrupt(), []

    class Stubborn(executor.LocalBackend):
        def launch(self, launch):
            code = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); print(flush=True); time.sleep(60)"
            proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, start_new_session=True)
            proc.stdout.readline()  # SIGTERM is ignored from here on
            started.append(proc)
            if len(started) == 2:
                interrupt.signum = signal.SIGTERM
            return executor.Job.of(launch, proc)

    def prepare(run, out, config_dir, plan=None):
        return executor.Launch(run, ["unused"], out / run.name, None, out / "log")

    monkeypatch.setattr(executor, "STOP_GRACE_S", 0.5)
    chains = [[plans.Run("tiny", "tabular", v, 0, 10)] for v in ("base", "assoc_all", "reward_own")]
    counts = executor.run_chains(chains, tmp_path, tmp_path, workers=2, interrupt=interrupt, backend=Stubborn(),
                                 prepare=prepare)
    assert len(started) == 2 and [p.returncode for p in started] == [-signal.SIGKILL] * 2
    # (in the order their ends were read: either may come first)
    assert sorted(counts["stopped"]) == sorted(c[0].name for c in chains[:2]) and counts["done"] == 0
    err = capsys.readouterr()
    assert "still running after 0.5 s: killing 2 trainer(s)" in err.err
    assert err.out.count("stopped by SIGKILL") == 2
    for p in started:
        p.stdout.close()
