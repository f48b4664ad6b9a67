"""Memory and time a configuration will need, estimated from the config before anything is allocated.

Every large array of the framework has a size that follows from the configuration: the scenario's
maps (K users x W x H cells, and the line-of-sight test over K x W x H x M obstacles), the reference
(the exact optimum's dynamic programme over T x W x H, or over T x (W x H)^2 for two UAVs), the
Q-tables (N x W x H x T x 4), the DQN's replay memory and networks, and the rollouts of training and
evaluation (B episodes x T steps x N UAVs). The functions here add those sizes up, with the
temporaries of the computation that makes them, and refuse with a `ResourceError` (a ConfigError:
the CLIs print it as a message) what would exceed the memory limit, before any of it is spent:

* the limit is ``UAVBS_MEMORY_LIMIT_GB`` (environment variable, GiB; default 4, which leaves room
  for several runs on a 2-core, 24 GiB machine);
* the long precomputations (the reference optimum, the scenario's maps, the moving users' per-step maps;
  training itself stops on request between chunks) are also refused when their estimated time exceeds
  ``UAVBS_SETUP_LIMIT_S`` (seconds; default 600), at rates measured on that machine.

The estimates count the arrays (numpy, torch), not the interpreter and libraries (about 300 MB for a
process that imports torch). `tests/test_resources.py` checks each against what is really allocated
for small configurations (within a factor of 2).

Callers: `Scenario` (its maps, at construction), `World` (the batch arrays), the trainer
(`check_experiment`, once the config is resolved) and the evaluator (`check_evaluation`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from .validation import ConfigError

GiB = 2**30
MEMORY_ENV = "UAVBS_MEMORY_LIMIT_GB"
TIME_ENV = "UAVBS_SETUP_LIMIT_S"
DEFAULT_MEMORY_GB = 4.0
DEFAULT_SETUP_S = 600.0

# Measured on the project's 2-core machine (numpy 2, one thread), seconds per unit of work; the
# time guard refuses only what is far past the limit at these rates, so a faster machine is no issue.
SECONDS_PER_SHADOW_TEST = 6e-7  # one (user, cell, obstacle) slab test
SECONDS_PER_BFS_CELL = 1.5e-6  # the landing cells' breadth-first search, pure Python
SECONDS_PER_SINGLE_DP = 1.5e-7  # one (t, cell) of the single-UAV dynamic programme
SECONDS_PER_JOINT_DP = 7e-8  # one (t, cell pair) of the two-UAV dynamic programme (16 joint moves)
SECONDS_PER_BEST_RESPONSE = 1e-5  # one (round, UAV, t, user) iteration of the best-response reward
# Shared links: the expected rate of one (cell pair, user, quadrature node); the tables' nodes Q (at most
# this many for gains up to about 1e6; channel.interference_tables sets 3.5 per unit of ln z).
SECONDS_PER_INTERFERENCE_TERM = 3e-9
INTERFERENCE_NODES = 256
BEST_RESPONSE_ROUNDS = 3  # rounds it usually takes to converge (at most 50)
BOUND_ITERATIONS = 100  # the Lagrangian bound's iterations to a 0.1 % gap on the fleets (benchmarks/bench_reference.py)
BOUND_SECONDS = 60.0  # and its time limit (references.bracket.TIME_LIMIT)
SHADOW_BYTES_PER_TEST = 128  # peak of `shadow.segments_cross_boxes` per (user, cell, obstacle): measured 122-126
SECONDS_PER_USER_POSITION = 8e-3  # moving users: one distinct position's scenario and maps (issue 22: 400,000 in an hour)
REFERENCE_RANDOM_EPISODES = 2000  # train.reference_values flies the random policy in 2,000 episodes


class ResourceError(ConfigError):
    """A configuration that needs more memory (or setup time) than the limit allows."""


@dataclass
class Estimate:
    """Bytes by part: `kept` parts live together, of the `phases` (each a dict of parts, done one after
    another) only the largest adds to them at any time."""

    kept: dict[str, int] = field(default_factory=dict)
    phases: dict[str, dict[str, int]] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def peak(self) -> int:
        return sum(self.kept.values()) + max((sum(p.values()) for p in self.phases.values()), default=0)

    def largest_part(self) -> tuple[str, int]:
        parts = dict(self.kept)
        for phase in self.phases.values():
            parts.update(phase)
        return max(parts.items(), key=lambda kv: kv[1])

    def add(self, other: Estimate) -> Estimate:
        return Estimate({**self.kept, **other.kept}, {**self.phases, **other.phases},
                        {**self.seconds, **other.seconds})


# ---------------------------------------------------------------------------------------------- limits
def _env_number(name: str, default: float) -> float:
    raw = os.environ.get(name)
    if raw is None or raw.strip() == "":
        return default
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not (value > 0):  # refuses nan too
        raise ConfigError(name, raw, "must be a positive number (environment variable)")
    return value


def memory_limit() -> int:
    """The memory limit in bytes (``UAVBS_MEMORY_LIMIT_GB``, default 4 GiB)."""
    return int(min(_env_number(MEMORY_ENV, DEFAULT_MEMORY_GB), 1e9) * GiB)


def setup_limit() -> float:
    """The limit of the estimated setup time in seconds (``UAVBS_SETUP_LIMIT_S``, default 600)."""
    return _env_number(TIME_ENV, DEFAULT_SETUP_S)


def size_text(n: float) -> str:
    return f"{n / GiB:.2f} GiB" if n >= GiB / 10 else f"{n / 2**20:.1f} MiB"


def check(est: Estimate, what: str, describe) -> Estimate:
    """Refuse `est` if its peak exceeds the memory limit or its setup time the time limit.

    describe(part) -> (field, value, advice): the config field that drives the largest part (named in
    the message, as every ConfigError names its field) and what to change."""
    limit = memory_limit()
    if est.peak > limit:
        name, big = est.largest_part()
        field_name, value, advice = describe(name)
        raise ResourceError(
            field_name, value,
            f"{what} needs an estimated {size_text(est.peak)} of memory (largest part: {name}, {size_text(big)}), "
            f"more than the limit of {size_text(limit)}; {advice}, or raise the limit with the environment "
            f"variable {MEMORY_ENV} (GiB; now {limit / GiB:g})")
    seconds = sum(est.seconds.values())
    t_limit = setup_limit()
    if seconds > t_limit:
        name, s = max(est.seconds.items(), key=lambda kv: kv[1])
        field_name, value, advice = describe(name)
        raise ResourceError(
            field_name, value,
            f"{what} needs an estimated {seconds:,.0f} s of computation before training can start or be "
            f"stopped (largest part: {name}, {s:,.0f} s), more than the limit of {t_limit:g} s; {advice}, or "
            f"raise the limit with the environment variable {TIME_ENV} (seconds; now {t_limit:g})")
    return est


# ---------------------------------------------------------------------------------------------- scenario
def scenario_estimate(width: int, height: int, n_users: int, n_obstacles: int, n_uavs: int) -> Estimate:
    """The scenario's own arrays: free mask, distances home, shadow, gain and expected-rate maps, and
    the temporaries that compute them (Scenario.free_mask, distance_home, _shadow, gain_map, ...)."""
    C, K, M, N = width * height, n_users, n_obstacles, n_uavs
    kept = {
        "free mask and distances home [N, W, H]": C + 4 * N * C,
        "shadow map [K, W, H]": K * C,
        "gain and expected-rate maps [K, W, H]": 16 * K * C,
    }
    phases = {
        "line-of-sight test [K, W, H, M, 3]": {"line-of-sight test [K, W, H, M, 3]":
                                               SHADOW_BYTES_PER_TEST * K * C * M + 48 * C},
        "distances home": {"distances home (search)": 12 * N * C + 8 * C},
        "distance and gain maps": {"distance and gain maps (temporaries)": 40 * K * C},
    }
    seconds = {"line-of-sight test": SECONDS_PER_SHADOW_TEST * K * C * M,
               "distances home": SECONDS_PER_BFS_CELL * C * N}
    return Estimate(kept, phases, seconds)


def check_scenario_size(width: int, height: int, n_users: int, n_obstacles: int, n_uavs: int) -> Estimate:
    est = scenario_estimate(width, height, n_users, n_obstacles, n_uavs)
    value = _scenario_text(width, height, n_users, n_obstacles, n_uavs)
    return check(est, "the scenario", lambda part: ("scenario", value, "use a smaller map or fewer users or obstacles"))


def _scenario_text(width, height, n_users, n_obstacles, n_uavs) -> str:
    return f"{width} x {height} cells, {n_users} users, {n_obstacles} obstacles, {n_uavs} UAVs"


def check_scenario(scenario) -> Estimate:
    """Called by `Scenario` once its fields are valid, before any map is computed."""
    return check_scenario_size(scenario.width, scenario.height, len(scenario.users), len(scenario.obstacles),
                               len(scenario.landing))


def distinct_positions(scenario) -> int:
    """How many distinct (user, position) pairs the moving users' step maps are computed for (Scenario._step_maps
    computes the maps once per distinct position of a user): O(T K) to count, nothing of the maps allocated."""
    if not getattr(scenario, "moving", False):
        return 0
    pos = scenario.user_positions()[1:]  # [T, K, 2]: the users where the UAVs find them at t + 1
    return int(sum(len(np.unique(pos[:, k], axis=0)) for k in range(pos.shape[1])))


MOVING_MAPS = "moving users' per-step gain and expected-rate maps [T, K, W, H]"


def moving_estimate(scenario) -> Estimate:
    """Moving users (`Scenario.step_gain_map`, `step_expected_rate_map`): two float64 maps per step and user,
    kept for the whole run; meanwhile the maps of each distinct position and the expected rates' temporaries; and the line of sight (the segment-box test) and the maps of every distinct position,
    in a pure Python loop (interruptible between positions)."""
    if not getattr(scenario, "moving", False):
        return Estimate()
    C, T, K, M = scenario.width * scenario.height, scenario.flight_time, scenario.n_users, len(scenario.obstacles)
    P = distinct_positions(scenario)
    kept = {MOVING_MAPS: 16 * T * K * C, "moving users' positions [T + 1, K, 2]": 16 * (T + 1) * K}
    phases = {"moving users' maps": {"moving users' maps (expected-rate temporaries)": 2 * T * K * C,
                                     "moving users' maps of each position": 8 * P * C,
                                     "line-of-sight test of one position [W, H, M, 3]":
                                         SHADOW_BYTES_PER_TEST * C * M + 48 * C}}
    seconds = {f"moving users' line of sight and maps ({P:,} positions)":
               P * (SECONDS_PER_SHADOW_TEST * C * M + SECONDS_PER_USER_POSITION)}
    return Estimate(kept, phases, seconds)


def qmix_mixer_bytes(n_uavs: int, cfg, label: str = "QMIX") -> dict[str, int]:
    """QMIX's mixer (`agents.value_decomposition.QMixer`): the hypernetworks W1 [S -> N E], w2 [S -> E] (two
    layers of hypernet_hidden H, or one), b1 and V, over the state of S = 2 N + 1 floats. Parameters with the
    target mixer, gradients and Adam's moments (20 bytes each), and a gradient step's activations over batch_size
    rows (online and target, saved for the backward pass)."""
    N, E, H = n_uavs, cfg.mixing_embed, cfg.hypernet_hidden
    S = 2 * N + 1

    def hypernet(n_out: int) -> int:
        return S * H + H + H * n_out + n_out if H > 0 else S * n_out + n_out

    params = hypernet(N * E) + hypernet(E) + (S * E + E) + (S * E + E + E + 1)
    step = cfg.batch_size * 4 * 3 * 2 * (2 * H + 3 * N * E + 6 * E + 4)
    return {f"{label} mixer and hypernetworks, target, gradients and Adam moments": 20 * params,
            f"{label} mixer activations of a gradient step": step}


# ---------------------------------------------------------------------------------------------- worlds
def world_bytes(n_envs: int, n_uavs: int, n_users: int) -> int:
    """`envs.world.World` of B = n_envs: state, step output and action masks."""
    B, N, K = n_envs, n_uavs, n_users
    return B * (16 * N + 16) + B * (8 * N + 8 * N * K + 8 * K + 4 * N) + 4 * B * N


def check_world(scenario, n_envs: int) -> Estimate:
    """Called by `World`: its batch arrays (the scenario's maps were checked when it was built)."""
    est = Estimate({"world arrays [B, N, K]": world_bytes(n_envs, scenario.n_uavs, scenario.n_users)})
    return check(est, f"a World of {n_envs:,} environments", lambda part: ("n_envs", n_envs, "use fewer environments"))


def rollout_bytes(n_envs: int, n_uavs: int, n_users: int, T: int) -> int:
    """`envs.rollout.rollout` of B episodes: its World, the cells [B, T + 1, N, 2] and the counters."""
    B, N = n_envs, n_uavs
    return world_bytes(B, N, n_users) + 16 * B * (T + 1) * N + B * (40 * N + 24)


# ---------------------------------------------------------------------------------------------- reference
def reference_estimate(scenario, association: str = "max_snr", n_users: int | None = None) -> Estimate:
    """`references.bracket.certify`: the exact optimum for N <= 2 (dynamic programming), the Lagrangian bound and
    best response beyond. `n_users`: instead of the scenario's (a family's maps: the most a map can have)."""
    C, T, N = scenario.width * scenario.height, scenario.flight_time, scenario.n_uavs
    K = scenario.n_users if n_users is None else n_users
    if N == 1:
        mem = {"optimum: values and choices [T, W, H]": 16 * T * C + 64 * C}
        secs = {"optimum (dynamic programming)": SECONDS_PER_SINGLE_DP * T * C}
    elif N == 2:
        mem = {"joint optimum: choices [T, (W H)^2]": T * C * C,
               "joint optimum: values and pair rewards [(W H)^2]": max(9 * K + 8, 64) * C * C}
        secs = {"joint optimum (dynamic programming over cell pairs)": SECONDS_PER_JOINT_DP * T * C * C}
    else:
        # the Lagrangian bound (references.bound) and best response: the rates of every step [T, K, W, H] (one
        # copy each), the priced cell rewards, a DP's values and choices [T, W, H]
        mem = {"bound and best response: rates [T, K, W, H]": 16 * T * K * C,
               "cell rewards, values and choices [T, W, H]": 33 * T * C + 16 * T * N + 64 * C}
        iterations = BOUND_ITERATIONS * (1 + BEST_RESPONSE_ROUNDS * N / 5)  # a polish every 5th iterate
        secs = {"best response": SECONDS_PER_BEST_RESPONSE * BEST_RESPONSE_ROUNDS * N * T * K
                + SECONDS_PER_SINGLE_DP * BEST_RESPONSE_ROUNDS * N * T * C,
                "Lagrangian bound": min(BOUND_SECONDS, SECONDS_PER_SINGLE_DP * iterations * (N + K) * T * C)}
    if getattr(scenario, "links", "orthogonal") == "shared":
        Q = INTERFERENCE_NODES
        mem["interference tables A, M [K, W, H, Q]"] = 16 * K * C * Q
        if N == 2:
            mem["joint optimum: pair rates [(W H)^2]"] = 8 * C * C
            secs["pair rates under interference"] = SECONDS_PER_INTERFERENCE_TERM * K * C * C * Q
        elif N > 2:
            secs["best response: rates under interference"] = (SECONDS_PER_INTERFERENCE_TERM * BEST_RESPONSE_ROUNDS
                                                               * N * T * C * K * N * Q)
    return Estimate({}, {"reference": mem}, secs)


def certify_estimate(scenario, association: str = "max_snr", n_users: int | None = None) -> Estimate:
    """What certifying a scenario's reference needs: its maps (the moving users' per-step maps too), then the
    reference itself (`reference_estimate`). The part of `train`'s estimate before the learners, and all of the
    `reference` command's; `n_users` as in `reference_estimate` (the maps' part is the reference's own at most)."""
    K = scenario.n_users if n_users is None else max(n_users, scenario.n_users)
    est = scenario_estimate(scenario.width, scenario.height, K, len(scenario.obstacles), scenario.n_uavs)
    return est.add(moving_estimate(scenario)).add(reference_estimate(scenario, association, K))


def check_reference(scenario, association: str = "max_snr", n_users: int | None = None,
                    what: str = "the reference") -> Estimate:
    """Refuse a reference (`references.bracket.certify`, of one map or of each of a family's) that would exceed the
    limits, as `check_experiment` refuses the same scenario for `train`: the `reference`, `maps` and `generalise`
    commands call it before computing anything. A family's maps: `scenario` one of them (a template of the same
    size, N and T), `n_users` the most users a map can have."""
    return check(certify_estimate(scenario, association, n_users), what,
                 lambda part: _describe_scenario_part(scenario, part))


# ---------------------------------------------------------------------------------------------- learners
# Each learner estimates itself: its registry entry (`agents.registry.LearnerSpec.memory`) names one of
# these functions (or its own). The experiment is handed its learners' entries by the config
# (`ExperimentConfig.learner_specs`), so this module needs no list of learners.
def tabular_bytes(scenario, cfg, chunk: int = 20_000) -> dict[str, int]:
    """`agents.tabular.TabularLearner`: the Q-tables and a chunk's metrics (`chunk`: the trainer's)."""
    C, T, N = scenario.width * scenario.height, scenario.flight_time, scenario.n_uavs
    tables = 1 if cfg.share_parameters else N
    chunk = min(chunk, cfg.episodes)
    return {"Q-tables [N, W, H, T, 4]": 32 * tables * C * T,
            "tabular metrics of a chunk": 512 * chunk + world_bytes(1, N, scenario.n_users)}


def observation_dim(n_uavs: int, observe_others: bool) -> int:
    return 3 + (2 * (n_uavs - 1) if observe_others and n_uavs > 1 else 0)


def dqn_bytes(scenario, cfg, observe_others: bool = False, chunk: int = 512, label: str = "DQN",
              replay_row: int | None = None, obs_dim: int | None = None) -> dict[str, int]:
    """`agents.dqn.DQNLearner` (and the learners built from its parts, named by `label`, whose replay
    rows are `replay_row` bytes): replay memory, networks with target, gradients and Adam moments, its
    World of n_envs, and the activations of acting (B x N rows) or of a gradient step (batch x N rows).
    `obs_dim`: the observation's width, for a map view (default: the paper's (x, y, t) and the others')."""
    N, K = scenario.n_uavs, scenario.n_users
    D = observation_dim(N, observe_others) if obs_dim is None else obs_dim
    G = 1 if cfg.share_parameters else N
    h, B = cfg.hidden, cfg.n_envs
    params = G * (D * h + h + h * h + h + 4 * h + 4)
    acting = B * N * (12 * h + 3 * 4 * D + 4 * 8 + 16)  # three [B N, hidden] float32 activations, obs, exploration
    step = cfg.batch_size * N * (4 * 12 * h + 16 * D + 64)  # forward with saved activations, target, backward
    n_rollouts = -(-min(chunk, cfg.episodes) // B)
    return {
        f"{label} replay memory": cfg.replay_size * (8 * N * D + 12 * N + 4 if replay_row is None else replay_row),
        f"{label} networks, target, gradients and Adam moments": 20 * params,
        f"{label} world and activations": world_bytes(B, N, K) + max(acting, step),
        f"{label} metrics of a chunk": 512 * n_rollouts * B,
    }


def q_net_policy_bytes(n_episodes: int, n_uavs: int, cfg, observe_others: bool) -> int:
    """Temporaries of a Q-net's greedy policy over B = n_episodes environments."""
    D = observation_dim(n_uavs, observe_others)
    return n_episodes * n_uavs * (12 * cfg.hidden + 12 * D + 16)


def table_policy_bytes(n_episodes: int, n_uavs: int, cfg=None, observe_others: bool = False) -> int:
    """Temporaries of a table's greedy policy: the gathered Q-values [B, N, 4] and the argmax."""
    return n_episodes * n_uavs * 40


def learners_estimate(cfg) -> dict[str, int]:
    sc, env = cfg.resolved_scenario(), cfg.env
    parts: dict[str, int] = {}
    for spec in cfg.learner_specs():
        parts.update(spec.memory(sc, getattr(cfg, spec.name), env))
    return parts


def experiment_estimate(cfg) -> Estimate:
    """`train`: the scenario's maps, then the reference (exact optimum and 2,000 random flights), then
    the learners (trained one after the other, the first kept while the second trains)."""
    sc = cfg.resolved_scenario()
    est = certify_estimate(sc, cfg.env.association)
    est.phases["random reference flights"] = {
        "random reference flights [2000, T + 1, N, 2]":
            rollout_bytes(REFERENCE_RANDOM_EPISODES, sc.n_uavs, sc.n_users, sc.flight_time)}
    est.phases["training"] = learners_estimate(cfg)
    return est


def _describe(cfg):
    """The field that drives each part of an experiment's estimate, for the message."""
    sc = cfg.resolved_scenario()

    def describe(part: str):
        for spec in cfg.learner_specs():  # a learner's part: the learner says which of its fields drives it
            hyper = getattr(cfg, spec.name)
            if part in spec.memory(sc, hyper, cfg.env):
                found = spec.describe(part, hyper, sc) if spec.describe is not None else None
                if found is not None:
                    return found
        return _describe_scenario_part(sc, part)

    return describe


def _describe_scenario_part(sc, part: str):
    """The field that drives a part of the scenario's, the moving users' or the reference's estimate."""
    if part.startswith("moving users"):
        return ("scenario.user_speed", sc.user_speed, "use a shorter flight, fewer moving users, a smaller map, or "
                "a speed whose positions repeat (the maps are [T, K, W, H], computed once per distinct position)")
    if part.startswith(("random reference", "optimum", "best response")):
        return "scenario.flight_time", sc.flight_time, "use a shorter flight or a smaller map"
    text = _scenario_text(sc.width, sc.height, sc.n_users, len(sc.obstacles), sc.n_uavs)
    if part.startswith("joint optimum"):
        return "scenario", text, "use a smaller map or a shorter flight (the exact optimum of two UAVs grows as (W H)^2 T)"
    return "scenario", text, "use a smaller map or fewer users or obstacles"


def check_experiment(cfg) -> Estimate:
    """Refuse a resolved experiment (`config.ExperimentConfig`) whose training would exceed the limits.
    Call once the config is resolved, before anything is computed."""
    return check(experiment_estimate(cfg), "this experiment", _describe(cfg))


# ---------------------------------------------------------------------------------------------- evaluation
def _evaluation_rollout_bytes(cfg, episodes: int) -> int:
    """One policy's rollout of `episodes` episodes with the previous policy's result still held: the
    cells [B, T + 1, N, 2] twice, the World of B and the policy's temporaries. Linear in B."""
    sc = cfg.resolved_scenario()
    B, N, K, T = episodes, sc.n_uavs, sc.n_users, sc.flight_time
    per_policy = 16 * B * (T + 1) * N + B * (40 * N + 24)
    policy_temp = max([spec.policy_memory(B, N, getattr(cfg, spec.name), cfg.env.observe_others)
                       for spec in cfg.learner_specs()] + [table_policy_bytes(B, N)])  # random moves, reference
    return 2 * per_policy + world_bytes(B, N, K) + policy_temp + 48 * B  # 48 B: mean, std, percentiles


EVALUATION = "evaluation rollouts [episodes, T + 1, N, 2]"


def evaluation_estimate(cfg, episodes: int) -> Estimate:
    """`evaluate.evaluate_run`: the learners as built for evaluation, the reference, then per policy a
    rollout of `episodes` episodes."""
    sc = cfg.resolved_scenario()
    est = scenario_estimate(sc.width, sc.height, sc.n_users, len(sc.obstacles), sc.n_uavs)
    est = est.add(moving_estimate(sc)).add(reference_estimate(sc, cfg.env.association))
    est.kept.update(learners_estimate(cfg))
    est.phases[EVALUATION] = {EVALUATION: _evaluation_rollout_bytes(cfg, episodes)}
    return est


def max_evaluation_episodes(cfg) -> int:
    """How many episodes per policy fit in one evaluation rollout under the memory limit (0: none).
    (For an evaluator that flies large counts in chunks.)"""
    est = evaluation_estimate(cfg, 0)
    if est.peak > memory_limit():
        return 0
    return max(0, (memory_limit() - sum(est.kept.values())) // max(_evaluation_rollout_bytes(cfg, 1), 1))


def check_evaluation(cfg, episodes: int, field_name: str = "--episodes") -> Estimate:
    """Refuse an evaluation of `episodes` episodes per policy that would exceed the limits (call it
    before loading the checkpoints)."""
    est = evaluation_estimate(cfg, episodes)
    fit = max_evaluation_episodes(cfg)
    advice = f"use at most {fit:,} episodes" if fit else "the learners alone exceed the limit"
    return check(est, f"evaluating {episodes:,} episodes per policy", lambda part: (field_name, episodes, advice))
