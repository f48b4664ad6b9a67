"""Runs a plan's runs: chains of `Run`s, `workers` trainers at a time, each chain's runs in order, one progress line
per run (`run_chains`); for the sweep (sweep.py), tune's fresh-seed check and the BenchMARL study.

Where the trainers run is a `Backend`, four operations on a run's trainer: `launch` it (from a `Launch`: its command
line, its run directory, the config it starts from), `poll` it (its exit status once it has ended), `signal` it
(SIGTERM: write a checkpoint and stop; SIGKILL: end now) and `collect` what it left (the run's result, as its
progress line gives it). `LocalBackend` (the default) runs each trainer as a child process of this one;
distributed.RayBackend as a Ray task on any node of a cluster. The rest is this module's, the same on every backend:
what to launch (`prepare_trainer`: a finished run is skipped, an interrupted one resumed, a locked one left alone),
the stop on Ctrl-C / SIGTERM (`Interrupt`: start nothing new, SIGTERM to every trainer, SIGKILL after STOP_GRACE_S
or a second signal) and the record of each invocation in _sweeps.jsonl (`record_timing`, `timings`).
"""

from __future__ import annotations

import abc
import json
import os
import signal
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from . import rundir
from .experiment import StopSignals
from .orphan import guarded
from .plans import Run, SweepPlan, episodes_in_wall_time, write_config


@dataclass
class Launch:
    """What a backend starts for a run: its trainer's command line (as this machine runs it), the run directory the
    trainer writes, the config it starts from (None: it resumes run_dir), its log, and what the run's progress line
    adds to its result."""
    run: Run
    cmd: list[str]
    run_dir: Path
    config: Path | None
    log: Path
    note: str = ""


@dataclass
class Job:
    """A launched run: its backend's handle on the trainer (LocalBackend: a subprocess.Popen; RayBackend: a
    distributed.RayTrainer), and the runs of its chain that wait for it."""
    run: Run
    handle: object
    run_dir: Path
    log: Path
    started: float
    note: str = ""  # said after the run's result
    rest: tuple[Run, ...] = ()

    @classmethod
    def of(cls, launch: Launch, handle: object = None) -> Job:
        """The job of a launch, started now."""
        return cls(launch.run, handle, launch.run_dir, launch.log, time.perf_counter(), launch.note)


class Backend(abc.ABC):
    """Where a run's trainer runs: all that run_chains asks of it."""

    @abc.abstractmethod
    def launch(self, launch: Launch) -> Job:
        """Start the run's trainer; the job's handle is the backend's own."""

    @abc.abstractmethod
    def poll(self, job: Job) -> int | None:
        """The trainer's exit status once it has ended (negative: killed by that signal), else None; never waits."""

    @abc.abstractmethod
    def signal(self, job: Job, sig: int) -> None:
        """SIGTERM: the trainer writes its checkpoint and stops; SIGKILL: it ends now, and its run resumes from its last
        checkpoint. Nothing where it has ended."""

    def collect(self, job: Job, returncode: int, stopping: bool) -> tuple[str, str]:
        """What became of a run whose trainer has ended with `returncode` (`stopping`: the sweep stopped it): ("ok" |
        "stopped" | "failed", the message of its progress line), from its run directory as this machine holds it."""
        return read_result(job, returncode, stopping)


class LocalBackend(Backend):
    """Each trainer a child process of this one: one core (OMP/MKL threads 1), its output in its log, in a process
    group of its own (Ctrl-C on the terminal reaches the sweep only, which stops the trainers itself), behind the
    orphan guard (on Linux a trainer whose sweep was killed outright gets SIGTERM from the kernel)."""

    def launch(self, launch: Launch) -> Job:
        env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")  # one core per worker
        with launch.log.open("a") as fh:
            proc = subprocess.Popen(guarded(launch.cmd), stdout=fh, stderr=subprocess.STDOUT, env=env,
                                    start_new_session=True)
        return Job.of(launch, proc)

    def poll(self, job: Job) -> int | None:
        return job.handle.poll()

    def signal(self, job: Job, sig: int) -> None:
        if job.handle.returncode is None:  # not reaped yet, so its PID (= its group's) cannot have been reused
            try:
                os.killpg(job.handle.pid, sig)
            except ProcessLookupError:
                pass


LOCAL = LocalBackend()  # run_chains' default: it holds no state


def prepare_trainer(run: Run, out: Path, config_dir: Path, sp: SweepPlan | None = None) -> Launch | str:
    """The run's trainer (`python -m uavbs_marl.train`), fresh from the run's config (written now, into
    out/_configs) or resumed from its interrupted run directory; or why not: finished already, or locked by another
    trainer."""
    run_dir = out / run.name
    state = rundir.status(run_dir)
    if state == rundir.FINISHED:
        return "skipped (done)"
    if state == rundir.RUNNING:  # another sweep's or a lone trainer: reported, not raced
        return f"LOCKED by a running trainer ({holder_text(run_dir)}): not started; rerun the sweep when it has ended"
    if run.episodes == 0:
        run.episodes = episodes_in_wall_time(run, out)
    cmd = [sys.executable, "-m", "uavbs_marl.train", "--quiet"]
    note, cfg = "", None
    if state == rundir.INTERRUPTED:
        cmd += ["--resume", str(run_dir)]
        problem = rundir.read_summary(run_dir)[1]
        note = f" ({problem}: resumed from the checkpoint)" if problem else ""
    else:
        cfg = write_config(run, config_dir, run_dir, sp)
        cmd += ["--config", str(cfg), "--out", str(run_dir), "--force"]  # --force: leftovers of a crash
    return Launch(run, cmd, run_dir, cfg, log_path(run, out), note)


def holder_text(run_dir: Path) -> str:
    """Who holds run_dir's lock, for the LOCKED line ("PID 4242"; unknown where it has not written its PID or has
    just let go)."""
    pid = rundir.holder_pid(run_dir)
    return f"PID {pid if pid not in (None, rundir.NO_PID) else 'unknown'}"


def log_path(run: Run, out: Path) -> Path:
    path = out / "_logs" / f"{run.name}.log"
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def read_result(job: Job, returncode: int, stopping: bool) -> tuple[str, str]:
    """What became of a trainer that has exited, from its run directory: ("ok" | "stopped" | "failed", the message
    of its line)."""
    run, rc = job.run, returncode
    summary, problem = rundir.read_summary(job.run_dir)
    mine = (summary or {}).get("learners", {}).get(run.learner, {})
    if rundir.status(job.run_dir) == rundir.FINISHED:  # exit 0; or 130 where the stop came during the last chunk
        try:
            frac = mine.get("fraction_of_reference")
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


class Interrupt(StopSignals):
    """Ctrl-C and SIGTERM: a flag the sweep's loop acts on, so that no exception cuts it short (the trainer's
    StopRequest raises KeyboardInterrupt on a second signal; here the second one kills the trainers)."""

    def __init__(self):
        self.signum: int | None = None
        self.insist = False

    def _handle(self, signum, frame):
        if self.signum is None:
            self.signum = signum
        else:
            self.insist = True


SWEEP_LOG = "_sweeps.jsonl"  # a sweep folder's record of its invocations (`record_timing`, `timings`)
STOP_GRACE_S = 60  # after a stop signal: the time each trainer has to write its checkpoint before it is killed
POLL_S = 0.1

Prepare = Callable[[Run, Path, Path, SweepPlan | None], Launch | str]  # prepare_trainer, or a stand-in


def run_chains(chains: list[list[Run]], out: Path, config_dir: Path, workers: int, interrupt: Interrupt,
               sp: SweepPlan | None = None, backend: Backend = LOCAL, prepare: Prepare = prepare_trainer) -> dict:
    """Run the chains on `backend`, `workers` trainers at a time, each chain's runs in order; one line per run. On a
    stop signal: start nothing new, signal every trainer SIGTERM, wait for them (STOP_GRACE_S, or until a second
    signal), then SIGKILL what is left. Returns the counts and the names of the runs stopped midway.
    `prepare(run, out, config_dir, sp)` says what to launch for a run, or why not (default `prepare_trainer`)."""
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
                what = prepare(run, out, config_dir, sp)
                job = backend.launch(what) if isinstance(what, Launch) else what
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
                backend.signal(job, signal.SIGTERM)
        if deadline is not None and not killed and (interrupt.insist or time.monotonic() > deadline):
            alive = [j for j in jobs if backend.poll(j) is None]
            if alive:
                why = "asked again" if interrupt.insist else f"still running after {STOP_GRACE_S} s"
                print(f"{why}: killing {len(alive)} trainer(s) (SIGKILL to each process group); each resumes from its "
                      "last checkpoint", file=sys.stderr, flush=True)
            for job in alive:
                backend.signal(job, signal.SIGKILL)
            killed = True
        for job, rc in [(j, rc) for j in jobs if (rc := backend.poll(j)) is not None]:
            jobs.remove(job)
            kind, msg = backend.collect(job, rc, stopping=interrupt.signum is not None)
            report(job.run, kind, msg, time.perf_counter() - job.started)
            if kind == "ok" and job.rest:
                queue.appendleft(list(job.rest))
        if jobs:
            time.sleep(POLL_S)
    return {**counts, "total": total, "stopped": stopped}


def record_timing(out: Path, entry: dict) -> None:
    """Append one line per sweep invocation to out/_sweeps.jsonl: the README's sweep time comes from
    here (a sweep that skipped finished runs is no timing of the whole)."""
    with (out / SWEEP_LOG).open("a") as fh:
        fh.write(json.dumps(entry) + "\n")


def timings(out: Path) -> list[dict]:
    """The invocations recorded in out/_sweeps.jsonl; a torn line (a sweep killed while appending it) or one that
    is not an invocation's record is skipped."""
    path = Path(out) / SWEEP_LOG
    if not path.is_file():
        return []
    need = ("argv", "runs", "ran", "skipped", "failed", "workers", "wall_s")
    entries = []
    for line in path.read_bytes().decode(errors="replace").splitlines():
        try:
            entry = json.loads(line)
        except ValueError:
            continue
        if isinstance(entry, dict) and all(k in entry for k in need):
            entries.append(entry)
    return entries
