"""uavbs_v0 with the MARL ecosystem: SuperSuit vector envs, PettingZoo conversions, wrappers and
test utilities, and standard Gymnasium spaces for every observation.

The SuperSuit and conversion helpers are the examples' own (examples/supersuit_vector.py,
examples/pettingzoo_conversions.py), so what the examples show is what is tested here.
"""

import functools
import importlib.util
import pathlib
import warnings

import numpy as np
import pytest
from gymnasium.spaces import Box, Discrete

from uavbs_marl import Scenario
from uavbs_marl.envs import uavbs_v0

supersuit = pytest.importorskip("supersuit")

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples"


def load_example(name):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


sv = load_example("supersuit_vector")
pc = load_example("pettingzoo_conversions")

# a small map keeps the episodes short: T = 20
SMALL = Scenario.random(6, 6, 3, 1, seed=0)


def landing_obs(scenario, n):
    """The observation of a UAV back on its landing cell at t = T."""
    w, h = scenario.width, scenario.height
    x, y = scenario.landing[n]
    return np.array([x / (w - 1), y / (h - 1), 1.0], dtype=np.float32)


# ---------------------------------------------------------------------------------------- SuperSuit
@pytest.mark.parametrize("n_uavs, copies, num_cpus", [(1, 2, 0), (2, 4, 0), (4, 2, 0), (2, 2, 1)])
def test_supersuit_vector_batch(n_uavs, copies, num_cpus):
    sc = SMALL.with_n_uavs(n_uavs)
    T = sc.flight_time
    vec = sv.make_vec_env(n_uavs, copies, sc, num_cpus=num_cpus)
    B = copies * n_uavs
    assert vec.num_envs == B
    assert isinstance(vec.observation_space, Box) and vec.observation_space.shape == (3,)
    assert isinstance(vec.action_space, Discrete) and vec.action_space.n == 4
    seed = 7
    rec = sv.run_vec(vec, 2 * T + 3, seed, action_seed=n_uavs)
    vec.close()

    steps = 2 * T + 3
    assert rec["obs"].shape == (steps + 1, B, 3) and rec["obs"].dtype == np.float32
    assert rec["rewards"].shape == (steps, B) and rec["rewards"].dtype == np.float32
    assert rec["terms"].shape == (steps, B) and rec["truncs"].shape == (steps, B)
    for o in rec["obs"].reshape(-1, 3):
        assert vec.observation_space.contains(o)
    # every row's episode ends at steps T and 2T, and at no other step
    done_at = [s + 1 for s in range(steps) if rec["terms"][s].any()]
    assert done_at == [T, 2 * T]
    assert rec["terms"][[T - 1, 2 * T - 1]].all()
    # black_death reports its one "done" flag as termination and as truncation (as SuperSuit's does)
    assert np.array_equal(rec["truncs"], rec["terms"])
    # the vector env resets by itself: the observation after the last step is a fresh t = 0
    assert (rec["obs"][[0, T, 2 * T], :, 2] == 0).all()
    for s in (T - 1, 2 * T - 1):
        for row in range(B):
            np.testing.assert_array_equal(rec["terminal"][s][row], landing_obs(sc, row % n_uavs))
    # same seeds and actions through the plain ParallelEnv: the same rewards, in every copy
    expected = sv.replay_unwrapped(n_uavs, copies, rec["actions"], seed, sc).astype(np.float32)
    np.testing.assert_array_equal(rec["rewards"], expected)
    # the copies differ (seed + i per copy; different actions): the comparison is not trivial
    if copies > 1:
        assert not np.array_equal(rec["rewards"][:, :n_uavs], rec["rewards"][:, n_uavs:2 * n_uavs])


def test_supersuit_without_black_death():
    """All UAVs end together, so pettingzoo_env_to_vec_env works without black_death too, with the
    env's own flags (terminations at T, no truncation) and the same rewards."""
    sc = SMALL.with_n_uavs(2)
    T = sc.flight_time
    rec = sv.run_vec(sv.make_vec_env(2, 2, sc, use_black_death=False), T + 1, 3)
    with_bd = sv.run_vec(sv.make_vec_env(2, 2, sc), T + 1, 3)
    assert rec["terms"][T - 1].all() and not rec["terms"][: T - 1].any()
    assert not rec["truncs"].any()
    np.testing.assert_array_equal(rec["rewards"], with_bd["rewards"])
    np.testing.assert_array_equal(rec["obs"], with_bd["obs"])


def test_supersuit_last_step_infos_are_the_resets():
    """SuperSuit merges the reset's infos into an episode's last step: 'rates' and 't' of that step
    are the reset's (documented in the example), 'terminal_observation' is added."""
    sc = SMALL.with_n_uavs(2)
    T = sc.flight_time
    vec = sv.make_vec_env(2, 1, sc)
    vec.reset(seed=0)
    for _ in range(T):
        _, _, _, _, infos = vec.step(np.zeros(2, dtype=np.int64))
    assert all(i["t"] == 0 for i in infos)
    assert all("terminal_observation" in i for i in infos)


def test_stock_black_death_3_11_bug():
    """What fails without the workaround: SuperSuit 3.11's black_death_par.step tests
    `(terminations & truncations).all()`, which our env (terminated, not truncated) never meets:
    at t = T the done flags stay 0, the vector env does not reset, and the next step reaches the
    finished env. This test fails once upstream's fix (PR #265, `|`) is installed: then
    examples/supersuit_vector.black_death_fixed can be replaced by supersuit.black_death_v3."""
    sc = SMALL.with_n_uavs(2)
    T = sc.flight_time
    env = supersuit.black_death_v3(uavbs_v0.parallel_env(scenario=sc))
    vec = supersuit.concat_vec_envs_v1(supersuit.pettingzoo_env_to_vec_env_v1(env), 2, num_cpus=0,
                                       base_class="gymnasium")
    vec.reset(seed=0)
    for _ in range(T - 1):
        vec.step(np.zeros(4, dtype=np.int64))
    _, _, terms, truncs, _ = vec.step(np.zeros(4, dtype=np.int64))
    # fails once upstream fixes it: then drop the workaround (README, examples/README.md)
    assert not terms.any() and not truncs.any(), (
        "supersuit.black_death_v3 now ends the episode: upstream fixed it; replace "
        "examples/supersuit_vector.black_death_fixed by supersuit.black_death_v3")
    with pytest.raises(RuntimeError, match="episode has ended"):
        vec.step(np.zeros(4, dtype=np.int64))


# ------------------------------------------------------------------------ PettingZoo conversions
@pytest.mark.parametrize("n_uavs, observe_others", [(1, False), (2, True), (4, False)])
def test_conversion_round_trips(n_uavs, observe_others):
    from pettingzoo.utils.conversions import aec_to_parallel, aec_to_parallel_wrapper, parallel_to_aec

    kw = dict(n_uavs=n_uavs, scenario=SMALL, observe_others=observe_others)
    T = SMALL.flight_time
    actions = np.random.default_rng(n_uavs).integers(0, 4, size=(T, n_uavs))
    seed = 11
    ref_obs, ref_rew = pc.play_parallel(uavbs_v0.parallel_env(**kw), seed, actions)
    back = aec_to_parallel(uavbs_v0.env(**kw))
    assert isinstance(back, aec_to_parallel_wrapper)  # a real round trip, not the shortcut
    logger = pc.SumRateLogger(aec_to_parallel(uavbs_v0.env(**kw)))
    runs = {
        "env()": pc.play_aec(uavbs_v0.env(**kw), seed, actions),
        "parallel_to_aec(raw)": pc.play_aec(parallel_to_aec(uavbs_v0.raw_env(**kw)), seed, actions),
        "aec_to_parallel(env())": pc.play_parallel(back, seed, actions),
        "wrapped twice": pc.play_aec(parallel_to_aec(logger), seed, actions),
        "SumRateLogger(raw)": pc.play_parallel(pc.SumRateLogger(uavbs_v0.parallel_env(**kw)), seed, actions),
    }
    for name, (obs, rew) in runs.items():
        np.testing.assert_array_equal(obs, ref_obs, err_msg=name)
        np.testing.assert_array_equal(rew, ref_rew, err_msg=name)
    # another seed gives other rewards (fading): the equalities above are not trivial
    _, other = pc.play_parallel(uavbs_v0.parallel_env(**kw), seed + 1, actions)
    assert not np.array_equal(other, ref_rew)


def test_base_parallel_wrapper():
    """A user's BaseParallelWrapper subclass passes PettingZoo's parallel API test and sees the
    infos: its mean sum rate is the one summed directly from the raw env's infos."""
    from pettingzoo.test import parallel_api_test

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*unknown options.*")  # the API test passes options={"options": 1}
        parallel_api_test(pc.SumRateLogger(uavbs_v0.parallel_env(n_uavs=2, scenario=SMALL)), num_cycles=50)
    logger = pc.SumRateLogger(uavbs_v0.parallel_env(n_uavs=2, scenario=SMALL))
    raw = uavbs_v0.parallel_env(n_uavs=2, scenario=SMALL)
    actions = np.random.default_rng(0).integers(0, 4, size=(SMALL.flight_time, 2))
    pc.play_parallel(logger, 5, actions)
    raw.reset(seed=5)
    total = 0.0
    for row in actions:
        *_, infos = raw.step({a: int(row[i]) for i, a in enumerate(raw.possible_agents)})
        total += sum(float(np.sum(i["rates"])) for i in infos.values())
    assert logger.episode_sum_rates == [pytest.approx(total / SMALL.flight_time)]
    assert isinstance(logger.unwrapped, uavbs_v0.raw_env)
    assert logger.state().shape == raw.state_space.shape


def test_performance_benchmark(monkeypatch, capsys):
    """pettingzoo.test.performance_benchmark runs on env(); its 5 s wall-clock loop is shortened
    with a fake clock (0.01 s per reading: about 500 cycles, so several episodes and resets)."""
    import sys

    import pettingzoo.test  # noqa: F401  (the package's name performance_benchmark is the function)

    pb = sys.modules["pettingzoo.test.performance_benchmark"]

    class FakeClock:
        now = 0.0

        def time(self):
            self.now += 0.01
            return self.now

    monkeypatch.setattr(pb, "time", FakeClock())
    env = uavbs_v0.env(n_uavs=2, scenario=SMALL)
    pb.performance_benchmark(env)
    out = capsys.readouterr().out
    assert "Finished performance benchmark" in out
    turns = float(out.split(" turns per second")[0].split()[-1])
    assert turns > 0
    # about 500 cycles of 2 agents over ~5 fake seconds: the loop went through many T = 20 episodes
    # (stepping past an episode's end without the benchmark's reset would have raised)
    assert turns * 5 > 10 * SMALL.flight_time * 2


@pytest.mark.parametrize("n_uavs", [1, 3])
def test_max_cycles(n_uavs):
    """max_cycles_test: an episode lasts exactly max_cycles steps (the flight time T here), each
    AEC agent gets max_cycles + 1 turns."""
    from pettingzoo.test import max_cycles_test

    class mod:
        parallel_env = functools.partial(pc.with_max_cycles.parallel_env, n_uavs=n_uavs)
        env = functools.partial(pc.with_max_cycles.env, n_uavs=n_uavs)

    max_cycles_test(mod)


def test_render_test():
    import matplotlib

    matplotlib.use("Agg")
    from pettingzoo.test import render_test

    def not_blank(frame):
        return frame.ndim == 3 and len(np.unique(frame.reshape(-1, 3), axis=0)) > 2

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*no interactive backend.*")
        render_test(functools.partial(uavbs_v0.env, n_uavs=2, scenario=SMALL), custom_tests={"rgb_array": not_blank})


def test_out_of_bounds_wrappers():
    from pettingzoo.utils import wrappers

    # ClipOutOfBoundsWrapper is for continuous (Box) actions: it refuses Discrete(4)
    with pytest.raises(AssertionError, match="Box"):
        wrappers.ClipOutOfBoundsWrapper(uavbs_v0.env(n_uavs=2))
    # AssertOutOfBoundsWrapper (part of env()) rejects moves outside 0..3, also on a raw AEC
    for env in (uavbs_v0.env(n_uavs=2),
                wrappers.OrderEnforcingWrapper(wrappers.AssertOutOfBoundsWrapper(
                    pc.parallel_to_aec(uavbs_v0.raw_env(n_uavs=2))))):
        env.reset(seed=0)
        for bad in (4, -1):
            with pytest.raises(AssertionError):
                env.step(bad)
        env.step(3)  # a valid move still goes through


# ------------------------------------------------------------------------------- spaces and dtypes
@pytest.mark.parametrize("observe_others", [False, True])
@pytest.mark.parametrize("n_uavs", [1, 2, 3, 4])
def test_every_observation_in_its_space(n_uavs, observe_others):
    """Random moves (boundary hits, safety overrides, collisions included) on random maps: every
    observation is float32, of its shape and in its Box; state() is in state_space and agrees with
    the observations."""
    rng = np.random.default_rng(100 * n_uavs + observe_others)
    scenarios = [Scenario.paper()]
    for _ in range(4):
        w, h = (int(v) for v in rng.integers(3, 8, size=2))
        # max_obstacle_side below the map's sides: Scenario.random draws obstacles up to 5 cells
        # wide and fails (numpy "high <= 0") on maps narrower than that
        scenarios.append(Scenario.random(w, h, int(rng.integers(1, 4)), int(rng.integers(0, 3)),
                                         seed=int(rng.integers(1 << 30)), max_obstacle_side=min(w, h) - 1))
    for sc in scenarios:
        env = uavbs_v0.parallel_env(n_uavs=n_uavs, scenario=sc, observe_others=observe_others)
        D = 3 + 2 * (n_uavs - 1) if observe_others else 3
        for a in env.possible_agents:
            space = env.observation_space(a)
            assert isinstance(space, Box) and space.dtype == np.float32 and space.shape == (D,)
            assert (space.low == 0).all() and (space.high == 1).all()
            assert isinstance(env.action_space(a), Discrete) and env.action_space(a).n == 4
        assert isinstance(env.state_space, Box) and env.state_space.shape == (2 * n_uavs + 1,)
        for episode in range(2):
            obs, infos = env.reset(seed=int(rng.integers(1 << 30)))
            while True:
                state = env.state()
                assert state.dtype == np.float32 and env.state_space.contains(state)
                for i, a in enumerate(env.possible_agents):
                    o = obs[a]
                    assert isinstance(o, np.ndarray) and o.dtype == np.float32 and o.shape == (D,)
                    assert env.observation_space(a).contains(o), (sc.name, a, o)
                    np.testing.assert_array_equal(o[:2], state[2 * i:2 * i + 2])
                    assert o[2] == state[-1]
                if not env.agents:
                    break
                obs, _, _, _, infos = env.step({a: int(rng.integers(4)) for a in env.agents})
            assert state[-1] == 1.0  # the last state checked is at t = T


# ------------------------------------------------------------------ the MARL libraries, unchanged
# Each library loads uavbs_v0 in its own documented way. The libraries are in the `interop` extra,
# which the README's test command (make test) installs; without it these tests skip, saying so.
def need(module):
    return pytest.importorskip(module, reason=f"{module} is not installed: pip install -e '.[interop]' (CI installs it)")


def replay_parallel(kw, seed, actions):
    """Rewards [steps, N] and masks [steps, N, 4] of the plain ParallelEnv flown with `actions`
    [steps, N] from reset(seed), resetting (unseeded: the fading stream goes on) at each episode's end."""
    env = uavbs_v0.parallel_env(**kw)
    env.reset(seed=seed)
    rewards, masks = [], []
    for row in actions:
        if not env.agents:
            env.reset()
        _, rew, _, _, infos = env.step({a: int(row[i]) for i, a in enumerate(env.possible_agents)})
        rewards.append([rew[a] for a in env.possible_agents])
        masks.append([infos[a]["action_mask"] for a in env.possible_agents])
    return np.array(rewards), np.array(masks)


@pytest.mark.parametrize("n_uavs", [1, 2, 4])
def test_torchrl_pettingzoo_wrapper(n_uavs):
    """TorchRL's PettingZooWrapper on the ParallelEnv as it is: its spec check passes, a random
    rollout across two episode ends samples only the moves the mask (from infos) allows, resets at
    T, and gets the plain env's rewards for the same seed and moves."""
    need("torchrl")
    import torch
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    kw = dict(n_uavs=n_uavs, scenario=SMALL)
    T = SMALL.flight_time
    env = PettingZooWrapper(env=uavbs_v0.parallel_env(**kw), return_state=True)
    check_env_specs(env)
    env.set_seed(5)
    steps = 2 * T + 3
    td = env.rollout(steps, break_when_any_done=False)
    assert td["uav", "observation"].shape == (steps, n_uavs, 3)
    assert td["state"].shape == (steps, 2 * n_uavs + 1)
    assert td["next", "uav", "info", "served_users"].shape == (steps, n_uavs, SMALL.n_users)
    actions, masks = td["uav", "action"], td["uav", "action_mask"]
    assert masks.shape == (steps, n_uavs, 4) and masks.dtype == torch.bool
    assert masks.gather(-1, actions[..., None]).all()  # the random policy used the mask
    assert not masks.all()  # and the mask did exclude moves
    assert not td["next", "uav", "info", "safety"].any() and not td["next", "uav", "info", "boundary_hit"].any()
    done_at = [s + 1 for s in range(steps) if td["next", "done"][s].item()]
    assert done_at == [T, 2 * T]
    assert (td["uav", "observation"][[0, T, 2 * T], :, 2] == 0).all()  # a fresh t = 0 after each end
    rewards, raw_masks = replay_parallel(kw, 5, actions.numpy())
    np.testing.assert_array_equal(td["next", "uav", "reward"][..., 0].numpy(), rewards.astype(np.float32))
    np.testing.assert_array_equal(td["next", "uav", "action_mask"].numpy(), raw_masks.astype(bool))


def test_tianshou_collector():
    """Tianshou's PettingZooEnv on env() with action_mask_in_obs=True in a Collector over several
    episodes, with Tianshou's masked random policies: every move taken is allowed by the mask,
    episodes last N T turns and reset, and the rewards are the plain env's for the same moves."""
    need("tianshou")
    from tianshou.algorithm.multiagent.marl import MultiAgentOffPolicyAlgorithm
    from tianshou.algorithm.random import MARLRandomDiscreteMaskedOffPolicyAlgorithm
    from tianshou.data import Collector, ReplayBuffer
    from tianshou.env import DummyVectorEnv, PettingZooEnv

    n, T, episodes = 2, SMALL.flight_time, 3
    kw = dict(n_uavs=n, scenario=SMALL)

    def make():
        return PettingZooEnv(uavbs_v0.env(action_mask_in_obs=True, **kw))

    env = make()
    algorithm = MultiAgentOffPolicyAlgorithm(
        algorithms=[MARLRandomDiscreteMaskedOffPolicyAlgorithm(env.action_space) for _ in env.agents], env=env)
    # one env: Tianshou's plain buffer (its VectorReplayBuffer compiles numba code, uncached, in every process)
    buffer = ReplayBuffer(n * T * episodes)
    collector = Collector(algorithm, DummyVectorEnv([make]), buffer)
    collector.reset(gym_reset_kwargs={"seed": 8})
    stats = collector.collect(n_episode=episodes)
    assert stats.n_collected_episodes == episodes and (stats.lens == n * T).all()
    assert len(buffer) == n * T * episodes
    assert np.flatnonzero(buffer.terminated).tolist() == [n * T * (e + 1) - 1 for e in range(episodes)]
    assert buffer.obs.agent_id.tolist() == ["uav_0", "uav_1"] * (T * episodes)
    act, mask = buffer.act.astype(int), buffer.obs.mask
    assert mask.shape == (n * T * episodes, 4) and mask[np.arange(len(act)), act].all() and not mask.all()
    assert buffer.info.served_users.shape == (n * T * episodes, SMALL.n_users)
    # the AEC turns of one cycle are one parallel step; its rewards come at the cycle's last turn
    rewards, raw_masks = replay_parallel(kw, 8, act.reshape(-1, n))
    np.testing.assert_array_equal(buffer.rew[n - 1::n], rewards)
    # after a cycle the next turn is uav_0's: its observation carries uav_0's mask after the step
    np.testing.assert_array_equal(buffer.obs_next.mask[n - 1::n], raw_masks[:, 0].astype(bool))
    np.testing.assert_allclose(stats.returns, rewards.reshape(episodes, T, n).sum(axis=1))


def test_rllib_env_checker_and_ppo():
    """RLlib's ParallelPettingZooEnv passes RLlib's multi-agent env checker, gives the plain env's
    rewards, and PPO (one shared policy, no remote workers, tiny batches) trains for two iterations
    with every episode of T steps reset by RLlib."""
    need("ray.rllib")
    import ray
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    from ray.rllib.utils.pre_checks.env import check_multiagent_environments
    from ray.tune.registry import register_env

    kw = dict(n_uavs=2, scenario=SMALL)
    T = SMALL.flight_time
    wrapped = ParallelPettingZooEnv(uavbs_v0.parallel_env(**kw))
    check_multiagent_environments(wrapped)
    wrapped.reset(seed=4)
    actions = np.random.default_rng(0).integers(0, 4, size=(T, 2))
    got = []
    for t, row in enumerate(actions):
        _, rew, terms, truncs, _ = wrapped.step({"uav_0": int(row[0]), "uav_1": int(row[1])})
        got.append([rew["uav_0"], rew["uav_1"]])
        assert terms["__all__"] is (t == T - 1) and truncs["__all__"] is False
    np.testing.assert_array_equal(got, replay_parallel(kw, 4, actions)[0])

    register_env("uavbs_v0_test", lambda cfg: ParallelPettingZooEnv(uavbs_v0.parallel_env(**kw)))
    ray.init(address="local", num_cpus=1, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    try:
        config = (PPOConfig().environment("uavbs_v0_test")
                  .env_runners(num_env_runners=0, rollout_fragment_length=4 * T)
                  .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, *a, **k: "shared")
                  .training(train_batch_size_per_learner=8 * T, minibatch_size=4 * T, num_epochs=2)
                  .debugging(seed=0))
        algo = config.build_algo()
        for i in range(2):
            result = algo.train()["env_runners"]
            # 8 T env steps (of both agents): 8 whole episodes of T steps each iteration
            assert result["num_env_steps_sampled_lifetime"] == 8 * T * (i + 1)
            assert result["num_episodes"] == 8 and result["episode_len_mean"] == T
            assert np.isfinite(result["episode_return_mean"])
        algo.stop()
    finally:
        ray.shutdown()


def test_rllib_render_bug_still_present():
    """Known RLlib bug: ParallelPettingZooEnv.render() calls par_env.render(self.render_mode), but
    PettingZoo's render() takes no argument. Workaround (README): render the wrapped env,
    `wrapped.par_env.render()`. This test fails once RLlib fixes it: then drop the workaround."""
    need("ray.rllib")
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    wrapped = ParallelPettingZooEnv(uavbs_v0.parallel_env(n_uavs=2, scenario=SMALL, render_mode="rgb_array"))
    with pytest.raises(TypeError, match="positional argument"):
        wrapped.render()
    frame = wrapped.par_env.render()
    assert frame.ndim == 3 and frame.dtype == np.uint8


def test_sb3_check_env_ppo_and_maskable_ppo():
    """SB3's check_env passes on UAVBS-v0 (Box and Dict observations); PPO and sb3-contrib's
    MaskablePPO (reading action_masks()) train briefly; MaskablePPO's masked greedy moves are
    allowed ones, and a Monitor's episode returns are the plain env's for the same seed and moves."""
    need("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_checker import check_env as sb3_check_env
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.monitor import Monitor

    from uavbs_marl.envs.gym_env import UAVBSEnv

    sc = SMALL
    T = sc.flight_time
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # SB3 reports API problems as warnings
        sb3_check_env(UAVBSEnv(scenario=sc))
        sb3_check_env(UAVBSEnv(scenario=sc, action_mask_in_obs=True))
    model = PPO("MlpPolicy", Monitor(UAVBSEnv(scenario=sc)), n_steps=4 * T, batch_size=2 * T, n_epochs=2, seed=0,
                device="cpu")
    model.set_logger(Logger(None, []))  # SB3's default logger makes a folder in /tmp per model: nothing to write
    model.learn(8 * T)
    assert model.num_timesteps == 8 * T and len(model.ep_info_buffer) == 8
    assert all(info["l"] == T for info in model.ep_info_buffer)

    need("sb3_contrib")
    from sb3_contrib import MaskablePPO

    env = Monitor(UAVBSEnv(scenario=sc))
    model = MaskablePPO("MlpPolicy", env, n_steps=4 * T, batch_size=2 * T, n_epochs=2, seed=0, device="cpu")
    model.set_logger(Logger(None, []))
    model.learn(4 * T)
    obs, info = env.reset(seed=6)
    moves, total = [], 0.0
    while True:
        mask = env.unwrapped.action_masks()
        action, _ = model.predict(obs, action_masks=mask, deterministic=True)
        assert mask[int(action)] == 1
        moves.append([int(action)])
        obs, rew, done, _, info = env.step(int(action))
        total += rew
        if done:
            break
    assert env.get_episode_rewards()[-1] == pytest.approx(total)
    assert total == pytest.approx(replay_parallel(dict(scenario=sc), 6, np.array(moves))[0].sum(), rel=1e-12)
