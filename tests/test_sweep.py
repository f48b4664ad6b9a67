"""The sweep's plan and bookkeeping, and the report over run directories."""

import json
from pathlib import Path

import pytest

from uavbs_marl import sweep
from uavbs_marl.config import load_config

CONFIGS = Path(__file__).parent.parent / "configs"


def test_plan_covers_every_variant_once():
    runs = sweep.plan(["paper_n2", "clusters_n2"], seeds=3, mode="default")
    names = [r.name for r in runs]
    assert len(names) == len(set(names))
    # 5 variants for the DQN, 4 for the table (a table over joint positions is out of reach)
    assert len(runs) == 2 * 3 * (5 + 4)
    assert not any(r.learner == "tabular" and r.variant == "observe_others" for r in runs)


@pytest.mark.parametrize("variant", list(sweep.VARIANTS) + list(sweep.GAP_VARIANTS) + ["same_episodes", "same_wall_time"])
def test_written_config_applies_the_variant(tmp_path, variant):
    learner = "tabular" if variant.startswith("same") else "dqn"
    run = sweep.Run("paper_n2", learner, variant, seed=2, episodes=123)
    path = sweep.write_config(run, CONFIGS, tmp_path / run.name)
    assert not (tmp_path / run.name).exists()  # train --force may replace the run directory
    cfg = load_config(path)
    assert cfg.train.agent == learner and cfg.train.seed == 2
    assert getattr(cfg, learner).episodes == 123
    assert cfg.env.association == ("all" if variant == "assoc_all" else "max_snr")
    assert cfg.env.reward_sharing == ("own" if variant in ("reward_own", "own_paper_budget") else "team")
    assert cfg.env.observe_others == (variant == "observe_others")
    assert getattr(cfg, learner).share_parameters == (variant == "shared")


def test_paper30_chain_and_wall_time_budget(tmp_path):
    chains = sweep.plan_paper30(seeds=2, mode="default")
    assert [[r.learner for r in c] for c in chains] == [["dqn", "tabular", "tabular"]] * 2
    dqn, same, wall = chains[0]
    assert dqn.episodes == same.episodes == 27_000 and wall.episodes == 0
    for run, kind, secs, eps in ((dqn, "dqn", 300.0, 27_000), (same, "tabular", 0.5, 27_000)):
        d = tmp_path / run.name
        d.mkdir()
        (d / "summary.json").write_text(json.dumps({"learners": {kind: {"wall_time_s": secs, "episodes": eps}}}))
    # the table runs as many episodes as fit in the DQN's 300 s at 0.5 s per 27,000 episodes
    assert sweep._episodes_in_wall_time(wall, tmp_path) == int(300.0 / (0.5 / 27_000))


def test_status_of_run_directories(tmp_path):
    d = tmp_path / "r"
    assert sweep.status(d) == "new"
    d.mkdir()
    (d / "config.toml").write_text("")
    assert sweep.status(d) == "partial"
    (d / "summary.json").write_text(json.dumps({"learners": {"dqn": {"finished": True}}}))
    assert sweep.status(d) == "done"


def test_bad_arguments_are_refused(capsys):
    assert sweep.main(["--workers", "0"]) == 2
    assert sweep.main(["--configs", "no_such_config"]) == 2
    assert "no_such_config" in capsys.readouterr().err


def test_gap_plan():
    runs = sweep.plan_gap(["clusters_n2"], seeds=2, mode="default")
    assert {(r.learner, r.episodes) for r in runs} == {("tabular", 3_200_000), ("dqn", 27_000)}
    assert len(runs) == 4 and all(r.variant == "own_paper_budget" for r in runs)
