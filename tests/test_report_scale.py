"""The default sweep's wall time on paper (report.plan_cost, projected_wall_s, docs --scale): every planned run
costed by finished runs of its kind, the longest chain bounding the wall time; hand-computed values."""

import json

import pytest

from uavbs_marl import docs, executor, experiment, plans, report
from uavbs_marl.config import config_from_dict
from uavbs_marl.plans import Run


def row(config, learner, episodes, wall):
    return {"config": config, "learner": learner, "summary": {"episodes": episodes, "wall_time_s": wall}}


def test_each_run_costs_its_kinds_mean_wall_time_from_the_first_source_that_has_it():
    first = Run("a", "dqn", "base", 0, 100)
    same = Run("a", "tabular", "same_episodes", 0, 100)
    wall = Run("a", "tabular", "same_wall_time", 0, 0, after=(first.name, same.name))
    chains = [[first, same, wall], [Run("b", "dqn", "base", 0, 100)], [Run("c", "dqn", "base", 0, 5)]]
    sources = [[row("a", "dqn", 100, 10.0), row("a", "dqn", 100, 20.0)],  # a's DQN: 15 s here, not 99 s below
               [row("a", "dqn", 100, 99.0), row("a", "tabular", 100, 1.0), row("b", "dqn", 100, 4.0),
                row("c", "dqn", 6, 1.0)]]  # c's runs have other episodes: nothing costs c
    cost = report.plan_cost(chains, sources)
    # the chain: 15 + 1 + 15 (the table for the DQN's wall time); b: 4; c: missing
    assert cost == {"core_s": 35.0, "chain_s": 31.0, "runs": 5, "missing": ["c__dqn__base__s0"]}
    assert report.projected_wall_s(cost, 1.0, 1) == 40.0  # (35 + 5 x 1) / 1
    assert report.projected_wall_s(cost, 1.0, 2) == 31.0  # 20 s of work per core, but the chain takes 31
    assert report.projected_wall_s(cost, 0.0, 256) == 31.0


def _finished_run(root, name, config, learner, episodes, wall):
    d = root / name
    d.mkdir(parents=True)
    cfg = config_from_dict({"scenario": {"name": config}, "train": {"agent": learner}})
    cfg.save(d / "config.toml")
    (d / "summary.json").write_text(json.dumps({"run": experiment.run_record(cfg), "reference": {"random_mean_sum_rate": 0.5}, "learners": {learner: {
        "finished": True, "episodes": episodes, "env_steps": episodes * cfg.scenario.flight_time, "wall_time_s": wall,
        "mean_sum_rate": 0.8, "normalised_score": 0.5}}}))  # a finished learner has its numbers (train writes them)


def test_the_scale_section_gives_each_backends_overhead_per_run_and_the_projection(tmp_path):
    machine = {"cpu": "test cpu", "cores": 2, "date": "2026-12-14 13:00"}
    for backend, wall in (("local", 60.0), ("ray", 70.0)):
        d = tmp_path / backend
        for s in range(4):  # 4 runs of 25 s: 100 s of training on 2 workers
            _finished_run(d, f"paper_n2__dqn__base__s{s}", "paper_n2", "dqn", 6000, 25.0)
        executor.record_timing(d, {"argv": ["--configs", "paper_n2"] + (["--backend", "ray"] if backend == "ray" else []),
                                "mode": "default", "backend": backend, "workers": 2, "runs": 4, "ran": 4, "skipped": 0,
                                "failed": 0, "wall_s": wall, "machine": machine})
    text = docs.scale([tmp_path / "local", tmp_path / "ray"], [tmp_path / "local"])
    # overhead per run: (2 x 60 - 100) / 4 = 5 s locally, (2 x 70 - 100) / 4 = 10 s on Ray
    assert "| local | 4 | 2 | 1.0 min | 1.7 min | 5.0 s |" in text
    assert "| ray | 4 | 2 | 1.2 min | 1.7 min | 10.0 s |" in text
    assert "A Ray task costs 5.0 s more than a local process here." in text
    sp = plans.load_plan()
    chains = plans.plan_paper30(3, "default", sp) + [[r] for r in plans.plan(sp.configs, 3, "default", None, sp)]
    runs = sum(map(len, chains))
    assert f"(`python -m uavbs_marl.sweep`: {runs} runs)" in text
    # only paper_n2's DQN runs at the plan's episodes are costed (25 s each); every other planned run is missing
    n_dqn = len(plans.plan(["paper_n2"], 3, "default", ["dqn"], sp))
    assert sp.episodes["default"]["dqn"] == 6000 and f"{n_dqn * 25 / 3600:.1f} core-hours" in text
    assert f"{runs - n_dqn} planned runs have no finished run" in text
    # 2 cores: (n_dqn x 25 s + runs x 10 s of Ray's overhead) / 2
    assert f"| 2 | {(n_dqn * 25 + runs * 10) / 2 / 60:.0f} min |" in text
    from uavbs_marl.reporting.runs import SourceError

    with pytest.raises(SourceError, match="no finished sweep invocation"):
        docs.scale([tmp_path / "nothing"], [])
