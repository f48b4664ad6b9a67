"""`results/index.toml`: what each archive in results/ is, and which generated sections read it.

    [[archive]]
    folder = "goal"                      # results/goal (python -m uavbs_marl.archive runs/X results/goal)
    study = "goal"                       # the study it is part of
    learners = ["dqn", "vdn", "qmix"]    # the learners the tables take from it (it holds no other's runs)
    seeds = 3                            # the study's plan: seeds per config and learner
    feeds = ["goal-headline", "goal", "models"]   # the sections that read it ([]: none; shipped policies)
    about = "..."                        # one line: what the runs are

Every archive folder in results/ is listed, and every listed folder is an archive. A section reads its archives in
the order they are listed. `docs` reads this file, so no page and no program names an archive.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from ..validation import ConfigError, read_toml
from .archives import MARKER

INDEX = "index.toml"
KEYS = {"folder", "study", "learners", "seeds", "feeds", "about"}
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*\Z")


@dataclass(frozen=True)
class Archive:
    folder: Path
    study: str
    learners: tuple[str, ...]
    seeds: int
    feeds: tuple[str, ...]
    about: str


def _strings(where: str, key: str, value, allowed=None, empty=False) -> tuple[str, ...]:
    if not (isinstance(value, list) and (value or empty) and all(isinstance(v, str) and v for v in value)):
        raise ConfigError(f"{where}.{key}", value, "a list of names" if empty else "a non-empty list of names")
    if allowed is not None:
        for v in value:
            if v not in allowed:
                raise ConfigError(f"{where}.{key}", v, f"not a section an archive feeds; one of {', '.join(allowed)}")
    if len(set(value)) != len(value):
        raise ConfigError(f"{where}.{key}", value, "names a value twice")
    return tuple(value)


def load(results: Path, sections) -> list[Archive]:
    """The archives of `results/index.toml`, checked: keys, types, the folders (each an archive, every archive
    listed once), and `feeds` among `sections` (the names of the sections that read archives)."""
    results = Path(results)
    path = results / INDEX
    doc = read_toml(path, str(path))
    entries = doc.get("archive")
    if set(doc) != {"archive"} or not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise ConfigError(str(path), sorted(doc), "holds [[archive]] tables and nothing else")
    archives, seen = [], set()
    for i, entry in enumerate(entries):
        where = f"{path}: archive[{i}]"
        if set(entry) != KEYS:
            missing, extra = sorted(KEYS - set(entry)), sorted(set(entry) - KEYS)
            raise ConfigError(where, sorted(entry), f"needs the keys {', '.join(sorted(KEYS))}"
                              + (f" (missing {', '.join(missing)})" if missing else "")
                              + (f" (unknown {', '.join(extra)})" if extra else ""))
        folder = entry["folder"]
        if not (isinstance(folder, str) and NAME.match(folder)):
            raise ConfigError(f"{where}.folder", folder, "the name of a folder in results/, not a path")
        if folder in seen:
            raise ConfigError(f"{where}.folder", folder, "is listed twice")
        seen.add(folder)
        if not (results / folder / MARKER).is_file():
            raise ConfigError(f"{where}.folder", folder, f"is not an archive in {results} (no {MARKER} in it)")
        for key in ("study", "about"):
            if not (isinstance(entry[key], str) and entry[key].strip()):
                raise ConfigError(f"{where}.{key}", entry[key], "a non-empty string")
        seeds = entry["seeds"]
        if not (isinstance(seeds, int) and not isinstance(seeds, bool) and seeds >= 1):
            raise ConfigError(f"{where}.seeds", seeds, "an integer >= 1")
        archives.append(Archive(results / folder, entry["study"], _strings(where, "learners", entry["learners"]),
                                seeds, _strings(where, "feeds", entry["feeds"], tuple(sections), empty=True), entry["about"]))
    unlisted = sorted(p.parent.name for p in results.glob(f"*/{MARKER}") if p.parent.name not in seen)
    if unlisted:
        raise ConfigError(str(path), unlisted, "archives in results/ that it does not list: list each (what it is, "
                                               "what reads it) or remove it (git rm -r)")
    return archives


def sources(archives: list[Archive], section: str) -> list[Archive]:
    """The archives a section reads, in the manifest's order."""
    return [a for a in archives if section in a.feeds]
