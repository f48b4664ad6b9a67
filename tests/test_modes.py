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
    for assoc, share in itertools.product(("max_snr", "all"), ("team", "own", "difference")):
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


def test_difference_rewards_by_hand():
    """Two UAVs without fading or penalties, on the paper's map: UAV 0 flies up the left edge, UAV 1
    right along the bottom. Each user goes to the UAV with the larger gain; a UAV's difference reward
    is, over the users it serves, its expected rate minus the other UAV's expected rate to that user
    (who would serve the user without it)."""
    sc = Scenario.paper().replace(landing=np.array([[0, 0], [1, 0]]), fading=False, boundary_penalty=0.0,
                                  safety_penalty=0.0, collision_penalty=0.0)
    w = World(sc, 1, "max_snr", "difference")
    w.reset(seed=0)
    erate, gain = sc._expected_rate, sc.gain_map
    for t in range(6):
        out = w.step(np.array([[0, 1]]))  # up, right
        (x0, y0), (x1, y1) = w.state.pos[0]
        assert (x0, y0, x1, y1) == (0, t + 1, t + 2, 0)
        want = [0.0, 0.0]
        for k in range(sc.n_users):
            g0, g1 = gain[k, x0, y0], gain[k, x1, y1]
            server = 0 if g0 >= g1 else 1  # ties to the lower index
            r0, r1 = erate[k, x0, y0], erate[k, x1, y1]
            want[server] += (r0 - r1) if server == 0 else (r1 - r0)
            assert out.served[0, k] == server
        assert np.allclose(out.reward[0], want, rtol=0, atol=1e-12)
        # the link rates and so the sum rate are those of the other modes
        team = World(sc, 1, "max_snr", "team")
        team.reset(seed=0)
        for _ in range(t + 1):
            ref = team.step(np.array([[0, 1]]))
        assert np.array_equal(out.link_rate, ref.link_rate)


def test_difference_rewards_are_own_rewards_under_association_all():
    sc = Scenario.paper().with_n_uavs(3)
    diff, _ = fly(sc, "all", "difference")
    own, _ = fly(sc, "all", "own")
    assert np.allclose(diff, own, rtol=0, atol=1e-12)


def test_difference_rewards_sum_to_at_most_the_team_reward_under_max_snr():
    """Without fading, a user's server has the largest gain and so the largest expected rate: each
    difference reward is >= 0 and the UAVs' differences add up to no more than the sum rate."""
    sc = Scenario.paper().with_n_uavs(3).replace(fading=False, boundary_penalty=0.0, safety_penalty=0.0,
                                                 collision_penalty=0.0)
    diff, _ = fly(sc, "max_snr", "difference")
    team, _ = fly(sc, "max_snr", "team")
    assert (diff >= -1e-12).all()
    assert (diff.sum(axis=-1) <= team[..., 0] + 1e-12).all()
    assert (diff.sum(axis=-1) < team[..., 0] - 1e-6).any()  # a second UAV near a user takes part of its credit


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


def _splitmix_uniforms(state: int, n: int):
    """n uniforms of splitmix64 from `state`, in plain Python integers (Vigna's splitmix64.c), and the
    state after them: an implementation apart from the compiled one in envs/channel.py."""
    mask = (1 << 64) - 1
    out = []
    for _ in range(n):
        state = (state + 0x9E3779B97F4A7C15) & mask
        z = state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & mask
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
        out.append(((z ^ (z >> 31)) >> 11) / 2.0**53)
    return np.array(out), state


@pytest.mark.parametrize("association, sharing", [("max_snr", "team"), ("max_snr", "own"),
                                                  ("max_snr", "difference"), ("all", "difference")])
def test_faded_step_of_four_uavs_against_a_model_that_draws_every_link(association, sharing):
    """Rules 4 and 5 with fading, N = 4 and K = 5, against numpy: every link draws its uniform in
    UAV-major order and gets its rate by eqs. (3)-(5), the server is the largest gain (ties to the lower
    index, numpy's argmax), the runner-up the largest of the others; links that do not serve carry 0.
    The step computes only the rates it reads (envs/world.py, `_faded_rates`): this pins that it reads
    the right ones and leaves the stream where drawing every link would."""
    sc = Scenario.random(8, 8, 5, 2, seed=4, n_uavs=4).replace(boundary_penalty=0.0, safety_penalty=0.0,
                                                                 collision_penalty=0.0)
    w = World(sc, 3, association, sharing)
    w.reset(seed=7)
    gain, sigma, (n_uavs, n_users) = sc.gain_map, sc.rayleigh_scale, (sc.n_uavs, sc.n_users)
    acts = np.random.default_rng(2).integers(0, 4, size=(sc.flight_time, 3, n_uavs))
    runner_ups = 0
    for a in acts:
        before = [int(s) for s in w.state.rng]
        out = w.step(a)
        for b in range(3):
            u, after = _splitmix_uniforms(before[b], n_uavs * n_users)
            assert int(w.state.rng[b]) == after
            x = sigma * np.sqrt(-2.0 * np.log(1.0 - u.reshape(n_uavs, n_users)))
            g = np.array([[gain[k, px, py] for k in range(n_users)] for px, py in w.state.pos[b]])  # [N, K]
            rate = np.log2(1.0 + g * 10.0 ** (x / 10.0))
            if association == "all":
                served = runner_up = np.full(n_users, -1)
                link = rate
                diff = rate.sum(axis=1)
            else:
                served = g.argmax(axis=0)
                others = np.where(np.arange(n_uavs)[:, None] == served[None, :], -np.inf, g)
                runner_up = others.argmax(axis=0)
                link = np.where(np.arange(n_uavs)[:, None] == served[None, :], rate, 0.0)
                diff = np.zeros(n_uavs)
                for k in range(n_users):
                    diff[served[k]] += rate[served[k], k] - rate[runner_up[k], k]
            want = {"team": np.full(n_uavs, link.sum()), "own": link.sum(axis=1), "difference": diff}[sharing]
            assert np.array_equal(out.served[b], served)
            assert np.array_equal(out.runner_up[b], runner_up)
            assert np.allclose(out.link_rate[b], link, rtol=0, atol=1e-12)
            assert np.allclose(out.reward[b], want, rtol=0, atol=1e-12)
            runner_ups += int((runner_up >= 0).sum())
    assert association == "all" or runner_ups > 0
