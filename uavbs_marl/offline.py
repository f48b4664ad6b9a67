"""Datasets of flights in Minari's format, for offline RL: `uavbs dataset` (cli/dataset.py) calls `write_dataset`.

    from uavbs_marl import offline
    from uavbs_marl.config import load_config

    summary = offline.write_dataset(load_config("configs/paper_n1.toml"), "optimal", episodes=100, out="data/opt")
    dataset = offline.load_dataset("data/opt")          # a minari.MinariDataset
    minari.get_normalized_score(dataset, returns)       # the certified score of an episode's return

Each episode is flown through a Gymnasium face of the one world: `envs.gym_env.UAVBSEnv` for one UAV, the joint
view `envs.joint_env.JointUAVBSEnv` (a MultiDiscrete joint action, the UAVs' observations side by side) for
several. The policies are the world's `policy(world)` callables, asked for the env's own World each step:

* `optimal`: the reference's flights from the start, flown by the world's rules (`references.bracket.certify`'s
  lower flights: the single-UAV DP for N = 1, the joint DP for N = 2, the bracket's best flights for N >= 3);
* `circle`: the circling baseline (`references.baselines.circle_flights`);
* `random`: uniformly random moves among those the action mask allows (`envs.rollout.masked_random_policy`);
* a run directory: its trained learner's greedy policy (`experiment.trained_learners`).

Episode i is reset with seed `seed + i` (its fading) and flies map i of the config (a family's training map
`train_seed(i mod train_maps)`; no held-out seed can be reached: `Family.train_seed` refuses them). Its map seed
(-1 for a config's single map) is in the episode's metadata ("options": {"map_seed": s}), and the action mask rides
along in the infos ("action_mask", at every observation: the reset's and each step's).

Reference scores, in the units of an episode's return (the undiscounted sum of the env's rewards):

* `ref_max_score`: T x the certified upper bound of the optimum's expected mean sum rate (mean over the dataset's
  maps for a family);
* `ref_min_score`: the mean return of `reference_episodes` random flights with the mask (at least the dataset's
  episodes; over a family's maps a whole number of rounds), on expected rates: flight j flies episode j mod E's map with
  the random policy's stream of episode j, so a `random` dataset's episodes are the first reference flights.

So `minari.get_normalized_score(dataset, T x mean sum rate)` is the project's certified score (against the upper
bound), with the masked random flight as zero; a flight without penalties has exactly that return (the masked random
one, the circling one, and the optimum wherever it never hovers: a hover is a move into a wall or an obstacle, which
the world allows at the boundary penalty, and on family_uniform_n1's 1 m cells the optimum often hovers). The
summary gives both: `normalized_score` of the returns (what minari computes from the rewards) and `certified_score`
of T x the mean sum rate (the score of the project's tables). Nothing is written until every episode is flown: the dataset is built
in a temporary directory beside `out`, then renamed to it; an existing `out` is refused.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import shutil
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import gymnasium
import numpy as np

from . import checkpoint, rundir
from .config import ExperimentConfig, load_config
from .envs import GYM_ENV_ID, JOINT_ENV_ID
from .envs.families import HELD_OUT_START
from .envs.gym_env import UAVBSEnv
from .envs.joint_env import JointUAVBSEnv
from .envs.rollout import Policy, flight_policy, masked_random_policy
from .experiment import trained_learners
from .references.baselines import circle_flights, replay
from .references.bracket import certify
from .validation import ConfigError, check_int

POLICIES = ("optimal", "circle", "random")
REFERENCE_EPISODES = 1000  # random flights behind ref_min_score (at least the dataset's episodes)
MAX_EPISODES = 1_000_000
MAX_BYTES = 4 << 30  # what the episodes may take in memory before they are written (observations dominate)
SUMMARY = "uavbs_dataset.json"  # beside Minari's tree in `out`: the dataset's id and how it was made


class DatasetError(ValueError):
    """Bad input for a dataset (a one-line message); nothing was written."""


def dataset_id(cfg: ExperimentConfig, label: str) -> str:
    """Minari's id: namespace `uavbs`, the config's name, the policy."""
    name = cfg.run_name()
    n = f"_n{cfg.scenario.n_uavs}"
    name = "".join(c if c.isalnum() or c in "_-" else "_" for c in (name if name.endswith(n) else name + n))
    return f"uavbs/{name}/{label}-v0"


def episode_maps(cfg: ExperimentConfig, episodes: int) -> list[int]:
    """The map seed of each episode: -1 (the config's own map) or a family's training seeds, in order."""
    fam = cfg.family
    if fam is None:
        return [-1] * episodes
    limit = fam.train_maps or HELD_OUT_START
    return [fam.train_seed(i % limit) for i in range(episodes)]


def make_env(cfg: ExperimentConfig, scenario) -> gymnasium.Env:
    """The Gymnasium face that flies `scenario`: `UAVBSEnv` for one UAV, the joint view for several."""
    if scenario.n_uavs == 1:
        return UAVBSEnv(scenario=scenario, observation=cfg.env.observation)
    return JointUAVBSEnv(scenario=scenario, association=cfg.env.association, observation=cfg.env.observation)


def env_spec(cfg: ExperimentConfig, scenario) -> gymnasium.envs.registration.EnvSpec:
    """What `MinariDataset.recover_environment()` makes: the env of `scenario` (a family's first map), its kwargs
    plain values (the [scenario] table), so that Minari can store them. Its max_episode_steps is T (d3rlpy wraps the
    env in a TimeLimit of that many steps; the env itself terminates then)."""
    T = scenario.flight_time
    if scenario.n_uavs == 1:
        kwargs = {"scenario": scenario.to_dict(), "observation": cfg.env.observation}
        return dataclasses.replace(gymnasium.spec(GYM_ENV_ID), kwargs=kwargs, max_episode_steps=T)
    kwargs = {"scenario": scenario.to_dict(), "association": cfg.env.association, "observation": cfg.env.observation}
    return dataclasses.replace(gymnasium.spec(JOINT_ENV_ID), kwargs=kwargs, max_episode_steps=T)


class Maps:
    """The maps of the episodes, each drawn (and its reference certified) once."""

    def __init__(self, cfg: ExperimentConfig):
        self.cfg = cfg
        self._maps, self._brackets = {}, {}

    def scenario(self, seed: int):
        if seed not in self._maps:
            self._maps[seed] = self.cfg.scenario if seed < 0 else self.cfg.family.draw(self.cfg.template, seed)
        return self._maps[seed]

    def bracket(self, seed: int):
        if seed not in self._brackets:
            sc = self.scenario(seed)
            try:
                self._brackets[seed] = certify(sc, self.cfg.env.association)
            except ValueError as err:  # a map without a flight home: no optimum to score against
                raise DatasetError(f"map {sc.name} (map seed {seed}) has no reference flight: {err}") from None
        return self._brackets[seed]


def policy_maker(cfg: ExperimentConfig, policy: str, maps: Maps, seed: int,
                 learner: str | None = None) -> tuple[Callable[[int, int], Policy], str]:
    """(make(episode, map_seed) -> Policy, label) of `policy`: a name of POLICIES or a run directory."""
    if policy == "optimal":
        return (lambda i, s: flight_policy(maps.bracket(s).cells)), "optimal"
    if policy == "circle":
        return (lambda i, s: replay(circle_flights(maps.scenario(s))[0])), "circle"
    if policy == "random":
        return (lambda i, s: masked_random_policy([seed, i])), "random"
    run_dir = Path(policy)
    if not (run_dir / "config.toml").is_file():
        raise DatasetError(f"--policy {policy!r}: not one of {', '.join(POLICIES)}, nor a run directory (no "
                           "config.toml in it)")
    run_cfg = load_config(run_dir / "config.toml")
    _check_run_fits(run_cfg, cfg, policy)
    try:
        learners = trained_learners(run_dir, run_cfg, run_cfg.to_dict())
    except checkpoint.CheckpointError as err:
        raise DatasetError(str(err)) from None
    if not learners:
        raise DatasetError(f"--policy {policy}: the run directory holds no learner checkpoint")
    if learner is None and len(learners) > 1:
        raise DatasetError(f"--policy {policy}: the run has several learners ({', '.join(learners)}): choose one "
                           "with --learner")
    kind = learner or next(iter(learners))
    if kind not in learners:
        raise DatasetError(f"--learner {kind!r}: the run has no checkpoint of it; it has {', '.join(learners)}")
    act = learners[kind].policy
    return (lambda i, s: act), kind


def _check_run_fits(run_cfg: ExperimentConfig, cfg: ExperimentConfig, policy: str) -> None:
    """A trained policy flies the config only where it sees what it was trained to see."""
    a, b = run_cfg.scenario, cfg.scenario
    mine = (a.width, a.height, a.n_uavs, a.flight_time, run_cfg.env.observation)
    theirs = (b.width, b.height, b.n_uavs, b.flight_time, cfg.env.observation)
    if mine != theirs:
        raise DatasetError(f"--policy {policy}: the run was trained on (width, height, N, T, observation) = {mine}, "
                           f"the config flies {theirs}")


def fly_episode(env: gymnasium.Env, policy: Policy, seed: int, record: bool = True) -> dict:
    """One episode of `policy(env.world)` through the Gymnasium env: its return, and (with `record`) what Minari
    stores of it: observations [T + 1], actions [T], rewards, terminations, truncations [T], infos [T + 1]."""
    obs, info = env.reset(seed=seed)
    joint = isinstance(env.action_space, gymnasium.spaces.MultiDiscrete)
    observations, actions, rewards, terms, truncs = [obs], [], [], [], []
    sum_rate = 0.0  # the team's sum rate over the episode: the return less every penalty
    infos = {k: [v] for k, v in info.items()}
    done = False
    while not done:
        moves = np.asarray(policy(env.world))[0]
        action = moves.astype(np.int64) if joint else int(moves[0])
        obs, reward, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        rewards.append(reward)
        sum_rate += float(info["sum_rate"]) if "sum_rate" in info else float(np.sum(info["rates"]))
        if record:
            observations.append(obs)
            actions.append(action)
            terms.append(terminated)
            truncs.append(truncated)
            for k, v in info.items():
                infos[k].append(v)
    out = {"return": float(np.sum(rewards)), "sum_rate": sum_rate}
    if record:
        out.update(observations=np.stack(observations), actions=np.asarray(actions), rewards=np.asarray(rewards),
                   terminations=np.asarray(terms), truncations=np.asarray(truncs),
                   infos={k: np.stack([np.asarray(x) for x in v]) for k, v in infos.items()})
    return out


def random_reference(cfg: ExperimentConfig, maps: Maps, map_seeds: list[int], seed: int,
                     reference_episodes: int) -> tuple[float, dict[int, float]]:
    """(mean return, {map seed: its mean}) of the random reference flights on expected rates (module doc)."""
    E = len(map_seeds)
    total = reference_flights(map_seeds, reference_episodes)
    returns: dict[int, list[float]] = {}
    env, env_seed = None, None
    for j in range(total):
        s = map_seeds[j % E]
        if env is None or s != env_seed:
            env, env_seed = make_env(cfg, maps.scenario(s).expected), s
        r = fly_episode(env, masked_random_policy([seed, j]), seed + j, record=False)["return"]
        returns.setdefault(s, []).append(r)
    every = [r for rs in returns.values() for r in rs]
    return float(np.mean(every)), {s: float(np.mean(rs)) for s, rs in returns.items()}


def check_out(out: Path, flag: str = "--out") -> None:
    if out.exists() or out.is_symlink():
        raise DatasetError(f"{flag} {out} exists: a dataset is written to a new directory (nothing was written)")
    if not out.parent.is_dir():
        raise DatasetError(f"{flag} {out}: its parent directory {out.parent} does not exist")


def _estimate_bytes(cfg: ExperimentConfig, episodes: int) -> int:
    env = make_env(cfg, cfg.scenario)
    per_step = int(np.prod(env.observation_space.shape)) * 4 + 64 + 4 * cfg.scenario.n_users
    return episodes * (cfg.scenario.flight_time + 1) * per_step


@contextlib.contextmanager
def datasets_root(path: Path):
    """Minari's storage at `path` while inside (MINARI_DATASETS_PATH: Minari reads it at every call), never
    ~/.minari."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def write_dataset(cfg: ExperimentConfig, policy: str, episodes: int, out: str | Path, seed: int = 0,
                  reference_episodes: int = REFERENCE_EPISODES, learner: str | None = None,
                  command: str | None = None) -> dict:
    """Fly `episodes` episodes of `policy` (a name of POLICIES or a run directory) on `cfg` and write them to the
    new directory `out` as a Minari dataset (module doc). Returns the summary written to out/uavbs_dataset.json."""
    import minari  # the `offline` extra: the rest of the package runs without it

    t0 = time.perf_counter()
    check_int("--episodes", episodes, 1, MAX_EPISODES)
    check_int("--seed", seed, 0, 2**62)
    check_int("--reference-episodes", reference_episodes, 1, MAX_EPISODES)
    out = Path(out)
    check_out(out)
    need = _estimate_bytes(cfg, episodes)
    if need > MAX_BYTES:
        raise DatasetError(f"--episodes {episodes}: the episodes would take about {need / 2**30:.1f} GiB in memory "
                           f"(at most {MAX_BYTES / 2**30:.0f} GiB): fewer episodes")
    maps = Maps(cfg)
    map_seeds = episode_maps(cfg, episodes)
    make, label = policy_maker(cfg, policy, maps, seed, learner)
    T = cfg.scenario.flight_time
    # the references first: a map without an optimum is refused before any flight
    uppers = {s: T * maps.bracket(s).upper for s in dict.fromkeys(map_seeds)}
    ref_min, per_map_min = random_reference(cfg, maps, map_seeds, seed, reference_episodes)
    ref_max = float(np.mean([uppers[s] for s in map_seeds]))

    buffers, returns, sum_rates, env, env_seed = [], [], [], None, None
    for i, s in enumerate(map_seeds):
        if env is None or s != env_seed:
            env, env_seed = make_env(cfg, maps.scenario(s)), s
        ep = fly_episode(env, make(i, s), seed + i)
        returns.append(ep["return"])
        sum_rates.append(ep["sum_rate"])
        buffers.append(minari.data_collector.EpisodeBuffer(
            id=i, seed=seed + i, options={"map_seed": int(s)}, observations=ep["observations"],
            actions=ep["actions"], rewards=ep["rewards"], terminations=ep["terminations"],
            truncations=ep["truncations"], infos=ep["infos"]))
    flown = time.perf_counter() - t0

    did = dataset_id(cfg, label)
    first = maps.scenario(map_seeds[0])
    description = (f"{episodes} episodes of the {label} policy on {cfg.run_name()} (N = {cfg.scenario.n_uavs}, "
                   f"T = {T}, observation {cfg.env.observation}, fading {cfg.scenario.fading}), uavbs-marl. "
                   "ref_max_score: T x the certified upper bound of the optimum; ref_min_score: the mean return of "
                   "random flights with the action mask (expected rates). Episode metadata options.map_seed: the "
                   "map (-1: the config's own); infos.action_mask: the allowed moves.")
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)  # ours: a crashed earlier attempt of this very process id
    try:
        with datasets_root(tmp), warnings.catch_warnings():
            # Minari's advice to name an email, a code permalink and an evaluation env: the env is the dataset's own
            warnings.filterwarnings("ignore", category=UserWarning, module="minari")
            spec = env_spec(cfg, first)
            dataset = minari.create_dataset_from_buffers(
                dataset_id=did, buffer=buffers, env=spec, eval_env=spec, algorithm_name=f"uavbs-marl {label}",
                author="uavbs-marl", ref_min_score=ref_min, ref_max_score=ref_max, description=description,
                requirements=["uavbs-marl"], data_format="hdf5")
            size = sum(f.stat().st_size for f in tmp.rglob("*") if f.is_file())
            summary = {
                "dataset_id": did, "policy": label, "config": cfg.run_name(), "n_uavs": cfg.scenario.n_uavs,
                "episodes": episodes, "steps": int(dataset.total_steps), "seed": seed,
                "fading": bool(cfg.scenario.fading), "observation": cfg.env.observation,
                "ref_min_score": ref_min, "ref_max_score": ref_max,
                "reference_episodes": reference_flights(map_seeds, reference_episodes),
                "mean_return": float(np.mean(returns)),
                "normalized_score": float(np.mean(minari.get_normalized_score(dataset, np.asarray(returns)))),
                # the project's certified score: the same normalisation of T x the mean sum rate (no penalties)
                "certified_score": float(np.mean(minari.get_normalized_score(dataset, np.asarray(sum_rates)))),
                "map_seeds": sorted(set(map_seeds)) if len(set(map_seeds)) <= 10_000 else "many",
                "per_map": {str(s): {"ref_min": per_map_min[s], "ref_max": uppers[s]} for s in dict.fromkeys(map_seeds)}
                if len(set(map_seeds)) <= 10_000 else {},
                "bytes": size, "seconds": round(time.perf_counter() - t0, 2), "seconds_flying": round(flown, 2),
                "command": command,
            }
            dataset.storage.update_metadata({"uavbs": json.dumps({k: v for k, v in summary.items()
                                                                  if k not in ("per_map", "map_seeds")})})
        rundir.atomic_write(tmp / SUMMARY, json.dumps(summary, indent=1))
        os.rename(tmp, out)  # the whole dataset appears at once, or not at all
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return summary


def reference_flights(map_seeds: list[int], reference_episodes: int) -> int:
    """How many random reference flights there are: at least `reference_episodes` and the dataset's episodes, and
    over a family's maps a whole number of rounds (each map weighs as much as in the dataset)."""
    E = len(map_seeds)
    if map_seeds[0] < 0:  # one map
        return max(reference_episodes, E)
    return E * math.ceil(max(reference_episodes, E) / E)


def load_dataset(out: str | Path):
    """The Minari dataset that `write_dataset` wrote to `out` (its id from out/uavbs_dataset.json)."""
    import minari

    out = Path(out)
    try:
        did = json.loads((out / SUMMARY).read_text())["dataset_id"]
    except (OSError, ValueError, KeyError) as err:
        raise DatasetError(f"{out} is not a dataset of uavbs dataset (no readable {SUMMARY}: {err})") from None
    with datasets_root(out):
        return minari.load_dataset(did)


def score(dataset, returns) -> np.ndarray:
    """minari.get_normalized_score of episode returns: the certified score (module doc)."""
    import minari

    return minari.get_normalized_score(dataset, np.asarray(returns, dtype=np.float64))


__all__ = ["POLICIES", "DatasetError", "ConfigError", "write_dataset", "load_dataset", "score", "fly_episode",
           "make_env", "episode_maps"]
