"""Run many experiments at once: configs x learners x modes x seeds, each in its own run directory.

    python -m uavbs_marl.sweep --workers 2                 # the default sweep (under an hour here)
    python -m uavbs_marl.sweep --quick                     # a few minutes, for CI
    python -m uavbs_marl.report runs/sweep                 # the table and pictures from what exists

Every run is one `python -m uavbs_marl.train` process with a resolved config written first, so any
run can be rerun alone. The sweep is resumable: a finished run (summary.json with every learner
finished) is skipped, an interrupted one is continued with --resume. One line per run reports progress.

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
import json
import os
import subprocess
import sys
import time
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from .config import load_config
from .machine import machine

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
    episodes: int  # 0: as many as fit in the wall time of the run named by `after` (see execute)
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
    config_from_dict(data).save(path)
    return path


def status(run_dir: Path) -> str:
    s = run_dir / "summary.json"
    if s.exists():
        learners = json.loads(s.read_text()).get("learners", {})
        if learners and all(v.get("finished") for v in learners.values()):
            return "done"
    return "partial" if (run_dir / "config.toml").exists() else "new"


def _episodes_in_wall_time(run: Run, out: Path) -> int:
    """Table episodes that fit in the DQN's wall time, at the table's measured time per episode."""
    dqn_name, table_name = run.after
    wall = json.loads((out / dqn_name / "summary.json").read_text())["learners"]["dqn"]["wall_time_s"]
    tab = json.loads((out / table_name / "summary.json").read_text())["learners"]["tabular"]
    per_episode = tab["wall_time_s"] / tab["episodes"]
    return max(1, int(wall / per_episode))


def execute(run: Run, out: Path, config_dir: Path) -> tuple[Run, str, float]:
    run_dir = out / run.name
    state = status(run_dir)
    if run.episodes == 0:
        run.episodes = _episodes_in_wall_time(run, out)
    if state == "done":
        return run, "skipped (done)", 0.0
    cmd = [sys.executable, "-m", "uavbs_marl.train", "--quiet"]
    if state == "partial":
        cmd += ["--resume", str(run_dir)]
    else:
        cfg = write_config(run, config_dir, run_dir)
        cmd += ["--config", str(cfg), "--out", str(run_dir), "--force"]  # --force: leftovers of a crash
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")  # one core per worker
    t0 = time.perf_counter()
    log_path = out / "_logs" / f"{run.name}.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with log_path.open("a") as log:
        proc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        return run, f"FAILED (exit {proc.returncode}, see {log_path})", dt
    s = json.loads((run_dir / "summary.json").read_text())["learners"][run.learner]
    frac = s.get("fraction_of_optimum")
    return run, f"{s['mean_sum_rate']:.4f} bit/s/Hz" + (f" = {100 * frac:.1f} % of reference" if frac else ""), dt


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m uavbs_marl.sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("--workers", type=int, default=2, help="runs at once (default 2: this machine's cores)")
    p.add_argument("--seeds", type=int, default=3, help="seeds per setting (default 3)")
    p.add_argument("--quick", action="store_true", help="few episodes and one config: minutes, for CI")
    p.add_argument("--configs", nargs="+", help=f"config names in configs/ (default: {' '.join(CONFIGS)})")
    p.add_argument("--learners", nargs="+", choices=("tabular", "dqn"), default=("tabular", "dqn"))
    p.add_argument("--no-paper30", action="store_true", help="leave out the city30_n1 table-against-DQN runs")
    p.add_argument("--gap", action="store_true",
                   help="run only the gap-closing variants (own or difference rewards, the paper's budget) on --configs, "
                        f"and {PAPER30}'s DQN with the default (unscaled) replay memory")
    p.add_argument("--config-dir", type=Path, help="folder of the experiment files (default: the repository's configs/)")
    p.add_argument("--out", type=Path, default=Path("runs/sweep"))
    args = p.parse_args(argv)
    args.config_dir = args.config_dir or Path(__file__).resolve().parent.parent / "configs"
    if args.workers < 1 or args.seeds < 1:
        print("error: --workers and --seeds must be >= 1", file=sys.stderr)
        return 2
    mode = "quick" if args.quick else "default"
    configs = args.configs or (("paper_n2",) if args.quick else CONFIGS)
    for c in configs:
        if not (args.config_dir / f"{c}.toml").exists():
            print(f"error: --configs: no {c}.toml in {args.config_dir}", file=sys.stderr)
            return 2
    seeds = 1 if args.quick and args.seeds == 3 else args.seeds
    if args.gap:
        chains = [[r] for r in plan_gap(configs, seeds, mode, tuple(args.learners))]
    else:
        chains = [[r] for r in plan(configs, seeds, mode, tuple(args.learners))]
    if not args.no_paper30 and not args.quick and not args.gap:
        chains = plan_paper30(seeds, mode) + chains  # the longest runs first
    total = sum(len(c) for c in chains)
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"{total} runs, {args.workers} at a time, into {args.out}", flush=True)
    counts = {"done": 0, "failed": 0, "skipped": 0}
    lock = threading.Lock()
    t0 = time.perf_counter()

    def run_chain(chain):
        for r in chain:
            try:
                run, msg, dt = execute(r, args.out, args.config_dir)
            except Exception as err:  # a broken run must not hide the others' results
                run, msg, dt = r, f"FAILED ({type(err).__name__}: {err})", 0.0
            with lock:
                counts["done"] += 1
                counts["failed"] += msg.startswith("FAILED")
                counts["skipped"] += msg.startswith("skipped")
                print(f"[{counts['done']:3d}/{total}] {run.name:48s} {dt:7.1f} s  {msg}", flush=True)
            if msg.startswith("FAILED"):
                return  # later runs of the chain need this one

    with ThreadPoolExecutor(args.workers) as pool:
        for fut in [pool.submit(run_chain, c) for c in chains]:
            fut.result()
    failed = counts["failed"]
    wall = time.perf_counter() - t0
    print(f"sweep finished in {wall:.0f} s; {failed} failed", flush=True)
    record_timing(args.out, {
        "argv": list(sys.argv[1:] if argv is None else argv), "mode": "gap" if args.gap else mode,
        "workers": args.workers, "runs": total, "ran": counts["done"] - counts["skipped"],
        "skipped": counts["skipped"], "failed": failed, "wall_s": round(wall, 1), "machine": machine()})
    return 1 if failed else 0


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
