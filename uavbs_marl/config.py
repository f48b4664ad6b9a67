"""Experiment configuration: one TOML file, validated on load, written back into every run directory.

An experiment file has these tables; every key is optional and defaults to the paper's setup:

    [scenario]  the world (`uavbs_marl.Scenario` fields)
    [scenario.family]  optional: a family of maps drawn per seed over the rest of [scenario] (`envs.families`)
    [energy]    optional: the rotary-wing UAV's propulsion energy (`envs.energy`), with scenario.hover
    [env]       n_uavs, association, reward_sharing, observe_others
    [train]     agent, episodes, seed, device, checkpoint_every, figures
    [log]       the loggers beside metrics.csv: tensorboard (`loggers`)
    [<learner>] one per registered learner (`agents.registry`): its hyperparameters, e.g. [tabular]
                (`agents.tabular.TabularConfig`), [dqn] (`agents.dqn.DQNConfig`), [vdn], [qmix]

Hyperparameter dataclasses declare their own checks in field metadata (``check=``), so the rule
for a value lives next to the value; `from_table` applies them and refuses unknown keys.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import checkpoint, rundir
from .agents import registry
from .envs.energy import Energy
from .envs.families import DRAWN, Family, check_fits, family_from_table, with_written_preset
from .envs.scenario import Scenario
from .envs.world import ASSOCIATIONS, OBSERVATIONS, REWARD_SHARING, check_links
from .validation import (
    ConfigError,
    boolean,
    check_keys,
    dump_toml,
    from_table,
    int_in,
    one_of,
    one_of_now,
    param,
    read_toml,
    text,
    to_table,
)


@dataclass
class EnvConfig:
    n_uavs: int | None = param(None, int_in(1, 64), "UAVs; replaces the scenario's count (landing cells by the rule of Scenario.with_n_uavs)")
    association: str = param("max_snr", one_of(*ASSOCIATIONS), "max_snr: each user served by the UAV with the best large-scale gain; all: by every UAV")
    reward_sharing: str = param(
        "team", one_of(*REWARD_SHARING),
        "team: every UAV gets the total sum rate; own: the rate of the users it serves; difference: the "
        "sum rate minus the sum rate without that UAV (the rate it adds over the UAV that would serve "
        "its users instead)")
    observe_others: bool = param(False, boolean(), "append the other UAVs' positions to each observation")
    observation: str = param(
        "position", one_of(*OBSERVATIONS),
        "what each UAV observes: position, the paper's (x, y, t); map, the grid's obstacles, users, rates, UAVs and "
        "landing cell and the time left; map_centred, that map centred on the UAV (learners that read maps: dqn, "
        "ippo, mappo)")
    map_pool: int = param(128, int_in(1, 65536), "with [scenario.family]: training maps the world holds at once (a "
                                                 "family of train_maps <= map_pool: all of them)")
    map_refresh: int = param(16, int_in(0, 65536), "with [scenario.family]: maps of the pool redrawn before each "
                                                   "batch of episodes (0: the first map_pool draws throughout)")


checkpoint.register_defaults("env", EnvConfig)


def check_env(env: EnvConfig, family: Family | None) -> None:
    """The [env] table's rules across its fields and the family's (each field's own range is its `param`'s): on
    load, so that a contradiction is refused before any run directory is made, not when the first learner builds
    its pool (`envs.pool.MapPool`, which ignores map_refresh when the pool holds the whole training split)."""
    whole = family is not None and 0 < family.train_maps <= env.map_pool
    if family is not None and not whole and env.map_refresh > env.map_pool:
        raise ConfigError("env.map_refresh", env.map_refresh,
                          f"must be at most env.map_pool = {env.map_pool} (the maps of the pool redrawn before each "
                          f"batch): lower map_refresh, or raise map_pool")


@dataclass
class TrainConfig:
    agent: str = param("both", one_of_now(registry.agent_choices),
                       "which learner to train; both: the paper's two, tabular and dqn")
    episodes: int | None = param(None, int_in(1, 10**9), "episodes per learner (default: each learner's own, the paper's)")
    seed: int = param(0, int_in(0, 2**63 - 1), "seed of the environment and the learners")
    device: str = param("cpu", one_of("cpu", "cuda", "auto"), "torch device of the learners that use torch")
    checkpoint_every: int = param(0, int_in(0, 10**9), "episodes between checkpoints (0: a checkpoint every 2% of training)")
    figures: bool = param(True, boolean(), "draw fig2_trajectory.png and fig3_learning_curves.png when the run "
                                           "finishes (a sweep's runs do not: its report draws the sweep's figures; "
                                           "python -m uavbs_marl.plots RUN_DIR draws a run's later)")
    variant: str = param("-", text(80), "the sweep variant this run belongs to (a label: it changes no number; "
                                        "summary.json records it, and the report groups runs by it)")


@dataclass
class LogConfig:
    tensorboard: bool = param(False, boolean(), "also write metrics.csv's per-episode metrics (the learners' losses "
                                                "among them) as TensorBoard event files, RUN_DIR/tensorboard/<learner>/ "
                                                "(the log extra: pip install 'uavbs-marl[log]'; docs/run_directory.md)")


checkpoint.register_defaults("log", LogConfig)


@dataclass
class ExperimentConfig:
    """The resolved experiment; each registered learner's config is `learners[name]`, also `cfg.<name>`.

    With a family of maps (`family`), `template` is the scenario every map shares and `scenario` the family's
    first training map (map seed 0): what the code that needs one map (spaces, shapes) reads."""

    scenario: Scenario
    env: EnvConfig
    train: TrainConfig
    learners: dict[str, Any]
    family: Family | None = None
    template: Scenario | None = None
    log: LogConfig = field(default_factory=LogConfig)

    def __getattr__(self, name: str):
        learners = self.__dict__.get("learners")
        if learners is not None and name in learners:
            return learners[name]
        raise AttributeError(f"{type(self).__name__} has no attribute or learner table {name!r}")

    def resolved_scenario(self) -> Scenario:
        """The scenario with the env table's n_uavs applied."""
        if self.env.n_uavs is None:
            return self.scenario
        return self.scenario.with_n_uavs(self.env.n_uavs)

    def run_name(self) -> str:
        """What a run is named by in summaries and reports: its scenario's name, or for a family the family's and
        its number of training maps (`_maps10`; unlimited: none)."""
        if self.family is None:
            return self.scenario.name
        fam = self.family
        return (fam.name or self.template.name) + (f"_maps{fam.train_maps}" if fam.train_maps else "")

    def map_used(self) -> str | None:
        """With a family: the line that says which of its maps a command of one map flies (the scenario, its first
        training map), and how to fly another; None for a config of one map."""
        if self.family is None:
            return None
        fam = self.family
        return (f"map {self.scenario.name}: training map 0 of the {fam.kind} family {fam.name or self.template.name} "
                f"(another: python -m uavbs_marl.maps CONFIG --write-map SEED FILE writes it as a config of one map)")

    def learner_names(self) -> list[str]:
        """The learners train.agent selects, in the order they train."""
        return registry.learners_of(self.train.agent)

    def learner_specs(self) -> list[registry.LearnerSpec]:
        return [registry.get(name) for name in self.learner_names()]

    def scenario_table(self) -> dict[str, Any]:
        """The [scenario] table as the file gives it: with a family, the template less what the family draws, and
        the family as its [scenario.family] table. The energy model is the [energy] table, not in it."""
        if self.family is None:
            return {k: v for k, v in self.scenario.to_dict().items() if k != "energy"}
        table = {k: v for k, v in self.template.to_dict().items() if k not in DRAWN and k != "energy"}
        table["family"] = self.family.to_dict()
        return table

    def to_dict(self) -> dict[str, Any]:
        out = {"scenario": self.scenario_table(), "env": to_table(self.env), "train": to_table(self.train)}
        if self.scenario.energy is not None:  # [energy] only with an energy model
            out["energy"] = self.scenario.energy.to_dict()
        # [log] only where a logger is on: a run without one writes the config.toml and checkpoints it always wrote
        if self.log != LogConfig():
            out["log"] = to_table(self.log)
        return {**out, **{name: to_table(hyper) for name, hyper in self.learners.items()}}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(dump_toml(self.to_dict()))


def sections() -> tuple[str, ...]:
    """The tables an experiment file may have: scenario, env, train, log and one per registered learner."""
    return ("scenario", "env", "train", "log", "energy", *registry.names())


def config_from_dict(data: dict[str, Any]) -> ExperimentConfig:
    check_keys("", data, sections())
    scenario_table = data.get("scenario")
    # the [energy] table: the scenario's energy model (envs.energy); a [scenario] that is no table is refused below
    if "energy" in data and (scenario_table is None or isinstance(scenario_table, dict)):
        if isinstance(scenario_table, dict) and "energy" in scenario_table:
            raise ConfigError("scenario.energy", scenario_table["energy"], "give the energy model once, as [energy]")
        scenario_table = {**(scenario_table or {}), "energy": Energy.from_dict(data["energy"])}
    family = template = None
    if isinstance(scenario_table, dict) and "family" in scenario_table:
        table = {k: v for k, v in scenario_table.items() if k != "family"}
        family = family_from_table(scenario_table["family"], table)
        # placeholders where the family draws: every map brings its own users and obstacles
        template = Scenario.from_dict({**table, "users": [[0.5, 0.5]], "obstacles": []})
        template = family.radio(template)  # its line of sight (issue 43): the template's channel, or the statistics
        check_fits(family, template, given=scenario_table["family"])
        scenario = family.draw(template, family.train_seed(0))
    else:
        scenario = Scenario() if scenario_table is None else Scenario.from_dict(scenario_table)
    cfg = ExperimentConfig(
        scenario=scenario, family=family, template=template,
        env=from_table(EnvConfig, data.get("env"), "env"),
        train=from_table(TrainConfig, data.get("train"), "train"),
        log=from_table(LogConfig, data.get("log"), "log"),
        learners={name: from_table(spec.config, data.get(name), name) for name, spec in registry.LEARNERS.items()},
    )
    check_env(cfg.env, family)
    for name in cfg.learner_names():
        registry.check_modes(name, cfg.env)
    check_links(scenario, cfg.env.association, "env.association")  # at load time, not when a World is built
    return cfg


def load_config(path: str | Path | None = None, written: bool | None = None) -> ExperimentConfig:
    """Read and validate an experiment file; None gives the paper's defaults.

    `written`: the file is a run's config.toml, which the project wrote with every key as it then stood, so a key
    it lacks was added since, and takes the value the run ran with (`validation.absent_values`: a key's
    `before`, where a new key's default is not what earlier runs did), not today's default. None: decided by
    `is_run_config` (a config.toml beside its run's summary.json, metrics.csv or run marker)."""
    if path is None:
        return config_from_dict({})
    data = read_toml(path, "config file")
    if written or (written is None and is_run_config(path)):
        data = with_written_preset(with_absent_values(data))
    return config_from_dict(data)


def is_run_config(path: str | Path) -> bool:
    """Whether `path` is a run directory's config.toml (or an archived copy of one, with its summary.json)."""
    path = Path(path)
    return path.name == rundir.CONFIG and any(
        (path.parent / name).exists() for name in (rundir.SUMMARY, rundir.METRICS, rundir.MARKER))


def with_absent_values(data: dict[str, Any]) -> dict[str, Any]:
    """A written config's tables with each missing key set to what it meant when written (`load_config`): the
    table of `checkpoint.register_defaults`, which a checkpoint's config is compared through."""
    return {section: checkpoint.with_absent_values(section, table) for section, table in data.items()}
