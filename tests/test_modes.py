"""With one UAV every association and reward-sharing mode is the paper's model; resumable streams."""

import itertools

import numpy as np
import pytest

from uavbs_marl import Scenario
from uavbs_marl.envs.world import World


def fly(sc, association, sharing, seed=3, episodes=3):
    w = World(sc, 8, association, sharing)
    w.reset(seed=seed)
    rng = np.random.default_rng(0)
    rewards, rates = [], []
    for _ in range(episodes):
        w.reset()
        while not w.done:
            out = w.step(rng.integers(0, 4, size=(8, sc.n_uavs)))
            rewards.append(out.reward.copy())
            rates.append(out.link_rate.copy())
    return np.array(rewards), np.array(rates)


def test_all_modes_equal_for_one_uav():
    sc = Scenario.paper()
    ref_rew, ref_rate = fly(sc, "max_snr", "team")
    for assoc, share in itertools.product(("max_snr", "all"), ("team", "own")):
        rew, rate = fly(sc, assoc, share)
        assert np.array_equal(rew, ref_rew), (assoc, share)
        assert np.array_equal(rate, ref_rate), (assoc, share)


def test_team_and_own_rewards_for_two_uavs():
    """Without penalties: team gives both UAVs the total, own splits the same total between them."""
    sc = Scenario.paper().with_n_uavs(2).replace(boundary_penalty=0.0, safety_penalty=0.0, collision_penalty=0.0)
    team, _ = fly(sc, "max_snr", "team")
    own, _ = fly(sc, "max_snr", "own")
    assert np.array_equal(team[..., 0], team[..., 1])
    assert np.allclose(own.sum(axis=-1), team[..., 0], rtol=1e-12)
    assert not np.allclose(own[..., 0], own[..., 1])  # the split depends on who serves whom
    every, _ = fly(sc, "all", "team")
    assert (every[..., 0] > team[..., 0] - 1e-12).all()  # serving on every link never earns less


def test_set_rng_state_continues_the_streams():
    sc = Scenario.paper()
    acts = np.random.default_rng(1).integers(0, 4, size=(10, 4, 1))
    a = World(sc, 4)
    a.reset(seed=11)
    for t in range(5):
        a.step(acts[t])
    saved_rng, saved_pos = a.state.rng.copy(), a.state.pos.copy()
    later = [a.step(acts[t]).link_rate.copy() for t in range(5, 10)]
    b = World(sc, 4)
    b.reset(seed=999)  # another stream, replaced below
    b.set_rng_state(saved_rng)
    b.state.pos[:] = saved_pos
    b.state.t[:] = 5
    for t, expected in zip(range(5, 10), later):
        assert np.array_equal(b.step(acts[t]).link_rate, expected)
    with pytest.raises(ValueError, match="shape"):
        b.set_rng_state(np.zeros(3, dtype=np.uint64))
