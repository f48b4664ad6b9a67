"""Resources are checked before they are spent: what would not fit is refused, fast, with the estimate,
the limit and how to raise it; and the estimates are honest (within a factor of 2 of what is allocated)."""

import time
import tracemalloc

import numpy as np
import pytest

from uavbs_marl import ConfigError, Scenario, resources
from uavbs_marl.config import config_from_dict
from uavbs_marl.resources import ResourceError

RNG = np.random.default_rng(0)


@pytest.fixture(autouse=True)
def default_limits(monkeypatch):
    monkeypatch.delenv(resources.MEMORY_ENV, raising=False)
    monkeypatch.delenv(resources.TIME_ENV, raising=False)


def refused_fast(fn, field, *words):
    t0 = time.perf_counter()
    with pytest.raises(ResourceError) as info:
        fn()
    # generous: the point is that nothing heavy ran (the real work takes minutes); torch's first
    # import may fall inside
    assert time.perf_counter() - t0 < 5.0
    err = info.value
    msg = str(err)
    assert isinstance(err, ConfigError) and err.field == field, msg
    assert "needs an estimated" in msg and "more than the limit of 4.00 GiB" in msg, msg
    assert "UAVBS_MEMORY_LIMIT_GB" in msg, msg
    for w in words:
        assert w in msg, msg
    return err


# ---------------------------------------------------------------------- the reproductions of issue 9
def test_huge_map_refused():
    refused_fast(lambda: config_from_dict({"scenario": {"width": 4096, "height": 4096}}), "scenario",
                 "4096 x 4096 cells", "line-of-sight test")


def test_many_users_and_obstacles_refused():
    users = RNG.uniform(0, 30, (2000, 2))
    obstacles = np.tile([[10.0, 10.0, 11.0, 11.0, 5.0]], (2000, 1))
    refused_fast(lambda: Scenario(width=30, height=30, users=users, obstacles=obstacles), "scenario",
                 "2000 users, 2000 obstacles")
    refused_fast(lambda: Scenario.random(30, 30, n_users=2000, n_obstacles=2000), "scenario")


def test_long_flight_refused(tmp_path):
    from uavbs_marl import train

    cfg = tmp_path / "long.toml"
    cfg.write_text("[scenario]\nflight_time = 1000000\n")
    args = train.parse_args(["--config", str(cfg), "--out", str(tmp_path / "run")])
    refused_fast(lambda: train.resolve_config(args), "scenario.flight_time", "1000000")
    # the CLI: a message, exit 2, and nothing written
    assert train.main(["--config", str(cfg), "--out", str(tmp_path / "run"), "--quiet"]) == 2
    assert not (tmp_path / "run").exists()


def test_huge_evaluation_refused(tmp_path, capsys):
    from uavbs_marl import evaluate

    config_from_dict({}).save(tmp_path / "config.toml")  # the refusal comes before any checkpoint is read
    assert evaluate.main([str(tmp_path), "--episodes", "16000000"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --episodes = 16000000: evaluating 16,000,000 episodes"), err
    assert "use at most" in err and "UAVBS_MEMORY_LIMIT_GB" in err
    refused_fast(lambda: resources.check_evaluation(config_from_dict({}), 1_000_000_000), "--episodes")
    fit = resources.max_evaluation_episodes(config_from_dict({}))
    assert 100_000 < fit < 16_000_000
    resources.check_evaluation(config_from_dict({}), fit)  # exactly what is said to fit, fits
    with pytest.raises(ResourceError):
        resources.check_evaluation(config_from_dict({}), fit + 1)


def test_wide_dqn_fits_or_is_refused_by_the_limit(monkeypatch):
    cfg = config_from_dict({"train": {"agent": "dqn"}, "dqn": {"n_envs": 65536, "hidden": 4096}})
    est = resources.check_experiment(cfg)  # about 3.4 GiB: it fits the default limit, so it must run
    assert 2.5 * 2**30 < est.peak < 4 * 2**30
    monkeypatch.setenv(resources.MEMORY_ENV, "2")
    with pytest.raises(ResourceError) as info:
        resources.check_experiment(cfg)
    assert info.value.field == "dqn.n_envs" and "limit of 2.00 GiB" in str(info.value)


def test_env_faces_are_protected(tmp_path):
    from uavbs_marl.envs import gym_env, uavbs_v0
    from uavbs_marl.envs.world import World

    path = tmp_path / "huge.toml"
    path.write_text("[scenario]\nwidth = 4096\nheight = 4096\n")
    refused_fast(lambda: uavbs_v0.parallel_env(scenario=str(path)), "scenario")
    refused_fast(lambda: gym_env.UAVBSEnv(scenario=str(path)) if hasattr(gym_env, "UAVBSEnv") else
                 Scenario.load(path), "scenario")
    many = Scenario.random(15, 15, n_users=2000, n_obstacles=0)
    with pytest.raises(ResourceError) as info:
        World(many, n_envs=1 << 20)  # link rates [B, N, K] alone: 16 GiB
    assert info.value.field == "n_envs"


# ---------------------------------------------------------------------- the limits
def test_limit_setting(monkeypatch):
    assert resources.memory_limit() == 4 * 2**30
    monkeypatch.setenv(resources.MEMORY_ENV, "0.5")
    assert resources.memory_limit() == 2**29
    monkeypatch.setenv(resources.MEMORY_ENV, "12")
    resources.check_scenario_size(4096, 4096, 2, 1, 1)  # 5.4 GiB: allowed under a raised limit
    for bad in ("lots", "0", "-3", "nan"):
        monkeypatch.setenv(resources.MEMORY_ENV, bad)
        with pytest.raises(ConfigError, match="UAVBS_MEMORY_LIMIT_GB = .*must be a positive number"):
            resources.memory_limit()


def test_setup_time_guard(monkeypatch):
    """The reference optimum is computed before training and cannot be stopped: its time is bounded too.
    (30 x 30 with two UAVs: the exact joint optimum is a programme over 810,000 cell pairs x T.)"""
    cfg = config_from_dict({"scenario": {"width": 30, "height": 30, "flight_time": 116, "landing": [[0, 0], [1, 0]]}})
    est = resources.check_experiment(cfg)
    assert 1 < sum(est.seconds.values()) < 60
    monkeypatch.setenv(resources.TIME_ENV, "1")
    with pytest.raises(ResourceError) as info:
        resources.check_experiment(cfg)
    msg = str(info.value)
    assert info.value.field == "scenario" and "joint optimum" in msg and "UAVBS_SETUP_LIMIT_S" in msg, msg


def test_paper_configs_are_small():
    from pathlib import Path

    from uavbs_marl.config import load_config

    for path in sorted((Path(__file__).parents[1] / "configs").glob("*_n*.toml")):  # sweep.toml: the sweep's plan
        est = resources.check_experiment(load_config(path))
        # a family's map-reading learner keeps its rollout's map observations (a centred 39 x 39 window of six
        # channels is 9,127 floats per UAV and step): under 2 GiB, a laptop's share; the rest under 200 MiB
        limit = 2 * 2**30 if path.name.startswith("family_") else 200 * 2**20
        assert est.peak < limit, path


def test_every_learner_that_reads_maps_fits_on_every_shipped_family():
    """`--agent ippo`, `mappo`, `dqn`, `bc` or `dagger` on a family config is not refused for memory: each has its own section
    where its default would not fit (MAPPO keeps the global map of every step besides the UAVs' own)."""
    from pathlib import Path

    from uavbs_marl import experiment
    from uavbs_marl.agents import registry

    readers = [name for name in registry.names() if registry.get(name).maps]
    assert {"ippo", "mappo", "dqn"} <= set(readers)
    for path in sorted((Path(__file__).parents[1] / "configs").glob("family_*.toml")):
        for agent in readers:
            est = resources.experiment_estimate(experiment.resolve(path, agent=agent))  # refused: ResourceError
            assert est.peak < 2 * 2**30, (path.name, agent)


# ---------------------------------------------------------------------- the estimates are honest
def traced_peak(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def close(estimate, actual, factor=2.0):
    assert actual / factor <= estimate <= actual * factor, (estimate, actual)


@pytest.mark.parametrize("w, h, k, m, n", [(40, 30, 8, 6, 2), (60, 60, 3, 20, 1), (25, 20, 60, 2, 3)])
def test_scenario_estimate(w, h, k, m, n):
    rng = np.random.default_rng(w)
    x0 = rng.integers(1, w - 3, m)
    y0 = rng.integers(1, h - 3, m)
    obstacles = np.stack([x0, y0, x0 + 2, y0 + 2, np.full(m, 10.0)], axis=1).astype(float)
    users = rng.uniform(0, [w, h], (4 * k, 2))
    inside = ((users[:, None, 0] > x0) & (users[:, None, 0] < x0 + 2)
              & (users[:, None, 1] > y0) & (users[:, None, 1] < y0 + 2)).any(axis=1)
    users = users[~inside][:k]  # users stand outside the obstacles
    assert len(users) == k
    landing = [[i, 0] for i in range(n)]

    def build():
        sc = Scenario(width=w, height=h, users=users, obstacles=obstacles, landing=landing)
        sc.gain_map, sc._expected_rate, sc.distance_home  # everything a World needs

    close(resources.scenario_estimate(w, h, k, m, n).peak, traced_peak(build))


def test_learner_estimates():
    from uavbs_marl.agents.dqn import DQNConfig, DQNLearner
    from uavbs_marl.agents.tabular import TabularConfig, TabularLearner

    sc = Scenario.random(12, 10, n_users=3, n_obstacles=2, n_uavs=2, flight_time=30)
    tab = TabularLearner(sc, TabularConfig(episodes=100))
    assert resources.tabular_bytes(sc, TabularConfig())["Q-tables [N, W, H, T, 4]"] == tab.q.nbytes
    cfg = DQNConfig(episodes=40, n_envs=20, replay_size=3000, hidden=64, learning_starts=100)
    dqn = DQNLearner(sc, cfg, observe_others=True)
    dqn.train(40)  # Adam's moments exist after the first step
    parts = resources.dqn_bytes(sc, cfg, observe_others=True)
    replay = sum(t.nbytes for t in dqn.core.memory.data.values())
    close(parts["DQN replay memory"], replay, 1.05)
    params = sum(p.nbytes for p in dqn.core.q.parameters())
    adam = sum(v.nbytes for st in dqn.core.optimizer.state.values() for v in st.values() if hasattr(v, "nbytes"))
    nets = 2 * params + adam + sum(p.nbytes for p in dqn.core.q_target.parameters())  # online, its gradient, target
    close(parts["DQN networks, target, gradients and Adam moments"], nets, 1.1)


def test_rollout_and_reference_estimates():
    from uavbs_marl.envs.rollout import random_policy, rollout
    from uavbs_marl.references.bracket import certify

    for n_uavs, T in ((1, 200), (2, 24), (3, 60)):
        sc = Scenario.random(14, 12, n_users=4, n_obstacles=2, n_uavs=n_uavs, flight_time=T)
        sc.gain_map, sc._expected_rate  # computed before: not part of the reference
        peak = traced_peak(lambda: certify(sc, cache=False))
        est = sum(resources.reference_estimate(sc).phases["reference"].values())
        close(est, peak)
        peak = traced_peak(lambda: rollout(sc, random_policy(0), 2000, 0, expected=False))
        close(resources.rollout_bytes(2000, n_uavs, sc.n_users, T), peak)


# ---------------------------------------------------------------------- issue 22: what costs the most
def moving_config(width, height, n_users, T, speed, **extra):
    rng = np.random.default_rng(n_users)
    users = rng.uniform(1, [width - 1, height - 1], (n_users, 2)).round(2).tolist()
    routes = [[rng.uniform(1, [width - 1, height - 1]).round(2).tolist()] for _ in range(n_users)]
    return config_from_dict({"scenario": {"width": width, "height": height, "flight_time": T, "users": users,
                                          "routes": routes, "user_speed": speed, "route_end": "bounce",
                                          "obstacles": [], "landing": [[0, 0]]}, **extra})


def test_moving_users_per_step_maps_are_estimated_and_refused():
    """The issue's case: 30 x 30, 20 users, T = 20,000, a slow speed: 5.36 GiB of per-step maps and about an
    hour of per-position line of sight, estimated at 0.60 GiB and 2.7 s before."""
    cfg = moving_config(30, 30, 20, 20_000, 0.01)
    t0 = time.perf_counter()
    est = resources.experiment_estimate(cfg)
    assert time.perf_counter() - t0 < 5.0
    assert est.kept[resources.MOVING_MAPS] == 16 * 20_000 * 20 * 900  # 5.36 GiB
    assert sum(est.seconds.values()) > 600
    err = refused_fast(lambda: resources.check_experiment(cfg), "scenario.user_speed", "moving users")
    assert "[T, K, W, H]" in str(err)
    cfg = moving_config(30, 30, 8, 20_000, 0.01)  # 2.1 GiB: the memory fits, 160,000 positions' time does not
    with pytest.raises(ResourceError, match="moving users' line of sight") as info:
        resources.check_experiment(cfg)
    assert info.value.field == "scenario.user_speed" and "UAVBS_SETUP_LIMIT_S" in str(info.value)


def test_moving_users_estimate_is_honest():
    moving_config(8, 8, 1, 6, 0.3).scenario._step_maps  # the first maps' imports and caches are not the maps'
    cfg = moving_config(12, 10, 3, 40, 0.3)
    sc = cfg.scenario
    est = resources.moving_estimate(sc)
    assert est.kept and resources.distinct_positions(sc) == 3 * 40
    actual = traced_peak(lambda: sc._step_maps)
    close(sum(est.kept.values()) + sum(max(est.phases.values(), key=lambda p: sum(p.values())).values()), actual)
    static = config_from_dict({}).scenario
    assert resources.moving_estimate(static).peak == 0 and resources.distinct_positions(static) == 0


def test_qmix_mixer_is_estimated_and_refused(monkeypatch):
    import torch

    from uavbs_marl.agents.value_decomposition import QMIXConfig, QMixer

    for n, e, h in ((3, 32, 64), (8, 16, 0)):
        mixer = QMixer(n, 2 * n + 1, e, h, torch.Generator().manual_seed(0))
        params = sum(p.numel() for p in mixer.parameters())
        part = resources.qmix_mixer_bytes(n, QMIXConfig(mixing_embed=e, hypernet_hidden=h))
        assert part["QMIX mixer and hypernetworks, target, gradients and Adam moments"] == 20 * params
    from pathlib import Path

    from uavbs_marl.config import load_config

    cfg = load_config(Path(__file__).parents[1] / "configs" / "fleet_n8.toml").to_dict()
    cfg["train"]["agent"] = "qmix"
    cfg["qmix"] = {**cfg.get("qmix", {}), "mixing_embed": 4096, "hypernet_hidden": 4096}
    est = resources.experiment_estimate(config_from_dict(cfg))  # the issue measured 3.58 GB of RSS (0.3 of it torch)
    assert 2.5 * 2**30 < est.peak < 7 * 2**30, est.peak / 2**30
    monkeypatch.setenv(resources.MEMORY_ENV, "2")
    with pytest.raises(ResourceError, match="QMIX mixer and hypernetworks") as info:
        resources.check_experiment(config_from_dict(cfg))
    assert info.value.field == "qmix.hypernet_hidden"
