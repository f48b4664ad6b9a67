"""The closed-loop experts (references/experts.py) against brute force through the world itself, from random states
of tiny maps (not only from the start), standing and walking users, one and two UAVs; their greedy flights against
the references' values."""

import itertools

import numpy as np
import pytest

from uavbs_marl import Scenario
from uavbs_marl.envs.rollout import rollout
from uavbs_marl.envs.world import N_ACTIONS, World
from uavbs_marl.references.bracket import certify
from uavbs_marl.references.experts import JointExpert, ResponseExpert, SingleExpert, make_expert, table_bytes
from uavbs_marl.references.joint import joint_optimum_2
from uavbs_marl.references.optimal import optimal_single

WALKING = {"routes": [[[2.9, 2.8]], [[0.1, 0.1], [3.9, 0.1]]], "user_speed": 1.3, "route_end": "bounce"}


def tiny(T=6, landing=((0, 0),), walking=False, obstacle=True):
    """4 x 3 cells of 10 m, two users, an obstacle in the middle: small enough for brute force."""
    return Scenario(width=4, height=3, flight_time=T, users=np.array([[0.2, 2.8], [3.9, 0.4]]),
                    obstacles=np.array([[1.2, 1.2, 1.8, 1.8, 5.0]] if obstacle else np.zeros((0, 5))),
                    landing=np.array(landing), cell_size=10.0, snr_db=40.0, name="tiny",
                    **(WALKING if walking else {}))


def world_at(sc, n_envs, t, pos):
    """A World of `n_envs` copies of `sc` (expected rates), every one at time t with the UAVs in cells pos [N, 2]."""
    world = World(sc.expected, n_envs)
    world.reset(seed=0)
    world.state.pos[:] = np.asarray(pos)[None]
    world.state.t[:] = t
    return world


def brute_force(sc, t, pos):
    """From state (t, pos): the best total expected sum rate to T after each first joint action (4^N of them,
    index sum a_n 4^(N-1-n)), over every sequence of joint actions the env's action mask allows, with no
    collision, flown by the world (-inf: none)."""
    N, T = sc.n_uavs, sc.flight_time
    steps = T - t
    seqs = np.array(list(itertools.product(range(4 ** N), repeat=steps)), dtype=np.int64)  # [S, steps] joint
    world = world_at(sc, len(seqs), t, pos)
    total = np.zeros(len(seqs))
    valid = np.ones(len(seqs), dtype=bool)
    for s in range(steps):
        joint = seqs[:, s]
        actions = np.stack([(joint // 4 ** (N - 1 - n)) % 4 for n in range(N)], axis=1)
        masks = world.action_masks()
        valid &= masks[np.arange(len(seqs))[:, None], np.arange(N)[None], actions].all(axis=1).astype(bool)
        out = world.step(actions)
        valid &= ~out.collide.any(axis=1)
        total += out.link_rate.sum(axis=(1, 2))
    best = np.full(4 ** N, -np.inf)
    np.maximum.at(best, seqs[valid, 0], total[valid])
    return best


def random_states(sc, rng, n, t_min=0):
    """n states (t, cells [N, 2]) a UAV can still get home from, no two UAVs in one cell."""
    free = np.argwhere(sc.free_mask)
    dist = sc.distance_home
    out = []
    while len(out) < n:
        t = int(rng.integers(t_min, sc.flight_time))
        cells = free[rng.choice(len(free), size=sc.n_uavs, replace=False)]
        if all(dist[k, x, y] <= sc.flight_time - t for k, (x, y) in enumerate(cells)):
            out.append((t, cells))
    return out


def close(a, b):
    return np.allclose(a, b, rtol=1e-12, atol=1e-12) and np.array_equal(np.isfinite(a), np.isfinite(b))


@pytest.mark.parametrize("walking", [False, True], ids=["standing", "walking"])
def test_single_expert_q_and_ties_equal_brute_force_from_random_states(walking):
    sc = tiny(walking=walking)
    expert = SingleExpert()
    rng = np.random.default_rng(3)
    for t, cells in random_states(sc, rng, 25):
        world = world_at(sc, 1, t, cells)
        truth = brute_force(sc, t, cells)
        q = expert.q_values(world)[0, 0]
        assert close(q, truth), (t, cells, q, truth)
        actions, sets = expert.labels(world)
        best = truth.max()
        assert np.array_equal(sets[0, 0], truth >= best - 1e-12 * best)
        assert truth[actions[0, 0]] == best
        mask = world.action_masks()[0, 0].astype(bool)
        assert not (sets[0, 0] & ~mask).any()  # never a masked action (no stay, no safety override)
        assert np.array_equal(np.isfinite(q), mask)  # and every allowed action has its value


def test_symmetric_moves_tie():
    sc = Scenario(width=3, height=3, flight_time=4, users=np.array([[2.5, 2.5]]), obstacles=np.zeros((0, 5)),
                  landing=np.array([[0, 0]]), cell_size=10.0, snr_db=40.0, name="diagonal")
    world = world_at(sc, 1, 0, [[0, 0]])  # the user on the diagonal: up first or right first, the same
    actions, sets = SingleExpert().labels(world)
    assert sets[0, 0].tolist() == [True, True, False, False] and actions[0, 0] == 0
    truth = brute_force(sc, 0, [[0, 0]])
    assert truth[0] == truth[1] == truth.max()


def test_the_held_last_step_marks_every_action():
    sc = tiny(T=6)
    world = world_at(sc, 1, 5, [[0, 0]])  # on the landing cell with one move left: held whatever it chooses
    actions, sets = SingleExpert().labels(world)
    assert sets.all() and actions[0, 0] == 0
    assert np.isfinite(SingleExpert().q_values(world)).all()


@pytest.mark.parametrize("walking", [False, True], ids=["standing", "walking"])
def test_joint_expert_equals_brute_force_from_random_states(walking):
    sc = tiny(T=4, landing=((0, 0), (1, 0)), walking=walking)
    expert = JointExpert()
    rng = np.random.default_rng(5)
    checked = 0
    for t, cells in random_states(sc, rng, 20, t_min=1):
        world = world_at(sc, 1, t, cells)
        truth = brute_force(sc, t, cells)  # index 4 a0 + a1, as the expert's pairs
        optimal = expert.joint_optimal(world)[0]
        if not np.isfinite(truth).any():  # no collision-free way home: the expert says so, and falls back
            assert not optimal.any()
            continue
        best = truth.max()
        assert np.array_equal(optimal, truth >= best - 1e-12 * best), (t, cells)
        actions, sets = expert.labels(world)
        a0, a1 = actions[0]
        assert truth[4 * a0 + a1] == best
        assert np.array_equal(sets[0, 0], optimal.reshape(4, 4)[:, a1])  # UAV 0's best with UAV 1 on its move
        assert np.array_equal(sets[0, 1], optimal.reshape(4, 4)[a0, :])
        mask = world.action_masks()[0].astype(bool)
        assert not (sets[0] & ~mask).any()
        checked += 1
    assert checked >= 10


def test_a_pool_of_maps_gets_each_environments_own_map():
    maps = [tiny(), tiny(obstacle=False), tiny().replace(users=np.array([[2.5, 0.5]]))]  # K = 2, 2, 1
    world = World(maps[0], 6, maps=maps)
    world.reset(seed=0)
    world.assign(np.array([0, 1, 2, 2, 1, 0]))
    expert = SingleExpert()
    for _ in range(3):
        alone = [SingleExpert().q_values(world_at(maps[m], 1, world.t, world.state.pos[b]))[0]
                 for b, m in enumerate(world.state.map)]
        assert close(expert.q_values(world), np.stack(alone))
        world.step(expert(world))
    assert len(expert._tables) == 3


def test_greedy_flights_from_the_start_have_the_references_values():
    for sc in (tiny(), tiny(walking=True), Scenario.paper()):
        r = rollout(sc, SingleExpert(), expected=True)
        assert r.mean_sum_rate[0] == pytest.approx(optimal_single(sc, stays=False).value, rel=1e-12)
        assert r.bumps.sum() == 0 and r.safety.sum() == 0 and r.landed.all()
    assert rollout(Scenario.paper(), SingleExpert(), expected=True).mean_sum_rate[0] == pytest.approx(
        certify(Scenario.paper()).lower, rel=1e-12)
    for sc in (tiny(T=6, landing=((0, 0), (1, 0))), tiny(T=6, landing=((0, 0), (1, 0)), walking=True)):
        r = rollout(sc, JointExpert(), expected=True)
        assert r.mean_sum_rate[0] == pytest.approx(joint_optimum_2(sc, stays=False).value, rel=1e-12)
        assert r.collisions.sum() == 0 and r.safety.sum() == 0 and r.bumps.sum() == 0 and r.landed.all()


def test_joint_expert_flies_the_paper_n2_optimum():
    sc = Scenario.paper().with_n_uavs(2)
    expert = JointExpert()
    r = rollout(sc, expert, n_envs=2, expected=True)
    assert r.mean_sum_rate[0] == pytest.approx(certify(sc).lower, rel=1e-12)
    assert r.collisions.sum() == 0 and r.landed.all()
    T, W, H = sc.flight_time, sc.width, sc.height
    assert table_bytes(expert.tables(sc)) == 2 * T * (W * H) ** 2  # uint16 per joint state


def test_response_expert_is_approximate_and_flies_the_lower_flights_from_the_start():
    # T = 4: the lower flights never stay in place (with T = 6 on this grid they hover by a boundary hit, which the
    # env's mask, and so the expert, forbids)
    sc = tiny(T=4, landing=((0, 0), (1, 0), (2, 0))).replace(users=np.array([[1.5, 2.5], [2.5, 2.5], [3.5, 1.5]]))
    expert = make_expert(3)
    assert isinstance(expert, ResponseExpert) and not expert.exact
    r = rollout(sc, expert, expected=True)
    assert r.mean_sum_rate[0] == pytest.approx(certify(sc).lower, rel=1e-12)
    assert r.collisions.sum() == 0 and r.landed.all()
    # off the lower flights: still only allowed actions
    rng = np.random.default_rng(0)
    for t, cells in random_states(sc, rng, 10):
        world = world_at(sc, 1, t, cells)
        actions, sets = expert.labels(world)
        mask = world.action_masks()[0].astype(bool)
        assert not (sets[0] & ~mask).any() and sets[0, np.arange(3), actions[0]].all()


def test_an_expert_refuses_another_fleet_size_and_an_ended_episode():
    world = World(tiny(), 1)
    world.reset(seed=0)
    with pytest.raises(ValueError, match="2 UAVs, the world has 1"):
        JointExpert()(world)
    for _ in range(tiny().flight_time):
        world.step(np.zeros((1, 1), dtype=np.int64))
    with pytest.raises(ValueError, match="episode has ended"):
        SingleExpert()(world)
    assert N_ACTIONS == 4
