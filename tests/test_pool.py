"""Many maps in one world (issue 21): the pool flies each map exactly as a world of that map alone, the training
pool never draws a held-out map and resumes exactly, a PPO over a family resumes bit for bit, and
`python -m uavbs_marl.generalise` scores a family run on its training and held-out maps."""

import json
import shutil

import numpy as np
import pytest
import torch

from uavbs_marl import (
    ConfigError,
    docs,  # noqa: E402  (imported before a test patches what its programs import)
)
from uavbs_marl.config import config_from_dict, load_config
from uavbs_marl.envs.families import HELD_OUT_START
from uavbs_marl.envs.pool import MapPool
from uavbs_marl.envs.world import World
from uavbs_marl.experiment import resolve

# a small family: 7 x 7 cells, T = 14, 1 to 3 users and up to 2 boxes; one UAV
TINY = {
    "scenario": {"name": "tiny", "width": 7, "height": 7, "flight_time": 14, "landing": [[0, 0]],
                 "family": {"kind": "uniform", "users": [1, 3], "obstacles": [0, 2], "obstacle_side": [1, 2],
                            "held_out": 6}},
    "env": {"observation": "map", "map_pool": 8, "map_refresh": 2},
    "train": {"agent": "ippo"},
    "ippo": {"n_envs": 16, "episodes": 64, "hidden": 16, "epochs": 1, "minibatches": 2},
}


def tiny(**changes):
    data = json.loads(json.dumps(TINY))
    for section, values in changes.items():
        data.setdefault(section, {}).update(values)
    return config_from_dict(data)


def family_maps(cfg, seeds):
    return [cfg.family.draw(cfg.template, s) for s in seeds]


@pytest.mark.parametrize("sharing", ["team", "own", "difference"])
def test_a_pool_flies_every_map_as_a_world_of_that_map_alone(sharing):
    cfg = tiny(scenario={"landing": [[0, 0], [6, 0]], "fading": True})  # two UAVs, Rayleigh fading drawn
    maps = family_maps(cfg, [0, 1, 3])  # 3, 1 and 2 users
    assert len({m.n_users for m in maps}) > 1  # the pool pads the users of the smaller maps
    B, steps = 6, cfg.template.flight_time
    pool = World(maps[0], B, "max_snr", sharing, maps=maps, n_users=cfg.family.max_users)
    pool.reset(seed=11)
    pool.assign(np.arange(B) % 3)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 4, size=(steps, B, 2))
    got = {"reward": [], "rate": [], "served": [], "runner_up": [], "mask": [], "obs": []}
    for t in range(steps):
        got["mask"].append(pool.action_masks().copy())
        got["obs"].append(pool.observations(view="map"))
        out = pool.step(actions[t])
        got["reward"].append(out.reward.copy())
        got["rate"].append(out.link_rate.copy())
        got["served"].append(out.served.copy())
        got["runner_up"].append(out.runner_up.copy())
    for b in range(B):
        m = maps[b % 3]
        alone = World(m, 1, "max_snr", sharing)
        alone.seed(11, stream=b)  # member b of a batch seeded 11
        alone.reset()
        for t in range(steps):
            np.testing.assert_array_equal(alone.action_masks()[0], got["mask"][t][b])
            np.testing.assert_array_equal(alone.observations(view="map")[0], got["obs"][t][b])
            out = alone.step(actions[t, b:b + 1])
            np.testing.assert_array_equal(out.reward[0], got["reward"][t][b])
            K = m.n_users
            np.testing.assert_array_equal(out.link_rate[0], got["rate"][t][b][:, :K])
            np.testing.assert_array_equal(out.served[0], got["served"][t][b][:K])
            np.testing.assert_array_equal(out.runner_up[0], got["runner_up"][t][b][:K])
            assert (got["rate"][t][b][:, K:] == 0).all() and (got["served"][t][b][K:] == -1).all()
            assert (got["runner_up"][t][b][K:] == -1).all()


def test_a_refreshed_pool_flies_its_new_maps_exactly_too():
    cfg = tiny()
    first, second = family_maps(cfg, [0, 1]), family_maps(cfg, [7, 8])
    world = World(first[0], 2, maps=first, n_users=3)
    world.set_maps(second)
    world.reset(seed=3)
    world.assign(np.array([1, 0]))
    alone = World(second[1], 1)
    alone.seed(3, stream=0)
    alone.reset()
    for t in range(cfg.template.flight_time):
        a = np.array([[t % 4], [(t + 1) % 4]])
        np.testing.assert_array_equal(world.step(a).reward[0], alone.step(a[:1]).reward[0])


def test_a_pool_refuses_maps_of_another_grid_or_more_users_than_it_holds():
    cfg = tiny()
    maps = family_maps(cfg, [0, 1])
    other = maps[1].replace(flight_time=16)
    with pytest.raises(ValueError, match="flight_time"):
        World(maps[0], 1, maps=[maps[0], other])
    world = World(maps[1], 2, maps=maps[1:], n_users=maps[1].n_users)  # map 1 has one user, map 0 three
    many = maps[0]
    with pytest.raises(ValueError, match="n_users"):
        world.set_maps([many])
    with pytest.raises(ValueError, match="map indices"):
        world.assign(np.array([0, 1]))


def test_the_training_pool_is_deterministic_never_held_out_and_resumes_exactly():
    cfg = tiny()
    world = World(cfg.scenario, 4, maps=[cfg.scenario], n_users=3)

    def draws(pool, resets):
        seen = []
        for _ in range(resets):
            pool.reset(world)
            seen.append((list(pool.seeds), world.state.map.tolist()))
        return seen

    a, b = MapPool(cfg.family, cfg.template, 8, 2, seed=5), MapPool(cfg.family, cfg.template, 8, 2, seed=5)
    assert draws(a, 3) == draws(b, 3)
    assert all(s < HELD_OUT_START for s in a.seeds)
    saved = json.loads(json.dumps(a.state_dict()))  # what a checkpoint holds, through a round trip
    later = draws(a, 3)
    c = MapPool(cfg.family, cfg.template, 8, 2, seed=99)
    c.load_state_dict(saved, world)
    assert draws(c, 3) == later
    # a split no larger than the pool: all its maps, never refreshed
    whole = MapPool(tiny(scenario={"family": {**TINY["scenario"]["family"], "train_maps": 5}}).family,
                    cfg.template, 8, 2, seed=0)
    assert whole.seeds == [0, 1, 2, 3, 4] and whole.refresh == 0


@pytest.mark.parametrize("kind", ["tabular", "vdn", "qmix"])
def test_learners_that_do_not_read_maps_are_refused_a_family(kind):
    with pytest.raises(ConfigError) as err:
        resolve(tiny(train={"agent": kind}))
    assert err.value.field == "train.agent" and "dqn, ippo, mappo" in str(err.value)
    with pytest.raises(ConfigError) as err:
        resolve(tiny(env={"observation": "position"}))
    assert err.value.field == "env.observation"


@pytest.mark.parametrize("kind", ["ippo", "mappo", "dqn"])
def test_a_map_reader_over_a_family_resumes_bit_for_bit(kind):
    from uavbs_marl.agents.registry import make_learner

    small = {"dqn": {"n_envs": 8, "episodes": 64, "replay_size": 2000, "learning_starts": 50, "hidden": 16}}
    cfg = resolve(tiny(train={"agent": kind}, **small), agent=kind)
    whole = make_learner(kind, cfg)
    straight = [whole.train(16) for _ in range(3)]
    first = make_learner(kind, cfg)
    part = [first.train(16)]
    state = first.state_dict()
    again = make_learner(kind, cfg)  # a fresh learner: its pool starts elsewhere until the checkpoint loads
    again.load_state_dict(state)
    part += [again.train(16) for _ in range(2)]
    for x, y in zip(straight, part):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])
    pools = [getattr(learner, "pool", None) or learner.core.pool for learner in (whole, again)]
    assert pools[0].seeds == pools[1].seeds and all(s < HELD_OUT_START for s in pools[0].seeds)
    nets = [getattr(learner, "actor", None) or learner.core.q for learner in (whole, again)]
    for p, q in zip(nets[0].parameters(), nets[1].parameters()):
        assert torch.equal(p, q)


def test_generalise_scores_a_family_run_on_both_splits(tmp_path, monkeypatch):
    from uavbs_marl import generalise
    from uavbs_marl.experiment import run as train_run

    monkeypatch.setenv("UAVBS_REFERENCE_CACHE", str(tmp_path / "refs"))
    run = tmp_path / "run"
    assert train_run(resolve(tiny(train={"figures": False})), run, quiet=True)
    assert generalise.main([str(run), "--maps", "4"]) == 0
    report = json.loads((run / "generalisation.json").read_text())
    ippo = report["policies"]["ippo"]
    for split in ("train", "held_out"):
        assert ippo[split]["maps"] == 4 and ippo[split]["worst"] <= ippo[split]["mean"] <= 1.0 + 1e-9
        assert ippo[split]["landed"] == 1.0  # the safety controller brings the UAV home on every map
    assert report["splits"]["held_out"]["seeds"] == [HELD_OUT_START, HELD_OUT_START + 3]
    assert ippo["gap"] == pytest.approx(ippo["train"]["mean"] - ippo["held_out"]["mean"])
    assert (run / "generalisation_worst.png").stat().st_size > 1000  # the worst maps, drawn
    # each map's bracket is cached (and checked when it is read): a second scoring writes no entry and scores the same
    entries = {p: p.read_bytes() for p in (tmp_path / "refs").glob("*.json")}
    assert len(entries) >= 8  # the 4 + 4 maps'
    assert generalise.main([str(run), "--maps", "4"]) == 0
    assert {p: p.read_bytes() for p in (tmp_path / "refs").glob("*.json")} == entries
    again = json.loads((run / "generalisation.json").read_text())
    assert again["policies"]["ippo"]["held_out"] == ippo["held_out"] and again["splits"] == report["splits"]
    # the docs' table and curve read it (the figure into the test's folder, not docs/)
    from uavbs_marl.reporting import sections
    from uavbs_marl.reporting.sections import Context, Source

    one = [Source(tmp_path, seeds=1)]  # a study of one seed: its plan says so
    table = docs.generalisation(one, Context(figures_dir=tmp_path))
    row = next(line for line in table.splitlines() if line.startswith("| tiny |"))
    assert f"| {ippo['held_out']['mean']:.3f} |" in row and "| unlimited |" in row
    assert (tmp_path / "generalisation_curve.png").stat().st_size > 1000
    # a second study's run of the family with another setting is its own row, labelled by what differs, never
    # averaged into the first (its score made different to tell the rows apart)
    other = tmp_path / "other"
    shutil.copytree(run, other)
    text = (other / "config.toml").read_text()
    at = text.index("entropy_start", text.index("[ippo]\n"))
    line = text[at:text.index("\n", at)]
    (other / "config.toml").write_text(text[:at] + "entropy_start = 0.2" + text[at + len(line):])
    scored = json.loads((other / "generalisation.json").read_text())
    scored["policies"]["ippo"]["held_out"]["mean"] = -0.5
    (other / "generalisation.json").write_text(json.dumps(scored))
    rows = [line for line in docs.generalisation(one, Context(figures_dir=tmp_path)).splitlines()
            if line.startswith("| tiny |")]
    default = load_config(run / "config.toml").ippo.entropy_start
    assert len(rows) == 2 and f"| ippo (map), entropy_start {default} |" in "\n".join(rows)
    assert any("entropy_start 0.2" in r and "| -0.500 |" in r for r in rows)
    assert any(f"| {ippo['held_out']['mean']:.3f} |" in r and f"entropy_start {default}" in r for r in rows)
    # the README's headline keeps the runs of the shipped config's setting (here made the second run's)
    second = docs.learner_setting(load_config(other / "config.toml"), "ippo")
    monkeypatch.setattr(sections, "_shipped_setting", lambda root, family, kind: second)
    headline = [line for line in docs.generalisation_headline(one, Context(figures_dir=tmp_path)).splitlines()
                if line.startswith("| tiny |")]
    assert len(headline) == 1 and headline[0].startswith("| tiny | ippo | 1 |") and "| -0.500 |" in headline[0]
    # the worst held-out maps are kept in the report, the worst first, so that an archive (no checkpoint, no
    # figure) draws them again: here the docs' figure of a family with a goal
    worst = ippo["worst_maps"]
    assert [m["score"] for m in worst] == sorted(m["score"] for m in worst) and worst[0]["score"] == ippo["held_out"]["worst"]
    assert all(m["seed"] >= HELD_OUT_START and m["optimum"] > 0 for m in worst)
    from uavbs_marl import archive

    kept = tmp_path / "kept"
    assert archive.main([str(run), str(kept / "run")]) == 0
    assert not list(kept.rglob("*.png")) and not list(kept.rglob("*.pt"))
    monkeypatch.setitem(docs.GOALS, "tiny", (0.9, None))
    (tmp_path / "figures").mkdir()
    section = docs.generalisation([Source(kept, seeds=1)], Context(figures_dir=tmp_path / "figures"))
    assert "generalisation_worst_tiny.png" in section
    assert (tmp_path / "figures" / "generalisation_worst_tiny.png").stat().st_size > 1000


def test_generalise_refuses_a_run_of_one_map(tmp_path, capsys):
    from uavbs_marl import generalise
    from uavbs_marl.experiment import run as train_run

    run = tmp_path / "one"
    one = config_from_dict({"scenario": {"width": 5, "height": 5, "flight_time": 8, "users": [[2.5, 2.5]], "obstacles": [],
                                         "landing": [[0, 0]]},
                            "train": {"agent": "ippo", "figures": False}, "ippo": {"n_envs": 8, "episodes": 8}})
    assert train_run(resolve(one), run, quiet=True)
    assert generalise.main([str(run)]) == 2
    assert "one map" in capsys.readouterr().err


def test_the_pettingzoo_env_over_a_family_passes_its_tests_and_flies_the_worlds_maps():
    from helpers import run_checked
    from pettingzoo.test import parallel_api_test

    from uavbs_marl.envs import uavbs_v0

    cfg = tiny(scenario={"landing": [[0, 0], [6, 0]]})
    env = uavbs_v0.parallel_env(family=cfg, observation="map")
    run_checked(parallel_api_test, env, num_cycles=30)
    # the same seed, the same map; the spaces and the info shapes are the family's, whatever the map's K
    env.reset(seed=4)
    first = env.scenario
    _, infos = env.reset(seed=4)
    assert env.scenario == first and infos["uav_0"]["rates"].shape == (cfg.family.max_users,)
    # a chosen map (a held-out one) flies as that map in a World of its own, step by step
    seed = HELD_OUT_START + 2
    _, _ = env.reset(seed=9, options={"map": seed})
    m = cfg.family.draw(cfg.template, seed)
    assert env.scenario == m
    alone = World(m, 1)
    alone.reset(seed=9)
    for t in range(cfg.template.flight_time):
        a = {"uav_0": t % 4, "uav_1": (t * 3) % 4}
        _, rewards, _, _, infos = env.step(a)
        out = alone.step(np.array([[a["uav_0"], a["uav_1"]]]))
        assert [rewards["uav_0"], rewards["uav_1"]] == out.reward[0].tolist()
        served = infos["uav_0"]["served_users"]
        assert not served[m.n_users:].any()  # users this map does not have are never served
    with pytest.raises(ConfigError) as err:
        uavbs_v0.parallel_env(family=cfg, scenario=cfg.scenario)
    assert err.value.field == "scenario"


def test_train_maps_override_sets_the_split_and_is_refused_for_one_map(tmp_path, capsys):
    from helpers import run_train

    assert resolve(tiny(), train_maps=5).family.train_maps == 5
    out = tmp_path / "x"
    assert run_train("--train-maps", 10, "--agent", "ippo", "--out", out) == 2  # the paper's single map
    err = capsys.readouterr().err
    assert err.startswith("error: --train-maps = 10") and "single map" in err and not out.exists()


def test_a_checkpoint_written_before_the_map_keys_existed_still_loads(tmp_path):
    """A run's [env] table from before env.observation, map_pool and map_refresh: the keys it lacks were their
    defaults then, so its checkpoint still matches; a checkpoint of another observation does not."""
    from uavbs_marl import checkpoint
    from uavbs_marl.experiment import run as train_run

    run = tmp_path / "old"
    cfg = config_from_dict({"scenario": {"width": 5, "height": 5, "flight_time": 8, "users": [[2.5, 2.5]],
                                         "obstacles": [], "landing": [[0, 0]]},
                            "train": {"agent": "dqn", "figures": False}, "dqn": {"episodes": 20}})
    assert train_run(resolve(cfg), run, quiet=True)
    config = load_toml(run / "config.toml")
    old = {**config, "env": {k: v for k, v in config["env"].items()
                             if k not in ("observation", "map_pool", "map_refresh")}}
    checkpoint.load(run, "dqn", old)
    with pytest.raises(checkpoint.CheckpointError, match=r"\[env\]"):
        checkpoint.load(run, "dqn", {**config, "env": {**config["env"], "observation": "map"}})


def load_toml(path):
    import tomllib

    return tomllib.loads(path.read_text())
