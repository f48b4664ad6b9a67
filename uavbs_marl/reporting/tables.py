"""The tables of finished runs (rows of `runs.collect`), each rendered by `markdown.table`: `report` prints them,
the pages' generated sections (`sections`) hold them.

Normalised score: (learned - random) / (lower - random); certified score: (learned - random) / (upper - random),
where [lower, upper] is the reference bracket of the run's scenario (the best flights found and a proven upper
bound; exact for N <= 2). For the goal runs (`python -m uavbs_marl.sweep --goal`, variant "goal": each learner's
one multi-UAV setting), the goal: per config and learner, whether its seeds reach GOAL_MEAN and GOAL_MIN.
"""

from __future__ import annotations

import csv
import json
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from ..agents import registry
from ..config import load_config
from ..plans import GOAL
from ..references.bracket import closed
from ..references.optimal import optimal_single
from . import runs as runs_
from .markdown import mean_min, mean_std, score_cell, table, wide

# The goal of the multi-UAV configs (issue 11): one setting per learner reaches a normalised score of
# GOAL_MEAN on average over GOAL_SEEDS seeds and GOAL_MIN at its worst seed, on every multi-UAV config.
GOAL_MEAN = 0.95
GOAL_MIN = 0.9
GOAL_SEEDS = 3


def _budget(row: dict) -> int:
    """What tells apart goal runs of one setting from studies at different budgets (reported together): their
    episodes. Other variants are grouped by their setting alone (a wall-time budget gives each seed its own count)."""
    return row["summary"].get("episodes", 0) if row["variant"] == GOAL else 0


def _largest_goal_budget(rows: list[dict]) -> list[dict]:
    """The rows, with each learner's goal runs on a config at its largest budget only (`goal_groups`)."""
    largest = defaultdict(int)
    for r in rows:
        largest[(r["config"], r["learner"])] = max(largest[(r["config"], r["learner"])], _budget(r))
    return [r for r in rows if _budget(r) == largest[(r["config"], r["learner"])] or r["variant"] != GOAL]


def results_table(rows: list[dict]) -> str:
    """Every (config, learner, variant, modes, budget) over its seeds: mean ± standard deviation."""
    groups = defaultdict(list)
    for r in rows:
        groups[(r["config"], r["n"], r["learner"], r["variant"], r["modes"], _budget(r))].append(r)
    header = ["config", "N", "learner", "variant", "modes", "seeds", "episodes", "wall time [s]", "mean sum rate",
              "fraction of reference", "normalised score", "certified score", "safety act.", "collisions", "landed"]
    lines = []
    for key in sorted(groups):
        g = groups[key]
        s = [r["summary"] for r in g]
        lines.append([key[0], key[1], key[2], key[3], key[4], len(g), f"{s[0]['episodes']:,}",
                      mean_std([x["wall_time_s"] for x in s], "{:.1f}"), mean_std([x["mean_sum_rate"] for x in s]),
                      mean_std([x["fraction_of_reference"] for x in s]),
                      mean_std([x["normalised_score"] for x in s], "{:.2f}"),
                      mean_std([x["certified_score"] for x in s], "{:.2f}"),
                      mean_std([x["safety_activations"] for x in s], "{:.1f}"),
                      mean_std([x["collisions"] for x in s], "{:.1f}"),
                      f"{sum(x['landed'] for x in s)}/{len(s)}"])
    return table(header, lines)


def findings(rows: list[dict], goal: float = 0.9) -> str:
    """Per multi-UAV config and learner: the base setting's normalised score and the best variant's,
    mean over seeds, against the goal of `goal`."""
    groups = defaultdict(list)
    for r in _largest_goal_budget(rows):
        if r["n"] > 1:
            groups[(r["config"], r["learner"], r["variant"])].append(r["summary"]["normalised_score"])
    lines = []
    for config, learner in sorted({(c, k) for c, k, _ in groups}):
        variants = {v: np.asarray(s) for (c, k, v), s in groups.items() if (c, k) == (config, learner)}
        base = variants.get("base")
        best = max(variants, key=lambda v: variants[v].mean())
        ok = sorted(v for v, s in variants.items() if s.mean() >= goal)
        base_text = f"{base.mean():.2f} ({base.min():.2f})" if base is not None else "-"
        lines.append([config, learner, base_text, best, f"{variants[best].mean():.2f} ({variants[best].min():.2f})",
                      ", ".join(ok) if ok else "none"])
    return table(["config", "learner", "base: normalised score (min over seeds)", "best variant", "its score (min)",
                  f"goal {goal} reached by"], lines)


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
    lines = []
    for (learner, variant), s in sorted(groups.items(), key=lambda kv: (kv[0][0] != "dqn", kv[0][1])):
        eps = [x["episodes"] for x in s]
        episodes = f"{eps[0]:,}" if len(set(eps)) == 1 else mean_std(eps, "{:,.0f}")
        lines.append([learner, label.get(variant, variant), len(s), episodes,
                      mean_std([x["wall_time_s"] for x in s], "{:.1f}"),
                      mean_std([x["fraction_of_reference"] for x in s]),
                      mean_std([x["normalised_score"] for x in s], "{:.2f}"),
                      mean_std([x["episodes"] / x["wall_time_s"] for x in s], "{:,.0f}")])
    return table(["learner", "budget", "seeds", "episodes", "wall time [s]", "fraction of the optimum",
                  "normalised score", "episodes per second"], lines)


def ecosystem_groups(rows: list[dict]) -> dict[tuple, list[dict]]:
    """(config, learner and budget) -> its runs: a learner run at several budgets (the study's variants) is a row
    per budget."""
    groups = defaultdict(list)
    for r in rows:
        budget = r["variant"] if r["variant"] not in ("-", "study") else ""
        groups[(r["config"], r["learner"] + (f" ({budget})" if budget else ""))].append(r)
    return dict(groups)


def ecosystem(rows: list[dict], seeds: int | None = None) -> str:
    """Learners of every library at one budget of environment steps (one per t, all UAVs together), per
    config: env steps, wall time, env steps per wall-clock minute and the score over seeds (the study of
    `python -m uavbs_marl.integrations.benchmarl study`). `seeds`: the plan's count, said where a row differs."""
    lines = []
    for (config, learner), g in sorted(ecosystem_groups(rows).items()):
        steps = [r["env_steps"] for r in g]
        walls = [r["summary"]["wall_time_s"] for r in g]
        budget = f"{steps[0]:,}" if len(set(steps)) == 1 else mean_std(steps, "{:,.0f}")
        count = f"{len(g)}" + (f" (of {seeds})" if seeds and len(g) != seeds else "")
        lines.append([config, learner, count, budget, mean_std(walls, "{:.3g}"),
                      mean_std([60 * n / max(w, 1e-9) for n, w in zip(steps, walls)], "{:,.0f}"),
                      score_cell(_scores(g), _scores(g, "certified_score"), g[0]["reference"]["gap"])])
    return table(["config", "learner", "seeds", "env steps", "wall time [s]", "env steps per minute",
                  "score: mean (min)"], lines)


def references(rows: list[dict]) -> str:
    """Per config and association: the reference, its method, the random policy and the best single UAV."""
    seen = {}
    for r in rows:
        seen.setdefault((r["config"], r["association"]), r)
    lines = []
    for key in sorted(seen):
        r = seen[key]
        sc = load_config(r["run_dir"] / "config.toml").scenario
        single = max(optimal_single(sc, n).value for n in range(sc.n_uavs))
        ref = r["reference"]
        lines.append([key[0], r["n"], key[1], f"{ref['lower']:.4f}", f"{ref['upper']:.4f}", gap_cell(ref),
                      methods_cell(ref), f"{single:.4f}", f"{100 * (ref['lower'] / single - 1):+.1f} %",
                      f"{ref['random_mean_sum_rate']:.4f}"])
    return table(["config", "N", "association", "reference: lower", "upper", "gap", "methods", "best single UAV",
                  "gain of N UAVs over one", "random moves"], lines)


def gap_cell(ref: dict) -> str:
    """The certified gap (upper - lower) / upper: 'exact' where the bracket is closed."""
    if closed(ref["lower"], ref["upper"]):
        return "exact"
    return f"{100 * ref['gap']:.2f} %" if ref["gap"] >= 5e-5 else f"{100 * ref['gap']:.1e} %"


def methods_cell(ref: dict) -> str:
    if ref["lower_method"] == ref["upper_method"]:
        return ref["lower_method"]
    return f"{ref['lower_method']}; {ref['upper_method']}"


def goal_groups(rows: list[dict]) -> dict:
    """(config, N) -> learner -> the goal runs of that learner on that config, by seed. Where a learner's goal
    runs there are of several budgets (goal studies of one setting at different episode counts, reported together),
    its runs at the largest: the seeds of different budgets are not one sample (`budget_table` shows each)."""
    groups = defaultdict(lambda: defaultdict(list))
    for r in sorted(rows, key=lambda r: r["seed"]):
        if r["variant"] == GOAL:
            groups[(r["config"], r["n"])][r["learner"]].append(r)
    for by_learner in groups.values():
        for learner, group in by_learner.items():
            by_learner[learner] = _largest_goal_budget(group)
    return groups


def learner_order(learners) -> list[str]:
    known = registry.names()
    return sorted(learners, key=lambda k: (known.index(k) if k in known else len(known), k))


def reaches_goal(scores) -> bool:
    s = np.asarray(scores, dtype=float)
    return bool(s.mean() >= GOAL_MEAN and s.min() >= GOAL_MIN)


def _seeds_note(n: int, seeds: int) -> str:
    """", 2 of 3 seeds" where a group has another count of seeds than the plan's, "" where it has the plan's."""
    return f", {n} of {seeds} seeds" if n != seeds else ""


def _scores(group: list[dict], key: str = "normalised_score") -> list[float]:
    return [r["summary"][key] for r in group]


def goal_table(rows: list[dict], seeds: int = GOAL_SEEDS) -> str:
    """Per config and learner of the goal runs: the setting, the seeds, the normalised score's mean and
    minimum over them, whether they reach the goal, and the wall time of one run ("" without goal runs)."""
    groups = goal_groups(rows)
    if not groups:
        return ""
    lines = []
    for (config, n), by_learner in sorted(groups.items()):
        for learner in learner_order(by_learner):
            group = by_learner[learner]
            scores = np.asarray(_scores(group))
            certified = np.asarray(_scores(group, "certified_score"))
            episodes = sorted({r["summary"]["episodes"] for r in group})
            reached = ("yes" if reaches_goal(scores) else "no") + (f" ({len(group)} of {seeds} seeds)"
                                                                    if len(group) != seeds else "")
            lines.append([config, n, learner, ", ".join(sorted({r["modes"] for r in group})), len(group),
                          ", ".join(f"{e:,}" for e in episodes), f"{scores.mean():.3f}", f"{scores.min():.3f}",
                          f"{certified.mean():.3f}", f"{certified.min():.3f}", reached,
                          mean_std([r["summary"]["wall_time_s"] for r in group], "{:.1f}")])
    return table(["config", "N", "learner", "setting", "seeds", "episodes", "normalised score: mean", "min",
                  "certified score: mean", "min", f"goal (mean >= {GOAL_MEAN}, min >= {GOAL_MIN})",
                  "wall time per run [s]"], lines)


def _score_cell(group: list[dict] | None, gap: float, seeds: int) -> str:
    """A learner's score over its seeds (`markdown.score_cell`), "-" without runs; a group with another count
    of seeds than the plan's says so."""
    if not group:
        return "-"
    return score_cell(_scores(group), _scores(group, "certified_score"), gap) + _seeds_note(len(group), seeds)


def goal_rows(rows: list[dict], seeds: int = GOAL_SEEDS) -> str:
    """The goal row of each config: every learner's score, mean (min) over its seeds (`markdown.score_cell`),
    and which learners reach the goal there ("" without goal runs)."""
    groups = goal_groups(rows)
    if not groups:
        return ""
    learners = learner_order({k for by_learner in groups.values() for k in by_learner})
    lines = []
    for (config, n), by_learner in sorted(groups.items()):
        cells, reached = [], []
        ref = next(iter(by_learner.values()))[0]["reference"]
        for learner in learners:
            group = by_learner.get(learner)
            cells.append(_score_cell(group, ref["gap"], seeds))
            if group and reaches_goal(_scores(group)):
                reached.append(learner + (f" ({len(group)} of {seeds} seeds)" if len(group) != seeds else ""))
        lines.append([config, n, gap_cell(ref), *cells, ", ".join(reached) or "none"])
    return table(["config", "N", "reference gap", *learners, "goal reached by"], lines)


def has_wide_gap(rows: list[dict]) -> bool:
    """Whether a score table of these rows has a cell with the certified score (`markdown.SCORE_LEGEND`)."""
    return any(wide(r["reference"]["gap"]) for r in rows)


def budget_table(rows: list[dict], seeds: int = GOAL_SEEDS) -> str:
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
    for learner in learner_order(by_learner):
        groups = by_learner[learner]
        budgets = sorted({e for by_budget in groups.values() for e in by_budget})
        if len(budgets) < 2:
            continue
        lines = []
        reached = Counter()
        for (config, n), by_budget in sorted(groups.items()):
            cells = []
            for e in budgets:
                group = by_budget.get(e)
                if not group:
                    cells.append("-")
                    continue
                cell = mean_min(_scores(group)) + (f", {len(group)} seeds" if len(group) != seeds else "")
                if len(group) >= seeds and reaches_goal(_scores(group)):
                    reached[e] += 1
                    cell = f"**{cell}**"
                cells.append(cell)
            walls = [r["summary"]["wall_time_s"] for r in by_budget.get(budgets[-1], [])]
            lines.append([config, n, *cells, f"{min(walls):,.0f} to {max(walls):,.0f}" if walls else "-"])
        text = table(["config", "N", *(f"{e:,} episodes" for e in budgets),
                      f"wall time per run at {budgets[-1]:,} [s]"], lines)
        parts.append(f"**{learner}**\n\n" + text + "\n\nThe goal reached on "
                     + ", ".join(f"{reached[e]} of {len(groups)} configs at {e:,} episodes" for e in budgets) + ".")
    return "\n\n".join(parts)


SHARED_SUFFIX = "_shared"  # configs/X_shared.toml is X with co-channel interference (links = "shared")


def mean_distance(trajectory: dict) -> float:
    """Mean distance in cells between UAV 0 and UAV 1 over the flight, t = 1..T (they start side by side)."""
    a, b = (np.asarray(trajectory[f"uav_{n}"], dtype=float) for n in (0, 1))
    return float(np.linalg.norm(a - b, axis=1)[1:].mean())


def models_table(rows: list[dict], seeds: int = GOAL_SEEDS) -> str:
    """The model extensions against their exact references, from goal runs: each `X_shared` config beside
    X (orthogonal links), and the configs with moving users. Per config: links, users, the reference, the
    optimal UAVs' mean distance, and each learner's score mean (min) over seeds (`markdown.score_cell`) with its
    flights' mean distance (the lowest seed's greedy flight). "" without such runs."""
    by_config = {config: by_learner for (config, _), by_learner in goal_groups(rows).items()}
    first = {config: next(iter(by_learner.values()))[0] for config, by_learner in by_config.items()}
    twins = {c for c in by_config if c.endswith(SHARED_SUFFIX)}
    picked = sorted(twins | ({c.removesuffix(SHARED_SUFFIX) for c in twins} & set(by_config))
                    | {c for c in by_config if first[c]["moving"]}, key=lambda c: (c.removesuffix(SHARED_SUFFIX), c))
    if not picked:
        return ""
    learners = learner_order({k for c in picked for k in by_config[c]})
    lines = []
    for config in picked:
        run, ref = first[config], first[config]["reference"]
        cells = []
        for learner in learners:
            group = by_config[config].get(learner)
            cells.append(_score_cell(group, ref["gap"], seeds)
                         + (f", {mean_distance(group[0]['summary']['trajectory']):.1f}" if group else ""))
        lines.append([config, run["links"], "moving" if run["moving"] else "standing", f"{ref['lower']:.4f}",
                      gap_cell(ref), f"{mean_distance(ref['trajectory']):.2f}", *cells])
    return table(["config", "links", "users", "reference", "gap", "its UAVs' mean distance",
                  *(f"{k}: score (min), distance" for k in learners)], lines)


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


def fresh_arm(variant: str) -> tuple[str, int]:
    """"tuned_e27000" -> ("tuned", 27000): the arm and budget of a tune check's fresh run's variant."""
    arm, episodes = variant.rsplit("_e", 1)
    return arm, int(episodes)


def tune_study(study_dir: Path) -> dict:
    """A `python -m uavbs_marl.tune` folder: study.json, the trials (trials.csv, best first) and the fresh-seed
    check's normalised scores by (arm, episodes), in seed order."""
    study_dir = Path(study_dir)
    study = json.loads((study_dir / "study.json").read_text())
    with (study_dir / "trials.csv").open(newline="") as fh:
        trials = list(csv.DictReader(fh))
    fresh = defaultdict(list)
    for r in sorted(runs_.collect(study_dir / "fresh"), key=lambda r: r["seed"]):
        fresh[fresh_arm(r["variant"])].append(r["summary"]["normalised_score"])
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
    lines = []
    for st in studies:
        best = st["rows"][0]
        stopped = sum(row["early_stopped"] == "True" for row in st["rows"])
        wall = f"{st['search_wall_s'] / 60:.1f} min" if st.get("search_wall_s") else "-"
        lines.append([st["name"], f"{len(st['rows'])} ({stopped})", f"{st['episodes']:,}", st["seeds"], wall,
                      _setting(best, st["space"]), f"{float(best['score']):.3f} ({float(best['score_min']):.3f})"])
    return table(["config", "trials (stopped early)", "episodes per seed", "seeds", "wall time", "best setting",
                  "its score, mean (min)"], lines)


def tune_fresh_table(studies: list[dict]) -> str:
    """Per search and budget: the config's default setting against the best one on the fresh seeds."""
    lines = []
    for st in studies:
        seeds = ", ".join(map(str, st.get("fresh_seeds") or []))
        for budget in sorted({n for _, n in st["fresh"]}):
            d, t = st["fresh"].get(("default", budget), []), st["fresh"].get(("tuned", budget), [])
            lines.append([st["name"], f"{budget:,}", seeds, mean_min(d), mean_min(t),
                          "yes" if tuned_wins(d, t) else "no"])
    return table(["config", "episodes per seed", "fresh seeds", "default: mean (min)", "tuned: mean (min)",
                  "tuned wins"], lines)
