"""Train the learners on an experiment and write a run directory.

    python -m uavbs_marl.train --n-uavs 1                 # the paper: tabular and DQN, figures included
    python -m uavbs_marl.train --config configs/paper_n2.toml --agent dqn --seed 3
    python -m uavbs_marl.train --resume runs/paper_n1      # continue an interrupted run exactly

The run directory holds config.toml (the resolved configuration: rerun it with --config),
metrics.csv (one row per episode and learner), the checkpoints (tabular.npz, dqn.pt), summary.json
(per learner: the greedy policy's expected mean sum rate, the exact optimum, the fraction reached,
safety activations and the trajectory) and the figures fig2_trajectory.png and fig3_learning_curves.png.

Ctrl-C or SIGTERM stops at the end of the current chunk of episodes, writes a checkpoint and exits
with status 130; --resume then ends where the uninterrupted run would have ended.
"""

from __future__ import annotations

import argparse
import json
import shutil
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from . import checkpoint
from .config import ExperimentConfig, config_from_dict, load_config
from .validation import ConfigError

LEARNERS = ("tabular", "dqn")
METRIC_COLUMNS = ("mean_sum_rate", "return", "safety", "bumps", "collisions", "epsilon", "step_size", "loss")
CHUNK = {"tabular": 20_000, "dqn": 512}  # episodes between progress updates (and chances to stop)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m uavbs_marl.train", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n-uavs", type=int, help="number of UAVs (replaces the scenario's; landing cells by rule)")
    p.add_argument("--config", type=Path, help="experiment TOML file (default: the paper's setup)")
    p.add_argument("--agent", choices=("tabular", "dqn", "both"), help="learners to train (default: both)")
    p.add_argument("--episodes", type=int, help="episodes per learner (default: the paper's, 800,000 / 27,000)")
    p.add_argument("--seed", type=int, help="seed of the environment and learners (default 0)")
    p.add_argument("--out", type=Path, help="run directory (default: runs/<scenario>_n<N>_s<seed>)")
    p.add_argument("--device", choices=("cpu", "cuda", "auto"), help="torch device of the DQN (default cpu)")
    p.add_argument("--resume", type=Path, metavar="DIR", help="continue the interrupted run in DIR")
    p.add_argument("--force", action="store_true", help="replace an existing run directory given by --out")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p.parse_args(argv)


def resolve_config(args: argparse.Namespace) -> ExperimentConfig:
    """The experiment's config with the command line applied; every value validated."""
    cfg = load_config(args.config)
    data = cfg.to_dict()
    if args.n_uavs is not None:
        data["env"]["n_uavs"] = args.n_uavs
    for name in ("agent", "episodes", "seed", "device"):
        value = getattr(args, name)
        if value is not None:
            data["train"][name] = value
    episodes = data["train"].pop("episodes", None)
    if episodes is not None:  # the resolved file names each learner's own count
        data["tabular"]["episodes"] = episodes
        data["dqn"]["episodes"] = episodes
    cfg = config_from_dict(data)
    # Apply n_uavs to the scenario itself, so config.toml's [scenario] is the world that was flown.
    resolved = cfg.to_dict()
    resolved["scenario"] = cfg.resolved_scenario().to_dict()
    resolved["env"].pop("n_uavs", None)
    cfg = config_from_dict(resolved)
    from .resources import check_experiment  # memory and setup time, before anything is written or computed

    check_experiment(cfg)
    return cfg


def default_run_dir(cfg: ExperimentConfig) -> Path:
    return Path("runs") / f"{cfg.scenario.name}_n{cfg.scenario.n_uavs}_s{cfg.train.seed}"


def learners_of(cfg: ExperimentConfig) -> list[str]:
    return list(LEARNERS) if cfg.train.agent == "both" else [cfg.train.agent]


def make_learner(kind: str, cfg: ExperimentConfig):
    env = cfg.env
    if kind == "tabular":
        from .agents.tabular import TabularLearner

        return TabularLearner(cfg.resolved_scenario(), cfg.tabular, env.association, env.reward_sharing, seed=cfg.train.seed)
    from .agents.dqn import DQNLearner

    return DQNLearner(cfg.resolved_scenario(), cfg.dqn, env.association, env.reward_sharing, env.observe_others,
                      seed=cfg.train.seed, device=cfg.train.device)


class StopRequest:
    """Turns Ctrl-C and SIGTERM into a flag checked between chunks of episodes."""

    def __init__(self):
        self.requested = False
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:  # a second Ctrl-C: the user insists
            raise KeyboardInterrupt
        self.requested = True
        print(f"\n{signal.Signals(signum).name}: stopping after this chunk and writing a checkpoint ...",
              file=sys.stderr, flush=True)

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


class MetricsFile:
    """metrics.csv: appended chunk by chunk; on resume, rows past each checkpoint are dropped."""

    HEADER = ("learner", "episode") + METRIC_COLUMNS

    def __init__(self, path: Path):
        self.path = path
        if not path.exists():
            path.write_text(",".join(self.HEADER) + "\n")

    def truncate(self, kind: str, episodes: int) -> None:
        """Drop `kind`'s rows from episode `episodes` on (written after its last checkpoint). Streams
        the file, so it works for runs of millions of episodes."""
        tmp = self.path.with_suffix(".tmp")
        dropped = False
        with self.path.open() as src, tmp.open("w") as dst:
            dst.write(src.readline())
            for line in src:
                if line.startswith(kind + ",") and int(line.split(",", 2)[1]) >= episodes:
                    dropped = True
                    continue
                dst.write(line)
        if dropped:
            tmp.replace(self.path)
        else:
            tmp.unlink()

    def append(self, kind: str, first_episode: int, metrics: dict[str, np.ndarray]) -> None:
        n = len(metrics["mean_sum_rate"])
        # one %-format per row: 7 times faster than numpy's char.mod + join (a tabular run writes 10^6 rows)
        row = kind.replace("%", "%%") + ",%d" + ",%.6g" * len(METRIC_COLUMNS)
        cols = [range(first_episode, first_episode + n)]
        cols += [np.asarray(metrics[c], dtype=np.float64).tolist() for c in METRIC_COLUMNS]
        with self.path.open("a") as fh:
            fh.write("\n".join([row % r for r in zip(*cols)]) + "\n")


def train_learner(kind: str, cfg: ExperimentConfig, run_dir: Path, metrics: MetricsFile, stop: StopRequest,
                  resume: bool, quiet: bool) -> tuple[Any, dict[str, Any]]:
    """Train (or continue) one learner; returns it with its meta (episode, wall_time_s, finished)."""
    from tqdm import tqdm

    config = cfg.to_dict()
    learner = make_learner(kind, cfg)
    wall = 0.0
    if resume and checkpoint.checkpoint_path(run_dir, kind).exists():
        state, header = checkpoint.load(run_dir, kind, config)
        learner.load_state_dict(state)
        wall = float(header.get("wall_time_s", 0.0))
    metrics.truncate(kind, learner.episode)
    total = learner.cfg.episodes
    every = cfg.train.checkpoint_every or max(CHUNK[kind], total // 50)
    last_saved = learner.episode

    def save():
        checkpoint.save(run_dir, kind, learner.state_dict(), config,
                        {"episode": learner.episode, "wall_time_s": wall})

    bar = tqdm(total=total, initial=learner.episode, desc=f"{kind:7s}", unit="ep", disable=quiet,
               dynamic_ncols=True, smoothing=0.1)
    while learner.episode < total and not stop.requested:
        first = learner.episode
        n = min(CHUNK[kind], total - first)
        t0 = time.perf_counter()
        m = learner.train(n)
        wall += time.perf_counter() - t0
        metrics.append(kind, first, m)
        bar.update(learner.episode - first)
        bar.set_postfix(rate=f"{np.mean(m['mean_sum_rate']):.3f}", eps=f"{m['epsilon'][-1]:.3f}")
        if learner.episode - last_saved >= every:
            save()
            last_saved = learner.episode
    bar.close()
    save()
    return learner, {"episode": learner.episode, "wall_time_s": wall, "finished": learner.episode >= total}


def summarize(kind: str, learner, cfg: ExperimentConfig, meta: dict[str, Any], reference: dict[str, Any]) -> dict:
    """The greedy policy's expected performance, against the reference, with its trajectory."""
    from .agents.rollout import rollout

    env = cfg.env
    r = rollout(cfg.scenario, learner.policy, 1, cfg.train.seed, env.association, env.reward_sharing, expected=True)
    value = float(r.mean_sum_rate[0])
    opt = reference.get("optimal_mean_sum_rate")
    rand = reference.get("random_mean_sum_rate")
    out = {
        "episodes": int(meta["episode"]),
        "finished": bool(meta["finished"]),
        "wall_time_s": round(float(meta["wall_time_s"]), 3),
        "mean_sum_rate": value,
        "optimal_mean_sum_rate": opt,
        "fraction_of_optimum": None if opt is None else value / opt,
        "random_mean_sum_rate": rand,
        "normalised_score": None if opt is None else (value - rand) / (opt - rand),
        "safety_activations": int(r.safety.sum()),
        "boundary_hits": int(r.bumps.sum()),
        "collisions": int(r.collisions.sum()),
        "landed": bool(r.landed[0]),
        "trajectory": {f"uav_{n}": r.cells[0, :, n].tolist() for n in range(cfg.scenario.n_uavs)},
    }
    if kind == "tabular":
        x, y = cfg.scenario.landing[0]
        out["q_start"] = [float(q) for q in learner.q_values(0, int(x), int(y), 0)]
    return out


def reference_values(cfg: ExperimentConfig) -> dict[str, Any]:
    """The reference flight (exact optimum for N <= 2, iterated best response beyond) and the random
    policy's expected mean sum rate."""
    from .agents.joint import reference
    from .agents.rollout import random_policy, rollout

    env = cfg.env
    plan = reference(cfg.scenario, env.association)
    rand = rollout(cfg.scenario, random_policy(cfg.train.seed), 2000, cfg.train.seed, env.association,
                   env.reward_sharing, expected=True)
    return {
        "optimal_mean_sum_rate": plan.value,
        "reference_method": plan.method,
        "optimal_trajectory": {f"uav_{n}": plan.cells[:, n].tolist() for n in range(cfg.scenario.n_uavs)},
        "random_mean_sum_rate": float(rand.mean_sum_rate.mean()),
    }


def prepare_run_dir(args: argparse.Namespace) -> tuple[ExperimentConfig, Path, bool]:
    if args.resume is not None:
        given = [f"--{n.replace('_', '-')}" for n in ("n_uavs", "config", "agent", "episodes", "seed", "out")
                 if getattr(args, n) is not None]
        if given or args.force:
            raise ConfigError("--resume", str(args.resume),
                              f"takes its configuration from the run directory; drop {', '.join(given or ['--force'])}")
        run_dir = args.resume
        if not (run_dir / "config.toml").exists():
            raise ConfigError("--resume", str(run_dir), "must be a run directory holding config.toml")
        cfg = load_config(run_dir / "config.toml")
        if args.device is not None:
            cfg.train.device = args.device
        return cfg, run_dir, True
    cfg = resolve_config(args)
    run_dir = args.out or default_run_dir(cfg)
    if run_dir.exists() and any(run_dir.iterdir()):
        if not args.force:
            raise ConfigError("--out", str(run_dir),
                              "already exists and is not empty: pass --resume to continue it or --force to replace it")
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    cfg.save(run_dir / "config.toml")
    return cfg, run_dir, False


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        cfg, run_dir, resume = prepare_run_dir(args)
    except (ConfigError, checkpoint.CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"run directory: {run_dir}\n{cfg.scenario!r}", flush=True)
    metrics = MetricsFile(run_dir / "metrics.csv")
    reference = reference_values(cfg)
    print(f"reference ({reference['reference_method']}): {reference['optimal_mean_sum_rate']:.4f} bit/s/Hz; "
          f"random moves: {reference['random_mean_sum_rate']:.4f}", flush=True)
    summary: dict[str, Any] = {"reference": reference, "learners": {}}
    with StopRequest() as stop:
        for kind in learners_of(cfg):
            try:
                learner, meta = train_learner(kind, cfg, run_dir, metrics, stop, resume, args.quiet)
            except checkpoint.CheckpointError as err:
                print(f"error: {err}", file=sys.stderr)
                return 2
            summary["learners"][kind] = summarize(kind, learner, cfg, meta, reference)
            if stop.requested:
                break
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    _print_summary(summary)
    if stop.requested:
        print(f"interrupted; checkpoint written. Continue with: python -m uavbs_marl.train --resume {run_dir}",
              file=sys.stderr)
        return 130
    from .plots import make_figures

    for path in make_figures(run_dir):
        print(f"figure: {path}")
    return 0


def _print_summary(summary: dict) -> None:
    for kind, s in summary["learners"].items():
        frac = s["fraction_of_optimum"]
        print(f"{kind:8s} episodes {s['episodes']:>9,d}  wall {s['wall_time_s']:8.1f} s  "
              f"mean sum rate {s['mean_sum_rate']:.4f}" + (f"  = {100 * frac:.1f} % of the optimum" if frac else "")
              + f"  safety activations {s['safety_activations']}  landed {s['landed']}")


if __name__ == "__main__":
    sys.exit(main())
