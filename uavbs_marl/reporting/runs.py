"""Finished run directories read for the tables, and checked before a number of them is published.

`collect(root)` gives one row per finished learner of every run directory under `root` (a sweep's folder, runs/,
or an archive in results/). What it refuses, with the file named in one line (`SourceError`), rather than table
fewer runs:

- a summary.json that cannot be read (torn, not JSON, not a run's summary, a folder in its place), a finished
  learner without its numbers, a number that is not finite, a reference with lower > upper;
- in an archive, a run whose files are not the ones its digest records (`archives.verify`);
- a learned value outside [random - random, upper + ABOVE_UPPER * upper]: above the proven upper bound (no
  flight set the env allows does better), or below 0 (a sum of rates; a policy may do worse than random moves,
  down to serving no one, so the tolerance below random is the whole of it).

A run still training or interrupted (no summary.json, or a learner not finished) is not an error: it is left out.
Every row is scored against the current bracket of its scenario (`rescored`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..config import load_config
from ..experiment import normalised
from ..plans import GOAL
from ..references.bracket import certify
from ..validation import ConfigError
from . import archives

ABOVE_UPPER = 1e-6  # relative: the upper bound is proven, so only the rounding of floats lies above it


class SourceError(ValueError):
    """A source of a table that cannot be trusted; the message names the file and what is wrong, in one line."""


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _summary(run_dir: Path) -> dict:
    path = run_dir / "summary.json"
    try:
        summary = json.loads(path.read_bytes())
    except OSError as err:
        raise SourceError(f"{path}: {err.strerror or err}") from None
    except ValueError as err:  # torn, not JSON, not text
        raise SourceError(f"{path}: not JSON ({str(err).splitlines()[0] if str(err) else type(err).__name__}): "
                          "a damaged or truncated summary") from None
    if not (isinstance(summary, dict) and isinstance(summary.get("learners"), dict)
            and isinstance(summary.get("reference"), dict) and isinstance(summary.get("run"), dict)
            and isinstance(summary["run"].get("variant"), str)
            and all(isinstance(s, dict) for s in summary["learners"].values())):
        raise SourceError(f"{path}: not a run's summary (no run, learners and reference)")
    ref = summary["reference"]
    for key in ("lower", "upper", "random_mean_sum_rate"):
        if (key in ref or key == "random_mean_sum_rate") and not _finite(ref.get(key)):
            raise SourceError(f"{path}: reference.{key} = {ref.get(key, 'missing')!r} is not a finite number")
    if _finite(ref.get("lower")) and _finite(ref.get("upper")) and ref["lower"] > ref["upper"] * (1 + ABOVE_UPPER):
        raise SourceError(f"{path}: its reference has lower {ref['lower']} > upper {ref['upper']}")
    for learner, s in summary["learners"].items():
        if s.get("finished") is not True:
            continue
        for key in ("episodes", "env_steps", "wall_time_s", "mean_sum_rate"):
            if not _finite(s.get(key)) or s[key] < 0:
                raise SourceError(f"{path}: {learner}'s {key} = {s.get(key)!r} is not a number >= 0 (a finished "
                                  "learner's summary lacks its numbers)")
        for key in ("safety_activations", "collisions"):  # the results table's columns
            if key in s and not _finite(s[key]):
                raise SourceError(f"{path}: {learner}'s {key} = {s[key]!r} is not a number")
        if "landed" in s and not isinstance(s["landed"], bool):
            raise SourceError(f"{path}: {learner}'s landed = {s['landed']!r} is not true or false")
    return summary


def _check_flights(path: Path, summary: dict, cfg) -> None:
    """A finished learner's flights, which the pictures draw: the run's N lists of T + 1 cells."""
    N, T = cfg.scenario.n_uavs, cfg.scenario.flight_time
    for learner, s in summary["learners"].items():
        if s.get("finished") is not True or "trajectory" not in s:
            continue
        traj = s["trajectory"]
        try:
            cells = np.asarray([traj[f"uav_{n}"] for n in range(N)], dtype=np.int64)
        except (TypeError, KeyError, ValueError, OverflowError):
            cells = None
        if cells is None or cells.shape != (N, T + 1, 2):
            raise SourceError(f"{path}: {learner}'s trajectory is not {N} lists of {T + 1} cells")


def load_run(run_dir: Path):
    """(summary, config) of a run directory, checked (the module's rules); SourceError names what is wrong."""
    run_dir = Path(run_dir)
    try:
        archives.verify_in_archive(run_dir)
    except archives.ArchiveError as err:
        raise SourceError(str(err)) from None
    summary = _summary(run_dir)
    try:
        cfg = load_config(run_dir / "config.toml")
    except ConfigError as err:  # a torn or foreign config.toml (read_toml names it), or a bad environment variable
        raise SourceError(str(err)) from None
    except OSError as err:
        raise SourceError(f"{run_dir / 'config.toml'}: {err.strerror or err}") from None
    _check_flights(run_dir / "summary.json", summary, cfg)
    return summary, cfg


def modes(cfg, learner: str) -> str:
    return (f"{cfg.env.association}/{cfg.env.reward_sharing}" + ("/obs" if cfg.env.observe_others else "")
            + ("/shared" if getattr(getattr(cfg, learner, None), "share_parameters", False) else ""))


def collect(root: Path) -> list[dict]:
    """Every finished learner of the run directories under root, checked and rescored (the module's rules)."""
    rows = []
    for summary_path in sorted(Path(root).rglob("summary.json")):
        run_dir = summary_path.parent
        summary, cfg = load_run(run_dir)
        variant = summary["run"]["variant"]  # what the run is: summary.json says, not its directory's name
        for learner, s in summary["learners"].items():
            if s.get("finished") is not True:
                continue
            rows.append(rescored({
                "run_dir": run_dir, "config": cfg.run_name(), "n": cfg.scenario.n_uavs, "learner": learner,
                "variant": variant, "modes": modes(cfg, learner),
                "association": cfg.env.association, "links": cfg.scenario.links, "moving": cfg.scenario.moving,
                "seed": cfg.train.seed, "summary": s, "reference": summary["reference"],
                "env_steps": s["env_steps"],
            }, cfg))
    return rows


def check_range(path: Path, learner: str, value: float, random: float, upper: float) -> None:
    """Refuse a learned value no flight set can have: above the proven upper bound, or a negative sum of rates
    (`random` less a tolerance of all of it: a policy may do worse than random moves, down to serving no one)."""
    low, high = random - random - ABOVE_UPPER * abs(upper), upper + ABOVE_UPPER * abs(upper)
    if not low <= value <= high:
        raise SourceError(f"{path}: {learner}'s mean_sum_rate {value:.6g} is outside [{low:.6g}, {high:.6g}] (random "
                          f"{random:.6g}, proven upper bound {upper:.6g}): refused")


def rescored(row: dict, cfg=None) -> dict:
    """The row scored against the current bracket of its scenario (`certify`, cached): a run's learned flights
    do not change when a solver finds better flights or a tighter bound, only their yardstick, so no run is
    trained again for it. The random moves' value is the run's own."""
    s = dict(row["summary"])
    value = s.get("mean_sum_rate")
    if value is None:  # a summary without the learned value (written by hand): there is nothing to rescore
        return row
    cfg = cfg or load_config(row["run_dir"] / "config.toml")
    bracket = certify(cfg.scenario, cfg.env.association)
    ref = {**row["reference"], **bracket.to_dict()}
    rand = ref.get("random_mean_sum_rate")
    if _finite(rand):
        check_range(Path(row["run_dir"]) / "summary.json", row["learner"], value, rand, bracket.upper)
    s.update(reference_lower=bracket.lower, reference_upper=bracket.upper,
             fraction_of_reference=value / bracket.lower if bracket.lower else None,
             normalised_score=normalised(value, bracket.lower, rand), certified_score=normalised(value, bracket.upper, rand))
    return {**row, "summary": s, "reference": ref}


def latest_per_learner(rows_of_dirs: list[list[dict]]) -> list[dict]:
    """The rows of each learner on each config from the last folder that has any: a learner's goal study run again
    (its setting changed), on some configs or all, is given after the archive of the earlier one, which holds
    other learners' and configs' runs too; seeds of two studies are never pooled."""
    def key(r):
        return r["learner"], r["config"]
    last = {key(r): i for i, rows in enumerate(rows_of_dirs) for r in rows}
    return [r for i, rows in enumerate(rows_of_dirs) for r in rows if last[key(r)] == i]


def goal_runs(rows: list[dict]) -> list[dict]:
    return [r for r in rows if r["variant"] == GOAL]
