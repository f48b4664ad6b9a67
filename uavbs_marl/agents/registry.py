"""The learners the CLIs know: one registry, name -> `LearnerSpec`.

The trainer, the evaluator, the config, the checkpoints, the sweep, the report, the plots, the docs and
the resource estimates loop over `LEARNERS`; none of them names a learner. Adding a learner is one
module (its config dataclass and a class that follows `agents.learner.Learner`) and one `register`:

    register(LearnerSpec(name="mine", config=MyConfig, build=build_mine, chunk=512, checkpoint="npz",
                         label="my learner", color="tab:purple"))

`build(scenario, hyper, env, seed, device)` makes the learner from the resolved scenario, its config
(`[mine]` table), the `[env]` table, the seed and the torch device. A package outside this repository
adds one through the entry-point group ``uavbs_marl.learners``, whose entries load to a `LearnerSpec`
(or a function returning one); they are registered when this module is imported.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from .. import checkpoint, resources
from ..envs.pool import MapPool
from ..envs.world import GLOBAL_MAP_CHANNELS, REWARD_SHARING, observation_size
from ..validation import ConfigError
from .hyperparams import BCConfig, DAggerConfig, DQNConfig, IPPOConfig, MAPPOConfig, QMIXConfig, VDNConfig
from .learner import Learner
from .tabular import TabularConfig, TabularLearner

ENTRY_POINT_GROUP = "uavbs_marl.learners"
DEFAULT_PAIR = "both"  # --agent both: the learners of the paper (spec.default)
# Checkpoint payload formats: "npz" for state dicts of numpy arrays and numbers, "torch" for ones
# holding tensors and generator states; the file is <name>.<extension>.
CHECKPOINT_FORMATS = {"npz": ("npz", checkpoint.npz_encode, checkpoint.npz_decode),
                      "torch": ("pt", checkpoint.torch_encode, checkpoint.torch_decode)}


def _no_memory(scenario, hyper, env) -> dict[str, int]:
    return {}


@dataclass(frozen=True)
class LearnerSpec:
    """What the CLIs need to know of a learner.

    name: the `--agent` value, the TOML table `[name]`, the checkpoint file's stem and metrics.csv's
        learner column.
    config: the dataclass of its hyperparameters (fields made with `validation.param`, one of them
        `episodes`).
    build: (scenario, hyper, env, seed, device) -> a `Learner`.
    chunk: at most this many episodes between progress updates (and checkpoint opportunities).
    checkpoint: "npz" or "torch" (`CHECKPOINT_FORMATS`).
    label, color: its name and colour in the figures and the report.
    reward_sharing: the env.reward_sharing modes it learns from; any other is refused on load.
    observe_others: whether it reads env.observe_others (the sweep's observe_others variant runs only
        for those that do; the others ignore the flag).
    stops_inside: train() asks should_stop within a chunk (else the trainer keeps chunks to ~1 s).
    maps: reads map observations (env.observation) and flies a family's maps: its build then takes the keyword
        `pool`, the `envs.pool.MapPool` of a [scenario.family] (None for one map).
    default: one of the paper's learners, trained by `--agent both`.
    uses_device: runs on train.device (torch), so a missing CUDA device is refused before training.
    memory: (scenario, hyper, env) -> bytes by part while it trains (`resources.check_experiment`).
    describe: (part, hyper, scenario) -> (field, value, advice) for a part of `memory` too large, or None.
    policy_memory: (episodes, n_uavs, hyper, observe_others) -> bytes of its greedy policy's temporaries.
    summary: (learner, cfg) -> extra entries of its summary.json record.
    expert: learns from an expert: its build then takes the keyword `expert`, a factory (n_uavs, association) ->
        expert (`references.experts.make_expert`), which the library layer passes (`experiment.make_learner`:
        agents/ never import references/); None where the learner is built only to fly or be evaluated.
    """

    name: str
    config: type
    build: Callable[..., Learner]
    chunk: int
    checkpoint: str
    label: str
    color: str | None = None
    reward_sharing: tuple[str, ...] = REWARD_SHARING
    observe_others: bool = True
    stops_inside: bool = True
    maps: bool = False
    default: bool = False
    uses_device: bool = False
    memory: Callable[[Any, Any, Any], dict[str, int]] = _no_memory
    describe: Callable[[str, Any, Any], tuple[str, Any, str] | None] | None = None
    policy_memory: Callable[[int, int, Any, bool], int] = resources.table_policy_bytes
    summary: Callable[[Any, Any], dict] | None = None
    expert: bool = False
    extra: dict = field(default_factory=dict, compare=False)  # room for a plugin's own notes


LEARNERS: dict[str, LearnerSpec] = {}


def register(spec: LearnerSpec, replace: bool = False) -> LearnerSpec:
    """Add a learner (with its checkpoint format); `replace` allows re-registering a name."""
    if not isinstance(spec, LearnerSpec):
        raise TypeError(f"register takes a LearnerSpec, got {type(spec).__name__}")
    if spec.name in LEARNERS and not replace:
        raise ValueError(f"a learner named {spec.name!r} is registered already")
    if spec.name in ("scenario", "env", "train", "log", DEFAULT_PAIR) or not spec.name.replace("_", "").isalnum() \
            or spec.name != spec.name.lower():
        raise ValueError(f"learner name {spec.name!r}: must be lower-case letters, digits and _, and not a "
                         f"table of its own (scenario, env, train, log) or {DEFAULT_PAIR!r}")
    if spec.checkpoint not in CHECKPOINT_FORMATS:
        raise ValueError(f"checkpoint = {spec.checkpoint!r}: must be one of {', '.join(CHECKPOINT_FORMATS)}")
    ext, encode, decode = CHECKPOINT_FORMATS[spec.checkpoint]
    checkpoint.register(spec.name, f"{spec.name}.{ext}", encode, decode)
    # a checkpoint written before one of its settings existed compares as that setting's default
    checkpoint.register_defaults(spec.name, spec.config)
    LEARNERS[spec.name] = spec
    return spec


def unregister(name: str) -> None:
    """Remove learner `name` and its checkpoint format (the inverse of `register`; a plugin's tests use it)."""
    LEARNERS.pop(name, None)
    checkpoint.unregister(name)


def get(name: str) -> LearnerSpec:
    return LEARNERS[name]


def names() -> tuple[str, ...]:
    return tuple(LEARNERS)


def agent_choices() -> tuple[str, ...]:
    """The values of train.agent / --agent: every learner, and the paper's pair."""
    return (*LEARNERS, DEFAULT_PAIR)


def learners_of(agent: str) -> list[str]:
    """The learners that train.agent = `agent` trains, in registration order."""
    if agent == DEFAULT_PAIR:
        return [s.name for s in LEARNERS.values() if s.default]
    return [agent]


def make_learner(name: str, cfg, expert: Callable[[int, str], Any] | None = None) -> Learner:
    """Learner `name` of an `ExperimentConfig`, fresh. `expert`: the factory of the expert a learner that learns
    from one is given (`LearnerSpec.expert`; the library layer passes references.experts.make_expert)."""
    env, spec = cfg.env, LEARNERS[name]
    extra = {}
    if spec.maps:
        extra["pool"] = None if cfg.family is None else MapPool(cfg.family, cfg.template, env.map_pool,
                                                                env.map_refresh, cfg.train.seed)
    if spec.expert:
        extra["expert"] = expert
    return spec.build(cfg.resolved_scenario(), getattr(cfg, name), env, cfg.train.seed, cfg.train.device, **extra)


def check_modes(name: str, env) -> None:
    """Refuse env modes learner `name` cannot learn from, naming the field."""
    spec = LEARNERS[name]
    if env.reward_sharing not in spec.reward_sharing:
        raise ConfigError("env.reward_sharing", env.reward_sharing,
                          f"{name} learns from {' or '.join(repr(m) for m in spec.reward_sharing)} rewards only")


def check_device(cfg, flag: str) -> None:
    """Refuse `cuda` on a machine without a GPU before anything is trained or written."""
    if cfg.train.device == "cuda" and any(LEARNERS[k].uses_device for k in learners_of(cfg.train.agent)) \
            and not cuda_available():
        raise ConfigError(flag, "cuda", "no CUDA device is available on this machine (torch.cuda.is_available() "
                                        "is False): use cpu or auto")


def cuda_available() -> bool:
    import torch  # only where a torch learner asks for cuda: see torch_learner

    return torch.cuda.is_available()


def torch_learner(module: str, name: str) -> type:
    """The learner class `name` of agents/<module>.py, imported when a learner is built: the torch learners'
    modules load torch, 1.7 s of start-up here that a table's run, a sweep's driver, the report and the docs
    would pay for nothing (their hyperparameters are in hyperparams.py, which does not import torch)."""
    return getattr(importlib.import_module(f"{__package__}.{module}"), name)


def load_plugins() -> list[str]:
    """Register the learners of installed packages' ``uavbs_marl.learners`` entry points; their names.
    A plugin that fails to load is reported (a warning) and skipped: the others still work."""
    added = []
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            obj = ep.load()
            spec = obj if isinstance(obj, LearnerSpec) else obj()
            register(spec)
        except Exception as err:  # a third party's code: anything can be raised
            warnings.warn(f"learner plugin {ep.name!r} ({ep.value}) not registered: {type(err).__name__}: {err}",
                          stacklevel=2)
            continue
        added.append(spec.name)
    return added


# ---------------------------------------------------------------------------------------------- entries


def _tabular(scenario, hyper, env, seed, device):
    return TabularLearner(scenario, hyper, env.association, env.reward_sharing, seed=seed)


def _tabular_summary(learner, cfg) -> dict:
    x, y = cfg.scenario.landing[0]
    return {"q_start": [float(q) for q in learner.q_values(0, int(x), int(y), 0)]}


def _tabular_describe(part, hyper, scenario):
    if part.startswith("Q-tables"):
        return "scenario.flight_time", scenario.flight_time, "use a smaller map or a shorter flight (tables: N W H T 4)"
    return None


def _torch_build(module: str, name: str, **extra):
    """The build of a torch learner, agents/<module>.py's class `name`: every one takes the world's modes, the
    observation flag, the seed and the device (and `extra`, PPO's centralised critic)."""
    def build(scenario, hyper, env, seed, device, **given):
        if "pool" in given:  # a learner that reads maps: the observation and the family's pool (and an expert)
            given["observation"] = env.observation
        return torch_learner(module, name)(scenario, hyper, env.association, env.reward_sharing, env.observe_others,
                                           seed=seed, device=device, **extra, **given)

    return build


def _q_net_describe(section: str):
    def describe(part, hyper, scenario):
        if "replay memory" in part:
            return f"{section}.replay_size", hyper.replay_size, "use a smaller replay memory"
        if "mixer" in part:
            return (f"{section}.hypernet_hidden", hyper.hypernet_hidden,
                    "use a smaller mixer (hypernet_hidden, mixing_embed: W1 alone has about hypernet_hidden x "
                    "n_uavs x mixing_embed weights)")
        return f"{section}.n_envs", hyper.n_envs, "use fewer environments (n_envs) or a smaller network (hidden)"

    return describe


def _q_net_memory(label: str, chunk: int, team: bool = False, states: bool = False):
    """dqn_bytes for a Q-net learner; value decomposition stores one team reward per row (and, for
    QMIX, the global states before and after: 2 N + 1 floats each)."""
    def memory(scenario, hyper, env):
        row = None
        if team:
            N, D = scenario.n_uavs, resources.observation_dim(scenario.n_uavs, env.observe_others)
            row = 8 * N * D + 8 * N + 8 + (8 * (2 * N + 1) if states else 0)
        view = getattr(env, "observation", "position")
        D = observation_size(scenario.n_uavs, env.observe_others, view, scenario.width, scenario.height)
        parts = resources.dqn_bytes(scenario, hyper, env.observe_others, chunk, label, row, D)
        if states:  # QMIX: its mixer's hypernetworks grow as hypernet_hidden x n_uavs x mixing_embed
            parts.update(resources.qmix_mixer_bytes(scenario.n_uavs, hyper, label))
        return parts

    return memory


def _q_net_policy(episodes, n_uavs, hyper, observe_others):
    return resources.q_net_policy_bytes(episodes, n_uavs, hyper, observe_others)


def _ppo_memory(label: str, centralised: bool):
    """The rollout buffer (inputs, masks, moves, log-probabilities, values, rewards: [T, B N, ...] float32,
    held twice while flattened for the minibatches; IPPO's critic reads the actor's inputs), the networks with
    Adam's moments, the world."""
    def memory(scenario, hyper, env):
        N, K, T, B = scenario.n_uavs, scenario.n_users, scenario.flight_time, hyper.n_envs
        W, H = scenario.width, scenario.height
        view = getattr(env, "observation", "position")
        D = observation_size(N, env.observe_others, view, W, H)
        ids = N if hyper.share_parameters else 0
        state = (2 * N + 1) if view == "position" else len(GLOBAL_MAP_CHANNELS) * W * H + 1
        actor_in, critic_in = D + ids, (state + ids if centralised else 0)
        row = 4 * (actor_in + critic_in + 4) + 4 + 8 + 3 * 4
        h, G = hyper.hidden, 1 if hyper.share_parameters else N
        params = G * ((actor_in + max(critic_in, actor_in)) * h + 4 * h * h + 5 * h + 5)
        # the rows of one forward and backward pass: a minibatch, or a chunk of it (update_chunk)
        minibatch = B * T * N // max(hyper.minibatches, 1)
        rows = min(minibatch, hyper.update_chunk) if getattr(hyper, "update_chunk", 0) else minibatch
        # a pass's saved activations, and the minibatch's gathered rows
        step = rows * (4 * 8 * h + 64) + minibatch * row
        if view != "position":  # the conv encoder's activations: 8 + 16 / 4 channels a cell, and their gradients
            step += rows * 4 * 2 * 2 * 12 * W * H * (2 if centralised else 1)
        return {f"{label} rollout buffer": 2 * T * B * N * row,
                f"{label} networks, gradients and Adam moments": 16 * params,
                f"{label} world and activations": resources.world_bytes(B, N, K) + step}

    return memory


def _ppo_policy(episodes, n_uavs, hyper, observe_others):
    return resources.q_net_policy_bytes(episodes, n_uavs, hyper, observe_others) + episodes * n_uavs * 32


TABULAR_CHUNK = 20_000  # the compiled loop runs this many episodes in about a second on the paper map
Q_NET_CHUNK = 512  # a few seconds of batched rollouts

register(LearnerSpec(
    "tabular", TabularConfig, _tabular, TABULAR_CHUNK, "npz", "Q-table", "tab:blue", observe_others=False,
    stops_inside=False, default=True,
    memory=lambda sc, hyper, env: resources.tabular_bytes(sc, hyper, TABULAR_CHUNK),
    describe=_tabular_describe, summary=_tabular_summary))
register(LearnerSpec(
    "dqn", DQNConfig, _torch_build("dqn", "DQNLearner"), Q_NET_CHUNK, "torch", "Q-net (DQN)", "tab:red", default=True,
    uses_device=True, maps=True, memory=_q_net_memory("DQN", Q_NET_CHUNK), describe=_q_net_describe("dqn"),
    policy_memory=_q_net_policy))
register(LearnerSpec(
    "vdn", VDNConfig, _torch_build("value_decomposition", "ValueDecompositionLearner"), Q_NET_CHUNK, "torch", "VDN",
    "tab:orange", reward_sharing=("team",),
    uses_device=True, memory=_q_net_memory("VDN", Q_NET_CHUNK, team=True), describe=_q_net_describe("vdn"),
    policy_memory=_q_net_policy))
register(LearnerSpec(
    "qmix", QMIXConfig, _torch_build("value_decomposition", "ValueDecompositionLearner"), Q_NET_CHUNK, "torch", "QMIX",
    "tab:purple", reward_sharing=("team",),
    uses_device=True, memory=_q_net_memory("QMIX", Q_NET_CHUNK, team=True, states=True),
    describe=_q_net_describe("qmix"), policy_memory=_q_net_policy))
# PPO: one rollout of n_envs episodes and its update is the unit of train(); a chunk is two of them
register(LearnerSpec(
    "ippo", IPPOConfig, _torch_build("ppo", "PPOLearner", centralised=False), 1024, "torch", "IPPO", "tab:green",
    uses_device=True, maps=True,
    memory=_ppo_memory("IPPO", False), policy_memory=_ppo_policy))
register(LearnerSpec(
    "mappo", MAPPOConfig, _torch_build("ppo", "PPOLearner", centralised=True), 1024, "torch", "MAPPO", "tab:brown",
    uses_device=True, maps=True,
    memory=_ppo_memory("MAPPO", True), policy_memory=_ppo_policy))


def _imitation_memory(label: str):
    """The aggregate (observations float16 for a map view, float32 else; masks, optimal sets, seeds), the actor
    with Adam's moments, the world and a minibatch's activations, the expert's tables (one map's)."""
    def memory(scenario, hyper, env):
        N, K, T, W, H = scenario.n_uavs, scenario.n_users, scenario.flight_time, scenario.width, scenario.height
        view = getattr(env, "observation", "position")
        D = observation_size(N, env.observe_others, view, W, H)
        row = N * D * (2 if view != "position" else 4) + 2 * N * 4 + 4 * N * 4 + 8  # obs, mask, set, regret, seed
        params = (D + N) * hyper.hidden + hyper.hidden ** 2 + 4 * hyper.hidden
        rows = hyper.batch_size * N
        step = rows * (4 * 4 * hyper.hidden + 4 * D) + (rows * 4 * 2 * 2 * 12 * W * H if view != "position" else 0)
        tables = 2 * T * (W * H) ** 2 if N == 2 else 16 * N * (T + 1) * W * H
        return {f"{label} aggregate": hyper.aggregate_size * row,
                f"{label} network, gradients and Adam moments": 16 * params * (1 if hyper.share_parameters else N),
                f"{label} world, minibatch and expert tables": resources.world_bytes(hyper.n_envs, N, K) + step + tables}

    return memory


def _imitation_describe(part, hyper, scenario):
    if "aggregate" in part:
        name = "dagger" if isinstance(hyper, DAggerConfig) else "bc"
        return f"{name}.aggregate_size", hyper.aggregate_size, "keep fewer env steps in the aggregate"
    return None


def _imitation_summary(learner, cfg) -> dict:
    return {"label_accuracy": learner.accuracy, "label_regret": learner.regret, "rounds": learner.rounds, "aggregate_rows": learner.aggregate.count,
            "expert_exact": None if learner.expert is None else bool(learner.expert.exact),
            "seconds": {k: round(v, 3) for k, v in learner.seconds.items()}}


# Behaviour cloning and DAgger: one round of n_envs episodes, its labels and its gradient steps is the unit of train()
register(LearnerSpec(
    "bc", BCConfig, _torch_build("imitation", "ImitationLearner", dagger=False), 256, "torch", "BC", "tab:olive",
    uses_device=True, maps=True, expert=True, memory=_imitation_memory("BC"), describe=_imitation_describe,
    policy_memory=_ppo_policy, summary=_imitation_summary))
register(LearnerSpec(
    "dagger", DAggerConfig, _torch_build("imitation", "ImitationLearner", dagger=True), 256, "torch", "DAgger",
    "tab:cyan", uses_device=True, maps=True, expert=True, memory=_imitation_memory("DAgger"),
    describe=_imitation_describe, policy_memory=_ppo_policy, summary=_imitation_summary))
load_plugins()
