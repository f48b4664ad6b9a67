"""Tabular Q-learning: update rule (11) against hand-computed steps, schedules, determinism, resume,
learning on a small scenario, checkpoint refusal."""

import math

import numpy as np
import pytest
from helpers import small_scenario as small

from uavbs_marl import Scenario
from uavbs_marl.agents import schedules
from uavbs_marl.agents.tabular import METRICS, TabularConfig, TabularLearner, default_q_init
from uavbs_marl.config import from_table
from uavbs_marl.envs.rollout import random_policy, rollout
from uavbs_marl.references.optimal import optimal_single
from uavbs_marl.validation import ConfigError


def tiny(**kw):
    """3 x 3 cells, T = 4, no obstacle, landing at (0, 0); fading off so rewards are exact."""
    base = dict(width=3, height=3, flight_time=4, users=[[2.5, 2.5], [0.2, 2.8]], obstacles=np.zeros((0, 5)),
                altitude=2.0, snr_db=10.0, fading=False, name="tiny")
    base.update(kw)
    return Scenario(**base)


def rates(sc):
    return sc.expected_rate_map().sum(axis=0)


# ---------------------------------------------------------------------- schedules
def test_epsilon_at_known_points():
    assert schedules.epsilon(0, 800_000, 14.0) == 1.0
    assert schedules.epsilon(800_000, 800_000, 14.0) == pytest.approx(math.exp(-14.0), rel=1e-14)
    assert schedules.epsilon(400_000, 800_000, 14.0) == pytest.approx(math.exp(-7.0), rel=1e-14)
    e = schedules.epsilon(np.array([0, 100, 1000]), 1000, 2.0)
    np.testing.assert_allclose(e, [1.0, math.exp(-0.2), math.exp(-2.0)], rtol=1e-14)
    assert schedules.epsilon_nb(400_000.0, 800_000.0, 14.0) == pytest.approx(math.exp(-7.0), rel=1e-14)


def test_step_size_starts_and_ends_exactly():
    # the paper's Q-net step size: 0.005 -> 0.00005 with lambda = 5
    E = 27_000
    assert schedules.step_size(0, E, 0.005, 0.00005, 5.0) == 0.005
    assert schedules.step_size(E - 1, E, 0.005, 0.00005, 5.0) == 0.00005
    assert schedules.step_size(10 * E, E, 0.005, 0.00005, 5.0) == 0.00005  # clipped past the end
    mid = schedules.step_size((E - 1) / 2, E, 0.005, 0.00005, 5.0)
    expected = 0.00005 + (0.005 - 0.00005) * (math.exp(-2.5) - math.exp(-5.0)) / (1.0 - math.exp(-5.0))
    assert mid == pytest.approx(expected, rel=1e-13)
    s = schedules.step_size(np.arange(E), E, 0.005, 0.00005, 5.0)
    assert s.shape == (E,) and (np.diff(s) < 0).all()
    for e in (0, 1234, E - 1, 2 * E):
        assert schedules.step_size_nb(float(e), float(E), 0.005, 0.00005, 5.0) == pytest.approx(s[min(e, E - 1)], rel=1e-13)
    # decay 0 is the limit of the formula: a straight line
    assert schedules.step_size(50, 101, 1.0, 0.0, 0.0) == pytest.approx(0.5)
    assert schedules.step_size(50, 101, 1.0, 0.0, 1e-9) == pytest.approx(0.5, rel=1e-6)
    assert schedules.step_size_nb(50.0, 101.0, 1.0, 0.0, 0.0) == pytest.approx(0.5)
    assert schedules.step_size(0, 1, 0.3, 0.1, 5.0) == 0.3  # one episode: the start value


def test_schedules_refuse_bad_arguments():
    with pytest.raises(ValueError, match="episodes"):
        schedules.epsilon(0, 0, 14.0)
    with pytest.raises(ValueError, match="decay"):
        schedules.step_size(0, 10, 1.0, 0.1, -1.0)


def test_config_checks():
    assert from_table(TabularConfig, {"alpha": 0.5}, "tabular").alpha == 0.5
    with pytest.raises(ConfigError, match="tabular.alpha"):
        from_table(TabularConfig, {"alpha": 0.0}, "tabular")
    with pytest.raises(ConfigError, match="unknown key"):
        from_table(TabularConfig, {"lr": 0.5}, "tabular")


# ---------------------------------------------------------------------- update rule (11)
def test_first_episode_updates_match_hand_computation():
    """Episode 0 (epsilon = 1, random moves) from a table of constant c: each visited (x, y, t, a)
    gets c + alpha (r + gamma c - c), the last one c + alpha (r - c); nothing else changes."""
    sc = tiny(boundary_penalty=0.0, safety_penalty=0.0)  # r_t = expected sum rate of the cell reached
    c, alpha, gamma = 2.0, 0.3, 0.9
    lr = TabularLearner(sc, TabularConfig(episodes=10, alpha=alpha, gamma=gamma, q_init=c), seed=3)
    m = lr.train(1)
    R = rates(sc)
    changed = np.argwhere(lr.q != c)  # rows (table, x, y, t, a)
    assert len(changed) == sc.flight_time  # exactly one entry per time index
    changed = changed[np.argsort(changed[:, 3])]
    assert (changed[:, 3] == np.arange(sc.flight_time)).all()
    cells = [tuple(r[1:3]) for r in changed] + [tuple(sc.landing[0])]  # where the UAV was at t = 0..T
    assert cells[0] == (0, 0)
    total = 0.0
    for t in range(sc.flight_time):
        _, x, y, _, a = changed[t]
        nxt = cells[t + 1]
        assert abs(nxt[0] - x) + abs(nxt[1] - y) <= 1  # a move (or a stay at the border)
        r = R[nxt]
        total += r
        bootstrap = gamma * c if t + 1 < sc.flight_time else 0.0
        assert lr.q[0, x, y, t, a] == pytest.approx(c + alpha * (r + bootstrap - c), rel=1e-13)
    assert m["mean_sum_rate"][0] == pytest.approx(total / sc.flight_time, rel=1e-13)
    assert m["return"][0] == pytest.approx(total, rel=1e-13)
    assert m["epsilon"][0] == 1.0 and m["step_size"][0] == alpha
    assert lr.episode == 1


def test_greedy_episode_bootstraps_from_max_and_charges_penalties():
    """A crafted table, epsilon ~ 0 (episode far past cfg.episodes): the greedy flight is known, and
    every entry's new value is worked out by hand, including the max over the next state's Q-values
    (taken at different actions), a boundary hit, the safety penalty charged to the chosen action,
    an early landing, and no bootstrap at t = T."""
    sc = tiny()  # penalties 1.0
    alpha, gamma = 0.3, 0.99
    lr = TabularLearner(sc, TabularConfig(episodes=10, alpha=alpha, gamma=gamma, q_init=0.0), seed=0)
    d = lr.state_dict()
    q = np.zeros_like(d["q"])
    q[0, 0, 0, 0] = [1.0, 0.5, 0.0, 0.0]  # t = 0 at (0, 0): up -> (0, 1)
    q[0, 0, 1, 1] = [0.2, -1.0, 0.7, 2.0]  # t = 1 at (0, 1): left hits the border: stays, penalty 1
    q[0, 0, 1, 2] = [0.1, 0.6, 0.3, 0.4]  # t = 2 at (0, 1): right -> (1, 1) is 2 from home with 1 move
    # left: the safety controller flies down to (0, 0) instead, penalty 1
    q[0, 0, 0, 3] = [0.5, 0.5, -0.5, 0.5]  # t = 3 at (0, 0): a tie, to the lowest action, up, which
    # would leave with no move left: the UAV stays landed, no penalty (left would hit the border)
    d["q"] = q
    d["episode"] = 10_000  # epsilon = exp(-14 * 1000) = 0
    lr.load_state_dict(d)
    m = lr.train(1)
    R = rates(sc)
    r0, r1, r2, r3 = R[0, 1], R[0, 1] - 1.0, R[0, 0] - 1.0, R[0, 0]
    tds = {
        (0, 0, 0, 0): r0 + gamma * 2.0 - 1.0,  # max at t = 1 is action 3's
        (0, 1, 1, 3): r1 + gamma * 0.6 - 2.0,  # max at t = 2 is action 1's
        (0, 1, 2, 1): r2 + gamma * 0.5 - 0.6,  # max at t = 3 is action 0's
        (0, 0, 3, 0): r3 - 0.5,  # terminal: no bootstrap
    }
    for (x, y, t, a), td in tds.items():
        assert lr.q[0, x, y, t, a] == pytest.approx(q[0, x, y, t, a] + alpha * td, rel=1e-13)
        q[0, x, y, t, a] = lr.q[0, x, y, t, a]
    assert (lr.q == q).all()  # nothing else moved
    assert m["loss"][0] == pytest.approx(np.mean(np.square(list(tds.values()))), rel=1e-12)
    assert m["safety"][0] == 1 and m["bumps"][0] == 1 and m["collisions"][0] == 0
    assert m["return"][0] == pytest.approx(r0 + r1 + r2 + r3, rel=1e-13)
    assert m["mean_sum_rate"][0] == pytest.approx((2 * R[0, 1] + 2 * R[0, 0]) / 4, rel=1e-13)
    assert m["epsilon"][0] == 0.0


def test_independent_tables_learn_from_own_rewards():
    """Two UAVs, 'own' rewards: each UAV's table moves only by its own reward; a shared table is one."""
    sc = small(flight_time=8).with_n_uavs(2)
    lr = TabularLearner(sc, TabularConfig(episodes=100), reward_sharing="own", seed=1)
    assert lr.q.shape == (2, 8, 8, 8, 4)
    lr.train(100)
    assert not np.array_equal(lr.q[0], lr.q[1])
    shared = TabularLearner(sc, TabularConfig(episodes=100, share_parameters=True), seed=1)
    assert shared.q.shape == (1, 8, 8, 8, 4)
    shared.train(20)
    np.testing.assert_array_equal(shared.q_values(0, 0, 0, 0), shared.q_values(1, 0, 0, 0))
    world_actions = shared.policy(_world_at_start(sc))
    assert world_actions.shape == (1, 2)


def _world_at_start(sc, n_envs=1):
    from uavbs_marl.envs.world import World

    w = World(sc, n_envs)
    w.reset(seed=0)
    return w


def test_default_q_init_is_optimistic():
    sc = Scenario.paper()
    cfg = TabularConfig()
    q0 = default_q_init(sc, cfg.gamma)
    plan = optimal_single(sc)
    R = rates(sc)
    best_discounted = sum(cfg.gamma**t * R[tuple(c)] for t, c in enumerate(plan.cells[1:]))
    assert q0 > best_discounted
    assert TabularLearner(sc, cfg).q.min() == q0


# ---------------------------------------------------------------------- determinism, chunks, resume
def _same(m1, m2):
    assert set(m1) == set(METRICS) == set(m2)
    for k in METRICS:
        np.testing.assert_array_equal(m1[k], m2[k], err_msg=k)


def test_same_seed_same_metrics_and_chunks_equal_one_run():
    sc = small(flight_time=12).with_n_uavs(2)
    cfg = TabularConfig(episodes=3000)
    a = TabularLearner(sc, cfg, seed=7)
    m_all = a.train(3000)
    b = TabularLearner(sc, cfg, seed=7)
    parts = [b.train(n) for n in (1000, 1, 1499, 500)]
    m_parts = {k: np.concatenate([p[k] for p in parts]) for k in METRICS}
    _same(m_all, m_parts)
    np.testing.assert_array_equal(a.q, b.q)
    assert a.episode == b.episode == 3000
    c = TabularLearner(sc, cfg, seed=8)
    assert not np.array_equal(c.train(3000)["mean_sum_rate"], m_all["mean_sum_rate"])


def test_resume_from_state_dict_is_bit_identical():
    sc = small(flight_time=12)  # fading on: the world's stream must be restored too
    cfg = TabularConfig(episodes=4000)
    a = TabularLearner(sc, cfg, seed=2)
    a.train(1500)
    d = a.state_dict()
    b = TabularLearner(sc, cfg, seed=99)  # another seed: everything comes from the dict
    b.load_state_dict(d)
    _same(a.train(2500), b.train(2500))
    np.testing.assert_array_equal(a.q, b.q)
    assert b.episode == 4000
    d["q"][0, 0, 0, 0, 0] = -123.0  # the dict is a copy, not a view
    assert a.q[0, 0, 0, 0, 0] != -123.0


def test_load_state_dict_refuses_mismatch():
    sc = small(flight_time=12)
    d = TabularLearner(sc, TabularConfig(), seed=0).state_dict()
    with pytest.raises(ValueError, match="shape"):
        TabularLearner(small(flight_time=14), TabularConfig()).load_state_dict(d)
    with pytest.raises(ValueError, match="shape"):
        TabularLearner(sc.with_n_uavs(2), TabularConfig()).load_state_dict(d)
    with pytest.raises(ValueError, match="another scenario"):  # same shape, other users
        TabularLearner(small(flight_time=12, users=[[1.0, 1.0]]), TabularConfig()).load_state_dict(d)
    with pytest.raises(ValueError, match="another scenario"):
        TabularLearner(sc, TabularConfig(), reward_sharing="own").load_state_dict(d)
    with pytest.raises(ValueError, match="missing"):
        TabularLearner(sc, TabularConfig()).load_state_dict({"q": d["q"]})


# ---------------------------------------------------------------------- learning
def test_short_training_beats_random_and_nears_optimum():
    sc = small()
    lr = TabularLearner(sc, TabularConfig(episodes=20_000), seed=0)
    m = lr.train(20_000)
    learned = rollout(sc, lr.policy, expected=True)
    rand = rollout(sc, random_policy(0), n_envs=256, expected=True).mean_sum_rate.mean()
    opt = optimal_single(sc).value
    assert learned.landed.all() and learned.safety.sum() == 0 and learned.bumps.sum() == 0
    assert learned.mean_sum_rate[0] > rand + 0.5 * (opt - rand)
    assert learned.mean_sum_rate[0] >= 0.95 * opt
    # the training curve rises: the last tenth earns more than the first tenth
    assert m["mean_sum_rate"][-2000:].mean() > m["mean_sum_rate"][:2000].mean() + 0.5
    assert m["epsilon"][-1] < 1e-5 and (np.diff(m["epsilon"]) < 0).all()


def test_policy_refuses_other_world_and_ended_episode():
    sc = small(flight_time=12)
    lr = TabularLearner(sc, TabularConfig())
    with pytest.raises(ValueError, match="does not match"):
        lr.policy(_world_at_start(small(flight_time=14)))
    w = _world_at_start(sc)
    for _ in range(sc.flight_time):
        w.step(lr.policy(w))
    with pytest.raises(ValueError, match="ended"):
        lr.policy(w)


def test_paper_scenario_short_schedule_reaches_97_percent():
    """The paper's settings on the paper's scenario with a schedule 8x shorter (100,000 episodes, about
    half a second) already reach 97 % of the optimum; the 800,000-episode figure is in the benchmark."""
    sc = Scenario.paper()
    lr = TabularLearner(sc, TabularConfig(episodes=100_000), seed=0)
    lr.train(100_000)
    r = rollout(sc, lr.policy, expected=True)
    assert r.landed.all() and r.safety.sum() == 0 and r.bumps.sum() == 0
    assert r.mean_sum_rate[0] >= 0.97 * optimal_single(sc).value
    assert np.argmax(lr.q_values(0, 0, 0, 0)) == 0  # Fig. 2: 'up' has the largest Q-value at the start
