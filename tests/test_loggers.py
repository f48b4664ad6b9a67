"""TensorBoard's events beside metrics.csv ([log] tensorboard, train --tensorboard): read back with TensorBoard's
own reader they are metrics.csv's rows, each step once after a resume; a run without the logger writes what it
always wrote."""

import dataclasses
import json

import numpy as np
import pytest
from helpers import (
    NO_FIGURES,
    plan_with_variants,
    run_command,
    run_train,
    small_config,
    stopped_and_resumed,
    sweep_cmd,
    tiny_config_dir,
)

from uavbs_marl import experiment, loggers
from uavbs_marl.agents import registry
from uavbs_marl.agents.learner import METRICS
from uavbs_marl.plots import read_metrics
from uavbs_marl.validation import ConfigError

pytest.importorskip("tensorboard")  # the log extra: CI installs it (the Makefile's INTEROP_EXTRAS)
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

TINY = {"scenario": {"name": "tiny", "width": 6, "height": 6, "flight_time": 12, "users": [[1.0, 5.0], [5.0, 2.0]],
                     "obstacles": [[2.0, 1.0, 4.0, 3.0, 20.0]], "landing": [[0, 0]], "cell_size": 3.0},
        "dqn": {"n_envs": 8}, "train": {"figures": False}, "log": {"tensorboard": True}}


def events(run_dir, kind) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{tag: (steps, values)} of learner kind's events, as TensorBoard's EventAccumulator reads them (all kept)."""
    acc = EventAccumulator(str(run_dir / loggers.DIR / kind), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: (np.array([e.step for e in acc.Scalars(tag)]), np.array([e.value for e in acc.Scalars(tag)]))
            for tag in acc.Tags()["scalars"]}


def assert_events_are_the_rows(run_dir, kinds) -> None:
    rows = read_metrics(run_dir)
    assert set(rows) == set(kinds)
    for kind in kinds:
        got = events(run_dir, kind)
        assert set(got) == set(METRICS)  # every column of metrics.csv, the loss among them
        for tag in METRICS:
            steps, values = got[tag]
            assert np.array_equal(steps, rows[kind]["episode"]), (kind, tag)  # each episode once, in order
            # metrics.csv writes 6 significant digits, the events float32: the same numbers to 1e-5
            np.testing.assert_allclose(values, rows[kind][tag], rtol=1e-5, atol=1e-6, equal_nan=True,
                                       err_msg=f"{kind}.{tag}")


def test_the_events_tensorboard_reads_are_metrics_csv(tmp_path):
    out = tmp_path / "run"
    assert experiment.run(experiment.resolve(TINY, episodes=200), out) is True
    assert_events_are_the_rows(out, ("tabular", "dqn"))
    loss = events(out, "dqn")["loss"][1]
    assert np.isfinite(loss).any() and (loss[np.isfinite(loss)] > 0).all()  # the DQN's TD loss once it learns


def test_the_encoding_is_tensorboards_byte_for_byte():
    rnd = np.random.default_rng(0)
    steps = np.array([0, 1, 5, 127, 128, 300, 16_383, 16_384, 2_097_152, 10**12])
    values = rnd.normal(size=(len(steps), len(METRICS))) * 10.0 ** rnd.integers(-8, 8, size=(len(steps), len(METRICS)))
    values[0, 0], values[3, 2], values[4, -1] = np.nan, np.inf, -0.0
    walls = 1.79e9 + rnd.random(len(steps)) * 100
    assert loggers.encode(steps, walls, values, METRICS) == loggers.encode_with_tensorboard(steps, walls, values,
                                                                                             METRICS)
    assert loggers.encoder(METRICS) is loggers.encode


def test_the_record_checksums_are_tensorboards():
    from tensorboard.compat.tensorflow_stub.pywrap_tensorflow import masked_crc32c

    rnd = np.random.default_rng(1)
    for length in (0, 1, 8, 151):
        rows = rnd.integers(0, 256, size=(5, length), dtype=np.uint8)
        assert loggers.masked_crc(rows).tolist() == [masked_crc32c(row.tobytes()) for row in rows]


def test_without_the_logger_a_run_writes_what_it_always_wrote(tmp_path):
    off = {k: v for k, v in TINY.items() if k != "log"}
    assert experiment.run(experiment.resolve(off, agent="tabular", episodes=200), tmp_path / "off") is True
    assert experiment.run(experiment.resolve(TINY, agent="tabular", episodes=200), tmp_path / "on") is True
    assert not (tmp_path / "off" / loggers.DIR).exists()
    assert "[log]" not in (tmp_path / "off" / "config.toml").read_text()  # config.toml as before the logger
    assert "[log]\ntensorboard = true" in (tmp_path / "on" / "config.toml").read_text()
    # the logger only reads the rows: the same metrics.csv and summary, wall times apart
    assert (tmp_path / "off" / "metrics.csv").read_bytes() == (tmp_path / "on" / "metrics.csv").read_bytes()

    def summary(name):
        s = json.loads((tmp_path / name / "summary.json").read_text())
        for entry in s["learners"].values():
            entry.pop("wall_time_s")
        s.pop("config", None)
        return s

    assert summary("off") == summary("on")


def test_a_resumed_run_holds_each_step_once(tmp_path, monkeypatch):
    monkeypatch.setitem(registry.LEARNERS, "tabular", dataclasses.replace(registry.LEARNERS["tabular"], chunk=64))
    cfg = experiment.resolve(TINY, agent="tabular", episodes=256)
    part = stopped_and_resumed(cfg, tmp_path, monkeypatch, stop_at=128)  # metrics.csv as the whole run's
    assert_events_are_the_rows(part, ("tabular",))
    whole, resumed = events(tmp_path / "whole", "tabular"), events(part, "tabular")
    for tag in METRICS:  # float32 of the same rows: equal to the whole run's, bit for bit
        assert np.array_equal(whole[tag][0], resumed[tag][0])
        assert np.array_equal(whole[tag][1], resumed[tag][1], equal_nan=True)


def test_events_past_the_checkpoint_and_a_torn_record_are_cut_on_resume(tmp_path, monkeypatch, capsys):
    """A run killed between checkpoints: its events run ahead of the checkpoint (and the last record is torn);
    the resume cuts them back to it, as metrics.csv's rows, and trains those episodes again, each step once."""
    monkeypatch.setitem(registry.LEARNERS, "tabular", dataclasses.replace(registry.LEARNERS["tabular"], chunk=64))
    cfg = experiment.resolve({**TINY, "train": {"figures": False, "checkpoint_every": 64}}, agent="tabular",
                             episodes=256)
    part = tmp_path / "part"
    real = experiment.LearnerRun.train

    def train_then_stop(self, n, **kw):
        out = real(self, n, **kw)
        if self.learner.episode == 128:
            raise KeyboardInterrupt  # a kill after the rows and events of 64 .. 127, before their checkpoint
        return out

    monkeypatch.setattr(experiment.LearnerRun, "train", train_then_stop)
    monkeypatch.setattr(experiment, "CHECKPOINT_SECONDS", 1e9)
    with pytest.raises(KeyboardInterrupt):
        experiment.run(cfg, part)
    monkeypatch.setattr(experiment.LearnerRun, "train", real)
    path = loggers.events_path(part, "tabular")
    assert loggers.cut(path, 10**9) == 128  # the events ran to episode 127, past the checkpoint at 64
    record = loggers.encode(np.array([128]), np.array([1.8e9]), np.zeros((1, len(METRICS))), METRICS)
    with path.open("ab") as fh:
        fh.write(record[:len(record) // 2])  # a torn last record, as a kill mid-write leaves
    assert experiment.resume(part) is True
    assert_events_are_the_rows(part, ("tabular",))
    assert len(events(part, "tabular")["loss"][0]) == 256


def test_asking_for_tensorboard_without_it_is_one_line(tmp_path, monkeypatch, capsys):
    def missing():
        raise ImportError("No module named 'tensorboard'")

    monkeypatch.setattr(loggers, "proto", missing)
    out = tmp_path / "run"
    assert run_train("--config", small_config(tmp_path, NO_FIGURES), "--episodes", 32, "--out", out,
                     "--tensorboard") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--tensorboard" in err and "uavbs-marl[log]" in err
    assert not out.exists()  # refused before the run directory is made
    with pytest.raises(ConfigError, match=r"log\.tensorboard.*uavbs-marl\[log\]"):
        experiment.resolve(TINY)
    # sweep and tune say so before any run (or Ray) starts
    from uavbs_marl.cli import sweep, tune

    config = small_config(tmp_path, NO_FIGURES)
    space = tmp_path / "space.toml"
    space.write_text("[tabular.alpha]\nuniform = [0.1, 0.5]\n")
    for main, argv in ((sweep.main, ["--configs", "small", "--config-dir", str(tmp_path), "--quick"]),
                       (tune.main, ["--config", str(config), "--agent", "tabular", "--space", str(space)])):
        assert main([*argv, "--out", str(tmp_path / "out"), "--tensorboard"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("error: --tensorboard") and "uavbs-marl[log]" in err
    assert not (tmp_path / "out").exists()


def test_a_bad_log_value_names_the_key(tmp_path, capsys):
    bad = small_config(tmp_path, NO_FIGURES + "[log]\ntensorboard = \"yes\"\n")
    assert run_train("--config", bad, "--out", tmp_path / "x") == 2
    err = capsys.readouterr().err
    assert "log.tensorboard" in err and "'yes'" in err
    with pytest.raises(ConfigError, match=r"log\.tensorbord"):
        experiment.resolve({**TINY, "log": {"tensorbord": True}})


def test_a_sweep_with_tensorboard_is_one_logdir(tmp_path):
    """sweep --tensorboard: every run's events in its run directory, so that `tensorboard --logdir OUT` (its
    EventMultiplexer) finds one run per run directory and learner, each the run's metrics.csv."""
    from tensorboard.backend.event_processing.plugin_event_multiplexer import EventMultiplexer

    plan = plan_with_variants(tmp_path, ("base", "reward_own"))
    out = tmp_path / "sweep"
    proc = run_command(sweep_cmd("--configs", "tiny", "--learners", "tabular", "--quick", "--episodes", 200,
                                 "--workers", 2, "--plan", plan, "--config-dir", tiny_config_dir(tmp_path / "configs"),
                                 "--out", out, "--tensorboard"))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    names = [f"tiny__tabular__{v}__s0" for v in ("base", "reward_own")]
    mux = EventMultiplexer().AddRunsFromDirectory(str(out))
    mux.Reload()
    assert sorted(mux.Runs()) == sorted(f"{name}/{loggers.DIR}/tabular" for name in names)
    for name in names:
        assert "[log]\ntensorboard = true" in (out / name / "config.toml").read_text()
        assert_events_are_the_rows(out / name, ("tabular",))


def test_train_tensorboard_writes_the_events_and_resume_keeps_the_runs_setting(tmp_path, capsys):
    out = tmp_path / "run"
    assert run_train("--config", small_config(tmp_path, NO_FIGURES), "--agent", "tabular", "--episodes", 64,
                     "--out", out, "--tensorboard") == 0
    assert_events_are_the_rows(out, ("tabular",))
    assert run_train("--resume", out, "--tensorboard") == 2  # the logger is the run's config: it stays as it began
    assert "--tensorboard" in capsys.readouterr().err


def test_a_ray_sweep_with_tensorboard_is_refused(tmp_path, capsys):
    from uavbs_marl.cli import sweep

    assert sweep.main(["--quick", "--backend", "ray", "--tensorboard", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--tensorboard" in err and "local backend" in err
    assert not (tmp_path / "out").exists()
