"""An outside learner on uavbs_v0: independent tabular Q-learning, written against the public API only.

    python examples/external_learner.py            # N = 2 UAVs on a small random map
    python examples/external_learner.py --quick    # fewer episodes (a few seconds)

This file plays the part of someone else's MARL code: it imports nothing from uavbs_marl but the
environment module `uavbs_v0` and `Scenario`, and talks to the env only through PettingZoo's
ParallelEnv interface and the Gymnasium spaces it declares. Each UAV keeps its own Q table over
(x, y, t), decoded from its normalised observation (x / (W-1), y / (H-1), t / T) with the sizes
the scenario publishes; all UAVs are rewarded with the team sum rate (reward_sharing="team").

The score is the paper's: the mean sum rate over the flight, summed over the UAVs' served links
from infos["rates"] (penalties left out), for random moves and for the learned greedy policy,
on the same evaluation seeds.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np
from gymnasium.spaces import Box, Discrete

from uavbs_marl import Scenario
from uavbs_marl.envs import uavbs_v0


@dataclass
class Args:
    n_uavs: int = 2
    map_seed: int = 0            # Scenario.random(6, 6, 3 users, 1 obstacle, seed=map_seed)
    episodes: int = 3000         # training episodes
    eval_episodes: int = 50
    lr: float = 0.3              # constant step size: the fading makes rewards noisy
    gamma: float = 1.0           # finite horizon T, t is part of the state
    eps_start: float = 1.0
    eps_end: float = 0.02
    seed: int = 0


def decode(obs: np.ndarray, width: int, height: int, horizon: int) -> tuple[int, int, int]:
    """(x, y, t) integers from the normalised observation (its first three entries)."""
    x = int(round(float(obs[0]) * (width - 1)))
    y = int(round(float(obs[1]) * (height - 1)))
    t = int(round(float(obs[2]) * horizon))
    return x, y, t


def make_env(args: Args):
    scenario = Scenario.random(6, 6, 3, 1, seed=args.map_seed)
    return uavbs_v0.parallel_env(n_uavs=args.n_uavs, scenario=scenario), scenario


def mean_sum_rate(env, policy, seeds) -> float:
    """Mean over episodes of (1/T) sum_t sum over UAVs of sum(infos[a]["rates"])."""
    scores = []
    for seed in seeds:
        obs, infos = env.reset(seed=int(seed))
        total, steps = 0.0, 0
        while env.agents:
            obs, _, _, _, infos = env.step(policy(obs, infos))
            total += sum(float(np.sum(infos[a]["rates"])) for a in infos)
            steps += 1
        scores.append(total / steps)
    return float(np.mean(scores))


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer episodes (a few seconds)")
    p.add_argument("--episodes", type=int, default=None)
    p.add_argument("--n-uavs", type=int, default=Args.n_uavs)
    p.add_argument("--map-seed", type=int, default=Args.map_seed)
    p.add_argument("--seed", type=int, default=Args.seed)
    ns = p.parse_args(argv)
    args = Args(n_uavs=ns.n_uavs, map_seed=ns.map_seed, seed=ns.seed)
    if ns.quick:
        args.episodes, args.eval_episodes = 800, 20
    if ns.episodes is not None:
        args.episodes = ns.episodes

    env, scenario = make_env(args)
    agents = env.possible_agents
    # everything the learner needs comes from the declared spaces and the scenario's sizes
    for a in agents:
        assert isinstance(env.action_space(a), Discrete) and isinstance(env.observation_space(a), Box)
    n_actions = int(env.action_space(agents[0]).n)
    W, H, T = scenario.width, scenario.height, scenario.flight_time
    print(f"scenario: {W} x {H} cells, K = {scenario.n_users} users, T = {T}, N = {len(agents)} UAVs")

    rng = np.random.default_rng(args.seed)
    q = {a: np.zeros((W, H, T + 1, n_actions)) for a in agents}

    def greedy(obs, infos):
        acts = {}
        for a in env.agents:
            x, y, t = decode(obs[a], W, H, T)
            # among the moves the env marks clean (no boundary hit, no safety override), the best
            mask = infos[a]["action_mask"].astype(bool)
            qa = np.where(mask, q[a][x, y, t], -np.inf) if mask.any() else q[a][x, y, t]
            acts[a] = int(np.argmax(qa))
        return acts

    def random_moves(obs, infos):
        return {a: int(rng.integers(n_actions)) for a in env.agents}

    # ---- training: independent Q-learning, epsilon-greedy over the masked moves
    for ep in range(args.episodes):
        eps = args.eps_start + (args.eps_end - args.eps_start) * min(1.0, ep / (0.8 * args.episodes))
        obs, infos = env.reset(seed=args.seed * 1_000_003 + ep)
        while env.agents:
            if rng.random() < eps:
                acts = {a: int(env.action_space(a).sample(mask=infos[a]["action_mask"])) for a in env.agents}
            else:
                acts = greedy(obs, infos)
            states = {a: decode(obs[a], W, H, T) for a in env.agents}
            obs, rewards, terms, truncs, infos = env.step(acts)
            for a, s in states.items():
                s2 = decode(obs[a], W, H, T)
                target = rewards[a] + (0.0 if terms[a] else args.gamma * q[a][s2].max())
                q[a][s + (acts[a],)] += args.lr * (target - q[a][s + (acts[a],)])

    eval_seeds = 10**9 + np.arange(args.eval_episodes)
    random_score = mean_sum_rate(env, random_moves, eval_seeds)
    learned_score = mean_sum_rate(env, greedy, eval_seeds)
    print(f"mean sum rate, random moves:   {random_score:.4f} bit/s/Hz")
    print(f"mean sum rate, learned policy: {learned_score:.4f} bit/s/Hz")
    print(f"learned beats random: {learned_score > random_score}")
    env.close()
    return {"random": random_score, "learned": learned_score}


if __name__ == "__main__":
    main()
