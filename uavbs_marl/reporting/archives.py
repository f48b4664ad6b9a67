"""What `results/` holds: archives of finished runs (`python -m uavbs_marl.archive`), each run with its digest.

An archive is a folder holding the marker `.uavbs-archive` and, in the tree of the runs it was copied from, the
small text files the tables read (`RUN_FILES` of each finished run, `FOLDER_FILES` of each sweep folder). Every
folder with archived files also holds `SHA256SUMS`, the SHA-256 of each (the format of `sha256sum`, so
`sha256sum -c SHA256SUMS` checks it by hand too). `verify` is what `report` and `docs` call on every folder they
read inside an archive: a file whose bytes are not the recorded ones (edited by hand), one not recorded (added by
hand), a recorded one gone, or no digest at all is refused with the file named. The digest finds what was changed
by mistake or by a careless hand; it is no signature (whoever edits a file can write its digest again).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from .. import checkpoint, executor, rundir
from ..agents import registry
from ..config import load_config
from ..validation import ConfigError

MARKER = ".uavbs-archive"
MARKER_FORMAT = "uavbs-marl-archive/1"
DIGESTS = "SHA256SUMS"
RUN_FILES = (rundir.CONFIG, rundir.SUMMARY, rundir.EVALUATION, rundir.GENERALISATION)
FOLDER_FILES = (executor.SWEEP_LOG,)
ARCHIVED = RUN_FILES + FOLDER_FILES


class ArchiveError(ValueError):
    """An archived file that does not match its digest, or an archive that cannot be read: the message names it."""


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def archive_root(path: Path) -> Path | None:
    """The archive `path` lies in (the nearest folder above or at it holding the marker), None outside one."""
    path = Path(path).absolute()
    for folder in (path, *path.parents):
        if (folder / MARKER).is_file():
            return folder
    return None


def digest_text(files: dict[str, bytes]) -> str:
    return "".join(f"{sha256(data)}  {name}\n" for name, data in sorted(files.items()))


def read_digests(folder: Path) -> dict[str, str]:
    """{file name: hex digest} of a folder's SHA256SUMS; ArchiveError where it is missing or not one."""
    path = Path(folder) / DIGESTS
    try:
        text = path.read_bytes().decode()
    except FileNotFoundError:
        raise ArchiveError(f"{path}: missing; this archived folder has no digest (write one with python -m "
                           f"uavbs_marl.archive --write-digests {archive_root(folder) or folder})") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ArchiveError(f"{path}: unreadable ({getattr(err, 'strerror', None) or err})") from None
    digests = {}
    for line in text.splitlines():
        hexdigest, sep, name = line.partition("  ")
        if not sep or len(hexdigest) != 64 or name not in ARCHIVED or name in digests:
            raise ArchiveError(f"{path}: not a digest file of this project (line {line[:60]!r})")
        digests[name] = hexdigest
    return digests


def verify(folder: Path) -> None:
    """Refuse (ArchiveError, naming the file) an archived folder whose files are not the ones its digest records."""
    folder = Path(folder)
    digests = read_digests(folder)
    for name in ARCHIVED:
        path = folder / name
        if name not in digests:
            if path.exists():
                raise ArchiveError(f"{path}: not in the archive's digest ({folder / DIGESTS}): added by hand? "
                                   "archive the run again")
            continue
        try:
            data = path.read_bytes()
        except OSError as err:
            raise ArchiveError(f"{path}: {err.strerror or err}, but the archive's digest records it") from None
        if sha256(data) != digests[name]:
            raise ArchiveError(f"{path}: its bytes differ from the archive's digest ({folder / DIGESTS}): edited "
                               "by hand? restore it (git checkout) or archive the run again")


def verify_in_archive(folder: Path) -> None:
    """`verify` where `folder` lies in an archive; nothing for a run directory of runs/ (no digest is written
    there: the trainer's files are checked by reading them)."""
    if archive_root(folder) is not None:
        verify(folder)


def write_digests(folder: Path, files: dict[str, bytes]) -> None:
    rundir.atomic_write(Path(folder) / DIGESTS, digest_text(files))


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


def check_destination(dest: Path) -> None:
    if dest.is_symlink() or (dest.exists() and not dest.is_dir()):
        raise ConfigError("DEST", str(dest), "is not a folder")
    if dest.is_dir() and any(dest.iterdir()) and not (dest / MARKER).is_file():
        raise ConfigError("DEST", str(dest), f"is a non-empty folder this project did not write (no {MARKER} in "
                                             "it); give a new folder or an archive")


MAX_CHECKPOINT_BYTES = 8 << 20  # a shipped policy: a map encoder and a small MLP are well under this


def policy_checkpoint(run: Path, kind: str) -> bytes:
    """Run `run`'s verified `kind` checkpoint as shipped: the aggregate of an imitation learner emptied (its rows
    are training data, not the policy)."""
    state, header = checkpoint.load(run, kind, load_config(run / rundir.CONFIG).to_dict())
    agg = state.get("aggregate")
    if isinstance(agg, dict) and "count" in agg:
        state = {**state, "aggregate": {**agg, "count": 0, "head": 0,  # a view would keep its storage: clone
                                        **{k: v[:0].clone() for k, v in agg.items() if hasattr(v, "shape")}}}
    return checkpoint.frame(checkpoint.FORMATS[kind].encode(header, state), kind)


def checkpoint_files(src: Path, dest: Path) -> list[tuple[Path, bytes]]:
    """(destination, bytes) of every finished run's shipped checkpoints (`--checkpoints`); refuses one too large.
    A checkpoint carries its own checksum (`checkpoint.load` verifies it), so the folder's digest leaves it out."""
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


def archive(src: Path, dest: Path, replace: bool = False, checkpoints: bool = False) -> dict:
    """Copy the finished runs' result files from `src` into `dest`, with each folder's digest (the rules of
    `python -m uavbs_marl.archive`); returns what it did: {"copied": [...], "same": [...], "left_out": [...]}
    (destination files, and unfinished run directories)."""
    src, dest = Path(src), Path(dest)
    if not src.is_dir():
        raise ConfigError("SRC", str(src), "is not a folder of run directories")
    check_destination(dest)
    if dest.resolve() == src.resolve() or src.resolve() in dest.resolve().parents:
        raise ConfigError("DEST", str(dest), f"lies inside SRC ({src}); give a folder outside it")
    pairs, unfinished = plan(src, dest)
    if not pairs:
        raise ConfigError("SRC", str(src), "holds no finished run (a run directory whose summary.json says every "
                                           "learner finished)")
    new, same, differ = [], [], []
    by_folder: dict[Path, dict[str, bytes]] = {}
    files = [(d, s.read_bytes()) for s, d in pairs]
    for d, data in files:
        by_folder.setdefault(d.parent, {})[d.name] = data
    for d, data in files + (checkpoint_files(src, dest) if checkpoints else []):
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
        rundir.atomic_write(dest / MARKER, json.dumps({"format": MARKER_FORMAT, "source": str(src)}) + "\n")
    for d, data in new + differ:
        d.parent.mkdir(parents=True, exist_ok=True)
        rundir.atomic_write(d, data)
    for folder, files in by_folder.items():  # each folder's digest: of the files just copied or found equal
        write_digests(folder, files)
    return {"copied": [d for d, _ in new + differ], "same": same, "left_out": unfinished}


def archived_folders(root: Path) -> list[Path]:
    """Every folder of an archive that holds archived files."""
    return sorted({p.parent for name in ARCHIVED for p in Path(root).rglob(name)})


def record_digests(root: Path, replace: bool = False) -> list[Path]:
    """Write the digest of every folder of the archive `root` as its files are now (an archive written before
    digests existed); returns the digest files written. A folder whose digest exists and differs is refused
    (ArchiveError) unless `replace`: its files were changed since."""
    root = Path(root)
    if not (root / MARKER).is_file():
        raise ConfigError("--write-digests", str(root), f"is not an archive of this project (no {MARKER} in it)")
    written = []
    for folder in archived_folders(root):
        files = {name: (folder / name).read_bytes() for name in ARCHIVED if (folder / name).is_file()}
        text = digest_text(files)
        path = folder / DIGESTS
        if path.is_file():
            if path.read_text() == text:
                continue
            if not replace:
                raise ArchiveError(f"{path}: its files changed since their digest was written; check them (git diff) "
                                   "and pass --replace to record them as they are")
        write_digests(folder, files)
        written.append(path)
    return written
