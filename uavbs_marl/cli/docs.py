"""Regenerate the generated sections of the README and of the pages under docs/, from the code, from the
archives in results/ (`results/index.toml` says which feeds which section), from benchmark results, and from run
folders given on the command line.

    python -m uavbs_marl.docs                   # every section whose sources are in the repository
    python -m uavbs_marl.docs --check           # the same, nothing written: exit 1 naming the stale sections
    python -m uavbs_marl.docs --sweep runs/sweep --paper runs/paper_n1   # sections of run folders (and the code's)

A section lies between ``<!-- generated:NAME -->`` and ``<!-- /generated:NAME -->`` in whichever page holds it
(README.md or docs/**/*.md); everything between the markers is replaced, everything else is left as written.
`SECTIONS` says what makes each and where its sources are. Every source is checked before any page is written:
an archive's digest, a damaged summary, a value outside its reference's bracket, a count of seeds other than its
study's plan (`--accept-seeds` publishes it, marked) each stop the command with one line naming the file.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .. import resources
from ..reporting import figures, manifest, pages
from ..reporting.pages import PageError, replace_section  # noqa: F401 (kept for code that imports it from here)
from ..reporting.runs import SourceError, latest_per_learner  # noqa: F401
from ..reporting.sections import (  # noqa: F401 (the renderers, kept importable from here)
    GOALS,
    Context,
    Source,
    benchmarks,
    config_reference,
    ecosystem,
    error_text,
    generalisation,
    generalisation_headline,
    goal,
    goal_budgets,
    goal_headline,
    goal_ppo,
    learner_setting,
    models,
    multi_uav,
    reference_speed,
    references_table,
    reproduction,
    scale,
    sweep_timing,
    tune_detail,
    tune_result,
)
from ..rundir import atomic_write
from ..validation import ConfigError
from . import reference_markdown

ROOT = Path(__file__).resolve().parents[2]
CODE, MANIFEST = "code", "manifest"  # where a section's sources are when no option gives them


@dataclass(frozen=True)
class Section:
    """How a section is made: `render(sources, ctx)`; `flag`, the option that gives its sources (None: none does);
    `default`, its sources when no option is given: CODE (none), MANIFEST (the archives of results/index.toml that
    feed it), a file of the repository, or None (a section of run folders that only an option gives)."""
    render: Callable
    flag: str | None = None
    default: str | None = None


def cli_reference(sources=None, ctx=None) -> str:
    return reference_markdown()  # `uavbs`'s table and each subcommand's parser (uavbs_marl/cli/__init__.py)


SECTIONS = {
    "config-reference": Section(config_reference, default=CODE),
    "cli-reference": Section(cli_reference, default=CODE),
    "references": Section(references_table, "--references", CODE),
    "reference-speed": Section(reference_speed, "--bench-reference", "benchmarks/results_reference.json"),
    "benchmarks": Section(benchmarks, "--bench", "benchmarks/results.json"),
    "goal-headline": Section(goal_headline, "--goal", MANIFEST),
    "goal": Section(goal, "--goal", MANIFEST),
    "goal-ppo": Section(goal_ppo, "--goal-ppo", MANIFEST),
    "goal-budgets": Section(goal_budgets, "--budgets", MANIFEST),
    "models": Section(models, "--models", MANIFEST),
    "ecosystem": Section(ecosystem, "--ecosystem", MANIFEST),
    "generalisation": Section(generalisation, "--generalisation", MANIFEST),
    "generalisation-headline": Section(generalisation_headline, "--generalisation", MANIFEST),
    "reproduction": Section(reproduction, "--paper"),
    "multi-uav": Section(multi_uav, "--sweep"),
    "tune": Section(tune_result, "--tune"),
    "tune-detail": Section(tune_detail, "--tune"),
    "scale": Section(lambda sources, ctx: scale(sources, ctx.costs, ctx), "--scale"),
}
FROM_MANIFEST = tuple(name for name, s in SECTIONS.items() if s.default == MANIFEST)


def paper_map() -> Path:
    return figures.paper_map(ROOT / "docs")


def street_map() -> Path:
    return figures.street_map(ROOT / "docs", ROOT / "configs" / "street_n2.toml")


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m uavbs_marl.docs", description=__doc__.split("\n\n")[0])
    p.add_argument("--paper", type=Path, help="run directory of the paper reproduction")
    p.add_argument("--sweep", type=Path, help="folder of the multi-UAV sweep's run directories")
    for flag, what in (("--goal", "the goal study (sweep --goal): the goal table and its section"),
                       ("--goal-ppo", "the PPO learners' goal study: their goal section"),
                       ("--budgets", "one learner's goal studies at several budgets: their table"),
                       ("--models", "goal runs on the model extensions and their orthogonal configs"),
                       ("--ecosystem", "the ecosystem study (python -m uavbs_marl.integrations.benchmarl study)"),
                       ("--generalisation", "family runs scored by python -m uavbs_marl.generalise")):
        p.add_argument(flag, type=Path, nargs="+", metavar="DIR",
                       help=f"folders of {what}, instead of the archives results/index.toml lists for it; each "
                            "learner's runs come from the last folder that has any")
    p.add_argument("--tune", type=Path, nargs="+", metavar="DIR",
                   help="folders of python -m uavbs_marl.tune (search and fresh-seed check): runs/tune/city30_n1 ...")
    p.add_argument("--scale", type=Path, nargs="+", metavar="DIR",
                   help="folders of one sweep plan run on each backend (runs/backends/local runs/backends/ray)")
    p.add_argument("--costs", type=Path, nargs="+", metavar="DIR", default=[Path("runs/goal")],
                   help="with --scale: folders of finished runs that cost the default sweep's, the first that has a "
                        "run's config, learner and episodes costing it (default runs/goal)")
    p.add_argument("--bench", type=Path, metavar="JSON", help="benchmarks/results.json (the default)")
    p.add_argument("--bench-reference", type=Path, metavar="JSON",
                   help="the references' speed (default benchmarks/results_reference.json)")
    p.add_argument("--references", action="store_true",
                   help="the reference brackets of the shipped multi-UAV configs, from the code")
    p.add_argument("--accept-seeds", action="store_true",
                   help="publish a study whose groups have another count of seeds than its plan's (the tables say "
                        "so); by default such a source is refused")
    p.add_argument("--check", action="store_true",
                   help="make the same sections, write nothing, and fail naming those whose pages are stale")
    return p.parse_args(argv)


def chosen_sources(args) -> dict[str, list]:
    """{section: its sources} of this invocation: the sections whose option is given (and those of the code), or,
    with none given, every section whose sources are in the repository."""
    given = {name: s for name, s in SECTIONS.items() if s.flag and getattr(args, s.flag[2:].replace("-", "_"))}
    chosen = {}
    archives = None
    for name, s in SECTIONS.items():
        if name in given:
            value = getattr(args, s.flag[2:].replace("-", "_"))
            chosen[name] = [] if value is True else [Source(v) for v in (value if isinstance(value, list) else [value])]
        elif s.default == CODE and (not given or s.flag is None):
            chosen[name] = []
        elif given or s.default is None:
            continue
        elif s.default == MANIFEST:
            if archives is None:
                archives = manifest.load(ROOT / "results", FROM_MANIFEST)
            fed = manifest.sources(archives, name)
            if fed:
                chosen[name] = [Source(a.folder, a.seeds, a.learners) for a in fed]
        else:
            chosen[name] = [Source(ROOT / s.default)]
    return chosen


def main(argv=None) -> int:
    args = parse_args(argv)
    ctx = Context(ROOT, draw=not args.check, accept_seeds=args.accept_seeds, costs=[Source(p) for p in args.costs])
    try:  # the limits every config is loaded under: a bad value is one message
        resources.memory_limit(), resources.setup_limit()
        chosen = chosen_sources(args)
        located = pages.locate(ROOT)
        for name in chosen:
            if name not in located:
                raise PageError(f"no page (README.md, docs/**/*.md) has the section <!-- generated:{name} -->")
        ctx.located = located
        made = {}
        for name, sources in chosen.items():  # all before any write; links relative to the section's page
            ctx.page = located[name]
            made[name] = SECTIONS[name].render(sources, ctx)
    except (SourceError, PageError, ConfigError) as err:
        print(f"error: {str(err).removeprefix('error: ')}; nothing was written", file=sys.stderr)
        return 2
    except (OSError, ValueError, KeyError, TypeError) as err:  # a torn or foreign file in a source
        print(f"error: a source of the pages cannot be read ({error_text(err)}); nothing was written", file=sys.stderr)
        return 2
    if not args.check:  # the pictures from the code, once every source has been read
        paper_map()
        street_map()
    stale: dict[Path, list[str]] = {}
    texts: dict[Path, str] = {}
    for name, body in made.items():
        path = located[name]
        text = texts.get(path, path.read_text())
        new = replace_section(text, name, body, str(path.relative_to(ROOT)))
        if new != text:
            stale.setdefault(path, []).append(name)
            texts[path] = new
    if args.check:
        if stale:
            print("stale: " + ", ".join(f"{p.relative_to(ROOT)} ({', '.join(n)})" for p, n in stale.items())
                  + ": run python -m uavbs_marl.docs", file=sys.stderr)
            return 1
        return 0
    for path, text in texts.items():
        atomic_write(path, text)
        print(f"written: {path.relative_to(ROOT)} ({', '.join(stale[path])})")
    return 0


# where each section is now (the pages are found again by every main())
PAGES = pages.locate(ROOT)


if __name__ == "__main__":
    sys.exit(main())
