"""Keep finished runs' results in the repository, so their tables can be rebuilt on any clone.

`python -m uavbs_marl.archive runs/goal results/goal` copies, from every finished run directory under the source
folder, the small text files the tables are made from: `config.toml`, `summary.json`, `evaluation.json` and
`generalisation.json`, and each sweep folder's `_sweeps.jsonl` (its wall times), with each folder's content
digest, `SHA256SUMS`. The folder tree is kept, so `python -m uavbs_marl.report results/goal` reads the copy as it
reads the runs, and `python -m uavbs_marl.docs` the archives that results/index.toml lists. Checkpoints,
metrics.csv and figures stay behind (megabytes per run): `evaluate`, `generalise` and a resume need them, the
tables do not.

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
- `report` and `docs` check every archived file against its digest and refuse one edited by hand.
  `--write-digests DEST` records the digests of an archive as its files are now (one written before digests).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .. import checkpoint, rundir
from ..reporting.archives import MARKER, RUN_FILES, ArchiveError, archive, plan, record_digests  # noqa: F401
from ..validation import ConfigError


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uavbs archive", description=__doc__.split("\n\n")[0],
                                usage="uavbs archive SRC DEST [--replace] | --write-digests DEST [--replace]",
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("src", type=Path, metavar="SRC", nargs="?", help="folder of run directories (a sweep's --out, runs/...)")
    p.add_argument("dest", type=Path, metavar="DEST", nargs="?",
                   help="the archive folder (results/...): created, or added to")
    p.add_argument("--replace", action="store_true",
                   help="overwrite archived files whose run has other results now (default: refuse, naming them)")
    p.add_argument("--write-digests", type=Path, metavar="DEST",
                   help="record the digests of the archive DEST's files as they are now (no SRC)")
    p.add_argument("--checkpoints", action="store_true",
                   help="ship the learners' checkpoints too (training-only data dropped; each at most 8 MB)")
    return p


def main(argv=None) -> int:
    p = parser()
    args = p.parse_args(argv)
    if args.write_digests is not None:
        if args.src is not None:
            p.error("--write-digests takes no SRC and DEST: it records an archive's digests as they are")
        try:
            written = record_digests(args.write_digests, args.replace)
        except (ConfigError, ArchiveError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        except OSError as err:
            print(f"error: {err.filename or args.write_digests}: {rundir.disk_error_text(err)}", file=sys.stderr)
            return 1
        print(f"{args.write_digests}: {len(written)} digests written")
        return 0
    if args.src is None or args.dest is None:
        p.error("give SRC and DEST (or --write-digests DEST)")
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
