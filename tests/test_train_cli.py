"""The train and evaluate commands end to end: run directory, refusal of bad input, resume, evaluation."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import NO_FIGURES, run_train, small_config

from uavbs_marl import Scenario
from uavbs_marl.config import load_config
from uavbs_marl.evaluate import main as evaluate_main
from uavbs_marl.plots import read_metrics

ROOT = Path(__file__).parent.parent

def test_run_directory_contents(tmp_path):
    out = tmp_path / "run"
    assert run_train("--config", small_config(tmp_path), "--episodes", 256, "--out", out) == 0
    for name in ("config.toml", "metrics.csv", "summary.json", "tabular.npz", "dqn.pt",
                 "fig2_trajectory.png", "fig3_learning_curves.png"):
        assert (out / name).exists(), name
    summary = json.loads((out / "summary.json").read_text())
    for kind in ("tabular", "dqn"):
        s = summary["learners"][kind]
        assert s["episodes"] == 256
        assert 0 < s["mean_sum_rate"] <= s["reference_upper"] + 1e-9
        assert s["reference_lower"] == s["reference_upper"] == summary["reference"]["lower"]  # N = 1: exact
        assert s["fraction_of_reference"] == pytest.approx(s["mean_sum_rate"] / s["reference_lower"])
        assert s["certified_score"] == pytest.approx(s["normalised_score"])
        traj = s["trajectory"]["uav_0"]
        assert len(traj) == 12 + 1 and traj[0] == [0, 0] and traj[-1] == [0, 0]
    metrics = read_metrics(out)
    assert set(metrics) == {"tabular", "dqn"}
    assert np.array_equal(metrics["tabular"]["episode"], np.arange(256))
    # The resolved config is rerunnable as is, and Scenario.load reads its scenario back.
    cfg = load_config(out / "config.toml")
    assert cfg.tabular.episodes == 256 and cfg.dqn.episodes == 256
    assert Scenario.load(out / "config.toml").name == "small"


def test_existing_out_is_refused_unless_force(tmp_path, capsys):
    out = tmp_path / "run"
    cfg = small_config(tmp_path, NO_FIGURES)
    assert run_train("--config", cfg, "--episodes", 64, "--agent", "tabular", "--out", out) == 0
    before = (out / "metrics.csv").read_bytes()
    assert run_train("--config", cfg, "--episodes", 64, "--agent", "tabular", "--out", out) == 2
    assert "already exists" in capsys.readouterr().err
    assert (out / "metrics.csv").read_bytes() == before  # nothing lost
    assert run_train("--config", cfg, "--episodes", 32, "--agent", "tabular", "--out", out, "--force") == 0


@pytest.mark.parametrize("args, message", [
    (["--n-uavs", "0"], "--n-uavs = 0"),
    (["--episodes", "0"], "--episodes = 0"),
    (["--episodes", "0", "--agent", "dqn"], "--episodes = 0"),  # not tabular.episodes: the flag typed
    (["--seed", "-1"], "--seed = -1"),
])
def test_bad_command_line_values_are_refused(tmp_path, capsys, args, message):
    assert run_train(*args, "--out", tmp_path / "x") == 2
    err = capsys.readouterr().err
    assert message in err and "tabular." not in err and "dqn." not in err
    assert not (tmp_path / "x").exists()


def test_resume_ends_where_an_uninterrupted_run_ends(tmp_path):
    cfg = small_config(tmp_path, NO_FIGURES)
    full = tmp_path / "full"
    assert run_train("--config", cfg, "--episodes", 512, "--out", full) == 0
    # Interrupt a second run by SIGINT from inside the first chunk's progress.
    part = tmp_path / "part"
    code = (
        "import os, signal, sys\n"
        "import uavbs_marl.train as T\n"
        "import uavbs_marl.experiment as E\n"
        "import dataclasses, uavbs_marl.agents.registry as R\n"
        "for k in ('tabular', 'dqn'): R.LEARNERS[k] = dataclasses.replace(R.LEARNERS[k], chunk=64)\n"
        "orig = E.MetricsFile.append\n"
        "def append(self, kind, first, m):\n"
        "    orig(self, kind, first, m)\n"
        "    if kind == 'dqn' and first == 128: os.kill(os.getpid(), signal.SIGINT)\n"
        "E.MetricsFile.append = append\n"
        f"sys.exit(T.main(['--config', {str(cfg)!r}, '--episodes', '512', '--out', {str(part)!r}, '--quiet']))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 130, proc.stderr
    assert "--resume" in proc.stderr
    assert run_train("--resume", part) == 0
    a, b = read_metrics(full), read_metrics(part)
    for kind in ("tabular", "dqn"):
        for col in ("mean_sum_rate", "return", "epsilon", "loss"):
            assert np.array_equal(a[kind][col], b[kind][col], equal_nan=True), (kind, col)  # loss: nan before learning starts
    sa = json.loads((full / "summary.json").read_text())["learners"]
    sb = json.loads((part / "summary.json").read_text())["learners"]
    for kind in sa:
        assert sa[kind]["trajectory"] == sb[kind]["trajectory"]
        assert sa[kind]["mean_sum_rate"] == sb[kind]["mean_sum_rate"]


def test_corrupted_or_foreign_checkpoint_is_refused(tmp_path, capsys):
    cfg = small_config(tmp_path, NO_FIGURES)
    out = tmp_path / "run"
    assert run_train("--config", cfg, "--episodes", 64, "--agent", "tabular", "--out", out) == 0
    ckpt = out / "tabular.npz"
    good = ckpt.read_bytes()
    ckpt.write_bytes(good[: len(good) // 2])
    assert run_train("--resume", out) == 2
    assert "corrupted" in capsys.readouterr().err
    assert ckpt.read_bytes() == good[: len(good) // 2]  # refused, not overwritten
    # A checkpoint of another scenario: config.toml changed under it.
    ckpt.write_bytes(good)
    text = (out / "config.toml").read_text().replace("flight_time = 12", "flight_time = 14")
    (out / "config.toml").write_text(text)
    assert run_train("--resume", out) == 2
    assert "another [scenario]" in capsys.readouterr().err


def test_resume_refuses_other_options(tmp_path, capsys):
    out = tmp_path / "run"
    assert run_train("--config", small_config(tmp_path, NO_FIGURES), "--episodes", 32, "--agent", "tabular", "--out", out) == 0
    assert run_train("--resume", out, "--seed", 3) == 2
    assert "--seed" in capsys.readouterr().err


def test_evaluate_prints_table_and_writes_json(tmp_path, capsys):
    out = tmp_path / "run"
    assert run_train("--config", small_config(tmp_path, NO_FIGURES), "--episodes", 128, "--out", out) == 0
    capsys.readouterr()
    assert evaluate_main([str(out), "--episodes", "200"]) == 0
    text = capsys.readouterr().out
    assert "tabular" in text and "dqn" in text and "random moves" in text
    report = json.loads((out / "evaluation.json").read_text())
    for name, r in report["policies"].items():
        assert r["landing_success"] == 1.0, name
        assert r["p5"] <= r["mean_sum_rate"] <= r["p95"]
    assert evaluate_main([str(tmp_path / "nothing")]) == 2


def test_a_table_chunk_grows_to_about_chunk_seconds_of_episodes(tmp_path, monkeypatch):
    """The compiled table loop cannot be stopped inside a chunk, so the trainer sizes each chunk to take about
    CHUNK_SECONDS at the speed just measured. A fake clock makes the speed exact: 10 us an episode, so after the
    small first chunk every chunk is the learner's largest (CHUNK_SECONDS is 100,000 episodes at that speed)."""
    import types

    from uavbs_marl import experiment
    from uavbs_marl.agents import registry

    clock = types.SimpleNamespace(now=0.0)
    sizes = []

    def learner_on_the_fake_clock(kind, cfg):
        learner = registry.make_learner(kind, cfg)
        real_train = learner.train

        def timed_train(n, **kwargs):
            sizes.append(n)
            clock.now += n * 1e-5
            return real_train(n, **kwargs)

        learner.train = timed_train
        return learner

    monkeypatch.setattr(experiment, "make_learner", learner_on_the_fake_clock)
    monkeypatch.setattr(experiment, "time", types.SimpleNamespace(perf_counter=lambda: clock.now, monotonic=lambda: 0.0))
    cfg = load_config(small_config(tmp_path, "[train]\nagent = \"tabular\"\n[tabular]\nepisodes = 61000\n"))
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    experiment.train_learner("tabular", cfg, run_dir, experiment.MetricsFile(run_dir / "metrics.csv"),
                             experiment.StopRequest(), None, quiet=True)
    chunk = registry.get("tabular").chunk
    assert sizes == [experiment.FIRST_CHUNK, chunk, chunk, 61000 - experiment.FIRST_CHUNK - 2 * chunk], sizes
