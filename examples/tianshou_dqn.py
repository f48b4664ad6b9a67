"""Tianshou on uavbs_v0 (N = 2), unchanged: Tianshou's `PettingZooEnv` on the AEC env with the
action mask in the observation (`action_mask_in_obs=True`, where Tianshou reads it), one DQN per
UAV under Tianshou's `MultiAgentOffPolicyAlgorithm`, collected by its `Collector`. Against
Tianshou's own random baseline, `MARLRandomDiscreteMaskedOffPolicyAlgorithm` (random allowed moves).

    python examples/tianshou_dqn.py [--quick] [--steps 30000]
"""

import argparse
import contextlib

import numpy as np
import torch
from tianshou.algorithm import DQN
from tianshou.algorithm.modelfree.dqn import DiscreteQLearningPolicy
from tianshou.algorithm.multiagent.marl import MultiAgentOffPolicyAlgorithm
from tianshou.algorithm.optim import AdamOptimizerFactory
from tianshou.algorithm.random import MARLRandomDiscreteMaskedOffPolicyAlgorithm
from tianshou.data import Collector, ReplayBuffer
from tianshou.env import DummyVectorEnv, PettingZooEnv
from tianshou.utils.net.common import Net
from tianshou.utils.torch_utils import policy_within_training_step

from uavbs_marl import Scenario
from uavbs_marl.envs import uavbs_v0

SCENARIO = Scenario.random(6, 6, 3, 1, seed=0).with_n_uavs(2)  # T = 20
EVAL_SEED = 1000


def make_env():
    return PettingZooEnv(uavbs_v0.env(scenario=SCENARIO, action_mask_in_obs=True))


def mean_team_return(algorithm, episodes):
    """Mean over episodes of the UAVs' summed return, greedy (no exploration)."""
    collector = Collector(algorithm, DummyVectorEnv([make_env]), ReplayBuffer(episodes * 2 * SCENARIO.flight_time))
    collector.reset(gym_reset_kwargs={"seed": EVAL_SEED})
    return float(collector.collect(n_episode=episodes).returns.sum(axis=1).mean())


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="a few hundred steps: shows it runs, not that it learns")
    parser.add_argument("--steps", type=int, default=30_000)
    args = parser.parse_args()
    steps, eval_episodes = (400, 5) if args.quick else (args.steps, 50)
    torch.manual_seed(0)
    np.random.seed(0)

    env = make_env()
    space = env.observation_space["observation"]
    dqns = []
    for _ in env.agents:
        net = Net(state_shape=space.shape, action_shape=env.action_space.n, hidden_sizes=[64, 64])
        policy = DiscreteQLearningPolicy(model=net, action_space=env.action_space, eps_training=0.1)
        dqns.append(DQN(policy=policy, optim=AdamOptimizerFactory(lr=1e-3), gamma=0.99, target_update_freq=200))
    algorithm = MultiAgentOffPolicyAlgorithm(algorithms=dqns, env=env)
    buffer = ReplayBuffer(20_000)  # one env: the plain buffer (the vector one compiles numba code in every run)
    collector = Collector(algorithm, DummyVectorEnv([make_env]), buffer, exploration_noise=True)
    collector.reset(gym_reset_kwargs={"seed": 0})
    with contextlib.ExitStack() as training:  # exploration on, in the shared and the per-UAV policies
        for p in [algorithm.policy, *(d.policy for d in dqns)]:
            training.enter_context(policy_within_training_step(p))
        collected = 0
        while collected < steps:
            collected += collector.collect(n_step=200).n_collected_steps
            for _ in range(20):
                algorithm.update(buffer=buffer, sample_size=64)

    random = MultiAgentOffPolicyAlgorithm(
        algorithms=[MARLRandomDiscreteMaskedOffPolicyAlgorithm(env.action_space) for _ in env.agents], env=env)
    random_return = mean_team_return(random, eval_episodes)
    learned = mean_team_return(algorithm, eval_episodes)
    print(f"mean team return, random allowed moves (Tianshou baseline): {random_return:.3f}")
    print(f"mean team return, DQN per UAV after {collected} steps: {learned:.3f}")
    print(f"learned beats random: {learned > random_return}")


if __name__ == "__main__":
    main()
