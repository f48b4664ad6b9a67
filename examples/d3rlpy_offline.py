"""Offline RL on a Minari dataset of optimal flights: d3rlpy's discrete BC and discrete CQL, scored by minari.

    python examples/d3rlpy_offline.py [--quick] [--episodes 100] [--steps 5000] [--out DIR]

1. Writes a Minari dataset of the exact optimum's flights on the paper's map (`uavbs dataset`'s library call,
   `uavbs_marl.offline.write_dataset`; fading on, so the rewards differ from episode to episode).
2. Loads it through minari (`minari.load_dataset`; the env is `recover_environment()`: the dataset's Gymnasium env,
   uavbs_marl/UAVBS-v0 on the same map), and hands its episodes to d3rlpy as they are, in an `MDPDataset`: each
   episode's T observations before its T actions (Minari stores T + 1, the last one after the last move).
   d3rlpy 2.8.1's own loader, `d3rlpy.datasets.get_minari`, keeps every episode's last observation too, so that
   episode k's observations lag its actions by k steps (the example checks it, and does not use it).
3. Trains `DiscreteBC` and `DiscreteCQL` on it for --steps gradient steps each, flies each greedy policy in the
   recovered env, and prints its normalised score, `minari.get_normalized_score` of the episodes' returns: 1 is the
   certified optimum, 0 the masked random flight (docs/datasets.md).

Minari's storage is --out (default: a temporary folder), through MINARI_DATASETS_PATH: nothing goes to ~/.minari.
"""

import argparse
import contextlib
import io
import logging
import os
import tempfile
from pathlib import Path

import numpy as np

with contextlib.redirect_stderr(io.StringIO()):  # d3rlpy imports the old gym too, which prints a notice
    import d3rlpy
import minari  # noqa: E402
import structlog  # noqa: E402
import torch  # noqa: E402

from uavbs_marl import offline  # noqa: E402
from uavbs_marl.config import load_config  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def fly(algo, env, episodes: int, seed: int) -> np.ndarray:
    """The undiscounted returns of the algorithm's greedy policy in the env."""
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            action = int(algo.predict(obs[None].astype(np.float32))[0])
            obs, reward, terminated, truncated, _ = env.step(action)
            total += reward
            done = terminated or truncated
        returns.append(total)
    return np.array(returns)


def to_d3rlpy(dataset) -> d3rlpy.dataset.ReplayBuffer:
    """d3rlpy's MDPDataset of a Minari dataset's episodes, each its (observation, action, reward) steps in order."""
    eps = list(dataset.iterate_episodes())
    return d3rlpy.dataset.MDPDataset(
        observations=np.concatenate([ep.observations[:-1] for ep in eps]),  # the last: after the episode's end
        actions=np.concatenate([ep.actions for ep in eps]), rewards=np.concatenate([ep.rewards for ep in eps]),
        terminals=np.concatenate([ep.terminations for ep in eps]),
        timeouts=np.concatenate([ep.truncations for ep in eps]),
        action_space=d3rlpy.ActionSpace.DISCRETE, action_size=int(dataset.action_space.n))


def aligned(buffer, dataset) -> bool:
    """Whether every episode of the d3rlpy buffer holds the Minari episode's observations before its actions."""
    return len(buffer.episodes) == dataset.total_episodes and all(
        np.array_equal(b.observations, ep.observations[:-1]) and np.array_equal(b.actions.reshape(-1), ep.actions)
        for b, ep in zip(buffer.episodes, dataset.iterate_episodes()))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="seconds: 10 episodes, 300 steps, 3 evaluation episodes")
    p.add_argument("--episodes", type=int, default=100, help="episodes in the dataset")
    p.add_argument("--steps", type=int, default=5000, help="gradient steps per algorithm")
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--out", type=Path, help="keep the dataset here (a new directory); default: a temporary one")
    args = p.parse_args()
    if args.quick:
        args.episodes, args.steps, args.eval_episodes = 10, 300, 3
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))  # d3rlpy's info lines
    torch.set_num_threads(1)  # networks of a few thousand weights: one thread is the fastest (more fight for the cores)
    d3rlpy.seed(0)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp) / "paper_n1_optimal"
        cfg = load_config(ROOT / "configs" / "paper_n1.toml")
        summary = offline.write_dataset(cfg, "optimal", args.episodes, out, reference_episodes=max(args.episodes, 50 if args.quick else 200))
        print(f"dataset {summary['dataset_id']}: {summary['episodes']} episodes, {summary['steps']} steps, "
              f"ref_min_score {summary['ref_min_score']:.3f}, ref_max_score {summary['ref_max_score']:.3f}")
        os.environ["MINARI_DATASETS_PATH"] = str(out)  # Minari's storage root: the dataset's own folder
        dataset = minari.load_dataset(summary["dataset_id"])
        env = dataset.recover_environment()
        buffer = to_d3rlpy(dataset)
        print(f"loaded through minari.load_dataset: {buffer.transition_count} transitions, env {env.spec.id}, "
              f"aligned: {aligned(buffer, dataset)}")
        theirs, _ = d3rlpy.datasets.get_minari(summary["dataset_id"])
        print(f"d3rlpy.datasets.get_minari's buffer aligned: {aligned(theirs, dataset)}")
        own = minari.get_normalized_score(dataset, np.array([ep.rewards.sum() for ep in dataset.iterate_episodes()]))
        print(f"normalized score, the dataset's own flights: {own.mean():.3f}")
        algos = {"discrete BC": d3rlpy.algos.DiscreteBCConfig(batch_size=64, learning_rate=1e-3),
                 "discrete CQL": d3rlpy.algos.DiscreteCQLConfig(batch_size=64, learning_rate=3e-4, alpha=1.0)}
        for name, config in algos.items():
            algo = config.create(device="cpu:0")
            algo.fit(buffer, n_steps=args.steps, n_steps_per_epoch=args.steps, show_progress=False,
                     logger_adapter=d3rlpy.logging.NoopAdapterFactory())
            returns = fly(algo, env, args.eval_episodes, seed=10_000)
            score = minari.get_normalized_score(dataset, returns)
            print(f"normalized score, {name}: {score.mean():.3f} (min {score.min():.3f}, {args.eval_episodes} "
                  f"episodes, {args.steps} steps)")


if __name__ == "__main__":
    main()
