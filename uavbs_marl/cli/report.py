"""Tables and pictures from whatever run directories exist (a sweep's, single runs, or an archive in results/).

    python -m uavbs_marl.report runs/sweep [--out reports/multi_uav.md] [--figures reports/]

Groups the runs by (config, learner, variant) and reports, over seeds, the mean and spread of the greedy policies'
expected mean sum rate, the fraction of the reference, the normalised score (learned - random) / (lower - random)
and the certified score (learned - random) / (upper - random), where [lower, upper] is the reference bracket of
the run's scenario (the best flights found and a proven upper bound; exact for N <= 2), wall time, safety
activations, collisions and landing success. Every run is scored against the current bracket of its scenario
(cached), so better references rescore old runs without training them again. Every run is checked first (its
archive's digest, a damaged summary, a value outside its bracket): one that fails stops the report, named in one
line. The tables are `uavbs_marl.reporting.tables`', the ones the pages hold.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .. import resources
from ..plans import GOAL
from ..reporting.figures import picture_paths, pictures
from ..reporting.runs import SourceError, collect, rescored  # noqa: F401 (kept importable from here)
from ..reporting.tables import (  # noqa: F401 (kept importable from here)
    GOAL_MEAN,
    GOAL_MIN,
    GOAL_SEEDS,
    SCALE_CORES,
    budget_table,
    ecosystem,
    findings,
    gap_cell,
    goal_rows,
    goal_table,
    mean_distance,
    methods_cell,
    models_table,
    paper30,
    plan_cost,
    projected_wall_s,
    reaches_goal,
    references,
    results_table,
    tune_fresh_table,
    tune_search_table,
    tune_study,
    tuned_wins,
)
from ..rundir import atomic_write, check_replace
from ..validation import ConfigError


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uavbs report", description=__doc__.split("\n\n")[0])
    p.add_argument("roots", nargs="+", type=Path, help="directories searched for run directories")
    p.add_argument("--out", type=Path, help="write the tables (markdown) to this file")
    p.add_argument("--figures", type=Path, help="write one trajectory picture per config into this folder")
    p.add_argument("--force", action="store_true",
                   help="replace an --out file or a picture in --figures that this project did not write")
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:  # the limits every config is loaded under: a bad value is one message, not a failure of every run
        resources.memory_limit(), resources.setup_limit()
        for root in args.roots:
            if not root.is_dir():
                raise SourceError(f"{root}: not a folder of run directories")
        rows = [r for root in args.roots for r in collect(root)]
    except (ConfigError, SourceError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if not rows:
        print(f"error: no finished runs under {', '.join(map(str, args.roots))}", file=sys.stderr)
        return 2
    variant = GOAL if all(r["variant"] == GOAL for r in rows) else "base"  # a --goal sweep's folder: its pictures
    try:  # the files the user named: a file of the user's is not replaced (unless --force), checked before writing
        if args.out:
            check_replace(args.out, "--out", args.force)
        if args.figures:
            if args.figures.exists() and not args.figures.is_dir():
                raise ConfigError("--figures", str(args.figures), "is a file: give a folder for the pictures")
            for path in picture_paths(rows, args.figures, variant):
                check_replace(path, "--figures", args.force)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    goal = goal_table(rows)
    text = ("## References\n\n" + references(rows)
            + (f"\n\n## The goal: one setting per learner (normalised score >= {GOAL_MEAN} mean, >= {GOAL_MIN} min "
               f"over {GOAL_SEEDS} seeds)\n\n" + goal_rows(rows) + "\n\n" + goal if goal else "")
            + "\n\n## Normalised scores of the multi-UAV configs\n\n"
            + findings(rows) + "\n\n## Results (mean ± standard deviation over seeds)\n\n" + results_table(rows) + "\n")
    budgets = budget_table(rows)
    if budgets:  # one learner's goal studies at several budgets: side by side
        text += (f"\n## The goal at each budget (normalised score mean (min) over seeds; in bold where it is >= "
                 f"{GOAL_MEAN} mean and >= {GOAL_MIN} min)\n\n" + budgets + "\n")
    if any(r["learner"].startswith("benchmarl-") for r in rows):  # another library's runs: compare at equal env steps
        text += "\n## Every library at the same budget of environment steps\n\n" + ecosystem(rows) + "\n"
    print(text)
    try:
        if args.out:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(args.out, f"<!-- generated by: python -m uavbs_marl.report {' '.join(map(str, args.roots))} "
                                   "-->\n" + text)
        if args.figures:
            for path in pictures(rows, args.figures, variant):
                print(f"figure: {path}")
    except OSError as err:
        print(f"error: cannot write {err.filename or args.out}: {err.strerror or err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
