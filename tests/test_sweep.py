"""The sweep's plan and bookkeeping, and the report over run directories."""

import json
from pathlib import Path

import pytest

from uavbs_marl import archive, executor, plans, rundir, sweep
from uavbs_marl.config import load_config
from uavbs_marl.validation import ConfigError

CONFIGS = Path(__file__).parent.parent / "configs"


PLAN = plans.load_plan()


def test_plan_covers_every_variant_once():
    runs = plans.plan(["paper_n2", "clusters_n2"], seeds=3, mode="default", learners=("tabular", "dqn"))
    names = [r.name for r in runs]
    assert len(names) == len(set(names))
    # 5 variants for the DQN, 4 for the table (a table over joint positions is out of reach)
    assert len(runs) == 2 * 3 * (5 + 4)
    assert not any(r.learner == "tabular" and r.variant == "observe_others" for r in runs)


def test_the_ppo_learners_run_every_variant_but_their_own_base_again():
    """Their networks are shared between the UAVs by default: `shared` (other learners' tables only) would be
    their base run twice; a variant of the env's modes applies to every learner that accepts it."""
    runs = plans.plan(["paper_n2"], seeds=1, mode="quick", learners=("ippo", "mappo", "dqn"), sp=PLAN)
    variants = {learner: sorted(r.variant for r in runs if r.learner == learner) for learner in ("ippo", "mappo", "dqn")}
    assert variants["ippo"] == variants["mappo"] == ["assoc_all", "base", "observe_others", "reward_own"]
    assert variants["dqn"] == sorted(PLAN.variants)
    assert {r.episodes for r in runs if r.learner != "dqn"} == {1_024}


@pytest.mark.parametrize("variant", list(PLAN.variants) + list(PLAN.gap_variants) + ["same_episodes", "same_wall_time"])
def test_written_config_applies_the_variant(tmp_path, variant):
    learner = "tabular" if variant.startswith("same") else "dqn"
    run = plans.Run("paper_n2", learner, variant, seed=2, episodes=123)
    path = plans.write_config(run, CONFIGS, tmp_path / run.name)
    assert not (tmp_path / run.name).exists()  # train --force may replace the run directory
    cfg = load_config(path)
    assert cfg.train.agent == learner and cfg.train.seed == 2
    assert getattr(cfg, learner).episodes == 123
    assert cfg.env.association == ("all" if variant == "assoc_all" else "max_snr")
    assert cfg.env.reward_sharing == ("own" if variant in ("reward_own", "own_paper_budget")
                                      else "difference" if variant.startswith("difference") else "team")
    assert cfg.dqn.epsilon_decay == (7.0 if variant == "difference_explore" and learner == "dqn" else 14.0)
    assert cfg.env.observe_others == (variant == "observe_others")
    assert getattr(cfg, learner).share_parameters == (variant == "shared")


def test_paper30_chain_and_wall_time_budget(tmp_path):
    chains = plans.plan_paper30(seeds=2, mode="default")
    assert [[r.learner for r in c] for c in chains] == [["dqn", "tabular", "tabular"]] * 2
    dqn, same, wall = chains[0]
    assert dqn.episodes == same.episodes == 27_000 and wall.episodes == 0
    for run, kind, secs, eps in ((dqn, "dqn", 300.0, 27_000), (same, "tabular", 0.5, 27_000)):
        d = tmp_path / run.name
        d.mkdir()
        (d / "summary.json").write_text(json.dumps({"run": {"learners": [kind]}, "learners": {kind: {"wall_time_s": secs, "episodes": eps}}}))
    # the table runs as many episodes as fit in the DQN's 300 s at 0.5 s per 27,000 episodes
    assert plans.episodes_in_wall_time(wall, tmp_path) == int(300.0 / (0.5 / 27_000))


def test_status_of_run_directories(tmp_path):
    d = tmp_path / "r"
    assert rundir.status(d) == "new"
    d.mkdir()
    (d / "config.toml").write_text("")
    assert rundir.status(d) == "interrupted"
    (d / "summary.json").write_text(json.dumps({"learners": {"dqn": {"finished": True}}}))
    assert rundir.status(d) == "finished"


# The plan as sweep.py's constants held it before it became configs/sweep.toml (values copied, not imported).
OLD_CONFIGS = ("paper_n2", "paper_n3", "city30_n3", "clusters_n2")
OLD_VARIANTS = {"base": {}, "assoc_all": {"env": {"association": "all"}}, "reward_own": {"env": {"reward_sharing": "own"}},
                "observe_others": {"env": {"observe_others": True}},
                "shared": {"tabular": {"share_parameters": True}, "dqn": {"share_parameters": True}}}
OLD_GAP_VARIANTS = {"own_paper_budget": {"env": {"reward_sharing": "own"}},
                    "difference_paper_budget": {"env": {"reward_sharing": "difference"}},
                    "difference_explore": {"env": {"reward_sharing": "difference"}, "dqn": {"epsilon_decay": 7.0}}}
OLD_GAP_LEARNERS = {"difference_explore": ("dqn",)}
OLD_ABLATIONS = {"default_memory": {"dqn": {"replay_size": 50_000, "target_every": 500}}}
OLD_GAP_EPISODES = {"default": {"tabular": 3_200_000, "dqn": 27_000}, "quick": {"tabular": 20_000, "dqn": 512}}
OLD_EPISODES = {"default": {"tabular": 800_000, "dqn": 6_000}, "quick": {"tabular": 20_000, "dqn": 512}}


def _old_plan(mode, seeds=3, learners=("tabular", "dqn")):
    """(name, config, learner, variant, seed, episodes, changes) of the old default, gap and paper30 plans."""
    runs = []
    for c in OLD_CONFIGS:
        for learner in learners:
            for v in OLD_VARIANTS:
                if not (v == "observe_others" and learner == "tabular"):
                    runs += [(c, learner, v, s, OLD_EPISODES[mode][learner], OLD_VARIANTS[v]) for s in range(seeds)]
    gap = [(c, learner, v, s, OLD_GAP_EPISODES[mode][learner], OLD_GAP_VARIANTS[v])
           for c in OLD_CONFIGS for learner in learners for v in OLD_GAP_VARIANTS for s in range(seeds)
           if learner in OLD_GAP_LEARNERS.get(v, learners)]
    gap += [("city30_n1", "dqn", v, s, OLD_GAP_EPISODES[mode]["dqn"], OLD_ABLATIONS[v]) for v in OLD_ABLATIONS
            for s in range(seeds)]
    n = 27_000 if mode == "default" else 512
    paper30 = [[("city30_n1", "dqn", "base", s, n, {}), ("city30_n1", "tabular", "same_episodes", s, n, {}),
                ("city30_n1", "tabular", "same_wall_time", s, 0, {})] for s in range(seeds)]
    return runs, gap, paper30


@pytest.mark.parametrize("mode", ["default", "quick"])
def test_the_plan_from_sweep_toml_is_the_old_plan_for_tabular_and_dqn(tmp_path, mode):
    old, old_gap, old_paper30 = _old_plan(mode)
    new = plans.plan(OLD_CONFIGS, 3, mode, ("tabular", "dqn"))
    new_gap = plans.plan_gap(OLD_CONFIGS, 3, mode, ("tabular", "dqn"))
    new_paper30 = plans.plan_paper30(3, mode)
    as_tuples = lambda runs: [(r.config, r.learner, r.variant, r.seed, r.episodes) for r in runs]  # noqa: E731
    assert as_tuples(new) == [o[:5] for o in old]
    assert as_tuples(new_gap) == [o[:5] for o in old_gap]
    assert [as_tuples(c) for c in new_paper30] == [[o[:5] for o in c] for c in old_paper30]
    # and each run's resolved config: the old constants applied to the config file, against write_config's
    # (the sections that make a run: its world, modes, training and its learner's table)
    picked = old[::7] + old_gap[::5] + [c[0] for c in old_paper30]
    for config, learner, variant, seed, episodes, changes in picked:
        data = load_config(CONFIGS / f"{config}.toml").to_dict()
        for section, values in changes.items():
            data[section].update(values)
        # the label summary.json records, and no figures per run (the plan's run_figures)
        data["train"].update({"agent": learner, "seed": seed, "variant": variant, "figures": False})
        data[learner]["episodes"] = episodes
        run = plans.Run(config, learner, variant, seed, episodes)
        written = load_config(plans.write_config(run, CONFIGS, tmp_path / run.name)).to_dict()
        for section in ("scenario", "env", "train", learner):
            assert written[section] == data[section], (run.name, section)


def test_vdn_and_qmix_run_on_multi_uav_configs_with_the_team_reward_only():
    n_uavs = {"paper_n2": 2, "city30_n1": 1}
    runs = plans.plan(["paper_n2", "city30_n1"], 1, "default", ("vdn", "qmix"), n_uavs=n_uavs)
    assert {r.config for r in runs} == {"paper_n2"}  # one UAV: the mix is the DQN
    assert sorted({r.variant for r in runs}) == ["assoc_all", "base", "observe_others", "shared"]  # no own reward
    assert all(r.episodes == 6_000 for r in runs)
    assert not plans.plan_gap(["paper_n2"], 1, "default", ("vdn", "qmix"))  # own / difference rewards only


@pytest.mark.parametrize("text, field", [
    ('[sweep]\nconfigs = ["a"]\nquick_configs = ["a"]\nlearners = ["tabular", "nope"]', "sweep.learners[1]"),
    ('[sweep]\nconfigs = ["a"]\nquick_configs = ["a"]\nlearners = ["tabular"]\n[episodes.default]\ntabular = 0',
     "episodes.default.tabular"),
    ('[sweep]\nconfigs = ["a"]\nquick_configs = ["a"]\nlearners = ["dqn"]\n[episodes.default]\ntabular = 5',
     "episodes.default"),
    ('[sweep]\nconfigs = ["a"]\nquick_configs = ["a"]\nlearners = ["tabular"]\ncolour = 1', "sweep.colour"),
    ('[sweep]\nconfigs = ["a"]\nquick_configs = ["a"]\nlearners = ["tabular"]\nrun_figures = "yes"', "sweep.run_figures"),
    ('[sweep]\nconfigs = ["a"]\nquick_configs = ["a"]\nlearners = ["tabular"]\n'
     '[episodes]\ndefault = {tabular = 1}\nquick = {tabular = 1}\n[variants]\nx = {envv = {a = 1}}', "variants.x.envv"),
])
def test_a_bad_sweep_plan_is_refused_naming_the_key(tmp_path, capsys, text, field):
    path = tmp_path / "sweep.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        plans.load_plan(path)
    assert info.value.field == field
    assert sweep.main(["--plan", str(path)]) == 2
    err = capsys.readouterr().err
    assert field in err and "Traceback" not in err


def test_bad_arguments_are_refused(capsys):
    assert sweep.main(["--workers", "0"]) == 2
    assert sweep.main(["--configs", "no_such_config"]) == 2
    assert "no_such_config" in capsys.readouterr().err


def test_gap_plan():
    runs = plans.plan_gap(["clusters_n2"], seeds=2, mode="default", learners=("tabular", "dqn"))
    assert {(r.learner, r.episodes) for r in runs} == {("tabular", 3_200_000), ("dqn", 27_000)}
    gap = [r for r in runs if r.config == "clusters_n2"]
    assert sorted((r.learner, r.variant, r.seed) for r in gap) == sorted(
        [(learner, v, s) for learner in ("tabular", "dqn") for v in ("own_paper_budget", "difference_paper_budget")
         for s in range(2)] + [("dqn", "difference_explore", s) for s in range(2)])
    # the memory ablation: city30_n1's DQN with the unscaled defaults, per seed
    ablation = [r for r in runs if r.config != "clusters_n2"]
    assert [(r.config, r.learner, r.variant, r.seed) for r in ablation] == [
        ("city30_n1", "dqn", "default_memory", s) for s in range(2)]
    assert all(r.config == "clusters_n2" for r in plans.plan_gap(["clusters_n2"], 2, "default", ("tabular",)))


def test_memory_ablation_restores_the_defaults(tmp_path):
    from uavbs_marl.agents.dqn import DQNConfig

    run = plans.Run("city30_n1", "dqn", "default_memory", seed=1, episodes=27_000)
    cfg = load_config(plans.write_config(run, CONFIGS, tmp_path / run.name))
    scaled = load_config(CONFIGS / "city30_n1.toml").dqn
    assert (cfg.dqn.replay_size, cfg.dqn.target_every) == (DQNConfig().replay_size, DQNConfig().target_every)
    assert (scaled.replay_size, scaled.target_every) != (cfg.dqn.replay_size, cfg.dqn.target_every)
    assert cfg.env.reward_sharing == "team" and cfg.dqn.episodes == 27_000


def test_sweep_timings_are_recorded_and_shown_for_invocations_that_ran(tmp_path):
    from uavbs_marl.docs import sweep_timing

    machine = {"cpu": "test cpu", "cores": 2, "date": "2026-12-14 01:00"}
    whole = {"argv": [], "mode": "default", "workers": 2, "runs": 117, "ran": 117, "skipped": 0, "failed": 0,
             "wall_s": 2400.0, "machine": machine}
    idle = dict(whole, ran=0, skipped=117, wall_s=0.5)
    resumed = dict(whole, argv=["--gap"], runs=15, ran=3, skipped=12, wall_s=600.0)
    for entry in (whole, idle, resumed):
        executor.record_timing(tmp_path, entry)
    assert executor.timings(tmp_path) == [whole, idle, resumed]
    lines = sweep_timing(tmp_path).splitlines()
    # the invocation that ran nothing is left out; the others in order
    rows = [line for line in lines if line.startswith("| `")]
    assert len(rows) == 2
    assert rows[0].startswith("| `python -m uavbs_marl.sweep` | 117 | 117 | 0 | 0 | 2 | 40.0 min | test cpu, 2 cores")
    assert rows[1].startswith("| `python -m uavbs_marl.sweep --gap` | 15 | 3 | 12 | 0 | 2 | 10.0 min |")
    assert executor.timings(tmp_path / "none") == [] and sweep_timing(tmp_path / "none") == ""


@pytest.mark.parametrize("name", ["city30_n1", "city30_n3"])
def test_city_dqn_memory_spans_the_episodes_of_the_paper_defaults(name):
    """The DQN's replay memory and target period count transitions and gradient steps; on the 30 x 30
    map (T = 116) the configs scale them so they cover the episodes the defaults cover at T = 50."""
    from uavbs_marl.agents.dqn import DQNConfig

    cfg, default, paper_t = load_config(CONFIGS / f"{name}.toml"), DQNConfig(), 50
    t = cfg.scenario.flight_time
    assert cfg.dqn.replay_size / t == default.replay_size / paper_t
    assert cfg.dqn.target_every * cfg.dqn.n_envs / t == default.target_every * default.n_envs / paper_t


def _row(config, n, learner, variant, seed, score, episodes=100, wall=2.0, frac=0.9):
    return {"config": config, "n": n, "learner": learner, "variant": variant, "seed": seed,
            "reference": {"lower": 1.0, "upper": 1.01, "gap": 0.01 / 1.01},
            "summary": {"normalised_score": score, "certified_score": round(score - 0.01, 3), "episodes": episodes,
                        "wall_time_s": wall, "fraction_of_reference": frac}}


def test_findings_mark_the_variants_that_reach_the_goal():
    from uavbs_marl import report

    rows = [_row("c2", 2, "dqn", "base", s, v) for s, v in enumerate((0.80, 0.84, 0.82))]
    rows += [_row("c2", 2, "dqn", "reward_own", s, v) for s, v in enumerate((0.95, 0.89, 0.92))]
    rows += [_row("c1", 1, "dqn", "base", 0, 0.1)]  # single-UAV runs are not multi-UAV findings
    text = report.findings(rows)
    # base: mean 0.82, min 0.80; best: reward_own, mean 0.92 (>= 0.9 although one seed is below), min 0.89
    assert "| c2 | dqn | 0.82 (0.80) | reward_own | 0.92 (0.89) | reward_own |" in text
    assert "c1" not in text
    assert "| none |" in report.findings(rows, goal=0.95)


def test_paper30_table_compares_equal_episodes_and_equal_wall_time():
    from uavbs_marl import report

    rows = [_row("city30_n1", 1, "dqn", "base", s, 0.9, 27_000, 300.0 + 10 * s) for s in range(3)]
    rows += [_row("city30_n1", 1, "tabular", "same_episodes", s, 0.8, 27_000, 0.5) for s in range(3)]
    rows += [_row("city30_n1", 1, "tabular", "same_wall_time", s, 0.99, 15_000_000 + s, 300.0) for s in range(3)]
    lines = report.paper30(rows).splitlines()
    assert lines[2].startswith("| dqn | the paper's budget | 3 | 27,000 | 310.0 ± 10.0 | 0.900 ± 0.000 | 0.90 ± 0.00 | 87 ± 3 |")
    assert lines[3].startswith("| tabular | the DQN's episodes | 3 | 27,000 | 0.5 ± 0.0 |")
    assert lines[4].startswith("| tabular | the DQN's wall time | 3 | 15,000,001 ± 1 |")
    assert report.paper30([_row("paper_n2", 2, "dqn", "base", 0, 0.9)]) == ""


def test_city30_n3_scales_vdn_and_qmix_as_its_dqn():
    cfg = load_config(CONFIGS / "city30_n3.toml")
    for kind in ("vdn", "qmix"):
        assert (getattr(cfg, kind).replay_size, getattr(cfg, kind).target_every) == (
            cfg.dqn.replay_size, cfg.dqn.target_every), kind


# The goal runs (--goal): each learner's one multi-UAV setting on every goal config.
N_UAVS = {c: load_config(CONFIGS / f"{c}.toml").scenario.n_uavs for c in (*PLAN.goal_configs, "city30_n1")}
GOAL_REWARD = {"tabular": "difference", "dqn": "difference", "vdn": "team", "qmix": "team", "ippo": "team",
               "mappo": "team"}


def test_goal_plan_runs_each_learners_one_setting_on_every_multi_uav_config(tmp_path):
    assert PLAN.goal_configs == ("paper_n2", "paper_n3", "clusters_n2", "city30_n3", "fleet_n4", "fleet_n8")
    runs = plans.plan_goal(PLAN.goal_configs, 3, "default", sp=PLAN, n_uavs=N_UAVS)
    names = [r.name for r in runs]
    assert len(runs) == 6 * 6 * 3 == len(set(names))
    assert "fleet_n8__qmix__goal__s2" in names and {r.variant for r in runs} == {"goal"}
    assert {(r.learner, r.episodes) for r in runs} == {("tabular", 3_200_000), ("dqn", 6_000), ("vdn", 6_000),
                                                         ("qmix", 6_000), ("ippo", 100_000), ("mappo", 100_000)}
    # one setting per learner, the same on every config: what its written config flies
    for learner, reward in GOAL_REWARD.items():
        assert PLAN.changes("goal", learner) == ({"env": {"reward_sharing": reward}} if reward != "team" else {})
        for config in ("paper_n3", "fleet_n8"):
            run = plans.Run(config, learner, "goal", seed=1, episodes=7)
            cfg = load_config(plans.write_config(run, CONFIGS, tmp_path / run.name, PLAN))
            assert (cfg.env.reward_sharing, cfg.train.agent, getattr(cfg, learner).episodes) == (reward, learner, 7)
            assert cfg.scenario.n_uavs == N_UAVS[config]
    # VDN and QMIX skip a single-UAV config, as in the default plan; --quick's episodes
    quick = plans.plan_goal(["city30_n1", "paper_n2"], 1, "quick", sp=PLAN, n_uavs=N_UAVS)
    assert [(r.config, r.learner, r.episodes) for r in quick] == [
        ("city30_n1", "tabular", 20_000), ("city30_n1", "dqn", 512),
        ("city30_n1", "ippo", 1_024), ("city30_n1", "mappo", 1_024),
        ("paper_n2", "tabular", 20_000), ("paper_n2", "dqn", 512), ("paper_n2", "vdn", 512), ("paper_n2", "qmix", 512),
        ("paper_n2", "ippo", 1_024), ("paper_n2", "mappo", 1_024)]
    assert [r.learner for r in plans.plan_goal(["paper_n2"], 1, "default", ("vdn",), PLAN)] == ["vdn"]
    # DAgger's one setting (issue 40): only when named (not among the default sweep's learners), a wider network
    # fitted twice as long, on every config alike
    dagger = plans.plan_goal(PLAN.goal_configs, 3, "default", ("dagger",), PLAN, N_UAVS)
    assert len(dagger) == 18 and {(r.learner, r.episodes) for r in dagger} == {("dagger", 4_096)}
    assert "dagger" not in PLAN.learners
    for config in ("street_n2", "fleet_n8"):
        run = plans.Run(config, "dagger", "goal", seed=0, episodes=7)
        cfg = load_config(plans.write_config(run, CONFIGS, tmp_path / run.name, PLAN))
        assert (cfg.dagger.hidden, cfg.dagger.gradient_steps, cfg.dagger.episodes, cfg.env.reward_sharing) == \
            (128, 200, 7, "team")


MINIMAL_PLAN = """[sweep]
configs = ["a"]
quick_configs = ["a"]
learners = ["tabular"]
[episodes]
default = {tabular = 1}
quick = {tabular = 1}
[paper30]
config = "a"
learner = "dqn"
rival = "tabular"
episodes = {default = 1, quick = 1}
"""
GOAL_EPISODES = "\n[goal.episodes]\ndefault = {tabular = 1, vdn = 1}\nquick = {tabular = 1, vdn = 1}\n"


@pytest.mark.parametrize("extra, field", [
    ('[goal]\nsettings = {tabular = {}, nope = {}}' + GOAL_EPISODES, "goal.settings.nope"),
    ('[goal]\nsettings = {tabular = {}, vdn = {env = {reward_sharing = "difference"}}}' + GOAL_EPISODES,
     "goal.settings.vdn"),
    ('[goal]\nsettings = {tabular = {env = {observe_others = true}}}' + GOAL_EPISODES, "goal.settings.tabular"),
    ('[goal]\nsettings = {tabular = {}, vdn = {}}\n[goal.episodes]\ndefault = {tabular = 1}\nquick = {tabular = 1}',
     "goal.episodes.default"),
    ('[goal]\nsettings = {tabular = {}}\ncolour = 1' + GOAL_EPISODES, "goal.colour"),
    ('[variants]\nbase = {}\ngoal = {env = {association = "all"}}', "variants"),
])
def test_a_bad_goal_plan_is_refused_naming_the_key(tmp_path, capsys, extra, field):
    path = tmp_path / "sweep.toml"
    path.write_text(MINIMAL_PLAN + '[goal]\nsettings = {tabular = {}, vdn = {}}' + GOAL_EPISODES)
    assert plans.load_plan(path).goal_settings == {"tabular": {}, "vdn": {}}  # the plan without the fault loads
    path.write_text(MINIMAL_PLAN + extra)
    with pytest.raises(ConfigError) as info:
        plans.load_plan(path)
    assert info.value.field == field
    assert sweep.main(["--plan", str(path), "--goal"]) == 2
    err = capsys.readouterr().err
    assert field in err and "Traceback" not in err


def test_goal_is_refused_with_gap_and_without_goal_settings(tmp_path, capsys):
    assert sweep.main(["--goal", "--gap", "--out", str(tmp_path / "out")]) == 2
    assert "--gap and --goal" in capsys.readouterr().err
    path = tmp_path / "sweep.toml"
    path.write_text(MINIMAL_PLAN)
    assert sweep.main(["--plan", str(path), "--goal", "--out", str(tmp_path / "out")]) == 2
    assert "no [goal] settings" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


TINY2 = """[scenario]
name = "tiny2"
width = 6
height = 6
cell_size = 10.0
flight_time = 16
users = [[5.5, 4.5], [3.5, 5.5]]
obstacles = []
landing = [[0, 0], [1, 0]]
[vdn]
n_envs = 8
batch_size = 32
learning_starts = 64
replay_size = 500
"""


@pytest.mark.slow
def test_goal_quick_sweep_end_to_end_with_its_table_and_pictures(tmp_path, capsys, monkeypatch):
    from uavbs_marl import docs, report

    configs, out = tmp_path / "configs", tmp_path / "goal"
    configs.mkdir()
    (configs / "tiny2.toml").write_text(TINY2)
    (configs / "tiny1.toml").write_text(TINY2.replace('"tiny2"', '"tiny1"').replace("[[0, 0], [1, 0]]", "[[0, 0]]"))
    assert sweep.main(["--goal", "--quick", "--configs", "tiny2", "tiny1", "--learners", "tabular", "vdn",
                       "--episodes", "16", "--config-dir", str(configs), "--out", str(out), "--workers", "2"]) == 0
    done = sorted(p.name for p in out.iterdir() if p.name.startswith("tiny"))
    assert done == ["tiny1__tabular__goal__s0", "tiny2__tabular__goal__s0", "tiny2__vdn__goal__s0"]
    assert load_config(out / "tiny2__tabular__goal__s0" / "config.toml").env.reward_sharing == "difference"
    # a sweep's runs draw no figures of their own (the plan's run_figures): the report draws the sweep's
    assert not list(out.glob("*/*.png")) and not load_config(out / "tiny1__tabular__goal__s0" / "config.toml").train.figures
    assert executor.timings(out)[-1]["mode"] == "goal"
    capsys.readouterr()
    assert report.main([str(out), "--figures", str(tmp_path / "figs")]) == 0
    text = capsys.readouterr().out
    assert "## The goal: one setting per learner" in text and "| tiny2 | 2 | tabular | max_snr/difference | 1 | 16 |" in text
    assert "| tiny2 | 2 | vdn | max_snr/team | 1 | 16 |" in text
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == ["tiny1_trajectories.png", "tiny2_trajectories.png"]
    # the pages' sections, with the pictures written beside the test, not into docs/
    from uavbs_marl.reporting.runs import SourceError
    from uavbs_marl.reporting.sections import Context, Source

    ctx = lambda: Context(root=tmp_path)  # noqa: E731  (the pictures into tmp_path/docs/multi_uav/goal)
    one = lambda path: [Source(path, seeds=1)]  # noqa: E731  (a quick sweep: its plan is one seed)
    pictures_dir = tmp_path / "docs" / "multi_uav" / "goal"
    page = docs.goal(one(out), ctx())
    assert "**The goal row of each config**" in page and "![tiny2_trajectories](multi_uav/goal/tiny2_trajectories.png)" in page
    assert (pictures_dir / "tiny2_trajectories.png").is_file()
    headline = docs.goal_headline(one(out), ctx()).splitlines()
    # the study's archive (results/, committed) gives the same tables and pictures without the checkpoints
    archive.archive(out, tmp_path / "results" / "goal")
    assert docs.goal_headline(one(tmp_path / "results" / "goal"), ctx()).splitlines()[1:] == headline[1:]
    pictures = (pictures_dir / "tiny2_trajectories.png").read_bytes()
    assert docs.goal(one(tmp_path / "results" / "goal"), ctx()).split("\n", 1)[1] == page.split("\n", 1)[1]
    assert (pictures_dir / "tiny2_trajectories.png").read_bytes() == pictures
    assert headline[2] == "| config | N | reference gap | tabular | vdn | goal reached by |"
    assert headline[4].startswith("| tiny1 | 1 | exact | ") and headline[4].endswith(" | - | none |")  # no VDN, one UAV
    assert headline[5].startswith("| tiny2 | 2 | ")
    with pytest.raises(SourceError, match="no finished goal runs"):
        docs.goal(one(tmp_path / "configs"), ctx())
    with pytest.raises(SourceError, match="has 1 seeds where its study's plan has 3"):  # the goal's plan: 3 seeds
        docs.goal_headline([out], ctx())


def _goal_row(config, n, learner, seed, score, wall=10.0, modes="max_snr/difference"):
    return dict(_row(config, n, learner, "goal", seed, score, wall=wall), modes=modes)


def test_goal_table_marks_the_learners_that_reach_the_goal():
    from uavbs_marl import report

    rows = [_goal_row("c2", 2, "tabular", s, v) for s, v in enumerate((0.96, 0.97, 0.95))]  # mean 0.96, min 0.95: yes
    rows += [_goal_row("c2", 2, "dqn", s, v) for s, v in enumerate((0.99, 0.99, 0.89))]  # mean 0.957, min 0.89: no
    rows += [_goal_row("c2", 2, "vdn", s, v, modes="max_snr/team") for s, v in enumerate((0.93, 0.94, 0.95))]  # mean: no
    rows += [_goal_row("c2", 2, "qmix", s, v, wall=20.0 + 2 * s) for s, v in enumerate((0.99, 0.97))]  # 2 seeds so far
    rows += [_goal_row("c4", 4, "tabular", s, 0.5) for s in range(3)]
    rows += [_row("c2", 2, "tabular", "base", s, 0.1) for s in range(3)]  # other variants are not goal runs
    head, rule, c2, c4 = report.goal_rows(rows).splitlines()
    assert head == "| config | N | reference gap | tabular | dqn | vdn | qmix | goal reached by |"
    # a bracket open by 0.99 %: each cell's certified score after the mark
    assert c2 == ("| c2 | 2 | 0.99 % | 0.960 (0.950) † 0.950 (0.940) | 0.957 (0.890) † 0.947 (0.880) | 0.940 (0.930) † "
                  "0.930 (0.920) | 0.980 (0.970) † 0.970 (0.960), 2 of 3 seeds | tabular, qmix (2 of 3 seeds) |")
    assert c4 == "| c4 | 4 | 0.99 % | 0.500 (0.500) † 0.490 (0.490) | - | - | - | none |"
    lines = report.goal_table(rows).splitlines()
    assert lines[2] == "| c2 | 2 | tabular | max_snr/difference | 3 | 100 | 0.960 | 0.950 | 0.950 | 0.940 | yes | 10.0 ± 0.0 |"
    assert lines[3].startswith("| c2 | 2 | dqn | max_snr/difference | 3 | 100 | 0.957 | 0.890 | 0.947 | 0.880 | no |")
    assert lines[4].startswith("| c2 | 2 | vdn | max_snr/team | 3 | 100 | 0.940 | 0.930 | 0.930 | 0.920 | no |")
    assert lines[5] == ("| c2 | 2 | qmix | max_snr/difference | 2 | 100 | 0.980 | 0.970 | 0.970 | 0.960 | yes (2 of 3 seeds) "
                        "| 21.0 ± 1.4 |")
    assert report.goal_table(rows[-3:]) == report.goal_rows(rows[-3:]) == ""


def test_goal_studies_of_one_setting_at_several_budgets_are_tabled_side_by_side_and_never_pooled():
    from uavbs_marl import report

    def budget(episodes, scores, config="c2", walls=(10.0, 12.0, 11.0)):
        return [dict(_row(config, 2, "tabular", "goal", s, v, episodes=episodes, wall=w), modes="max_snr/difference")
                for s, (v, w) in enumerate(zip(scores, walls))]

    rows = budget(800, (0.90, 0.92, 0.85)) + budget(1600, (0.96, 0.97, 0.95), walls=(20.0, 25.0, 22.0))
    rows += budget(800, (0.99, 0.99, 0.99), config="c4") + budget(1600, (0.99, 0.98), config="c4")  # 2 seeds so far
    rows += [_goal_row("c2", 2, "dqn", s, 0.5) for s in range(3)]  # one budget: no table of its own
    title, _, head, rule, c2, c4, blank, count = report.budget_table(rows).splitlines()
    assert title == "**tabular**" and not blank
    assert head == "| config | N | 800 episodes | 1,600 episodes | wall time per run at 1,600 [s] |"
    assert c2 == "| c2 | 2 | 0.890 (0.850) | **0.960 (0.950)** | 20 to 25 |"
    assert c4 == "| c4 | 2 | **0.990 (0.990)** | 0.985 (0.980), 2 seeds | 10 to 12 |"  # 2 seeds: not judged
    assert count == "The goal reached on 1 of 2 configs at 800 episodes, 1 of 2 configs at 1,600 episodes."
    # the goal tables take each learner's largest budget: seeds of two budgets are not one sample of six
    goal = report.goal_rows(rows).splitlines()
    assert goal[2].startswith("| c2 | 2 | 0.99 % | 0.960 (0.950) † ") and "| tabular |" in goal[2]
    assert "| c2 | 2 | tabular | max_snr/difference | 3 | 1,600 | 0.960 | 0.950 |" in report.goal_table(rows)
    assert "| c2 | tabular | - | goal | 0.96 (0.95) | goal |" in report.findings(rows)
    assert report.budget_table([r for r in rows if r["summary"]["episodes"] == 800]) == ""


def test_sweep_figures_has_each_run_draw_its_own(tmp_path):
    configs, out = tmp_path / "configs", tmp_path / "goal"
    configs.mkdir()
    (configs / "tiny1.toml").write_text(TINY2.replace('"tiny2"', '"tiny1"').replace("[[0, 0], [1, 0]]", "[[0, 0]]"))
    assert sweep.main(["--goal", "--quick", "--configs", "tiny1", "--learners", "tabular", "--episodes", "16",
                       "--figures", "--config-dir", str(configs), "--out", str(out)]) == 0
    run = out / "tiny1__tabular__goal__s0"
    assert load_config(run / "config.toml").train.figures is True
    assert sorted(p.name for p in run.glob("*.png")) == ["fig2_trajectory.png", "fig3_learning_curves.png"]


def test_a_learners_goal_runs_come_from_the_last_folder_that_has_them():
    """A learner's goal study run again (its setting changed) supersedes the earlier archive, which keeps the
    other learners' runs: docs --goal OLD NEW takes IPPO from OLD and MAPPO from NEW, never both MAPPOs pooled;
    a study run again on one config supersedes that config's runs only."""
    from uavbs_marl import docs
    old = [{"learner": "ippo", "config": "a", "seed": 0}, {"learner": "mappo", "config": "a", "seed": 0},
           {"learner": "mappo", "config": "a", "seed": 1}, {"learner": "mappo", "config": "b", "seed": 0}]
    new = [{"learner": "mappo", "config": "a", "seed": 0, "new": True}]
    assert docs.latest_per_learner([old, new]) == [old[0], old[3], new[0]]
    assert docs.latest_per_learner([new, old]) == old
