"""Behaviour cloning and DAgger (agents/imitation.py): they learn a small map to its optimum, resume exactly, read a
family's maps through the map encoder without ever labelling a held-out map, and refuse what they cannot do."""

import dataclasses
import tomllib

import numpy as np
import pytest
import torch
from helpers import SMALL, stopped_and_resumed

from uavbs_marl import experiment
from uavbs_marl.agents import registry
from uavbs_marl.agents.encoder import MapEncoder
from uavbs_marl.agents.imitation import LATER_KEYS, imitation_loss, optimal_set_loss, regret_loss
from uavbs_marl.envs.families import HELD_OUT_START
from uavbs_marl.envs.rollout import rollout
from uavbs_marl.envs.world import World
from uavbs_marl.evaluate import main as evaluate_main
from uavbs_marl.references.experts import Expert, SingleExpert
from uavbs_marl.references.optimal import optimal_single
from uavbs_marl.validation import ConfigError

QUICK = {"n_envs": 16, "gradient_steps": 40, "batch_size": 128}


def small(agent, episodes=64, **hyper):
    data = tomllib.loads(SMALL)
    data[agent] = {**QUICK, **hyper}
    return experiment.resolve(data, agent=agent, episodes=episodes)


@pytest.mark.parametrize("agent", ["bc", "dagger"])
def test_it_learns_a_small_map_to_its_optimum(agent):
    cfg = small(agent, episodes=64)
    learner = experiment.make_learner(agent, cfg)
    m = learner.train(64)  # 4 rounds of 16 episodes, 40 gradient steps each
    sc = cfg.resolved_scenario()
    r = rollout(sc, learner.policy, expected=True)
    assert r.mean_sum_rate[0] == pytest.approx(optimal_single(sc, stays=False).value, rel=1e-12)
    assert m["loss"][-1] < m["loss"][0] and learner.accuracy > 0.9
    if agent == "dagger":  # beta halves each round: the learner flies more and more of the moves
        assert m["epsilon"][::16].tolist() == [1.0, 0.5, 0.25, 0.125]
    else:
        assert (m["epsilon"] == 1.0).all()


@pytest.mark.parametrize("agent", ["bc", "dagger"])
def test_a_stopped_run_resumes_to_the_same_metrics(agent, tmp_path, monkeypatch):
    monkeypatch.setitem(registry.LEARNERS, agent, dataclasses.replace(registry.LEARNERS[agent], chunk=16))
    cfg = small(agent, episodes=48, gradient_steps=10)
    part = stopped_and_resumed(cfg, tmp_path, monkeypatch, stop_at=16)
    assert evaluate_main([str(part), "--episodes", "4"]) == 0


def test_dagger_over_a_family_reads_maps_and_labels_training_maps_only():
    cfg = experiment.resolve("configs/family_uniform_n1.toml", agent="dagger", episodes=8)
    cfg = experiment.resolve({**cfg.to_dict(), "dagger": {"n_envs": 4, "gradient_steps": 2, "batch_size": 32},
                              "env": {**cfg.to_dict()["env"], "map_pool": 4, "map_refresh": 2}})
    learner = experiment.make_learner("dagger", cfg)
    assert isinstance(learner.actor[0], MapEncoder)
    seen = set()
    for _ in range(2):
        learner.train(4)
        seen |= set(learner.pool.seeds)
    seeds = learner.aggregate.seeds()
    assert len(seeds) == 2 * 4 * cfg.scenario.flight_time
    assert (seeds < HELD_OUT_START).all() and set(seeds.tolist()) <= seen and len(set(seeds.tolist())) > 1
    assert not set(seeds.tolist()) & set(cfg.family.held_out_seeds())


def test_the_optimal_set_loss_credits_any_tied_move():
    logp = torch.log(torch.tensor([[0.5, 0.3, 0.2, 0.0]]))
    both = torch.tensor([[True, True, False, False]])
    assert float(optimal_set_loss(logp, both)) == pytest.approx(-np.log(0.8))
    assert float(optimal_set_loss(logp, torch.tensor([[False, False, True, False]]))) == pytest.approx(-np.log(0.2))


def test_without_an_expert_it_flies_and_loads_but_refuses_to_train():
    cfg = small("bc")
    learner = registry.make_learner("bc", cfg)  # as the evaluator builds it: no expert
    assert rollout(cfg.resolved_scenario(), learner.policy).landed.all()
    with pytest.raises(RuntimeError, match="bc learns from the expert"):
        learner.train(16)


def test_a_checkpoint_of_the_other_learner_or_settings_is_refused():
    bc = experiment.make_learner("bc", small("bc"))
    dagger = experiment.make_learner("dagger", small("dagger"))
    with pytest.raises(ValueError, match="learner"):
        bc.load_state_dict(dagger.state_dict())
    wider = experiment.make_learner("bc", small("bc", hidden=32))
    with pytest.raises(ValueError, match="cfg"):
        wider.load_state_dict(bc.state_dict())


@pytest.mark.parametrize("table, value, field", [
    ({"perturb": 1.5}, 1.5, "bc.perturb"), ({"aggregate_size": 0}, 0, "bc.aggregate_size"),
    ({"activation": "gelu"}, "gelu", "bc.activation"), ({"rate_sharpen": 0.5}, 0.5, "bc.rate_sharpen"),
    ({"regret_weight": -1.0}, -1.0, "bc.regret_weight")])
def test_bad_settings_are_named(table, value, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        small("bc", **table)


def test_the_regret_loss_and_the_tolerance_by_hand():
    logp = torch.log(torch.tensor([[0.5, 0.3, 0.2, 0.0]]))
    regret = torch.tensor([[0.0, 0.004, 2.0, float("inf")]])  # the last move masked: probability 0, counted 0
    assert float(regret_loss(logp, regret)) == pytest.approx(0.3 * 0.004 + 0.2 * 2.0)
    exact = torch.tensor([[True, False, False, False]])
    assert float(imitation_loss(logp, exact, regret, 1.0, 0.0, 0.0)) == pytest.approx(-np.log(0.5))
    # a tolerance of 0.01 takes the near-tie into the set: -log(0.8), plus half the regret loss
    assert float(imitation_loss(logp, exact, regret, 1.0, 0.5, 0.01)) == pytest.approx(-np.log(0.8) + 0.5 * 0.4012)


def test_the_experts_regrets_along_any_flight_sum_to_its_shortfall():
    """Deterministic (expected) rates: the regrets of the moves flown add up to the optimum's value less the
    flight's (the performance difference lemma), here in steps of the optimum's mean reward."""
    sc = experiment.resolve(tomllib.loads(SMALL)).resolved_scenario()
    T, best = sc.flight_time, optimal_single(sc, stays=False).value
    world = World(sc.expected, 8)
    world.reset(seed=0)
    rng = np.random.default_rng(5)
    expert, total, rate = SingleExpert(), np.zeros(8), np.zeros(8)
    for _ in range(T):
        actions, sets, regret = expert.labels(world, regrets=True)
        mask = world.action_masks().astype(bool)
        assert (regret[sets] == 0).all() and (regret[~sets & mask] > 0).all() and np.isinf(regret[~mask]).all()
        moves = (rng.random((8, 1, 4)) * mask).argmax(-1)  # random allowed moves
        total += regret[np.arange(8), 0, moves[:, 0]]
        rate += world.step(moves).link_rate.sum(axis=(1, 2))
    assert total == pytest.approx(T * (1 - rate / T / best), rel=1e-6)  # float32 regrets
    assert total.max() > 1  # the random flights lost more than a step of the optimum's mean reward


def test_with_the_regret_term_it_learns_a_small_map_to_its_optimum():
    cfg = small("dagger", episodes=64, set_weight=1.0, regret_weight=1.0, tolerance=0.001)
    learner = experiment.make_learner("dagger", cfg)
    learner.train(64)
    r = rollout(cfg.resolved_scenario(), learner.policy, expected=True)
    assert r.mean_sum_rate[0] == pytest.approx(optimal_single(cfg.resolved_scenario(), stays=False).value, rel=1e-12)
    assert learner.regret < 0.05


def test_rate_sharpen_raises_only_the_rates_channel():
    data = tomllib.loads(SMALL)
    data["env"] = {"observation": "map"}
    data["bc"] = {**QUICK, "rate_sharpen": 3.0}
    learner = experiment.make_learner("bc", experiment.resolve(data, agent="bc"))
    obs = torch.rand(2, 1, learner.obs_dim)
    cells = 6 * 6
    x = learner._features(obs)  # [1, B N, D + 1]: the shared network's input, the one-hot id last
    assert x.shape == (1, 2, learner.obs_dim + 1) and torch.equal(x[0, :, -1], torch.ones(2))
    x, obs = x[0, :, :-1], obs[:, 0]
    torch.testing.assert_close(x[:, 2 * cells:3 * cells], obs[:, 2 * cells:3 * cells] ** 3, rtol=1e-6, atol=0)
    assert torch.equal(x[:, :2 * cells], obs[:, :2 * cells]) and torch.equal(x[:, 3 * cells:], obs[:, 3 * cells:])


def test_a_checkpoint_from_before_the_regrets_still_loads():
    learner = experiment.make_learner("dagger", small("dagger", gradient_steps=2))
    learner.train(16)
    old = learner.state_dict()
    for key in LATER_KEYS:
        del old["signature"]["cfg"][key]
    del old["aggregate"]["regret"], old["regret"]
    fresh = experiment.make_learner("dagger", small("dagger", gradient_steps=2))
    fresh.load_state_dict(old)
    agg = fresh.aggregate
    want = torch.where(agg.optimal[:agg.count], 0.0, 1.0).masked_fill(~agg.mask[:agg.count], float("inf"))
    assert torch.equal(agg.regret[:agg.count], want)
    changed = experiment.make_learner("dagger", small("dagger", gradient_steps=2, regret_weight=1.0))
    with pytest.raises(ValueError, match="cfg"):  # a checkpoint of the old loss is not one of the regret loss
        changed.load_state_dict(old)


def test_no_loss_is_refused():
    with pytest.raises(ConfigError, match=r"dagger\.set_weight"):
        experiment.make_learner("dagger", small("dagger", set_weight=0.0))


def test_the_pooled_labels_equal_the_map_by_map_ones():
    """SingleExpert.labels stacks a pool's tables (one pass a step): the same sets, greedy moves and regrets as the
    per-map path, on a pool of a family's maps, along random flights."""
    cfg = experiment.resolve("configs/family_uniform_n1.toml")
    maps = [cfg.family.draw(cfg.template, s) for s in range(4)]
    world = World(maps[0].expected, 12, maps=[m.expected for m in maps])
    world.reset(seed=0)
    world.assign(np.arange(12) % 4)
    pooled, one_by_one = SingleExpert(), SingleExpert()
    rng = np.random.default_rng(0)
    for _ in range(cfg.template.flight_time):
        got = pooled.labels(world, regrets=True)
        want = Expert.labels(one_by_one, world, regrets=True)
        for a, b in zip(got, want):
            assert np.array_equal(a, b)
        mask = world.action_masks().astype(bool)
        world.step((rng.random(mask.shape) * mask).argmax(-1))
