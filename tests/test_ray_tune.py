"""Hyperparameter search on Ray Tune (`python -m uavbs_marl.tune`): every trial a run directory, the best setting
a config that train runs, its check on fresh seeds, and the refusals of a bad search space or an unfinished search.
(A search stopped by SIGTERM is test_ray_tune_sigterm.py's: pytest-xdist's loadfile gives each file one worker, and
this file's search is the suite's longest test.)"""

import json
import shutil
import sys
from pathlib import Path

import pytest
from helpers import COMMAND_TIMEOUT, NO_FIGURES, ROOT, TINY, run_command

ray = pytest.importorskip("ray", reason="Ray is not installed: pip install -e '.[ray]' (CI installs it)")

TIMEOUT = COMMAND_TIMEOUT
run = run_command


@pytest.fixture(scope="module")
def config_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("configs")
    (d / "tiny.toml").write_text(TINY)
    return d


SPACE = """
[tabular.alpha]
loguniform = [0.05, 0.5]
[tabular.epsilon_decay]
uniform = [7.0, 28.0]
[tabular.gamma]
choice = [0.95, 0.99]
"""


@pytest.mark.slow(seconds=100)
def test_tune_writes_every_trial_a_best_config_that_train_runs_and_checks_it_on_fresh_seeds(config_dir, tmp_path):
    """The search, its best config and the check on fresh seeds, end to end on Ray, with the table: the machinery is
    the same for every learner (a trial trains in-process through the library layer, the check runs trainers as a
    sweep does), and the table's trainers start without torch, a fraction of the DQN's CPU (the DQN's search is
    test_ray_tune_sigterm.py's)."""
    from uavbs_marl import docs, report
    from uavbs_marl.config import load_config

    cfg = config_dir / "tiny_tab.toml"
    cfg.write_text(TINY + NO_FIGURES + "[tabular]\nepisodes = 64\n")  # (best.toml's run: no figure to look at)
    space = tmp_path / "space.toml"
    space.write_text(SPACE)
    out = tmp_path / "tune"
    cmd = [sys.executable, "-m", "uavbs_marl.tune", "--config", cfg, "--agent", "tabular", "--space", space,
           "--samples", 2, "--seeds", 2, "--chunk", 32, "--workers", 2, "--out", out, "--fresh-seeds", 1,
           "--fresh-episodes", 64, 40]
    proc = run(cmd)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    import csv

    def setting(c) -> tuple:
        return c.tabular.alpha, c.tabular.epsilon_decay, c.tabular.gamma

    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert len(rows) == 2
    for row in rows:
        assert 0.05 <= float(row["tabular.alpha"]) <= 0.5 and 7.0 <= float(row["tabular.epsilon_decay"]) <= 28.0
        assert row["tabular.gamma"] in ("0.95", "0.99")
        scores = []
        for d in map(Path, row["run_dirs"].split()):  # each seed a run directory, its summary the trial's score
            s = json.loads((d / "summary.json").read_text())["learners"]["tabular"]
            assert s["episodes"] == int(row["episodes"]) and (d / "tabular.npz").is_file() and (d / "metrics.csv").is_file()
            scores.append(s["normalised_score"])
        assert float(row["score"]) == pytest.approx(sum(scores) / 2) and float(row["score_min"]) == min(scores)
    best = load_config(out / "best.toml")
    assert setting(best) == (float(rows[0]["tabular.alpha"]), float(rows[0]["tabular.epsilon_decay"]),
                             float(rows[0]["tabular.gamma"]))
    assert best.train.agent == "tabular" and best.tabular.episodes == 64
    proc = run([sys.executable, "-m", "uavbs_marl.train", "--config", out / "best.toml", "--out", tmp_path / "best",
                "--quiet"])
    assert proc.returncode == 0, proc.stdout + proc.stderr

    # The check: seed 2, which the search (seeds 0, 1) never saw; the config as it is and with the best setting,
    # at both budgets, each a finished run directory whose config says so.
    base = load_config(cfg)
    fresh = sorted(p.name for p in (out / "fresh").iterdir() if not p.name.startswith("_"))
    assert fresh == sorted(f"tiny_tab__tabular__{arm}_e{n}__s2" for arm in ("default", "tuned") for n in (40, 64)), fresh
    for name in fresh:
        c = load_config(out / "fresh" / name / "config.toml")
        assert setting(c) == setting(best if "__tuned_" in name else base), name
        assert c.train.seed == 2 and c.tabular.episodes == int(name.split("_e")[1].split("__")[0])
    study = json.loads((out / "study.json").read_text())
    assert study["trials"] == 2 and study["fresh_seeds"] == [2] and study["fresh_episodes"] == [64, 40]
    assert study["search_wall_s"] > 0 and study["check_ran"] == 4 and "--check-only" not in study["command"]

    st = report.tune_study(out)
    scores = {k: json.loads((out / "fresh" / f"tiny_tab__tabular__{k[0]}_e{k[1]}__s2" / "summary.json").read_text())
              ["learners"]["tabular"]["normalised_score"] for k in st["fresh"]}
    assert {k: v[0] for k, v in st["fresh"].items()} == scores
    text = docs.tune_detail([out])
    assert "| tiny_tab | 64 | 2 |" in text and "| tiny_tab | 2 (" in text and study["command"] in text

    # The config adopts the best setting; --check-only then skips every finished run and keeps the check's time,
    # and a default run made again is the config as it was searched (base.toml), not the adopted one.
    cfg.write_text(TINY + NO_FIGURES + f"[tabular]\nepisodes = 64\nalpha = {best.tabular.alpha}\n")
    redo = out / "fresh" / "tiny_tab__tabular__default_e40__s2"
    shutil.rmtree(redo)
    before = {p: p.stat().st_mtime_ns for p in (out / "fresh").rglob("metrics.csv")}
    proc = run([*cmd, "--check-only"])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.count("skipped (done)") == 3
    assert {p: p.stat().st_mtime_ns for p in (out / "fresh").rglob("metrics.csv") if redo not in p.parents} == before
    assert load_config(redo / "config.toml").tabular.alpha == base.tabular.alpha != best.tabular.alpha
    again = json.loads((out / "study.json").read_text())
    assert again["check_ran"] == 1 and again["search_wall_s"] == study["search_wall_s"]


def test_the_check_adopts_a_setting_only_if_it_wins_on_average_and_at_its_worst_seed():
    from uavbs_marl.report import tuned_wins

    assert tuned_wins([0.90, 0.92, 0.94], [0.93, 0.95, 0.94])
    assert not tuned_wins([0.90, 0.92, 0.94], [0.80, 0.99, 0.99])  # better on average, worse at its worst seed
    assert not tuned_wins([0.5, 0.75, 1.0], [0.75, 0.75, 0.75])  # the same mean is no win
    assert not tuned_wins([0.90, 0.92], [])


def test_check_only_needs_a_finished_search(tmp_path, capsys):
    from uavbs_marl import tune

    space = tmp_path / "space.toml"
    space.write_text(SPACE)
    args = ["--config", str(ROOT / "configs" / "paper_n2.toml"), "--space", str(space), "--out", str(tmp_path / "out")]
    assert tune.main([*args, "--check-only"]) == 2
    assert "no finished search" in capsys.readouterr().err
    assert tune.main([*args, "--fresh-episodes", "0"]) == 2
    assert "--fresh-episodes" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("text, field", [
    ("[dqn.no_such_key]\nuniform = [0, 1]\n", "space.dqn.no_such_key"),
    ("[dqn.lr_start]\nloguniform = [0.0, 1e-3]\n", "space.dqn.lr_start.loguniform"),
    ("[dqn.lr_start]\nnormal = [0.0, 1.0]\n", "space.dqn.lr_start"),
    ("[dqn.hidden]\nchoice = [16, -1]\n", "space.dqn.hidden"),
    ("[scenario.width]\nchoice = [4, 5]\n", "space.scenario.width"),
])
def test_a_bad_search_space_is_refused_with_the_key_named(tmp_path, capsys, text, field):
    from uavbs_marl import tune

    space = tmp_path / "space.toml"
    space.write_text(text)
    assert tune.main(["--config", str(ROOT / "configs" / "paper_n2.toml"), "--space", str(space),
                      "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and field in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()
