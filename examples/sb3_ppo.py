"""Stable-Baselines3 on UAVBS-v0 (the Gymnasium face, one UAV), unchanged: SB3's env checker, then
sb3-contrib's MaskablePPO, which asks the env's `action_masks()` before each move, against SB3's
own random baseline (uniform moves from the action space), on the same evaluation seeds.

    python examples/sb3_ppo.py [--quick] [--steps 40000]
"""

import argparse

import gymnasium
import numpy as np
from sb3_contrib import MaskablePPO
from sb3_contrib.common.maskable.evaluation import evaluate_policy
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.monitor import Monitor

import uavbs_marl  # noqa: F401  (registers uavbs_marl/UAVBS-v0)
from uavbs_marl import Scenario

SCENARIO = Scenario.random(6, 6, 3, 1, seed=0)  # T = 20: short episodes, a few seconds per 10,000 steps
EVAL_SEED = 1000


class RandomMoves:
    """SB3's random baseline: `predict` as a model has it, moves sampled uniformly."""

    def __init__(self, space):
        self.space = space

    def predict(self, obs, state=None, episode_start=None, deterministic=False, action_masks=None):
        return np.array([self.space.sample() for _ in range(len(obs))]), None


def mean_return(model, episodes, use_masking):
    env = Monitor(gymnasium.make("uavbs_marl/UAVBS-v0", scenario=SCENARIO))
    env.reset(seed=EVAL_SEED)  # the same fading streams for both policies
    returns, _ = evaluate_policy(model, env, n_eval_episodes=episodes, deterministic=True, return_episode_rewards=True,
                                 use_masking=use_masking)
    return float(np.mean(returns))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="a few thousand steps: shows it runs, not that it learns")
    parser.add_argument("--steps", type=int, default=40_000)
    args = parser.parse_args()
    steps, episodes = (2_000, 10) if args.quick else (args.steps, 100)

    env = gymnasium.make("uavbs_marl/UAVBS-v0", scenario=SCENARIO)
    check_env(env.unwrapped)
    print("SB3 check_env: passed")
    model = MaskablePPO("MlpPolicy", env, n_steps=1024, batch_size=256, seed=0, device="cpu", verbose=0)
    model.set_logger(Logger(None, []))  # no logs: SB3's default logger would make an empty folder in /tmp
    model.learn(steps)
    random_return = mean_return(RandomMoves(env.action_space), episodes, use_masking=False)
    learned = mean_return(model, episodes, use_masking=True)
    print(f"mean episode return, random moves (SB3 baseline): {random_return:.3f}")
    print(f"mean episode return, MaskablePPO after {steps} steps: {learned:.3f}")
    print(f"learned beats random: {learned > random_return}")


if __name__ == "__main__":
    main()
