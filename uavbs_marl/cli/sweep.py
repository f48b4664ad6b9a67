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

This module is the command line only: the plan is plans.py (load_plan, the runs, each run's config), running
it is executor.py (run_chains, the stop, _sweeps.jsonl) on a backend: executor.LocalBackend (child processes) or
distributed.RayBackend (--backend ray).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import shlex
import signal
import sys
import time
from pathlib import Path

from .. import experiment, loggers, rundir
from ..agents import registry
from ..config import LogConfig, load_config
from ..distributed import RayBackend, check_address
from ..executor import SWEEP_LOG, Interrupt, LocalBackend, record_timing, run_chains
from ..machine import machine
from ..plans import (
    GOAL,
    PLAN_FILE,
    ROOT,
    load_plan,
    name_problem,
    plan,
    plan_gap,
    plan_goal,
    plan_paper30,
    run_table,
)
from ..validation import ConfigError


def is_sweep_folder(out: Path) -> bool:
    """Whether --out may be written into: empty, or a sweep's (its log, configs or logs, or a run directory of
    the project's). A sweep writes _configs/, _logs/ and its log beside the run directories: not into a user's
    folder."""
    try:
        entries = list(out.iterdir())
    except OSError:
        return True  # said when it is made a folder, or written
    return not entries or any(e.name in (SWEEP_LOG, "_configs", "_logs") or rundir.is_marked(e) for e in entries)


LOCAL_WORKERS = 2  # --workers on the local backend: this machine's cores


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uavbs sweep", description=__doc__.split("\n\n")[0])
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
    p.add_argument("--figures", action="store_true",
                   help="each run draws its own figures as train does (default: the plan's run_figures; the report "
                        "draws the sweep's, and python -m uavbs_marl.plots RUN_DIR a run's)")
    p.add_argument("--tensorboard", action="store_true",
                   help="each run also writes TensorBoard's events into its run directory ([log] tensorboard): "
                        "tensorboard --logdir OUT shows the sweep")
    p.add_argument("--plan", type=Path, default=PLAN_FILE, help="the sweep's plan (default: configs/sweep.toml)")
    p.add_argument("--config-dir", type=Path, help="folder of the experiment files (default: the repository's configs/)")
    p.add_argument("--out", type=Path, default=Path("runs/sweep"))
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser().parse_args(argv)
    args.config_dir = args.config_dir or ROOT / "configs"
    try:
        sp = load_plan(args.plan)
    except ConfigError as err:
        print(f"error: {args.plan}: {err}", file=sys.stderr)
        return 2
    if args.figures:
        sp = dataclasses.replace(sp, run_figures=True)
    if args.tensorboard and args.backend == "ray":
        print("error: --tensorboard: the Ray backend brings back a run's files (rundir.run_files), not TensorBoard's "
              "events: use the local backend", file=sys.stderr)
        return 2
    if args.tensorboard:
        try:
            loggers.check(LogConfig(tensorboard=True))  # the package, before any run starts
        except ConfigError as err:
            print(f"error: --tensorboard {err.allowed}", file=sys.stderr)
            return 2
        sp = dataclasses.replace(sp, run_tensorboard=True)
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
    checked = set()  # every run's experiment as train resolves it (the plan's changes, memory, ...), before any starts
    for run in (r for chain in chains for r in chain):
        key = (run.config, run.learner, run.variant, run.episodes)  # the seed changes no rule
        if key in checked:
            continue
        checked.add(key)
        try:
            experiment.resolve(run_table(run, args.config_dir, sp))
        except ConfigError as err:
            print(f"error: run {run.name}: {err}", file=sys.stderr)
            return 2
    if args.out.is_dir() and not is_sweep_folder(args.out):
        print(f"error: --out {args.out}: holds files this project did not write (no run directory, {SWEEP_LOG}, "
              "_configs or _logs of a sweep): give a new or empty folder", file=sys.stderr)
        return 2
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        print(f"error: --out {args.out}: cannot be made a folder ({err.strerror or err})", file=sys.stderr)
        return 2
    with contextlib.ExitStack() as stack:
        backend = LocalBackend()
        if args.backend == "ray":
            try:
                backend = stack.enter_context(RayBackend(args.address, args.workers))
            except ConfigError as err:
                print(f"error: {err}", file=sys.stderr)
                return 2
            print(backend.describe(), flush=True)
        args.workers = args.workers or (backend.cpus() if args.backend == "ray" else LOCAL_WORKERS)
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


if __name__ == "__main__":
    sys.exit(main())
