"""Monte Carlo evaluation of a run's greedy policies, with sampled fading.

    python -m uavbs_marl.evaluate RUN_DIR [--episodes 10000] [--seed 1] [--device cpu]

Flies each trained learner's greedy policy (and, for reference, random moves and, for one UAV, the
exact optimum's flight) through `--episodes` episodes of the fading channel, prints a table of the
mean sum rate (mean, standard deviation, 5th and 95th percentiles), safety activations, boundary
hits, collisions and landing success, and writes it to RUN_DIR/evaluation.json (atomically, holding
the run directory's lock: a run that is still training is refused).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .. import checkpoint, rundir
from ..agents.registry import check_device
from ..config import load_config
from ..envs.rollout import flight_policy, random_policy, rollout
from ..experiment import trained_learners
from ..references.bracket import certify
from ..resources import check_evaluation
from ..validation import ConfigError, check_int
from .stops import stoppable

MAX_EPISODES = 1 << 24  # the batched world's limit on environments flown at once (World's n_envs)


def evaluate_run(run_dir: Path, episodes: int, seed: int, device: str | None = None) -> dict:
    """The report of run_dir's policies; `device` (default: the run's) is where the networks are flown."""
    cfg = load_config(run_dir / "config.toml")
    check_evaluation(cfg, episodes)  # memory, before loading any checkpoint or flying any episode
    config = cfg.to_dict()
    if device is not None:
        cfg.train.device = device
    env = cfg.env
    policies = {f"{kind} ({learner.episode:,} episodes)": learner.policy
                for kind, learner in trained_learners(run_dir, cfg, config).items()}
    if not policies:
        raise checkpoint.CheckpointError(f"{run_dir} holds no learner checkpoint")
    ref = certify(cfg.scenario, env.association)
    policies[f"reference ({ref.lower_method})"] = flight_policy(ref.cells)
    policies["random moves"] = random_policy(seed)
    results = {}
    print(f"{run_dir}: flying {len(policies)} policies, {episodes:,} episodes each", file=sys.stderr, flush=True)
    for name, policy in policies.items():
        r = rollout(cfg.scenario, policy, episodes, seed, env.association, env.reward_sharing, expected=False)
        rate = r.mean_sum_rate
        results[name] = {
            "episodes": episodes,
            "mean_sum_rate": float(rate.mean()),
            "std": float(rate.std(ddof=1)) if episodes > 1 else 0.0,
            "stderr": float(rate.std(ddof=1) / np.sqrt(episodes)) if episodes > 1 else 0.0,
            "p5": float(np.percentile(rate, 5)),
            "p95": float(np.percentile(rate, 95)),
            "safety_activations_per_episode": float(r.safety.sum(axis=1).mean()),
            "boundary_hits_per_episode": float(r.bumps.sum(axis=1).mean()),
            "collisions_per_episode": float(r.collisions.sum(axis=1).mean()),
            "landing_success": float(r.landed.mean()),
        }
    return {"run_dir": str(run_dir), **({"map": cfg.scenario.name, "map_used": cfg.map_used()} if cfg.family else {}),
            "seed": seed, "fading": cfg.scenario.fading, "policies": results}


def format_table(report: dict) -> str:
    head = f"{'policy':32s} {'mean':>7s} {'std':>6s} {'p5':>6s} {'p95':>6s} {'safety':>7s} {'bumps':>6s} {'coll.':>6s} {'landed':>7s}"
    lines = ([report["map_used"]] if report.get("map_used") else []) + [head, "-" * len(head)]
    for name, r in report["policies"].items():
        lines.append(f"{name:32s} {r['mean_sum_rate']:7.4f} {r['std']:6.3f} {r['p5']:6.3f} {r['p95']:6.3f} "
                     f"{r['safety_activations_per_episode']:7.2f} {r['boundary_hits_per_episode']:6.2f} "
                     f"{r['collisions_per_episode']:6.2f} {100 * r['landing_success']:6.1f}%")
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uavbs evaluate", description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument("--episodes", type=int, default=10_000, help="Monte Carlo episodes per policy (default 10,000)")
    p.add_argument("--seed", type=int, default=1, help="seed of the fading draws (default 1)")
    p.add_argument("--device", choices=("cpu", "cuda", "auto"), default="cpu",
                   help="torch device of the learners' networks (default cpu, whatever the run was trained on)")
    return p


@stoppable("evaluate")
def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        check_int("--episodes", args.episodes, 1, MAX_EPISODES)
        check_int("--seed", args.seed, 0, 2**63 - 1)
        rd = rundir.open_existing(str(args.run_dir), "RUN_DIR", writer="evaluate")
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    with rd:  # one writer: no evaluation of a run that is still training
        try:
            cfg = load_config(args.run_dir / "config.toml")
            cfg.train.device = args.device
            check_device(cfg, "--device")
            report = evaluate_run(args.run_dir, args.episodes, args.seed, args.device)
        except (ConfigError, checkpoint.CheckpointError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        print(format_table(report))
        if not rundir.write_report(args.run_dir / "evaluation.json", report):
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
