"""The stay action (`scenario.hover`, issue 43 §2): the world's step and mask, every learner's action count, and the
references (single DP, joint DP for N = 2, the bracket for N >= 3) against every flight the env allows.

The brute force flies every action sequence through the world itself (a batch `World`, expected rates), so "every
flight the env allows" is the env's own rules, hovers, boundary hits and safety overrides included."""

import itertools

import numpy as np
import pytest

from uavbs_marl import ConfigError, Scenario
from uavbs_marl.envs.rollout import flight_policy, rollout
from uavbs_marl.envs.world import N_ACTIONS, STAY, World, n_actions
from uavbs_marl.references.bracket import certify
from uavbs_marl.references.joint import joint_optimum_2
from uavbs_marl.references.optimal import optimal_single

# 4 x 3 cells, an obstacle on cell (3, 2) and a user at (2.5, 1.5): its cell (2, 1), the best, has no blocked
# neighbour (no boundary hit can keep a UAV there) and is 3 moves from home, so a flight of 8 steps can hover
# there twice.
TINY = dict(width=4, height=3, altitude=2.0, flight_time=8, users=[[2.5, 1.5]],
            obstacles=[[3.1, 2.1, 3.9, 2.9, 5.0]], landing=[[0, 0]], fading=False, snr_db=10.0)


def every_flight(sc, n_uavs=1, association="max_snr"):
    """(mean sum rate, any collision, penalties) of every joint action sequence, flown by the world."""
    A, T = n_actions(sc), sc.flight_time
    seqs = np.array(list(itertools.product(range(A), repeat=T * n_uavs)), dtype=np.int64)
    seqs = seqs.reshape(len(seqs), T, n_uavs)
    world = World(sc, len(seqs), association, "team")
    world.reset(seed=0)
    rate = np.zeros(len(seqs))
    collide = np.zeros(len(seqs), dtype=bool)
    for t in range(T):
        out = world.step(np.ascontiguousarray(seqs[:, t]))
        rate += out.link_rate.sum(axis=(1, 2))
        collide |= out.collide.any(axis=1)
    assert (world.state.pos == sc.landing[None]).all()  # the safety rule brings every flight home
    return rate / T, collide


def test_action_count_and_default():
    assert n_actions(Scenario.paper()) == N_ACTIONS == 4
    sc = Scenario.paper().replace(hover=True)
    assert n_actions(sc) == 5 and World(sc).action_masks().shape == (1, 1, 5)
    assert World(Scenario.paper()).action_masks().shape == (1, 1, 4)
    with pytest.raises(ValueError, match=r"0\.\.3"):
        World(Scenario.paper()).step(np.array([[STAY]]))
    with pytest.raises(ConfigError, match="scenario.hover"):
        Scenario(hover="yes")


def test_stay_keeps_the_cell_without_penalty_and_the_safety_rule_applies():
    sc = Scenario(**TINY).replace(hover=True)
    w = World(sc)
    w.reset(seed=0)
    out = w.step(np.array([[1]]))  # right, to (1, 0)
    out = w.step(np.array([[STAY]]))
    assert w.state.pos[0, 0].tolist() == [1, 0] and not out.bump[0, 0] and not out.safety[0, 0]
    assert out.reward[0, 0] == pytest.approx(out.link_rate.sum())  # no penalty
    mask = w.action_masks()[0, 0]
    assert mask[STAY] == 1 and mask.tolist() == [1, 1, 0, 1, 1]  # down is the grid's edge
    # one cell from home with one move left (t = 7): a hover would strand it, so it is masked and overridden
    for a in (STAY,) * 5:
        w.step(np.array([[a]]))
    assert w.t == 7 and w.action_masks()[0, 0, STAY] == 0
    out = w.step(np.array([[STAY]]))
    assert out.safety[0, 0] and w.state.pos[0, 0].tolist() == [0, 0]


def test_single_dp_with_hover_equals_every_flight():
    """The DP with hovering equals the enumeration of every flight of 8 steps (5^8) the env allows, it hovers, and
    hovering pays here: the same map without the stay action is worth less (its DP equal to its own enumeration)."""
    sc = Scenario(**TINY).replace(hover=True)
    best, _ = every_flight(sc)
    plan = optimal_single(sc)
    assert plan.value == pytest.approx(best.max(), rel=1e-12)
    assert (plan.actions == STAY).sum() == 2  # the optimum hovers, over the map's best cell, all the time it can
    hovers = plan.cells[1:][plan.actions == STAY]
    rates = sc.expected_rate_map().sum(axis=0)
    best_cell = np.unravel_index(np.argmax(np.where(sc.free_mask, rates, -1)), rates.shape)
    assert {tuple(c) for c in hovers.tolist()} == {tuple(int(v) for v in best_cell)} == {(2, 1)}
    flown = rollout(sc, flight_policy(plan.cells[:, None]))
    assert flown.mean_sum_rate[0] == pytest.approx(plan.value, rel=1e-12)
    assert flown.bumps.sum() == 0 and flown.safety.sum() == 0
    paper = Scenario(**TINY)
    without, _ = every_flight(paper)
    assert optimal_single(paper).value == pytest.approx(without.max(), rel=1e-12)
    assert without.max() < best.max() - 1e-6


def test_q_start_has_the_stay():
    sc = Scenario(**TINY).replace(hover=True)
    plan = optimal_single(sc)
    assert plan.q_start.shape == (5,)
    assert plan.q_start.max() == pytest.approx(plan.value, rel=1e-12)


TINY2 = dict(width=3, height=3, altitude=2.0, flight_time=4, users=[[2.5, 2.5], [1.5, 0.5]], obstacles=[],
             landing=[[0, 0], [0, 1]], fading=False, snr_db=10.0, hover=True)


def test_joint_dp_with_hover_equals_every_flight_pair():
    """N = 2: the joint DP with hovering equals the enumeration of every pair of flights (5^8 action pairs), with
    collisions allowed (the upper reference) and without."""
    sc = Scenario(**TINY2)
    value, collide = every_flight(sc, 2)
    assert joint_optimum_2(sc, collisions=True).value == pytest.approx(value.max(), rel=1e-12)
    assert joint_optimum_2(sc).value == pytest.approx(value[~collide].max(), rel=1e-12)


def test_bracket_with_hover_holds_every_flight_triple():
    """N >= 3: the bracket's lower flights are flights of the env, and its upper bound is above every flight
    triple the env allows (5^6 action sequences, T = 2)."""
    sc = Scenario(**{**TINY2, "landing": [[0, 0], [0, 1], [1, 0]], "flight_time": 2})
    value, collide = every_flight(sc, 3)
    b = certify(sc)
    assert b.lower <= value[~collide].max() + 1e-12
    assert b.upper >= value.max() - 1e-12


LEARNER_TABLES = {"dqn": {"n_envs": 4}, "vdn": {"n_envs": 4}, "qmix": {"n_envs": 4}, "ippo": {"n_envs": 4},
                  "mappo": {"n_envs": 4}, "bc": {"n_envs": 4, "gradient_steps": 2, "batch_size": 16},
                  "dagger": {"n_envs": 4, "gradient_steps": 2, "batch_size": 16}}


def action_outputs(learner) -> int:
    """The size of the learner's action output: its Q table's or its network's last layer."""
    if hasattr(learner, "q") and isinstance(learner.q, np.ndarray):
        return learner.q.shape[-1]
    core = getattr(learner, "core", None)
    if core is not None:
        return core.q.weights[-1].shape[-1]
    params = [p for p in learner.actor.parameters()]
    return params[-1].shape[-1]


@pytest.mark.parametrize("agent", ["tabular", "dqn", "qmix", "ippo", "mappo", "bc", "dagger"])
def test_every_learner_has_the_stay_action(agent):
    """Each learner's output has the scenario's 5 actions with hover (4 without), trains and flies."""
    import tomllib

    from helpers import SMALL

    from uavbs_marl import experiment
    data = tomllib.loads(SMALL)
    data["scenario"]["hover"] = True
    data.pop("dqn")
    if agent in ("qmix", "mappo"):
        data["scenario"]["landing"] = [[0, 0], [1, 0]]
    if agent in LEARNER_TABLES:
        data[agent] = LEARNER_TABLES[agent]
    cfg = experiment.resolve(data, agent=agent, episodes=8)
    learner = experiment.make_learner(agent, cfg)
    assert action_outputs(learner) == 5
    learner.train(8)
    flown = rollout(cfg.resolved_scenario(), learner.policy)
    assert flown.landed.all()
    data["scenario"]["hover"] = False
    assert action_outputs(experiment.make_learner(agent, experiment.resolve(data, agent=agent, episodes=8))) == 4
