"""Keep finished runs' results in the repository, so their tables can be rebuilt on any clone.

`python -m uavbs_marl.archive runs/goal_ppo results/goal_ppo` copies, from every finished run directory under
the source folder, the small text files the tables are made from: `config.toml`, `summary.json`,
`evaluation.json` and `generalisation.json`, and each sweep folder's `_sweeps.jsonl` (its wall times). The
folder tree is kept, so `python -m uavbs_marl.report results/goal_ppo` and `python -m uavbs_marl.docs --goal-ppo
results/goal_ppo` read the copy as they read the runs (the pictures of flights are drawn from summary.json).
Checkpoints, metrics.csv and figures stay behind (megabytes per run): `evaluate`, `generalise` and a resume need
them, the tables do not.

`--checkpoints` ships the policies too: each finished run's learner checkpoints, verified, with what only training
needs dropped (an imitation learner's aggregate of labelled steps: hundreds of MB), so that `evaluate` and
`generalise POLICY --on MAP.toml` fly them from the archive; such a checkpoint no longer resumes. One larger than
8 MB after that is refused, named, and nothing is written.

Why: `runs/` is not committed, and a fresh machine starts without it, so a table whose runs are gone could only
be kept by hand or dropped. An archive grows: running it again after more runs adds their files.

The rules:

- Only finished runs are copied (summary.json says every learner finished); one still training or interrupted
  is named and left out.
- A file already archived with the same bytes is left alone. One with other bytes (the run was trained again)
  is refused, named, unless `--replace`; nothing is written then.
- The destination is the project's: a folder it creates holds the marker `.uavbs-archive`, and a non-empty folder
  without it is refused. Each file is written atomically.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .. import checkpoint, executor, rundir
from ..agents import registry
from ..config import load_config
from ..validation import ConfigError

MARKER = ".uavbs-archive"
RUN_FILES = (rundir.CONFIG, rundir.SUMMARY, rundir.EVALUATION, rundir.GENERALISATION)
FOLDER_FILES = (executor.SWEEP_LOG,)


MAX_CHECKPOINT_BYTES = 8 << 20  # a shipped policy: a map encoder and a small MLP are well under this


def policy_checkpoint(run: Path, kind: str) -> bytes:
    """Run `run`'s verified `kind` checkpoint as shipped: the aggregate of an imitation learner emptied (its rows
    are training data, not the policy)."""
    state, header = checkpoint.load(run, kind, load_config(run / rundir.CONFIG).to_dict())
    agg = state.get("aggregate")
    if isinstance(agg, dict) and "count" in agg:
        state = {**state, "aggregate": {**agg, "count": 0, "head": 0,
                                        **{k: v[:0].clone() for k, v in agg.items() if hasattr(v, "shape")}}}  # a view would keep its storage
    return checkpoint.frame(checkpoint.FORMATS[kind].encode(header, state), kind)


def _checkpoint_files(src: Path, dest: Path) -> list[tuple[Path, bytes]]:
    """(destination, bytes) of every finished run's shipped checkpoints (`--checkpoints`); refuses one too large."""
    out = []
    for run in _finished_runs(src)[0]:
        for kind in registry.LEARNERS:
            path = checkpoint.checkpoint_path(run, kind)
            if path.is_file():
                data = policy_checkpoint(run, kind)
                if len(data) > MAX_CHECKPOINT_BYTES:
                    raise ConfigError("--checkpoints", str(path), f"is {len(data) / 2**20:.1f} MB shipped, over the "
                                                                  f"{MAX_CHECKPOINT_BYTES >> 20} MB an archive takes")
                out.append((dest / run.relative_to(src) / path.name, data))
    return out


def _finished_runs(src: Path) -> tuple[list[Path], list[Path]]:
    """(finished, unfinished) run directories under `src`: those holding a summary.json or a config.toml."""
    runs = sorted({p.parent for name in (rundir.SUMMARY, rundir.CONFIG) for p in src.rglob(name)})
    finished = [r for r in runs if rundir.status(r) == rundir.FINISHED]
    return finished, [r for r in runs if r not in finished]


def plan(src: Path, dest: Path) -> tuple[list[tuple[Path, Path]], list[Path]]:
    """The (source, destination) files `archive` would copy, and the run directories it leaves out."""
    finished, unfinished = _finished_runs(src)
    pairs = [(run / name, dest / run.relative_to(src) / name) for run in finished for name in RUN_FILES
             if (run / name).is_file()]
    pairs += [(p, dest / p.relative_to(src)) for name in FOLDER_FILES for p in sorted(src.rglob(name))]
    return pairs, unfinished


def _check_destination(dest: Path) -> None:
    if dest.is_symlink() or (dest.exists() and not dest.is_dir()):
        raise ConfigError("DEST", str(dest), "is not a folder")
    if dest.is_dir() and any(dest.iterdir()) and not (dest / MARKER).is_file():
        raise ConfigError("DEST", str(dest), f"is a non-empty folder this project did not write (no {MARKER} in "
                                             "it); give a new folder or an archive")


def archive(src: Path, dest: Path, replace: bool = False, checkpoints: bool = False) -> dict:
    """Copy the finished runs' result files from `src` into `dest` (the module's rules); returns what it did:
    {"copied": [...], "same": [...], "left_out": [...]} (destination files, and unfinished run directories)."""
    src, dest = Path(src), Path(dest)
    if not src.is_dir():
        raise ConfigError("SRC", str(src), "is not a folder of run directories")
    _check_destination(dest)
    if dest.resolve() == src.resolve() or src.resolve() in dest.resolve().parents:
        raise ConfigError("DEST", str(dest), f"lies inside SRC ({src}); give a folder outside it")
    pairs, unfinished = plan(src, dest)
    if not pairs:
        raise ConfigError("SRC", str(src), "holds no finished run (a run directory whose summary.json says every "
                                           "learner finished)")
    new, same, differ = [], [], []
    files = [(d, s.read_bytes()) for s, d in pairs] + (_checkpoint_files(src, dest) if checkpoints else [])
    for d, data in files:
        if not d.exists():
            new.append((d, data))
        elif d.read_bytes() == data:
            same.append(d)
        else:
            differ.append((d, data))
    if differ and not replace:
        names = ", ".join(str(d) for d, _ in differ[:5]) + (f" and {len(differ) - 5} more" if len(differ) > 5 else "")
        raise ConfigError("DEST", str(dest), f"already holds other versions of {names} (the runs were trained again?); "
                                             "pass --replace to keep the new ones")
    dest.mkdir(parents=True, exist_ok=True)
    if not (dest / MARKER).is_file():
        rundir.atomic_write(dest / MARKER, json.dumps({"format": "uavbs-marl-archive/1", "source": str(src)}) + "\n")
    for d, data in new + differ:
        d.parent.mkdir(parents=True, exist_ok=True)
        rundir.atomic_write(d, data)
    return {"copied": [d for d, _ in new + differ], "same": same, "left_out": unfinished}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m uavbs_marl.archive", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("src", type=Path, metavar="SRC", help="folder of run directories (a sweep's --out, runs/...)")
    p.add_argument("dest", type=Path, metavar="DEST", help="the archive folder (results/...): created, or added to")
    p.add_argument("--replace", action="store_true",
                   help="overwrite archived files whose run has other results now (default: refuse, naming them)")
    p.add_argument("--checkpoints", action="store_true",
                   help="ship the learners' checkpoints too (training-only data dropped; each at most 8 MB)")
    args = p.parse_args(argv)
    try:
        done = archive(args.src, args.dest, args.replace, args.checkpoints)
    except (ConfigError, checkpoint.CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"error: {err.filename or args.dest}: {rundir.disk_error_text(err)}", file=sys.stderr)
        return 1
    for run in done["left_out"]:
        print(f"left out {run}: {rundir.status(run)}, not finished", file=sys.stderr)
    print(f"{args.dest}: {len(done['copied'])} files written, {len(done['same'])} already there")
    return 0


if __name__ == "__main__":
    sys.exit(main())
