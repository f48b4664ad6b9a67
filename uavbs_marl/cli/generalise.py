"""Score a policy trained over a family of maps on maps it has flown and on maps it has never seen.

    python -m uavbs_marl.generalise RUN_DIR [RUN_DIR ...]   # each run's policies, training and held-out maps
    python -m uavbs_marl.generalise RUN_DIR --maps 20       # the first 20 maps of each split only
    python -m uavbs_marl.generalise POLICY --on MAP.toml    # fly a family's policy on a map of your own

With `--on`, POLICY (a family run's directory, or a shipped policy in `results/`: a config.toml beside the
learners' checkpoints) is flown on the map of each experiment file given, a user's own included, which must have
the family's grid (width x height), number of UAVs and flight time T; a map of another shape is refused, with what
differs. Its flight is scored as every map is (0: random moves on that map, 1: its certified upper bound; and the
fraction of its optimum), printed, and drawn beside the optimum's into `--figure` (default
`flown_<MAP>_<learner>.png` in the current folder; an existing file is never overwritten).

A run of a config with `[scenario.family]` (an `ippo` or `mappo` run with a map observation) is flown, greedily and
with expected rates, on the family's held-out split (100 maps that no training run draws) and on as many maps of
its training split (seeds 0, 1, ...; a run with `train_maps = n` trained on exactly those n). Each map's score is
normalised between random moves on that map (0) and that map's certified upper bound (1): its exact optimum for
N = 1 and 2 (`references.per_map`; each map's bracket cached per machine and checked on every read). The report
gives the mean, the 5th percentile and the worst map of each split, their difference (the generalisation gap),
and the circling baseline on the same maps (`baselines.circle_policy`), which a learned policy must beat to count.
It is written to RUN_DIR/generalisation.json (atomically, holding the run's lock), and the worst held-out maps
are drawn, each policy's flight beside the optimum's, into RUN_DIR/generalisation_worst.png. The report keeps
those maps' seeds and both flights (`worst_maps`), so that an archive of the run (`python -m uavbs_marl.archive`,
which leaves figures and checkpoints behind) draws them again (`python -m uavbs_marl.docs --generalisation`).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from .. import checkpoint, rundir
from ..config import load_config
from ..envs.render import draw_map
from ..envs.rollout import rollout
from ..plots import pyplot, save_figure
from ..references.bracket import certify
from ..references.per_map import family_references, map_reference, summary
from ..reporting.figures import draw_worst
from ..resources import check_reference
from ..validation import ConfigError, check_int
from .evaluate import trained_learners
from .stops import stoppable

DEFAULT_MAPS = 100
WORST_DRAWN = 4  # held-out maps drawn per policy, the worst first


def split_seeds(family, split: str, n: int) -> list[int]:
    """The first n maps of a split: "held_out", or "train" (seeds 0..; at most the family's train_maps)."""
    if split == "held_out":
        return family.held_out_seeds()[:n]
    return [family.train_seed(i) for i in range(min(n, family.train_maps or n))]


def score_run(run_dir: Path, n_maps: int = DEFAULT_MAPS, progress: bool = False) -> dict:
    """The generalisation report of run_dir's trained policies (see the module)."""
    cfg = load_config(run_dir / "config.toml")
    fam, template = cfg.family, cfg.template
    if fam is None:
        raise ConfigError("RUN_DIR", str(run_dir), "was trained on one map (its config has no [scenario.family]): "
                                                  "python -m uavbs_marl.maps FAMILY_CONFIG --score RUN_DIR scores a "
                                                  "one-map run on a family's held-out maps")
    assoc = cfg.env.association
    check_reference(cfg.resolved_scenario(), assoc, fam.max_users, "each map's reference")  # before any is computed
    learners = trained_learners(run_dir, cfg, cfg.to_dict())
    if not learners:
        raise checkpoint.CheckpointError(f"{run_dir} holds no learner checkpoint")
    report = {"run_dir": str(run_dir), "family": fam.name or template.name, "train_maps": fam.train_maps,
              "held_out_digest": fam.digest(template, fam.held_out_seeds()), "splits": {}, "policies": {}}
    for split in ("train", "held_out"):
        seeds = split_seeds(fam, split, n_maps)
        refs = family_references(fam, template, seeds, assoc, progress=f"{split} maps' references" if progress else None)
        maps = [fam.draw(template, s) for s in seeds]
        report["splits"][split] = {
            "seeds": [seeds[0], seeds[-1]], "maps": len(seeds),
            "baseline": summary([r.normalised(r.baseline) for r in refs]),
            "largest_gap": max((r.upper - r.lower) / r.upper for r in refs)}
        for kind, learner in learners.items():
            flown = rollout(maps[0], learner.policy, len(maps), 0, assoc, "team", expected=True, maps=maps)
            scores = [r.normalised(v) for r, v in zip(refs, flown.mean_sum_rate)]
            entry = report["policies"].setdefault(kind, {"episodes": int(learner.episode)})
            entry[split] = {**summary(scores), "landed": float(flown.landed.mean()),
                            "worst_seed": int(seeds[int(np.argmin(scores))])}
            if split == "held_out":
                entry["worst_maps"] = [worst_map(maps[i], seeds[i], scores[i], flown.cells[i], assoc)
                                       for i in np.argsort(scores)[:WORST_DRAWN]]
    for entry in report["policies"].values():
        entry["gap"] = entry["train"]["mean"] - entry["held_out"]["mean"]
        entry["beats_baseline"] = entry["held_out"]["mean"] > report["splits"]["held_out"]["baseline"]["mean"]
    report["worst_figure"] = str(draw_worst(run_dir / "generalisation_worst.png", report, cfg))
    return report


def worst_map(scenario, seed: int, score: float, cells: np.ndarray, association: str) -> dict:
    """One of a policy's worst held-out maps, as the report keeps it: enough to draw it again anywhere from the
    report and the run's config (the map is its family's draw of `seed`), the optimum's flight included."""
    best = certify(scenario, association)
    return {"seed": int(seed), "score": float(score), "cells": np.asarray(cells).tolist(),
            "optimum": float(best.lower), "optimum_cells": np.asarray(best.cells).tolist()}


SHAPE = (("width", "grid width"), ("height", "grid height"), ("n_uavs", "UAVs (N)"), ("flight_time", "flight time T"))


def check_shape(template, scenario, where: str) -> None:
    """Refuse a map of another shape than the family's template, naming each difference."""
    diff = [f"{name} {getattr(scenario, key)} (the family's: {getattr(template, key)})" for key, name in SHAPE
            if getattr(scenario, key) != getattr(template, key)]
    if diff:
        raise ConfigError("--on", where, "is outside the policy's family: its " + ", ".join(diff) + "; the policy "
                                         "flies maps of its family's grid, N and T only")


def fly_on(policy_dir: Path, map_paths: list[Path]) -> list[dict]:
    """Fly POLICY's learners on each map file's scenario (`--on`): one entry per (map, learner) with the map's
    reference, the flight's value, its normalised score and its fraction of the optimum, and both flights."""
    cfg = load_config(policy_dir / "config.toml")
    if cfg.family is None:
        raise ConfigError("POLICY", str(policy_dir), "was trained on one map (its config has no [scenario.family]); "
                                                     "--on flies a family's policy")
    targets = []
    for path in map_paths:
        sc = load_config(path).resolved_scenario()
        check_shape(cfg.template, sc, str(path))
        targets.append((path, sc))
    learners = trained_learners(policy_dir, cfg, cfg.to_dict())
    if not learners:
        raise checkpoint.CheckpointError(f"{policy_dir} holds no learner checkpoint")
    assoc, out = cfg.env.association, []
    for path, sc in targets:
        ref = map_reference(sc, 0, assoc)
        best = certify(sc, assoc)
        for kind, learner in learners.items():
            flown = rollout(sc, learner.policy, 1, 0, assoc, "team", expected=True)
            value = float(flown.mean_sum_rate[0])
            out.append({"map": str(path), "name": sc.name, "learner": kind, "episodes": int(learner.episode),
                        "value": value, "score": ref.normalised(value), "of_optimum": value / best.lower,
                        "optimum": float(best.lower), "upper": float(ref.upper), "random": float(ref.random),
                        "baseline_score": ref.normalised(ref.baseline), "landed": bool(flown.landed[0]),
                        "exact": bool(best.upper == best.lower), "cells": np.asarray(flown.cells[0]),
                        "optimum_cells": np.asarray(best.cells), "scenario": sc})
    return out


def draw_flown(path: Path, entry: dict) -> Path:
    """The policy's flight (left) beside the optimum's (right) on the map flown."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 4.6), squeeze=False)
    sc = entry["scenario"]
    draw_map(axes[0, 0], sc, trajectories=entry["cells"], legend=False,
             title=f"{entry['learner']}: {entry['value']:.4f} bit/s/Hz, score {entry['score']:.3f}")
    draw_map(axes[0, 1], sc, trajectories=entry["optimum_cells"], legend=False,
             title=f"optimum: {entry['optimum']:.4f} bit/s/Hz")
    fig.suptitle(f"{sc.name}: the policy's flight ({entry['of_optimum']:.4f} of the optimum) and the optimum's")
    fig.tight_layout()
    return save_figure(fig, path)


def format_flown(entry: dict) -> str:
    return (f"{entry['learner']} ({entry['episodes']:,} ep.) on {entry['name']} ({entry['map']}): "
            f"{entry['value']:.4f} bit/s/Hz = {entry['of_optimum']:.4f} of the optimum "
            f"({entry['optimum']:.4f}{'' if entry['exact'] else ', certified upper ' + format(entry['upper'], '.4f')}); "
            f"normalised score {entry['score']:.3f} (circling baseline {entry['baseline_score']:.3f}); "
            f"{'landed' if entry['landed'] else 'NOT landed'}")


def main_on(policy_dir: Path, map_paths: list[Path], figure: Path | None) -> int:
    """`--on`: fly, print, draw (module doc); exit 2 on bad input."""
    try:
        if not (policy_dir / "config.toml").is_file():
            raise ConfigError("POLICY", str(policy_dir), "is not a run directory or shipped policy (no config.toml)")
        for path in map_paths:
            if not path.is_file():
                raise ConfigError("--on", str(path), "is not a file (an experiment TOML file with a [scenario])")
        entries = fly_on(policy_dir, map_paths)
        figures = [figure if figure is not None and len(entries) == 1 else
                   (figure.with_name(f"{figure.stem}_{Path(e['map']).stem}_{e['learner']}.png") if figure is not None
                    else Path(f"flown_{Path(e['map']).stem}_{e['learner']}.png")) for e in entries]
        for f in figures:
            if f.exists():
                raise ConfigError("--figure", str(f), "exists; give another --figure (nothing is overwritten)")
    except (ConfigError, checkpoint.CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for entry, f in zip(entries, figures):
        print(format_flown(entry))
        print(f"figure: {draw_flown(f, entry)}")
    return 0


def format_report(report: dict) -> str:
    lines = [f"{report['run_dir']}: family {report['family']}, "
             f"{report['train_maps'] or 'unlimited'} training maps; held-out digest {report['held_out_digest']}"]
    head = f"{'policy':28s} {'split':9s} {'maps':>5s} {'mean':>6s} {'p5':>6s} {'worst':>6s} {'landed':>7s}"
    lines += [head, "-" * len(head)]
    for kind, entry in report["policies"].items():
        for split in ("train", "held_out"):
            s = entry[split]
            lines.append(f"{kind + ' (' + format(entry['episodes'], ',') + ' ep.)':28s} {split:9s} {s['maps']:5d} "
                         f"{s['mean']:6.3f} {s['p5']:6.3f} {s['worst']:6.3f} {100 * s['landed']:6.1f}%")
    for split in ("train", "held_out"):
        b = report["splits"][split]["baseline"]
        lines.append(f"{'circling baseline':28s} {split:9s} {b['maps']:5d} {b['mean']:6.3f} {b['p5']:6.3f} "
                     f"{b['worst']:6.3f}")
    for kind, entry in report["policies"].items():
        lines.append(f"{kind}: generalisation gap {entry['gap']:+.3f} (training maps' mean less the held-out maps'); "
                     f"{'beats' if entry['beats_baseline'] else 'does not beat'} the circling baseline on held-out maps")
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uavbs generalise", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR")
    p.add_argument("--maps", type=int, default=DEFAULT_MAPS,
                   help=f"maps of each split to score on (default {DEFAULT_MAPS}: the whole held-out split)")
    p.add_argument("--on", nargs="+", type=Path, metavar="MAP", default=None,
                   help="fly the policy on these maps (experiment TOML files of the family's grid, N and T) instead: "
                        "print each flight's score, draw it beside the optimum's")
    p.add_argument("--figure", type=Path, default=None, metavar="PNG",
                   help="with --on: the figure's file (default flown_<MAP>_<learner>.png; never overwritten)")
    return p


@stoppable("generalise")
def main(argv=None) -> int:
    args = parser().parse_args(argv)
    if args.on is not None:
        if len(args.run_dirs) != 1:
            print("error: --on flies one POLICY (one run directory or shipped policy)", file=sys.stderr)
            return 2
        return main_on(args.run_dirs[0], args.on, args.figure)
    status = 0
    for run_dir in args.run_dirs:
        try:
            check_int("--maps", args.maps, 1, 100_000)
            rd = rundir.open_existing(str(run_dir), "RUN_DIR", writer="generalise")
        except ConfigError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        with rd:  # one writer: a run that is still training is refused
            t0 = time.monotonic()
            print(f"{run_dir}: scoring on up to {args.maps:,} maps of each split", file=sys.stderr, flush=True)
            try:
                report = score_run(run_dir, args.maps, progress=sys.stderr.isatty())
            except (ConfigError, checkpoint.CheckpointError) as err:
                print(f"error: {err}", file=sys.stderr)
                status = 2
                continue
            report["seconds"] = round(time.monotonic() - t0, 1)
            print(format_report(report))
            if not rundir.write_report(run_dir / rundir.GENERALISATION, report):
                return 1
    return status


if __name__ == "__main__":
    sys.exit(main())
