"""BenchMARL's task for uavbs_v0 (uavbs_marl/integrations/benchmarl.py), with the real BenchMARL. Runs in
.venv-benchmarl (`make setup-benchmarl`; tests/conftest.py leaves it out where BenchMARL is missing)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from uavbs_marl import Scenario, report
from uavbs_marl.config import config_from_dict, load_config
from uavbs_marl.envs import uavbs_v0
from uavbs_marl.integrations import benchmarl as bm
from uavbs_marl.validation import dump_toml

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = Scenario.random(6, 6, 3, 1, seed=0).with_n_uavs(2)  # T = 20: fast references and runs


@pytest.fixture(scope="module")
def config_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "small_n2.toml"
    path.write_text(dump_toml({"scenario": SCENARIO.to_dict(), "train": {"seed": 3}}))
    return path


def make_env(seed=0):
    task = bm.UavbsTask.UAVBS_V0.get_task(config=bm.task_config(config_from_dict({"scenario": SCENARIO.to_dict()})))
    return task, task.get_env_fun(1, False, seed, "cpu")()


def test_task_specs_for_two_uavs():
    task, env = make_env()
    assert task.group_map(env) == {"uav": ["uav_0", "uav_1"]}
    assert task.observation_spec(env)["uav", "observation"].shape == (2, 3)
    mask = task.action_mask_spec(env)["uav", "action_mask"]
    assert mask.shape == (2, 4) and mask.dtype == torch.bool
    assert task.state_spec(env)["state"].shape == (5,)
    action = task.action_spec(env)["uav", "action"]
    assert action.shape == (2,) and action.space.n == 4
    assert task.max_steps(env) == SCENARIO.flight_time
    assert not task.supports_continuous_actions() and task.supports_discrete_actions()


def test_masked_random_moves_and_rewards_match_the_unwrapped_env():
    """TorchRL's random moves of the masked spec never take a masked move, and replayed on the plain env with
    the same seed they earn the same rewards, step by step, over a whole episode."""
    _, env = make_env(seed=7)
    td = env.rollout(SCENARIO.flight_time)
    actions = td["uav", "action"].numpy()
    masks = td["uav", "action_mask"].numpy()
    assert masks[np.arange(len(actions))[:, None], np.arange(2)[None], actions].all()
    assert bool(td["next", "terminated"][-1])
    raw = uavbs_v0.parallel_env(scenario=SCENARIO)
    raw.reset(seed=7)
    for t, (a0, a1) in enumerate(actions.tolist()):
        _, rewards, *_ = raw.step({"uav_0": a0, "uav_1": a1})
        np.testing.assert_allclose(td["next", "uav", "reward"][t, :, 0].numpy(), [rewards["uav_0"], rewards["uav_1"]],
                                   rtol=1e-6)
    assert not raw.agents  # the episode ended where TorchRL's did


@pytest.mark.parametrize("algorithm", ["mappo", "qmix"])
def test_a_quick_run_writes_a_run_directory_the_report_reads(algorithm, config_file, tmp_path, capsys):
    out = tmp_path / "runs" / algorithm
    assert bm.main(["--algorithm", algorithm, "--config", str(config_file), "--frames", "400", "--quick", "--out", str(out)]) == 0
    assert load_config(out / "config.toml").scenario.to_dict() == SCENARIO.to_dict()
    hyper = json.loads((out / "hyperparameters.json").read_text())
    assert hyper["experiment_config"]["max_n_frames"] == 400 and hyper["algorithm"] == algorithm
    assert list((out / "benchmarl").rglob("*.csv")), "BenchMARL's csv logs are kept in the run directory"
    rows = report.collect(tmp_path / "runs")
    assert [r["learner"] for r in rows] == [f"benchmarl-{algorithm}"]
    s = rows[0]["summary"]
    assert rows[0]["env_steps"] == s["env_steps"] == 400 and s["episodes"] == 400 // SCENARIO.flight_time
    assert s["finished"] and rows[0]["seed"] == 3 and np.isfinite(s["normalised_score"])
    # the deterministic masked policy never takes a masked move: no boundary hit, no safety override
    assert s["boundary_hits"] == 0 and s["safety_activations"] == 0 and s["landed"]
    assert report.main([str(tmp_path / "runs")]) == 0
    assert f"benchmarl-{algorithm}" in capsys.readouterr().out


def test_bad_input_is_refused_with_a_message(config_file, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        bm.main(["--algorithm", "maddpg", "--config", str(config_file)])  # continuous actions only
    assert exit_info.value.code == 2 and "invalid choice: 'maddpg'" in capsys.readouterr().err
    assert bm.main(["--algorithm", "mappo", "--config", str(tmp_path / "none.toml"), "--out", str(tmp_path / "r")]) == 2
    assert "none.toml" in capsys.readouterr().err and not (tmp_path / "r").exists()
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "notes.txt").write_text("keep")
    assert bm.main(["--algorithm", "mappo", "--config", str(config_file), "--out", str(theirs), "--force"]) == 2
    assert "not a uavbs-marl run directory" in capsys.readouterr().err
    assert (theirs / "notes.txt").read_text() == "keep"


def test_the_study_gives_every_learner_the_same_env_steps():
    runs = bm.study_runs(bm.STUDY_CONFIGS, bm.STUDY_LEARNERS, 3, bm.STUDY_STEPS, ROOT / "configs")
    assert len(runs) == 2 * 7 * 3
    for r in runs:
        assert r.episodes * load_config(ROOT / "configs" / f"{r.config}.toml").scenario.flight_time == bm.STUDY_STEPS


def test_the_example_beats_random_moves_in_quick_mode():
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / "benchmarl_mappo.py"), "--quick"], capture_output=True,
                          text=True, cwd=ROOT, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "learned beats random: True" in proc.stdout, proc.stdout
