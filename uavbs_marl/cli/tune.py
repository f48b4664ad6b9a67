"""Hyperparameter search on Ray Tune: Optuna's sampler, ASHA early stopping, the normalised score over seeds.

    python -m uavbs_marl.tune --config configs/city30_n1.toml --agent dqn --space space.toml --samples 20 --seeds 3

The search space is a TOML file over any config key, one table per key:

    [dqn.learning_rate]
    loguniform = [1e-4, 3e-3]
    [dqn.epsilon_decay]
    uniform = [7.0, 28.0]
    [dqn.batch_size]
    choice = [32, 64, 128]

Each trial trains the learner on every seed (0 .. S-1) side by side, in chunks of --chunk episodes; after each
chunk it reports the greedy policies' normalised score (0: random moves, 1: the reference flight), mean and minimum
over the seeds, and ASHA stops the trials whose learning curve falls behind. Every seed of every trial is a run
directory (config.toml, metrics.csv, summary.json, the checkpoint) that `python -m uavbs_marl.report` reads.

Written into --out: trials/<trial>/s<seed>/ (the run directories), trials.csv (every trial: its setting, the chunks
it ran, its score mean and minimum) and best.toml (--config with the best setting: `train --config best.toml`
runs it as it is). With --address the trials run on a Ray cluster; --out must then be a folder every node sees.

Then the check on fresh seeds, which the search never saw (S .. S + --fresh-seeds - 1): the config searched
around (base.toml, written by the search: "default") and with the best setting ("tuned"), each at every --fresh-episodes budget (default: the search's),
run by the sweep's machinery (executor.run_chains: one line per run, resumable, Ctrl-C / SIGTERM stop with a
checkpoint) into --out/fresh/<config>__<agent>__<arm>_e<episodes>__s<seed>. study.json records the command and the
search's and the check's wall times; `python -m uavbs_marl.docs --tune DIR` makes the tables. --check-only runs
the check alone on a finished search (the same command plus --check-only; finished runs are skipped).

Ctrl-C or SIGTERM during the search asks Tune to end its trials; study.json then records the search as
"interrupted" (by which signal), no trials.csv or best.toml is written, no check runs, and --check-only refuses
it: the same command restarts the search (the trials so far stay in trials/).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import itertools
import json
import logging
import math
import os
import shlex
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .. import executor, experiment, loggers, rundir
from ..agents import registry
from ..config import config_from_dict, load_config
from ..distributed import RayBackend, check_address
from ..machine import machine
from ..plans import Run
from ..reporting.tables import fresh_arm
from ..validation import ConfigError, dump_toml, read_toml

DISTRIBUTIONS = ("uniform", "loguniform", "choice")
ARMS = ("default", "tuned")  # the fresh-seed check: the config as it is, and with the search's best setting


SEARCH_FILES = ("study.json", "trials.csv", "ray")  # in --out: a search's folder (trials.csv: before study.json)
SET_BY_THE_SEARCH = {"train.seed": "every trial trains seeds 0 .. S-1 (--seeds)",
                     "train.agent": "the learner tuned is --agent"}


def load_space(path: Path, base: dict, agent: str | None = None) -> dict[str, tuple[str, list]]:
    """{"section.key": (distribution, values)} from the space file; every key must be a config key the trials
    train with (not one the search sets itself, nor another learner's), every bound and choice a valid value of
    it (checked by the config's own rules), and an integer setting searched over integers (choice)."""
    data = read_toml(path, "search space")
    space = {}
    defaults = config_from_dict({})
    for section, table in data.items():
        # only what a search may set is listed as allowed: not the scenario, not another learner's section, not
        # the keys the search sets itself
        searchable = [t for t in base if t != "scenario" and (agent is None or t not in registry.names() or t == agent)]
        if section not in base or not isinstance(table, dict):
            raise ConfigError(f"space.{section}", section, f"a config section the trials' settings are in: one of "
                                                          f"{', '.join(searchable)} (not the scenario)")
        if agent is not None and section in registry.names() and section != agent:
            raise ConfigError(f"space.{section}", section, f"the tuned learner's section, [{agent}] (--agent): "
                                                          f"the trials train {agent} alone")
        for key, spec in table.items():
            name = f"{section}.{key}"
            if section == "scenario":
                raise ConfigError(f"space.{name}", key, f"a key of a section the trials' settings are in, "
                                                          f"{', '.join(searchable)} (the scenario is not searched)")
            if key not in _fields(section):
                keys = [k for k in _fields(section) if f"{section}.{k}" not in SET_BY_THE_SEARCH]
                raise ConfigError(f"space.{name}", key, f"a key of [{section}]: {', '.join(keys)}")
            if name in SET_BY_THE_SEARCH:
                raise ConfigError(f"space.{name}", key, f"a key the search does not set itself ({SET_BY_THE_SEARCH[name]})")
            if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in DISTRIBUTIONS:
                raise ConfigError(f"space.{name}", spec, "a table with one of uniform = [low, high], "
                                                         "loguniform = [low, high], choice = [v1, v2, ...]")
            dist, values = next(iter(spec.items()))
            if not isinstance(values, list) or not values or (dist != "choice" and len(values) != 2):
                raise ConfigError(f"space.{name}.{dist}", values,
                                  "[low, high]" if dist != "choice" else "a non-empty list of values")
            if dist != "choice" and _is_integer(defaults, section, key):
                raise ConfigError(f"space.{name}.{dist}", values, "an integer setting: search it over integers, "
                                                                   f"choice = [...] (a {dist} draws fractions)")
            if dist != "choice":
                if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values) \
                        or not values[0] < values[1] or (dist == "loguniform" and values[0] <= 0):
                    raise ConfigError(f"space.{name}.{dist}", values, "two finite numbers low < high"
                                      + (", low > 0" if dist == "loguniform" else ""))
            for v in values:  # the config's own rules, naming the key and the value
                trial = json.loads(json.dumps(base))
                trial[section][key] = v
                try:
                    _resolve(trial, agent)
                except ConfigError as err:
                    why = f"a valid {name}: {err.allowed}" if err.field == name else f"refused with the config: {err}"
                    raise ConfigError(f"space.{name}", v, why) from None
            space[name] = (dist, values)
    if not space:
        raise ConfigError("space", str(path), "at least one key to search over")
    check_combinations(base, space, agent)
    return space


MAX_COMBINATIONS = 64  # corners of a space checked together before the search starts (each a config resolved)


def _resolve(data: dict, agent: str | None):
    """A trial's experiment as the trial resolves it (`trial`): the rules across fields, the learner's, memory."""
    return experiment.resolve(data, agent=agent, seed=0) if agent is not None else config_from_dict(data)


def check_combinations(base: dict, space: dict, agent: str | None) -> None:
    """Values valid alone can be refused together (env.map_refresh above env.map_pool, a network and a replay memory
    that fit alone but not both): the corners of the space (each range's ends, each choice) are resolved as a trial
    resolves its setting, when there are at most MAX_COMBINATIONS of them, so a trial does not fail once Ray runs."""
    corners = [list(dict.fromkeys(values)) for _, values in space.values()]
    if math.prod(len(c) for c in corners) > MAX_COMBINATIONS:
        return
    for combo in itertools.product(*corners):
        setting = dict(zip(space, combo))
        try:
            _resolve(apply(base, setting), agent)
        except ConfigError as err:
            given = ", ".join(f"{k} = {v!r}" for k, v in setting.items())
            raise ConfigError("space", given, f"a setting the search can draw is refused: {err}") from None


def _is_integer(cfg, section: str, key: str) -> bool:
    """Is [section] key an integer setting (its declared type int, or int | None)?"""
    field = next(f for f in dataclasses.fields(getattr(cfg, section)) if f.name == key)
    kinds = {t.strip() for t in str(field.type).split("|")}
    default = getattr(getattr(cfg, section), key)
    return "int" in kinds and "float" not in kinds or (isinstance(default, int) and not isinstance(default, bool)
                                                        and "float" not in kinds)


def _fields(section: str) -> list[str]:
    cfg = config_from_dict({})
    return [f.name for f in dataclasses.fields(getattr(cfg, section))]


def apply(base: dict, setting: dict) -> dict:
    data = json.loads(json.dumps(base))
    for name, value in setting.items():
        section, key = name.split(".", 1)
        data[section][key] = value.item() if hasattr(value, "item") else value  # numpy scalars from a sampler
    return data


def trial(setting: dict, base: dict, agent: str, seeds: int, chunk: int, out: str) -> None:
    """One trial (a Tune function trainable): every seed trained side by side, chunk by chunk, each in its run
    directory (the library's run directory and learner loop, `experiment`); the normalised score over the seeds
    reported after every chunk."""
    from ray import tune

    data = apply(base, setting)
    name = tune.get_context().get_trial_id()
    runs = []
    for seed in range(seeds):
        cfg = experiment.resolve(data, agent=agent, seed=seed)  # the trainer's resolution: config.toml as it writes
        rd = experiment.start_run_dir(cfg, Path(out) / "trials" / name / f"s{seed}", force=True)
        lr = experiment.LearnerRun(agent, cfg, rd.path, experiment.MetricsFile(rd.path / "metrics.csv"))
        runs.append((rd, lr, experiment.reference_values(cfg)))
    try:
        while not runs[0][1].finished:
            scores = []
            for rd, lr, reference in runs:
                lr.train(chunk)
                lr.save()
                entry = lr.summary(reference)
                experiment.write_summary(rd.path, lr.cfg, reference, {agent: entry})
                scores.append(entry["normalised_score"] or 0.0)
            tune.report({"score": sum(scores) / len(scores), "score_min": min(scores),
                         "episodes": runs[0][1].learner.episode})
    finally:
        for rd, _, _ in runs:
            rd.close()


@dataclass(frozen=True)
class FreshPlan:
    """The fresh-seed check as a sweep plan (`changes` and `run_figures` are all that plans.write_config asks
    of one): the searched keys as base.toml has them (the config searched around, as it was: a config that later
    adopts the best setting still gets checked against its old one) or as best.toml has them."""

    default: dict  # {section: {key: value}}
    tuned: dict
    run_figures: bool = False  # as a sweep's runs: the check's figure is the study's

    def changes(self, variant: str, learner: str | None = None) -> dict:
        return self.tuned if fresh_arm(variant)[0] == "tuned" else self.default


def fresh_variant(arm: str, episodes: int) -> str:
    """A fresh run's variant: its arm and budget, "tuned_e27000"."""
    return f"{arm}_e{episodes}"


def fresh_runs(config: str, agent: str, seeds, budgets) -> list[Run]:
    """Both arms on every fresh seed at every budget; arms side by side so that a stopped check leaves pairs."""
    return [Run(config, agent, fresh_variant(arm, n), s, n) for n in budgets for s in seeds for arm in ARMS]


def setting_of(path: Path, space: dict) -> dict:
    """{section: {key: value}}: the searched keys as the config file at path has them."""
    data = load_config(path).to_dict()
    setting: dict = {}
    for name in space:
        section, key = name.split(".", 1)
        setting.setdefault(section, {})[key] = data[section][key]
    return setting


def search_wall_s(out: Path) -> float | None:
    """The search's wall time from Tune's own records (each trial's result.json: when each report came and how
    long its iteration took): the first trial's start to the last trial's last report."""
    starts, ends = [], []
    for path in (out / "ray" / "study").glob("*/result.json"):
        lines = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        if lines:
            starts.append(lines[0]["timestamp"] - lines[0]["time_this_iter_s"])
            ends.append(lines[-1]["timestamp"])
    return round(max(ends) - min(starts), 1) if starts else None


def check(args, out: Path, space: dict, episodes: int, backend) -> int:
    """The fresh-seed check (see the module's docstring); 0, 1 if a run failed, 128 + signal if stopped."""
    plan = FreshPlan(setting_of(out / "base.toml", space), setting_of(out / "best.toml", space))
    seeds = range(args.seeds, args.seeds + args.fresh_seeds)
    budgets = args.fresh_episodes or [episodes]
    runs = fresh_runs(args.config.stem, args.agent, seeds, budgets)
    workers = args.workers or backend.cpus()
    print(f"fresh-seed check: {len(runs)} runs ({', '.join(ARMS)} x seeds {seeds.start}..{seeds.stop - 1} x "
          f"{'/'.join(map(str, budgets))} episodes), {workers} at a time, into {out / 'fresh'}", flush=True)
    t0 = time.perf_counter()
    with executor.Interrupt() as interrupt:
        counts = executor.run_chains([[r] for r in runs], out / "fresh", args.config.parent, workers, interrupt, plan,
                                     backend)
    wall = time.perf_counter() - t0
    if interrupt.signum is not None:
        print(f"{signal.Signals(interrupt.signum).name}: the check stopped; resume it with the same command plus "
              "--check-only", file=sys.stderr, flush=True)
        return 128 + interrupt.signum
    ran = counts["done"] - counts["skipped"]
    if ran:  # a rerun that found every run done keeps the time of the check that ran them
        record(out, {"fresh_seeds": list(seeds), "fresh_episodes": budgets, "check_wall_s": round(wall, 1),
                     "check_ran": ran, "check_workers": workers})
    return 1 if counts["failed"] or counts["locked"] else 0


def read_study(out: Path) -> dict | None:
    """study.json as a dict ({} where there is none), None where it cannot be read (torn, not JSON, not a table)."""
    path = out / "study.json"
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_bytes())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def record(out: Path, entries: dict, keep: tuple[str, ...] = (), drop: tuple[str, ...] = ()) -> None:
    """study.json: what the study ran and how long it took, updated by each step (search, check); the keys in
    `keep` stay as they are where study.json has them, those in `drop` go (a new search's stale figures)."""
    path = out / "study.json"
    data = read_study(out) or {}  # a torn study.json (ours) is written anew
    for k in drop:
        data.pop(k, None)
    data.update({k: v for k, v in entries.items() if k not in keep or k not in data})
    rundir.atomic_write(path, json.dumps(data, indent=1))


class Stopped(KeyboardInterrupt):
    """Ctrl-C or SIGTERM outside the search's own loop: the driver stops where it is."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


class Stop:
    """Ctrl-C and SIGTERM for the tune driver. During the search (`in_search`) the first one asks Tune to end its
    trials (Tune's own stop, its SIGUSR1 handler) and is recorded; elsewhere it raises Stopped. A second signal
    raises Stopped at once."""

    def __init__(self):
        self.signum: int | None = None
        self.in_search = False
        self._old: dict = {}

    def __enter__(self) -> Stop:
        self.install()
        return self

    def install(self) -> None:
        """(Again, after ray.init, which sets a SIGTERM handler of its own.)"""
        for sig in (signal.SIGINT, signal.SIGTERM):
            old = signal.signal(sig, self._handle)
            self._old.setdefault(sig, old)

    def _handle(self, signum, frame):
        first = self.signum is None
        if first:
            self.signum = signum
        tune_stop = signal.getsignal(signal.SIGUSR1) if hasattr(signal, "SIGUSR1") else None
        if first and self.in_search and callable(tune_stop):
            tune_stop(signum, frame)
            return
        raise Stopped(signum)

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


def _restart_command(argv: list[str]) -> str:
    return shlex.join(["python", "-m", "uavbs_marl.tune", *(a for a in argv if a != "--check-only")])


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uavbs tune", description=__doc__.split("\n\n")[0])
    p.add_argument("--config", type=Path, required=True, help="experiment TOML file: the setting searched around")
    p.add_argument("--agent", choices=registry.names(), default="dqn", help="the learner to tune (default dqn)")
    p.add_argument("--space", type=Path, required=True, help="the search space (TOML, see above)")
    p.add_argument("--samples", type=int, default=20, help="trials (default 20)")
    p.add_argument("--seeds", type=int, default=3, help="seeds per trial, 0 .. S-1 (default 3)")
    p.add_argument("--episodes", type=int, help="episodes per seed (default: the config's)")
    p.add_argument("--chunk", type=int, help="episodes between reports to ASHA (default: a tenth of the episodes)")
    p.add_argument("--workers", type=int, help="trials at once (default: the CPUs Ray has)")
    p.add_argument("--address", metavar="HOST:PORT", help="a Ray cluster's head (default: Ray started here)")
    p.add_argument("--out", type=Path, default=Path("runs/tune"))
    p.add_argument("--fresh-seeds", type=int, default=3,
                   help="seeds of the check after the search, S .. S + K - 1 (default 3; 0: no check)")
    p.add_argument("--fresh-episodes", type=int, nargs="+", metavar="N",
                   help="the check's budgets, episodes per seed (default: the search's)")
    p.add_argument("--tensorboard", action="store_true",
                   help="every trial's run directory also holds TensorBoard's events ([log] tensorboard, written "
                        "into base.toml and best.toml; not the fresh-seed check's runs, which the Ray backend "
                        "brings back without them): tensorboard --logdir OUT/trials")
    p.add_argument("--check-only", action="store_true", help="only the check, on the finished search in --out")
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser().parse_args(argv)
    for flag in ("samples", "seeds", "episodes", "chunk", "workers"):
        value = getattr(args, flag)
        if value is not None and value < 1:
            print(f"error: --{flag} must be >= 1 (got {value})", file=sys.stderr)
            return 2
    if args.fresh_seeds < 0 or any(n < 1 for n in args.fresh_episodes or ()):
        print("error: --fresh-seeds must be >= 0 and every --fresh-episodes >= 1", file=sys.stderr)
        return 2
    if args.config.suffix != ".toml":
        print(f"error: --config {args.config}: an experiment file ending in .toml", file=sys.stderr)
        return 2
    if args.check_only and not ((args.out / "best.toml").is_file() and (args.out / "trials.csv").is_file()):
        print(f"error: --check-only: no finished search in {args.out} (no best.toml and trials.csv)", file=sys.stderr)
        return 2
    if args.check_only:
        study = read_study(args.out)
        if study is None:
            print(f"error: --check-only: {args.out / 'study.json'} cannot be read (torn or not JSON): restart the "
                  f"search with: {_restart_command(argv)}", file=sys.stderr)
            return 2
        if study.get("search") in ("running", "interrupted", "failed"):
            why = {"interrupted": f"was interrupted ({study.get('interrupted', 'a stop signal')})",
                   "failed": "failed (no trial reported a score)"}.get(study["search"],
                                                                       "did not finish (its driver ended while it ran)")
            print(f"error: --check-only: the search in {args.out} {why}: its best setting is no result. Restart it "
                  f"(it starts over; the trials so far stay in trials/) with: {_restart_command(argv)}", file=sys.stderr)
            return 2
    if args.check_only and not args.fresh_seeds:
        print("error: --check-only with --fresh-seeds 0 checks nothing", file=sys.stderr)
        return 2
    try:
        base = load_config(args.config).to_dict()
        if args.tensorboard:
            base["log"] = {"tensorboard": True}
            loggers.check(config_from_dict(base).log)  # the package, before Ray starts
        if args.episodes:
            base[args.agent]["episodes"] = args.episodes
            config_from_dict(base)
        _resolve(base, args.agent)  # the trials' experiment, before Ray starts: learner, maps, device, memory
        space = load_space(args.space, base, args.agent)
    except ConfigError as err:
        print(f"error: --tensorboard {err.allowed}" if err.field == "log.tensorboard" and args.tensorboard
              else f"error: {err}", file=sys.stderr)
        return 2
    out = args.out.resolve()
    if out.exists() and not out.is_dir():
        print(f"error: --out {args.out}: is a file, not a folder", file=sys.stderr)
        return 2
    # the search writes study.json, base.toml, best.toml, trials.csv, ray/, trials/ and fresh/ into --out: a folder
    # of the user's (not empty, and no search's) is refused, as train refuses a run directory it did not make
    if out.is_dir() and not any((out / name).exists() for name in SEARCH_FILES) and any(out.iterdir()):
        print(f"error: --out {args.out}: holds files this project did not write (no {SEARCH_FILES[0]} of a search): "
              "give a new or empty folder", file=sys.stderr)
        return 2
    try:
        import optuna  # noqa: F401  (only checked here: the search imports it through Tune)
        from ray import tune  # noqa: F401
    except ImportError:
        print("error: the search needs Ray Tune and Optuna: pip install -e '.[ray]'", file=sys.stderr)
        return 2
    episodes = getattr(config_from_dict(base), args.agent).episodes
    chunk = args.chunk or max(1, episodes // 10)
    if args.address is not None:
        try:
            check_address(args.address)
        except ConfigError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
    try:
        out.mkdir(parents=True, exist_ok=True)
        if not os.access(out, os.W_OK | os.X_OK):
            raise PermissionError(13, "not writable", str(out))
    except OSError as err:
        print(f"error: --out {args.out}: cannot be made a folder to write in ({err.strerror or err})", file=sys.stderr)
        return 2
    try:
        with Stop() as stop:
            return _study(args, argv, base, space, episodes, chunk, out, stop)
    except Stopped as stopped:
        print(f"{signal.Signals(stopped.signum).name}: the tune driver stopped"
              + (" (the search was recorded as interrupted)" if (read_study(out) or {}).get("search") == "interrupted"
                 else "") + f"; restart with: {_restart_command(argv)}", file=sys.stderr, flush=True)
        return 128 + stopped.signum
    except ConfigError as err:  # the cluster at --address refused the driver
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"error: --out {args.out}: {rundir.disk_error_text(err)}", file=sys.stderr)
        return 1


def _study(args, argv, base, space, episodes, chunk, out: Path, stop: Stop) -> int:
    with RayBackend(args.address, args.workers) as backend:
        stop.install()  # over ray.init's own SIGTERM handler
        if stop.signum is not None:
            raise Stopped(stop.signum)
        print(backend.describe(), flush=True)
        record(out, {"command": _restart_command(argv),
                     "config": str(args.config), "agent": args.agent, "space": {k: list(v) for k, v in space.items()},
                     "samples": args.samples, "seeds": args.seeds, "episodes": episodes, "chunk": chunk,
                     "workers": args.workers or backend.cpus(), "machine": machine()},
               keep=("machine", "workers") if args.check_only else ())  # the search's, not the rerun's
        if not args.check_only or not (out / "base.toml").is_file():  # the config searched around, as it is now
            rundir.atomic_write(out / "base.toml", dump_toml(config_from_dict(base).to_dict()))
        if args.check_only:  # the search's figures, from its own files (a search run before study.json existed)
            with (out / "trials.csv").open(newline="") as fh:
                record(out, {"trials": sum(1 for _ in csv.DictReader(fh)), "search_wall_s": search_wall_s(out)},
                       keep=("trials", "search_wall_s"))
        else:
            code = search(args, base, space, episodes, chunk, out, backend, stop, argv)
            if code:
                return code
        return check(args, out, space, episodes, backend) if args.fresh_seeds else 0


def search(args, base: dict, space: dict, episodes: int, chunk: int, out: Path, backend, stop: Stop | None = None,
           argv: list[str] | None = None) -> int:
    """The search on Ray Tune: trials.csv and best.toml in out. study.json says "search": "running" while it runs,
    "finished" once trials.csv and best.toml are written, "interrupted" (and by what) where a stop signal ended it:
    then nothing of it is written and nothing feeds the check."""
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler
    from ray.tune.search.optuna import OptunaSearch

    dist = {"uniform": tune.uniform, "loguniform": tune.loguniform, "choice": tune.choice}
    param_space = {name: (dist[d](*v) if d != "choice" else tune.choice(v)) for name, (d, v) in space.items()}
    trainable = tune.with_parameters(trial, base=base, agent=args.agent, seeds=args.seeds, chunk=chunk, out=str(out))
    tuner = tune.Tuner(
        tune.with_resources(trainable, {"cpu": 1}),
        param_space=param_space,
        tune_config=tune.TuneConfig(
            metric="score", mode="max", num_samples=args.samples,
            search_alg=OptunaSearch(seed=0), max_concurrent_trials=args.workers or backend.cpus(),
            scheduler=ASHAScheduler(max_t=math.ceil(episodes / chunk), grace_period=1, reduction_factor=3)),
        run_config=tune.RunConfig(storage_path=str(out / "ray"), name="study", verbose=0))
    record(out, {"search": "running"}, drop=("trials", "search_wall_s", "interrupted", "trials_reported"))
    os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = "1"  # Ctrl-C is Stop's: it asks Tune to stop, and records it
    logging.getLogger("ray.tune.tune").setLevel(logging.ERROR)  # Tune's own stop and resume advice: ours is below
    if stop is not None:
        stop.in_search = True
    try:
        results = tuner.fit()
    except Stopped as stopped:  # before Tune's own stop was installed, or a second signal: recorded all the same
        record(out, {"search": "interrupted", "interrupted": signal.Signals(stopped.signum).name})
        raise
    finally:
        if stop is not None:
            stop.in_search = False
    if stop is not None and stop.signum is not None:
        reported = sum(1 for r in results if r.metrics and "score" in r.metrics)
        name = signal.Signals(stop.signum).name
        record(out, {"search": "interrupted", "interrupted": name, "trials_reported": reported})
        print(f"{name}: the search stopped before it finished ({reported} of {args.samples} trials reported a score); "
              f"recorded as interrupted in {out / 'study.json'}, no best setting written and no check run. Restart it "
              f"(it starts over) with: {_restart_command(argv or [])}", file=sys.stderr, flush=True)
        return 128 + stop.signum
    rows = []
    for r in results:
        if r.metrics is None or "score" not in r.metrics:
            continue
        rows.append({"trial": r.metrics["trial_id"], **{k: r.config[k] for k in space},
                     "episodes": r.metrics["episodes"], "score": r.metrics["score"], "score_min": r.metrics["score_min"],
                     "early_stopped": r.metrics["episodes"] < episodes,
                     "run_dirs": " ".join(str(out / "trials" / r.metrics["trial_id"] / f"s{s}")
                                          for s in range(args.seeds))})
    if not rows:
        record(out, {"search": "failed"})
        print("error: no trial reported a score (see the log above)", file=sys.stderr)
        return 1
    rows.sort(key=lambda row: (not row["early_stopped"], row["score"]), reverse=True)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    rundir.atomic_write(out / "trials.csv", buf.getvalue())
    best = rows[0]
    best_cfg = config_from_dict(apply(base, {k: best[k] for k in space}))
    best_cfg.train.agent = args.agent
    rundir.atomic_write(out / "best.toml", dump_toml(best_cfg.to_dict()))
    print(f"{len(rows)} trials; best {best['trial']}: score {best['score']:.3f} (min over seeds {best['score_min']:.3f}) "
          f"with " + ", ".join(f"{k} = {best[k]!r}" for k in space) + f"\nwrote {out / 'trials.csv'} and "
          f"{out / 'best.toml'} (run it: python -m uavbs_marl.train --config {out / 'best.toml'})", flush=True)
    record(out, {"search": "finished", "trials": len(rows), "search_wall_s": search_wall_s(out)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
