"""The maps of a scenario family (`[scenario.family]`, `envs.families`): what it draws, shown and written out.

    python -m uavbs_marl.maps configs/family_uniform_n1.toml                       # the family, and its splits
    python -m uavbs_marl.maps configs/family_city_n2.toml --figure maps.png        # 8 training and 4 held-out maps
    python -m uavbs_marl.maps configs/family_city_n2.toml --write-map 7 m7.toml    # map 7 as a plain config
    python -m uavbs_marl.maps configs/family_uniform_n1.toml --baseline            # the held-out yardstick
    python -m uavbs_marl.maps configs/family_uniform_n1.toml --score RUN_DIR       # a run's policies on them

Prints the family's parameters, its splits and a digest of its held-out maps (the same on every machine: two
machines that print the same digest score policies on the same maps). `--write-map SEED FILE` writes map SEED as an
experiment file of one map (train runs it as any other config); held-out maps are `--write-map h3` (the fourth).
`--baseline` scores the circling baseline (`references.baselines.circle_policy`) on every held-out map against that
map's certified bracket, normalised between random moves (0) and the upper bound (1): the mean, the 5th percentile
and the worst map, which a learned policy must beat to count (`references.per_map`). `--score RUN_DIR` flies a run's
trained policies (a run of one map of the same size, N and T: `--write-map`) on the held-out maps and scores them the
same way, beside the map it was trained on: the paper's (x, y, t) policies do not see the map, and this measures what
that costs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..checkpoint import CheckpointError
from ..config import load_config
from ..envs.families import HELD_OUT_START
from ..envs.render import draw_map
from ..envs.rollout import rollout
from ..plots import pyplot, save_figure
from ..references.per_map import map_reference, summary
from ..resources import check_reference
from ..rundir import atomic_write, check_replace, toml_mark
from ..validation import ConfigError, check_int, dump_toml
from .evaluate import trained_learners
from .stops import stoppable


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uavbs maps", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", type=Path, help="an experiment file with a [scenario.family] table")
    p.add_argument("--figure", type=Path, help="draw 8 training maps and 4 held-out maps into this PNG")
    p.add_argument("--write-map", nargs=2, metavar=("SEED", "FILE"),
                   help="write one map as an experiment file: a training seed (7) or a held-out map (h3)")
    p.add_argument("--baseline", action="store_true",
                   help="score the circling baseline on the held-out maps against each map's certified bracket")
    p.add_argument("--score", type=Path, metavar="RUN_DIR",
                   help="fly this run's trained policies on the held-out maps, scored against each map's bracket")
    p.add_argument("--maps", type=int, help="with --baseline or --score: only the first MAPS held-out maps")
    p.add_argument("--force", action="store_true",
                   help="replace a --figure or --write-map FILE that exists and was not written by this project")
    return p


def parse_args(argv=None) -> argparse.Namespace:
    return parser().parse_args(argv)


def map_seed(text: str, family) -> int:
    """'7': training map 7; 'h3': the fourth held-out map."""
    held = text.startswith("h")
    try:
        i = int(text[1:] if held else text)
    except ValueError:
        raise ConfigError("--write-map SEED", text, "must be a training map (0, 1, ...) or a held-out one (h0, h1, "
                                                    "...)") from None
    if held:
        if not 0 <= i < family.held_out:
            raise ConfigError("--write-map SEED", text, f"must name a held-out map h0 .. h{family.held_out - 1}")
        return HELD_OUT_START + i
    try:
        return family.train_seed(i)
    except ValueError as err:
        raise ConfigError("--write-map SEED", text, str(err)) from None


def figure(cfg, path: Path) -> Path:
    fam, template = cfg.family, cfg.template
    seeds = [fam.train_seed(i) for i in range(min(8, fam.train_maps or 8))] + fam.held_out_seeds()[:4]
    plt = pyplot()
    cols = 4
    rows = -(-len(seeds) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.4 * rows), squeeze=False)
    for ax, seed in zip(axes.flat, seeds):
        sc = fam.draw(template, seed)
        split = "held out" if seed >= HELD_OUT_START else "training"
        draw_map(ax, sc, legend=False, label_users=False, title=f"{sc.name} ({split}), K={sc.n_users}")
    for ax in list(axes.flat)[len(seeds):]:
        ax.axis("off")
    fig.suptitle(f"{fam.name or template.name}: a {fam.kind} family on {template.width} x {template.height} cells")
    fig.tight_layout()
    return save_figure(fig, path)


def baseline(cfg, seeds) -> list:
    """The circling baseline on the maps of `seeds`, against each map's bracket: one line of what it scores."""
    fam, template = cfg.family, cfg.template
    t0 = time.monotonic()
    refs = [map_reference(fam.draw(template, s), s, cfg.env.association)
            for s in tqdm(seeds, desc="held-out maps", unit="map", disable=not sys.stderr.isatty())]
    score = summary([r.normalised(r.baseline) for r in refs])
    gaps = [(r.upper - r.lower) / r.upper for r in refs]
    print(f"circling baseline on {score['maps']} held-out maps: normalised mean {score['mean']:.3f}, 5th percentile "
          f"{score['p5']:.3f}, worst {score['worst']:.3f}; of the optimum {np.mean([r.baseline / r.upper for r in refs]):.3f};"
          f" landed on {sum(r.baseline_landed for r in refs)}; random moves {np.mean([r.random / r.upper for r in refs]):.3f}"
          f" of the optimum; largest certified gap {100 * max(gaps):.2g} %; {time.monotonic() - t0:.1f} s")
    return refs


def run_policies(run_dir: Path, cfg) -> dict:
    """{label: (policy, scenario it was trained on)} of a finished run whose maps are the family's shape."""
    run_cfg = load_config(run_dir / "config.toml")
    sc, t = run_cfg.scenario, cfg.template
    shape = lambda s: (s.width, s.height, s.flight_time, s.n_uavs)  # noqa: E731
    if shape(sc) != shape(t):
        raise ConfigError("--score", str(run_dir), f"was trained on {sc.width} x {sc.height} cells, T={sc.flight_time}, "
                          f"N={sc.n_uavs}; the family's maps are {t.width} x {t.height}, T={t.flight_time}, N={t.n_uavs}")
    learners = trained_learners(run_dir, run_cfg, run_cfg.to_dict())
    if not learners:
        raise ConfigError("--score", str(run_dir), "holds no learner checkpoint")
    return {f"{kind} ({learner.episode:,} episodes)": (learner.policy, sc) for kind, learner in learners.items()}


def score_policies(cfg, policies: dict, refs: list) -> dict:
    """Each policy's normalised score on its own training map and on the held-out maps of `refs`."""
    fam, template = cfg.family, cfg.template
    assoc = cfg.env.association
    out = {}
    for label, (policy, trained_on) in policies.items():
        own = map_reference(trained_on, 0, assoc)
        mine = rollout(trained_on, policy, 1, 0, assoc, "team", expected=True).mean_sum_rate[0]
        scores = [r.normalised(rollout(fam.draw(template, r.seed), policy, 1, 0, assoc, "team",
                                       expected=True).mean_sum_rate[0]) for r in refs]
        held = summary(scores)
        out[label] = {"own_map": own.normalised(mine), **held}
        print(f"{label}: {own.normalised(mine):.3f} on its own map ({trained_on.name}); on {held['maps']} held-out "
              f"maps: mean {held['mean']:.3f}, 5th percentile {held['p5']:.3f}, worst {held['worst']:.3f}")
    return out


@stoppable("maps")
def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        cfg = load_config(args.config)
        fam = cfg.family
        if fam is None:
            raise ConfigError("scenario.family", None, f"{args.config} has no [scenario.family] table: it is one map")
        seed = map_seed(args.write_map[0], fam) if args.write_map else None
        # a file the user names: not a folder, nor a file of the user's (unless --force), checked before any work
        if args.figure:
            check_replace(args.figure, "--figure", args.force)
        if args.write_map:
            check_replace(args.write_map[1], "--write-map FILE", args.force)
        if args.maps is not None:
            check_int("--maps", args.maps, 1, fam.held_out)
        if args.baseline or args.score:  # each held-out map's reference: memory and time, as train checks them
            check_reference(cfg.resolved_scenario(), cfg.env.association, fam.max_users, "each map's reference")
        policies = run_policies(args.score, cfg) if args.score else None
    except (ConfigError, CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    t = cfg.template
    print(f"family {fam.name or t.name}: {fam.kind}, K in {list(fam.users)}" +
          (f", M in {list(fam.obstacles)}" if fam.kind != "city" else
           f", alpha, beta, gamma = {fam.city_parameters()}") +
          f"; {t.width} x {t.height} cells of {t.cell_size:g} m, T={t.flight_time}, N={t.n_uavs}")
    train = f"{fam.train_maps:,} maps (seeds 0 .. {fam.train_maps - 1})" if fam.train_maps else "unlimited"
    print(f"training split: {train}; held-out split: {fam.held_out} maps, digest "
          f"{fam.digest(t, fam.held_out_seeds())}")
    target = None
    try:
        if args.figure:
            target = args.figure
            print(f"figure: {figure(cfg, args.figure)}")
        if args.write_map:
            target = Path(args.write_map[1])
            sc = fam.draw(t, seed)
            table = cfg.to_dict()
            table["scenario"] = sc.to_dict()
            # a plain one-map experiment: the paper's observation and learners (a family's map view and its
            # map-reading learner are what generalise over maps; `--score` flies this map's policies on the rest)
            table["env"]["observation"] = "position"
            table["train"]["agent"] = "both"
            made = f"python -m uavbs_marl.maps {args.config.name} --write-map {args.write_map[0]} FILE"
            atomic_write(target, toml_mark(" ".join(made.split())) + dump_toml(table))  # one line, whatever the names
            print(f"map {args.write_map[0]} ({sc.name}): {target}")
        if args.baseline or policies:
            refs = baseline(cfg, fam.held_out_seeds()[: args.maps])
        if policies:
            score_policies(cfg, policies, refs)
    except OSError as err:
        print(f"error: cannot write {target}: {err.strerror or err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
