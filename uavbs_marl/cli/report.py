"""Tables and pictures from whatever run directories exist (a sweep's, or single runs).

    python -m uavbs_marl.report runs/sweep [--out reports/multi_uav.md] [--figures reports/]

Groups the runs by (config, learner, variant) and reports, over seeds, the mean and spread of the
greedy policies' expected mean sum rate, the fraction of the reference, the normalised score
(learned - random) / (lower - random) and the certified score (learned - random) / (upper - random), where
[lower, upper] is the reference bracket of the run's scenario (`references.bracket.certify`: the best flights
found and a proven upper bound; exact for N <= 2), wall time, safety activations, collisions and landing
success. Every run is scored against the current bracket of its scenario (cached), not the one it was
trained beside, so better references rescore old runs without training them again. Also: for each config, how much the
reference gains over the best single UAV, and one picture with all UAVs' greedy trajectories.
For the goal runs (`python -m uavbs_marl.sweep --goal`, variant "goal": each learner's one multi-UAV
setting), the goal table: per config and learner, whether its seeds reach GOAL_MEAN and GOAL_MIN.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from .. import resources
from ..agents import registry
from ..config import load_config
from ..envs.render import draw_map
from ..experiment import normalised
from ..plans import GOAL
from ..plots import flight_marks, label, pyplot
from ..references.bracket import certify, closed
from ..references.optimal import optimal_single
from ..rundir import PNG_SOFTWARE, atomic_open, atomic_write, check_replace
from ..validation import ConfigError
from . import tune

# The goal of the multi-UAV configs (issue 11): one setting per learner reaches a normalised score of
# GOAL_MEAN on average over GOAL_SEEDS seeds and GOAL_MIN at its worst seed, on every multi-UAV config.
GOAL_MEAN = 0.95
GOAL_MIN = 0.9
GOAL_SEEDS = 3


def _load_run(run_dir: Path):
    """(summary, config) of a run directory, or the reason it cannot be read (a torn, foreign or missing file)."""
    try:
        summary = json.loads((run_dir / "summary.json").read_bytes())
    except OSError as err:
        return f"summary.json: {err.strerror or err}"
    except ValueError as err:  # torn, not JSON, not text
        return f"summary.json is not JSON ({str(err).splitlines()[0] if str(err) else type(err).__name__})"
    if not (isinstance(summary, dict) and isinstance(summary.get("learners"), dict)
            and isinstance(summary.get("reference"), dict) and isinstance(summary.get("run"), dict)
            and isinstance(summary["run"].get("variant"), str)
            and all(isinstance(s, dict) for s in summary["learners"].values())):
        return "summary.json is not a run's summary (no run, learners and reference)"
    try:
        return summary, load_config(run_dir / "config.toml")
    except ConfigError as err:  # a torn or foreign config.toml (read_toml names it), or a bad environment variable
        return str(err)
    except OSError as err:
        return f"config.toml: {err.strerror or err}"


def _finished_ok(s: dict) -> bool:
    """A finished learner's summary with the numbers the tables read (a damaged one is skipped)."""
    return s.get("finished") is True and _number(s.get("episodes")) and _number(s.get("env_steps"))


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def collect(root: Path) -> list[dict]:
    """Every finished learner of the run directories under root; a run directory that cannot be read is skipped
    and named on stderr (the others are reported)."""
    rows = []
    for summary_path in sorted(Path(root).rglob("summary.json")):
        run_dir = summary_path.parent
        loaded = _load_run(run_dir)
        if isinstance(loaded, str):
            print(f"skipped {run_dir}: {loaded}", file=sys.stderr)
            continue
        summary, cfg = loaded
        variant = summary["run"]["variant"]  # what the run is: summary.json says, not its directory's name
        for learner, s in summary["learners"].items():
            if not s.get("finished"):
                continue
            if not _finished_ok(s):
                print(f"skipped {run_dir} ({learner}): summary.json lacks its numbers", file=sys.stderr)
                continue
            rows.append({
                "run_dir": run_dir, "config": cfg.run_name(), "n": cfg.scenario.n_uavs, "learner": learner,
                "variant": variant, "modes": f"{cfg.env.association}/{cfg.env.reward_sharing}"
                + ("/obs" if cfg.env.observe_others else "")
                + ("/shared" if getattr(getattr(cfg, learner, None), "share_parameters", False) else ""),
                "association": cfg.env.association, "links": cfg.scenario.links, "moving": cfg.scenario.moving,
                "seed": cfg.train.seed, "summary": s, "reference": summary["reference"],
                "env_steps": s["env_steps"],
            })
    return [rescored(r) for r in rows]


def rescored(row: dict) -> dict:
    """The row scored against the current bracket of its scenario (`certify`, cached): a run's learned flights
    do not change when a solver finds better flights or a tighter bound, only their yardstick, so no run is
    trained again for it. The random moves' value is the run's own."""
    s = dict(row["summary"])
    value = s.get("mean_sum_rate")
    if value is None:  # a summary without the learned value (written by hand): there is nothing to rescore
        return row
    cfg = load_config(row["run_dir"] / "config.toml")
    bracket = certify(cfg.scenario, cfg.env.association)
    ref = {**row["reference"], **bracket.to_dict()}
    rand = ref.get("random_mean_sum_rate")
    s.update(reference_lower=bracket.lower, reference_upper=bracket.upper,
             fraction_of_reference=value / bracket.lower if bracket.lower else None,
             normalised_score=normalised(value, bracket.lower, rand), certified_score=normalised(value, bracket.upper, rand))
    return {**row, "summary": s, "reference": ref}


def _ms(values, fmt="{:.3f}") -> str:
    v = np.asarray(values, dtype=float)
    if len(v) == 1:
        return fmt.format(v[0])
    return fmt.format(v.mean()) + " ± " + fmt.format(v.std(ddof=1))


def _budget(row: dict) -> int:
    """What tells apart goal runs of one setting from studies at different budgets (reported together): their
    episodes. Other variants are grouped by their setting alone (a wall-time budget gives each seed its own count)."""
    return row["summary"].get("episodes", 0) if row["variant"] == GOAL else 0


def _largest_goal_budget(rows: list[dict]) -> list[dict]:
    """The rows, with each learner's goal runs on a config at its largest budget only (`_goal_groups`)."""
    largest = defaultdict(int)
    for r in rows:
        largest[(r["config"], r["learner"])] = max(largest[(r["config"], r["learner"])], _budget(r))
    return [r for r in rows if _budget(r) == largest[(r["config"], r["learner"])] or r["variant"] != GOAL]


def table(rows: list[dict]) -> str:
    groups = defaultdict(list)
    for r in rows:
        groups[(r["config"], r["n"], r["learner"], r["variant"], r["modes"], _budget(r))].append(r)
    head = ("| config | N | learner | variant | modes | seeds | episodes | wall time [s] | mean sum rate | "
            "fraction of reference | normalised score | certified score | safety act. | collisions | landed |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for key in sorted(groups):
        g = groups[key]
        s = [r["summary"] for r in g]
        lines.append("| " + " | ".join([
            key[0], str(key[1]), key[2], key[3], key[4], str(len(g)), f"{s[0]['episodes']:,}",
            _ms([x["wall_time_s"] for x in s], "{:.1f}"),
            _ms([x["mean_sum_rate"] for x in s]),
            _ms([x["fraction_of_reference"] for x in s]),
            _ms([x["normalised_score"] for x in s], "{:.2f}"),
            _ms([x["certified_score"] for x in s], "{:.2f}"),
            _ms([x["safety_activations"] for x in s], "{:.1f}"),
            _ms([x["collisions"] for x in s], "{:.1f}"),
            f"{sum(x['landed'] for x in s)}/{len(s)}",
        ]) + " |")
    return "\n".join(lines)


def findings(rows: list[dict], goal: float = 0.9) -> str:
    """Per multi-UAV config and learner: the base setting's normalised score and the best variant's,
    mean over seeds, against the goal of `goal`."""
    groups = defaultdict(list)
    for r in _largest_goal_budget(rows):
        if r["n"] > 1:
            groups[(r["config"], r["learner"], r["variant"])].append(r["summary"]["normalised_score"])
    lines = [f"| config | learner | base: normalised score (min over seeds) | best variant | its score (min) | goal {goal} reached by |",
             "|---|---|---|---|---|---|"]
    for config, learner in sorted({(c, k) for c, k, _ in groups}):
        variants = {v: np.asarray(s) for (c, k, v), s in groups.items() if (c, k) == (config, learner)}
        base = variants.get("base")
        best = max(variants, key=lambda v: variants[v].mean())
        ok = sorted(v for v, s in variants.items() if s.mean() >= goal)
        base_text = f"{base.mean():.2f} ({base.min():.2f})" if base is not None else "-"
        lines.append(f"| {config} | {learner} | {base_text} | {best} | {variants[best].mean():.2f} "
                     f"({variants[best].min():.2f}) | {', '.join(ok) if ok else 'none'} |")
    return "\n".join(lines)


def paper30(rows: list[dict], config: str = "city30_n1") -> str:
    """The paper's 30 x 30 claim: the DQN against the table at the same episodes and the same wall
    time, over seeds (empty if the sweep has no such runs)."""
    groups = defaultdict(list)
    for r in rows:
        if r["config"] == config:
            groups[(r["learner"], r["variant"])].append(r["summary"])
    if not groups:
        return ""
    label = {"base": "the paper's budget", "same_episodes": "the DQN's episodes", "same_wall_time": "the DQN's wall time",
             "default_memory": "the paper's budget, replay memory and target period unscaled (set for T = 50)"}
    lines = ["| learner | budget | seeds | episodes | wall time [s] | fraction of the optimum | normalised score | "
             "episodes per second |", "|---|---|---|---|---|---|---|---|"]
    for (learner, variant), s in sorted(groups.items(), key=lambda kv: (kv[0][0] != "dqn", kv[0][1])):
        eps = [x["episodes"] for x in s]
        episodes = f"{eps[0]:,}" if len(set(eps)) == 1 else _ms(eps, "{:,.0f}")
        lines.append(f"| {learner} | {label.get(variant, variant)} | {len(s)} | {episodes} | "
                     f"{_ms([x['wall_time_s'] for x in s], '{:.1f}')} | {_ms([x['fraction_of_reference'] for x in s])} | "
                     f"{_ms([x['normalised_score'] for x in s], '{:.2f}')} | "
                     f"{_ms([x['episodes'] / x['wall_time_s'] for x in s], '{:,.0f}')} |")
    return "\n".join(lines)


def ecosystem(rows: list[dict]) -> str:
    """Learners of every library at one budget of environment steps (one per t, all UAVs together), per
    config: env steps, wall time, env steps per wall-clock minute and the normalised score, mean and
    minimum over seeds (the study of `python -m uavbs_marl.integrations.benchmarl study`)."""
    groups = defaultdict(list)
    for r in rows:  # a learner run at several budgets (the study's variants): a row per budget
        budget = r["variant"] if r["variant"] not in ("-", "study") else ""
        groups[(r["config"], r["learner"] + (f" ({budget})" if budget else ""))].append(r)
    lines = ["| config | learner | seeds | env steps | wall time [s] | env steps per minute | normalised score: mean | min "
             "| certified score: mean | min |", "|---|---|---|---|---|---|---|---|---|---|"]
    for (config, learner), g in sorted(groups.items()):
        steps = [r["env_steps"] for r in g]
        walls = [r["summary"]["wall_time_s"] for r in g]
        scores = np.asarray([r["summary"]["normalised_score"] for r in g], dtype=float)
        certified = np.asarray([r["summary"]["certified_score"] for r in g], dtype=float)
        budget = f"{steps[0]:,}" if len(set(steps)) == 1 else _ms(steps, "{:,.0f}")
        lines.append(f"| {config} | {learner} | {len(g)} | {budget} | {_ms(walls, '{:.3g}')} | "
                     f"{_ms([60 * n / max(w, 1e-9) for n, w in zip(steps, walls)], '{:,.0f}')} | "
                     f"{scores.mean():.3f} | {scores.min():.3f} | {certified.mean():.3f} | {certified.min():.3f} |")
    return "\n".join(lines)


def references(rows: list[dict]) -> str:
    """Per config and association: the reference, its method, the random policy and the best single UAV."""
    seen = {}
    for r in rows:
        seen.setdefault((r["config"], r["association"]), r)
    lines = ["| config | N | association | reference: lower | upper | gap | methods | best single UAV | gain of N UAVs over one "
             "| random moves |", "|---|---|---|---|---|---|---|---|---|---|"]
    for key in sorted(seen):
        r = seen[key]
        sc = load_config(r["run_dir"] / "config.toml").scenario
        single = max(optimal_single(sc, n).value for n in range(sc.n_uavs))
        ref = r["reference"]
        lines.append(f"| {key[0]} | {r['n']} | {key[1]} | {ref['lower']:.4f} | {ref['upper']:.4f} | {gap_cell(ref)} | "
                     f"{methods_cell(ref)} | {single:.4f} | {100 * (ref['lower'] / single - 1):+.1f} % | "
                     f"{ref['random_mean_sum_rate']:.4f} |")
    return "\n".join(lines)


def gap_cell(ref: dict) -> str:
    """The certified gap (upper - lower) / upper: 'exact' where the bracket is closed."""
    if closed(ref["lower"], ref["upper"]):
        return "exact"
    return f"{100 * ref['gap']:.2f} %" if ref["gap"] >= 5e-5 else f"{100 * ref['gap']:.1e} %"


def methods_cell(ref: dict) -> str:
    if ref["lower_method"] == ref["upper_method"]:
        return ref["lower_method"]
    return f"{ref['lower_method']}; {ref['upper_method']}"


def _goal_groups(rows: list[dict]) -> dict:
    """(config, N) -> learner -> the goal runs of that learner on that config, by seed. Where a learner's goal
    runs there are of several budgets (goal studies of one setting at different episode counts, reported together),
    its runs at the largest: the seeds of different budgets are not one sample (`budget_table` shows each)."""
    groups = defaultdict(lambda: defaultdict(list))
    for r in sorted(rows, key=lambda r: r["seed"]):
        if r["variant"] == GOAL:
            groups[(r["config"], r["n"])][r["learner"]].append(r)
    for by_learner in groups.values():
        for learner, runs in by_learner.items():
            by_learner[learner] = _largest_goal_budget(runs)
    return groups


def _learner_order(learners) -> list[str]:
    known = registry.names()
    return sorted(learners, key=lambda k: (known.index(k) if k in known else len(known), k))


def reaches_goal(scores) -> bool:
    s = np.asarray(scores, dtype=float)
    return bool(s.mean() >= GOAL_MEAN and s.min() >= GOAL_MIN)


def _reached_text(scores) -> str:
    """yes / no, and how many seeds it is judged on where they are fewer than GOAL_SEEDS (a sweep under way)."""
    text = "yes" if reaches_goal(scores) else "no"
    return text + (f" ({len(scores)} of {GOAL_SEEDS} seeds)" if len(scores) < GOAL_SEEDS else "")


def _scores(runs: list[dict], key: str = "normalised_score") -> list[float]:
    return [r["summary"][key] for r in runs]


def goal_table(rows: list[dict]) -> str:
    """Per config and learner of the goal runs: the setting, the seeds, the normalised score's mean and
    minimum over them, whether they reach the goal, and the wall time of one run ("" without goal runs)."""
    groups = _goal_groups(rows)
    if not groups:
        return ""
    lines = ["| config | N | learner | setting | seeds | episodes | normalised score: mean | min | "
             f"certified score: mean | min | goal (mean >= {GOAL_MEAN}, min >= {GOAL_MIN}) | wall time per run [s] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (config, n), by_learner in sorted(groups.items()):
        for learner in _learner_order(by_learner):
            runs = by_learner[learner]
            scores = np.asarray(_scores(runs))
            certified = np.asarray(_scores(runs, "certified_score"))
            modes = sorted({r["modes"] for r in runs})
            episodes = sorted({r["summary"]["episodes"] for r in runs})
            lines.append(f"| {config} | {n} | {learner} | {', '.join(modes)} | {len(runs)} | "
                         f"{', '.join(f'{e:,}' for e in episodes)} | {scores.mean():.3f} | {scores.min():.3f} | "
                         f"{certified.mean():.3f} | {certified.min():.3f} | "
                         f"{_reached_text(scores)} | {_ms([r['summary']['wall_time_s'] for r in runs], '{:.1f}')} |")
    return "\n".join(lines)


def _score_cell(runs: list[dict] | None) -> str:
    """A learner's normalised and certified scores over its seeds as "mean (min) / mean (min)", "-" without runs;
    a study still short of the goal's seeds says how many it has."""
    if not runs:
        return "-"
    short = f", {len(runs)} of {GOAL_SEEDS} seeds" if len(runs) < GOAL_SEEDS else ""
    return f"{_mean_min(_scores(runs))} / {_mean_min(_scores(runs, 'certified_score'))}{short}"


def _mean_min(scores) -> str:
    """Scores over seeds as "mean (min)", "-" without any; 3 digits, so that 0.947 does not read as 0.95."""
    if not len(scores):
        return "-"
    scores = np.asarray(scores)
    return f"{scores.mean():.3f} ({scores.min():.3f})"


def goal_rows(rows: list[dict]) -> str:
    """The goal row of each config: every learner's normalised score, mean (min) over its seeds, and
    which learners reach the goal there ("" without goal runs)."""
    groups = _goal_groups(rows)
    if not groups:
        return ""
    learners = _learner_order({k for by_learner in groups.values() for k in by_learner})
    lines = ["| config | N | reference gap | " + " | ".join(learners) + " | goal reached by |",
             "|---|---|---|" + "---|" * len(learners) + "---|"]
    for (config, n), by_learner in sorted(groups.items()):
        cells, reached = [], []
        ref = next(iter(by_learner.values()))[0]["reference"]
        for learner in learners:
            runs = by_learner.get(learner)
            cells.append(_score_cell(runs))
            if runs and reaches_goal(_scores(runs)):
                reached.append(learner + (f" ({len(runs)} of {GOAL_SEEDS} seeds)" if len(runs) < GOAL_SEEDS else ""))
        lines.append(f"| {config} | {n} | {gap_cell(ref)} | " + " | ".join(cells) + f" | {', '.join(reached) or 'none'} |")
    return "\n".join(lines)


def budget_table(rows: list[dict]) -> str:
    """A learner's goal runs at several budgets (goal studies of one setting at different episode counts, e.g.
    the table's at 800,000, 1.6 million and 3.2 million episodes): per config, the normalised score's mean (min)
    over the seeds at each budget, in bold where it reaches the goal, and the wall time per run at the largest
    budget (lowest to highest); under each learner's table, how many configs each budget reaches. "" unless a
    learner has goal runs at two budgets or more."""
    by_learner = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))  # learner -> (config, N) -> episodes
    for r in sorted(rows, key=lambda r: r["seed"]):
        if r["variant"] == GOAL:
            by_learner[r["learner"]][(r["config"], r["n"])][_budget(r)].append(r)
    parts = []
    for learner in _learner_order(by_learner):
        groups = by_learner[learner]
        budgets = sorted({e for by_budget in groups.values() for e in by_budget})
        if len(budgets) < 2:
            continue
        lines = [f"**{learner}**\n",
                 "| config | N | " + " | ".join(f"{e:,} episodes" for e in budgets)
                 + f" | wall time per run at {budgets[-1]:,} [s] |",
                 "|---|---|" + "---|" * (len(budgets) + 1)]
        reached = Counter()
        for (config, n), by_budget in sorted(groups.items()):
            cells = []
            for e in budgets:
                runs = by_budget.get(e)
                if not runs:
                    cells.append("-")
                    continue
                cell = _mean_min(_scores(runs)) + (f", {len(runs)} seeds" if len(runs) != GOAL_SEEDS else "")
                if len(runs) >= GOAL_SEEDS and reaches_goal(_scores(runs)):
                    reached[e] += 1
                    cell = f"**{cell}**"
                cells.append(cell)
            walls = [r["summary"]["wall_time_s"] for r in by_budget.get(budgets[-1], [])]
            wall = f"{min(walls):,.0f} to {max(walls):,.0f}" if walls else "-"
            lines.append(f"| {config} | {n} | " + " | ".join(cells) + f" | {wall} |")
        lines.append("\nThe goal reached on " + ", ".join(f"{reached[e]} of {len(groups)} configs at {e:,} episodes"
                                                           for e in budgets) + ".")
        parts.append("\n".join(lines))
    return "\n\n".join(parts)


SHARED_SUFFIX = "_shared"  # configs/X_shared.toml is X with co-channel interference (links = "shared")


def mean_distance(trajectory: dict) -> float:
    """Mean distance in cells between UAV 0 and UAV 1 over the flight, t = 1..T (they start side by side)."""
    a, b = (np.asarray(trajectory[f"uav_{n}"], dtype=float) for n in (0, 1))
    return float(np.linalg.norm(a - b, axis=1)[1:].mean())


def models_table(rows: list[dict]) -> str:
    """The model extensions against their exact references, from goal runs: each `X_shared` config beside
    X (orthogonal links), and the configs with moving users. Per config: links, users, the reference, the
    optimal UAVs' mean distance, and each learner's normalised score mean (min) over seeds with its
    flights' mean distance (the lowest seed's greedy flight). "" without such runs."""
    by_config = {config: by_learner for (config, _), by_learner in _goal_groups(rows).items()}
    first = {config: next(iter(by_learner.values()))[0] for config, by_learner in by_config.items()}
    twins = {c for c in by_config if c.endswith(SHARED_SUFFIX)}
    picked = sorted(twins | ({c.removesuffix(SHARED_SUFFIX) for c in twins} & set(by_config))
                    | {c for c in by_config if first[c]["moving"]}, key=lambda c: (c.removesuffix(SHARED_SUFFIX), c))
    if not picked:
        return ""
    learners = _learner_order({k for c in picked for k in by_config[c]})
    lines = ["| config | links | users | reference | gap | its UAVs' mean distance | "
             + " | ".join(f"{k}: score (min) / certified (min), distance" for k in learners) + " |",
             "|---|---|---|---|---|---|" + "---|" * len(learners)]
    for config in picked:
        run, ref = first[config], first[config]["reference"]
        cells = []
        for learner in learners:
            runs = by_config[config].get(learner)
            cells.append(_score_cell(runs) + (f", {mean_distance(runs[0]['summary']['trajectory']):.1f}" if runs else ""))
        lines.append(f"| {config} | {run['links']} | {'moving' if run['moving'] else 'standing'} | "
                     f"{ref['lower']:.4f} | {gap_cell(ref)} | {mean_distance(ref['trajectory']):.2f} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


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
                   for k, r in ((k, learners[k]) for k in _learner_order(learners))]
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
        for (config, _), by_learner in _goal_groups(rows).items():
            by_config[config] = {k: min(runs, key=lambda r: r["summary"]["normalised_score"])
                                 for k, runs in by_learner.items()}
    else:
        for r in sorted(rows, key=lambda r: r["seed"]):
            if r["variant"] in (variant, "-"):
                by_config[r["config"]].setdefault(r["learner"], r)
    return by_config


SCALE_CORES = (2, 16, 64, 256)  # the cluster sizes of the sweep's projected wall time


def plan_cost(chains, sources: list[list[dict]]) -> dict:
    """A sweep plan's cost from finished runs: each planned run costs the mean wall time of the finished runs with
    its config, learner and episodes in the first source that has any (a table run sized to the DQN's wall time
    costs that wall time). Returns the core-seconds, the longest chain's seconds, the runs, and the names of the
    runs nothing costs."""
    times: dict = {}
    for rows in sources:
        found = defaultdict(list)
        for r in rows:
            found[(r["config"], r["learner"], r["summary"]["episodes"])].append(r["summary"]["wall_time_s"])
        times = {**found, **times}  # an earlier source's times stand
    core_s, longest, missing = 0.0, 0.0, []
    for chain in chains:
        cost: dict[str, float] = {}
        for run in chain:
            if run.episodes == 0:  # plans.plan_paper30's third run: as long as the chain's first
                t = cost.get(run.after[0]) if run.after else None
            else:
                seen = times.get((run.config, run.learner, run.episodes))
                t = float(np.mean(seen)) if seen else None
            if t is None:
                missing.append(run.name)
                continue
            cost[run.name] = t
        core_s += sum(cost.values())
        longest = max(longest, sum(cost.values()))
    return {"core_s": core_s, "chain_s": longest, "runs": sum(len(c) for c in chains), "missing": missing}


def projected_wall_s(cost: dict, overhead_s: float, cores: int) -> float:
    """runs x (time per run + the per-task overhead) / cores, but never below the longest chain."""
    return max((cost["core_s"] + cost["runs"] * overhead_s) / cores, cost["chain_s"])


def tune_study(study_dir: Path) -> dict:
    """A `python -m uavbs_marl.tune` folder: study.json, the trials (trials.csv, best first) and the fresh-seed
    check's normalised scores by (arm, episodes), in seed order."""
    study_dir = Path(study_dir)
    study = json.loads((study_dir / "study.json").read_text())
    with (study_dir / "trials.csv").open(newline="") as fh:
        trials = list(csv.DictReader(fh))
    fresh = defaultdict(list)
    for r in sorted(collect(study_dir / "fresh"), key=lambda r: r["seed"]):
        fresh[tune.fresh_arm(r["variant"])].append(r["summary"]["normalised_score"])
    return {"dir": study_dir, "name": Path(study["config"]).stem, **study, "rows": trials, "fresh": dict(fresh)}


def tuned_wins(default, tuned) -> bool:
    """The tuned setting replaces the default only if it is better on average and no worse at its worst seed,
    on the same fresh seeds."""
    return len(tuned) == len(default) > 0 and np.mean(tuned) > np.mean(default) and min(tuned) >= min(default)


def _setting(row: dict, space) -> str:
    """"lr_start 0.0038, batch_size 256": a trial's setting (trials.csv's text), three significant digits."""
    def fmt(text: str) -> str:
        return text if text.lstrip("-").isdigit() else f"{float(text):.3g}"
    return ", ".join(f"{name.split('.', 1)[1]} {fmt(row[name])}" for name in space)


def tune_search_table(studies: list[dict]) -> str:
    """Per search: its trials (how many ASHA stopped early), its wall time and the best setting's score on the
    search's own seeds."""
    lines = ["| config | trials (stopped early) | episodes per seed | seeds | wall time | best setting | "
             "its score, mean (min) |", "|---|---|---|---|---|---|---|"]
    for st in studies:
        best = st["rows"][0]
        stopped = sum(row["early_stopped"] == "True" for row in st["rows"])
        wall = f"{st['search_wall_s'] / 60:.1f} min" if st.get("search_wall_s") else "-"
        lines.append(f"| {st['name']} | {len(st['rows'])} ({stopped}) | {st['episodes']:,} | {st['seeds']} | {wall} | "
                     f"{_setting(best, st['space'])} | {float(best['score']):.3f} ({float(best['score_min']):.3f}) |")
    return "\n".join(lines)


def tune_fresh_table(studies: list[dict]) -> str:
    """Per search and budget: the config's default setting against the best one on the fresh seeds."""
    lines = ["| config | episodes per seed | fresh seeds | default: mean (min) | tuned: mean (min) | tuned wins |",
             "|---|---|---|---|---|---|"]
    for st in studies:
        seeds = ", ".join(map(str, st.get("fresh_seeds") or []))
        for budget in sorted({n for _, n in st["fresh"]}):
            d, t = st["fresh"].get(("default", budget), []), st["fresh"].get(("tuned", budget), [])
            lines.append(f"| {st['name']} | {budget:,} | {seeds} | {_mean_min(d)} | {_mean_min(t)} | "
                         f"{'yes' if tuned_wins(d, t) else 'no'} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m uavbs_marl.report", description=__doc__.split("\n\n")[0])
    p.add_argument("roots", nargs="+", type=Path, help="directories searched for run directories")
    p.add_argument("--out", type=Path, help="write the tables (markdown) to this file")
    p.add_argument("--figures", type=Path, help="write one trajectory picture per config into this folder")
    p.add_argument("--force", action="store_true",
                   help="replace an --out file or a picture in --figures that this project did not write")
    args = p.parse_args(argv)
    try:  # the limits every config is loaded under: a bad value is one message, not a skip of every run
        resources.memory_limit(), resources.setup_limit()
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for root in args.roots:
        if not root.is_dir():
            print(f"error: {root}: not a folder of run directories", file=sys.stderr)
            return 2
    rows = [r for root in args.roots for r in collect(root)]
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
            + findings(rows) + "\n\n## Results (mean ± standard deviation over seeds)\n\n" + table(rows) + "\n")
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
