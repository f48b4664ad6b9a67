"""The library layer: the one way a run happens, whoever starts it (the `train` CLI, a Tune trial, a Ray task,
the BenchMARL integration, a notebook).

    from uavbs_marl import experiment

    cfg = experiment.resolve("configs/paper_n2.toml", agent="dqn", seed=3)   # every value validated, once
    experiment.run(cfg, "runs/paper_n2_dqn_s3")          # train, checkpoint, summary.json, figures
    experiment.resume("runs/paper_n2_dqn_s3")             # continue an interrupted run exactly

A run directory (see `rundir`) holds config.toml (the resolved configuration: rerun it with --config),
metrics.csv (one row per episode and learner), each learner's checkpoint (its registered format),
summary.json ("run": what the run is; "reference": the bracket of the optimum; "learners": per learner
the greedy policy's expected mean sum rate, its scores against the bracket and its trajectory) and the
figures fig2_trajectory.png and fig3_learning_curves.png.

Ctrl-C or SIGTERM stops within seconds: at the end of the current chunk of episodes (chunks are kept
short), or, for a learner whose single rollout is slow, inside it (the run then goes back to its last
checkpoint). A checkpoint is written, and a resumed run ends where the uninterrupted run would have
ended, bit for bit. The run directory is locked while a run writes it (one writer), and every file in it
is written atomically.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from . import checkpoint, loggers, rundir
from ._version import __version__
from .agents import registry
from .agents.learner import METRICS, TrainingInterrupted
from .agents.registry import check_device
from .config import ExperimentConfig, config_from_dict, load_config
from .envs.families import DRAWN
from .envs.rollout import random_policy, rollout
from .plots import make_figures
from .references.bracket import certify, closed
from .references.experts import make_expert
from .resources import check_experiment
from .validation import ConfigError, check_bool, dump_toml

# A learner whose train() cannot be asked to stop inside a chunk (the compiled table loop) runs chunks
# of about this many seconds, so a stop request waits no longer; the first chunk is small until the
# speed is known.
CHUNK_SECONDS = 1.0
FIRST_CHUNK = 1_000
CHECKPOINT_SECONDS = 60.0  # a checkpoint at least this often, besides every checkpoint_every episodes

OVERRIDES = ("n_uavs", "agent", "episodes", "seed", "device", "train_maps", "tensorboard")


def resolve(config: str | Path | dict | ExperimentConfig | None = None, *, names: dict[str, str] | None = None,
            **overrides) -> ExperimentConfig:
    """The one way a config file (or dict, or config) and overrides become the run's `ExperimentConfig`.

    overrides: n_uavs (replaces the scenario's; landing cells by rule), agent, episodes (every learner's
    count), seed, device, train_maps (a family's distinct training maps), tensorboard (log.tensorboard); None
    leaves a value as it is. Every
    value is validated here, once: a bad override is named as the caller knows it (`names`: e.g. {"seed": "--seed"} for a command line; default the
    keyword), a bad file value by its field. The scenario in the result is the world that is flown (n_uavs
    applied), so config.toml says what ran. Memory and set-up time are checked before anything is computed."""
    unknown = sorted(set(overrides) - set(OVERRIDES))
    if unknown:
        raise TypeError(f"resolve() got unknown overrides {unknown}; allowed: {', '.join(OVERRIDES)}")
    if isinstance(config, ExperimentConfig):
        cfg = config
    elif isinstance(config, dict):
        cfg = config_from_dict(config)
    elif config is None or isinstance(config, (str, os.PathLike)):
        cfg = load_config(config)
    else:
        raise ConfigError("config", config, "must be a config file's path (str or Path), a dict of its tables, an "
                                            "ExperimentConfig, or None (the paper's defaults)")
    try:
        cfg = _apply(cfg, overrides)
    except ConfigError as err:
        given = _override_of_field(err.field)
        if given is not None and overrides.get(given) is not None:
            raise ConfigError((names or {}).get(given, given), err.value, err.allowed) from None
        raise
    check_reads_maps(cfg)
    try:
        loggers.check(cfg.log)  # a logger's package, before anything is computed
    except ConfigError as err:
        if overrides.get("tensorboard") is not None:
            raise ConfigError((names or {}).get("tensorboard", "tensorboard"), err.value, err.allowed) from None
        raise
    given = overrides.get("device") is not None
    check_device(cfg, (names or {}).get("device", "device") if given else "train.device")
    return cfg


def check_reads_maps(cfg: ExperimentConfig) -> None:
    """A family's maps, or a map observation, need a learner that reads maps (`LearnerSpec.maps`)."""
    if cfg.family is None and cfg.env.observation == "position":
        return
    readers = [s.name for s in registry.LEARNERS.values() if s.maps]
    for spec in cfg.learner_specs():
        if not spec.maps:
            why = ("flies a family of maps ([scenario.family])" if cfg.family is not None else
                   f"observes env.observation = {cfg.env.observation!r}")
            raise ConfigError("train.agent", cfg.train.agent,
                              f"must be a learner that reads maps ({', '.join(readers)}): this experiment {why}, and "
                              f"{spec.name} learns from the paper's (x, y, t) alone")
    if cfg.family is not None and cfg.env.observation == "position":
        raise ConfigError("env.observation", "position", "must be map or map_centred with [scenario.family]: a policy "
                          "that sees only (x, y, t) cannot tell one map from another")


def _override_of_field(field: str) -> str | None:
    """The override that sets a config field, so that an error names what the caller gave."""
    fixed = {"env.n_uavs": "n_uavs", "train.agent": "agent", "train.seed": "seed", "train.device": "device",
             "scenario.family.train_maps": "train_maps", "log.tensorboard": "tensorboard"}
    if field in fixed:
        return fixed[field]
    return "episodes" if field in {f"{name}.episodes" for name in registry.names()} else None


def _apply(cfg: ExperimentConfig, overrides: dict[str, Any]) -> ExperimentConfig:
    data = cfg.to_dict()
    if overrides.get("n_uavs") is not None:
        data["env"]["n_uavs"] = overrides["n_uavs"]
    for name in ("agent", "episodes", "seed", "device"):
        if overrides.get(name) is not None:
            data["train"][name] = overrides[name]
    if overrides.get("tensorboard") is not None:
        data.setdefault("log", {})["tensorboard"] = overrides["tensorboard"]
    if overrides.get("train_maps") is not None:
        if cfg.family is None:
            raise ConfigError("scenario.family.train_maps", overrides["train_maps"],
                              "needs a config with a [scenario.family] table: this one is a single map")
        data["scenario"]["family"]["train_maps"] = overrides["train_maps"]
    episodes = data["train"].pop("episodes", None)
    if episodes is not None:  # the resolved file names each learner's own count
        for name in registry.names():
            data[name]["episodes"] = episodes
    cfg = config_from_dict(data)
    # Apply n_uavs to the scenario itself, so config.toml's [scenario] is the world that was flown.
    resolved = cfg.to_dict()
    if cfg.family is None:
        resolved["scenario"] = cfg.resolved_scenario().to_dict()
    elif cfg.env.n_uavs is not None:  # the family's template takes the UAVs; its maps are drawn over it
        template = cfg.template.with_n_uavs(cfg.env.n_uavs).to_dict()
        resolved["scenario"] = {**{k: v for k, v in template.items() if k not in DRAWN},
                                "family": cfg.family.to_dict()}
    resolved["env"].pop("n_uavs", None)
    cfg = config_from_dict(resolved)
    check_experiment(cfg)  # memory and setup time, before anything is written or computed
    return cfg


def default_run_dir(cfg: ExperimentConfig) -> Path:
    """runs/<scenario>_n<N>_s<seed>; the name is sanitised, so a scenario name cannot lead elsewhere."""
    return rundir.default_path(cfg.scenario.name, cfg.scenario.n_uavs, cfg.train.seed)


class StopSignals:
    """While entered, Ctrl-C and SIGTERM go to `self._handle(signum, frame)`; the handlers before are restored
    on exit. The trainer's `StopRequest` and the sweep's `executor.Interrupt` say what a signal means."""

    def __enter__(self):
        self._old = {sig: signal.signal(sig, self._handle) for sig in (signal.SIGINT, signal.SIGTERM)}
        return self

    def _handle(self, signum, frame):
        raise NotImplementedError

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


class StopRequest(StopSignals):
    """Turns Ctrl-C and SIGTERM into a flag checked between chunks of episodes."""

    def __init__(self):
        self.requested = False

    def _handle(self, signum, frame):
        if self.requested:
            if signum == signal.SIGINT:  # a second Ctrl-C: the user insists
                raise KeyboardInterrupt
            # A repeated SIGTERM asks for what is already under way (a supervisor, or the kernel's
            # parent-death signal, may send it more than once): the checkpoint still gets written.
            return
        self.requested = True
        print(f"\n{signal.Signals(signum).name}: stopping and writing a checkpoint ...", file=sys.stderr, flush=True)


class SetupStopped(KeyboardInterrupt):
    """Ctrl-C or SIGTERM while the run is being set up (config, maps, reference): nothing to checkpoint yet."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def setup_stop(received: list[int] | None = None):
    """Ctrl-C and SIGTERM raise SetupStopped while the setup runs (the maps and the reference are loops and numpy
    calls of seconds at most between two chances to stop: a stop takes effect within seconds). `received`: each
    signal's number is appended to it, so that a caller can tell an error that the stop caused (numba turns an
    exception raised inside its dispatch into a SystemError) from one of its own."""
    def handle(signum, frame):
        if received is not None:
            received.append(signum)
        raise SetupStopped(signum)

    old = {sig: signal.signal(sig, handle) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


class MetricsError(ValueError):
    """metrics.csv is missing, corrupt, or does not match the checkpoints: resuming would lose data."""


class MetricsFile:
    """metrics.csv: appended chunk by chunk; on resume, checked against the checkpoints and cut back to them."""

    HEADER = ("learner", "episode") + METRICS

    def __init__(self, path: Path):
        self.path = path
        if not path.exists():
            rundir.atomic_write(path, ",".join(self.HEADER) + "\n")

    def truncate(self, kind: str, episodes: int) -> None:
        """Drop `kind`'s rows from episode `episodes` on (written after its last checkpoint). Streams
        the file, so it works for runs of millions of episodes."""
        self.reconcile({kind: episodes}, check=False)

    def reconcile(self, checkpoints: dict[str, int], check: bool = True) -> list[str]:
        """Make the file match the checkpoints: learner k keeps exactly its rows 0 .. checkpoints[k] - 1.

        Dropped (and returned as notes): a torn last line (no newline, or the wrong number of fields:
        a write cut by a kill or a full disk) and rows past a checkpoint. Refused with `MetricsError`
        (with `check`): another header, an unparseable row elsewhere, a learner not in `checkpoints`,
        rows out of order, or fewer rows than a checkpoint's episodes. The file is rewritten atomically,
        and only if something was dropped."""
        seen = {k: 0 for k in checkpoints}
        dropped = {k: 0 for k in checkpoints}
        notes: list[str] = []

        def bad(lineno: int, what: str):
            return MetricsError(f"{self.path} line {lineno}: {what}. The file does not match the run's checkpoints; "
                                f"restore it from a copy, or start the run over with --out {self.path.parent} --force")

        try:
            with self.path.open(newline="") as src, rundir.atomic_open(self.path, "w") as dst:
                if not self._filter(src, dst, checkpoints, check, seen, dropped, notes, bad):
                    raise _Unchanged  # abandons the temporary file: the file stays as it is
        except _Unchanged:
            pass
        except UnicodeDecodeError as err:
            raise bad(0, f"not text ({err})") from None
        if check:
            for kind, episodes in checkpoints.items():
                if seen[kind] < episodes:
                    raise MetricsError(
                        f"{self.path} holds {seen[kind]:,} {kind} rows but its checkpoint is at episode "
                        f"{episodes:,}: rows are missing. Restore the file from a copy, or start the run "
                        f"over with --out {self.path.parent} --force")
        notes += [f"dropped {n:,} {k} rows past its checkpoint (episode {checkpoints[k]:,})"
                  for k, n in dropped.items() if n]
        return notes

    def _filter(self, src, dst, checkpoints, check, seen, dropped, notes, bad) -> bool:
        """Copy the rows to keep from src to dst (see `reconcile`); True if any was left out."""
        header = ",".join(self.HEADER) + "\n"
        width = len(self.HEADER)
        changed = False
        first = src.readline()
        if first != header:
            if check:
                raise bad(1, f"header {first.strip()[:80]!r} is not {header.strip()!r}")
            first = header
        dst.write(first)
        line = src.readline()
        lineno = 1
        while line:
            lineno += 1
            nxt = src.readline()
            last = not nxt
            fields = line.rstrip("\n").split(",")
            if last and (not line.endswith("\n") or len(fields) != width):
                notes.append(f"dropped a torn last line ({line[:60]!r})")
                changed = True
                break
            kind = fields[0]
            if kind not in checkpoints:
                if check:
                    raise bad(lineno, f"learner {kind[:40]!r} is not one of this run's ({', '.join(checkpoints)})")
                dst.write(line)  # another learner's row, kept as it is (truncate cuts one learner)
                line = nxt
                continue
            try:
                if len(fields) != width:
                    raise ValueError(f"{len(fields)} fields where {width} belong")
                episode = int(fields[1])
                if check:
                    list(map(float, fields[2:]))
            except ValueError as err:
                raise bad(lineno, f"unreadable row ({err})") from None
            if episode >= checkpoints[kind]:
                dropped[kind] += 1
                changed = True
            elif check and episode != seen[kind]:
                raise bad(lineno, f"{kind} episode {episode} where episode {seen[kind]} comes next")
            else:
                seen[kind] += 1
                dst.write(line)
            line = nxt
        return changed

    def append(self, kind: str, first_episode: int, metrics: dict[str, np.ndarray]) -> None:
        n = len(metrics["mean_sum_rate"])
        # one %-format per row: 7 times faster than numpy's char.mod + join (a tabular run writes 10^6 rows)
        row = kind.replace("%", "%%") + ",%d" + ",%.6g" * len(METRICS)
        cols = [range(first_episode, first_episode + n)]
        cols += [np.asarray(metrics[c], dtype=np.float64).tolist() for c in METRICS]
        with self.path.open("a") as fh:
            fh.write("\n".join([row % r for r in zip(*cols)]) + "\n")

    def sync(self) -> None:
        """Flush the rows to disk: called before each checkpoint, so no checkpoint is ahead of its rows."""
        with contextlib.suppress(OSError):
            fd = os.open(self.path, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)


def make_learner(kind: str, cfg: ExperimentConfig, warm: bool = True):
    """Learner `kind` of `cfg`, fresh (`registry.make_learner`), given the references' expert if it learns from one:
    the library layer is where agents/ and references/ meet (neither imports the other). With `warm` and an
    `init_from` in its section, started from that run's actor (`warm_start`)."""
    learner = registry.make_learner(kind, cfg, expert=make_expert)
    source = getattr(getattr(cfg, kind), "init_from", "")
    if warm and source:
        warm_start(learner, kind, cfg, Path(source))
    return learner


WARM_SOURCES = ("dagger", "bc")  # the learners whose actor a PPO learner can start from (PPO's own network)


def warm_source(kind: str, cfg: ExperimentConfig, source: Path) -> tuple[str, dict]:
    """(learner, checkpoint state) of the bc or dagger run `source` that `kind` of `cfg` may start from; refuses,
    naming what differs, a folder that is no such run or whose actor has another shape (map size, N, observation,
    network) or was trained for another association."""
    field = f"{kind}.init_from"
    if not (source / rundir.CONFIG).is_file():
        raise ConfigError(field, str(source), "is not a run directory (no config.toml in it)")
    src_cfg = load_config(source / rundir.CONFIG)
    found = [k for k in WARM_SOURCES if checkpoint.checkpoint_path(source, k).exists()]
    if not found:
        held = [k for k in registry.LEARNERS if checkpoint.checkpoint_path(source, k).exists()]
        raise ConfigError(field, str(source), f"holds no bc or dagger checkpoint to start {kind} from (it holds "
                                              f"{', '.join(held) or 'no checkpoint'}; only an imitation learner's "
                                              "actor is PPO's network)")
    src_kind = found[0]
    state, _ = checkpoint.load(source, src_kind, src_cfg.to_dict())
    sig, mine = state["signature"], cfg.resolved_scenario()
    theirs = sig["scenario"]
    want = {"UAVs (n_uavs)": (len(theirs["landing"]), mine.n_uavs),
            "grid width": (theirs["width"], mine.width), "grid height": (theirs["height"], mine.height),
            "env.observation": (sig.get("observation", "position"), cfg.env.observation),
            "env.observe_others": (sig["observe_others"], cfg.env.observe_others),
            "env.association": (sig["association"], cfg.env.association),
            f"{kind}.hidden": (sig["cfg"]["hidden"], getattr(cfg, kind).hidden),
            f"{kind}.activation": (sig["cfg"]["activation"], getattr(cfg, kind).activation),
            f"{kind}.share_parameters": (sig["cfg"]["share_parameters"], getattr(cfg, kind).share_parameters),
            # PPO reads the rates as the world gives them (agents/imitation.py's rate_sharpen)
            "rates as the world gives them (rate_sharpen 1)": (sig["cfg"].get("rate_sharpen", 1.0), 1.0)}
    diff = [f"{name} {a!r} there, {b!r} here" for name, (a, b) in want.items() if a != b]
    if diff:
        raise ConfigError(field, str(source), f"holds a {src_kind} actor of another shape than this {kind}'s: "
                                              + "; ".join(diff))
    return src_kind, state


def warm_start(learner, kind: str, cfg: ExperimentConfig, source: Path) -> None:
    """Start PPO learner `kind` from the bc or dagger actor of run `source` (`warm_source`), its critic regressed on
    that actor's returns (`PPOLearner.warm_start`; docs/experts.md)."""
    if not hasattr(learner, "warm_start"):
        raise ConfigError(f"{kind}.init_from", str(source), f"{kind} cannot start from another run's actor (only "
                                                            "ippo and mappo can)")
    _, state = warm_source(kind, cfg, source)
    learner.warm_start(state["actor"])


class _Unchanged(Exception):
    """Nothing to rewrite: abandons MetricsFile.reconcile's temporary file, leaving the file as it is."""


def restore(kind: str, cfg: ExperimentConfig, run_dir: Path) -> tuple[Any, float]:
    """Learner `kind` as its checkpoint in run_dir left it (a fresh one if there is none), and its wall time."""
    if not checkpoint.checkpoint_path(run_dir, kind).exists():
        return make_learner(kind, cfg), 0.0
    learner = make_learner(kind, cfg, warm=False)  # the checkpoint holds the warm start's outcome
    state, header = checkpoint.load(run_dir, kind, cfg.to_dict())
    try:
        learner.load_state_dict(state)
    except (ValueError, RuntimeError, KeyError, TypeError) as err:  # intact file, state this learner cannot take
        raise checkpoint.CheckpointError(f"{checkpoint.checkpoint_path(run_dir, kind)} does not fit this run's "
                                         f"learner ({type(err).__name__}: {err})") from None
    return learner, float(header.get("wall_time_s", 0.0))


class LearnerRun:
    """One learner of a run directory, trained chunk by chunk: each chunk's rows appended to metrics.csv, its
    wall time counted, its checkpoint written on request. The trainer's loop (`train_learner`) and a Tune trial
    (which trains several seeds side by side) both drive one; training in chunks is bit-identical to training
    at once."""

    def __init__(self, kind: str, cfg: ExperimentConfig, run_dir: Path, metrics: MetricsFile,
                 start: tuple[Any, float] | None = None):
        self.kind, self.cfg, self.run_dir, self.metrics = kind, cfg, run_dir, metrics
        self.log = loggers.open_log(cfg.log, run_dir, kind)  # TensorBoard's events beside the rows ([log])
        self.learner, self.wall = start if start is not None else (make_learner(kind, cfg), 0.0)
        self.total = self.learner.cfg.episodes

    @property
    def finished(self) -> bool:
        return self.learner.episode >= self.total

    def train(self, n: int, **kwargs) -> tuple[dict[str, np.ndarray], float]:
        """The next min(n, left) episodes; their metrics and wall time. Raises TrainingInterrupted (from the
        learner's should_stop) with nothing appended: then `rewind`."""
        first = self.learner.episode
        t0 = time.perf_counter()
        m = self.learner.train(min(n, self.total - first), **kwargs)
        dt = time.perf_counter() - t0
        self.wall += dt
        self.metrics.append(self.kind, first, m)
        self.log.append(first, m, dt)
        return m, dt

    def rewind(self) -> None:
        """Back to the last checkpoint and its rows (a learner stopped mid-rollout cannot be saved)."""
        self.learner = None  # its memory goes before the restored learner's comes
        self.learner, self.wall = restore(self.kind, self.cfg, self.run_dir)
        self.metrics.truncate(self.kind, self.learner.episode)
        self.log.truncate(self.learner.episode)

    def save(self) -> None:
        self.metrics.sync()  # no checkpoint is ahead of its rows
        self.log.sync()
        checkpoint.save(self.run_dir, self.kind, self.learner.state_dict(), self.cfg.to_dict(),
                        {"episode": self.learner.episode, "wall_time_s": self.wall})

    def meta(self) -> dict[str, Any]:
        return {"episode": self.learner.episode, "wall_time_s": self.wall, "finished": self.finished}

    def summary(self, reference: dict[str, Any]) -> dict:
        return summarize(self.kind, self.learner, self.cfg, self.meta(), reference)


def train_learner(kind: str, cfg: ExperimentConfig, run_dir: Path, metrics: MetricsFile, stop: StopRequest,
                  start: tuple[Any, float] | None, quiet: bool) -> LearnerRun:
    """Train (or continue) one learner to its episodes, or until a stop request; checkpointed at the end.

    `start`: the learner and wall time restored from its checkpoint (None: a fresh learner)."""
    spec = registry.get(kind)
    lr = LearnerRun(kind, cfg, run_dir, metrics, start)
    every = cfg.train.checkpoint_every or max(spec.chunk, lr.total // 50)
    last_saved, last_saved_at = lr.learner.episode, time.monotonic()
    # A learner that can be asked to stop inside train() runs full chunks; another, chunks of about
    # CHUNK_SECONDS.
    stoppable = spec.stops_inside
    step = getattr(lr.learner.cfg, "n_envs", 1)  # train(n) rounds n up to a multiple of this
    chunk = spec.chunk if stoppable else min(spec.chunk, FIRST_CHUNK)
    kwargs = {"should_stop": lambda: stop.requested} if stoppable else {}
    bar = tqdm(total=lr.total, initial=lr.learner.episode, desc=f"{kind:7s}", unit="ep", disable=quiet,
               dynamic_ncols=True, smoothing=0.1)
    interrupted = False
    while not lr.finished and not stop.requested:
        first = lr.learner.episode
        try:
            m, dt = lr.train(chunk, **kwargs)
        except TrainingInterrupted:
            interrupted = True
        if interrupted:  # (outside the except block: the learner's memory goes with it)
            lr.rewind()
            break
        bar.update(lr.learner.episode - first)
        bar.set_postfix(rate=f"{np.mean(m['mean_sum_rate']):.3f}", eps=f"{m['epsilon'][-1]:.3f}")
        if not stoppable:  # sized by the episodes just trained
            chunk = int(min(spec.chunk, max(step, (lr.learner.episode - first) * CHUNK_SECONDS / max(dt, 1e-6))))
        if lr.learner.episode - last_saved >= every or time.monotonic() - last_saved_at >= CHECKPOINT_SECONDS:
            lr.save()
            last_saved, last_saved_at = lr.learner.episode, time.monotonic()
    bar.close()
    if not interrupted:
        lr.save()
    return lr


def trained_learners(run_dir: Path, cfg, config: dict) -> dict:
    """{kind: learner} restored from run_dir's verified checkpoints (`config`: the run's config as written, which
    each checkpoint must match); learners without a checkpoint are left out."""
    learners = {}
    for kind in cfg.learner_names():
        if not checkpoint.checkpoint_path(run_dir, kind).exists():
            continue
        state, header = checkpoint.load(run_dir, kind, config)
        learner = make_learner(kind, cfg)
        if "sample_gen" in state:
            # the replay-sampling generator belongs to the training device (a CUDA one cannot be restored
            # on a CPU); evaluation never samples the replay memory, so the fresh one is kept
            state = {**state, "sample_gen": learner.sample_gen.get_state()}
        try:
            learner.load_state_dict(state)
        except (ValueError, RuntimeError, KeyError, TypeError) as err:
            raise checkpoint.CheckpointError(f"{checkpoint.checkpoint_path(run_dir, kind)} does not fit this run's "
                                             f"learner ({type(err).__name__}: {err})") from None
        learners[kind] = learner
    return learners


def summarize(kind: str, learner, cfg: ExperimentConfig, meta: dict[str, Any], reference: dict[str, Any]) -> dict:
    """The greedy policy's expected performance, against the reference, with its trajectory."""
    out = summarize_policy(learner.policy, cfg, meta, reference)
    summary = registry.get(kind).summary
    if summary is not None:
        out.update(summary(learner, cfg))
    return out


def summarize_policy(policy, cfg: ExperimentConfig, meta: dict[str, Any], reference: dict[str, Any]) -> dict:
    """summary.json's entry of one deterministic `policy(world)` (any learner's, ours or another library's):
    its expected mean sum rate against the reference, its events and its trajectory. `meta`: episode,
    finished, wall_time_s, and env_steps where they are not episodes x T."""
    env = cfg.env
    r = rollout(cfg.scenario, policy, 1, cfg.train.seed, env.association, env.reward_sharing, expected=True)
    value = float(r.mean_sum_rate[0])
    lower, upper = reference.get("lower"), reference.get("upper")
    rand = reference.get("random_mean_sum_rate")
    out = {
        "episodes": int(meta["episode"]),
        # environment steps, one per t with all UAVs together: the budget that compares learners of any library
        "env_steps": int(meta.get("env_steps", int(meta["episode"]) * cfg.scenario.flight_time)),
        "finished": bool(meta["finished"]),
        "wall_time_s": round(float(meta["wall_time_s"]), 3),
        "mean_sum_rate": value,
        "reference_lower": lower,
        "reference_upper": upper,
        "fraction_of_reference": value / lower if lower else None,
        "random_mean_sum_rate": rand,
        # against the best flights found (lower), and against the proven upper bound (certified: a score that
        # no later solver can lower)
        "normalised_score": normalised(value, lower, rand),
        "certified_score": normalised(value, upper, rand),
        "safety_activations": int(r.safety.sum()),
        "boundary_hits": int(r.bumps.sum()),
        "collisions": int(r.collisions.sum()),
        "landed": bool(r.landed[0]),
        "trajectory": {f"uav_{n}": r.cells[0, :, n].tolist() for n in range(cfg.scenario.n_uavs)},
    }
    return out


def normalised(value: float, reference: float | None, random: float | None) -> float | None:
    """(value - random) / (reference - random): 0 for random moves, 1 for the reference. Undefined (None)
    where the reference is no better than random moves (e.g. radio settings that give every position the
    same rate): there is nothing to normalise by."""
    if reference is None or random is None or reference - random <= 1e-12 * max(1.0, abs(reference)):
        return None
    return (value - random) / (reference - random)


def reference_values(cfg: ExperimentConfig) -> dict[str, Any]:
    """The reference bracket (`references.bracket.certify`: the best flights found and a proven upper
    bound, cached per scenario; its compute time left out) and the random policy's expected mean sum rate."""
    env = cfg.env
    out = certify(cfg.scenario, env.association).to_dict()
    # what computing it took is the cache's, not the run's: two runs of one seed computing it side by side
    # (a sweep on a cold cache) would write different summaries
    del out["seconds"]
    rand = rollout(cfg.scenario, random_policy(cfg.train.seed), 2000, cfg.train.seed, env.association,
                   env.reward_sharing, expected=True)
    out["random_mean_sum_rate"] = float(rand.mean_sum_rate.mean())
    return out


def run_record(cfg: ExperimentConfig, names: list[str] | None = None) -> dict[str, Any]:
    """summary.json's "run": what the run is (its scenario, learners, variant and seed, and the code's version),
    so that a reader never parses it out of the directory's name. `names`: the learners of a run that another
    library trained (not its config's train.agent). A run over a family is named by the family and its number of
    training maps (its summary's reference and scores are of training map 0; `generalise` scores the rest)."""
    return {"scenario": cfg.run_name(), "n_uavs": cfg.scenario.n_uavs,
            "learners": cfg.learner_names() if names is None else list(names),
            "variant": cfg.train.variant, "seed": cfg.train.seed, "version": __version__}


def write_summary(run_dir: Path, cfg: ExperimentConfig, reference: dict[str, Any], learners: dict[str, dict],
                  names: list[str] | None = None) -> dict:
    """summary.json, atomically: what the run is, the reference bracket, and each learner's entry."""
    summary = {"run": run_record(cfg, names), "reference": reference, "learners": learners}
    rundir.atomic_write(run_dir / "summary.json", json.dumps(summary, indent=1))
    return summary


def start_run_dir(cfg: ExperimentConfig, out: str | Path | None = None, force: bool = False,
                  flag: str = "--out") -> rundir.RunDir:
    """A new run directory for cfg, locked, with its config.toml (and an empty metrics.csv): `out`, or
    runs/<scenario>_n<N>_s<seed>. `force` replaces only a directory this project wrote."""
    rd = rundir.create(str(out) if out is not None else str(default_run_dir(cfg)), force, flag)
    try:
        rundir.atomic_write(rd.path / "config.toml", dump_toml(cfg.to_dict()))
        MetricsFile(rd.path / "metrics.csv")
    except OSError as err:
        rd.close()
        raise rundir.RunDirError(flag, str(rd.path), f"cannot be written ({rundir.disk_error_text(err)})") from None
    return rd


class Experiment:
    """One run: its resolved config, its locked run directory, and the learners restored from it. Made by
    `Experiment.create` (a new run) or `Experiment.resume` (an interrupted one); `run()` trains it. Every input
    is checked, and the directory locked, before anything in it is touched."""

    def __init__(self, cfg: ExperimentConfig, rd: rundir.RunDir, restored: dict[str, tuple[Any, float]]):
        self.cfg, self.dir, self.restored = cfg, rd, restored
        self.figures: list[Path] = []  # drawn when the run finishes

    @property
    def path(self) -> Path:
        return self.dir.path

    @classmethod
    def create(cls, cfg: ExperimentConfig, out: str | Path | None = None, force: bool = False) -> Experiment:
        loggers.check(cfg.log)  # a logger's missing package, before the run directory is made
        return cls(cfg, start_run_dir(cfg, out, force), {})

    @classmethod
    def resume(cls, run_dir: str | Path, device: str | None = None, flag: str = "--resume",
               device_flag: str = "--device") -> Experiment:
        """The interrupted run in run_dir, its config from config.toml (`device` may move it to another
        device: the numbers do not depend on it). Every checkpoint is verified and loaded, and metrics.csv
        cut back to them, before anything is written: a corrupt checkpoint must not lead to another learner
        training on, nor to summary.json being rewritten."""
        rd = rundir.open_existing(str(run_dir), flag)
        try:
            path = rd.path
            cfg = load_config(path / "config.toml")
            if device is not None:
                cfg.train.device = device
            check_device(cfg, device_flag if device is not None else "train.device")
            kinds = cfg.learner_names()
            restored = {kind: restore(kind, cfg, path) for kind in kinds
                        if checkpoint.checkpoint_path(path, kind).exists()}
            episodes = {kind: (restored[kind][0].episode if kind in restored else 0) for kind in kinds}
            metrics = path / "metrics.csv"
            if not metrics.exists():
                if restored:
                    raise MetricsError(f"{metrics} is missing but the run has checkpoints ("
                                       + ", ".join(f"{k} at episode {e:,}" for k, e in episodes.items() if k in restored)
                                       + f"): restore metrics.csv from a copy, or start the run over with "
                                         f"--out {path} --force")
                MetricsFile(metrics)
            for note in MetricsFile(metrics).reconcile(episodes):
                print(f"metrics.csv: {note}", file=sys.stderr)
            for note in loggers.reconcile(cfg.log, path, episodes):  # the events as the rows: each step once
                print(note, file=sys.stderr)
            return cls(cfg, rd, restored)
        except BaseException:
            rd.close()
            raise

    def close(self) -> None:
        self.dir.close()

    def __enter__(self) -> Experiment:
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False

    def run(self, quiet: bool = False) -> bool:
        """Train every learner of the config in turn, then write summary.json and the figures; True if the
        run finished, False if a stop request ended it (its checkpoints written). A stop during the set-up
        (maps, reference) raises SetupStopped, with nothing lost."""
        cfg, run_dir = self.cfg, self.path
        with setup_stop():
            print(f"run directory: {run_dir}\n{cfg.scenario!r}", flush=True)
            if cfg.family is not None:  # which map the reference, the figures and the summary are of
                fam = cfg.family
                print(f"{fam.kind} family {fam.name or cfg.template.name}: trains over "
                      + (f"its first {fam.train_maps} training maps" if fam.train_maps else "a fresh training map at every draw")
                      + f"; the reference, figures and summary are of {cfg.scenario.name}, training map 0 (held-out "
                      "scores: python -m uavbs_marl.generalise RUN_DIR)", flush=True)
            metrics = MetricsFile(run_dir / "metrics.csv")
            reference = reference_values(cfg)
            print(reference_line(reference), flush=True)
        entries: dict[str, dict] = {}
        with StopRequest() as stop:
            for kind in cfg.learner_names():
                lr = train_learner(kind, cfg, run_dir, metrics, stop, self.restored.pop(kind, None), quiet)
                entries[kind] = lr.summary(reference)
                del lr  # the next learner's memory, not both at once
                if stop.requested:
                    break
            # still under the handlers: a late SIGTERM (a supervisor repeating itself) waits for the summary
            summary = write_summary(run_dir, cfg, reference, entries)
            finished = not stop.requested
            # a finished summary.json marks the run done (a sweep skips it): its figures are drawn under the
            # handlers too, so that a stop arriving now waits for them instead of leaving a done run without them
            self.figures = make_figures(run_dir) if finished and cfg.train.figures else []
        print_summary(summary)
        return finished


def run(cfg: ExperimentConfig, run_dir: str | Path | None = None, force: bool = False, quiet: bool = False) -> bool:
    """Train cfg into a new run directory (see `Experiment.run`); True if it finished."""
    check_run_arguments(cfg, run_dir, force=force, quiet=quiet)
    with Experiment.create(cfg, run_dir, force) as exp:
        return exp.run(quiet)


def check_run_arguments(cfg: Any, run_dir: Any, **flags: Any) -> None:
    """`run`'s arguments, before anything is written: a wrong type is named (a config file's path is what
    `resolve` takes, not `run`)."""
    if not isinstance(cfg, ExperimentConfig):
        hint = (": experiment.resolve(path) reads a config file into one" if isinstance(cfg, (str, os.PathLike, dict))
                else "")
        raise ConfigError("cfg", cfg, f"must be an ExperimentConfig (what experiment.resolve returns){hint}")
    if not (run_dir is None or isinstance(run_dir, (str, os.PathLike))):
        raise ConfigError("run_dir", run_dir, "must be a path (str or Path), or None (runs/<scenario>_n<N>_s<seed>)")
    for name, value in flags.items():
        check_bool(name, value)


def resume(run_dir: str | Path, device: str | None = None, quiet: bool = False) -> bool:
    """Continue the interrupted run in run_dir to where the uninterrupted run would have ended."""
    if not isinstance(run_dir, (str, os.PathLike)):
        raise ConfigError("run_dir", run_dir, "must be a run directory's path (str or Path)")
    check_bool("quiet", quiet)
    with Experiment.resume(run_dir, device) as exp:
        return exp.run(quiet)


def reference_line(ref: dict) -> str:
    """One line: the bracket and the random moves."""
    if closed(ref["lower"], ref["upper"]):
        head = f"reference ({ref['lower_method']}, exact): {ref['lower']:.4f} bit/s/Hz"
    else:
        head = (f"reference: {ref['lower']:.4f} ({ref['lower_method']}) .. {ref['upper']:.4f} bit/s/Hz "
                f"({ref['upper_method']}), gap {100 * ref['gap']:.2f} %")
    return f"{head}; random moves: {ref['random_mean_sum_rate']:.4f}"


def print_summary(summary: dict) -> None:
    """Each learner's one-line result."""
    for kind, s in summary["learners"].items():
        frac = s["fraction_of_reference"]
        print(f"{kind:8s} episodes {s['episodes']:>9,d}  wall {s['wall_time_s']:8.1f} s  "
              f"mean sum rate {s['mean_sum_rate']:.4f}" + (f"  = {100 * frac:.1f} % of the reference" if frac else "")
              + f"  safety activations {s['safety_activations']}  landed {s['landed']}")
