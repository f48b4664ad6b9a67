"""The ecosystem study's plan (`python -m uavbs_marl.integrations.benchmarl study`), without BenchMARL: which runs,
in which chains, at which budgets. Our on-policy learners collect the study's env steps as BenchMARL's on-policy runs
do, and get a second budget: the wall time of BenchMARL's MAPPO run of the same config and seed. (BenchMARL's own
runs are tests/test_benchmarl.py's, in its venv.)"""

import json
from pathlib import Path

from uavbs_marl import plans
from uavbs_marl.config import load_config
from uavbs_marl.integrations import benchmarl as bm

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"


def flight(config: str) -> int:
    return load_config(CONFIGS / f"{config}.toml").scenario.flight_time


def test_each_config_and_seed_chains_the_wall_time_runs_after_benchmarls_mappo_and_their_rate_runs():
    chains = bm.study_chains(bm.STUDY_CONFIGS, bm.STUDY_LEARNERS, 3, bm.STUDY_STEPS, CONFIGS)
    runs = [r for chain in chains for r in chain]
    assert len(runs) == len({r.name for r in runs}) == 2 * 7 * 3 + 2 * 3 * 2 * 2  # + a rate and a wall run each
    long = chains[:6]
    for chain in long:
        rival, rates, walls = chain[0], chain[1:3], chain[3:]
        assert rival.learner == "benchmarl-mappo" and [r.learner for r in rates] == [r.learner for r in walls] == [
            "ippo", "mappo"]
        assert all(r.variant == "study_rate" and r.episodes == 10 * 512 for r in rates)
        assert all(w.variant == "study_wall" and w.episodes == 0 and w.after == (rival.name, rate.name)
                   for w, rate in zip(walls, rates))
        assert {(r.config, r.seed) for r in chain} == {(rival.config, rival.seed)}
    assert all(len(c) == 1 and c[0].variant == "study" for c in chains[6:])


def test_the_equal_steps_runs_collect_as_benchmarls_on_policy_runs_do():
    runs = bm.study_runs(bm.STUDY_CONFIGS, ("ippo", "mappo", "dqn"), 1, bm.STUDY_STEPS, CONFIGS)
    for r in runs:
        T = flight(r.config)
        changes = bm.study_changes(r, CONFIGS)
        if r.learner == "dqn":
            assert changes == {}
            continue
        batch = bm.batch_plan(bm.STUDY_STEPS, "mappo")["on_policy_collected_frames_per_batch"]
        assert batch == 3_000  # 10 iterations of 3,000 frames: BenchMARL's runs of 30,000 env steps
        n_envs = changes[r.learner]["n_envs"]
        assert n_envs * T == batch and r.episodes * T == bm.STUDY_STEPS and r.episodes % n_envs == 0
    # the rate and wall runs are the default setting
    rate = plans.Run("paper_n2", "mappo", "study_rate", 0, 5_120)
    assert bm.study_changes(rate, CONFIGS) == {}


def test_a_wall_time_run_gets_the_episodes_that_fit_in_benchmarls_wall_time(tmp_path):
    """The rival's summary names its learner (a BenchMARL run's record says benchmarl-mappo, not its config's
    train.agent), and the rate run gives the time per episode."""
    chain = bm.study_chains(["paper_n2"], ["benchmarl-mappo", "mappo"], 1, bm.STUDY_STEPS, CONFIGS)[0]
    rival, rate, wall = chain
    for run, learner, seconds, episodes in ((rival, "benchmarl-mappo", 150.0, 600), (rate, "mappo", 3.0, 5_120)):
        (tmp_path / run.name).mkdir()
        summary = {"run": {"learners": [learner]}, "learners": {learner: {"wall_time_s": seconds, "episodes": episodes}}}
        (tmp_path / run.name / "summary.json").write_text(json.dumps(summary))
    assert plans.episodes_in_wall_time(wall, tmp_path) == int(150.0 / (3.0 / 5_120))
