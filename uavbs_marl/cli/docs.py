"""Regenerate the generated sections of the README and of the pages under docs/, from the code and
from run directories.

    python -m uavbs_marl.docs                       # config reference and CLI help (from the code)
    python -m uavbs_marl.docs --paper runs/paper_n1 --sweep runs/sweep --bench benchmarks/results.json
    python -m uavbs_marl.docs --ecosystem results/ecosystem   # the study of BenchMARL's and our learners
    python -m uavbs_marl.docs --goal results/goal results/goal_tabular_3200k results/goal_mappo results/goal_ippo results/goal_ippo_n8  # the goal table of all six learners
                                                    # (README headline, docs/sweep.md in full)
    python -m uavbs_marl.docs --goal-ppo results/goal_mappo results/goal_ippo results/goal_ippo_n8  # docs/sweep.md's section of the PPO learners' study
    python -m uavbs_marl.docs --budgets results/goal_tabular_800k results/goal_tabular results/goal_tabular_3200k
                                                    # the table's goal at three budgets (docs/sweep.md)
    python -m uavbs_marl.docs --models results/goal results/goal_tabular_3200k results/goal_mappo results/goal_ippo results/goal_ippo_n8  # interference and moving users vs their references
    python -m uavbs_marl.docs --references          # the shipped configs' reference brackets (README)
    python -m uavbs_marl.docs --bench-reference benchmarks/results_reference.json   # their speed
    python -m uavbs_marl.docs --check               # fail if the code-derived sections are stale

A section lies between ``<!-- generated:NAME -->`` and ``<!-- /generated:NAME -->`` in its page
(`PAGES`); everything between the markers is replaced, everything else is left as written. Sections
from run directories or benchmark results are only rewritten when their source is given, and figures
of the paper run are copied into docs/ so the README can show them.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import os
import re
import shutil
import sys
from pathlib import Path

import numpy as np

from .. import executor, plans, plots
from ..agents import registry
from ..config import EnvConfig, TrainConfig, load_config
from ..envs import uavbs_v0
from ..envs.families import Family
from ..envs.render import draw_map
from ..envs.rollout import random_policy, rollout
from ..envs.scenario import Scenario
from ..plots import pyplot
from ..references.bracket import certify
from ..references.joint import best_response
from ..rundir import GENERALISATION, atomic_write
from ..validation import ConfigError
from . import archive, dataset, evaluate, generalise, maps, report, sweep, train, tune

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
# Where each generated section lives: the README keeps what a newcomer reads, the long tables have pages.
PAGES = {"reproduction": README, "references": README, "reference-speed": DOCS / "references.md", "goal-headline": README, "ecosystem": DOCS / "interop.md", "models": README, "tune": README, "generalisation-headline": README,
         "generalisation": DOCS / "generalisation.md",
         "tune-detail": DOCS / "cluster.md", "scale": DOCS / "cluster.md", "multi-uav": DOCS / "sweep.md",
         "goal": DOCS / "sweep.md", "goal-budgets": DOCS / "sweep.md", "goal-ppo": DOCS / "sweep.md", "benchmarks": DOCS / "benchmarks.md", "config-reference": DOCS / "config.md",
         "cli-reference": DOCS / "cli.md"}
CODE_SECTIONS = ("config-reference", "cli-reference")  # from the code alone: what --check checks


def _sources(dirs) -> str:
    """The folders a generated section comes from, as the pages name them: `a`, `b`."""
    return "`" + "`, `".join(map(str, dirs)) + "`"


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


def config_reference() -> str:
    out = []
    tables = [("scenario", Scenario), ("scenario.family", Family), ("env", EnvConfig), ("train", TrainConfig)]
    for section, cls in tables + [(name, spec.config) for name, spec in registry.LEARNERS.items()]:
        out.append(f"**[{section}]**\n")
        out.append("| key | default | allowed | meaning |\n|---|---|---|---|")
        defaults = cls() if cls is not Scenario else Scenario.paper()
        if cls is Family:
            out.append("Optional: a family of maps over the rest of [scenario] (`envs.families`; leave `users`, "
                       "`obstacles` and `routes` out of [scenario], each map draws its own).\n")
        for f in dataclasses.fields(cls):
            rule = f.metadata.get("check")
            allowed = getattr(rule, "allowed", "")
            default = _default_text(getattr(defaults, f.name))
            doc = f.metadata.get("doc", "")
            if "before" in f.metadata:  # what a run's config.toml or checkpoint without the key ran with
                doc += f" (a run written without this key: `{_default_text(f.metadata['before'])}`)"
            out.append(f"| `{f.name}` | `{default}` | {allowed} | {doc} |")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def cli_reference() -> str:
    os.environ["COLUMNS"] = "100"  # argparse wraps to the terminal: fix the width so the text is stable
    out = []
    for name, mod in (("train", train), ("evaluate", evaluate), ("sweep", sweep), ("tune", tune), ("report", report),
                      ("plots", plots), ("maps", maps), ("generalise", generalise),
                      ("archive", archive), ("dataset", dataset)):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf), contextlib.suppress(SystemExit):
            if name == "train":
                mod.parse_args(["--help"])
            else:
                mod.main(["--help"])
        text = re.sub(r"\n\n+", "\n\n", buf.getvalue().strip())
        out.append(f"```text\n$ python -m uavbs_marl.{name} --help\n{text}\n```")
    return "\n\n".join(out) + "\n"


def paper_map() -> Path:
    """docs/paper_map.png: the paper scenario as env.render() draws it."""
    plt = pyplot()
    env = uavbs_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    env.close()
    path = ROOT / "docs" / "paper_map.png"
    path.parent.mkdir(exist_ok=True)
    plt.imsave(path, frame)
    return path


def street_map() -> Path:
    """docs/street_n2_map.png: the moving users' routes on street_n2 and the exact joint optimum's flight,
    with where the users and the UAVs are at a few marked steps (the joint DP takes about 15 s)."""
    cfg = load_config(ROOT / "configs" / "street_n2.toml")
    sc = cfg.scenario
    ref = certify(sc, cfg.env.association)
    marks = plots.flight_marks(sc)
    fig = pyplot().figure(figsize=(8.4, 5.6))
    ax = fig.add_axes((0.07, 0.09, 0.6, 0.82))
    draw_map(ax, sc, ref.cells, marks=marks, title=f"{sc.name}: the users' routes and the optimal flights "
             f"({ref.lower_method}, {ref.lower:.2f} bit/s/Hz)")
    ax.title.set_fontsize(9)
    return plots.save_figure(fig, DOCS / "street_n2_map.png")


def reproduction(paper_run: Path) -> str:
    try:
        summary = json.loads((paper_run / "summary.json").read_text())
        if not summary.get("learners"):
            raise ValueError("it has no finished learner")
    except (OSError, ValueError, AttributeError) as err:
        raise SystemExit(f"--paper {paper_run}: no readable summary.json of a finished run "
                         f"({getattr(err, 'strerror', None) or err})") from None
    ref = summary["reference"]
    lines = [f"Run directory `{paper_run}`; exact optimum {ref['lower']:.4f} bit/s/Hz, "
             f"random moves {ref['random_mean_sum_rate']:.4f}.\n",
             "| learner | episodes | wall time [s] | expected mean sum rate | fraction of optimum | "
             "safety activations | landed |", "|---|---|---|---|---|---|---|"]
    for kind, s in summary["learners"].items():
        lines.append(f"| {kind} | {s['episodes']:,} | {s['wall_time_s']:.1f} | {s['mean_sum_rate']:.4f} | "
                     f"{100 * s['fraction_of_reference']:.2f} % | {s['safety_activations']} | {s['landed']} |")
    ev = paper_run / "evaluation.json"
    if ev.exists():
        e = json.loads(ev.read_text())
        n = next(iter(e["policies"].values()))["episodes"]
        lines += ["", f"Monte Carlo with fading (`python -m uavbs_marl.evaluate {paper_run} --episodes {n}`):", "",
                  "| policy | mean | std | p5 | p95 | safety / episode | landing success |", "|---|---|---|---|---|---|---|"]
        for name, r in e["policies"].items():
            lines.append(f"| {name} | {r['mean_sum_rate']:.4f} | {r['std']:.3f} | {r['p5']:.3f} | {r['p95']:.3f} | "
                         f"{r['safety_activations_per_episode']:.2f} | {100 * r['landing_success']:.1f} % |")
    docs = ROOT / "docs"
    docs.mkdir(exist_ok=True)
    for fig in ("fig2_trajectory.png", "fig3_learning_curves.png"):
        if (paper_run / fig).exists():
            shutil.copy(paper_run / fig, docs / fig)
    return "\n".join(lines) + "\n"


def multi_uav(sweep_dir: Path) -> str:
    rows = report.collect(sweep_dir)
    if not rows:  # never replace the section's results by empty tables
        raise SystemExit(f"--sweep {sweep_dir}: no finished runs (made by python -m uavbs_marl.sweep)")
    report.pictures(rows, ROOT / "docs" / "multi_uav")
    pics = sorted((ROOT / "docs" / "multi_uav").glob("*_trajectories.png"))
    paper30 = report.paper30(rows)
    text = (f"From `{sweep_dir}` (`python -m uavbs_marl.report {sweep_dir}`).\n\n" + sweep_timing(sweep_dir)
            + "**References**\n\n"
            + report.references(rows) + "\n\n"
            + ("**The paper's 30 x 30 claim** (`city30_n1`; mean ± standard deviation over seeds)\n\n"
               + paper30 + "\n\n" if paper30 else "")
            + "**Normalised scores** (learned - random) / (reference - random)\n\n"
            + report.findings(rows) + "\n\n**All results** (mean ± standard deviation over seeds)\n\n"
            + report.table(rows) + "\n")
    text += "\n" + "\n".join(f"![{p.stem}](multi_uav/{p.name})" for p in pics) + "\n"  # relative to docs/sweep.md
    return text


def ecosystem(study_dir: Path) -> str:
    """The README's table of every library's learners at one budget of environment steps."""
    rows = report.collect(study_dir)
    if not rows:
        raise SystemExit(f"--ecosystem {study_dir}: no finished runs (made by python -m uavbs_marl.integrations.benchmarl "
                         "study)")
    took = [t for t in executor.timings(study_dir) if t["ran"] > 0]
    timing = "".join(f" The study ran {t['ran']} runs in {t['wall_s'] / 60:.1f} min on {t['workers']} workers "
                     f"({_machine(t)})." for t in took[-1:])
    return (f"From `{study_dir}` (`python -m uavbs_marl.report {study_dir}`); normalised score (learned - random) / "
            f"(reference - random), the reference being the exact joint optimum (N = 2).{timing} Every learner runs "
            "the same env steps; our IPPO and MAPPO collect them as BenchMARL's on-policy runs do (the same steps per "
            "update, the same updates), and run twice more with their default setting: 10 rollouts (study_rate), "
            "and as many episodes as fit in the wall time of BenchMARL's MAPPO run of the same config and seed "
            "(study_wall).\n\n"
            + report.ecosystem(rows) + "\n")


def models(roots: list[Path]) -> str:
    """The README's table of the model extensions (interference, moving users) against their exact
    references: the goal runs of `sweep --goal` on the *_shared configs and street_n2, beside the
    orthogonal configs' goal runs."""
    rows = latest_per_learner([report.collect(root) for root in roots])
    table = report.models_table(rows)
    if not table:
        raise SystemExit(f"--models {' '.join(map(str, roots))}: no goal runs on *_shared or moving-user configs")
    return (f"From {_sources(roots)} (`python -m uavbs_marl.report` on them); each learner's goal "
            "setting, normalised score mean (min) over 3 seeds, and the mean distance in cells between the two "
            "UAVs over the flight (its lowest seed):\n\n" + table + "\n")


GOALS = {"family_uniform_n1": (0.9, 0.75), "family_city_n2": (0.85, None)}  # issue 21: held-out mean, 5th pct.


def _goal_verdict(family: str, rs: list[dict]) -> str:
    """Issue 21's goal for a family's runs: its held-out mean (and 5th percentile) over the seeds, and beating the
    circling baseline on every seed; "" for a family without a goal."""
    goal, goal_p5 = GOALS.get(family, (None, None))
    if goal is None:
        return ""
    held = [r["entry"]["held_out"] for r in rs]
    mean, p5 = float(np.mean([h["mean"] for h in held])), float(np.mean([h["p5"] for h in held]))
    met = (mean >= goal and (goal_p5 is None or p5 >= goal_p5) and len(rs) >= 3
           and all(r["entry"]["beats_baseline"] for r in rs))
    return ("yes" if met else "no") + f" (mean >= {goal}" + (f", p5 >= {goal_p5}" if goal_p5 else "") + \
        ", 3 seeds, beats the baseline)"


def _generalisation_runs(dirs: list[Path]) -> list[dict]:
    """Every run under `dirs` with a generalisation.json (`python -m uavbs_marl.generalise`), with its summary."""
    runs = []
    for d in dirs:
        for path in sorted(Path(d).rglob(GENERALISATION)):
            report_ = json.loads(path.read_text())
            summary_ = json.loads((path.parent / "summary.json").read_text())
            cfg = load_config(path.parent / "config.toml")
            for kind, entry in report_["policies"].items():
                learned = summary_["learners"][kind]
                runs.append({"dir": path.parent, "family": report_["family"], "kind": kind,
                             "train_maps": report_["train_maps"], "seed": cfg.train.seed, "entry": entry,
                             "baseline": report_["splits"]["held_out"]["baseline"],
                             "env_steps": learned["env_steps"], "wall_s": learned["wall_time_s"],
                             "observation": cfg.env.observation, "setting": learner_setting(cfg, kind)})
    _label_settings(runs)
    return runs


# a learner's keys that do not change what it learns, left out when runs are grouped by their setting
NOT_A_SETTING = ("device", "torch_threads")


def learner_setting(cfg, kind: str) -> tuple:
    """The hyperparameters of `kind` in `cfg` that change what it learns, as sorted (key, value) pairs: two runs
    of one family and learner belong in one row only where these are equal."""
    return tuple(sorted((k, v) for k, v in dataclasses.asdict(cfg.learners[kind]).items() if k not in NOT_A_SETTING))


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


def generalisation(dirs: list[Path], figure_dir: Path = DOCS) -> str:
    """The README's table of policies trained over a family, scored on its held-out maps, and the curve of the
    held-out score against the number of training maps (docs/generalisation_curve.png)."""
    runs = _generalisation_runs(dirs)
    if not runs:
        raise SystemExit(f"--generalisation {' '.join(map(str, dirs))}: no run with a generalisation.json (python -m "
                         "uavbs_marl.generalise RUN_DIR)")
    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        groups.setdefault((r["family"], r["label"], r["observation"], r["train_maps"]), []).append(r)
    lines = ["| family | learner | training maps | seeds | env steps | wall time | training maps' mean | held-out mean "
             "| held-out 5th pct. | worst | gap | circling baseline (held-out mean) | goal |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (family, _label, obs, n), rs in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][3] or 1e18)):
        held = [r["entry"]["held_out"] for r in rs]
        mean, p5 = float(np.mean([h["mean"] for h in held])), float(np.mean([h["p5"] for h in held]))
        met = _goal_verdict(family, rs) if not n else ""
        lines.append(
            f"| {family} | {rs[0]['kind']} ({obs}){rs[0]['differs']} | {n or 'unlimited'} | {len(rs)} | {np.mean([r['env_steps'] for r in rs]):,.0f} "
            f"| {np.mean([r['wall_s'] for r in rs]) / 60:.1f} min | {np.mean([r['entry']['train']['mean'] for r in rs]):.3f} "
            f"| {mean:.3f} | {p5:.3f} | {min(h['worst'] for h in held):.3f} "
            f"| {np.mean([r['entry']['gap'] for r in rs]):+.3f} | {rs[0]['baseline']['mean']:.3f} | {met} |")
    figure = generalisation_curve(groups, figure_dir / "generalisation_curve.png")
    worst = "".join(_worst_maps(group, rs, figure_dir) for group, rs in sorted(_headline_groups(runs).items())
                    if group[0] in GOALS)
    return (f"From {_sources(dirs)} (`python -m uavbs_marl.generalise RUN_DIR` on each run, then "
            "`python -m uavbs_marl.docs --generalisation DIR`). Normalised score per map, (policy - random) / (upper "
            "- random) against that map's own exact optimum, flown greedily with expected rates; means over the "
            "seeds. Training maps' mean: on the first 100 maps of the training split; held-out: the family's 100 "
            "held-out maps; gap: the first less the second. Goal (issue 21): the held-out mean (and 5th percentile) "
            "over 3 seeds, and beating the circling baseline there.\n\n" + "\n".join(lines)
            + f"\n\n![held-out score against the number of training maps]({figure.name})\n" + worst)


def _worst_maps(group: tuple, rs: list[dict], figure_dir: Path) -> str:
    """The worst seed's worst held-out maps of a family's headline runs, drawn again from its generalisation.json
    (its flights and the optimum's are kept there) into docs/generalisation_worst_<family>.png."""
    family, label = group
    scored = [r for r in rs if "worst_maps" in r["entry"]]
    if not scored:
        return ""
    r = min(scored, key=lambda r: r["entry"]["held_out"]["mean"])
    path = generalise.draw_worst(figure_dir / f"generalisation_worst_{family}.png",
                                 {"policies": {r["kind"]: r["entry"]}}, load_config(r["dir"] / "config.toml"))
    return (f"\n**{family}, {label}: the worst seed's worst held-out maps** (seed {r['seed']}, held-out mean "
            f"{r['entry']['held_out']['mean']:.3f}; the policy's flights on top, the optimum's below, drawn from "
            f"`{r['dir'].name}/{GENERALISATION}`):\n\n![{family}: the worst held-out maps]({path.name})\n")


def _shipped_setting(family: str, kind: str) -> tuple | None:
    """The setting of `kind` in the shipped configs/<family>.toml (None where there is no such file)."""
    path = ROOT / "configs" / f"{family}.toml"
    return learner_setting(load_config(path), kind) if path.exists() else None


def _headline_groups(runs: list[dict]) -> dict[tuple, list[dict]]:
    """{(family, label): runs} of the runs with unlimited training maps; where some of a family's runs have the
    setting of its shipped config, only those (labelled by the learner alone): the runs the config reproduces."""
    runs = [r for r in runs if not r["train_maps"]]
    shipped_settings = {key: _shipped_setting(*key) for key in {(r["family"], r["kind"]) for r in runs}}
    shipped = [r["setting"] == shipped_settings[(r["family"], r["kind"])] for r in runs]
    families_shipped = {r["family"] for r, ok in zip(runs, shipped) if ok}
    groups: dict[tuple, list[dict]] = {}
    for r, ok in zip(runs, shipped):
        if ok:
            groups.setdefault((r["family"], r["kind"]), []).append(r)
        elif r["family"] not in families_shipped:
            groups.setdefault((r["family"], r["label"]), []).append(r)
    return groups


def generalisation_headline(dirs: list[Path]) -> str:
    """The README's headline: each family's runs with unlimited training maps, held out, against the goal. Where
    some of a family's runs have the setting of its shipped config, only those: the runs the config reproduces
    (docs/generalisation.md tables every setting)."""
    groups = _headline_groups(_generalisation_runs(dirs))
    if not groups:
        raise SystemExit(f"--generalisation {' '.join(map(str, dirs))}: no scored run with unlimited training maps")
    lines = ["| family | learner | seeds | episodes (wall time) | held-out mean | 5th pct. | circling baseline | goal |",
             "|---|---|---|---|---|---|---|---|"]
    for (family, kind), rs in sorted(groups.items()):
        held = [r["entry"]["held_out"] for r in rs]
        target = _goal_verdict(family, rs)
        lines.append(f"| {family} | {kind} | {len(rs)} | {np.mean([r['entry']['episodes'] for r in rs]):,.0f} "
                     f"({np.mean([r['wall_s'] for r in rs]) / 60:.0f} min) | {np.mean([h['mean'] for h in held]):.3f} "
                     f"| {np.mean([h['p5'] for h in held]):.3f} | {rs[0]['baseline']['mean']:.3f} | {target} |")
    return (f"From {_sources(dirs)}; normalised against each held-out map's exact optimum (the "
            "family's 100 held-out maps, flown greedily); each family's runs of its config's setting; the goal: mean "
            "(and 5th percentile), over 3 seeds, beating the baseline. The curve and every run, every setting: "
            "[docs/generalisation.md](docs/generalisation.md).\n\n"
            + "\n".join(lines) + "\n")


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
    return plots.save_figure(fig, path)


def _tune_studies(dirs: list[Path]) -> list[dict]:
    try:
        studies = [report.tune_study(d) for d in dirs]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise SystemExit(f"--tune: {_error_text(err)} (a folder of python -m uavbs_marl.tune, its check run)") from None
    for st in studies:
        if st.get("search") in ("running", "interrupted", "failed") or not st["rows"]:
            raise SystemExit(f"--tune {st['dir']}: its search did not finish ({st.get('search') or 'no trials'}): "
                             "rerun its command to restart it")
    return studies


def _tune_intro(studies: list[dict]) -> str:
    runs = "; ".join(
        f"{st['name']}: {st['trials']} trials x {st['seeds']} seeds of {st['episodes']:,} episodes in "
        + (f"{st['search_wall_s'] / 60:.0f} min" if st.get("search_wall_s") else "a time not recorded")
        + (f", then the check's {st['check_ran']} runs in {st['check_wall_s'] / 60:.0f} min" if st.get("check_ran") else "")
        + f", on {st['workers']} workers" for st in studies)
    commands = "\n".join(st["command"] for st in studies)
    return (f"From {_sources(st['dir'] for st in studies)}, made by\n\n```bash\n{commands}\n```\n\n({runs}; "
            f"{_machine(studies[0])}). "
            "Normalised score (learned - random) / (reference - random); the check runs the config searched around, "
            "as it was (default: the study's base.toml), and with the best setting (tuned), on fresh seeds that the "
            "search never saw. The tuned setting wins if its mean is higher and its worst seed no worse.\n\n")


def tune_result(dirs: list[Path]) -> str:
    """The README's Tune result: the best setting of each search against the config's default on fresh seeds."""
    studies = _tune_studies(dirs)
    return _tune_intro(studies) + report.tune_fresh_table(studies) + "\n"


def tune_detail(dirs: list[Path]) -> str:
    """docs/cluster.md's Tune section: each search, its best setting, and the fresh-seed check."""
    studies = _tune_studies(dirs)
    return (_tune_intro(studies) + "**The searches** (each trial's setting and score: `trials.csv` in its folder)\n\n"
            + report.tune_search_table(studies) + "\n\n**The check on fresh seeds**\n\n"
            + report.tune_fresh_table(studies) + "\n")


def _backend_runs(sweep_dir: Path) -> dict:
    """A sweep folder's last invocation that ran something, and its runs' training time: the per-run overhead is
    what the workers spent beyond training, (workers x wall time - training time) / runs."""
    ran = [t for t in executor.timings(sweep_dir) if t["ran"] > 0 and not t.get("interrupted")]
    if not ran:
        raise SystemExit(f"--scale {sweep_dir}: no finished sweep invocation in its _sweeps.jsonl")
    t = ran[-1]
    train_s = sum(r["summary"]["wall_time_s"] for r in report.collect(sweep_dir))
    return {**t, "dir": sweep_dir, "train_s": train_s, "overhead_s": (t["workers"] * t["wall_s"] - train_s) / t["ran"]}


def scale(measured: list[Path], cost_dirs: list[Path]) -> str:
    """docs/cluster.md's sweep wall time: measured on each backend, and the default sweep's on paper for
    report.SCALE_CORES cores, costed by finished runs of the same configs, learners and episodes."""
    runs = [_backend_runs(d) for d in measured]
    lines = ["| sweep | backend | runs | workers | wall time | training time | overhead per run | machine |",
             "|---|---|---|---|---|---|---|---|"]
    for t in runs:
        lines.append(f"| `python -m uavbs_marl.sweep {' '.join(t['argv'])}` | {t['backend']} | {t['ran']} | "
                     f"{t['workers']} | {t['wall_s'] / 60:.1f} min | {t['train_s'] / 60:.1f} min | "
                     f"{t['overhead_s']:.1f} s | {_machine(t)} |")
    by = {t["backend"]: t for t in runs}
    both = (f"A Ray task costs {by['ray']['overhead_s'] - by['local']['overhead_s']:.1f} s more than a local process "
            "here.\n\n" if {"ray", "local"} <= by.keys() else "")
    sp = plans.load_plan()
    n_uavs = {c: load_config(ROOT / "configs" / f"{c}.toml").scenario.n_uavs for c in sp.configs}
    chains = plans.plan_paper30(3, "default", sp) + [[r] for r in plans.plan(sp.configs, 3, "default", None, sp, n_uavs)]
    cost = report.plan_cost(chains, [report.collect(d) for d in cost_dirs])
    per_run = max(t["overhead_s"] for t in runs)  # the larger backend's: the projection's per-task overhead
    proj = ["| cores | wall time of the default sweep |", "|---|---|"]
    for w in report.SCALE_CORES:
        wall = report.projected_wall_s(cost, per_run, w)
        proj.append(f"| {w} | {wall / 60:.0f} min" + (" (the longest chain)" if wall == cost["chain_s"] else "") + " |")
    missing = (f" {len(cost['missing'])} planned runs have no finished run of the same config, learner and episodes "
               f"to cost them ({', '.join(cost['missing'][:3])}{', ...' if len(cost['missing']) > 3 else ''}); "
               "they count as nothing." if cost["missing"] else "")
    return ("**Measured** (the same plan on each backend, one after the other; training time: the runs' own, from "
            "their summaries; overhead per run: the workers' time beyond training, i.e. start, reference, evaluation, "
            "figures and the idle tail)\n\n" + "\n".join(lines) + "\n\n"
            + both
            + f"**On paper: the default sweep** (`python -m uavbs_marl.sweep`: {cost['runs']} runs). Each run is costed by "
              f"the finished runs of its config, learner and episodes in {_sources(cost_dirs)}: "
              f"{cost['core_s'] / 3600:.1f} core-hours in all, its longest chain {cost['chain_s'] / 60:.0f} min."
            + missing + f" Wall time = max((core-seconds + {cost['runs']} x {per_run:.1f} s of overhead) / cores, the "
              "longest chain). A run is costed by the first folder that has its kind; runs timed with other work on "
              "the machine (the goal sweep's) make it an upper bound.\n\n"
            + "\n".join(proj) + "\n")


GOAL_PICTURES = DOCS / "multi_uav" / "goal"
# The PPO learners' goal study (`sweep --goal --learners mappo ... --out runs/goal_ppo`), run after the other four
# learners' (runs/goal): its own sections and pictures, so that either study's tables are made from its own runs.
GOAL_PPO_PICTURES = DOCS / "multi_uav" / "goal_ppo"


def latest_per_learner(rows_of_dirs: list[list[dict]]) -> list[dict]:
    """The rows of each learner on each config from the last folder that has any: a learner's goal study run again
    (its setting changed), on some configs or all, is given after the archive of the earlier one, which holds
    other learners' and configs' runs too; seeds of two studies are never pooled."""
    def key(r):
        return r["learner"], r["config"]
    last = {key(r): i for i, rows in enumerate(rows_of_dirs) for r in rows}
    return [r for i, rows in enumerate(rows_of_dirs) for r in rows if last[key(r)] == i]


def _goal_rows(goal_dirs: list[Path], flag: str, latest: bool = True) -> list[dict]:
    """The goal runs under every folder (sweep folders, or their archives in results/): one study may have been
    run, and archived, in parts. `latest`: each learner's on each config from the last folder that has it (`latest_per_learner`);
    else all (one learner's studies at several budgets)."""
    per_dir = [[r for r in report.collect(d) if r["variant"] == plans.GOAL] for d in goal_dirs]
    rows = latest_per_learner(per_dir) if latest else [r for rs in per_dir for r in rs]
    if not rows:
        raise SystemExit(f"{flag} {' '.join(map(str, goal_dirs))}: no finished goal runs (made by python -m "
                         "uavbs_marl.sweep --goal)")
    return rows


def _goal_caption() -> str:
    return (f"normalised score (learned - random) / (reference - random), mean (min) over seeds; the goal is "
            f"{report.GOAL_MEAN} mean and {report.GOAL_MIN} min over {report.GOAL_SEEDS} seeds")


def goal_headline(goal_dirs: list[Path], flag: str = "--goal") -> str:
    """The README's goal table: one row per multi-UAV config, each learner's score and who reaches the goal."""
    return (f"From {_sources(goal_dirs)} ({_goal_caption()}):\n\n" + report.goal_rows(_goal_rows(goal_dirs, flag))
            + "\n")


def goal(goal_dirs: list[Path], pictures: Path | None = None, flag: str = "--goal",
         link: str = "multi_uav/goal") -> str:
    """docs/sweep.md's goal section: the goal rows, the full table, the references and the pictures of the
    worst seeds (into `pictures`, GOAL_PICTURES by default; `link`: that folder as docs/sweep.md links it), from
    `sweep --goal` folders (or their archives)."""
    rows = _goal_rows(goal_dirs, flag)
    pictures = GOAL_PICTURES if pictures is None else pictures
    pictures.mkdir(parents=True, exist_ok=True)
    for old in pictures.glob("*_trajectories.png"):  # this folder's pictures are all written here
        old.unlink()
    pics = report.pictures(rows, pictures, plans.GOAL)
    return (f"From {_sources(goal_dirs)} (`python -m uavbs_marl.report DIR` on each).\n\n"
            + "".join(sweep_timing(d) for d in goal_dirs)
            + f"**The goal row of each config** ({_goal_caption()})\n\n" + report.goal_rows(rows) + "\n\n"
            + "**Each learner's goal runs** (wall time: mean ± standard deviation over seeds)\n\n"
            + report.goal_table(rows) + "\n\n**References**\n\n" + report.references(rows) + "\n\n"
            + "Each picture: the reference's flight and each learner's at its worst seed, the one that decides "
              "whether it reaches the goal.\n\n"
            + "\n".join(f"![{p.stem}]({link}/{p.name})" for p in sorted(pics)) + "\n")


def goal_budgets(dirs: list[Path]) -> str:
    """docs/sweep.md's table of one learner's goal studies at several budgets (the table's at 800,000, 1.6 million
    and 3.2 million episodes), from their folders or archives."""
    text = report.budget_table(_goal_rows(dirs, "--budgets", latest=False))
    if not text:
        raise SystemExit(f"--budgets {' '.join(map(str, dirs))}: no learner has goal runs at two budgets or more")
    return (f"From {_sources(dirs)} (`python -m uavbs_marl.report` on them together); {_goal_caption()}, in bold "
            f"where the seeds reach it.\n\n" + text + "\n")


def _machine(timing: dict) -> str:
    m = timing["machine"]
    return f"{m['cpu']}, {m['cores']} cores, {m['date']}"


def sweep_timing(sweep_dir: Path) -> str:
    """How long the sweep's invocations took, from its own log: every invocation that ran a run."""
    ran = [t for t in executor.timings(sweep_dir) if t["ran"] > 0]
    if not ran:
        return ""
    lines = ["**Sweep wall time** (from `_sweeps.jsonl`, written by the sweep)\n",
             "| command | runs | ran | skipped | failed | workers | wall time | machine |", "|---|---|---|---|---|---|---|---|"]
    for t in ran:
        command = t.get("command") or ("python -m uavbs_marl.sweep " + " ".join(t["argv"])).strip()
        lines.append(f"| `{command}` | {t['runs']} | {t['ran']} | {t['skipped']} | "
                     f"{t['failed']} | {t['workers']} | {t['wall_s'] / 60:.1f} min | {_machine(t)} |")
    return "\n".join(lines) + "\n\nAn invocation with skipped runs resumed an earlier one: its time is that of the runs it ran.\n\n"


def references_table() -> str:
    """Every shipped multi-UAV config's reference bracket (`certify`, from the cache where it is there) beside
    the old reference (iterated best response), the random moves (seed 0, 2,000 episodes), and what a
    normalised score of 1 against the old reference is as a certified score."""
    lines = ["From the code: `python -m uavbs_marl.docs --references` (each bracket also by "
             "`python -m uavbs_marl.reference CONFIG`). lower: the value of the best flights found, flown by the "
             "world's rules; upper: a proven upper bound on every flight set the env allows; gap: (upper - lower) "
             "/ upper. Old: the reference until 2026-12-16, the joint DP for N = 2 (exact, as now) and iterated best "
             "response for N >= 3; a score of 1 against it is, certified, (old - random) / (upper - random).\n",
             "| config | N | old reference | lower | upper | gap | lower from | upper from | certified in [s] | "
             "old score 1 is, certified |", "|---|---|---|---|---|---|---|---|---|---|"]
    for path in sorted((ROOT / "configs").glob("*.toml")):
        if path.stem == "sweep":
            continue
        cfg = load_config(path)
        sc, assoc = cfg.scenario, cfg.env.association
        if sc.n_uavs < 2:
            continue
        b = certify(sc, assoc)
        old = b.lower if sc.n_uavs == 2 else best_response(sc, assoc).value  # N = 2 was exact already
        rand = float(rollout(sc, random_policy(0), 2000, 0, assoc, "team", expected=True).mean_sum_rate.mean())
        lines.append(f"| {path.stem} | {sc.n_uavs} | {old:.4f} | {b.lower:.4f} | {b.upper:.4f} | {report.gap_cell(b.to_dict())} "
                     f"| {b.lower_method} | {b.upper_method} | {b.seconds:.1f} | {(old - rand) / (b.upper - rand):.3f} |")
    return "\n".join(lines) + "\n"


def reference_speed(results: Path) -> str:
    """docs/references.md's table from benchmarks/results_reference.json: per config the old reference, the
    bracket certified from scratch and its time, and the gap against the bound's iterations."""
    res = json.loads(results.read_text())
    m = res["machine"]
    lines = [f"From `{results.relative_to(ROOT) if results.is_absolute() and ROOT in results.parents else results}` "
             f"(`python -m benchmarks.bench_reference`), measured on {m['cpu']} ({m['cores']} cores), {m['date']}, "
             "one process. certify: the bracket from scratch (no cache), best response included. Gap after i "
             "iterations: (upper - lower) / upper of the Lagrangian bound run to 400 iterations, with the seconds "
             "it had taken; for N = 2 (exact joint DP) the bound's distance above the known optimum instead.\n",
             "| config | N | old reference (IBR) [s] | lower | upper | gap | certify [s] | iterations | gap after i iterations [s] |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in res["configs"]:
        exact = r["curve"] and r["curve"][0]["above_optimum"] is not None
        key = "above_optimum" if exact else "gap"
        curve = ", ".join(f"{c['iteration']}: {100 * c[key]:.3f} % ({c['seconds']:.1f})" for c in r["curve"])
        lines.append(f"| {r['config']} | {r['n_uavs']} | {r['ibr']:.4f} ({r['ibr_s']:.1f}) | {r['lower']:.4f} | "
                     f"{r['upper']:.4f} | {100 * r['gap']:.4f} % | {r['certify_s']:.1f} | {r['iterations']} | {curve} |")
    return "\n".join(lines) + "\n"


def benchmarks(results: Path) -> str:
    from benchmarks.run import table  # noqa: PLC0415 (the benchmarks package lives beside the package)

    return table(json.loads(results.read_text()))


def _error_text(err: BaseException) -> str:
    if isinstance(err, OSError):
        return f"{err.strerror or err}: {err.filename}" if err.filename else str(err.strerror or err)
    if isinstance(err, KeyError):
        return f"no {err} in it"
    return f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"


def replace_section(text: str, name: str, body: str, page: str = "README") -> str:
    start, end = f"<!-- generated:{name} -->", f"<!-- /generated:{name} -->"
    pattern = re.compile(re.escape(start) + r".*?" + re.escape(end), re.S)
    if not pattern.search(text):
        raise SystemExit(f"{page} has no section {start} ... {end}")
    return pattern.sub(lambda _: f"{start}\n{body}{end}", text)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m uavbs_marl.docs", description=__doc__.split("\n\n")[0])
    p.add_argument("--paper", type=Path, help="run directory of the paper reproduction")
    p.add_argument("--sweep", type=Path, help="folder of the multi-UAV sweep's run directories")
    p.add_argument("--goal", type=Path, nargs="+", metavar="DIR",
                   help="folders of the goal sweep's run directories (sweep --goal), or their archives (results/); "
                        "each learner's runs come from the last folder that has any")
    p.add_argument("--goal-ppo", type=Path, nargs="+", metavar="DIR",
                   help="folders of the PPO learners' goal sweep (runs/goal_ppo, or its archive): docs/sweep.md's "
                        "PPO goal section (the README's goal table takes them with --goal)")
    p.add_argument("--budgets", type=Path, nargs="+", metavar="DIR",
                   help="folders of one learner's goal studies at several budgets (results/goal_tabular_800k "
                        "results/goal_tabular results/goal_tabular_3200k): docs/sweep.md's table of them")
    p.add_argument("--models", type=Path, nargs="+", metavar="DIR",
                   help="folders of goal runs on the model extensions and their orthogonal configs (runs/models runs/goal)")
    p.add_argument("--bench", type=Path, help="benchmarks/results.json")
    p.add_argument("--ecosystem", type=Path, help="folder of the ecosystem study's run directories "
                                                  "(python -m uavbs_marl.integrations.benchmarl study)")
    p.add_argument("--tune", type=Path, nargs="+", metavar="DIR",
                   help="folders of python -m uavbs_marl.tune (search and fresh-seed check): runs/tune/city30_n1 ...")
    p.add_argument("--scale", type=Path, nargs="+", metavar="DIR",
                   help="folders of one sweep plan run on each backend (runs/backends/local runs/backends/ray)")
    p.add_argument("--costs", type=Path, nargs="+", metavar="DIR", default=[Path("runs/goal")],
                   help="with --scale: folders of finished runs that cost the default sweep's, the first that has a "
                        "run's config, learner and episodes costing it (default runs/goal)")
    p.add_argument("--bench-reference", type=Path, metavar="JSON",
                   help="benchmarks/results_reference.json: the references' speed (docs/references.md)")
    p.add_argument("--references", action="store_true",
                   help="the reference brackets of the shipped multi-UAV configs (README), from the code")
    p.add_argument("--generalisation", type=Path, nargs="+", metavar="DIR",
                   help="folders of family runs scored by python -m uavbs_marl.generalise (the README's table, and "
                        "docs/generalisation_curve.png)")
    p.add_argument("--check", action="store_true", help="only check that the code-derived sections are current")
    args = p.parse_args(argv)
    bodies = {"config-reference": config_reference, "cli-reference": cli_reference}
    if not args.check:
        if args.paper:
            bodies["reproduction"] = lambda: reproduction(args.paper)
        if args.references:
            bodies["references"] = references_table
        if args.bench_reference:
            bodies["reference-speed"] = lambda: reference_speed(args.bench_reference)
        if args.sweep:
            bodies["multi-uav"] = lambda: multi_uav(args.sweep)
        if args.ecosystem:
            bodies["ecosystem"] = lambda: ecosystem(args.ecosystem)
        if args.goal:
            bodies["goal-headline"] = lambda: goal_headline(args.goal)
            bodies["goal"] = lambda: goal(args.goal)
        if args.goal_ppo:
            bodies["goal-ppo"] = lambda: goal(args.goal_ppo, GOAL_PPO_PICTURES, "--goal-ppo", "multi_uav/goal_ppo")
        if args.budgets:
            bodies["goal-budgets"] = lambda: goal_budgets(args.budgets)
        if args.models:
            bodies["models"] = lambda: models(args.models)
        if args.tune:
            bodies["tune"] = lambda: tune_result(args.tune)
            bodies["tune-detail"] = lambda: tune_detail(args.tune)
        if args.scale:
            bodies["scale"] = lambda: scale(args.scale, args.costs)
        if args.bench:
            bodies["benchmarks"] = lambda: benchmarks(args.bench)
        if args.generalisation:
            bodies["generalisation"] = lambda: generalisation(args.generalisation)
            bodies["generalisation-headline"] = lambda: generalisation_headline(args.generalisation)
    try:
        made = {name: make() for name, make in bodies.items()}  # every section made before any page is written
    except SystemExit as exc:
        if isinstance(exc.code, str):
            print(f"error: {exc.code.removeprefix('error: ')}", file=sys.stderr)
            return 2
        raise
    except (OSError, ValueError, KeyError, TypeError, ConfigError) as err:  # a torn or foreign file in a source
        print(f"error: a source of the pages cannot be read ({_error_text(err)}); nothing was written", file=sys.stderr)
        return 2
    if not args.check:  # the pictures from the code, once every source has been read
        paper_map()
        street_map()
    stale = []
    pages: dict[Path, str] = {}
    for name, body in made.items():
        path = PAGES[name]
        text = pages.get(path, path.read_text())
        new = replace_section(text, name, body, str(path.relative_to(ROOT)))
        if new != text:
            stale.append(path)
            pages[path] = new
    if not args.check:
        for path, text in pages.items():
            atomic_write(path, text)
        for name in made:
            if PAGES[name] in pages:
                print(f"written: {PAGES[name].relative_to(ROOT)} ({name})")
    if args.check and stale:
        print("stale: " + ", ".join(str(p.relative_to(ROOT)) for p in stale) + ": run python -m uavbs_marl.docs",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
