"""The training-time-against-N benchmark (benchmarks/bench_fleet.py): what it flies, and its table."""

import numpy as np
import pytest

from benchmarks import bench_fleet
from benchmarks.run import fleet_table
from uavbs_marl.config import load_config


@pytest.mark.parametrize("learner, reward", [("tabular", "difference"), ("dqn", "difference"), ("qmix", "team")])
def test_each_n_flies_fleet_n8s_map_with_its_first_landing_cells_and_the_goal_setting(learner, reward):
    fleet = load_config(bench_fleet.CONFIG).scenario
    for n in (1, 4, 8):
        cfg = bench_fleet.experiment(learner, n, seed=2)
        sc = cfg.resolved_scenario()
        assert sc.n_uavs == n and np.array_equal(sc.landing, fleet.landing[:n])
        assert np.array_equal(sc.users, fleet.users) and sc.width == fleet.width == 40
        assert (cfg.env.reward_sharing, cfg.train.seed) == (reward, 2)
        assert getattr(cfg, learner).episodes == (3_200_000 if learner == "tabular" else 6_000)  # a goal run's schedules


def test_a_timing_counts_the_timed_episodes_only():
    r = bench_fleet.time_learner("tabular", 2, episodes=500, repeats=2)
    assert r["n_uavs"] == 2 and r["episodes"] == 500 and len(r["wall_s"]) == 2
    s = r["s_per_1000_episodes"]
    assert s["min"] <= s["median"] <= s["max"] and s["max"] == pytest.approx(max(r["wall_s"]) * 2, rel=1e-3)


def _timing(n, seconds, growth):
    return {"n_uavs": n, "s_per_1000_episodes": {"median": seconds, "min": seconds, "max": seconds, "repeats": 3},
            "growth": growth}


def test_fleet_table_gives_growth_against_the_smallest_n():
    fleet = {"config": "fleet_n8", "n_uavs": [1, 2, 4, 8], "learners": {
        "dqn": [_timing(1, 10.0, 1.0), _timing(2, 20.0, 2.0), _timing(4, 40.0, 4.0), _timing(8, 80.0, 8.0)],
        "vdn": [_timing(2, 10.0, 1.0), _timing(4, 20.0, 2.0), _timing(8, 20.0, 2.0)]}}
    lines = fleet_table(fleet)
    assert lines[2] == "| learner | N = 1 | N = 2 | N = 4 | N = 8 | a in (N / N_0)^a |"
    assert lines[4].startswith("| dqn | 10.00 (10.00 - 10.00), x 1.0 | 20.00 (20.00 - 20.00), x 2.0 |")
    assert lines[4].endswith("| 1.00 |")  # linear in N
    assert lines[5].startswith("| vdn | - | 10.00 ") and lines[5].endswith("| 0.50 |")  # x 2 from N = 2 to 8


def test_the_ppo_table_names_its_machine_and_gives_each_runs_rate_beside_the_limits():
    from benchmarks.run import ppo_table

    run = {"learner": "mappo", "config": "paper_n2", "n_uavs": 2, "n_envs": 512, "env_steps_per_minute": 2.21e6,
           "spread": [2.2e6, 2.24e6], "world_env_steps_per_minute": 140.5e6, "rollout_s": 0.11, "update_s": 0.56,
           "update_lower_bound_s": 0.46,
           "update_profile": {"matrix products": 0.4, "tanh": 0.3, "row gathers": 0.1, "copies": 0.05, "other": 0.15}}
    old = {k: v for k, v in run.items() if k != "update_profile"}  # results written before the profile existed
    lines = ppo_table({"machine": {"cpu": "AMD EPYC", "cores": 2, "date": "2026-12-22 05:35"}, "quick": False,
                       "runs": [run, old]})
    assert "AMD EPYC (2 cores), 2026-12-22 05:35" in lines[0] and "3 calls of 4 rollouts" in lines[0]
    assert lines[-2] == ("| mappo | paper_n2 | 2 | 512 | 2.21 M (2.20 - 2.24) | 140.5 M | 0.11 | 0.56 | 0.46 "
                         "| 40 % / 30 % / 10 % / 5 % / 15 % |")
    assert lines[-1].endswith("| 0.46 | - |")
    # results without any profile: the table of before, no empty column
    lines = ppo_table({"machine": {"cpu": "AMD EPYC", "cores": 2, "date": "2026-12-22 05:35"}, "quick": False,
                       "runs": [old]})
    assert lines[-1] == "| mappo | paper_n2 | 2 | 512 | 2.21 M (2.20 - 2.24) | 140.5 M | 0.11 | 0.56 | 0.46 |"
    assert "profiler" not in lines[0] and lines[2].endswith("| update floor [s] |")


def test_the_update_profile_shares_an_updates_operator_time_out():
    from benchmarks.bench_ppo import OP_KINDS, update_profile
    from uavbs_marl.agents import registry
    from uavbs_marl.experiment import resolve

    cfg = resolve({"scenario": {"width": 5, "height": 5, "flight_time": 8, "users": [[2.5, 2.5]], "obstacles": [],
                                "landing": [[0, 0], [1, 0]]},
                   "mappo": {"n_envs": 16, "episodes": 16, "hidden": 8, "epochs": 1, "minibatches": 2}}, agent="mappo")
    shares = update_profile(registry.make_learner("mappo", cfg))
    assert list(shares) == [*OP_KINDS, "other"] and sum(shares.values()) == pytest.approx(1.0)
    assert shares["matrix products"] > 0 and shares["activations"] > 0 and all(v >= 0 for v in shares.values())
