"""The bodies of the pages' generated sections, each made from its sources (run folders, archives, benchmark
results or the code) by the tables of `tables` and the pictures of `figures`.

A renderer is `f(sources, ctx) -> str`: `sources` are `Source`s (a folder and its study's plan: the seeds per
config and learner, the learners it may hold), `ctx` the `Context` of one `docs` invocation (the repository's
root, whether pictures are drawn, whether another count of seeds is accepted, and the rows already read). A
source that cannot be trusted raises `runs.SourceError` naming it, and no page is written.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import checkpoint, executor, plans
from ..agents import registry
from ..config import EnvConfig, LogConfig, TrainConfig, load_config
from ..envs.energy import Energy
from ..envs.families import Family
from ..envs.rollout import random_policy, rollout
from ..envs.scenario import Scenario
from ..experiment import trained_learners
from ..references.bracket import certify
from ..references.joint import best_response
from ..rundir import GENERALISATION
from . import archives, figures, tables
from .markdown import SCORE_LEGEND
from .runs import SourceError, collect, latest_per_learner, load_run

ACCEPTED_NOTE = ("Some rows have another count of seeds than their study's plan, published as they are "
                 "(`--accept-seeds`): their cells say how many.\n")


@dataclass(frozen=True)
class Source:
    """A folder a section reads, with its study's plan: seeds per group, and the learners it may hold (None: any)."""
    path: Path
    seeds: int = tables.GOAL_SEEDS
    learners: tuple[str, ...] | None = None


REPOSITORY = Path(__file__).resolve().parents[2]


@dataclass
class Context:
    root: Path = REPOSITORY
    draw: bool = True  # pictures written (False for --check: the text alone is compared)
    accept_seeds: bool = False
    figures_dir: Path | None = None  # where the pictures go (default: the root's docs/)
    costs: list = field(default_factory=list)  # --scale's --costs: the folders of runs that cost a sweep
    rows_of: dict = field(default_factory=dict)  # folder -> its rows, read once per invocation
    page: Path | None = None  # the page that holds the section being made (default: a page in docs/)
    located: dict = field(default_factory=dict)  # {section: its page}, for links from one section to another's

    @property
    def docs(self) -> Path:
        return self.figures_dir or self.root / "docs"

    def link(self, target: Path) -> str:
        """`target` (a picture, a page) as a link relative to the page the section is on."""
        base = Path(self.page).parent if self.page is not None else self.root / "docs"
        return Path(os.path.relpath(Path(target).absolute(), Path(base).absolute())).as_posix()

    def page_of(self, section: str, default: str) -> Path:
        """The page that holds another section (`default`, relative to the root, where none is located)."""
        return self.located.get(section, self.root / default)

    def rows(self, source: Source) -> list[dict]:
        if source.path not in self.rows_of:
            rows = collect(source.path)
            if source.learners is not None:
                for r in rows:
                    if r["learner"] not in source.learners:
                        raise SourceError(f"{r['run_dir']}: a run of {r['learner']}, which results/index.toml does "
                                          f"not list for {source.path.name} ({', '.join(source.learners)})")
            self.rows_of[source.path] = rows
        return self.rows_of[source.path]


def as_sources(paths) -> list[Source]:
    return [p if isinstance(p, Source) else Source(Path(p)) for p in paths]


def _args(sources, ctx):
    """Renderers take folders or `Source`s, and a Context (default: this repository, pictures drawn)."""
    return as_sources(sources or []), ctx or Context()


def names(sources: list[Source]) -> str:
    return " ".join(str(s.path) for s in sources)


def plan_seeds(sources: list[Source]) -> int:
    counts = {s.seeds for s in sources}
    if len(counts) > 1:
        raise SourceError(f"{names(sources)}: one section of studies of different seeds per group ({sorted(counts)})")
    return counts.pop()


def check_seeds(groups: dict, seeds: int, ctx: Context) -> bool:
    """Refuse a group of runs whose count of seeds is not the plan's, unless accepted; True where one is (the
    section says so, its cells say how many)."""
    other = {key: g for key, g in groups.items() if len(g) != seeds}
    if other and not ctx.accept_seeds:
        key, g = next(iter(sorted(other.items(), key=lambda kv: str(kv[0]))))
        label = ", ".join(map(str, key)) if isinstance(key, tuple) else str(key)
        raise SourceError(f"{Path(g[0]['run_dir']).parent}: {label} has {len(g)} seeds where its study's plan has "
                          f"{seeds}: refused (--accept-seeds publishes it, marked)")
    return bool(other)


def check_unique(rows: list[dict]) -> None:
    """One run per learner, config, variant, budget and seed: two archives holding one (a study run again and
    archived twice) are refused, naming both, rather than one of them chosen by order."""
    seen = {}
    for r in rows:
        key = (r["learner"], r["config"], r["variant"], r["summary"].get("episodes"), r["seed"])
        if key in seen and seen[key] != r["run_dir"]:
            raise SourceError(f"{seen[key]} and {r['run_dir']}: the same run ({key[0]} on {key[1]}, seed {key[4]}) "
                              "twice; keep the one the tables read (git rm -r the other)")
        seen[key] = r["run_dir"]


# ------------------------------------------------------------------------------------------------ from the code


def _default_text(v) -> str:
    if v is None:
        return "unset"
    if isinstance(v, tuple):
        v = list(v)
    if hasattr(v, "tolist"):
        v = v.tolist()
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return str(v)


def config_reference(sources=None, ctx: Context | None = None) -> str:
    sources, ctx = _args(sources, ctx)
    out = []
    tbls = [("scenario", Scenario), ("scenario.family", Family), ("energy", Energy), ("env", EnvConfig),
            ("train", TrainConfig), ("log", LogConfig)]
    for section, cls in tbls + [(name, spec.config) for name, spec in registry.LEARNERS.items()]:
        out.append(f"**[{section}]**\n")
        if cls is Energy:
            out.append("Optional: the rotary-wing UAV's propulsion energy (`envs.energy`; [docs/models.md]"
                       "(models.md#hovering-and-propulsion-energy)); without it no energy is counted.\n")
        out.append("| key | default | allowed | meaning |\n|---|---|---|---|")
        defaults = cls() if cls is not Scenario else Scenario.paper()
        if cls is Family:
            out.append("Optional: a family of maps over the rest of [scenario] (`envs.families`; leave `users`, "
                       "`obstacles` and `routes` out of [scenario], each map draws its own).\n")
        for f in dataclasses.fields(cls):
            if cls is Scenario and f.name == "energy":  # its own table, [energy]
                continue
            rule = f.metadata.get("check")
            allowed = getattr(rule, "allowed", "")
            default = _default_text(getattr(defaults, f.name))
            doc = f.metadata.get("doc", "")
            if "before" in f.metadata:  # what a run's config.toml or checkpoint without the key ran with
                doc += f" (a run written without this key: `{_default_text(f.metadata['before'])}`)"
            out.append(f"| `{f.name}` | `{default}` | {allowed} | {doc} |")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def references_table(sources, ctx: Context | None = None) -> str:
    """Every shipped multi-UAV config's reference bracket (`certify`, from the cache where it is there) beside
    the old reference (iterated best response), the random moves (seed 0, 2,000 episodes), and what a
    normalised score of 1 against the old reference is as a certified score."""
    sources, ctx = _args(sources, ctx)
    lines = []
    for path in sorted((ctx.root / "configs").glob("*.toml")):
        if path.stem == "sweep":
            continue
        cfg = load_config(path)
        sc, assoc = cfg.scenario, cfg.env.association
        if sc.n_uavs < 2 or cfg.family is not None:  # a family's maps have their own brackets (generalise)
            continue
        b = certify(sc, assoc)
        old = b.lower if sc.n_uavs == 2 else best_response(sc, assoc).value  # N = 2 was exact already
        rand = float(rollout(sc, random_policy(0), 2000, 0, assoc, "team", expected=True).mean_sum_rate.mean())
        lines.append([path.stem, sc.n_uavs, f"{old:.4f}", f"{b.lower:.4f}", f"{b.upper:.4f}",
                      tables.gap_cell(b.to_dict()), b.lower_method, b.upper_method,
                      f"{(old - rand) / (b.upper - rand):.3f}"])
    return ("From the code: `python -m uavbs_marl.docs --references` (each bracket also by "
            "`python -m uavbs_marl.reference CONFIG`). lower: the value of the best flights found, flown by the "
            "world's rules; upper: a proven upper bound on every flight set the env allows; gap: (upper - lower) "
            "/ upper (the time each takes: the references' speed in docs/references.md). Old: the reference before the bracket, the joint DP for N = 2 (exact, as now) and iterated "
            "best response for N >= 3; a score of 1 against it is, certified, (old - random) / (upper - random).\n\n"
            + tables.table(["config", "N", "old reference", "lower", "upper", "gap", "lower from", "upper from",
                            "old score 1 is, certified"], lines) + "\n")


# ------------------------------------------------------------------------------------ from benchmark results


def _shown(path: Path, root: Path) -> Path:
    return path.relative_to(root) if path.is_absolute() and root in path.parents else path


def reference_speed(sources, ctx: Context | None = None) -> str:
    """The references' speed from benchmarks/results_reference.json: per config the old reference, the bracket
    certified from scratch and its time, and the gap against the bound's iterations."""
    sources, ctx = _args(sources, ctx)
    results = Path(sources[0].path)
    res = json.loads(results.read_text())
    m = res["machine"]
    lines = []
    for r in res["configs"]:
        exact = r["curve"] and r["curve"][0]["above_optimum"] is not None
        key = "above_optimum" if exact else "gap"
        curve = ", ".join(f"{c['iteration']}: {100 * c[key]:.3f} % ({c['seconds']:.1f})" for c in r["curve"])
        lines.append([r["config"], r["n_uavs"], f"{r['ibr']:.4f} ({r['ibr_s']:.1f})", f"{r['lower']:.4f}",
                      f"{r['upper']:.4f}", f"{100 * r['gap']:.4f} %", f"{r['certify_s']:.1f}", r["iterations"], curve])
    return (f"From `{_shown(results, ctx.root)}` (`python -m benchmarks.bench_reference`), measured on {m['cpu']} "
            f"({m['cores']} cores), {m['date']}, one process. certify: the bracket from scratch (no cache), best "
            "response included. Gap after i iterations: (upper - lower) / upper of the Lagrangian bound run to 400 "
            "iterations, with the seconds it had taken; for N = 2 (exact joint DP) the bound's distance above the "
            "known optimum instead.\n\n"
            + tables.table(["config", "N", "old reference (IBR) [s]", "lower", "upper", "gap", "certify [s]",
                            "iterations", "gap after i iterations [s]"], lines) + "\n")


def benchmarks(sources, ctx: Context | None = None) -> str:
    sources, ctx = _args(sources, ctx)
    from benchmarks.run import table  # noqa: PLC0415 (the benchmarks package lives beside the package)

    return table(json.loads(Path(sources[0].path).read_text()))


# ------------------------------------------------------------------------------------------ from run folders


def _sources_text(sources: list[Source]) -> str:
    """The folders a section comes from, as a run folder's section names them (`a`, `b`); archives of results/
    are not named: results/index.toml says which feeds which."""
    return "`" + "`, `".join(str(s.path) for s in sources) + "`"


def _machine(timing: dict) -> str:
    m = timing["machine"]
    return f"{m['cpu']}, {m['cores']} cores, {m['date']}"


def sweep_timing(sweep_dir: Path) -> str:
    """How long the sweep's invocations took, from its own log (checked against the archive's digest where the
    folder is archived): every invocation that ran a run."""
    sweep_dir = Path(sweep_dir)
    if (sweep_dir / executor.SWEEP_LOG).exists():
        try:
            archives.verify_in_archive(sweep_dir)
        except archives.ArchiveError as err:
            raise SourceError(str(err)) from None
    ran = [t for t in executor.timings(sweep_dir) if t["ran"] > 0]
    if not ran:
        return ""
    lines = []
    for t in ran:
        command = t.get("command") or ("python -m uavbs_marl.sweep " + " ".join(t["argv"])).strip()
        lines.append([f"`{command}`", t["runs"], t["ran"], t["skipped"], t["failed"], t["workers"],
                      f"{t['wall_s'] / 60:.1f} min", _machine(t)])
    return ("**Sweep wall time** (from `_sweeps.jsonl`, written by the sweep)\n\n"
            + tables.table(["command", "runs", "ran", "skipped", "failed", "workers", "wall time", "machine"], lines)
            + "\n\nAn invocation with skipped runs resumed an earlier one: its time is that of the runs it ran.\n\n")


def reproduction(sources, ctx: Context | None = None) -> str:
    sources, ctx = _args(sources, ctx)
    paper_run = Path(sources[0].path)
    try:
        summary, _ = load_run(paper_run)
        if not any(s.get("finished") for s in summary["learners"].values()):
            raise SourceError("it has no finished learner")
    except SourceError as err:
        raise SourceError(f"--paper {paper_run}: no readable summary.json of a finished run ({err})") from None
    ref = summary["reference"]
    lines = [[kind, f"{s['episodes']:,}", f"{s['wall_time_s']:.1f}", f"{s['mean_sum_rate']:.4f}",
              f"{100 * s['fraction_of_reference']:.2f} %", s["safety_activations"], s["landed"]]
             for kind, s in summary["learners"].items()]
    text = (f"Run directory `{paper_run}`; exact optimum {ref['lower']:.4f} bit/s/Hz, random moves "
            f"{ref['random_mean_sum_rate']:.4f}.\n\n"
            + tables.table(["learner", "episodes", "wall time [s]", "expected mean sum rate", "fraction of optimum",
                            "safety activations", "landed"], lines))
    ev = paper_run / "evaluation.json"
    if ev.exists():
        e = json.loads(ev.read_text())
        n = next(iter(e["policies"].values()))["episodes"]
        rows = [[name, f"{r['mean_sum_rate']:.4f}", f"{r['std']:.3f}", f"{r['p5']:.3f}", f"{r['p95']:.3f}",
                 f"{r['safety_activations_per_episode']:.2f}", f"{100 * r['landing_success']:.1f} %"]
                for name, r in e["policies"].items()]
        text += (f"\n\nMonte Carlo with fading (`python -m uavbs_marl.evaluate {paper_run} --episodes {n}`):\n\n"
                 + tables.table(["policy", "mean", "std", "p5", "p95", "safety / episode", "landing success"], rows))
    if ctx.draw:
        ctx.docs.mkdir(exist_ok=True)
        for fig in ("fig2_trajectory.png", "fig3_learning_curves.png"):
            if (paper_run / fig).exists():
                shutil.copy(paper_run / fig, ctx.docs / fig)
    return text + "\n"


def multi_uav(sources, ctx: Context | None = None) -> str:
    sources, ctx = _args(sources, ctx)
    sweep_dir = Path(sources[0].path)
    rows = collect(sweep_dir)
    if not rows:  # never replace the section's results by empty tables
        raise SourceError(f"--sweep {sweep_dir}: no finished runs (made by python -m uavbs_marl.sweep)")
    folder = ctx.docs / "multi_uav"
    if ctx.draw:
        figures.pictures(rows, folder)
    pics = sorted(folder.glob("*_trajectories.png"))
    paper30 = tables.paper30(rows)
    text = (f"From `{sweep_dir}` (`python -m uavbs_marl.report {sweep_dir}`).\n\n" + sweep_timing(sweep_dir)
            + "**References**\n\n" + tables.references(rows) + "\n\n"
            + ("**The paper's 30 x 30 claim** (`city30_n1`; mean ± standard deviation over seeds)\n\n"
               + paper30 + "\n\n" if paper30 else "")
            + "**Normalised scores** (learned - random) / (reference - random)\n\n"
            + tables.findings(rows) + "\n\n**All results** (mean ± standard deviation over seeds)\n\n"
            + tables.results_table(rows) + "\n")
    return text + "\n" + "\n".join(f"![{p.stem}]({ctx.link(p)})" for p in pics) + "\n"


def _from(sources: list[Source], flag: str, also: str = "") -> str:
    """How a section names its sources: the folders given on the command line, or the manifest."""
    if all(s.learners is not None for s in sources):  # from results/index.toml
        return f"From the archived runs of results/ (`results/index.toml` lists which{also})"
    return f"From {_sources_text(sources)}" + (f" ({also.removeprefix('; ')})" if also else "")


def ecosystem(sources, ctx: Context | None = None) -> str:
    """The table of every library's learners at one budget of environment steps."""
    sources, ctx = _args(sources, ctx)
    rows = [r for s in sources for r in ctx.rows(s)]
    if not rows:
        raise SourceError(f"--ecosystem {names(sources)}: no finished runs (made by python -m "
                          "uavbs_marl.integrations.benchmarl study)")
    check_unique(rows)
    seeds = plan_seeds(sources)
    accepted = check_seeds(tables.ecosystem_groups(rows), seeds, ctx)
    took = [t for s in sources for t in executor.timings(s.path) if t["ran"] > 0]
    timing = "".join(f" The study ran {t['ran']} runs in {t['wall_s'] / 60:.1f} min on {t['workers']} workers "
                     f"({_machine(t)})." for t in took[-1:])
    return (f"{_from(sources, '--ecosystem')}; the reference being the exact joint optimum (N = 2).{timing} Every "
            "learner runs the same env steps; our IPPO and MAPPO collect them as BenchMARL's on-policy runs do (the "
            "same steps per update, the same updates), and run twice more with their default setting: 10 rollouts "
            "(study_rate), and as many episodes as fit in the wall time of BenchMARL's MAPPO run of the same config "
            f"and seed (study_wall). {SCORE_LEGEND}\n\n" + (ACCEPTED_NOTE + "\n" if accepted else "")
            + tables.ecosystem(rows, seeds) + "\n")


def _goal_rows(sources: list[Source], flag: str, ctx: Context, latest: bool = True) -> list[dict]:
    """The goal runs of every source (sweep folders, or archives), checked: one run per learner, config, budget
    and seed, and the plan's seeds per group. Folders given on the command line: each learner's on each config
    from the last folder that has it (`latest`; else all, one learner's studies at several budgets)."""
    per_dir = [[r for r in ctx.rows(s) if r["variant"] == plans.GOAL] for s in sources]
    from_manifest = all(s.learners is not None for s in sources)
    rows = latest_per_learner(per_dir) if latest and not from_manifest else [r for rs in per_dir for r in rs]
    if not rows:
        raise SourceError(f"{flag} {names(sources)}: no finished goal runs (made by python -m uavbs_marl.sweep "
                          "--goal)")
    check_unique(rows)
    return rows


def _goal_checked(sources, flag, ctx, latest=True) -> tuple[list[dict], int, bool]:
    rows = _goal_rows(sources, flag, ctx, latest)
    seeds = plan_seeds(sources)
    if latest:
        groups = {key + (k,): g for key, by in tables.goal_groups(rows).items() for k, g in by.items()}
    else:
        groups = {}
        for r in rows:
            groups.setdefault((r["config"], r["learner"], f"{r['summary']['episodes']:,} episodes"), []).append(r)
    return rows, seeds, check_seeds(groups, seeds, ctx)


def _goal_caption(seeds: int) -> str:
    return (f"{SCORE_LEGEND} The goal is {tables.GOAL_MEAN} mean and {tables.GOAL_MIN} min over {seeds} seeds")


def goal_headline(sources, ctx: Context | None = None, flag: str = "--goal") -> str:
    """The goal table: one row per multi-UAV config, each learner's score and who reaches the goal."""
    sources, ctx = _args(sources, ctx)
    rows, seeds, accepted = _goal_checked(sources, flag, ctx)
    return (f"{_from(sources, flag)}. {_goal_caption(seeds)}.\n\n" + (ACCEPTED_NOTE + "\n" if accepted else "")
            + tables.goal_rows(rows, seeds) + "\n")


def goal(sources, ctx: Context | None = None, flag: str = "--goal", pictures: str = "goal") -> str:
    """The goal section in full: the goal rows, each learner's runs, the references and the pictures of the
    worst seeds (into docs/multi_uav/`pictures`/, linked from a page in docs/)."""
    sources, ctx = _args(sources, ctx)
    rows, seeds, accepted = _goal_checked(sources, flag, ctx)
    folder = ctx.docs / "multi_uav" / pictures
    if ctx.draw:
        folder.mkdir(parents=True, exist_ok=True)
        for old in folder.glob("*_trajectories.png"):  # this folder's pictures are all written here
            old.unlink()
        pics = figures.pictures(rows, folder, plans.GOAL)
    else:
        pics = [folder / f"{config}_trajectories.png" for config, _ in tables.goal_groups(rows)]
    return (f"{_from(sources, flag, '; `python -m uavbs_marl.report DIR` tables one')}.\n\n"
            + "".join(sweep_timing(s.path) for s in sources)
            + (ACCEPTED_NOTE + "\n" if accepted else "")
            + f"**The goal row of each config**. {_goal_caption(seeds)}.\n\n" + tables.goal_rows(rows, seeds) + "\n\n"
            + "**Each learner's goal runs** (wall time: mean ± standard deviation over seeds)\n\n"
            + tables.goal_table(rows, seeds) + "\n\n**References**\n\n" + tables.references(rows) + "\n\n"
            + "Each picture: the reference's flight and each learner's at its worst seed, the one that decides "
              "whether it reaches the goal.\n\n"
            + "\n".join(f"![{p.stem}]({ctx.link(p)})" for p in sorted(pics)) + "\n")


def goal_ppo(sources, ctx: Context | None = None) -> str:
    sources, ctx = _args(sources, ctx)
    return goal(sources, ctx, "--goal-ppo", "goal_ppo")


def goal_budgets(sources, ctx: Context | None = None) -> str:
    """One learner's goal studies at several budgets, from their folders or archives."""
    sources, ctx = _args(sources, ctx)
    rows, seeds, accepted = _goal_checked(sources, "--budgets", ctx, latest=False)
    text = tables.budget_table(rows, seeds)
    if not text:
        raise SourceError(f"--budgets {names(sources)}: no learner has goal runs at two budgets or more")
    return (f"{_from(sources, '--budgets')}; normalised score (learned - random) / (lower - random), mean (min) "
            f"over the seeds, in bold where they reach the goal ({tables.GOAL_MEAN} mean, {tables.GOAL_MIN} min).\n\n"
            + (ACCEPTED_NOTE + "\n" if accepted else "") + text + "\n")


def models(sources, ctx: Context | None = None) -> str:
    """The model extensions (interference, moving users) against their exact references: the goal runs on the
    *_shared configs and street_n2, beside the orthogonal configs' goal runs."""
    sources, ctx = _args(sources, ctx)
    rows, seeds, accepted = _goal_checked(sources, "--models", ctx)
    table = tables.models_table(rows, seeds)
    if not table:
        raise SourceError(f"--models {names(sources)}: no goal runs on *_shared or moving-user configs")
    return (f"{_from(sources, '--models')}; each learner's goal setting, and the mean distance in cells between the "
            f"two UAVs over the flight (its lowest seed). {SCORE_LEGEND}\n\n"
            + (ACCEPTED_NOTE + "\n" if accepted else "") + table + "\n")


# ------------------------------------------------------------------------------------------ generalisation

GOALS = {"family_uniform_n1": (0.9, 0.75), "family_city_n2": (0.85, None),  # issue 21: held-out mean, 5th pct.
         "family_spread_n1": (0.95, None)}  # issue 40, section 5
# a learner's keys that do not change what it learns, left out when runs are grouped by their setting
NOT_A_SETTING = ("device", "torch_threads")


def _goal_verdict(family: str, rs: list[dict], seeds: int = tables.GOAL_SEEDS) -> str:
    """Issue 21's goal for a family's runs: its held-out mean (and 5th percentile) over the seeds, and beating the
    circling baseline on every seed; "" for a family without a goal."""
    goal, goal_p5 = GOALS.get(family, (None, None))
    if goal is None:
        return ""
    held = [r["entry"]["held_out"] for r in rs]
    mean, p5 = float(np.mean([h["mean"] for h in held])), float(np.mean([h["p5"] for h in held]))
    met = (mean >= goal and (goal_p5 is None or p5 >= goal_p5) and len(rs) >= seeds
           and all(r["entry"]["beats_baseline"] for r in rs))
    return ("yes" if met else "no") + f" (mean >= {goal}" + (f", p5 >= {goal_p5}" if goal_p5 else "") + \
        f", {seeds} seeds, beats the baseline)"


def learner_setting(cfg, kind: str) -> tuple:
    """The hyperparameters of `kind` in `cfg` that change what it learns, as sorted (key, value) pairs: two runs
    of one family and learner belong in one row only where these are equal."""
    return tuple(sorted((k, v) for k, v in dataclasses.asdict(cfg.learners[kind]).items() if k not in NOT_A_SETTING))


def _check_split(path: Path, where: str, s) -> None:
    """A generalisation score of a split: finite normalised scores at most 1 (against each map's exact optimum:
    above 1 is impossible; below 0 is a policy worse than random moves, without a bound: one that serves no one
    scores -random / (optimum - random) on that map)."""
    if not isinstance(s, dict):
        raise SourceError(f"{path}: {where} is not a split's scores")
    for key in ("mean", "p5", "worst"):
        v = s.get(key)
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v <= 1.0 + 1e-6):
            raise SourceError(f"{path}: {where}.{key} = {v!r} is not a normalised score (finite, at most 1): refused")
    if s["worst"] > s["p5"] + 1e-9:
        raise SourceError(f"{path}: {where} has worst {s['worst']} > p5 {s['p5']}: refused")


def _generalisation_report(path: Path) -> dict:
    try:
        rep = json.loads(path.read_bytes())
        if not (isinstance(rep, dict) and isinstance(rep.get("policies"), dict) and rep["policies"]):
            raise ValueError("no policies")
        for kind, entry in rep["policies"].items():
            for split in ("train", "held_out"):
                _check_split(path, f"policies.{kind}.{split}", entry.get(split))
            for key in ("gap", "episodes"):
                if not isinstance(entry.get(key), (int, float)) or not np.isfinite(entry[key]):
                    raise ValueError(f"policies.{kind}.{key} is not a number")
        _check_split(path, "splits.held_out.baseline", rep["splits"]["held_out"]["baseline"])
        rep["family"], rep["train_maps"]  # noqa: B018 (present: the tables read them)
    except SourceError:
        raise
    except OSError as err:
        raise SourceError(f"{path}: {err.strerror or err}") from None
    except (ValueError, KeyError, TypeError, AttributeError) as err:
        raise SourceError(f"{path}: not a generalisation report of python -m uavbs_marl.generalise "
                          f"({type(err).__name__}: {str(err)[:80]})") from None
    return rep


def generalisation_runs(sources: list[Source], ctx: Context | None = None) -> list[dict]:
    """Every run of the sources with a generalisation.json (`python -m uavbs_marl.generalise`), checked, with its
    summary."""
    runs = []
    for src in sources:
        for path in sorted(Path(src.path).rglob(GENERALISATION)):
            summary_, cfg = load_run(path.parent)
            report_ = _generalisation_report(path)
            for kind, entry in report_["policies"].items():
                if src.learners is not None and kind not in src.learners:
                    raise SourceError(f"{path}: a policy of {kind}, which results/index.toml does not list for "
                                      f"{src.path.name}")
                learned = summary_["learners"].get(kind)
                if not isinstance(learned, dict) or learned.get("finished") is not True:
                    raise SourceError(f"{path}: scores {kind}, which its summary.json has not finished")
                runs.append({"dir": path.parent, "family": report_["family"], "kind": kind, "seeds": src.seeds,
                             "train_maps": report_["train_maps"], "seed": cfg.train.seed, "entry": entry,
                             "baseline": report_["splits"]["held_out"]["baseline"], "run_dir": path.parent,
                             "env_steps": learned["env_steps"], "wall_s": learned["wall_time_s"],
                             "observation": cfg.env.observation, "setting": learner_setting(cfg, kind)})
    _label_settings(runs)
    return runs


def _label_settings(runs: list[dict]) -> None:
    """Give each run its `differs`: where runs of one family and learner differ in hyperparameters (the folders
    of two studies: another budget, another entropy bonus), the keys that differ with this run's values
    (", episodes 25,600"), so that no row averages two settings; and its `label`, the learner and that."""
    by_learner: dict[tuple, set] = {}
    for r in runs:
        by_learner.setdefault((r["family"], r["kind"]), set()).add(r["setting"])
    differ = {key: sorted({k for s in settings for k, v in s if any(dict(o).get(k) != v for o in settings)})
              for key, settings in by_learner.items()}
    for r in runs:
        mine = dict(r["setting"])
        r["differs"] = "".join(f", {k} {mine[k]:,}" if isinstance(mine[k], int) and not isinstance(mine[k], bool)
                               else f", {k} {mine[k]}" for k in differ[(r["family"], r["kind"])])
        r["label"] = r["kind"] + r["differs"]


def _shipped_setting(root: Path, family: str, kind: str) -> tuple | None:
    """The setting of `kind` in the shipped configs/<family>.toml (None where there is no such file)."""
    path = root / "configs" / f"{family}.toml"
    return learner_setting(load_config(path), kind) if path.exists() else None


def headline_groups(runs: list[dict], root: Path) -> dict[tuple, list[dict]]:
    """{(family, label): runs} of the runs with unlimited training maps; where some of a family's runs have the
    setting of its shipped config, only those (labelled by the learner alone): the runs the config reproduces."""
    runs = [r for r in runs if not r["train_maps"]]
    shipped_settings = {key: _shipped_setting(root, *key) for key in {(r["family"], r["kind"]) for r in runs}}
    shipped = [r["setting"] == shipped_settings[(r["family"], r["kind"])] for r in runs]
    # per family and learner: a learner whose shipped config's setting has no run (DAgger, trained from
    # configs/imitation/) still has its rows, by setting
    learners_shipped = {(r["family"], r["kind"]) for r, ok in zip(runs, shipped) if ok}
    groups: dict[tuple, list[dict]] = {}
    for r, ok in zip(runs, shipped):
        if ok:
            groups.setdefault((r["family"], r["kind"]), []).append(r)
        elif (r["family"], r["kind"]) not in learners_shipped:
            groups.setdefault((r["family"], r["label"]), []).append(r)
    return groups


def _generalisation_checked(sources, ctx: Context) -> tuple[list[dict], dict, int, bool]:
    sources = as_sources(sources)
    runs = generalisation_runs(sources, ctx)
    if not runs:
        raise SourceError(f"--generalisation {names(sources)}: no run with a generalisation.json (python -m "
                          "uavbs_marl.generalise RUN_DIR)")
    groups = headline_groups(runs, ctx.root)
    seeds = plan_seeds(sources)
    # the plan's seeds are the headline's (unlimited training maps); the curve's points are one seed each
    return runs, groups, seeds, check_seeds(groups, seeds, ctx)


def generalisation(sources, ctx: Context | None = None) -> str:
    """The table of policies trained over a family, scored on its held-out maps, and the curve of the held-out
    score against the number of training maps (docs/generalisation_curve.png)."""
    sources, ctx = _args(sources, ctx)
    runs, headline, seeds, accepted = _generalisation_checked(sources, ctx)
    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        groups.setdefault((r["family"], r["label"], r["observation"], r["train_maps"]), []).append(r)
    lines = []
    for (family, _label, obs, n), rs in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][3] or 1e18)):
        held = [r["entry"]["held_out"] for r in rs]
        mean, p5 = float(np.mean([h["mean"] for h in held])), float(np.mean([h["p5"] for h in held]))
        met = _goal_verdict(family, rs, seeds) if not n else ""
        lines.append([family, f"{rs[0]['kind']} ({obs}){rs[0]['differs']}", n or "unlimited", len(rs),
                      f"{np.mean([r['env_steps'] for r in rs]):,.0f}",
                      f"{np.mean([r['wall_s'] for r in rs]) / 60:.1f} min",
                      f"{np.mean([r['entry']['train']['mean'] for r in rs]):.3f}", f"{mean:.3f}", f"{p5:.3f}",
                      f"{min(h['worst'] for h in held):.3f}", f"{np.mean([r['entry']['gap'] for r in rs]):+.3f}",
                      f"{rs[0]['baseline']['mean']:.3f}", met])
    curve = ctx.docs / "generalisation_curve.png"
    if ctx.draw:
        figures.generalisation_curve(groups, curve)
    per_family = {}
    for family, _ in headline:
        per_family[family] = per_family.get(family, 0) + 1
    worst = "".join(_worst_maps(group, rs, ctx, per_family[group[0]] > 1) for group, rs in sorted(headline.items())
                    if group[0] in GOALS)
    return (f"{_from(as_sources(sources), '--generalisation')} (`python -m uavbs_marl.generalise RUN_DIR` scores a "
            "run). Normalised score per map, (policy - random) / (upper - random) against that map's own exact "
            "optimum, flown greedily with expected rates; means over the seeds. Training maps' mean: on the first "
            "100 maps of the training split; held-out: the family's 100 held-out maps; gap: the first less the "
            f"second. Goal: the held-out mean (and 5th percentile) over {seeds} seeds, and beating the circling "
            "baseline there.\n\n" + (ACCEPTED_NOTE + "\n" if accepted else "")
            + tables.table(["family", "learner", "training maps", "seeds", "env steps", "wall time",
                            "training maps' mean", "held-out mean", "held-out 5th pct.", "worst", "gap",
                            "circling baseline (held-out mean)", "goal"], lines)
            + f"\n\n![held-out score against the number of training maps]({ctx.link(curve)})\n" + worst)


def _worst_maps(group: tuple, rs: list[dict], ctx: Context, by_learner: bool = False) -> str:
    """The worst seed's worst held-out maps of a family's headline runs, drawn again from its generalisation.json
    (its flights and the optimum's are kept there) into docs/generalisation_worst_<family>.png (with `by_learner`,
    _<family>_<learner>.png)."""
    family, label = group
    scored = [r for r in rs if "worst_maps" in r["entry"]]
    if not scored:
        return ""
    r = min(scored, key=lambda r: r["entry"]["held_out"]["mean"])
    # a family with several learners' headline runs: one figure per learner (else one per family)
    path = ctx.docs / (f"generalisation_worst_{family}_{r['kind']}.png" if by_learner else
                       f"generalisation_worst_{family}.png")
    if ctx.draw:
        figures.draw_worst(path, {"policies": {r["kind"]: r["entry"]}}, load_config(r["dir"] / "config.toml"))
    return (f"\n**{family}, {label}: the worst seed's worst held-out maps** (seed {r['seed']}, held-out mean "
            f"{r['entry']['held_out']['mean']:.3f}; the policy's flights on top, the optimum's below, drawn from "
            f"its `{GENERALISATION}`):\n\n![{family}: the worst held-out maps]({ctx.link(path)})\n")


def generalisation_headline(sources, ctx: Context | None = None) -> str:
    """Each family's runs with unlimited training maps, held out, against the goal. Where some of a family's runs
    have the setting of its shipped config, only those: the runs the config reproduces (the full section tables
    every setting)."""
    sources, ctx = _args(sources, ctx)
    _, groups, seeds, accepted = _generalisation_checked(sources, ctx)
    full = ctx.link(ctx.page_of("generalisation", "docs/studies/generalisation.md"))
    if not groups:
        raise SourceError(f"--generalisation {names(as_sources(sources))}: no scored run with unlimited training maps")
    lines = []
    for (family, kind), rs in sorted(groups.items()):
        held = [r["entry"]["held_out"] for r in rs]
        lines.append([family, kind, len(rs), f"{np.mean([r['entry']['episodes'] for r in rs]):,.0f} "
                      f"({np.mean([r['wall_s'] for r in rs]) / 60:.0f} min)", f"{np.mean([h['mean'] for h in held]):.3f}",
                      f"{np.mean([h['p5'] for h in held]):.3f}", f"{min(h['worst'] for h in held):.3f}",
                      f"{rs[0]['baseline']['mean']:.3f}", _zero_shot(rs, ctx), _goal_verdict(family, rs, seeds)])
    return (f"{_from(as_sources(sources), '--generalisation')}; normalised against each held-out map's exact optimum "
            "(the family's 100 held-out maps, flown greedily); each family's runs of its config's setting; the goal: "
            f"mean (and 5th percentile), over {seeds} seeds, beating the baseline. The curve and every run, every "
            f"setting: [{full}]({full}).\n\n" + (ACCEPTED_NOTE + "\n" if accepted else "")
            + tables.table(["family", "learner", "seeds", "episodes (wall time)", "held-out mean", "5th pct.",
                            "worst", "circling baseline", "zero-shot on paper_n1: of its optimum", "goal"], lines)
            + "\n\n" + ZERO_SHOT_NOTE + "\n")


ZERO_SHOT = "configs/paper_n1.toml"  # the paper's map: flown zero-shot by the policies of a family of its shape
ZERO_SHOT_NOTE = (f"Zero-shot: each seed's shipped checkpoint flown once, greedily with expected rates, on the paper's "
                  f"map (`{ZERO_SHOT}`, which no training map is), as a fraction of that map's exact optimum, "
                  "the mean (worst) over the seeds (`python -m uavbs_marl.generalise RUN_DIR --on "
                  f"{ZERO_SHOT}`); blank where the family's grid is not the paper's or no checkpoint is archived.")


def _zero_shot(rs: list[dict], ctx: Context) -> str:
    """The runs' policies flown on the paper's map: the mean (worst) fraction of its optimum, or "" where the
    family's shape is not the paper map's or a run holds no checkpoint of its learner."""
    path = ctx.root / ZERO_SHOT
    if not path.exists():
        return ""
    paper = load_config(path).resolved_scenario()
    fractions = []
    for r in rs:
        cfg = load_config(r["dir"] / "config.toml")
        t = cfg.template
        if (t.width, t.height, t.flight_time, t.n_uavs) != (paper.width, paper.height, paper.flight_time,
                                                          paper.n_uavs):
            return ""
        if not checkpoint.checkpoint_path(r["dir"], r["kind"]).exists():
            return ""
        learner = trained_learners(r["dir"], cfg, cfg.to_dict())[r["kind"]]
        assoc = cfg.env.association
        flown = rollout(paper, learner.policy, 1, 0, assoc, "team", expected=True)
        fractions.append(float(flown.mean_sum_rate[0]) / certify(paper, assoc).lower)
    return f"{np.mean(fractions):.4f} ({min(fractions):.4f})"


# ------------------------------------------------------------------------------------ tune and the backends


def _tune_studies(sources) -> list[dict]:
    try:
        studies = [tables.tune_study(s.path) for s in sources]
    except SourceError:
        raise
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise SourceError(f"--tune: {error_text(err)} (a folder of python -m uavbs_marl.tune, its check run)") from None
    for st in studies:
        if st.get("search") in ("running", "interrupted", "failed") or not st["rows"]:
            raise SourceError(f"--tune {st['dir']}: its search did not finish ({st.get('search') or 'no trials'}): "
                              "rerun its command to restart it")
    return studies


def _tune_intro(studies: list[dict]) -> str:
    ran = "; ".join(
        f"{st['name']}: {st['trials']} trials x {st['seeds']} seeds of {st['episodes']:,} episodes in "
        + (f"{st['search_wall_s'] / 60:.0f} min" if st.get("search_wall_s") else "a time not recorded")
        + (f", then the check's {st['check_ran']} runs in {st['check_wall_s'] / 60:.0f} min" if st.get("check_ran") else "")
        + f", on {st['workers']} workers" for st in studies)
    commands = "\n".join(st["command"] for st in studies)
    return (f"From {_sources_text([Source(st['dir']) for st in studies])}, made by\n\n```bash\n{commands}\n```\n\n"
            f"({ran}; {_machine(studies[0])}). "
            "Normalised score (learned - random) / (reference - random); the check runs the config searched around, "
            "as it was (default: the study's base.toml), and with the best setting (tuned), on fresh seeds that the "
            "search never saw. The tuned setting wins if its mean is higher and its worst seed no worse.\n\n")


def tune_result(sources, ctx: Context | None = None) -> str:
    """The Tune result: the best setting of each search against the config's default on fresh seeds."""
    sources, ctx = _args(sources, ctx)
    studies = _tune_studies(sources)
    return _tune_intro(studies) + tables.tune_fresh_table(studies) + "\n"


def tune_detail(sources, ctx: Context | None = None) -> str:
    """The Tune section in full: each search, its best setting, and the fresh-seed check."""
    sources, ctx = _args(sources, ctx)
    studies = _tune_studies(sources)
    return (_tune_intro(studies) + "**The searches** (each trial's setting and score: `trials.csv` in its folder)\n\n"
            + tables.tune_search_table(studies) + "\n\n**The check on fresh seeds**\n\n"
            + tables.tune_fresh_table(studies) + "\n")


def _backend_runs(sweep_dir: Path) -> dict:
    """A sweep folder's last invocation that ran something, and its runs' training time: the per-run overhead is
    what the workers spent beyond training, (workers x wall time - training time) / runs."""
    ran = [t for t in executor.timings(sweep_dir) if t["ran"] > 0 and not t.get("interrupted")]
    if not ran:
        raise SourceError(f"--scale {sweep_dir}: no finished sweep invocation in its _sweeps.jsonl")
    t = ran[-1]
    train_s = sum(r["summary"]["wall_time_s"] for r in collect(sweep_dir))
    return {**t, "dir": sweep_dir, "train_s": train_s, "overhead_s": (t["workers"] * t["wall_s"] - train_s) / t["ran"]}


def scale(measured, cost_dirs, ctx: Context | None = None) -> str:
    """The sweep's wall time: measured on each backend, and the default sweep's on paper for tables.SCALE_CORES
    cores, costed by finished runs of the same configs, learners and episodes."""
    ctx = ctx or Context()
    runs = [_backend_runs(s.path) for s in as_sources(measured)]
    lines = [[f"`python -m uavbs_marl.sweep {' '.join(t['argv'])}`", t["backend"], t["ran"], t["workers"],
              f"{t['wall_s'] / 60:.1f} min", f"{t['train_s'] / 60:.1f} min", f"{t['overhead_s']:.1f} s", _machine(t)]
             for t in runs]
    by = {t["backend"]: t for t in runs}
    both = (f"A Ray task costs {by['ray']['overhead_s'] - by['local']['overhead_s']:.1f} s more than a local process "
            "here.\n\n" if {"ray", "local"} <= by.keys() else "")
    sp = plans.load_plan()
    n_uavs = {c: load_config(ctx.root / "configs" / f"{c}.toml").scenario.n_uavs for c in sp.configs}
    chains = plans.plan_paper30(3, "default", sp) + [[r] for r in plans.plan(sp.configs, 3, "default", None, sp, n_uavs)]
    cost_sources = as_sources(cost_dirs)
    cost = tables.plan_cost(chains, [collect(s.path) for s in cost_sources])
    per_run = max(t["overhead_s"] for t in runs)  # the larger backend's: the projection's per-task overhead
    proj = []
    for w in tables.SCALE_CORES:
        wall = tables.projected_wall_s(cost, per_run, w)
        proj.append([w, f"{wall / 60:.0f} min" + (" (the longest chain)" if wall == cost["chain_s"] else "")])
    missing = (f" {len(cost['missing'])} planned runs have no finished run of the same config, learner and episodes "
               f"to cost them ({', '.join(cost['missing'][:3])}{', ...' if len(cost['missing']) > 3 else ''}); "
               "they count as nothing." if cost["missing"] else "")
    return ("**Measured** (the same plan on each backend, one after the other; training time: the runs' own, from "
            "their summaries; overhead per run: the workers' time beyond training, i.e. start, reference, evaluation, "
            "figures and the idle tail)\n\n"
            + tables.table(["sweep", "backend", "runs", "workers", "wall time", "training time", "overhead per run",
                            "machine"], lines) + "\n\n"
            + both
            + f"**On paper: the default sweep** (`python -m uavbs_marl.sweep`: {cost['runs']} runs). Each run is costed by "
              f"the finished runs of its config, learner and episodes in {_sources_text(cost_sources)}: "
              f"{cost['core_s'] / 3600:.1f} core-hours in all, its longest chain {cost['chain_s'] / 60:.0f} min."
            + missing + f" Wall time = max((core-seconds + {cost['runs']} x {per_run:.1f} s of overhead) / cores, the "
              "longest chain). A run is costed by the first folder that has its kind; runs timed with other work on "
              "the machine (the goal sweep's) make it an upper bound.\n\n"
            + tables.table(["cores", "wall time of the default sweep"], proj) + "\n")


def error_text(err: BaseException) -> str:
    if isinstance(err, OSError):
        return f"{err.strerror or err}: {err.filename}" if err.filename else str(err.strerror or err)
    if isinstance(err, KeyError):
        return f"no {err} in it"
    return f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"


