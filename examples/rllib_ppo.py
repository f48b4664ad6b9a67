"""RLlib on uavbs_v0 (N = 2), unchanged: RLlib's own PettingZoo wrapper `ParallelPettingZooEnv`,
its multi-agent env checker, and PPO with one policy shared by the UAVs (no remote workers), against
random moves sampled from the wrapped env's action space, on the same evaluation seeds.

    python examples/rllib_ppo.py [--quick] [--iterations 15]

Known RLlib bug: `ParallelPettingZooEnv.render()` passes a render mode to PettingZoo's `render()`,
which takes none (TypeError). Render the wrapped env instead: `wrapped.par_env.render()`.
"""

import argparse

import numpy as np
import ray
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.rllib.utils.pre_checks.env import check_multiagent_environments
from ray.tune.registry import register_env

from uavbs_marl import Scenario
from uavbs_marl.envs import uavbs_v0

SCENARIO = Scenario.random(6, 6, 3, 1, seed=0).with_n_uavs(2)  # T = 20
EVAL_SEED = 1000


def make_env(config=None):
    return ParallelPettingZooEnv(uavbs_v0.parallel_env(scenario=SCENARIO))


def mean_team_return(act, episodes):
    """Mean over episodes of the UAVs' summed return; act(obs dict) -> action dict."""
    env = make_env()
    obs, _ = env.reset(seed=EVAL_SEED)
    returns = []
    for _ in range(episodes):
        total, done = 0.0, False
        while not done:
            obs, rewards, terms, _, _ = env.step(act(obs))
            total += sum(rewards.values())
            done = terms["__all__"]
        returns.append(total)
        obs, _ = env.reset()
    return float(np.mean(returns))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="one tiny iteration: shows it runs, not that it learns")
    parser.add_argument("--iterations", type=int, default=15)
    args = parser.parse_args()
    iterations, batch, episodes = (1, 160, 5) if args.quick else (args.iterations, 2000, 50)

    check_multiagent_environments(make_env())
    print("RLlib multi-agent env checker: passed")
    register_env("uavbs_v0", make_env)
    # address="local": a Ray of its own, not a cluster that happens to run on this machine (another program's)
    ray.init(address="local", num_cpus=1, include_dashboard=False, log_to_driver=False)
    config = (PPOConfig().environment("uavbs_v0")
              .env_runners(num_env_runners=0)
              .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, *args, **kw: "shared")
              .training(train_batch_size_per_learner=batch, minibatch_size=min(batch, 500), num_epochs=5, lr=1e-3)
              .debugging(seed=0))
    algo = config.build_algo()
    for _ in range(iterations):
        algo.train()
    module = algo.get_module("shared")

    def greedy(obs):
        import torch

        agents = sorted(obs)
        batch_obs = torch.as_tensor(np.stack([obs[a] for a in agents]))
        logits = module.forward_inference({"obs": batch_obs})["action_dist_inputs"]
        return {a: int(m) for a, m in zip(agents, logits.argmax(-1))}

    space = make_env().action_space
    random_return = mean_team_return(lambda obs: space.sample(), episodes)
    learned = mean_team_return(greedy, episodes)
    algo.stop()
    ray.shutdown()
    print(f"mean team return, random moves: {random_return:.3f}")
    print(f"mean team return, PPO after {iterations} iterations of {batch} steps: {learned:.3f}")
    print(f"learned beats random: {learned > random_return}")


if __name__ == "__main__":
    main()
