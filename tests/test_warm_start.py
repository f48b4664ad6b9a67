"""PPO from a warm start (`[ippo] init_from` / `[mappo] init_from`, experiment.warm_start): IPPO and MAPPO start from
a bc run's actor, its critic regressed on that actor's returns; another shape, another learner or no run is refused,
named."""

import tomllib

import numpy as np
import pytest
import torch
from helpers import SMALL

from uavbs_marl import experiment
from uavbs_marl.agents.ppo import gae
from uavbs_marl.envs.rollout import rollout
from uavbs_marl.validation import ConfigError

BC = {"n_envs": 16, "gradient_steps": 40, "batch_size": 128}
PPO = {"n_envs": 16, "init_critic_rollouts": 2}


def config(agent, episodes, extra=None, scenario=None, **hyper):
    data = tomllib.loads(SMALL)
    if scenario:
        data["scenario"].update(scenario)
    data[agent] = hyper
    data.update(extra or {})
    return experiment.resolve(data, agent=agent, episodes=episodes)


@pytest.fixture(scope="module")
def bc_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("warm") / "bc"
    assert experiment.run(config("bc", 64, **BC), out, quiet=True)
    return out


@pytest.mark.parametrize("agent", ["ippo", "mappo"])
def test_the_first_policy_is_the_bc_actor_and_the_critic_learns_its_returns(agent, bc_run):
    bc, _ = experiment.restore("bc", config("bc", 64, **BC), bc_run)
    cold = experiment.make_learner(agent, config(agent, 32, **PPO))
    warm = experiment.make_learner(agent, config(agent, 32, init_from=str(bc_run), **PPO))
    sc = warm.scenario
    for learner in (bc, warm):
        learner.world.reset()
    obs, mask = bc.world.observations(False, "position"), bc.world.action_masks().astype(bool)
    with torch.no_grad():
        bc_probs = bc.log_probs(torch.from_numpy(obs), torch.from_numpy(mask)).exp().numpy()
    assert np.array_equal(warm.action_probs(warm.world), bc_probs)
    flown = [rollout(sc, lr.policy, expected=True).cells for lr in (bc, warm)]
    assert np.array_equal(*flown)
    assert warm.episode == 0 and warm.updates == 0 and warm.value_norm.count > 0 and cold.value_norm.count == 0
    # the regressed critic predicts the warm actor's discounted return at the start better than a fresh one
    buf, _ = warm._collect(None)
    target = gae(buf["reward"], torch.zeros_like(buf["value"]), warm.cfg.gamma, 1.0)
    cold_buf, _ = cold._collect(None)
    assert (buf["value"] - target).abs().mean() < (cold_buf["value"] - target).abs().mean()
    warm.train(16)  # and it fine-tunes
    assert warm.episode == 16


def test_a_warm_run_trains_and_resumes(bc_run, tmp_path):
    cfg = config("ippo", 32, init_from=str(bc_run), **PPO)
    assert experiment.run(cfg, tmp_path / "ippo", quiet=True)
    learner, _ = experiment.restore("ippo", cfg, tmp_path / "ippo")  # its checkpoint, no second warm start
    assert learner.episode == 32


@pytest.mark.parametrize("change, named", [
    ({"scenario": {"width": 7}}, "grid width 6 there, 7 here"),
    ({"scenario": {"landing": [[0, 0], [5, 5]]}}, "UAVs (n_uavs) 1 there, 2 here"),
    ({"hidden": 32}, "ippo.hidden 64 there, 32 here"),
    ({"extra": {"env": {"observation": "map"}}}, "env.observation 'position' there, 'map' here"),
])
def test_an_actor_of_another_shape_is_refused_naming_what_differs(bc_run, change, named):
    change = dict(change)
    cfg = config("ippo", 16, change.pop("extra", None), change.pop("scenario", None),
                 init_from=str(bc_run), **{**PPO, **change})
    with pytest.raises(ConfigError, match="ippo.init_from") as err:
        experiment.make_learner("ippo", cfg)
    assert named in str(err.value)


def test_a_run_of_another_learner_or_no_run_is_refused(tmp_path):
    ippo_run = tmp_path / "ippo"
    assert experiment.run(config("ippo", 16, **PPO), ippo_run, quiet=True)
    with pytest.raises(ConfigError, match="holds no bc or dagger checkpoint.*it holds ippo"):
        experiment.make_learner("mappo", config("mappo", 16, init_from=str(ippo_run), **PPO))
    with pytest.raises(ConfigError, match="is not a run directory"):
        experiment.make_learner("ippo", config("ippo", 16, init_from=str(tmp_path / "nowhere"), **PPO))


def test_a_family_policy_reading_the_map_starts_ppo_too(tmp_path):
    """The map encoder's actor (a family's dagger run) is copied whole: the first policy is DAgger's on every map."""
    fam = experiment.resolve("configs/family_uniform_n1.toml", agent="dagger", episodes=8).to_dict()
    env = {**fam["env"], "map_pool": 4, "map_refresh": 2}
    dagger = experiment.resolve({**fam, "env": env, "dagger": {"n_envs": 4, "gradient_steps": 2, "batch_size": 32}},
                                episodes=8)
    assert experiment.run(dagger, tmp_path / "dagger", quiet=True)
    teacher, _ = experiment.restore("dagger", dagger, tmp_path / "dagger")
    ppo = experiment.resolve({**fam, "env": env, "train": {**fam["train"], "agent": "ippo"},
                              "ippo": {**fam["ippo"], "n_envs": 4, "minibatches": 2, "init_critic_rollouts": 1,
                                       "init_from": str(tmp_path / "dagger")}}, episodes=8)
    warm = experiment.make_learner("ippo", ppo)
    warm.world.reset()
    obs, mask = warm.world.observations(False, "map_centred"), warm.world.action_masks().astype(bool)
    with torch.no_grad():
        want = teacher.log_probs(torch.from_numpy(obs), torch.from_numpy(mask)).exp().numpy()
    assert np.allclose(warm.action_probs(warm.world), want, rtol=0, atol=1e-6)


def test_an_actor_of_sharpened_rates_is_refused(tmp_path):
    """PPO reads the rates as the world gives them: an actor trained on them raised to a power (rate_sharpen)
    would see another input, so it is refused, named."""
    sharp = tmp_path / "sharp"
    assert experiment.run(config("bc", 16, **{**BC, "gradient_steps": 1, "rate_sharpen": 2.0}), sharp, quiet=True)
    cfg = config("ippo", 16, init_from=str(sharp), **PPO)
    with pytest.raises(ConfigError, match="ippo.init_from") as err:
        experiment.make_learner("ippo", cfg)
    assert "rate_sharpen 1" in str(err.value) and "2.0 there" in str(err.value)
