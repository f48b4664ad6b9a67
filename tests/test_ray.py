"""The sweep on Ray (`--backend ray`), end to end: the same run directories as the local backend, and nothing lost
when a worker process or a node dies, or the driver is stopped. A real multi-node cluster on 127.0.0.1
(ray.cluster_utils.Cluster: a head and a second node, each its own raylet), started and torn down in the test.
Tiny tabular runs (seconds each) except the --quick plan's comparison, whose runs are cut to 256 episodes."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import scaled

ray = pytest.importorskip("ray", reason="Ray is not installed: pip install -e '.[ray]' (CI installs it)")

from uavbs_marl import distributed  # noqa: E402  (after the skip: without Ray this module has nothing to test)

ROOT = Path(__file__).parent.parent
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
EPISODES = 200_000  # 10 checkpoints per run: a fault lands between two of them
TINY_ARGS = ["--configs", "tiny", "--learners", "tabular", "--quick", "--episodes", str(EPISODES), "--workers", "2"]
RUNS = [f"tiny__tabular__{v}__s0" for v in ("base", "assoc_all", "reward_own", "shared")]
TIMEOUT = scaled(900)  # a generous limit of any one command (the tune test's took 240 s at a load of 4 to 6)


def sweep_cmd(*args) -> list[str]:
    return [sys.executable, "-m", "uavbs_marl.sweep", *map(str, args)]


def run(cmd, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(list(map(str, cmd)), cwd=ROOT, capture_output=True, text=True, timeout=TIMEOUT, **kw)


@pytest.fixture(scope="module")
def config_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("configs")
    (d / "tiny.toml").write_text(TINY)
    return d


@pytest.fixture(scope="module")
def reference(config_dir, tmp_path_factory) -> Path:
    """The tiny sweep on the local backend, uninterrupted."""
    out = tmp_path_factory.mktemp("local") / "sweep"
    proc = run(sweep_cmd(*TINY_ARGS, "--config-dir", config_dir, "--out", out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


def state_of(path: Path) -> dict:
    """A checkpoint's learner state and episode (its wall time aside: it differs from run to run)."""
    from uavbs_marl import checkpoint
    from uavbs_marl.config import load_config

    kind = next(k for k, f in checkpoint.FORMATS.items() if f.filename == path.name)
    state, header = checkpoint.load(path.parent, kind, load_config(path.parent / "config.toml").to_dict())
    return {"episode": header["episode"], **state}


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
        assert sa == sb, name
        assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir()), name
        for ckpt in [p for p in b.iterdir() if p.suffix in (".npz", ".pt")]:
            assert same(state_of(a / ckpt.name), state_of(ckpt)), f"{name}/{ckpt.name}"


def same(x, y) -> bool:
    """Equal, bit for bit, through dicts, lists, arrays and tensors."""
    import numpy as np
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


def assert_tiny_correct(out: Path, reference: Path) -> None:
    assert_same_runs(out, reference, RUNS)
    for name in RUNS:
        lines = (out / name / "metrics.csv").read_text().splitlines()
        assert [tuple(line.split(",")[:2]) for line in lines[1:]] == [("tabular", str(e)) for e in range(EPISODES)]


def test_the_quick_sweep_gives_the_same_run_directories_on_both_backends(tmp_path):
    """The --quick plan of the table and the DQN (every variant), runs cut to 256 episodes: bit for bit. (VDN and
    QMIX run through the same trainer command and backend; left out to keep the test's time.)"""
    outs, lines = {}, {}
    for backend in ("local", "ray"):
        outs[backend] = tmp_path / backend
        proc = run(sweep_cmd("--quick", "--learners", "tabular", "dqn", "--episodes", 256, "--backend", backend,
                             "--out", outs[backend]))
        assert proc.returncode == 0, proc.stdout + proc.stderr
        lines[backend] = sorted(line.split()[2] for line in run_lines(proc.stdout))  # one progress line per run
        assert json.loads((outs[backend] / "_sweeps.jsonl").read_text().splitlines()[-1])["backend"] == backend
    names = sorted(p.name for p in outs["local"].iterdir() if "__" in p.name)
    assert len(names) == 9 and names == sorted(p.name for p in outs["ray"].iterdir() if "__" in p.name)
    assert lines["local"] == lines["ray"] == names
    assert_same_runs(outs["ray"], outs["local"], names)


def run_lines(stdout: str) -> list[str]:
    return [line for line in stdout.splitlines() if line.startswith("[")]


# --------------------------------------------------------------------------------------------------
# faults


def _cmdline(pid) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def _ppid(pid) -> int:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:  # ended meanwhile
        return -1
    return int(text[text.rindex(")") + 2:].split()[1])


def ray_trainers(runs=RUNS) -> dict[str, int]:
    """{run name: PID} of the trainers that Ray tasks run (in their scratch folders)."""
    found = {}
    for p in Path("/proc").iterdir():
        cmd = _cmdline(p.name) if p.name.isdigit() else b""
        if b"uavbs_marl.train" in cmd and b"uavbs-ray-" in cmd:
            for name in runs:
                if f"/{name}".encode() in cmd:
                    found[name] = int(p.name)
    return found


def wait_for_shipped_checkpoint(out: Path, proc: subprocess.Popen, pick=lambda name, pid: True, runs=RUNS,
                                checkpoint="tabular.npz") -> tuple[str, int]:
    """A run still training whose checkpoint has reached the driver's --out, and its trainer's PID. Waits as long
    as the sweep runs (the limit only stops a hung sweep)."""
    deadline = time.monotonic() + scaled(600)
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the sweep ended before the fault: " + proc.stdout.read() + proc.stderr.read()
        for name, pid in ray_trainers(runs).items():
            if (out / name / checkpoint).exists() and not (out / name / "summary.json").exists() and pick(name, pid):
                return name, pid
        time.sleep(0.05)
    raise AssertionError(f"no checkpoint reached the driver in {scaled(600):.0f} s while the sweep ran")


def no_trainer_left() -> bool:
    deadline = time.monotonic() + scaled(60)
    while ray_trainers() and time.monotonic() < deadline:
        time.sleep(0.1)
    return not ray_trainers()


def test_a_killed_worker_is_retried_from_its_checkpoint_and_ctrl_c_then_rerun_resumes(config_dir, reference,
                                                                                      tmp_path):
    out = tmp_path / "sweep"
    cmd = sweep_cmd(*TINY_ARGS, "--config-dir", config_dir, "--out", out, "--backend", "ray")
    # Ctrl-C as a terminal sends it: to the driver's whole process group
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        victim, trainer = wait_for_shipped_checkpoint(out, proc)
        os.kill(_ppid(trainer), signal.SIGKILL)  # the Ray worker process running the task
        # the run goes on from that checkpoint, to its end; then the driver is stopped while other runs are in flight
        deadline = time.monotonic() + TIMEOUT
        while not (out / victim / "summary.json").exists():
            assert proc.poll() is None and time.monotonic() < deadline, "the retried run did not end"
            time.sleep(0.05)
        flying, in_flight = wait_for_shipped_checkpoint(out, proc, lambda name, pid: name != victim)
        # Frozen, that run cannot end before the stop reaches its trainer (relayed by the task, which asks every
        # CONTROL_S), however loaded the machine; the SIGTERM waits for it and is taken when it goes on.
        os.kill(in_flight, signal.SIGSTOP)
        os.killpg(proc.pid, signal.SIGINT)
        time.sleep(3 * distributed.CONTROL_S + 2)
        os.kill(in_flight, signal.SIGCONT)
        stdout, stderr = proc.communicate(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, stdout + stderr
    assert "Resume with:" in stderr
    line = next(line for line in run_lines(stdout) if victim in line)
    assert "retried from its checkpoint at episode" in line and "% of reference" in line, stdout
    flying_line = next((line for line in run_lines(stdout) if flying in line), "")
    # the runs in flight at the stop: their trainers wrote a checkpoint, and it came. (Rarely the frozen run's
    # trainer still ends first: the relayed SIGTERM can reach it after its last chunk; then it is done, not torn.)
    assert "checkpoint written" in stdout or "% of reference" in flying_line, stdout
    assert no_trainer_left(), "a trainer outlived its sweep"
    partial = [n for n in RUNS if not (out / n / "summary.json").exists()
               or not json.loads((out / n / "summary.json").read_text())["learners"]["tabular"]["finished"]]
    assert partial, "the stop came after every run had ended"
    log = (out / "_logs" / f"{victim}.log").read_text()
    assert "retrying from its checkpoint at episode" in log, log

    proc = run(cmd)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert_tiny_correct(out, reference)


@pytest.fixture
def cluster():
    """A head node (1 CPU) and a second node (1 CPU), each with its own raylet, on 127.0.0.1; torn down whatever
    happens. Node deaths are noticed within seconds."""
    from ray.cluster_utils import Cluster

    c = Cluster(initialize_head=True, head_node_args={
        "num_cpus": 1, "node_ip_address": "127.0.0.1", "include_dashboard": False,
        "_system_config": {"health_check_initial_delay_ms": 0, "health_check_period_ms": 500,
                           "health_check_failure_threshold": 3}})
    try:
        node = c.add_node(num_cpus=1, node_ip_address="127.0.0.1")
        c.wait_for_nodes()
        yield c, node
    finally:
        c.shutdown()


def test_the_sweep_on_a_two_node_cluster_survives_a_killed_raylet(cluster, config_dir, reference, tmp_path):
    c, node = cluster
    out = tmp_path / "sweep"
    cmd = sweep_cmd(*TINY_ARGS, "--config-dir", config_dir, "--out", out, "--backend", "ray", "--address", c.address)
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    raylet = node.all_processes["raylet"][0].process

    def on_second_node(name, pid):
        return _ppid(_ppid(pid)) == raylet.pid  # the trainer's Ray worker process is a child of that node's raylet

    try:
        victim, _ = wait_for_shipped_checkpoint(out, proc, on_second_node)
        raylet.kill()  # SIGKILL: the node dies with its running task
        stdout, stderr = proc.communicate(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, stdout + stderr
    assert "2 node(s), 2 CPUs" in stdout
    line = next(line for line in run_lines(stdout) if victim in line)
    assert "retried from its checkpoint at episode" in line, stdout
    assert_tiny_correct(out, reference)


VDN_EPISODES = 2048  # a checkpoint every 512 episodes: the fault lands after the first reached the driver
VDN_RUNS = [f"tiny__vdn__{v}__s0" for v in ("base", "assoc_all", "observe_others", "shared")]


def test_a_vdn_run_killed_on_the_cluster_resumes_from_its_shipped_checkpoint(cluster, config_dir, tmp_path):
    """Every registered learner's checkpoint travels (the run directory's files come from the registry): VDN's
    vdn.pt reaches the driver, a run whose worker is killed resumes from it on a worker of the cluster, and its
    metrics.csv is byte for byte an uninterrupted run's."""
    c, _ = cluster
    out = tmp_path / "sweep"
    cmd = sweep_cmd("--configs", "tiny", "--learners", "vdn", "--quick", "--episodes", VDN_EPISODES, "--seeds", 1,
                    "--workers", 2, "--config-dir", config_dir, "--out", out, "--backend", "ray", "--address", c.address)
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        victim, trainer = wait_for_shipped_checkpoint(out, proc, runs=VDN_RUNS, checkpoint="vdn.pt")
        shipped = state_of(out / victim / "vdn.pt")["episode"]
        os.kill(_ppid(trainer), signal.SIGKILL)  # the Ray worker process running the task
        stdout, stderr = proc.communicate(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, stdout + stderr
    assert 0 < shipped < VDN_EPISODES
    line = next(line for line in run_lines(stdout) if victim in line)
    assert "retried from its checkpoint at episode" in line and "% of reference" in line, stdout
    for name in VDN_RUNS:
        run_dir = out / name
        assert (run_dir / "vdn.pt").is_file() and not list(run_dir.glob("*.tmp")), sorted(os.listdir(run_dir))
        finished = json.loads((run_dir / "summary.json").read_text())["learners"]["vdn"]
        assert finished["finished"] is True and state_of(run_dir / "vdn.pt")["episode"] == finished["episodes"], name
    # the uninterrupted run: the victim's own config, trained in one go by the trainer itself
    ref = tmp_path / "uninterrupted"
    done = run([sys.executable, "-m", "uavbs_marl.train", "--config", out / "_configs" / f"{victim}.toml",
                "--out", ref, "--quiet"])
    assert done.returncode == 0, done.stdout + done.stderr
    for f in ("config.toml", "metrics.csv"):
        assert (out / victim / f).read_bytes() == (ref / f).read_bytes(), f
    assert same(state_of(out / victim / "vdn.pt"), state_of(ref / "vdn.pt"))


# --------------------------------------------------------------------------------------------------
# the search


SPACE = """
[dqn.lr_start]
loguniform = [1e-4, 3e-3]
[dqn.epsilon_decay]
uniform = [7.0, 28.0]
[dqn.hidden]
choice = [8, 16]
"""


def test_tune_writes_every_trial_a_best_config_that_train_runs_and_checks_it_on_fresh_seeds(config_dir, tmp_path):
    from uavbs_marl import docs, report
    from uavbs_marl.config import load_config

    cfg = config_dir / "tiny_dqn.toml"
    cfg.write_text(TINY + "[dqn]\nepisodes = 64\n")
    space = tmp_path / "space.toml"
    space.write_text(SPACE)
    out = tmp_path / "tune"
    cmd = [sys.executable, "-m", "uavbs_marl.tune", "--config", cfg, "--agent", "dqn", "--space", space,
           "--samples", 3, "--seeds", 2, "--chunk", 32, "--workers", 2, "--out", out, "--fresh-seeds", 1,
           "--fresh-episodes", 64, 40]
    proc = run(cmd)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    import csv

    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert len(rows) == 3
    for row in rows:
        assert 1e-4 <= float(row["dqn.lr_start"]) <= 3e-3 and 7.0 <= float(row["dqn.epsilon_decay"]) <= 28.0
        assert row["dqn.hidden"] in ("8", "16")
        scores = []
        for d in map(Path, row["run_dirs"].split()):  # each seed a run directory, its summary the trial's score
            s = json.loads((d / "summary.json").read_text())["learners"]["dqn"]
            assert s["episodes"] == int(row["episodes"]) and (d / "dqn.pt").is_file() and (d / "metrics.csv").is_file()
            scores.append(s["normalised_score"])
        assert float(row["score"]) == pytest.approx(sum(scores) / 2) and float(row["score_min"]) == min(scores)
    best = load_config(out / "best.toml")
    assert (best.dqn.lr_start, best.dqn.epsilon_decay, best.dqn.hidden) == (
        float(rows[0]["dqn.lr_start"]), float(rows[0]["dqn.epsilon_decay"]), int(rows[0]["dqn.hidden"]))
    assert best.train.agent == "dqn" and best.dqn.episodes == 64
    proc = run([sys.executable, "-m", "uavbs_marl.train", "--config", out / "best.toml", "--out", tmp_path / "best",
                "--quiet"])
    assert proc.returncode == 0, proc.stdout + proc.stderr

    # The check: seed 2, which the search (seeds 0, 1) never saw; the config as it is and with the best setting,
    # at both budgets, each a finished run directory whose config says so.
    base = load_config(cfg)
    fresh = sorted(p.name for p in (out / "fresh").iterdir() if not p.name.startswith("_"))
    assert fresh == sorted(f"tiny_dqn__dqn__{arm}_e{n}__s2" for arm in ("default", "tuned") for n in (40, 64)), fresh
    for name in fresh:
        c = load_config(out / "fresh" / name / "config.toml")
        want = best if "__tuned_" in name else base
        assert (c.dqn.lr_start, c.dqn.epsilon_decay, c.dqn.hidden) == (
            want.dqn.lr_start, want.dqn.epsilon_decay, want.dqn.hidden), name
        assert c.train.seed == 2 and c.dqn.episodes == int(name.split("_e")[1].split("__")[0])
    study = json.loads((out / "study.json").read_text())
    assert study["trials"] == 3 and study["fresh_seeds"] == [2] and study["fresh_episodes"] == [64, 40]
    assert study["search_wall_s"] > 0 and study["check_ran"] == 4 and "--check-only" not in study["command"]

    st = report.tune_study(out)
    scores = {k: json.loads((out / "fresh" / f"tiny_dqn__dqn__{k[0]}_e{k[1]}__s2" / "summary.json").read_text())
              ["learners"]["dqn"]["normalised_score"] for k in st["fresh"]}
    assert {k: v[0] for k, v in st["fresh"].items()} == scores
    text = docs.tune_detail([out])
    assert "| tiny_dqn | 64 | 2 |" in text and "| tiny_dqn | 3 (" in text and study["command"] in text

    # The config adopts the best setting; --check-only then skips every finished run and keeps the check's time,
    # and a default run made again is the config as it was searched (base.toml), not the adopted one.
    cfg.write_text(TINY + f"[dqn]\nepisodes = 64\nlr_start = {best.dqn.lr_start}\n")
    redo = out / "fresh" / "tiny_dqn__dqn__default_e40__s2"
    shutil.rmtree(redo)
    before = {p: p.stat().st_mtime_ns for p in (out / "fresh").rglob("metrics.csv")}
    proc = run([*cmd, "--check-only"])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.count("skipped (done)") == 3
    assert {p: p.stat().st_mtime_ns for p in (out / "fresh").rglob("metrics.csv") if redo not in p.parents} == before
    assert load_config(redo / "config.toml").dqn.lr_start == base.dqn.lr_start != best.dqn.lr_start
    again = json.loads((out / "study.json").read_text())
    assert again["check_ran"] == 1 and again["search_wall_s"] == study["search_wall_s"]


def test_the_check_adopts_a_setting_only_if_it_wins_on_average_and_at_its_worst_seed():
    from uavbs_marl.report import tuned_wins

    assert tuned_wins([0.90, 0.92, 0.94], [0.93, 0.95, 0.94])
    assert not tuned_wins([0.90, 0.92, 0.94], [0.80, 0.99, 0.99])  # better on average, worse at its worst seed
    assert not tuned_wins([0.5, 0.75, 1.0], [0.75, 0.75, 0.75])  # the same mean is no win
    assert not tuned_wins([0.90, 0.92], [])


def test_a_tune_search_stopped_by_sigterm_is_recorded_as_interrupted_and_feeds_nothing(config_dir, tmp_path):
    """The fault: SIGTERM to the tune driver once a trial has written its first chunk (waited on by its file, not
    by the clock). The driver asks Tune to stop, exits with one line, records the search as interrupted, writes no
    best setting and runs no check; --check-only then refuses it and says how to restart."""
    cfg = config_dir / "tiny_long.toml"
    cfg.write_text(TINY + "[dqn]\nepisodes = 1000000\n")  # never finishes by itself
    space = tmp_path / "space.toml"
    space.write_text("[dqn.lr_start]\nloguniform = [1e-4, 3e-3]\n")
    out = tmp_path / "tune"
    cmd = [sys.executable, "-m", "uavbs_marl.tune", "--config", cfg, "--agent", "dqn", "--space", space,
           "--samples", 3, "--seeds", 1, "--chunk", 64, "--workers", 1, "--out", out, "--fresh-seeds", 1]
    proc = subprocess.Popen(list(map(str, cmd)), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + TIMEOUT  # a generous bound on the wait, not a timing being tested
        while not list(out.glob("trials/*/s0/summary.json")):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 128 + signal.SIGTERM, stdout + stderr
    assert "Traceback" not in stderr and "Aborted" not in stderr, stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("SIGTERM: the search stopped") and "interrupted" in last and "Restart" in last, stderr
    study = json.loads((out / "study.json").read_text())
    assert study["search"] == "interrupted" and study["interrupted"] == "SIGTERM" and "trials" not in study
    assert study["trials_reported"] >= 1
    assert not (out / "best.toml").exists() and not (out / "trials.csv").exists() and not (out / "fresh").exists()
    again = run([*cmd, "--check-only"])
    assert again.returncode == 2 and "no finished search" in again.stderr and "Traceback" not in again.stderr
    # as an older version left it: best.toml and trials.csv beside the study's record of the interruption
    shutil.copy(cfg, out / "best.toml")
    (out / "trials.csv").write_text("trial,dqn.lr_start,episodes,score,score_min,early_stopped,run_dirs\n")
    again = run([*cmd, "--check-only"])
    assert again.returncode == 2 and "interrupted (SIGTERM)" in again.stderr and "Restart it" in again.stderr
    assert not (out / "fresh").exists()


def test_check_only_needs_a_finished_search(tmp_path, capsys):
    from uavbs_marl import tune

    space = tmp_path / "space.toml"
    space.write_text(SPACE)
    args = ["--config", str(ROOT / "configs" / "paper_n2.toml"), "--space", str(space), "--out", str(tmp_path / "out")]
    assert tune.main([*args, "--check-only"]) == 2
    assert "no finished search" in capsys.readouterr().err
    assert tune.main([*args, "--fresh-episodes", "0"]) == 2
    assert "--fresh-episodes" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("text, field", [
    ("[dqn.no_such_key]\nuniform = [0, 1]\n", "space.dqn.no_such_key"),
    ("[dqn.lr_start]\nloguniform = [0.0, 1e-3]\n", "space.dqn.lr_start.loguniform"),
    ("[dqn.lr_start]\nnormal = [0.0, 1.0]\n", "space.dqn.lr_start"),
    ("[dqn.hidden]\nchoice = [16, -1]\n", "space.dqn.hidden"),
    ("[scenario.width]\nchoice = [4, 5]\n", "space.scenario.width"),
])
def test_a_bad_search_space_is_refused_with_the_key_named(tmp_path, capsys, text, field):
    from uavbs_marl import tune

    space = tmp_path / "space.toml"
    space.write_text(text)
    assert tune.main(["--config", str(ROOT / "configs" / "paper_n2.toml"), "--space", str(space),
                      "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and field in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()
