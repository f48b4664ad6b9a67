"""TorchRL on uavbs_v0 (N = 2), unchanged: TorchRL's `PettingZooWrapper` on the ParallelEnv, its
spec check, and a masked policy-gradient learner (REINFORCE with a mean baseline) built from
TorchRL's own modules: `MultiAgentMLP` (parameters shared by the UAVs) and a `ProbabilisticActor`
with `MaskedCategorical`, which reads the mask TorchRL takes from `infos["action_mask"]`. Against
TorchRL's own random baseline: `env.rollout` without a policy (random moves of the masked spec).

    python examples/torchrl_reinforce.py [--quick] [--episodes 600]
"""

import argparse
import warnings

import numpy as np
import torch
from tensordict.nn import TensorDictModule
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import check_env_specs
from torchrl.modules import MaskedCategorical, MultiAgentMLP, ProbabilisticActor

from uavbs_marl import Scenario
from uavbs_marl.envs import uavbs_v0

SCENARIO = Scenario.random(6, 6, 3, 1, seed=0).with_n_uavs(2)  # T = 20
EVAL_SEED = 1000

warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")  # tested here with 1.28


def make_env(seed):
    env = PettingZooWrapper(env=uavbs_v0.parallel_env(scenario=SCENARIO))
    env.set_seed(seed)
    return env


def make_actor(n_uavs):
    net = MultiAgentMLP(n_agent_inputs=3, n_agent_outputs=4, n_agents=n_uavs, centralised=False, share_params=True,
                        depth=2, num_cells=64)
    module = TensorDictModule(net, in_keys=[("uav", "observation")], out_keys=[("uav", "logits")])
    return ProbabilisticActor(module, in_keys={"logits": ("uav", "logits"), "mask": ("uav", "action_mask")},
                              out_keys=[("uav", "action")], distribution_class=MaskedCategorical,
                              return_log_prob=True, log_prob_key=("uav", "log_prob"))


def mean_team_return(env, policy, episodes):
    """Mean summed return of the UAVs over `episodes` episodes (rollouts stop at each episode's end)."""
    with torch.no_grad():
        return float(np.mean([env.rollout(SCENARIO.flight_time, policy)["next", "uav", "reward"].sum().item()
                              for _ in range(episodes)]))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="a few episodes: shows it runs, not that it learns")
    parser.add_argument("--episodes", type=int, default=600)
    args = parser.parse_args()
    episodes, eval_episodes = (10, 5) if args.quick else (args.episodes, 50)
    torch.manual_seed(0)

    env = make_env(0)
    check_env_specs(env)
    print("TorchRL check_env_specs: passed")
    actor = make_actor(SCENARIO.n_uavs)
    optim = torch.optim.Adam(actor.parameters(), lr=3e-3)
    for _ in range(episodes):
        td = env.rollout(SCENARIO.flight_time, actor)
        reward = td["next", "uav", "reward"][..., 0].sum(-1)  # team reward per step [T]
        to_go = reward.flip(0).cumsum(0).flip(0)
        advantage = (to_go - to_go.mean()) / (to_go.std() + 1e-6)
        log_prob = actor.get_dist(td).log_prob(td["uav", "action"]).sum(-1)  # [T], recomputed with gradients
        loss = -(log_prob * advantage.detach()).mean()
        optim.zero_grad()
        loss.backward()
        optim.step()

    random_return = mean_team_return(make_env(EVAL_SEED), None, eval_episodes)
    learned = mean_team_return(make_env(EVAL_SEED), actor, eval_episodes)  # the sampled policy, masked moves only
    print(f"mean team return, random moves (TorchRL rollout without a policy): {random_return:.3f}")
    print(f"mean team return, REINFORCE after {episodes} episodes: {learned:.3f}")
    print(f"learned beats random: {learned > random_return}")


if __name__ == "__main__":
    main()
