"""uavbs_v0 through SuperSuit: black_death, pettingzoo_env_to_vec_env, concat_vec_envs.

    python examples/supersuit_vector.py            # N = 2 and 4 UAVs, 4 copies, 3 episodes each
    python examples/supersuit_vector.py --quick

The stack is the usual one for parameter-sharing learners (one policy for all UAVs):

    env = uavbs_v0.parallel_env(n_uavs=N)
    env = black_death(env)                                   # SuperSuit's black_death_v3, fixed (below)
    env = supersuit.pettingzoo_env_to_vec_env_v1(env)        # a Gymnasium VectorEnv, one row per UAV
    env = supersuit.concat_vec_envs_v1(env, C, num_cpus=0, base_class="gymnasium")  # C copies: C*N rows

The vector env resets a copy by itself when its episode ends (copy i is reset with seed + i by
`reset(seed=...)`, later episodes continue its fading stream), and puts the last observation in
infos[row]["terminal_observation"]. Its other infos at that step are the reset's (SuperSuit merges
the reset infos into the step's), so "rates", "t", ... of an episode's last step are not available
through the vector env (evaluate on the ParallelEnv when they are needed).

In uavbs_v0 all UAVs terminate together at t = T, so black_death (zero observations and rewards
for agents that finished early) changes nothing here; it is shown because it is the standard
wrapper for envs where agents can drop out, and it must compose.

SuperSuit 3.11.0's black_death is broken for every env that terminates or truncates (rather than
both at once): its step computes `env_is_done = (terminations & truncations).all()`, so with
terminations True and truncations False at t = T it reports both flags False, keeps its agent list,
and the vector env never resets; the next step then reaches the finished env, which raises
"RuntimeError: uavbs_v0: the episode has ended (t = T, all UAVs landed)". Upstream fixed the
operator to `|` (Farama-Foundation/SuperSuit PR #265). `black_death_fixed` below is the 3.11 step
with that one operator changed and nothing else. Like upstream's wrapper it reports the same "done"
flag as termination and as truncation, so at t = T truncations are 1 as well; learners that treat
`terminations | truncations` as the end of an episode (CleanRL's PPO does) are unaffected.
"""

from __future__ import annotations

import argparse

import numpy as np
import supersuit
from supersuit.multiagent_wrappers.black_death import black_death_par

from uavbs_marl import Scenario
from uavbs_marl.envs import uavbs_v0


class black_death_fixed(black_death_par):
    """SuperSuit 3.11's black_death_par with the done test fixed (`|` for `&`, as upstream PR #265)."""

    def step(self, actions):
        active_actions = {agent: actions[agent] for agent in self.env.agents}
        obss, rews, terms, truncs, infos = self.env.step(active_actions)
        black_obs = {a: np.zeros_like(self.observation_space(a).low) for a in self.agents if a not in obss}
        black_rews = {a: 0.0 for a in self.agents if a not in obss}
        black_infos = {a: {} for a in self.agents if a not in obss}
        terminations = np.fromiter(terms.values(), dtype=bool)
        truncations = np.fromiter(truncs.values(), dtype=bool)
        env_is_done = (terminations | truncations).all()  # the fix; 3.11.0 has `&`
        total_dones = {agent: env_is_done for agent in self.agents}
        if env_is_done:
            self.agents.clear()
        return ({**black_obs, **obss}, {**black_rews, **rews}, total_dones, total_dones,
                {**black_infos, **infos})


def black_death(env):
    return black_death_fixed(env)


def make_vec_env(n_uavs: int, copies: int, scenario: Scenario | None = None, num_cpus: int = 0,
                 use_black_death: bool = True):
    env = uavbs_v0.parallel_env(n_uavs=n_uavs, scenario=scenario)
    if use_black_death:
        env = black_death(env)
    vec = supersuit.pettingzoo_env_to_vec_env_v1(env)
    return supersuit.concat_vec_envs_v1(vec, copies, num_cpus=num_cpus, base_class="gymnasium")


def run_vec(vec, steps: int, seed: int, action_seed: int = 0):
    """Step `vec` with uniform random moves; returns the arrays of every step."""
    rng = np.random.default_rng(action_seed)
    obs, infos = vec.reset(seed=seed)
    rec = {"obs": [obs], "actions": [], "rewards": [], "terms": [], "truncs": [], "info_t": [], "terminal": []}
    for _ in range(steps):
        actions = rng.integers(0, 4, size=vec.num_envs)
        obs, rewards, terms, truncs, infos = vec.step(actions)
        rec["obs"].append(obs)
        rec["actions"].append(actions)
        rec["rewards"].append(rewards)
        rec["terms"].append(terms)
        rec["truncs"].append(truncs)
        rec["info_t"].append([i["t"] for i in infos])
        rec["terminal"].append([i.get("terminal_observation") for i in infos])
    return {k: (v if k == "terminal" else np.array(v)) for k, v in rec.items()}


def replay_unwrapped(n_uavs: int, copies: int, actions: np.ndarray, seed: int, scenario=None):
    """The rewards [steps, copies * N] the plain ParallelEnv gives for the same seeds and actions:
    copy i seeded with seed + i (as concat_vec_envs does), later episodes unseeded (as its resets)."""
    steps = len(actions)
    out = np.zeros((steps, copies * n_uavs))
    for c in range(copies):
        env = uavbs_v0.parallel_env(n_uavs=n_uavs, scenario=scenario)
        env.reset(seed=seed + c)
        for s in range(steps):
            if not env.agents:
                env.reset()
            row = actions[s, c * n_uavs:(c + 1) * n_uavs]
            _, rew, _, _, _ = env.step({a: int(row[i]) for i, a in enumerate(env.possible_agents)})
            out[s, c * n_uavs:(c + 1) * n_uavs] = [rew[a] for a in env.possible_agents]
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="2 copies, 2 episodes")
    p.add_argument("--copies", type=int, default=None)
    p.add_argument("--episodes", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    copies = args.copies or (2 if args.quick else 4)
    episodes = args.episodes or (2 if args.quick else 3)
    scenario = Scenario.paper()
    T = scenario.flight_time
    all_ok = True
    for n in (2, 4):
        vec = make_vec_env(n, copies, scenario)
        rec = run_vec(vec, episodes * T, args.seed)
        vec.close()
        B = copies * n
        print(f"N = {n}: {copies} copies x {n} UAVs = {vec.num_envs} rows; obs {rec['obs'].shape[1:]} "
              f"{rec['obs'].dtype}, rewards {rec['rewards'].shape[1:]} {rec['rewards'].dtype}, "
              f"terminations {rec['terms'].shape[1:]} {rec['terms'].dtype}")
        assert vec.num_envs == B
        # episodes end at steps T, 2T, ... in every row at once, and never in between
        ends = np.flatnonzero(rec["terms"].all(axis=1)) + 1
        never_between = not rec["terms"][np.setdiff1d(np.arange(episodes * T), ends - 1)].any()
        length_ok = list(ends) == [T * (e + 1) for e in range(episodes)] and never_between
        same = np.array_equal(rec["rewards"], replay_unwrapped(n, copies, rec["actions"], args.seed, scenario)
                              .astype(np.float32))
        # the vector env merges the reset's infos into those of an episode's last step, so there
        # "t" is 0 (and "rates" are zeros): the last step's infos are not available from it
        merged = bool((rec["info_t"][ends - 1] == 0).all())
        # team rewards: every UAV's reward is the sum rate minus its own penalties
        ret = rec["rewards"].reshape(episodes, T, copies, n).mean(axis=(1, 3))
        print(f"  episodes ended after exactly T = {T} steps in every copy: {length_ok}")
        print(f"  rewards match the unwrapped env (same seeds and actions): {same}")
        print(f"  last-step infos replaced by the reset's (info t = 0 there): {merged}")
        print(f"  mean reward per UAV and step, random moves (rows: episodes, columns: copies):\n{np.round(ret, 3)}")
        all_ok &= length_ok and same
    print(f"supersuit vector env OK: {all_ok}")
    if not all_ok:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
