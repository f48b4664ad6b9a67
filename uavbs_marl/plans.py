"""The sweep's plan: what runs, as data. configs/sweep.toml read and validated (`load_plan`, a `SweepPlan`), the
runs it makes (`plan`, `plan_gap`, `plan_goal`, `plan_paper30`: `Run`s, chained where one needs another's result)
and each run's resolved config (`write_config`). Nothing here starts a process: `executor` runs the runs,
`sweep` is the command line.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

from .agents import registry
from .config import config_from_dict, load_config, sections
from .validation import ConfigError, check_bool, check_int, check_keys, check_str, read_toml

ROOT = Path(__file__).resolve().parent.parent
PLAN_FILE = ROOT / "configs" / "sweep.toml"
MODES = ("default", "quick")
GOAL = "goal"  # the variant name of the goal runs: each learner's one multi-UAV setting ([goal] in the plan)


@dataclass(frozen=True)
class Ablation:
    config: str
    learner: str
    changes: dict


@dataclass(frozen=True)
class SweepPlan:
    """configs/sweep.toml, validated: what the sweep runs (see the file for the meaning of each key)."""

    configs: tuple[str, ...]
    quick_configs: tuple[str, ...]
    learners: tuple[str, ...]
    multi_uav_only: tuple[str, ...]
    episodes: dict  # mode -> learner -> episodes
    variants: dict  # name -> {table: {key: value}}
    gap_variants: dict
    gap_only: dict  # gap variant -> the learners it runs for
    gap_episodes: dict
    ablations: dict  # name -> Ablation
    paper30: dict  # config, learner, rival, episodes {mode: n}
    goal_configs: tuple[str, ...] = ()
    goal_settings: dict | None = None  # learner -> {table: {key: value}}: its one setting for multi-UAV configs
    goal_episodes: dict | None = None  # mode -> learner -> episodes
    run_figures: bool = False  # each run draws its own figures (train.figures), as a lone train does
    run_tensorboard: bool = False  # each run writes TensorBoard's events too (log.tensorboard: sweep --tensorboard)

    def changes(self, variant: str, learner: str | None = None) -> dict:
        """The tables a variant changes (the paper30 chain's variants change none); the goal variant's
        depend on the learner."""
        if variant == GOAL:
            return self.goal_settings[learner]
        if variant in self.ablations:
            return self.ablations[variant].changes
        return {**self.variants, **self.gap_variants}.get(variant, {})


NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*(\.[A-Za-z0-9_-]+)*")


def name_problem(name: str) -> str | None:
    """Why `name` is no config (or learner) name, or None: a name is one harmless path component (letters, digits,
    '-', '_', single inner dots), never a path: the runs and _configs/ of a name go directly under --out."""
    if not NAME.fullmatch(name):
        return "must be a name (letters, digits, '-', '_'), not a path"
    return None


def _names(where: str, value, allowed=None) -> tuple[str, ...]:
    if not isinstance(value, list) or not value:
        raise ConfigError(where, value, "must be a non-empty list of names")
    for i, v in enumerate(value):
        check_str(f"{where}[{i}]", v, 100)
        if name_problem(v):
            raise ConfigError(f"{where}[{i}]", v, name_problem(v))
        if allowed is not None and v not in allowed:
            raise ConfigError(f"{where}[{i}]", v, "must be one of " + ", ".join(allowed))
    return tuple(value)


def _name(where: str, value) -> str:
    return _names(where, [value])[0] if isinstance(value, str) else check_str(where, value, 100)


def _learner_names(where: str, value) -> tuple[str, ...]:
    return _names(where, value, registry.names())


def _table(where: str, value, keys=None) -> dict:
    if not isinstance(value, dict):
        raise ConfigError(where, value, "must be a table")
    if keys is not None:
        check_keys(where, value, keys)
    return value


def _variants(where: str, value) -> dict:
    """{name: {table: {key: value}}}; the tables are those of an experiment file (their values are
    checked when a run's config is written, as every config's)."""
    out = {}
    for name, changes in _table(where, value).items():
        check_keys(f"{where}.{name}", _table(f"{where}.{name}", changes), sections())
        for section, values in changes.items():
            _table(f"{where}.{name}.{section}", values)
        out[name] = changes
    return out


def _episodes(where: str, value, learners) -> dict:
    out = {}
    for mode in MODES:
        table = _table(f"{where}.{mode}", _table(where, value, MODES).get(mode), registry.names())
        missing = [name for name in learners if name not in table]
        if missing:
            raise ConfigError(f"{where}.{mode}", table, f"must give the episodes of {', '.join(missing)}")
        out[mode] = {k: check_int(f"{where}.{mode}.{k}", v, 1, 10**9) for k, v in table.items()}
    return out


def load_plan(path: Path = PLAN_FILE) -> SweepPlan:
    """Read and validate the sweep's plan; a ConfigError names the key that is wrong."""
    data = read_toml(path, "sweep plan")
    check_keys("", data, ("sweep", "episodes", "variants", "gap", "ablations", "paper30", "goal"))
    sw = _table("sweep", data.get("sweep", {}), ("configs", "quick_configs", "learners", "multi_uav_only",
                                                "run_figures"))
    configs = _names("sweep.configs", sw.get("configs"))
    quick_configs = _names("sweep.quick_configs", sw.get("quick_configs"))
    learners = _learner_names("sweep.learners", sw.get("learners"))
    multi_uav_only = _learner_names("sweep.multi_uav_only", sw["multi_uav_only"]) if "multi_uav_only" in sw else ()
    run_figures = check_bool("sweep.run_figures", sw.get("run_figures", False))
    episodes = _episodes("episodes", data.get("episodes"), learners)
    variants = _variants("variants", data.get("variants", {"base": {}}))
    gap = _table("gap", data.get("gap", {}), ("only", "episodes", "variants"))
    gap_variants = _variants("gap.variants", gap.get("variants", {}))
    gap_only = {}
    for name, only in _table("gap.only", gap.get("only", {}), list(gap_variants)).items():
        gap_only[name] = _learner_names(f"gap.only.{name}", only)
    ablations = {}
    for name, a in _table("ablations", data.get("ablations", {})).items():
        a = _table(f"ablations.{name}", a, ("config", "learner", "changes"))
        ablations[name] = Ablation(_name(f"ablations.{name}.config", a.get("config")),
                                   _learner_names(f"ablations.{name}.learner", [a.get("learner")])[0],
                                   _variants("ablations", {name: a.get("changes", {})})[name])
    # the gap runs the learners that have episodes here; the ablations' learners must have them
    gap_episodes = _episodes("gap.episodes", gap.get("episodes", {"default": {}, "quick": {}}),
                             sorted({a.learner for a in ablations.values()}))
    p30 = _table("paper30", data.get("paper30"), ("config", "learner", "rival", "episodes"))
    paper30 = {"config": _name("paper30.config", p30.get("config")),
               "learner": _learner_names("paper30.learner", [p30.get("learner")])[0],
               "rival": _learner_names("paper30.rival", [p30.get("rival")])[0],
               "episodes": {m: check_int(f"paper30.episodes.{m}", _table("paper30.episodes", p30.get("episodes"),
                                                                         MODES).get(m), 1, 10**9) for m in MODES}}
    goal = _table("goal", data.get("goal", {}), ("configs", "settings", "episodes"))
    goal_settings = _variants("goal.settings", goal.get("settings", {}))
    check_keys("goal.settings", goal_settings, registry.names())
    for learner, changes in goal_settings.items():
        if not accepts(learner, changes):
            raise ConfigError(f"goal.settings.{learner}", changes, f"must be a setting that {learner} accepts "
                              "(its reward modes; observe_others only for learners that read it)")
    goal_configs = _names("goal.configs", goal["configs"]) if "configs" in goal else ()
    goal_episodes = _episodes("goal.episodes", goal.get("episodes", {"default": {}, "quick": {}}), list(goal_settings))
    clash = [v for v in (*variants, *gap_variants, *ablations) if v == GOAL]
    if clash:
        raise ConfigError("variants", GOAL, "is the name of the goal runs: give the variant another name")
    return SweepPlan(configs, quick_configs, learners, multi_uav_only, episodes, variants, gap_variants, gap_only,
                     gap_episodes, ablations, paper30, goal_configs, goal_settings, goal_episodes, run_figures)


@dataclass
class Run:
    config: str
    learner: str
    variant: str
    seed: int
    episodes: int  # 0: as many as fit in the wall time of the run named by `after` (episodes_in_wall_time)
    after: tuple[str, ...] = ()  # runs whose results this one needs

    @property
    def name(self) -> str:
        return f"{self.config}__{self.learner}__{self.variant}__s{self.seed}"


def applies(learner: str, variant: str, changes: dict) -> bool:
    """Whether a variant changes anything for this learner: one that only sets other learners' tables (`shared`
    for a learner whose networks are shared by default, the PPO learners) would be its base run again."""
    learners = registry.names()
    return variant == "base" or any(section not in learners or section == learner for section in changes)


def accepts(learner: str, changes: dict) -> bool:
    """Whether a learner can run a variant: it reads observe_others if the variant sets it, and learns
    from the variant's reward mode."""
    spec = registry.get(learner)
    env = changes.get("env", {})
    if env.get("observe_others") and not spec.observe_others:
        return False
    return env.get("reward_sharing", "team") in spec.reward_sharing


def plan_paper30(seeds: int, mode: str, sp: SweepPlan | None = None) -> list[list[Run]]:
    """Per seed, a chain: the learner (DQN) for its episodes -> the rival (table) for as many -> the rival
    for the learner's wall time."""
    p = (sp or load_plan()).paper30
    n = p["episodes"][mode]
    chains = []
    for s in range(seeds):
        first = Run(p["config"], p["learner"], "base", s, n)
        same = Run(p["config"], p["rival"], "same_episodes", s, n)
        wall = Run(p["config"], p["rival"], "same_wall_time", s, 0, after=(first.name, same.name))
        chains.append([first, same, wall])
    return chains


def plan_gap(configs, seeds: int, mode: str, learners=None, sp: SweepPlan | None = None) -> list[Run]:
    sp = sp or load_plan()
    learners = sp.learners if learners is None else learners
    runs = [Run(c, learner, v, s, sp.gap_episodes[mode][learner])
            for c in configs for learner in learners for v, changes in sp.gap_variants.items() for s in range(seeds)
            if learner in sp.gap_only.get(v, learners) and accepts(learner, changes)
            and learner in sp.gap_episodes[mode]]
    runs += [Run(a.config, a.learner, v, s, sp.gap_episodes[mode][a.learner])
             for v, a in sp.ablations.items() if a.learner in learners for s in range(seeds)]
    return runs


def plan_goal(configs, seeds: int, mode: str, learners=None, sp: SweepPlan | None = None,
              n_uavs: dict[str, int] | None = None) -> list[Run]:
    """Each learner's one multi-UAV setting ([goal] in the plan) on every config and seed, all named
    variant "goal"; the plan's multi_uav_only learners skip single-UAV configs as in `plan`."""
    sp = sp or load_plan()
    learners = sp.learners if learners is None else learners
    return [Run(c, learner, GOAL, s, sp.goal_episodes[mode][learner])
            for c in configs for learner in learners if learner in sp.goal_settings
            if not (learner in sp.multi_uav_only and n_uavs is not None and n_uavs[c] < 2)
            for s in range(seeds)]


def plan(configs, seeds: int, mode: str, learners=None, sp: SweepPlan | None = None,
         n_uavs: dict[str, int] | None = None) -> list[Run]:
    """Every variant on every config, for each learner (that accepts it) and seed. `n_uavs`: each config's
    UAV count, for the plan's multi_uav_only learners (not given: every config counts as multi-UAV)."""
    sp = sp or load_plan()
    learners = sp.learners if learners is None else learners
    runs = []
    for c in configs:
        for learner in learners:
            if learner in sp.multi_uav_only and n_uavs is not None and n_uavs[c] < 2:
                continue
            for variant, changes in sp.variants.items():
                if not accepts(learner, changes) or not applies(learner, variant, changes):
                    continue
                for s in range(seeds):
                    runs.append(Run(c, learner, variant, s, sp.episodes[mode][learner]))
    return runs


def run_table(run: Run, config_dir: Path, sp: SweepPlan | None = None) -> dict:
    """The experiment a run trains, as the tables of its config file: its config with the plan's changes of its
    variant and learner, its learner, seed, variant and episodes (a run planned with 0 episodes, whose count its
    chain's earlier runs decide, keeps its learner's own until then)."""
    data = load_config(config_dir / f"{run.config}.toml").to_dict()
    sp = sp or load_plan()
    for section, values in sp.changes(run.variant, run.learner).items():
        data[section].update(values)
    data["train"].update({"agent": run.learner, "seed": run.seed, "variant": run.variant, "figures": sp.run_figures})
    if getattr(sp, "run_tensorboard", False):  # (a plan of tune's or benchmarl's has no such field: off)
        data["log"] = {"tensorboard": True}
    if run.episodes:
        data[run.learner]["episodes"] = run.episodes
    return data


def write_config(run: Run, config_dir: Path, run_dir: Path, sp: SweepPlan | None = None) -> Path:
    data = run_table(run, config_dir, sp)
    data[run.learner]["episodes"] = run.episodes
    # Beside the run directory, not in it: train --force would replace the run directory's contents.
    path = run_dir.parent / "_configs" / f"{run_dir.name}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")  # renamed into place: never half a file
    config_from_dict(data).save(tmp)
    os.replace(tmp, path)
    return path


def episodes_in_wall_time(run: Run, out: Path) -> int:
    """The episodes of a run planned with 0 (paper30's third), from its chain's finished runs in out: those of the
    rival (the table) that fit in the learner's (the DQN's) wall time, at the rival's measured time per episode.
    Each run's learner is what its summary.json says it is ("run"), not parsed from its name."""
    def learner_entry(name: str) -> dict:
        summary = json.loads((out / name / "summary.json").read_text())
        return summary["learners"][summary["run"]["learners"][0]]

    first, same = run.after
    wall = learner_entry(first)["wall_time_s"]
    tab = learner_entry(same)
    per_episode = tab["wall_time_s"] / tab["episodes"]
    return max(1, int(wall / per_episode))
