"""The sweep on Ray gives the local backend's run directories, bit for bit, and survives what dies. A killed
worker process is retried from the checkpoint that reached the driver; a driver stopped by Ctrl-C is resumed by the
same command; on a real two-node cluster on 127.0.0.1 (ray.cluster_utils.Cluster: a head and a second node, each
its own raylet, started once for the module's cluster tests and torn down after them) the --quick plan's DQN runs
are the local backend's, a VDN run's checkpoint travels, and the sweep survives a killed raylet. Tiny tabular runs
of seconds each, compared with the tiny sweep on the local backend (made once a session: tests/test_sweep_signals.py
compares with it too). The search is tests/test_ray_tune.py's: two files, which pytest-xdist's --dist loadfile
spreads over its workers."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import (
    COMMAND_TIMEOUT,
    ROOT,
    TINY_ARGS,
    TINY_EPISODES,
    TINY_RUNS,
    assert_same_runs,
    plan_with_variants,
    run_command,
    run_lines,
    same,
    scaled,
    state_of,
    sweep_cmd,
    tiny_configs,
    tiny_sweep,
)

ray = pytest.importorskip("ray", reason="Ray is not installed: pip install -e '.[ray]' (CI installs it)")

from uavbs_marl.distributed import _signature  # noqa: E402 (a file's identity, as a task's watcher sees it)

EPISODES = TINY_EPISODES  # 10 checkpoints per run: a fault lands between two of them
RUNS = TINY_RUNS
TIMEOUT = COMMAND_TIMEOUT
run = run_command


@pytest.fixture(scope="module")
def config_dir(tmp_path_factory) -> Path:
    return tiny_configs(tmp_path_factory)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The tiny sweep on the local backend, uninterrupted (once a session, shared with test_sweep_signals.py)."""
    return tiny_sweep(tmp_path_factory)[1]


def assert_tiny_correct(out: Path, reference: Path) -> None:
    assert_same_runs(out, reference, RUNS)
    for name in RUNS:
        lines = (out / name / "metrics.csv").read_text().splitlines()
        assert [tuple(line.split(",")[:2]) for line in lines[1:]] == [("tabular", str(e)) for e in range(EPISODES)]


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


def run_dir_of(trainer: int) -> Path | None:
    """The scratch run directory a Ray task's trainer writes (its --out or --resume argument)."""
    args = _cmdline(trainer).split(b"\0")
    for flag in (b"--out", b"--resume"):
        if flag in args[:-1]:
            return Path(os.fsdecode(args[args.index(flag) + 1]))
    return None


FROZEN: set[int] = set()  # the trainers stopped by SIGSTOP: group_killed_at_exit thaws any left, whatever happened


def _stop(pid: int) -> bool:
    try:
        os.kill(pid, signal.SIGSTOP)
    except ProcessLookupError:
        return False
    FROZEN.add(pid)
    return True


def thaw(pid: int) -> None:
    """SIGCONT to a trainer frozen by freeze_at_shipped_checkpoint (it takes the signals pending meanwhile)."""
    FROZEN.discard(pid)
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGCONT)


def freeze_at_shipped_checkpoint(out: Path, proc: subprocess.Popen, pick=lambda name, pid: True, runs=RUNS,
                                 checkpoint="tabular.npz", episodes=EPISODES) -> tuple[str, int]:
    """A run's trainer frozen (SIGSTOP) at a checkpoint it wrote in its scratch folder before its last (episode <
    `episodes`), once that checkpoint has reached the driver's --out; returns the run's name and the trainer's PID.
    Frozen, the run cannot end before the fault however fast the machine is (CI's ran a whole run between two looks
    at the driver's folder); the caller thaws it after the fault. Waits as long as the sweep runs (the limit only
    stops a hung sweep)."""
    deadline = time.monotonic() + scaled(600)
    first_seen = {}  # trainer PID -> its checkpoint's signature when first seen (a resumed run starts with one)
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the sweep ended before the fault: " + proc.stdout.read() + proc.stderr.read()
        for name, pid in ray_trainers(runs).items():
            scratch = run_dir_of(pid)
            if scratch is None or not pick(name, pid):
                continue
            sig = _signature(scratch / checkpoint)
            if pid not in first_seen:
                first_seen[pid] = sig
            elif sig is not None and sig != first_seen[pid] and _ppid(pid) > 1 and _stop(pid):
                try:
                    written = (scratch / checkpoint).read_bytes()
                    last = state_of(scratch / checkpoint)["episode"] >= episodes  # the run ends when thawed
                except OSError:  # it had ended: its task removed the scratch folder
                    last = True
                if last:
                    thaw(pid)
                    first_seen[pid] = sig  # not again: it writes no other checkpoint
                    continue
                while not (out / name / checkpoint).exists() or (out / name / checkpoint).read_bytes() != written:
                    assert proc.poll() is None and time.monotonic() < deadline, "the frozen run's checkpoint never came"
                    time.sleep(0.05)
                return name, pid
        time.sleep(0.01)
    raise AssertionError(f"no checkpoint reached the driver in {scaled(600):.0f} s while the sweep ran")


def kill_worker_of(trainer: int) -> None:
    """SIGKILL to the Ray worker process running `trainer`'s task. Its PID is read from /proc, and one that cannot
    be read (the trainer ended) is never sent a signal: os.kill(-1, ...) would kill every process of the user."""
    worker = _ppid(trainer)
    assert worker > 1, f"trainer {trainer} ended before its Ray worker could be killed"
    os.kill(worker, signal.SIGKILL)


@contextlib.contextmanager
def group_killed_at_exit(proc: subprocess.Popen):
    """The sweep's process group (its own session) is killed if it still runs when the block ends, whatever
    happened in it."""
    try:
        yield proc
    finally:
        for pid in list(FROZEN):  # a frozen trainer would never take the SIGTERM its dead worker left it
            thaw(pid)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def signal_pending(pid: int, signum: int) -> bool:
    """Whether `signum` waits, pending, for process `pid` (stopped, it takes none until SIGCONT)."""
    try:
        lines = Path(f"/proc/{pid}/status").read_text().splitlines()
    except OSError:  # it ended
        return False
    mask = 0
    for line in lines:
        if line.startswith(("SigPnd:", "ShdPnd:")):
            mask |= int(line.split()[1], 16)
    return bool(mask >> (signum - 1) & 1)


def no_trainer_left() -> bool:
    deadline = time.monotonic() + scaled(60)
    while ray_trainers() and time.monotonic() < deadline:
        time.sleep(0.1)
    return not ray_trainers()


@pytest.mark.slow(seconds=60)
def test_a_killed_worker_is_retried_from_its_checkpoint_and_ctrl_c_then_rerun_resumes(config_dir, reference,
                                                                                      cluster, tmp_path):
    """The sweep on a Ray it starts itself (a laptop's `--backend ray`): a killed worker's run is retried from its
    checkpoint, Ctrl-C stops it with a checkpoint of every run in flight, and the rerun, on the module's cluster
    (another Ray than the one the runs began on: a sweep's runs belong to its folder, not to a cluster; and one Ray
    start fewer, seconds of CPU), resumes them to the uninterrupted result."""
    out = tmp_path / "sweep"
    cmd = sweep_cmd(*TINY_ARGS, "--config-dir", config_dir, "--out", out, "--backend", "ray")
    # Ctrl-C as a terminal sends it: to the driver's whole process group
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    with group_killed_at_exit(proc):
        victim, trainer = freeze_at_shipped_checkpoint(out, proc)
        kill_worker_of(trainer)
        thaw(trainer)  # it takes the SIGTERM its worker's death sent (PR_SET_PDEATHSIG) and ends
        # the run goes on from that checkpoint, to its end; then the driver is stopped while other runs are in flight
        deadline = time.monotonic() + TIMEOUT
        while not (out / victim / "summary.json").exists():
            assert proc.poll() is None and time.monotonic() < deadline, "the retried run did not end"
            time.sleep(0.05)
        flying, in_flight = freeze_at_shipped_checkpoint(out, proc, lambda name, pid: name != victim)
        # Frozen, that run cannot end before the stop reaches its trainer (relayed by the task, which asks every
        # CONTROL_S), however loaded the machine; the SIGTERM waits, pending, and is taken when it goes on.
        os.killpg(proc.pid, signal.SIGINT)
        deadline = time.monotonic() + TIMEOUT
        while not signal_pending(in_flight, signal.SIGTERM):
            assert time.monotonic() < deadline, "the stop never reached the frozen trainer"
            time.sleep(0.05)
        thaw(in_flight)
        stdout, stderr = proc.communicate(timeout=TIMEOUT)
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

    proc = run([*cmd, "--address", cluster[0].address])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert_tiny_correct(out, reference)


@pytest.fixture(scope="module")
def two_nodes():
    """A head node (1 CPU) and a second node (1 CPU), each with its own raylet, on 127.0.0.1: one cluster for the
    module's cluster tests (starting one is seconds of CPU on a loaded machine), torn down whatever happens. Node
    deaths are noticed within seconds."""
    from ray.cluster_utils import Cluster

    c = Cluster(initialize_head=True, head_node_args={
        "num_cpus": 1, "node_ip_address": "127.0.0.1", "include_dashboard": False,
        "_system_config": {"health_check_initial_delay_ms": 0, "health_check_period_ms": 500,
                           "health_check_failure_threshold": 3}})
    try:
        nodes = [c.add_node(num_cpus=1, node_ip_address="127.0.0.1")]
        c.wait_for_nodes()
        yield c, nodes
    finally:
        c.shutdown()


@pytest.fixture
def cluster(two_nodes):
    """The module's cluster with a live second node: a test that killed one leaves its dead node behind, and the
    next test gets a new one (its raylet is waited for)."""
    c, nodes = two_nodes
    if nodes[-1].all_processes["raylet"][0].process.poll() is not None:
        c.remove_node(nodes[-1], allow_graceful=False)
        nodes.append(c.add_node(num_cpus=1, node_ip_address="127.0.0.1"))
        c.wait_for_nodes()
    return c, nodes[-1]


@pytest.mark.slow(seconds=45)
def test_the_quick_sweep_gives_the_same_run_directories_on_both_backends(cluster, tmp_path):
    """The --quick plan of the DQN, runs cut to 64 episodes, on the local backend and on the two-node cluster: bit
    for bit. Two variants: the base and one network for both UAVs (shared: another checkpoint layout). (The table's
    runs on Ray are compared with the local backend's by the fault tests here, VDN's too; QMIX, and the DQN's other
    variants, run through the same trainer command and backend. Left out to keep the test's time: each DQN trainer
    is about 5 s of CPU, most of it starting.)"""
    c, _ = cluster
    plan = plan_with_variants(tmp_path, ("base", "shared"))
    outs, lines = {}, {}
    for backend, where in (("local", []), ("ray", ["--address", c.address])):
        outs[backend] = tmp_path / backend
        proc = run(sweep_cmd("--quick", "--learners", "dqn", "--episodes", 64, "--plan", plan, "--backend", backend,
                             *where, "--out", outs[backend]))
        assert proc.returncode == 0, proc.stdout + proc.stderr
        lines[backend] = sorted(line.split()[2] for line in run_lines(proc.stdout))  # one progress line per run
        assert json.loads((outs[backend] / "_sweeps.jsonl").read_text().splitlines()[-1])["backend"] == backend
    names = sorted(p.name for p in outs["local"].iterdir() if "__" in p.name)
    assert names == [f"paper_n2__dqn__{v}__s0" for v in ("base", "shared")]
    assert names == sorted(p.name for p in outs["ray"].iterdir() if "__" in p.name)
    assert lines["local"] == lines["ray"] == names
    assert_same_runs(outs["ray"], outs["local"], names)


VDN_EPISODES = 2048  # a checkpoint every 512 episodes: the victim is frozen at one before the last
VDN_VARIANTS = ("base", "shared")  # two runs, one on each node's CPU
VDN_RUNS = [f"tiny__vdn__{v}__s0" for v in VDN_VARIANTS]


@pytest.mark.slow(seconds=90)
def test_a_vdn_run_killed_on_the_cluster_resumes_from_its_shipped_checkpoint(cluster, config_dir, tmp_path):
    """Every registered learner's checkpoint travels (the run directory's files come from the registry): VDN's
    vdn.pt reaches the driver, a run whose worker is killed resumes from it on a worker of the cluster, and its
    metrics.csv is byte for byte an uninterrupted run's."""
    c, _ = cluster
    out = tmp_path / "sweep"
    plan = plan_with_variants(tmp_path, VDN_VARIANTS)
    cmd = sweep_cmd("--configs", "tiny", "--learners", "vdn", "--quick", "--episodes", VDN_EPISODES, "--seeds", 1,
                    "--plan", plan, "--workers", 2, "--config-dir", config_dir, "--out", out, "--backend", "ray",
                    "--address", c.address)
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    with group_killed_at_exit(proc):
        victim, trainer = freeze_at_shipped_checkpoint(out, proc, runs=VDN_RUNS, checkpoint="vdn.pt",
                                                       episodes=VDN_EPISODES)
        shipped = tmp_path / "shipped"  # the checkpoint as it was at the kill
        shipped.mkdir()
        for f in ("vdn.pt", "config.toml"):
            (shipped / f).write_bytes((out / victim / f).read_bytes())
        kill_worker_of(trainer)
        thaw(trainer)
        stdout, stderr = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == 0, stdout + stderr
    assert 0 < state_of(shipped / "vdn.pt")["episode"] < VDN_EPISODES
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


@pytest.mark.slow(seconds=95)
def test_the_sweep_on_a_two_node_cluster_survives_a_killed_raylet(cluster, config_dir, reference, tmp_path):
    c, node = cluster
    out = tmp_path / "sweep"
    cmd = sweep_cmd(*TINY_ARGS, "--config-dir", config_dir, "--out", out, "--backend", "ray", "--address", c.address)
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    raylet = node.all_processes["raylet"][0].process

    def on_second_node(name, pid):
        return _ppid(_ppid(pid)) == raylet.pid  # the trainer's Ray worker process is a child of that node's raylet

    with group_killed_at_exit(proc):
        victim, trainer = freeze_at_shipped_checkpoint(out, proc, on_second_node)
        raylet.kill()  # SIGKILL: the node dies with its running task
        thaw(trainer)
        stdout, stderr = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == 0, stdout + stderr
    assert "2 node(s), 2 CPUs" in stdout
    line = next(line for line in run_lines(stdout) if victim in line)
    assert "retried from its checkpoint at episode" in line, stdout
    assert_tiny_correct(out, reference)
