"""uavbs_v0 through PettingZoo's conversions, wrappers and test utilities.

    python examples/pettingzoo_conversions.py          # includes performance_benchmark (5 s)
    python examples/pettingzoo_conversions.py --quick  # without the benchmark

Shows, for N = 2 UAVs on the paper's map, that the same seed and the same moves give the same
observations and rewards through every face and round trip:

* the raw ParallelEnv, `uavbs_v0.parallel_env()`;
* the AEC env `uavbs_v0.env()` (parallel_to_aec with AssertOutOfBoundsWrapper and
  OrderEnforcingWrapper), stepped agent by agent;
* back to parallel: `aec_to_parallel(uavbs_v0.env())` (a real aec_to_parallel_wrapper, since the
  outer wrapper of env() is not the bare parallel_to_aec result);
* a user's `BaseParallelWrapper` subclass (`SumRateLogger`, which records each episode's mean sum
  rate from infos["rates"]) around that, converted to AEC once more with `parallel_to_aec`.

Then PettingZoo's checks: `max_cycles_test` (the env's max cycles is the flight time T, so a small
adapter maps `max_cycles` to `Scenario.flight_time`), `render_test` (rgb_array and human, drawn
headless with matplotlib's Agg backend unless --show), `performance_benchmark` on env(), and the
wrappers that do not apply: `ClipOutOfBoundsWrapper` is for Box action spaces and refuses
Discrete(4); `AssertOutOfBoundsWrapper` (already in env()) rejects a move outside 0..3.
"""

from __future__ import annotations

import argparse
import functools
import sys

import numpy as np
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import aec_to_parallel, parallel_to_aec
from pettingzoo.utils.wrappers import BaseParallelWrapper

from uavbs_marl import Scenario
from uavbs_marl.envs import uavbs_v0


class SumRateLogger(BaseParallelWrapper):
    """Records each finished episode's mean sum rate, (1/T) sum_t sum_n sum(infos[uav_n]["rates"])."""

    def __init__(self, env):
        super().__init__(env)
        self.episode_sum_rates: list[float] = []
        self._total = 0.0
        self._steps = 0

    def reset(self, seed=None, options=None):
        self._total, self._steps = 0.0, 0
        return self.env.reset(seed=seed, options=options)

    def step(self, actions):
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        self._total += sum(float(np.sum(i["rates"])) for i in infos.values())
        self._steps += 1
        if all(terms.values()) or all(truncs.values()):
            self.episode_sum_rates.append(self._total / self._steps)
        return obs, rewards, terms, truncs, infos


def play_parallel(env, seed: int, actions: np.ndarray):
    """Observations [T + 1, N, D] and rewards [T, N] of one episode of a ParallelEnv."""
    agents = env.possible_agents
    obs, _ = env.reset(seed=seed)
    all_obs, all_rew = [[obs[a] for a in agents]], []
    for row in actions:
        obs, rew, terms, truncs, _ = env.step({a: int(row[i]) for i, a in enumerate(agents)})
        all_obs.append([obs[a] for a in agents])
        all_rew.append([rew[a] for a in agents])
    assert not env.agents, "the episode should have ended after T steps"
    return np.array(all_obs), np.array(all_rew)


def play_aec(env, seed: int, actions: np.ndarray):
    """The same from an AEC env: each UAV moves in turn; a cycle's rewards are there after the last."""
    agents = env.possible_agents
    env.reset(seed=seed)
    all_obs, all_rew = [[env.observe(a) for a in agents]], []
    step = 0
    for agent in env.agent_iter():
        _, _, term, trunc, _ = env.last()
        if term or trunc:
            env.step(None)  # AEC convention: finished agents are stepped with None
            continue
        env.step(int(actions[step, agents.index(agent)]))
        if agent == agents[-1]:  # the cycle is complete: the parallel step has happened
            all_obs.append([env.observe(a) for a in agents])
            all_rew.append([env.rewards[a] for a in agents])
            step += 1
    return np.array(all_obs), np.array(all_rew)


class with_max_cycles:
    """A module-like adapter for pettingzoo.test.max_cycles_test: max_cycles is the flight time T."""

    @staticmethod
    def parallel_env(max_cycles, **kw):
        return uavbs_v0.parallel_env(scenario=Scenario.paper().replace(flight_time=max_cycles), **kw)

    @staticmethod
    def env(max_cycles, **kw):
        return uavbs_v0.env(scenario=Scenario.paper().replace(flight_time=max_cycles), **kw)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="skip performance_benchmark (it runs for 5 s)")
    p.add_argument("--show", action="store_true", help="render_test's human mode in a window")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if not args.show:
        import matplotlib

        matplotlib.use("Agg")  # render_test also tries render_mode="human"

    n = 2
    T = Scenario.paper().flight_time
    actions = np.random.default_rng(args.seed).integers(0, 4, size=(T, n))
    ref_obs, ref_rew = play_parallel(uavbs_v0.parallel_env(n_uavs=n), args.seed, actions)
    logger = SumRateLogger(aec_to_parallel(uavbs_v0.env(n_uavs=n)))
    faces = {
        "env() (AEC)": lambda: play_aec(uavbs_v0.env(n_uavs=n), args.seed, actions),
        "aec_to_parallel(env())": lambda: play_parallel(aec_to_parallel(uavbs_v0.env(n_uavs=n)), args.seed, actions),
        "parallel_to_aec(SumRateLogger(aec_to_parallel(env())))":
            lambda: play_aec(parallel_to_aec(logger), args.seed, actions),
    }
    ok = True
    for name, play in faces.items():
        obs, rew = play()
        same = np.array_equal(obs, ref_obs) and np.array_equal(rew, ref_rew)
        ok &= same
        print(f"{name:58s} same observations and rewards as parallel_env(): {same}")
    print(f"SumRateLogger saw mean sum rate {logger.episode_sum_rates[-1]:.4f} bit/s/Hz (random moves)")
    print(f"round trips match the raw env: {ok}")

    from pettingzoo.test import max_cycles_test, performance_benchmark, render_test

    max_cycles_test(with_max_cycles)
    print("max_cycles_test (max_cycles = flight_time): passed")
    render_test(functools.partial(uavbs_v0.env, n_uavs=n))
    print("render_test (rgb_array, human): passed")

    try:
        wrappers.ClipOutOfBoundsWrapper(uavbs_v0.env(n_uavs=n))
    except AssertionError as e:
        print(f"ClipOutOfBoundsWrapper does not apply (Discrete actions): {e}")
    env = uavbs_v0.env(n_uavs=n)
    env.reset(seed=0)
    try:
        env.step(4)
    except AssertionError:
        print("AssertOutOfBoundsWrapper in env() rejects the move 4: AssertionError")

    if args.quick:
        print("performance_benchmark skipped (--quick; it runs for 5 s)")
    else:
        performance_benchmark(uavbs_v0.env(n_uavs=n))
    if not ok:
        sys.exit(1)


if __name__ == "__main__":
    main()
