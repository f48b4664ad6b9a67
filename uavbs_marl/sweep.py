"""Run many experiments at once: configs x learners x modes x seeds, each in its own run directory.

    python -m uavbs_marl.sweep --workers 2                 # the default sweep (under an hour here)
    python -m uavbs_marl.sweep --quick                     # a few minutes, for CI
    python -m uavbs_marl.report runs/sweep                 # the table and pictures from what exists

Every run is one `python -m uavbs_marl.train` process with a resolved config written first, so any
run can be rerun alone. The sweep is resumable: a finished run (summary.json with every learner
finished) is skipped, an interrupted one is continued with --resume. One line per run reports progress.

Ctrl-C or SIGTERM stops the sweep: it starts no new run, tells every trainer to write its checkpoint and stop
(each runs in a process group of its own; a second Ctrl-C, or 60 s, kills them), records the interruption in
_sweeps.jsonl, prints how to resume (the same command) and exits 130 (Ctrl-C) or 143 (SIGTERM). On Linux a
trainer whose sweep was killed outright gets SIGTERM from the kernel and stops the same way. A run directory
locked by a trainer that is still running (another sweep's) is reported and left alone.

The variants: a base setting (association max_snr, team reward, own observation, one network or
table per UAV), and one change at a time from it: association all, own reward, the other UAVs'
positions in the observation (DQN only: a table over joint positions is out of reach), and
parameter sharing. Every variant on every config, for each learner and seed.

Beside them, the paper's 30 x 30 claim on city30_n1: the DQN for its 27,000 episodes, the table for
the same 27,000 episodes, and the table for as many episodes as fit in the DQN's wall time (measured
in the same sweep: the DQN's wall time over the table's time per episode).
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from .config import load_config
from .machine import machine
from .validation import ConfigError

CONFIGS = ("paper_n2", "paper_n3", "city30_n3", "clusters_n2")
VARIANTS = {
    "base": {},
    "assoc_all": {"env": {"association": "all"}},
    "reward_own": {"env": {"reward_sharing": "own"}},
    "observe_others": {"env": {"observe_others": True}},
    "shared": {"tabular": {"share_parameters": True}, "dqn": {"share_parameters": True}},
}
# Closing the gap (`--gap`): where independent learners missed the goal, the changes that close it:
# each UAV rewarded for its own links (credit assignment), with the paper's training budget; and
# the difference reward (what the UAV adds to the sum rate), aligned with the team's objective.
GAP_VARIANTS = {"own_paper_budget": {"env": {"reward_sharing": "own"}},
                "difference_paper_budget": {"env": {"reward_sharing": "difference"}},
                # the DQN explores by epsilon alone: decayed half as fast, so that the UAVs try the
                # far users longer before their policies settle
                "difference_explore": {"env": {"reward_sharing": "difference"}, "dqn": {"epsilon_decay": 7.0}}}
GAP_LEARNERS = {"difference_explore": ("dqn",)}  # a DQN setting only: the table's run would repeat another
# And the change that closes the DQN's gap on the 30 x 30 map, shown by its ablation: city30_n1's DQN
# at the paper's budget with the default replay memory and target period (set for T = 50) instead
# of the config's, which scales them by T / 50.
ABLATIONS = {"default_memory": {"dqn": {"replay_size": 50_000, "target_every": 500}}}
GAP_EPISODES = {"default": {"tabular": 3_200_000, "dqn": 27_000}, "quick": {"tabular": 20_000, "dqn": 512}}
# Episodes of each learner in the default and the quick sweep (the paper's counts are 800,000 / 27,000:
# the default keeps the tabular count and trims the DQN's so that the sweep fits in an hour here).
EPISODES = {"default": {"tabular": 800_000, "dqn": 6_000}, "quick": {"tabular": 20_000, "dqn": 512}}


PAPER30 = "city30_n1"


@dataclass
class Run:
    config: str
    learner: str
    variant: str
    seed: int
    episodes: int  # 0: as many as fit in the wall time of the run named by `after` (see start)
    after: tuple[str, ...] = ()  # runs whose results this one needs

    @property
    def name(self) -> str:
        return f"{self.config}__{self.learner}__{self.variant}__s{self.seed}"


def plan_paper30(seeds: int, mode: str) -> list[list[Run]]:
    """Per seed, a chain: DQN 27,000 episodes -> table 27,000 -> table for the DQN's wall time."""
    n = 27_000 if mode == "default" else 512
    chains = []
    for s in range(seeds):
        dqn = Run(PAPER30, "dqn", "base", s, n)
        same = Run(PAPER30, "tabular", "same_episodes", s, n)
        wall = Run(PAPER30, "tabular", "same_wall_time", s, 0, after=(dqn.name, same.name))
        chains.append([dqn, same, wall])
    return chains


def plan_gap(configs, seeds: int, mode: str, learners=("tabular", "dqn")) -> list[Run]:
    runs = [Run(c, learner, v, s, GAP_EPISODES[mode][learner])
            for c in configs for learner in learners for v in GAP_VARIANTS for s in range(seeds)
            if learner in GAP_LEARNERS.get(v, learners)]
    if "dqn" in learners:
        runs += [Run(PAPER30, "dqn", v, s, GAP_EPISODES[mode]["dqn"]) for v in ABLATIONS for s in range(seeds)]
    return runs


def plan(configs, seeds: int, mode: str, learners=("tabular", "dqn")) -> list[Run]:
    runs = []
    for c in configs:
        for learner in learners:
            for variant in VARIANTS:
                if variant == "observe_others" and learner == "tabular":
                    continue
                for s in range(seeds):
                    runs.append(Run(c, learner, variant, s, EPISODES[mode][learner]))
    return runs


def write_config(run: Run, config_dir: Path, run_dir: Path) -> Path:
    cfg = load_config(config_dir / f"{run.config}.toml")
    data = cfg.to_dict()
    for section, values in {**VARIANTS, **GAP_VARIANTS, **ABLATIONS}.get(run.variant, {}).items():  # paper30's change no mode
        data[section].update(values)
    data["train"].update({"agent": run.learner, "seed": run.seed})
    data[run.learner]["episodes"] = run.episodes
    from .config import config_from_dict

    # Beside the run directory, not in it: train --force would replace the run directory's contents.
    path = run_dir.parent / "_configs" / f"{run_dir.name}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")  # renamed into place: never half a file
    config_from_dict(data).save(tmp)
    os.replace(tmp, path)
    return path


def read_summary(run_dir: Path) -> tuple[dict | None, str | None]:
    """(summary.json's content, None), or (None, what is wrong with it); (None, None) when there is none."""
    try:
        data = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None, None
    except (OSError, ValueError, RecursionError) as err:  # a torn write, a directory, not UTF-8 or not JSON
        return None, f"summary.json is unreadable ({type(err).__name__}: {err})"
    learners = data.get("learners") if isinstance(data, dict) else None
    if not isinstance(learners, dict) or not all(isinstance(v, dict) for v in learners.values()):
        return None, "summary.json has no per-learner results"
    return data, None


def status(run_dir: Path) -> str:
    """done (every learner finished), partial (a run directory to resume) or new. A corrupt summary.json
    makes the run partial: the resume rewrites it from the checkpoint."""
    summary, _ = read_summary(run_dir)
    learners = summary["learners"] if summary else {}
    if learners and all(v.get("finished") is True for v in learners.values()):
        return "done"
    return "partial" if (run_dir / "config.toml").exists() else "new"


def lock_holder(run_dir: Path) -> int | None:
    """The PID written in run_dir/.lock while a trainer holds its lock on it (0: the holder wrote none), or
    None when no one does. Only asks: the probe's own lock is let go at once."""
    try:
        fd = os.open(run_dir / ".lock", os.O_RDONLY)
    except OSError:  # no lock file, or no directory: no trainer
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = re.search(rb"\d+", os.read(fd, 256))
            return int(pid.group()) if pid else 0
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def _episodes_in_wall_time(run: Run, out: Path) -> int:
    """Table episodes that fit in the DQN's wall time, at the table's measured time per episode."""
    dqn_name, table_name = run.after
    wall = json.loads((out / dqn_name / "summary.json").read_text())["learners"]["dqn"]["wall_time_s"]
    tab = json.loads((out / table_name / "summary.json").read_text())["learners"]["tabular"]
    per_episode = tab["wall_time_s"] / tab["episodes"]
    return max(1, int(wall / per_episode))


# Runs first in each trainer's process on Linux, then becomes the trainer (exec; the setting survives it): the
# kernel sends the trainer SIGTERM when the sweep dies, even by SIGKILL, so no trainer goes on unsupervised, and
# SIGTERM makes it write its checkpoint and exit as a Ctrl-C would. Chosen over the trainer polling os.getppid(),
# which needs a thread in the trainer and notices late, and over a preexec_fn, which runs between fork and exec
# where the sweep's other threads (numpy's) make it unsafe. Elsewhere (macOS has no PR_SET_PDEATHSIG) the trainers
# of a killed sweep end with their run, and the run directory's lock keeps a rerun from racing them.
ORPHAN_GUARD = """\
import ctypes, os, signal, sys
try:
    ctypes.CDLL(None).prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
except (OSError, AttributeError):
    pass
if os.getppid() != int(sys.argv[1]):  # the sweep died before the line above took effect
    sys.exit(143)
os.execv(sys.executable, [sys.executable] + sys.argv[2:])
"""


def guarded(cmd: list[str]) -> list[str]:
    """cmd (a Python command line) behind ORPHAN_GUARD where Linux offers it."""
    if not sys.platform.startswith("linux"):
        return cmd
    return [cmd[0], "-c", ORPHAN_GUARD, str(os.getpid()), *cmd[1:]]


@dataclass
class Job:
    """A run's trainer process, and the runs of its chain that wait for it."""
    run: Run
    proc: subprocess.Popen
    log: Path
    started: float
    note: str = ""  # said after the run's result
    rest: tuple[Run, ...] = ()


def start(run: Run, out: Path, config_dir: Path, backend=None) -> Job | str:
    """Start run's trainer in a process group of its own (Ctrl-C on the terminal reaches the sweep only, which
    stops the trainers itself), or as a task of `backend` (distributed.RayBackend); or say why not: finished
    already, or locked by another trainer."""
    run_dir = out / run.name
    state = status(run_dir)
    if state == "done":
        return "skipped (done)"
    holder = lock_holder(run_dir)
    if holder is not None:  # another sweep's or a lone trainer: reported, not raced
        return (f"LOCKED by a running trainer (PID {holder or 'unknown'}): not started; "
                "rerun the sweep when it has ended")
    if run.episodes == 0:
        run.episodes = _episodes_in_wall_time(run, out)
    cmd = [sys.executable, "-m", "uavbs_marl.train", "--quiet"]
    note, cfg = "", None
    if state == "partial":
        cmd += ["--resume", str(run_dir)]
        problem = read_summary(run_dir)[1]
        note = f" ({problem}: resumed from the checkpoint)" if problem else ""
    else:
        cfg = write_config(run, config_dir, run_dir)
        cmd += ["--config", str(cfg), "--out", str(run_dir), "--force"]  # --force: leftovers of a crash
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")  # one core per worker
    log_path = out / "_logs" / f"{run.name}.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    if backend is not None:  # the same trainer command, run by a Ray task on some node (cfg None: resume)
        return backend.launch(Job(run, None, log_path, time.perf_counter(), note), run_dir, cfg)
    with log_path.open("a") as log:
        proc = subprocess.Popen(guarded(cmd), stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    return Job(run, proc, log_path, time.perf_counter(), note)


def finish(job: Job, out: Path, stopping: bool) -> tuple[str, str]:
    """What became of a trainer that has exited: ("ok" | "stopped" | "failed", the message of its line)."""
    run, rc = job.run, job.proc.returncode
    run_dir = out / run.name
    summary, problem = read_summary(run_dir)
    mine = (summary or {}).get("learners", {}).get(run.learner, {})
    if status(run_dir) == "done":  # exit 0; or 130 where the stop came during the last chunk
        try:
            frac = mine.get("fraction_of_optimum")
            return "ok", (f"{mine['mean_sum_rate']:.4f} bit/s/Hz" + (f" = {100 * frac:.1f} % of reference" if frac else "")
                          + job.note)
        except (KeyError, TypeError, ValueError) as err:
            return "failed", f"FAILED (summary.json lacks {run.learner}'s result: {err!r}; see {job.log})"
    if stopping and (rc == 130 or rc < 0):
        if rc == 130 and isinstance(mine.get("episodes"), int):
            return "stopped", f"stopped at episode {mine['episodes']:,} of {run.episodes:,}: checkpoint written"
        how = f"by {signal.Signals(-rc).name}" if rc < 0 else f"(exit {rc})"
        return "stopped", f"stopped {how}: resumes from its last checkpoint"
    why = (f"killed by {signal.Signals(-rc).name}" if rc < 0 else problem or "no finished summary.json" if rc == 0
           else f"exit {rc}: interrupted, a rerun resumes it" if rc == 130 else f"exit {rc}")
    return "failed", f"FAILED ({why}, see {job.log})"


def _signal_group(job: Job, sig: int) -> None:
    if hasattr(job.proc, "signal_group"):  # a Ray task (distributed.RayTrainer): it tells its trainer
        job.proc.signal_group(sig)
        return
    if job.proc.returncode is None:  # not reaped yet, so its PID (= its group's) cannot have been reused
        try:
            os.killpg(job.proc.pid, sig)
        except ProcessLookupError:
            pass


class Interrupt:
    """Ctrl-C and SIGTERM: a flag the sweep's loop acts on, so that no exception cuts it short (the trainer's
    StopRequest raises KeyboardInterrupt on a second signal; here the second one kills the trainers)."""

    def __init__(self):
        self.signum: int | None = None
        self.insist = False
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.signum is None:
            self.signum = signum
        else:
            self.insist = True

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


STOP_GRACE_S = 60  # after a stop signal: the time each trainer has to write its checkpoint before it is killed
POLL_S = 0.1


def run_chains(chains: list[list[Run]], out: Path, config_dir: Path, workers: int, interrupt: Interrupt,
               backend=None) -> dict:
    """Run the chains, `workers` trainers at a time, each chain's runs in order; one line per run. On a stop
    signal: start nothing new, send every trainer's process group SIGTERM, wait for them (STOP_GRACE_S, or until a
    second signal), then SIGKILL what is left. Returns the counts and the names of the runs stopped midway."""
    total = sum(len(c) for c in chains)
    queue = deque(chains)
    jobs: list[Job] = []
    counts = {"done": 0, "failed": 0, "skipped": 0, "locked": 0}
    stopped: list[str] = []
    deadline, killed = None, False

    def report(run: Run, kind: str, msg: str, dt: float):
        if kind == "stopped":
            stopped.append(run.name)
            tag = "  -"
        else:
            counts["done"] += 1
            counts[kind] = counts.get(kind, 0) + 1
            tag = f"{counts['done']:3d}"
        print(f"[{tag}/{total}] {run.name:48s} {dt:7.1f} s  {msg}", flush=True)

    def launch(chain: list[Run]):
        for i, run in enumerate(chain):
            try:
                job = start(run, out, config_dir, backend) if backend else start(run, out, config_dir)
            except Exception as err:  # a broken run must not hide the others' results
                job = f"FAILED ({type(err).__name__}: {err})"
            if isinstance(job, Job):
                job.rest = tuple(chain[i + 1:])
                jobs.append(job)
                return
            kind = "skipped" if job.startswith("skipped") else "locked" if job.startswith("LOCKED") else "failed"
            report(run, kind, job, 0.0)
            if kind != "skipped":
                return  # later runs of the chain need this one

    while jobs or (queue and interrupt.signum is None):
        while queue and len(jobs) < workers and interrupt.signum is None:
            launch(list(queue.popleft()))
        if interrupt.signum is not None and deadline is None:
            name = signal.Signals(interrupt.signum).name
            deadline = time.monotonic() + STOP_GRACE_S
            print(f"\n{name}: starting no new run; {len(jobs)} running trainer(s) told to write a checkpoint and stop "
                  f"(up to {STOP_GRACE_S} s; Ctrl-C again kills them now) ...", file=sys.stderr, flush=True)
            for job in jobs:
                _signal_group(job, signal.SIGTERM)
        if deadline is not None and not killed and (interrupt.insist or time.monotonic() > deadline):
            alive = [j for j in jobs if j.proc.poll() is None]
            if alive:
                why = "asked again" if interrupt.insist else f"still running after {STOP_GRACE_S} s"
                print(f"{why}: killing {len(alive)} trainer(s) (SIGKILL to each process group); each resumes from its "
                      "last checkpoint", file=sys.stderr, flush=True)
            for job in alive:
                _signal_group(job, signal.SIGKILL)
            killed = True
        for job in [j for j in jobs if j.proc.poll() is not None]:
            jobs.remove(job)
            kind, msg = finish(job, out, stopping=interrupt.signum is not None)
            report(job.run, kind, msg, time.perf_counter() - job.started)
            if kind == "ok" and job.rest:
                queue.appendleft(list(job.rest))
        if jobs:
            time.sleep(POLL_S)
    return {**counts, "total": total, "stopped": stopped}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m uavbs_marl.sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("--workers", type=int, help="runs at once (default: 2, this machine's cores; with --backend ray, "
                                                "the cluster's CPUs)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local processes (default), or Ray tasks on a cluster (pip install -e '.[ray]')")
    p.add_argument("--address", metavar="HOST:PORT",
                   help="with --backend ray: the cluster's head (default: Ray started here for this sweep)")
    p.add_argument("--seeds", type=int, default=3, help="seeds per setting (default 3)")
    p.add_argument("--quick", action="store_true", help="few episodes and one config: minutes, for CI")
    p.add_argument("--configs", nargs="+", help=f"config names in configs/ (default: {' '.join(CONFIGS)})")
    p.add_argument("--learners", nargs="+", choices=("tabular", "dqn"), default=("tabular", "dqn"))
    p.add_argument("--no-paper30", action="store_true", help="leave out the city30_n1 table-against-DQN runs")
    p.add_argument("--gap", action="store_true",
                   help="run only the gap-closing variants (own or difference rewards, the paper's budget) on --configs, "
                        f"and {PAPER30}'s DQN with the default (unscaled) replay memory")
    p.add_argument("--episodes", type=int, help="episodes of every run, both learners (default: the mode's)")
    p.add_argument("--config-dir", type=Path, help="folder of the experiment files (default: the repository's configs/)")
    p.add_argument("--out", type=Path, default=Path("runs/sweep"))
    args = p.parse_args(argv)
    args.config_dir = args.config_dir or Path(__file__).resolve().parent.parent / "configs"
    if args.address and args.backend != "ray":
        print("error: --address is for --backend ray", file=sys.stderr)
        return 2
    if (args.workers is not None and args.workers < 1) or args.seeds < 1 or (args.episodes is not None and args.episodes < 1):
        print("error: --workers, --seeds and --episodes must be >= 1", file=sys.stderr)
        return 2
    mode = "quick" if args.quick else "default"
    configs = args.configs or (("paper_n2",) if args.quick else CONFIGS)
    for c in configs:
        if not (args.config_dir / f"{c}.toml").is_file():
            print(f"error: --configs: no {c}.toml in {args.config_dir}", file=sys.stderr)
            return 2
    seeds = 1 if args.quick and args.seeds == 3 else args.seeds
    if args.gap:
        chains = [[r] for r in plan_gap(configs, seeds, mode, tuple(args.learners))]
    else:
        chains = [[r] for r in plan(configs, seeds, mode, tuple(args.learners))]
    if not args.no_paper30 and not args.quick and not args.gap:
        chains = plan_paper30(seeds, mode) + chains  # the longest runs first
    for run in (r for chain in chains for r in chain):
        if args.episodes and run.episodes:  # 0 stays: the table's run in the DQN's wall time
            run.episodes = args.episodes
    for c in sorted({r.config for chain in chains for r in chain}):  # every config checked before any run starts
        try:
            load_config(args.config_dir / f"{c}.toml")
        except ConfigError as err:
            hint = "" if c in configs else f" (the {PAPER30} runs need it: --no-paper30 leaves them out)"
            print(f"error: {err}{hint}", file=sys.stderr)
            return 2
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        print(f"error: --out {args.out}: cannot be made a folder ({err.strerror or err})", file=sys.stderr)
        return 2
    with contextlib.ExitStack() as stack:
        backend = None
        if args.backend == "ray":
            from .distributed import RayBackend

            backend = stack.enter_context(RayBackend(args.address, args.workers))
            print(backend.describe(), flush=True)
        args.workers = args.workers or (backend.cpus() if backend else 2)
        return _sweep(args, argv, chains, mode, backend)


def _sweep(args, argv, chains, mode, backend) -> int:
    total = sum(len(c) for c in chains)
    print(f"{total} runs, {args.workers} at a time, into {args.out}", flush=True)
    t0 = time.perf_counter()
    with Interrupt() as interrupt:  # still held while the result is recorded: a late Ctrl-C tears no line
        counts = run_chains(chains, args.out, args.config_dir, args.workers, interrupt, backend)
        wall = time.perf_counter() - t0
        failed, skipped, locked, stopped = counts["failed"], counts["skipped"], counts["locked"], counts["stopped"]
        entry = {"argv": argv, "mode": "gap" if args.gap else mode, "backend": args.backend, "workers": args.workers,
                 "runs": total,
                 "ran": counts["done"] - skipped - locked, "skipped": skipped, "failed": failed,
                 "wall_s": round(wall, 1), "machine": machine()}
        if locked:
            entry["locked"] = locked
        finished = counts["done"] - failed - locked
        if interrupt.signum is not None:
            name = signal.Signals(interrupt.signum).name
            entry.update(interrupted=name, done=finished, left=total - finished, stopped=stopped)
            record_timing(args.out, entry)
            print(f"{name}: sweep stopped after {wall:.0f} s. {finished} of {total} runs done, {len(stopped)} stopped "
                  f"midway with a checkpoint, {total - counts['done'] - len(stopped)} not started, {failed} failed"
                  + (f", {locked} locked by another trainer" if locked else "") + ".\nResume with: "
                  + shlex.join(["python", "-m", "uavbs_marl.sweep", *argv]), file=sys.stderr, flush=True)
            return 128 + interrupt.signum
        record_timing(args.out, entry)
    print(f"sweep finished in {wall:.0f} s; {failed} failed"
          + (f"; {locked} locked by another trainer, not started" if locked else ""), flush=True)
    return 1 if failed or locked else 0


def record_timing(out: Path, entry: dict) -> None:
    """Append one line per sweep invocation to out/_sweeps.jsonl: the README's sweep time comes from
    here (a sweep that skipped finished runs is no timing of the whole)."""
    with (out / "_sweeps.jsonl").open("a") as fh:
        fh.write(json.dumps(entry) + "\n")


def timings(out: Path) -> list[dict]:
    path = Path(out) / "_sweeps.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []


if __name__ == "__main__":
    sys.exit(main())
