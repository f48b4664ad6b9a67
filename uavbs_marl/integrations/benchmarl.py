"""BenchMARL's algorithms on any uavbs config, scored on our world as our learners are.

    python -m uavbs_marl.integrations.benchmarl --algorithm mappo --config configs/clusters_n2.toml --frames 100000
    python -m uavbs_marl.integrations.benchmarl study --out runs/ecosystem --workers 2

The task is BenchMARL's own extension point: `UavbsTask.UAVBS_V0.get_task(config=task_config(cfg))`, a
TaskClass whose env is TorchRL's `PettingZooWrapper` over `uavbs_v0.parallel_env(...)` of the config
(group "uav", the action mask from infos, the global state for the MAPPO critic and the QMIX mixer,
max_steps = T). BenchMARL's own `Experiment` trains with its default hyperparameters, the batch sizes
sized to the budget of environment steps (`batch_plan`). The run directory (uavbs_marl/rundir.py: marker,
lock, atomic writes) holds config.toml (the resolved uavbs config), hyperparameters.json, BenchMARL's
own output under benchmarl/ (its csv logs and final checkpoint), and summary.json in the trainer's
format: the trained policy, deterministic, flown on our world by the trainer's `summarize_policy`,
against the same reference and random moves. `python -m uavbs_marl.report` reads it next to ours.

`study` runs BenchMARL's MAPPO, QMIX and IQL and our tabular, DQN, IPPO and MAPPO learners on paper_n2 and
clusters_n2, 3 seeds, every run the same budget of environment steps (one per t, all UAVs together;
ours: episodes x T), and our IPPO and MAPPO also at BenchMARL's MAPPO's wall time, as child processes of the
sweep's loop (uavbs_marl/executor.py: resumable, Ctrl-C and SIGTERM stop every run). A BenchMARL run stopped midway starts over when the study is rerun.

BenchMARL 1.5.2 needs torchrl 0.11, so it lives in its own virtual environment: `make setup-benchmarl`
builds .venv-benchmarl (pins in docs/interop.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import signal
import sys
import time
import warnings
from importlib.metadata import version
from pathlib import Path

import numpy as np

from .. import executor, rundir
from ..agents import registry
from ..config import ExperimentConfig, load_config
from ..envs import uavbs_v0
from ..envs.scenario import Scenario
from ..experiment import default_run_dir, print_summary, reference_values, resolve, summarize_policy, write_summary
from ..machine import machine
from ..plans import ROOT, Run
from ..validation import ConfigError, check_int, dump_toml

try:  # BenchMARL lives in its own venv (.venv-benchmarl): without it the module still loads, to say so
    import torch
    from benchmarl.algorithms import IppoConfig, IqlConfig, IsacConfig, MappoConfig, MasacConfig, QmixConfig, VdnConfig
    from benchmarl.environments import Task
    from benchmarl.environments.pettingzoo.common import PettingZooClass
    from benchmarl.experiment import Experiment
    from benchmarl.experiment import ExperimentConfig as BenchmarlConfig
    from benchmarl.models.mlp import MlpConfig
    from tensordict import TensorDict
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    MISSING = None
    # BenchMARL's algorithms for discrete actions (MADDPG and IDDPG are for continuous ones only)
    ALGORITHMS = {"mappo": MappoConfig, "ippo": IppoConfig, "qmix": QmixConfig, "vdn": VdnConfig, "iql": IqlConfig,
                  "masac": MasacConfig, "isac": IsacConfig}
except ImportError as err:
    MISSING = err
    PettingZooClass = Task = object  # the bases of the task classes below, which are then never used
    ALGORITHMS = dict.fromkeys(("mappo", "ippo", "qmix", "vdn", "iql", "masac", "isac"))

ON_POLICY = ("mappo", "ippo")
GROUP = "uav"  # TorchRL's PettingZooWrapper groups the agents uav_0, uav_1, ... by their name's prefix
DEFAULT_FRAMES = 100_000
QUICK_FRAMES = 4_000
# BenchMARL's defaults (conf/experiment/base_experiment.yaml) that batch_plan scales to the budget
DEFAULT_BATCH = 6_000  # frames collected per iteration
MIN_ITERATIONS = 10  # a smaller budget still gets this many collect-and-train iterations
OFF_POLICY_UPDATES_PER_FRAME = 1000 / 6000  # off_policy_n_optimizer_steps per collected frame

STUDY_CONFIGS = ("paper_n2", "clusters_n2")
STUDY_LEARNERS = ("benchmarl-mappo", "benchmarl-qmix", "benchmarl-iql", "tabular", "dqn", "ippo", "mappo")
STUDY_VARIANT = "study"
# Our on-policy learners run three budgets (every other learner the first alone):
# - "study": the study's env steps, collected as BenchMARL's on-policy runs collect them (batch_plan: the same
#   frames per update and number of updates), i.e. n_envs = that batch / T episodes per rollout;
# - "study_rate": RATE_ROLLOUTS rollouts of their default setting, whose measured time per episode sizes the next;
# - "study_wall": their default setting for as many episodes as fit in the wall time of BenchMARL's MAPPO run on
#   the same config and seed (plans.episodes_in_wall_time, as the paper30 chain's same-wall-time run).
ON_POLICY_NATIVE = ("ippo", "mappo")
WALL_RIVAL = "benchmarl-mappo"
RATE_VARIANT, WALL_VARIANT = "study_rate", "study_wall"
RATE_ROLLOUTS = 10
STUDY_STEPS = 30_000  # env steps per run: the 30 runs of the study fit in about half an hour on 2 workers here (docs/interop.md)
QUICK_STEPS = 2_000

warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")  # tested here with 1.28


# --------------------------------------------------------------------------------------------------
# the task (BenchMARL's extension mechanism: a TaskClass and its Task enum)


def task_config(cfg: ExperimentConfig) -> dict:
    """The task's config: the world and the env modes of a uavbs config (plain data: BenchMARL pickles it)."""
    env = cfg.env
    return {"scenario": cfg.resolved_scenario().to_dict(), "association": env.association,
            "reward_sharing": env.reward_sharing, "observe_others": env.observe_others}


def make_parallel_env(config: dict):
    """uavbs_v0's ParallelEnv of a task config."""
    return uavbs_v0.parallel_env(scenario=Scenario.from_dict(config["scenario"]), association=config["association"],
                                 reward_sharing=config["reward_sharing"], observe_others=config["observe_others"])


class UavbsClass(PettingZooClass):
    """uavbs_v0 as a BenchMARL task. BenchMARL's PettingZoo task class gives the specs (observation,
    action mask, state, info, action) from the wrapped env; this class builds the env from the config."""

    def get_env_fun(self, num_envs, continuous_actions, seed, device):
        config = dict(self.config)
        # each env of BenchMARL's serial batch gets its own seed, so their fading draws differ
        seeds = itertools.count(seed or 0)
        return lambda: PettingZooWrapper(env=make_parallel_env(config), return_state=True, categorical_actions=True,
                                         seed=next(seeds), device=device)

    def supports_continuous_actions(self) -> bool:
        return False

    def supports_discrete_actions(self) -> bool:
        return True

    def has_state(self) -> bool:
        return True

    def has_render(self, env) -> bool:
        return False  # BenchMARL would draw every evaluation step; uavbs_v0's render_mode="rgb_array" shows flights

    def max_steps(self, env) -> int:
        return int(self.config["scenario"]["flight_time"])

    @staticmethod
    def env_name() -> str:
        return "uavbs"


class UavbsTask(Task):
    """BenchMARL's enum of this environment's tasks: one, configured by `task_config(cfg)`."""

    UAVBS_V0 = None

    @staticmethod
    def associated_class():
        return UavbsClass


# --------------------------------------------------------------------------------------------------
# the experiment


# BenchMARL's default learning rate, 5e-5, is set for budgets of millions of frames; with tens of thousands
# (the study's, the example's) its policies barely move from the initial ones. 1e-3 learns at these budgets.
BUDGET_LR = 1e-3


def batch_plan(frames: int, algorithm: str, quick: bool = False) -> dict:
    """BenchMARL's experiment settings for a budget of `frames` environment steps: its defaults, with the
    frames per iteration (6,000) cut to give at least MIN_ITERATIONS iterations, chosen to divide the
    budget exactly, and the off-policy optimiser steps per iteration kept in the default ratio to them."""
    iterations = max(1, min(frames, max(MIN_ITERATIONS, round(frames / DEFAULT_BATCH))))
    while frames % iterations:
        iterations -= 1
    batch = frames // iterations
    n_envs = next(n for n in (10, 8, 5, 4, 2, 1) if batch % n == 0)  # BenchMARL's default 10 where it divides
    evaluations = 2 if quick else 5
    plan = {"max_n_frames": frames, "max_n_iters": None, "evaluation_interval": batch * max(1, iterations // evaluations),
            "evaluation_episodes": 2 if quick else 10, "render": False, "loggers": ["csv"], "create_json": False,
            "checkpoint_interval": 0, "checkpoint_at_end": True, "exclude_buffer_from_checkpoint": True,
            "lr": BUDGET_LR}
    if algorithm in ON_POLICY:
        plan.update(on_policy_collected_frames_per_batch=batch, on_policy_n_envs_per_worker=n_envs,
                    on_policy_minibatch_size=min(400, batch))
    else:
        plan.update(off_policy_collected_frames_per_batch=batch, off_policy_n_envs_per_worker=n_envs,
                    off_policy_n_optimizer_steps=max(1, round(batch * OFF_POLICY_UPDATES_PER_FRAME)))
    return plan


def make_experiment(algorithm: str, cfg: ExperimentConfig, frames: int, save_folder: Path, quick: bool = False):
    """BenchMARL's Experiment of `algorithm` on the config's task, and its hyperparameters (for the run directory)."""
    exp_config = BenchmarlConfig.get_from_yaml()
    for key, value in batch_plan(frames, algorithm, quick).items():
        setattr(exp_config, key, value)
    exp_config.save_folder = str(save_folder)
    algorithm_config = ALGORITHMS[algorithm].get_from_yaml()
    model, critic = MlpConfig.get_from_yaml(), MlpConfig.get_from_yaml()
    hyper = {"algorithm": algorithm, "benchmarl": version("benchmarl"), "torchrl": version("torchrl"),
             "algorithm_config": dataclasses.asdict(algorithm_config), "model_config": dataclasses.asdict(model),
             "experiment_config": dataclasses.asdict(exp_config), "scaled_to_the_budget": batch_plan(frames, algorithm, quick)}
    experiment = Experiment(task=UavbsTask.UAVBS_V0.get_task(config=task_config(cfg)), algorithm_config=algorithm_config,
                            model_config=model, critic_model_config=critic, seed=cfg.train.seed, config=exp_config)
    return experiment, json.loads(json.dumps(hyper, default=str))  # classes (Tanh, Linear) by name


def world_policy(experiment, observe_others: bool):
    """The experiment's policy as a `policy(world)` of uavbs_marl.envs.rollout: deterministic (the mode
    of its distribution, or the greedy Q-value), fed our World's observations, masks and state as the
    PettingZooWrapper feeds the env's."""
    policy = experiment.policy

    def act(world) -> np.ndarray:
        b, n = world.n_envs, world.n_uavs
        agents = TensorDict({"observation": torch.as_tensor(world.observations(observe_others)),
                             "action_mask": torch.as_tensor(world.action_masks().astype(bool))}, batch_size=[b, n])
        td = TensorDict({GROUP: agents, "state": torch.as_tensor(world.global_state())}, batch_size=[b])
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            return policy(td)[GROUP, "action"].numpy()

    return act


# --------------------------------------------------------------------------------------------------
# one run


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt  # BenchMARL's Experiment.run closes its collector and logger on it, then re-raises


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m uavbs_marl.integrations.benchmarl",
                                description="Train one of BenchMARL's algorithms on a uavbs config and write a run "
                                            "directory (`study`: the ecosystem study; see its --help).")
    p.add_argument("--algorithm", required=True, choices=tuple(ALGORITHMS), help="BenchMARL algorithm")
    p.add_argument("--config", type=Path, help="experiment TOML file (default: the paper's setup)")
    p.add_argument("--frames", type=int, help=f"environment steps to train for, one per t with all UAVs together "
                                              f"(default {DEFAULT_FRAMES:,}; --quick: {QUICK_FRAMES:,})")
    p.add_argument("--seed", type=int, help="seed of the env and of BenchMARL (default: the config's train.seed)")
    p.add_argument("--out", help="run directory (default: runs/<scenario>_n<N>_s<seed>__benchmarl-<algorithm>)")
    p.add_argument("--force", action="store_true", help="replace the run directory given by --out (only one this "
                                                        "project wrote: it holds .uavbs-run)")
    p.add_argument("--quick", action="store_true", help=f"{QUICK_FRAMES:,} frames and short evaluations: seconds")
    return p.parse_args(argv)


def run_main(argv) -> int:
    args = parse_args(argv)
    if MISSING is not None:
        print(f"error: BenchMARL is not importable here ({MISSING}); it needs its own venv: make setup-benchmarl, "
              "then .venv-benchmarl/bin/python -m uavbs_marl.integrations.benchmarl ... (docs/interop.md)", file=sys.stderr)
        return 2
    frames = args.frames if args.frames is not None else QUICK_FRAMES if args.quick else DEFAULT_FRAMES
    try:
        cfg = resolve(args.config, seed=args.seed, names={"seed": "--seed"})
        check_int("--frames", frames, 10, 10**10)
        default = f"{default_run_dir(cfg).name}__benchmarl-{args.algorithm}"
        out = args.out if args.out is not None else str(Path("runs") / rundir.safe_name(default))
        rd = rundir.create(out, args.force)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    with rd:
        old = {sig: signal.signal(sig, _raise_interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            return _train(args.algorithm, cfg, frames, rd.path, args.quick)
        except KeyboardInterrupt:
            print(f"interrupted: {rd.path} holds no result; rerun with --force to start it over (the study does)",
                  file=sys.stderr)
            return 130
        except OSError as err:
            print(f"error: writing {rd.path}: {rundir.disk_error_text(err)}", file=sys.stderr)
            return 1
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)


def _train(algorithm: str, cfg: ExperimentConfig, frames: int, run_dir: Path, quick: bool) -> int:
    name = f"benchmarl-{algorithm}"
    print(f"run directory: {run_dir}\n{cfg.scenario!r}", flush=True)
    rundir.atomic_write(run_dir / "config.toml", dump_toml(cfg.to_dict()))
    reference = reference_values(cfg)
    (run_dir / "benchmarl").mkdir()
    experiment, hyper = make_experiment(algorithm, cfg, frames, run_dir / "benchmarl", quick)
    rundir.atomic_write(run_dir / "hyperparameters.json", json.dumps(hyper, indent=1))
    t0 = time.perf_counter()
    experiment.run()
    wall = time.perf_counter() - t0
    steps = int(experiment.total_frames)
    meta = {"episode": steps // cfg.scenario.flight_time, "env_steps": steps, "wall_time_s": wall,
            "finished": steps >= frames}
    entry = summarize_policy(world_policy(experiment, cfg.env.observe_others), cfg, meta, reference)
    entry.update(library=f"benchmarl {hyper['benchmarl']}", algorithm=algorithm,
                 benchmarl_output=str(Path(experiment.folder_name).relative_to(run_dir)))
    # the trainer's one-line result; the run record names BenchMARL's learner (a wall-time run reads it)
    print_summary(write_summary(run_dir, cfg, reference, {name: entry}, names=[name]))
    return 0


# --------------------------------------------------------------------------------------------------
# the study


def study_runs(configs, learners, seeds: int, steps: int, config_dir: Path) -> list[Run]:
    """Every learner on every config and seed, each for `steps` environment steps (whole episodes:
    `steps` // T of them, so `steps` should be a multiple of every config's T)."""
    flight = {c: load_config(config_dir / f"{c}.toml").scenario.flight_time for c in configs}
    return [Run(c, learner, STUDY_VARIANT, s, max(1, steps // flight[c]))
            for c in configs for learner in learners for s in range(seeds)]


def study_chains(configs, learners, seeds: int, steps: int, config_dir: Path) -> list[list[Run]]:
    """The study's runs in the order they run: per config and seed, BenchMARL's MAPPO run first and after it the
    on-policy learners' default-setting runs, the rate run and then the wall-time run that needs both (one chain,
    the longest first); every other run a chain of its own."""
    runs = study_runs(configs, learners, seeds, steps, config_dir)
    native = [r for r in runs if r.learner in ON_POLICY_NATIVE]
    chains = []
    for c in configs:
        for s in range(seeds):
            rival = [r for r in runs if (r.config, r.learner, r.seed) == (c, WALL_RIVAL, s)]
            ours = [r for r in native if (r.config, r.seed) == (c, s)]
            rates = [Run(c, r.learner, RATE_VARIANT, s, RATE_ROLLOUTS * _default_n_envs(r.learner)) for r in ours]
            walls = [Run(c, r.learner, WALL_VARIANT, s, 0, after=(rival[0].name, rate.name))
                     for r, rate in zip(ours, rates)] if rival else []
            if rates:
                chains.append(rival + rates + walls)
    chained = {r.name for chain in chains for r in chain}
    return chains + [[r] for r in runs if r.name not in chained]


def _default_n_envs(learner: str) -> int:
    return registry.LEARNERS[learner].config().n_envs


@dataclasses.dataclass(frozen=True)
class StudyChanges:
    """One native run's changes to its config, as a sweep plan (`changes` and `run_figures` are what
    plans.write_config asks of one)."""

    tables: dict
    run_figures: bool = False

    def changes(self, variant: str, learner: str | None = None) -> dict:
        return self.tables


def study_changes(run: Run, config_dir: Path) -> dict:
    """An on-policy learner's equal-steps run collects as BenchMARL's on-policy runs of the budget do: n_envs
    episodes of T steps per rollout, n_envs = batch_plan's frames per batch / T. Every other run: its config as it is."""
    if run.variant != STUDY_VARIANT or run.learner not in ON_POLICY_NATIVE:
        return {}
    T = load_config(config_dir / f"{run.config}.toml").scenario.flight_time
    batch = batch_plan(run.episodes * T, "mappo")["on_policy_collected_frames_per_batch"]
    return {run.learner: {"n_envs": max(1, batch // T)}}


def start_study_run(run: Run, out: Path, config_dir: Path, sp=None) -> executor.Launch | str:
    """Our learners' runs as the sweep launches them (train, --resume where partial); BenchMARL's runs as this
    module's command, launched in the same process discipline (the local backend's: its own process group, behind
    the orphan guard)."""
    if not run.learner.startswith("benchmarl-"):
        return executor.prepare_trainer(run, out, config_dir, StudyChanges(study_changes(run, config_dir)))
    run_dir = out / run.name
    state = rundir.status(run_dir)
    if state == rundir.FINISHED:
        return "skipped (done)"
    if state == rundir.RUNNING:
        return f"LOCKED by a running trainer ({executor.holder_text(run_dir)}): not started; rerun the study when it has ended"
    config = config_dir / f"{run.config}.toml"
    frames = run.episodes * load_config(config).scenario.flight_time
    cmd = [sys.executable, "-m", "uavbs_marl.integrations.benchmarl", "--algorithm", run.learner.split("-", 1)[1],
           "--config", str(config), "--frames", str(frames), "--seed", str(run.seed), "--out", str(run_dir),
           "--force"]
    note = " (started over: a BenchMARL run does not resume)" if state == rundir.INTERRUPTED else ""
    return executor.Launch(run, cmd, run_dir, config, executor.log_path(run, out), note)


def study_main(argv) -> int:
    p = argparse.ArgumentParser(prog="python -m uavbs_marl.integrations.benchmarl study",
                                description="BenchMARL's MAPPO, QMIX and IQL and our tabular, DQN, IPPO and MAPPO learners, "
                                            "each run given the same budget of environment steps (our IPPO and MAPPO "
                                            "also BenchMARL's MAPPO's wall time).")
    p.add_argument("--out", type=Path, default=Path("runs/ecosystem"), help="folder of the run directories")
    p.add_argument("--workers", type=int, default=2, help="runs at once (default 2)")
    p.add_argument("--steps", type=int, help=f"environment steps per run (default {STUDY_STEPS:,}; --quick: "
                                             f"{QUICK_STEPS:,}); a multiple of every config's T")
    p.add_argument("--seeds", type=int, default=3, help="seeds per config and learner (default 3; --quick: 1)")
    p.add_argument("--configs", nargs="+", default=list(STUDY_CONFIGS), help="config names in configs/")
    p.add_argument("--learners", nargs="+", default=list(STUDY_LEARNERS), choices=STUDY_LEARNERS)
    p.add_argument("--quick", action="store_true", help="a tiny budget and one seed: minutes")
    args = p.parse_args(argv)
    if MISSING is not None:
        print(f"error: BenchMARL is not importable here ({MISSING}): make setup-benchmarl, then run the study with "
              ".venv-benchmarl/bin/python", file=sys.stderr)
        return 2
    steps = args.steps if args.steps is not None else QUICK_STEPS if args.quick else STUDY_STEPS
    seeds = 1 if args.quick and args.seeds == 3 else args.seeds
    config_dir = ROOT / "configs"
    try:
        check_int("--workers", args.workers, 1, 1024)
        check_int("--seeds", seeds, 1, 1000)
        check_int("--steps", steps, 1, 10**10)
        chains = study_chains(args.configs, args.learners, seeds, steps, config_dir)
        runs = [r for chain in chains for r in chain]
        args.out.mkdir(parents=True, exist_ok=True)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"error: --out {args.out}: cannot be made a folder ({err.strerror or err})", file=sys.stderr)
        return 2
    print(f"{len(runs)} runs of {steps:,} environment steps, {args.workers} at a time, into {args.out}", flush=True)
    t0 = time.perf_counter()
    with executor.Interrupt() as interrupt:
        counts = executor.run_chains(chains, args.out, config_dir, args.workers, interrupt, prepare=start_study_run)
        wall = time.perf_counter() - t0
        entry = {"argv": argv, "command": "python -m uavbs_marl.integrations.benchmarl study " + " ".join(argv),
                 "mode": "ecosystem", "backend": "local", "workers": args.workers, "runs": len(runs),
                 "ran": counts["done"] - counts["skipped"] - counts["locked"], "skipped": counts["skipped"],
                 "failed": counts["failed"], "wall_s": round(wall, 1), "steps": steps, "machine": machine()}
        if interrupt.signum is not None:
            entry.update(interrupted=signal.Signals(interrupt.signum).name, stopped=counts["stopped"])
        executor.record_timing(args.out, entry)
    if interrupt.signum is not None:
        print(f"{signal.Signals(interrupt.signum).name}: study stopped after {wall:.0f} s; resume with the same command",
              file=sys.stderr)
        return 128 + interrupt.signum
    print(f"study finished in {wall:.0f} s; {counts['failed']} failed. Table: python -m uavbs_marl.report {args.out}",
          flush=True)
    return 1 if counts["failed"] or counts["locked"] else 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["study"]:
        return study_main(argv[1:])
    return run_main(argv)


if __name__ == "__main__":
    sys.exit(main())
