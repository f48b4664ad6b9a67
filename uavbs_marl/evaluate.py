"""Monte Carlo evaluation of a run's greedy policies, with sampled fading.

    python -m uavbs_marl.evaluate RUN_DIR [--episodes 10000] [--seed 1]

Flies each trained learner's greedy policy (and, for reference, random moves and, for one UAV, the
exact optimum's flight) through `--episodes` episodes of the fading channel, prints a table of the
mean sum rate (mean, standard deviation, 5th and 95th percentiles), safety activations, boundary
hits, collisions and landing success, and writes it to RUN_DIR/evaluation.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from . import checkpoint
from .agents.joint import reference
from .agents.rollout import flight_policy, random_policy, rollout
from .config import load_config
from .train import learners_of, make_learner
from .validation import ConfigError


def evaluate_run(run_dir: Path, episodes: int, seed: int) -> dict:
    cfg = load_config(run_dir / "config.toml")
    from .resources import check_evaluation  # memory, before loading any checkpoint or flying any episode

    check_evaluation(cfg, episodes)
    config = cfg.to_dict()
    env = cfg.env
    policies = {}
    for kind in learners_of(cfg):
        if not checkpoint.checkpoint_path(run_dir, kind).exists():
            continue
        state, header = checkpoint.load(run_dir, kind, config)
        learner = make_learner(kind, cfg)
        learner.load_state_dict(state)
        policies[f"{kind} ({learner.episode:,} episodes)"] = learner.policy
    if not policies:
        raise checkpoint.CheckpointError(f"{run_dir} holds no learner checkpoint")
    plan = reference(cfg.scenario, env.association)
    policies[f"reference ({plan.method})"] = flight_policy(plan.cells)
    policies["random moves"] = random_policy(seed)
    results = {}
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
    return {"run_dir": str(run_dir), "seed": seed, "fading": cfg.scenario.fading, "policies": results}


def format_table(report: dict) -> str:
    head = f"{'policy':32s} {'mean':>7s} {'std':>6s} {'p5':>6s} {'p95':>6s} {'safety':>7s} {'bumps':>6s} {'coll.':>6s} {'landed':>7s}"
    lines = [head, "-" * len(head)]
    for name, r in report["policies"].items():
        lines.append(f"{name:32s} {r['mean_sum_rate']:7.4f} {r['std']:6.3f} {r['p5']:6.3f} {r['p95']:6.3f} "
                     f"{r['safety_activations_per_episode']:7.2f} {r['boundary_hits_per_episode']:6.2f} "
                     f"{r['collisions_per_episode']:6.2f} {100 * r['landing_success']:6.1f}%")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m uavbs_marl.evaluate", description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument("--episodes", type=int, default=10_000, help="Monte Carlo episodes per policy (default 10,000)")
    p.add_argument("--seed", type=int, default=1, help="seed of the fading draws (default 1)")
    args = p.parse_args(argv)
    if args.episodes < 1:
        print(f"error: --episodes = {args.episodes}: must be >= 1", file=sys.stderr)
        return 2
    if not (args.run_dir / "config.toml").exists():
        print(f"error: {args.run_dir} is not a run directory (no config.toml)", file=sys.stderr)
        return 2
    try:
        report = evaluate_run(args.run_dir, args.episodes, args.seed)
    except (ConfigError, checkpoint.CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(format_table(report))
    out = args.run_dir / "evaluation.json"
    out.write_text(json.dumps(report, indent=1))
    print(f"written: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
