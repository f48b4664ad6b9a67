"""The Gymnasium face (UAVBS-v0): registration, Gymnasium's checker, errors, and agreement with uavbs_v0."""

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import uavbs_marl  # noqa: F401  (registers the env)
from uavbs_marl import ConfigError, Scenario
from uavbs_marl.envs import uavbs_v0
from uavbs_marl.envs.gym_env import ENV_ID, UAVBSEnv

# check_env on an env built by gymnasium.make also tries render_mode="human"; headless (Agg) our
# renderer says that no window can be shown. Nothing else may be warned.
HEADLESS = "no interactive backend"


def checked(env, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, **kw)
    bad = [str(w.message) for w in caught if HEADLESS not in str(w.message)]
    assert not bad, bad


def test_registered_and_made():
    assert ENV_ID in gymnasium.registry
    env = gymnasium.make(ENV_ID)
    assert isinstance(env.unwrapped, UAVBSEnv)
    assert env.unwrapped.scenario == Scenario.paper()
    sc = Scenario.random(6, 6, 2, 1, seed=0)
    assert gymnasium.make(ENV_ID, scenario=sc).unwrapped.scenario is sc


@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
def test_check_env(render_mode):
    checked(gymnasium.make(ENV_ID, render_mode=render_mode).unwrapped)
    sc = Scenario.random(5, 7, 3, 2, seed=1)
    checked(gymnasium.make(ENV_ID, scenario=sc, render_mode=render_mode).unwrapped)


def test_episode_and_spaces():
    env = UAVBSEnv()
    obs, info = env.reset(seed=0)
    assert env.observation_space.shape == (3,) and env.action_space.n == 4
    assert env.observation_space.contains(obs)
    T = env.scenario.flight_time
    for t in range(1, T + 1):
        obs, rew, term, trunc, info = env.step(env.action_space.sample(mask=info["action_mask"]))
        assert isinstance(rew, float) and term is (t == T) and trunc is False and info["t"] == t
        assert env.observation_space.contains(obs)
    np.testing.assert_array_equal(env.world.state.pos[0, 0], env.scenario.landing[0])
    with pytest.raises(RuntimeError, match="ended"):
        env.step(0)


def test_same_as_pettingzoo_env():
    """UAVBS-v0 and uavbs_v0 with one UAV are the same world: same seed and actions, same numbers."""
    sc = Scenario.random(7, 6, 3, 2, seed=5)
    g = UAVBSEnv(scenario=sc)
    p = uavbs_v0.parallel_env(scenario=sc)
    go, gi = g.reset(seed=9)
    po, pi = p.reset(seed=9)
    rng = np.random.default_rng(0)
    while p.agents:
        a = int(rng.integers(4))
        go, gr, gt, _, gi = g.step(a)
        po, pr, pt, _, pi = p.step({"uav_0": a})
        np.testing.assert_array_equal(go, po["uav_0"])
        assert gr == pr["uav_0"] and gt == pt["uav_0"]
        for k in gi:
            np.testing.assert_array_equal(gi[k], pi["uav_0"][k])


def test_errors():
    env = UAVBSEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    for bad in (4, -1, 1.5, "up", True, None):
        with pytest.raises(ValueError):
            env.step(bad)
    assert env.world.t == 0
    env.step(np.int64(1))
    with pytest.raises(ConfigError, match="one UAV"):
        UAVBSEnv(scenario=Scenario.paper().with_n_uavs(2))
    with pytest.raises(ConfigError, match="render_mode"):
        UAVBSEnv(render_mode="ansi")
    with pytest.raises(ConfigError, match="scenario"):
        UAVBSEnv(scenario={"width": 4})


def test_seeded_reset_reproduces():
    env = UAVBSEnv()

    def run(seed):
        env.reset(seed=seed)
        return [env.step(0)[1] for _ in range(10)]

    assert run(4) == run(4)
    assert run(4) != run(5)


def test_action_masks_and_dict_observations():
    """action_masks() (what MaskablePPO calls) is the info's mask of the current state; with
    action_mask_in_obs=True observations are the Dict {"observation", "action_mask"}, in their space,
    and Gymnasium's checker passes; the numbers are those of the default Box env."""
    sc = Scenario.random(5, 6, 2, 1, seed=2)
    checked(gymnasium.make(ENV_ID, scenario=sc, action_mask_in_obs=True).unwrapped)
    plain, masked = UAVBSEnv(scenario=sc), UAVBSEnv(scenario=sc, action_mask_in_obs=True)
    po, pi = plain.reset(seed=3)
    mo, mi = masked.reset(seed=3)
    rng = np.random.default_rng(1)
    masks = set()
    while True:
        assert masked.observation_space.contains(mo)
        np.testing.assert_array_equal(mo["observation"], po)
        for env, info in ((plain, pi), (masked, mi)):
            m = env.action_masks()
            assert m.dtype == np.int8 and m.shape == (4,)
            np.testing.assert_array_equal(m, info["action_mask"])
        np.testing.assert_array_equal(mo["action_mask"], pi["action_mask"])
        masks.add(tuple(pi["action_mask"]))
        a = int(rng.integers(4))
        po, pr, done, _, pi = plain.step(a)
        mo, mr, _, _, mi = masked.step(a)
        assert pr == mr
        if done:
            break
    assert len(masks) > 1
    with pytest.raises(ConfigError, match="action_mask_in_obs"):
        UAVBSEnv(action_mask_in_obs="yes")
