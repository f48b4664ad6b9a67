"""Experiment configuration: one TOML file, validated on load, written back into every run directory.

An experiment file has up to five tables; every key is optional and defaults to the paper's setup:

    [scenario]  the world (`uavbs_marl.Scenario` fields)
    [env]       n_uavs, association, reward_sharing, observe_others
    [train]     agent, episodes, seed, device, checkpoint_every
    [tabular]   the Q-table learner's hyperparameters (`agents.tabular.TabularConfig`)
    [dqn]       the Q-net learner's hyperparameters (`agents.dqn.DQNConfig`)

Hyperparameter dataclasses declare their own checks in field metadata (``check=``), so the rule
for a value lives next to the value; `from_table` applies them and refuses unknown keys.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w

from .scenario import Scenario
from .validation import (  # noqa: F401  (the rules are re-exported for the learners' configs)
    ConfigError,
    boolean,
    check_keys,
    float_in,
    int_in,
    one_of,
    param,
    read_toml,
)


def from_table(cls, data: dict[str, Any] | None, section: str):
    """Build dataclass `cls` from a TOML table, validating every value and refusing unknown keys."""
    if data is None:
        data = {}
    names = [f.name for f in dataclasses.fields(cls)]
    check_keys(section, data, names)  # also refuses a table given as a list or a number (`env = [1, 2]`)
    data = dict(data)
    values = {}
    for f in dataclasses.fields(cls):
        v = data.get(f.name, f.default)
        check = f.metadata.get("check")
        # None means "unset" only where it is the default (TOML has no null; a dict may pass one)
        unset = v is None and f.default is None
        values[f.name] = check(f"{section}.{f.name}", v) if check is not None and not unset else v
    return cls(**values)


def to_table(obj) -> dict[str, Any]:
    """A dataclass as a TOML table (None values are left out: TOML has no null)."""
    return {k: v for k, v in dataclasses.asdict(obj).items() if v is not None}


@dataclass
class EnvConfig:
    n_uavs: int | None = param(None, int_in(1, 64), "UAVs; replaces the scenario's count (landing cells by the rule of Scenario.with_n_uavs)")
    association: str = param("max_snr", one_of("max_snr", "all"), "max_snr: each user served by the UAV with the best large-scale gain; all: by every UAV")
    reward_sharing: str = param(
        "team", one_of("team", "own", "difference"),
        "team: every UAV gets the total sum rate; own: the rate of the users it serves; difference: the "
        "sum rate minus the sum rate without that UAV (the rate it adds over the UAV that would serve "
        "its users instead)")
    observe_others: bool = param(False, boolean(), "append the other UAVs' positions to each observation")


@dataclass
class TrainConfig:
    agent: str = param("both", one_of("tabular", "dqn", "both"), "which learners to train")
    episodes: int | None = param(None, int_in(1, 10**9), "episodes per learner (default: each learner's own, the paper's)")
    seed: int = param(0, int_in(0, 2**63 - 1), "seed of the environment and the learners")
    device: str = param("cpu", one_of("cpu", "cuda", "auto"), "torch device for the DQN")
    checkpoint_every: int = param(0, int_in(0, 10**9), "episodes between checkpoints (0: a checkpoint every 2% of training)")


@dataclass
class ExperimentConfig:
    scenario: Scenario
    env: EnvConfig
    train: TrainConfig
    tabular: Any
    dqn: Any

    def resolved_scenario(self) -> Scenario:
        """The scenario with the env table's n_uavs applied."""
        if self.env.n_uavs is None:
            return self.scenario
        return self.scenario.with_n_uavs(self.env.n_uavs)

    def to_dict(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario.to_dict(),
            "env": to_table(self.env),
            "train": to_table(self.train),
            "tabular": to_table(self.tabular),
            "dqn": to_table(self.dqn),
        }

    def save(self, path: str | Path) -> None:
        Path(path).write_text(dump_toml(self.to_dict()))


SECTIONS = ("scenario", "env", "train", "tabular", "dqn")


def config_from_dict(data: dict[str, Any]) -> ExperimentConfig:
    from .agents.dqn import DQNConfig
    from .agents.tabular import TabularConfig

    check_keys("", data, SECTIONS)
    scenario_table = data.get("scenario")
    scenario = Scenario() if scenario_table is None else Scenario.from_dict(scenario_table)
    return ExperimentConfig(
        scenario=scenario,
        env=from_table(EnvConfig, data.get("env"), "env"),
        train=from_table(TrainConfig, data.get("train"), "train"),
        tabular=from_table(TabularConfig, data.get("tabular"), "tabular"),
        dqn=from_table(DQNConfig, data.get("dqn"), "dqn"),
    )


def load_config(path: str | Path | None = None) -> ExperimentConfig:
    """Read and validate an experiment file; None gives the paper's defaults."""
    if path is None:
        return config_from_dict({})
    return config_from_dict(read_toml(path, "config file"))


def dump_toml(data: dict[str, Any]) -> str:
    """TOML text; floats are written so that reading them back gives the same float."""
    _check_finite(data, "")
    return tomli_w.dumps(data, multiline_strings=False)


def _check_finite(data, where):
    if isinstance(data, dict):
        for k, v in data.items():
            _check_finite(v, f"{where}.{k}" if where else k)
    elif isinstance(data, (list, tuple)):
        for i, v in enumerate(data):
            _check_finite(v, f"{where}[{i}]")
    elif isinstance(data, float) and not math.isfinite(data):
        raise ConfigError(where, data, "must be finite to be written")
