"""A learner added from outside the package: registered here, in the test only, and then trained,
checkpointed, resumed, evaluated and reported through the CLIs without touching another file.

The toy is random search: episode e flies the random moves drawn from (seed, e), and the policy replays
the best flight found so far. Its state (three numbers) is an npz checkpoint.
"""

import json
import os
import signal
from dataclasses import dataclass

import numpy as np
import pytest
from helpers import run_train, small_config

from uavbs_marl import checkpoint, report, rundir
from uavbs_marl.agents import registry
from uavbs_marl.agents.learner import METRICS
from uavbs_marl.config import load_config
from uavbs_marl.envs.rollout import rollout
from uavbs_marl.evaluate import main as evaluate_main
from uavbs_marl.experiment import MetricsFile
from uavbs_marl.plots import read_metrics
from uavbs_marl.validation import int_in, param


@dataclass
class ToyConfig:
    episodes: int = param(48, int_in(1, 10**6), "random flights tried")


def flight(seed: int, episode: int, T: int, N: int) -> np.ndarray:
    return np.random.default_rng([seed, episode]).integers(0, 4, size=(T, N))


class RandomSearch:
    def __init__(self, scenario, cfg, env, seed):
        self.scenario, self.cfg, self.env, self.seed = scenario, cfg, env, seed
        self.episode, self.best_episode, self.best_score = 0, -1, -np.inf

    def train(self, n_episodes, should_stop=None):
        T, N = self.scenario.flight_time, self.scenario.n_uavs
        plans = np.stack([flight(self.seed, e, T, N) for e in range(self.episode, self.episode + n_episodes)])
        r = rollout(self.scenario, lambda world: plans[:, world.t], n_episodes, self.seed, self.env.association,
                    self.env.reward_sharing, expected=True)
        best = int(np.argmax(r.mean_sum_rate))
        if r.mean_sum_rate[best] > self.best_score:
            self.best_score, self.best_episode = float(r.mean_sum_rate[best]), self.episode + best
        self.episode += n_episodes
        return {"mean_sum_rate": r.mean_sum_rate, "return": r.returns.mean(axis=1), "safety": r.safety.sum(axis=1),
                "bumps": r.bumps.sum(axis=1), "collisions": r.collisions.sum(axis=1),
                "epsilon": np.ones(n_episodes), "step_size": np.zeros(n_episodes), "loss": np.full(n_episodes, np.nan)}

    def policy(self, world):
        plan = flight(self.seed, max(self.best_episode, 0), self.scenario.flight_time, self.scenario.n_uavs)
        return np.broadcast_to(plan[world.t], (world.n_envs, world.n_uavs))

    def state_dict(self):
        return {"episode": self.episode, "best_episode": self.best_episode, "best_score": self.best_score}

    def load_state_dict(self, d):
        self.episode, self.best_episode, self.best_score = int(d["episode"]), int(d["best_episode"]), d["best_score"]


@pytest.fixture
def toy():
    """The toy registered for this test only (unregistered after: the registry, its checkpoint format and its
    run-directory file)."""
    yield registry.register(registry.LearnerSpec(
        "toy", ToyConfig, lambda scenario, hyper, env, seed, device: RandomSearch(scenario, hyper, env, seed),
        chunk=16, checkpoint="npz", label="random search (toy)", color="tab:gray"))
    registry.unregister("toy")


@pytest.mark.slow
def test_a_registered_learner_trains_resumes_evaluates_and_reports_through_the_clis(toy, tmp_path, monkeypatch,
                                                                                     capsys):
    cfg = small_config(tmp_path)
    full, part = tmp_path / "runs" / "full", tmp_path / "runs" / "part"
    assert run_train("--config", cfg, "--agent", "toy", "--out", full) == 0
    assert load_config(full / "config.toml").toy == ToyConfig()  # its [toy] table, resolved
    assert (full / "toy.npz").exists() and (full / "fig2_trajectory.png").exists()
    summary = json.loads((full / "summary.json").read_text())["learners"]["toy"]
    assert summary["finished"] and summary["episodes"] == 48
    metrics = read_metrics(full)["toy"]
    assert np.array_equal(metrics["episode"], np.arange(48)) and set(METRICS) <= set(metrics)
    assert summary["mean_sum_rate"] == pytest.approx(metrics["mean_sum_rate"].max())  # the best flight, replayed

    # interrupted after its second chunk, then resumed: the same run, bit for bit
    append = MetricsFile.append

    def stop_after(self, kind, first, m):
        append(self, kind, first, m)
        if first == 16:
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(MetricsFile, "append", stop_after)
    assert run_train("--config", cfg, "--agent", "toy", "--out", part) == 130
    monkeypatch.setattr(MetricsFile, "append", append)
    assert json.loads((part / "summary.json").read_text())["learners"]["toy"]["episodes"] == 32
    assert run_train("--resume", part) == 0
    assert (part / "metrics.csv").read_bytes() == (full / "metrics.csv").read_bytes()
    config = load_config(full / "config.toml").to_dict()
    (a, _), (b, _) = checkpoint.load(full, "toy", config), checkpoint.load(part, "toy", config)
    assert a == b

    capsys.readouterr()
    assert evaluate_main([str(full), "--episodes", "20"]) == 0
    policies = json.loads((full / "evaluation.json").read_text())["policies"]
    assert "toy (48 episodes)" in policies and policies["toy (48 episodes)"]["episodes"] == 20

    assert report.main([str(tmp_path / "runs")]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if "| toy |" in line]
    assert len(rows) == 1 and "| 2 | 48 |" in rows[0]  # both runs, one group: the same config and modes


def test_the_registered_learner_is_everywhere_a_learner_is_named(toy):
    from uavbs_marl import docs, train
    from uavbs_marl.config import config_from_dict, sections

    assert "toy" in sections() and "toy" in registry.agent_choices()
    assert train.parse_args(["--agent", "toy"]).agent == "toy"
    assert "**[toy]**" in docs.config_reference()
    cfg = config_from_dict({"train": {"agent": "toy"}, "toy": {"episodes": 5}})
    assert cfg.toy.episodes == 5 and cfg.learner_names() == ["toy"]
    assert registry.learners_of("both") == ["tabular", "dqn"]  # not one of the paper's pair
    with pytest.raises(ValueError, match="registered already"):
        registry.register(toy)


def test_the_toy_is_gone_after_its_test():
    assert "toy" not in registry.LEARNERS and "toy" not in checkpoint.FORMATS
    assert "toy" not in rundir.CHECKPOINT_FILES and "toy.npz" not in rundir.run_files()
