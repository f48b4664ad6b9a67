"""The library layer (`uavbs_marl.experiment`): the one way a run happens, whoever starts it.

A config and overrides resolve once, with errors naming what the caller gave; a run from Python writes the run
directory the CLI writes; the chunk loop of a Tune trial (`LearnerRun`) trains the same numbers as the trainer's
loop; summary.json says what the run is."""

import json

import numpy as np
import pytest
import torch
from helpers import stopped_and_resumed

from uavbs_marl import experiment, train
from uavbs_marl.config import load_config
from uavbs_marl.validation import ConfigError

TINY = {"scenario": {"name": "tiny", "width": 6, "height": 6, "flight_time": 12, "users": [[1.0, 5.0], [5.0, 2.0]],
                     "obstacles": [[2.0, 1.0, 4.0, 3.0, 20.0]], "landing": [[0, 0]], "cell_size": 3.0},
        "dqn": {"n_envs": 8}, "train": {"figures": False}}  # figures: a second of CPU a run, checked in one test


def test_resolve_applies_the_overrides_to_the_resolved_config():
    cfg = experiment.resolve(TINY, agent="tabular", episodes=300, seed=7, n_uavs=2)
    assert (cfg.train.agent, cfg.train.seed, cfg.tabular.episodes, cfg.dqn.episodes) == ("tabular", 7, 300, 300)
    assert cfg.scenario.n_uavs == 2 and cfg.env.n_uavs is None  # the scenario is the world that is flown
    assert experiment.resolve(cfg).to_dict() == cfg.to_dict()  # resolving is idempotent


@pytest.mark.parametrize("override, value, field", [("seed", -1, "seed"), ("episodes", 0, "episodes"),
                                                    ("n_uavs", 0, "n_uavs"), ("agent", "nobody", "agent")])
def test_a_bad_override_is_named_as_the_caller_gave_it(override, value, field):
    with pytest.raises(ConfigError) as err:
        experiment.resolve(TINY, **{override: value})
    assert err.value.field == field and str(value) in str(err.value)
    with pytest.raises(ConfigError) as err:  # a command line names its flags
        experiment.resolve(TINY, names=train.FLAGS, **{override: value})
    assert err.value.field == train.FLAGS[override]


def test_a_bad_file_value_is_named_by_its_field_and_an_unknown_override_refused():
    with pytest.raises(ConfigError) as err:
        experiment.resolve({**TINY, "tabular": {"alpha": 7.0}})
    assert err.value.field == "tabular.alpha"
    with pytest.raises(TypeError, match="unknown overrides.*episodez"):
        experiment.resolve(TINY, episodez=3)


def test_a_run_from_python_writes_what_the_cli_writes(tmp_path):
    cfg = experiment.resolve(TINY, agent="tabular", episodes=400)
    cfg.train.figures = True
    assert experiment.run(cfg, tmp_path / "lib") is True
    args = ["--out", str(tmp_path / "cli"), "--agent", "tabular", "--episodes", "400", "--quiet"]
    (tmp_path / "tiny.toml").write_text((tmp_path / "lib" / "config.toml").read_text())
    assert train.main(["--config", str(tmp_path / "tiny.toml")] + args) == 0
    for name in ("config.toml", "metrics.csv"):
        assert (tmp_path / "lib" / name).read_bytes() == (tmp_path / "cli" / name).read_bytes(), name
    # the checkpoints: the same state (their headers differ in the wall time)
    assert_same_state(*(experiment.restore("tabular", cfg, tmp_path / d)[0].state_dict() for d in ("lib", "cli")))
    lib, cli = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("lib", "cli"))
    for s in (lib, cli):
        s["learners"]["tabular"].pop("wall_time_s")
    assert lib == cli
    assert lib["run"] == {"scenario": "tiny", "n_uavs": 1, "learners": ["tabular"], "variant": "-", "seed": 0,
                          "version": "0.1.0"}
    assert sorted(p.name for p in (tmp_path / "lib").glob("*.png")) == ["fig2_trajectory.png", "fig3_learning_curves.png"]


def test_a_run_with_figures_off_writes_everything_but_the_figures(tmp_path):
    cfg = experiment.resolve({**TINY, "train": {}}, agent="tabular", episodes=400)
    assert cfg.train.figures is True  # the default
    cfg.train.figures = False
    assert experiment.run(cfg, tmp_path / "bare") is True
    names = sorted(p.name for p in (tmp_path / "bare").iterdir())
    assert "summary.json" in names and "tabular.npz" in names and not [n for n in names if n.endswith(".png")]
    assert load_config(tmp_path / "bare" / "config.toml").train.figures is False


def test_the_chunk_loop_of_a_trial_trains_the_trainers_numbers(tmp_path):
    """A Tune trial drives `LearnerRun` chunk by chunk (50 episodes here); the trainer sizes its own chunks.
    Same config, same metrics.csv and checkpoint state, byte for byte."""
    cfg = experiment.resolve(TINY, agent="dqn", episodes=160)
    assert experiment.run(cfg, tmp_path / "whole") is True
    with experiment.start_run_dir(cfg, tmp_path / "chunks") as rd:
        lr = experiment.LearnerRun("dqn", cfg, rd.path, experiment.MetricsFile(rd.path / "metrics.csv"))
        while not lr.finished:
            lr.train(50)
            lr.save()
    assert (tmp_path / "chunks" / "metrics.csv").read_bytes() == (tmp_path / "whole" / "metrics.csv").read_bytes()
    whole, _ = experiment.restore("dqn", cfg, tmp_path / "whole")
    chunked, _ = experiment.restore("dqn", cfg, tmp_path / "chunks")
    assert whole.episode == chunked.episode == 160
    assert_same_state(whole.state_dict(), chunked.state_dict())


def assert_same_state(a, b, where="state"):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            assert_same_state(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_state(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), where
    elif isinstance(a, np.ndarray):
        assert np.array_equal(a, b), where
    else:
        assert a == b, where


def test_resume_of_an_interrupted_run_ends_where_the_whole_run_ends(tmp_path, monkeypatch):
    cfg = experiment.resolve(TINY, agent="tabular", episodes=3000)
    stopped_and_resumed(cfg, tmp_path, monkeypatch, stop_at=experiment.FIRST_CHUNK)  # after the first chunk


def test_the_summarys_reference_is_the_same_whether_a_run_computed_it_or_read_it(tmp_path, monkeypatch):
    """Two runs of one seed that compute the reference side by side (a sweep's on a cold cache) write the same
    summary: the bracket's compute time, the cache's, is not in it."""
    cfg = experiment.resolve(TINY, agent="tabular", episodes=300, n_uavs=2)
    values = []
    for i in range(2):  # computed twice, each time on a cold cache, then read from the cache
        monkeypatch.setenv("UAVBS_REFERENCE_CACHE", str(tmp_path / f"cache{i}"))
        values += [experiment.reference_values(cfg), experiment.reference_values(cfg)]
    assert "seconds" not in values[0]
    assert all(v == values[0] for v in values[1:])
