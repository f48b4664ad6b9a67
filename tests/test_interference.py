"""Shared links (co-channel interference): the step's SINR by hand, the expected rates against a direct
quadrature and Monte Carlo, the references against brute force and the world, the checks of the option."""

import itertools

import numpy as np
import pytest
from helpers import tiny_3x3

from uavbs_marl import Scenario
from uavbs_marl.envs.channel import _GL_NODES, _GL_WEIGHTS, interference_tables, rayleigh, seed_state, uniform
from uavbs_marl.envs.rollout import flight_policy, random_policy, rollout
from uavbs_marl.envs.world import DX, DY, World
from uavbs_marl.references.bracket import certify
from uavbs_marl.references.joint import best_response, flight_value, joint_optimum_2, pair_rate_map
from uavbs_marl.validation import ConfigError


def tiny(T=4, landing=((0, 0), (1, 0)), **kw):
    return tiny_3x3(T, landing, links="shared", **kw)


def fading_draws(seed, n_uavs, n_users, sigma, steps=1):
    """The world's fading stream by hand: X for every link, UAV-major, step after step: [steps, N, K]."""
    rng = np.array([seed_state(seed, 0)], dtype=np.uint64)
    return np.array([[[rayleigh(uniform(rng, 0), sigma) for _ in range(n_users)] for _ in range(n_uavs)]
                     for _ in range(steps)])


def shared_rates(S, gains, idle_transmit=False, skip=-1):
    """Each user's rate from received powers S [N, K] and large-scale gains [N, K], UAV `skip` absent."""
    n_uavs, n_users = S.shape
    flying = [n for n in range(n_uavs) if n != skip]
    server = [max(flying, key=lambda n: (gains[n, k], -n)) for k in range(n_users)]  # ties: lower index
    transmits = {n for n in flying if idle_transmit or n in server}
    return np.array([np.log2(1 + S[server[k], k] / (1 + sum(S[j, k] for j in transmits if j != server[k])))
                     for k in range(n_users)]), server


def direct_expected_rate(g_serving, g_interferer, sigma):
    """E[log2(1 + S / (1 + I))] by a 256 x 256 Gauss-Legendre rule over both links' Rayleigh fading."""
    x = 6.0 * sigma * (_GL_NODES + 1.0)
    w = _GL_WEIGHTS * 6.0 * sigma * x / sigma**2 * np.exp(-x * x / (2 * sigma**2))
    f = 10.0 ** (x / 10.0)
    S = np.multiply.outer(np.asarray(g_serving, dtype=float), f)[..., :, None]
    interf = np.multiply.outer(np.asarray(g_interferer, dtype=float), f)[..., None, :]
    return (np.log2(1.0 + S / (1.0 + interf)) * w[:, None] * w[None, :]).sum(axis=(-1, -2))


@pytest.mark.parametrize("reward_sharing", ["team", "own", "difference"])
def test_one_uav_on_a_shared_band_is_the_paper(reward_sharing):
    """N = 1: no interference, so the shared band gives the paper's numbers bit for bit."""
    for fading in (True, False):
        sc = Scenario.paper().replace(fading=fading)
        a = rollout(sc, random_policy(3), n_envs=8, seed=5, reward_sharing=reward_sharing, expected=False)
        b = rollout(sc.replace(links="shared"), random_policy(3), n_envs=8, seed=5, reward_sharing=reward_sharing,
                    expected=False)
        assert np.array_equal(a.mean_sum_rate, b.mean_sum_rate) and np.array_equal(a.returns, b.returns)


@pytest.mark.parametrize("idle_transmit", [False, True])
@pytest.mark.parametrize("reward_sharing", ["team", "own", "difference"])
def test_shared_step_rates_and_rewards_by_hand(idle_transmit, reward_sharing):
    """Three UAVs, one step: SINR from the world's own fading draws, the association, the silent rule and
    the three rewards (difference: without the UAV, its users re-associated and its interference gone)."""
    users = np.array([[0.5, 4.5], [1.5, 3.5], [4.5, 0.5]])
    sc = Scenario(width=5, height=5, flight_time=8, users=users, obstacles=np.zeros((0, 5)),
                  landing=np.array([[0, 3], [3, 0], [4, 4]]), cell_size=10.0, snr_db=40.0, links="shared",
                  idle_transmit=idle_transmit)
    world = World(sc, 1, "max_snr", reward_sharing)
    world.reset(seed=11)
    out = world.step(np.array([[0, 3, 0]]))  # up, left, up: the third UAV bumps (it stays in its corner)
    pos = world.state.pos[0]
    gains = np.array([[sc.gain_map[k, x, y] for k in range(3)] for x, y in pos])  # [N, K]
    S = gains * 10.0 ** (fading_draws(11, 3, 3, sc.rayleigh_scale)[0] / 10.0)
    rates, server = shared_rates(S, gains, idle_transmit)
    assert server == [0, 0, 1]  # UAV 2 serves nobody: silent unless idle_transmit
    assert out.transmit[0].tolist() == [True, True, idle_transmit]
    expected_link = np.zeros((3, 3))
    expected_link[server, range(3)] = rates
    np.testing.assert_allclose(out.link_rate[0], expected_link, rtol=1e-13)
    total = rates.sum()
    if reward_sharing == "team":
        want = np.full(3, total)
    elif reward_sharing == "own":
        want = expected_link.sum(axis=1)
    else:
        want = np.array([total - shared_rates(S, gains, idle_transmit, skip=n)[0].sum() for n in range(3)])
    want[2] -= sc.boundary_penalty
    np.testing.assert_allclose(out.reward[0], want, rtol=1e-12, atol=1e-12)
    # the orthogonal mode draws the same stream: each served link at its own eq. (3) rate
    ortho = World(sc.replace(links="orthogonal"), 1)
    ortho.reset(seed=11)
    o = ortho.step(np.array([[0, 3, 0]]))
    np.testing.assert_allclose(o.link_rate[0][server, range(3)], np.log2(1 + S[server, range(3)]), rtol=1e-13)


def test_interference_tables_match_a_direct_quadrature_over_both_links():
    g = np.array([1e-4, 1e-2, 0.3, 1.0, 4.0, 50.0, 3e3])
    for sigma in (1.0, 2.5):
        a, m = interference_tables(g, sigma)
        hamdi = np.einsum("sq,iq->si", a, m)
        np.testing.assert_allclose(hamdi, direct_expected_rate(g[:, None], g[None, :], sigma), atol=1e-10)
    a, m = interference_tables(g, 0.0)  # no fading: the deterministic SINR
    np.testing.assert_allclose(np.einsum("sq,iq->si", a, m), np.log2(1 + g[:, None] / (1 + g[None, :])), atol=1e-10)


def test_expected_pair_rates_agree_with_monte_carlo():
    """The world's expected sum rate of a pair of cells against 200,000 fading draws (4 standard errors)."""
    sc = Scenario.load("configs/paper_n2.toml").replace(links="shared")
    pair = pair_rate_map(sc)
    rng = np.random.default_rng(0)
    for c0, c1 in [((5, 11), (12, 8)), ((5, 12), (6, 12)), ((0, 0), (10, 5)), ((12, 8), (11, 8))]:
        g = sc.gain_map[:, [c0[0], c1[0]], [c0[1], c1[1]]]  # [K, 2]
        X = rng.rayleigh(sc.rayleigh_scale, size=(200_000,) + g.shape)
        S = g * 10.0 ** (X / 10.0)
        s = np.argmax(g, axis=1)  # both UAVs serve a user or only one does (then no interference)
        both = len(set(s.tolist())) == 2
        k = np.arange(g.shape[0])
        interference = S[:, k, 1 - s] if both else 0.0
        sample = np.log2(1 + S[:, k, s] / (1 + interference)).sum(axis=1)
        se = sample.std() / np.sqrt(sample.size)
        assert abs(pair[c0 + c1] - sample.mean()) < 4 * se, (c0, c1)


def test_joint_optimum_under_interference_equals_brute_force():
    """Every pair of closed flights on a 3 x 3 grid, each scored with rates from the direct quadrature."""
    sc = tiny(T=4)
    W, H, T = sc.width, sc.height, sc.flight_time
    g = sc.gain_map
    pair = np.zeros((W, H, W, H))
    for x0, y0, x1, y1 in itertools.product(range(W), range(H), range(W), range(H)):
        for k in range(sc.n_users):
            s, o = ((x0, y0), (x1, y1)) if g[k, x0, y0] >= g[k, x1, y1] else ((x1, y1), (x0, y0))
            serves_other = any((g[j][o] > g[j][s]) or (g[j][o] == g[j][s] and o == (x0, y0))
                               for j in range(sc.n_users))
            pair[x0, y0, x1, y1] += (direct_expected_rate(g[k][s], g[k][o], sc.rayleigh_scale) if serves_other
                                     else sc.expected_rate_map()[k][s])
    flights = []
    for n in range(2):
        fl = []
        for seq in itertools.product(range(4), repeat=T):
            x, y = sc.landing[n]
            cells = [(x, y)]
            for a in seq:
                x, y = x + DX[a], y + DY[a]
                cells.append((x, y))
            if all(0 <= cx < W and 0 <= cy < H for cx, cy in cells) and cells[-1] == tuple(sc.landing[n]):
                fl.append(cells)
        flights.append(fl)
    home = {tuple(c) for c in sc.landing.tolist()}
    best = max(np.mean([pair[a + b] for a, b in zip(f0[1:], f1[1:])])
               for f0 in flights[0] for f1 in flights[1]
               if not any(a == b and a not in home for a, b in zip(f0, f1)))
    plan = joint_optimum_2(sc, stays=False)  # the brute force flies the paper's moves only
    assert plan.value == pytest.approx(best, abs=1e-9)
    assert plan.value < joint_optimum_2(sc.replace(links="orthogonal")).value  # interference costs


@pytest.mark.slow
def test_shared_references_score_exactly_in_the_world():
    """A flight's value is what the world with expected rates earns along it (N = 2 joint DP, N = 3
    best response), and interference lowers the paper map's optimum."""
    sc = Scenario.load("configs/paper_n2.toml")
    shared = sc.replace(links="shared")
    plan = joint_optimum_2(shared)
    r = rollout(shared, flight_policy(plan.cells), expected=True)
    assert r.mean_sum_rate[0] == pytest.approx(plan.value, rel=1e-12)
    assert r.collisions.sum() == 0 and r.landed.all()
    assert plan.value < joint_optimum_2(sc).value
    three = tiny(T=6, landing=((0, 0), (1, 0), (2, 0)))
    br = best_response(three)
    assert br.method == "iterated best response"
    r3 = rollout(three, flight_policy(br.cells), expected=True)
    assert r3.mean_sum_rate[0] == pytest.approx(br.value, rel=1e-12) == flight_value(three, br.cells)


def test_links_option_is_validated():
    with pytest.raises(ConfigError) as err:
        Scenario.paper().replace(links="cdma")
    assert err.value.field == "scenario.links" and "shared" in err.value.allowed
    with pytest.raises(ConfigError) as err:
        Scenario.paper().replace(idle_transmit="yes")
    assert err.value.field == "scenario.idle_transmit"
    shared = Scenario.paper().with_n_uavs(2).replace(links="shared")
    for build in (lambda: World(shared, 1, "all"), lambda: certify(shared, "all", cache=False)):
        with pytest.raises(ConfigError) as err:
            build()
        assert err.value.value == "all" and "max_snr" in err.value.allowed
