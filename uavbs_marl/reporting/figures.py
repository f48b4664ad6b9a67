"""The pictures the reports and the pages show: each config's flights, the paper map, street_n2's routes, the
generalisation curve and a family policy's worst held-out maps."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from .. import plots
from ..config import load_config
from ..envs import uavbs_v0
from ..envs.render import draw_map
from ..plans import GOAL
from ..plots import flight_marks, label, pyplot, save_figure
from ..references.bracket import certify
from ..rundir import PNG_SOFTWARE, atomic_open
from .tables import goal_groups, learner_order


def pictures(rows: list[dict], out_dir: Path, variant: str = "base") -> list[Path]:
    """One picture per config: the reference and each learner's greedy flight of `variant`: base (a
    single run's rows count as base) at its lowest seed; the goal runs at each learner's worst seed, the
    one that decides whether it reaches the goal."""
    plt = pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, learners in sorted(_picture_groups(rows, variant).items()):
        first = next(iter(learners.values()))
        sc = load_config(first["run_dir"] / "config.toml").scenario
        panels = [("reference", first["reference"]["trajectory"], first["reference"]["lower"])]
        panels += [(label(k) + (f", worst seed {r['seed']} (score {r['summary']['normalised_score']:.3f})"
                               if variant == GOAL else ""), r["summary"]["trajectory"], r["summary"]["mean_sum_rate"])
                   for k, r in ((k, learners[k]) for k in learner_order(learners))]
        fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 5.2), squeeze=False)
        for i, (ax, (title, traj, value)) in enumerate(zip(axes[0], panels)):
            cells = np.stack([np.asarray(traj[f"uav_{n}"]) for n in range(sc.n_uavs)], axis=1)
            draw_map(ax, sc, trajectories=cells, legend=i == len(panels) - 1, marks=flight_marks(sc))
            ax.set_title(f"{title}: {value:.3f} bit/s/Hz", fontsize=10)
        fig.suptitle(f"{name}: greedy flights of all UAVs" + (", each learner's goal setting" if variant == GOAL else ""))
        fig.tight_layout()
        path = out_dir / f"{name}_trajectories.png"
        try:
            with atomic_open(path, "wb") as fh:  # atomically, with the project's mark (`rundir.check_replace`)
                fig.savefig(fh, format="png", dpi=90, metadata={"Software": PNG_SOFTWARE})
        finally:
            plt.close(fig)
        paths.append(path)
    return paths


def picture_paths(rows: list[dict], out_dir: Path, variant: str = "base") -> list[Path]:
    """The files `pictures` writes into out_dir."""
    return [out_dir / f"{name}_trajectories.png" for name in sorted(_picture_groups(rows, variant))]


def _picture_groups(rows: list[dict], variant: str) -> dict:
    """{config: {learner: the row pictured}}: see `pictures`."""
    by_config = defaultdict(dict)
    if variant == GOAL:
        for (config, _), by_learner in goal_groups(rows).items():
            by_config[config] = {k: min(runs, key=lambda r: r["summary"]["normalised_score"])
                                 for k, runs in by_learner.items()}
    else:
        for r in sorted(rows, key=lambda r: r["seed"]):
            if r["variant"] in (variant, "-"):
                by_config[r["config"]].setdefault(r["learner"], r)
    return by_config


def paper_map(docs: Path) -> Path:
    """docs/paper_map.png: the paper scenario as env.render() draws it."""
    plt = pyplot()
    env = uavbs_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    env.close()
    path = docs / "paper_map.png"
    path.parent.mkdir(exist_ok=True)
    plt.imsave(path, frame)
    return path


def street_map(docs: Path, config: Path) -> Path:
    """docs/street_n2_map.png: the moving users' routes on street_n2 (`config`) and the exact joint optimum's
    flight, with where the users and the UAVs are at a few marked steps (the joint DP takes about 15 s)."""
    cfg = load_config(config)
    sc = cfg.scenario
    ref = certify(sc, cfg.env.association)
    marks = plots.flight_marks(sc)
    fig = pyplot().figure(figsize=(8.4, 5.6))
    ax = fig.add_axes((0.07, 0.09, 0.6, 0.82))
    draw_map(ax, sc, ref.cells, marks=marks, title=f"{sc.name}: the users' routes and the optimal flights "
             f"({ref.lower_method}, {ref.lower:.2f} bit/s/Hz)")
    ax.title.set_fontsize(9)
    return save_figure(fig, docs / "street_n2_map.png")


def draw_worst(path: Path, report: dict, cfg) -> Path:
    """Each policy's worst held-out maps (a generalisation report's `worst_maps`): its flight (top) and the
    optimum's (bottom), with both scores. `cfg`: the run's config, whose family draws the maps again."""
    worst = [(kind, m) for kind, entry in report["policies"].items() for m in entry["worst_maps"]]
    plt = pyplot()
    fig, axes = plt.subplots(2, len(worst), figsize=(3.4 * len(worst), 7.0), squeeze=False)
    for col, (kind, m) in enumerate(worst):
        sc = cfg.family.draw(cfg.template, m["seed"])
        draw_map(axes[0, col], sc, trajectories=np.asarray(m["cells"]), legend=False, label_users=False,
                 title=f"{kind} on {sc.name}: {m['score']:.3f}")
        draw_map(axes[1, col], sc, trajectories=np.asarray(m["optimum_cells"]), legend=False, label_users=False,
                 title=f"optimum ({m['optimum']:.3f} bit/s/Hz)")
    fig.suptitle("The worst held-out maps: each policy's flight (top) and the optimum's (bottom), normalised scores")
    fig.tight_layout()
    return save_figure(fig, path)


def generalisation_curve(groups: dict, path: Path) -> Path:
    """docs/generalisation_curve.png: each family and learner's held-out mean (and 5th percentile) against the
    number of distinct training maps, unlimited drawn at the right, with the circling baseline."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    series: dict[tuple, list] = {}
    for (family, kind, obs, n), rs in groups.items():
        series.setdefault((family, kind, obs), []).append((n, rs))
    finite = sorted({n for (_, _, _, n) in groups if n})
    unlimited_x = (max(finite) * 10) if finite else 1
    for (family, kind, _obs), points in sorted(series.items()):
        points.sort(key=lambda p: p[0] or 1e18)
        xs = [n or unlimited_x for n, _ in points]
        mean = [np.mean([r["entry"]["held_out"]["mean"] for r in rs]) for _, rs in points]
        p5 = [np.mean([r["entry"]["held_out"]["p5"] for r in rs]) for _, rs in points]
        line = ax.plot(xs, mean, "o-", label=f"{family}, {kind}: held-out mean")[0]
        ax.plot(xs, p5, "s--", color=line.get_color(), alpha=0.6, label=f"{family}, {kind}: 5th percentile")
        ax.axhline(points[0][1][0]["baseline"]["mean"], color=line.get_color(), ls=":", lw=1,
                   label=f"{family}: circling baseline")
    ax.set_xscale("log")
    ticks = finite + [unlimited_x]
    ax.set_xticks(ticks, [f"{t:,}" for t in finite] + ["unlimited"])
    ax.set_xlabel("distinct training maps")
    ax.set_ylabel("normalised score on held-out maps")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    return save_figure(fig, path)
