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

What it runs is data, configs/sweep.toml (`--plan`; validated by `load_plan`): the configs, the learners,
the episode counts, the variants (a base setting and one change at a time from it: association all,
own reward, the other UAVs' positions in the observation, parameter sharing), each run for every
learner that accepts it and every seed; the gap-closing variants and ablations of `--gap`; and the
paper's 30 x 30 claim on city30_n1 (the DQN for its 27,000 episodes, the table for the same 27,000
episodes, and the table for as many episodes as fit in the DQN's wall time, measured in the same sweep).
"""

from __future__ import annotations

import argparse
import contextlib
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

from . import rundir
from .agents import registry
from .config import config_from_dict, load_config, sections
from .distributed import RayBackend, check_address
from .machine import machine
from .orphan import guarded
from .validation import ConfigError, check_int, check_keys, check_str, read_toml

ROOT = Path(__file__).resolve().parent.parent
PLAN_FILE = ROOT / "configs" / "sweep.toml"
MODES = ("default", "quick")
GOAL = "goal"  # the variant name of the goal runs: each learner's one multi-UAV setting ([goal] in the plan)


@dataclass(frozen=True)
class Ablation:
    config: str
    learner: str
    changes: dict


@dataclass(frozen=True)
class SweepPlan:
    """configs/sweep.toml, validated: what the sweep runs (see the file for the meaning of each key)."""

    configs: tuple[str, ...]
    quick_configs: tuple[str, ...]
    learners: tuple[str, ...]
    multi_uav_only: tuple[str, ...]
    episodes: dict  # mode -> learner -> episodes
    variants: dict  # name -> {table: {key: value}}
    gap_variants: dict
    gap_only: dict  # gap variant -> the learners it runs for
    gap_episodes: dict
    ablations: dict  # name -> Ablation
    paper30: dict  # config, learner, rival, episodes {mode: n}
    goal_configs: tuple[str, ...] = ()
    goal_settings: dict | None = None  # learner -> {table: {key: value}}: its one setting for multi-UAV configs
    goal_episodes: dict | None = None  # mode -> learner -> episodes

    def changes(self, variant: str, learner: str | None = None) -> dict:
        """The tables a variant changes (the paper30 chain's variants change none); the goal variant's
        depend on the learner."""
        if variant == GOAL:
            return self.goal_settings[learner]
        if variant in self.ablations:
            return self.ablations[variant].changes
        return {**self.variants, **self.gap_variants}.get(variant, {})


NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*(\.[A-Za-z0-9_-]+)*")


def name_problem(name: str) -> str | None:
    """Why `name` is no config (or learner) name, or None: a name is one harmless path component (letters, digits,
    '-', '_', single inner dots), never a path: the runs and _configs/ of a name go directly under --out."""
    if not NAME.fullmatch(name):
        return "must be a name (letters, digits, '-', '_'), not a path"
    return None


def _names(where: str, value, allowed=None) -> tuple[str, ...]:
    if not isinstance(value, list) or not value:
        raise ConfigError(where, value, "must be a non-empty list of names")
    for i, v in enumerate(value):
        check_str(f"{where}[{i}]", v, 100)
        if name_problem(v):
            raise ConfigError(f"{where}[{i}]", v, name_problem(v))
        if allowed is not None and v not in allowed:
            raise ConfigError(f"{where}[{i}]", v, "must be one of " + ", ".join(allowed))
    return tuple(value)


def _name(where: str, value) -> str:
    return _names(where, [value])[0] if isinstance(value, str) else check_str(where, value, 100)


def _learner_names(where: str, value) -> tuple[str, ...]:
    return _names(where, value, registry.names())


def _table(where: str, value, keys=None) -> dict:
    if not isinstance(value, dict):
        raise ConfigError(where, value, "must be a table")
    if keys is not None:
        check_keys(where, value, keys)
    return value


def _variants(where: str, value) -> dict:
    """{name: {table: {key: value}}}; the tables are those of an experiment file (their values are
    checked when a run's config is written, as every config's)."""
    out = {}
    for name, changes in _table(where, value).items():
        check_keys(f"{where}.{name}", _table(f"{where}.{name}", changes), sections())
        for section, values in changes.items():
            _table(f"{where}.{name}.{section}", values)
        out[name] = changes
    return out


def _episodes(where: str, value, learners) -> dict:
    out = {}
    for mode in MODES:
        table = _table(f"{where}.{mode}", _table(where, value, MODES).get(mode), registry.names())
        missing = [name for name in learners if name not in table]
        if missing:
            raise ConfigError(f"{where}.{mode}", table, f"must give the episodes of {', '.join(missing)}")
        out[mode] = {k: check_int(f"{where}.{mode}.{k}", v, 1, 10**9) for k, v in table.items()}
    return out


def load_plan(path: Path = PLAN_FILE) -> SweepPlan:
    """Read and validate the sweep's plan; a ConfigError names the key that is wrong."""
    data = read_toml(path, "sweep plan")
    check_keys("", data, ("sweep", "episodes", "variants", "gap", "ablations", "paper30", "goal"))
    sw = _table("sweep", data.get("sweep", {}), ("configs", "quick_configs", "learners", "multi_uav_only"))
    configs = _names("sweep.configs", sw.get("configs"))
    quick_configs = _names("sweep.quick_configs", sw.get("quick_configs"))
    learners = _learner_names("sweep.learners", sw.get("learners"))
    multi_uav_only = _learner_names("sweep.multi_uav_only", sw["multi_uav_only"]) if "multi_uav_only" in sw else ()
    episodes = _episodes("episodes", data.get("episodes"), learners)
    variants = _variants("variants", data.get("variants", {"base": {}}))
    gap = _table("gap", data.get("gap", {}), ("only", "episodes", "variants"))
    gap_variants = _variants("gap.variants", gap.get("variants", {}))
    gap_only = {}
    for name, only in _table("gap.only", gap.get("only", {}), list(gap_variants)).items():
        gap_only[name] = _learner_names(f"gap.only.{name}", only)
    ablations = {}
    for name, a in _table("ablations", data.get("ablations", {})).items():
        a = _table(f"ablations.{name}", a, ("config", "learner", "changes"))
        ablations[name] = Ablation(_name(f"ablations.{name}.config", a.get("config")),
                                   _learner_names(f"ablations.{name}.learner", [a.get("learner")])[0],
                                   _variants("ablations", {name: a.get("changes", {})})[name])
    # the gap runs the learners that have episodes here; the ablations' learners must have them
    gap_episodes = _episodes("gap.episodes", gap.get("episodes", {"default": {}, "quick": {}}),
                             sorted({a.learner for a in ablations.values()}))
    p30 = _table("paper30", data.get("paper30"), ("config", "learner", "rival", "episodes"))
    paper30 = {"config": _name("paper30.config", p30.get("config")),
               "learner": _learner_names("paper30.learner", [p30.get("learner")])[0],
               "rival": _learner_names("paper30.rival", [p30.get("rival")])[0],
               "episodes": {m: check_int(f"paper30.episodes.{m}", _table("paper30.episodes", p30.get("episodes"),
                                                                         MODES).get(m), 1, 10**9) for m in MODES}}
    goal = _table("goal", data.get("goal", {}), ("configs", "settings", "episodes"))
    goal_settings = _variants("goal.settings", goal.get("settings", {}))
    check_keys("goal.settings", goal_settings, registry.names())
    for learner, changes in goal_settings.items():
        if not accepts(learner, changes):
            raise ConfigError(f"goal.settings.{learner}", changes, f"must be a setting that {learner} accepts "
                              "(its reward modes; observe_others only for learners that read it)")
    goal_configs = _names("goal.configs", goal["configs"]) if "configs" in goal else ()
    goal_episodes = _episodes("goal.episodes", goal.get("episodes", {"default": {}, "quick": {}}), list(goal_settings))
    clash = [v for v in (*variants, *gap_variants, *ablations) if v == GOAL]
    if clash:
        raise ConfigError("variants", GOAL, "is the name of the goal runs: give the variant another name")
    return SweepPlan(configs, quick_configs, learners, multi_uav_only, episodes, variants, gap_variants, gap_only,
                     gap_episodes, ablations, paper30, goal_configs, goal_settings, goal_episodes)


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


def accepts(learner: str, changes: dict) -> bool:
    """Whether a learner can run a variant: it reads observe_others if the variant sets it, and learns
    from the variant's reward mode."""
    spec = registry.get(learner)
    env = changes.get("env", {})
    if env.get("observe_others") and not spec.observe_others:
        return False
    return env.get("reward_sharing", "team") in spec.reward_sharing


def plan_paper30(seeds: int, mode: str, sp: SweepPlan | None = None) -> list[list[Run]]:
    """Per seed, a chain: the learner (DQN) for its episodes -> the rival (table) for as many -> the rival
    for the learner's wall time."""
    p = (sp or load_plan()).paper30
    n = p["episodes"][mode]
    chains = []
    for s in range(seeds):
        first = Run(p["config"], p["learner"], "base", s, n)
        same = Run(p["config"], p["rival"], "same_episodes", s, n)
        wall = Run(p["config"], p["rival"], "same_wall_time", s, 0, after=(first.name, same.name))
        chains.append([first, same, wall])
    return chains


def plan_gap(configs, seeds: int, mode: str, learners=None, sp: SweepPlan | None = None) -> list[Run]:
    sp = sp or load_plan()
    learners = sp.learners if learners is None else learners
    runs = [Run(c, learner, v, s, sp.gap_episodes[mode][learner])
            for c in configs for learner in learners for v, changes in sp.gap_variants.items() for s in range(seeds)
            if learner in sp.gap_only.get(v, learners) and accepts(learner, changes)
            and learner in sp.gap_episodes[mode]]
    runs += [Run(a.config, a.learner, v, s, sp.gap_episodes[mode][a.learner])
             for v, a in sp.ablations.items() if a.learner in learners for s in range(seeds)]
    return runs


def plan_goal(configs, seeds: int, mode: str, learners=None, sp: SweepPlan | None = None,
              n_uavs: dict[str, int] | None = None) -> list[Run]:
    """Each learner's one multi-UAV setting ([goal] in the plan) on every config and seed, all named
    variant "goal"; the plan's multi_uav_only learners skip single-UAV configs as in `plan`."""
    sp = sp or load_plan()
    learners = sp.learners if learners is None else learners
    return [Run(c, learner, GOAL, s, sp.goal_episodes[mode][learner])
            for c in configs for learner in learners if learner in sp.goal_settings
            if not (learner in sp.multi_uav_only and n_uavs is not None and n_uavs[c] < 2)
            for s in range(seeds)]


def plan(configs, seeds: int, mode: str, learners=None, sp: SweepPlan | None = None,
         n_uavs: dict[str, int] | None = None) -> list[Run]:
    """Every variant on every config, for each learner (that accepts it) and seed. `n_uavs`: each config's
    UAV count, for the plan's multi_uav_only learners (not given: every config counts as multi-UAV)."""
    sp = sp or load_plan()
    learners = sp.learners if learners is None else learners
    runs = []
    for c in configs:
        for learner in learners:
            if learner in sp.multi_uav_only and n_uavs is not None and n_uavs[c] < 2:
                continue
            for variant, changes in sp.variants.items():
                if not accepts(learner, changes):
                    continue
                for s in range(seeds):
                    runs.append(Run(c, learner, variant, s, sp.episodes[mode][learner]))
    return runs


def write_config(run: Run, config_dir: Path, run_dir: Path, sp: SweepPlan | None = None) -> Path:
    cfg = load_config(config_dir / f"{run.config}.toml")
    data = cfg.to_dict()
    for section, values in (sp or load_plan()).changes(run.variant, run.learner).items():
        data[section].update(values)
    data["train"].update({"agent": run.learner, "seed": run.seed, "variant": run.variant})
    data[run.learner]["episodes"] = run.episodes
    # Beside the run directory, not in it: train --force would replace the run directory's contents.
    path = run_dir.parent / "_configs" / f"{run_dir.name}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")  # renamed into place: never half a file
    config_from_dict(data).save(tmp)
    os.replace(tmp, path)
    return path


def _episodes_in_wall_time(run: Run, out: Path) -> int:
    """Episodes of the rival (the table) that fit in the learner's (the DQN's) wall time, at the rival's
    measured time per episode. The runs' learners are the second part of their names."""
    first, same = run.after
    wall = json.loads((out / first / "summary.json").read_text())["learners"][first.split("__")[1]]["wall_time_s"]
    tab = json.loads((out / same / "summary.json").read_text())["learners"][same.split("__")[1]]
    per_episode = tab["wall_time_s"] / tab["episodes"]
    return max(1, int(wall / per_episode))


@dataclass
class Job:
    """A run's trainer process, and the runs of its chain that wait for it."""
    run: Run
    proc: subprocess.Popen
    log: Path
    started: float
    note: str = ""  # said after the run's result
    rest: tuple[Run, ...] = ()


def start(run: Run, out: Path, config_dir: Path, sp: SweepPlan | None = None, backend=None) -> Job | str:
    """Start run's trainer in a process group of its own (Ctrl-C on the terminal reaches the sweep only, which
    stops the trainers itself), or as a task of `backend` (distributed.RayBackend); or say why not: finished
    already, or locked by another trainer."""
    run_dir = out / run.name
    state = rundir.status(run_dir)
    if state == rundir.FINISHED:
        return "skipped (done)"
    if state == rundir.RUNNING:  # another sweep's or a lone trainer: reported, not raced
        return f"LOCKED by a running trainer ({holder_text(run_dir)}): not started; rerun the sweep when it has ended"
    if run.episodes == 0:
        run.episodes = _episodes_in_wall_time(run, out)
    cmd = [sys.executable, "-m", "uavbs_marl.train", "--quiet"]
    note, cfg = "", None
    if state == rundir.INTERRUPTED:
        cmd += ["--resume", str(run_dir)]
        problem = rundir.read_summary(run_dir)[1]
        note = f" ({problem}: resumed from the checkpoint)" if problem else ""
    else:
        cfg = write_config(run, config_dir, run_dir, sp)
        cmd += ["--config", str(cfg), "--out", str(run_dir), "--force"]  # --force: leftovers of a crash
    if backend is not None:  # the same trainer command, run by a Ray task on some node (cfg None: resume)
        return backend.launch(Job(run, None, log_path(run, out), time.perf_counter(), note), run_dir, cfg)
    return spawn(run, cmd, out, note)


def holder_text(run_dir: Path) -> str:
    """Who holds run_dir's lock, for the LOCKED line ("PID 4242"; unknown where it has not written its PID or has
    just let go)."""
    pid = rundir.holder_pid(run_dir)
    return f"PID {pid if pid not in (None, rundir.NO_PID) else 'unknown'}"


def log_path(run: Run, out: Path) -> Path:
    path = out / "_logs" / f"{run.name}.log"
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def spawn(run: Run, cmd: list[str], out: Path, note: str = "") -> Job:
    """Run's command (a Python command line) as a trainer of the sweep: one core, its output in out/_logs, in a
    process group of its own, behind the orphan guard."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")  # one core per worker
    log = log_path(run, out)
    with log.open("a") as fh:
        proc = subprocess.Popen(guarded(cmd), stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    return Job(run, proc, log, time.perf_counter(), note)


def finish(job: Job, out: Path, stopping: bool) -> tuple[str, str]:
    """What became of a trainer that has exited: ("ok" | "stopped" | "failed", the message of its line)."""
    run, rc = job.run, job.proc.returncode
    run_dir = out / run.name
    summary, problem = rundir.read_summary(run_dir)
    mine = (summary or {}).get("learners", {}).get(run.learner, {})
    if rundir.status(run_dir) == rundir.FINISHED:  # exit 0; or 130 where the stop came during the last chunk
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
               sp: SweepPlan | None = None, backend=None, starter=None) -> dict:
    """Run the chains, `workers` trainers at a time, each chain's runs in order; one line per run. On a stop
    signal: start nothing new, send every trainer's process group SIGTERM, wait for them (STOP_GRACE_S, or until a
    second signal), then SIGKILL what is left. Returns the counts and the names of the runs stopped midway.
    `starter(run, out, config_dir, sp)` starts a run (default `start`, the trainer's)."""
    starter = starter or start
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
                job = starter(run, out, config_dir, sp, backend) if backend else starter(run, out, config_dir, sp)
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
    p.add_argument("--configs", nargs="+", help="config names in configs/ (default: the plan's, configs/sweep.toml)")
    p.add_argument("--learners", nargs="+", choices=registry.names(),
                   help="learners to run (default: the plan's)")
    p.add_argument("--no-paper30", action="store_true", help="leave out the paper's 30 x 30 table-against-DQN runs")
    p.add_argument("--gap", action="store_true",
                   help="run only the plan's gap-closing variants (own or difference rewards, the paper's budget) on "
                        "--configs, and its ablations")
    p.add_argument("--goal", action="store_true",
                   help="run only each learner's one multi-UAV setting (the plan's [goal]) on its goal configs "
                        "(or --configs), the runs the report's goal table scores")
    p.add_argument("--episodes", type=int, help="episodes of every run, every learner (default: the plan's)")
    p.add_argument("--plan", type=Path, default=PLAN_FILE, help="the sweep's plan (default: configs/sweep.toml)")
    p.add_argument("--config-dir", type=Path, help="folder of the experiment files (default: the repository's configs/)")
    p.add_argument("--out", type=Path, default=Path("runs/sweep"))
    args = p.parse_args(argv)
    args.config_dir = args.config_dir or ROOT / "configs"
    try:
        sp = load_plan(args.plan)
    except ConfigError as err:
        print(f"error: {args.plan}: {err}", file=sys.stderr)
        return 2
    if args.address is not None and args.backend != "ray":
        print("error: --address is for --backend ray", file=sys.stderr)
        return 2
    if args.address is not None:
        try:
            check_address(args.address)  # before anything is planned or written
        except ConfigError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
    if (args.workers is not None and args.workers < 1) or args.seeds < 1 or (args.episodes is not None and args.episodes < 1):
        print("error: --workers, --seeds and --episodes must be >= 1", file=sys.stderr)
        return 2
    if args.gap and args.goal:
        print("error: --gap and --goal are different plans: give one of them", file=sys.stderr)
        return 2
    if args.goal and not sp.goal_settings:
        print(f"error: {args.plan}: has no [goal] settings for --goal", file=sys.stderr)
        return 2
    mode = "quick" if args.quick else "default"
    configs = args.configs or (sp.quick_configs if args.quick else sp.goal_configs if args.goal else sp.configs)
    learners = tuple(args.learners or sp.learners)
    for c in configs:
        if name_problem(c):
            print(f"error: --configs {c!r}: {name_problem(c)} (the name of a .toml file in --config-dir)", file=sys.stderr)
            return 2
        if not (args.config_dir / f"{c}.toml").is_file():
            print(f"error: --configs: no {c}.toml in {args.config_dir}", file=sys.stderr)
            return 2
    seeds = 1 if args.quick and args.seeds == 3 else args.seeds
    try:
        n_uavs = {c: load_config(args.config_dir / f"{c}.toml").scenario.n_uavs for c in configs}
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.gap:
        chains = [[r] for r in plan_gap(configs, seeds, mode, learners, sp)]
    elif args.goal:
        chains = [[r] for r in plan_goal(configs, seeds, mode, learners, sp, n_uavs)]
    else:
        chains = [[r] for r in plan(configs, seeds, mode, learners, sp, n_uavs)]
    if not args.no_paper30 and not args.quick and not args.gap and not args.goal:
        chains = plan_paper30(seeds, mode, sp) + chains  # the longest runs first
    for run in (r for chain in chains for r in chain):
        if args.episodes and run.episodes:  # 0 stays: the table's run in the DQN's wall time
            run.episodes = args.episodes
    for c in sorted({r.config for chain in chains for r in chain}):  # every config checked before any run starts
        try:
            load_config(args.config_dir / f"{c}.toml")
        except ConfigError as err:
            hint = "" if c in configs else " (the paper30 runs or an ablation need it: --no-paper30 leaves them out)"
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
            try:
                backend = stack.enter_context(RayBackend(args.address, args.workers))
            except ConfigError as err:
                print(f"error: {err}", file=sys.stderr)
                return 2
            print(backend.describe(), flush=True)
        args.workers = args.workers or (backend.cpus() if backend else 2)
        return _sweep(args, argv, chains, mode, sp, backend)


def _sweep(args, argv, chains, mode, sp, backend) -> int:
    total = sum(len(c) for c in chains)
    print(f"{total} runs, {args.workers} at a time, into {args.out}", flush=True)
    t0 = time.perf_counter()
    with Interrupt() as interrupt:  # still held while the result is recorded: a late Ctrl-C tears no line
        counts = run_chains(chains, args.out, args.config_dir, args.workers, interrupt, sp, backend)
        wall = time.perf_counter() - t0
        failed, skipped, locked, stopped = counts["failed"], counts["skipped"], counts["locked"], counts["stopped"]
        entry = {"argv": argv, "mode": "gap" if args.gap else GOAL if args.goal else mode, "backend": args.backend, "workers": args.workers,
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
    """The invocations recorded in out/_sweeps.jsonl; a torn line (a sweep killed while appending it) or one that
    is not an invocation's record is skipped."""
    path = Path(out) / "_sweeps.jsonl"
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


if __name__ == "__main__":
    sys.exit(main())
