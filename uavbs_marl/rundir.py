"""The run directory as something the project owns: recognised, locked, written atomically.

A run directory is what `python -m uavbs_marl.train` writes. Three rules keep it and everything
around it safe:

1. **Ownership.** The trainer writes the marker `.uavbs-run` (small JSON) before anything else when
   it creates a run directory. `--force` replaces only a directory holding that marker, deletes only
   inside it, and never follows a symbolic link out of it. `""`, `.`, `/`, the home directory, the
   current directory and its parents, files, symbolic links and unmarked non-empty directories are
   refused. (A marked directory without config.toml is a crash leftover: the sweep replaces it.)
2. **One writer.** Whoever writes into a run directory (trainer, resume, --force, evaluate) holds an
   exclusive `fcntl.flock` on `<run>/.lock` for as long as it writes, with its PID in the file. A
   second writer is refused with a message naming that PID. The kernel drops the lock when its
   holder dies, however it dies, so a leftover `.lock` of a killed process never blocks a resume.
3. **No torn files.** Every file is written to `<name>.tmp` beside it, flushed to disk (fsync) and
   renamed into place (`atomic_write`, `atomic_open`); the directory is fsynced after the rename.

It is also the one place that knows what a run directory holds (`run_files`, `resume_files`: the learners'
checkpoint files come from the registry, never from a list here) and what state it is in (`status`, from
`read_summary` and `holder_pid`).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import re
import shutil
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from ._version import __version__
from .validation import ConfigError

MARKER = ".uavbs-run"
LOCK = ".lock"
MARKER_FORMAT = "uavbs-marl-run/1"
CONFIG = "config.toml"
METRICS = "metrics.csv"
SUMMARY = "summary.json"
EVALUATION = "evaluation.json"
GENERALISATION = "generalisation.json"  # `python -m uavbs_marl.generalise RUN_DIR`
FIGURES = ("fig2_trajectory.png", "fig3_learning_curves.png")
# A run directory's status (`status`)
NEW, RUNNING, INTERRUPTED, FINISHED = "new", "running", "interrupted", "finished"


class RunDirError(ConfigError):
    """A run directory cannot be used: not ours, dangerous to replace, or in use."""


class RunDirInUse(RunDirError):
    """Another process holds the run directory's lock; `pid` is its PID (None if it has not written it yet)."""

    def __init__(self, flag: str, path: Path, pid: int | None):
        self.pid = pid
        who = f"process {pid}" if pid is not None else "another process"
        super().__init__(flag, str(path), f"is in use by {who} (it holds {path / LOCK}); wait for it to end "
                                          f"or stop it, then try again")


# --------------------------------------------------------------------------------------------------
# atomic writes


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w") -> Iterator[IO]:
    """A file object writing `path.tmp`; on success it is fsynced and renamed over `path`, on any
    error the temporary file is removed and `path` is left as it was."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_dir(path.parent)


def atomic_write(path: str | Path, data: str | bytes) -> Path:
    """Write `data` (text is UTF-8) to `path` atomically: readers see the old file or the new one."""
    with atomic_open(path, "wb") as fh:
        fh.write(data.encode() if isinstance(data, str) else data)
    return Path(path)


def write_report(path: Path, report: dict) -> bool:
    """A CLI's report as JSON, atomically, then "written: PATH"; a disk error is printed, named, and gives False."""
    try:
        atomic_write(path, json.dumps(report, indent=1))
    except OSError as err:
        print(f"error: writing {path}: {disk_error_text(err)}", file=sys.stderr)
        return False
    print(f"written: {path}")
    return True


def fsync_dir(path: str | Path) -> None:
    """Make a rename in `path` durable (a no-op where directories cannot be opened)."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def disk_error_text(err: OSError) -> str:
    """What an OSError from writing the run means for the user."""
    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        return (f"the disk is full ({err.strerror}: {err.filename or ''}); free space, then continue with --resume "
                f"(every file is written atomically: nothing written before is damaged)")
    return f"{err.strerror or err} ({err.filename or ''})"


# --------------------------------------------------------------------------------------------------
# names


def safe_name(text: str) -> str:
    """A single, harmless path component from a config value: letters, digits, '-', '_' and single
    dots, no leading dot (so never '.', '..' or a hidden name); everything else becomes '_'."""
    name = re.sub(r"\.{2,}", ".", re.sub(r"[^A-Za-z0-9._-]+", "_", str(text))).lstrip(".")
    return name[:100] or "run"


def default_path(scenario_name: str, n_uavs: int, seed: int) -> Path:
    """runs/<scenario>_n<N>_s<seed>, always directly under runs/."""
    return Path("runs") / safe_name(f"{scenario_name}_n{n_uavs}_s{seed}")


# --------------------------------------------------------------------------------------------------
# the lock


class RunLock:
    """An exclusive flock on `<run>/.lock`, held until `release` (or the process ends)."""

    def __init__(self, run_dir: Path, flag: str):
        lock_path = run_dir / LOCK
        if lock_path.exists() and not lock_path.is_symlink() and not _ours_lock(lock_path):
            raise RunDirError(flag, str(run_dir), f"holds a {LOCK} that this project did not write (not a PID): "
                                                  "it is left alone; choose another directory")
        try:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        except OSError as err:
            if err.errno == errno.ELOOP:
                raise RunDirError(flag, str(run_dir), f"{LOCK} is a symbolic link: not a run directory of this project") from None
            raise RunDirError(flag, str(run_dir), f"cannot create its lock file ({disk_error_text(err)})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = _read_pid(fd)
            os.close(fd)
            raise RunDirInUse(flag, run_dir, pid) from None
        # ours now: a PID left in the file by a killed holder is stale and simply replaced
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.fd = fd
        self.path = lock_path

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing drops the flock; the file stays (deleting it would race a newcomer)
            self.fd = None


def _read_pid(fd: int) -> int | None:
    """The PID in a lock file, or None: empty (its holder has just locked it and not written yet) or unreadable."""
    with contextlib.suppress(OSError):
        pid = re.match(rb"\s*(\d+)", os.pread(fd, 32, 0))
        return int(pid.group(1)) if pid else None
    return None


NO_PID = 0  # holder_pid of a holder that has not written its PID yet (0 is never a process of ours)


def holder_pid(run_dir: str | Path) -> int | None:
    """The PID of the process holding `run_dir`'s lock (NO_PID if it has not written it yet), or None if
    nobody holds it. Only asks: the probe's own shared lock goes when its descriptor is closed."""
    path = Path(run_dir) / LOCK
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError:  # no lock file, no directory, or a link: no trainer of ours
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        pid = _read_pid(fd)
        return NO_PID if pid is None else pid
    finally:
        os.close(fd)
    return None


# --------------------------------------------------------------------------------------------------
# what a run directory holds, and its state


# learner kind -> its checkpoint file: filled by checkpoint.register, which every learner's registration calls
# (agents.registry, a plugin's entry point too), so no file of a learner is ever named here
CHECKPOINT_FILES: dict[str, str] = {}


def register_checkpoint_file(kind: str, filename: str) -> None:
    """Learner `kind` writes its checkpoint to `filename` in a run directory (a safe name of its own)."""
    if safe_name(filename) != filename or filename in (CONFIG, METRICS, SUMMARY, EVALUATION, *FIGURES, MARKER, LOCK):
        raise ValueError(f"checkpoint file {filename!r} of {kind!r}: must be a plain file name of its own")
    CHECKPOINT_FILES[kind] = filename


def unregister_checkpoint_file(kind: str) -> None:
    """Learner `kind`'s checkpoint file is no longer one of a run directory's (its learner was unregistered)."""
    CHECKPOINT_FILES.pop(kind, None)


def checkpoint_files() -> tuple[str, ...]:
    """The checkpoint file of every registered learner, in registration order (a plugin's too)."""
    return tuple(CHECKPOINT_FILES.values())


def run_files() -> tuple[str, ...]:
    """Every file the project writes into a run directory, in the order a copy of it is applied: config
    first, then the rows, the checkpoints, the evaluation and the figures; summary.json last (a finished
    summary marks the run done)."""
    return (CONFIG, METRICS, *checkpoint_files(), EVALUATION, *FIGURES, SUMMARY, MARKER)


def resume_files() -> tuple[str, ...]:
    """The files a resume needs: what travels with a run resumed on another machine."""
    return (CONFIG, METRICS, SUMMARY, *checkpoint_files())


def read_summary(run_dir: str | Path) -> tuple[dict | None, str | None]:
    """(summary.json's content, None), or (None, what is wrong with it); (None, None) when there is none."""
    try:
        data = json.loads((Path(run_dir) / SUMMARY).read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None, None
    except (OSError, ValueError, RecursionError) as err:  # a torn write, a directory, not UTF-8 or not JSON
        return None, f"{SUMMARY} is unreadable ({type(err).__name__}: {err})"
    learners = data.get("learners") if isinstance(data, dict) else None
    if not isinstance(learners, dict) or not all(isinstance(v, dict) for v in learners.values()):
        return None, f"{SUMMARY} has no per-learner results"
    return data, None


def status(run_dir: str | Path) -> str:
    """FINISHED (summary.json has every learner finished), RUNNING (a process holds the lock), INTERRUPTED
    (config.toml: a run to resume) or NEW.

    Finished wins over running: a trainer still holds the lock while it draws the figures of a finished run.
    A corrupt summary.json makes the run interrupted: the resume rewrites it from the checkpoint."""
    summary, _ = read_summary(run_dir)
    learners = summary["learners"] if summary else {}
    if learners and all(v.get("finished") is True for v in learners.values()):
        return FINISHED
    if holder_pid(run_dir) is not None:
        return RUNNING
    return INTERRUPTED if (Path(run_dir) / CONFIG).exists() else NEW


# --------------------------------------------------------------------------------------------------
# opening run directories


def is_marked(path: Path) -> bool:
    """Does `path` hold the project's marker (a regular file, not a link, with our format)?"""
    marker = path / MARKER
    if marker.is_symlink() or not marker.is_file():
        return False
    try:
        return json.loads(marker.read_text()).get("format") == MARKER_FORMAT
    except (OSError, ValueError, AttributeError):
        return False


def write_marker(path: Path) -> None:
    """Mark `path` as a run directory of this project (the trainer does it first, in a directory it creates)."""
    atomic_write(path / MARKER, json.dumps({"format": MARKER_FORMAT, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                            "version": __version__}) + "\n")


def _refuse_dangerous(raw: str, flag: str) -> Path:
    """The path the user typed, refused where replacing or writing it could destroy what is not ours."""
    if raw is None or str(raw).strip() == "":
        raise RunDirError(flag, str(raw), "is empty: give the run directory's path")
    path = Path(raw)
    if path.is_symlink():
        raise RunDirError(flag, str(raw), "is a symbolic link: give the directory it points to, if that is what you mean")
    resolved = path.resolve()
    cwd = Path.cwd().resolve()
    if resolved == Path(resolved.anchor):
        raise RunDirError(flag, str(raw), "is the root directory: give a run directory of its own")
    if resolved == Path.home().resolve():
        raise RunDirError(flag, str(raw), "is the home directory: give a run directory of its own")
    if resolved == cwd or resolved in cwd.parents:
        raise RunDirError(flag, str(raw), "is the current directory or one of its parents: give a run directory of its own")
    if path.exists() and not path.is_dir():
        raise RunDirError(flag, str(raw), "is a file, not a directory")
    return path


def _ours_lock(path: Path) -> bool:
    """Is `path` a lock file this project could have left: a regular file, empty or holding one PID?"""
    if path.is_symlink() or not path.is_file():
        return False
    try:
        with path.open("rb") as fh:
            text = fh.read(64)
    except OSError:
        return False
    return re.fullmatch(rb"(\d{1,12}\n?)?", text) is not None


def _entries(path: Path) -> list[Path]:
    """What a directory holds besides what opening it leaves: our lock file (empty or a PID: a user's .lock of
    other content counts) and a marker cut short by a kill."""
    return [p for p in path.iterdir()
            if not ((p.name == LOCK and _ours_lock(p)) or (p.name == MARKER + ".tmp" and not p.is_symlink()))]


class RunDir:
    """A locked run directory. Use as a context manager (or call `close`) to release the lock."""

    def __init__(self, path: Path, lock: RunLock):
        self.path = path
        self.lock = lock
        # leftovers of an atomic write cut short by SIGKILL (metrics.tmp: the name older versions used)
        for tmp in [path / f"{name}.tmp" for name in run_files()] + [path / "metrics.tmp"]:
            if tmp.is_file() and not tmp.is_symlink():
                tmp.unlink()

    def close(self) -> None:
        self.lock.release()

    def __enter__(self) -> RunDir:
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False


def create(raw: str, force: bool, flag: str = "--out") -> RunDir:
    """A new, empty, marked and locked run directory at `raw`. An existing directory must be empty, or
    (with `force`) marked as ours: it is locked first and then cleared."""
    path = _refuse_dangerous(raw, flag)
    if path.is_dir() and _entries(path):
        if not is_marked(path):
            raise RunDirError(flag, str(raw), "is a non-empty directory that is not a uavbs-marl run directory (no "
                                              f"{MARKER} marker): nothing in it is deleted; choose another --out")
        if not force:
            raise RunDirError(flag, str(raw), "already exists and is not empty: pass --resume to continue it or "
                                              "--force to replace it")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RunDirError(flag, str(raw), f"cannot be created ({disk_error_text(err)})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise RunDirError(flag, str(raw), "is not writable")
    lock = RunLock(path, flag)
    try:
        entries = _entries(path)
        if entries:  # checked again under the lock: it may have changed since
            if not (force and is_marked(path)):
                raise RunDirError(flag, str(raw), "changed while it was being opened; try again")
            for p in entries:
                if p.name != MARKER:
                    _remove(p)
        write_marker(path)
    except OSError as err:
        lock.release()
        raise RunDirError(flag, str(raw), f"cannot be written ({disk_error_text(err)})") from None
    except BaseException:
        lock.release()
        raise
    return RunDir(path, lock)


def _remove(p: Path) -> None:
    """Delete one entry of a marked run directory; links are removed, never followed."""
    if p.is_symlink() or not p.is_dir():
        p.unlink()
    else:
        shutil.rmtree(p)  # does not follow symbolic links inside (it uses the fd-based walk on Linux)


def open_existing(raw: str, flag: str, writer: str = "train") -> RunDir:
    """Lock an existing run directory (for --resume or evaluate). It must hold config.toml, and for a trainer
    (which writes into it) the marker of a directory this project made."""
    if raw is None or str(raw).strip() == "":
        raise RunDirError(flag, str(raw), "is empty: give the run directory's path")
    path = Path(raw)
    if not path.is_dir() or not (path / "config.toml").is_file():
        raise RunDirError(flag, str(raw), "must be a run directory holding config.toml")
    if writer == "train" and not is_marked(path):
        raise RunDirError(flag, str(raw), f"holds config.toml but is not a uavbs-marl run directory (no {MARKER} "
                                          "marker)")
    lock = RunLock(path, flag)
    try:
        return RunDir(path, lock)
    except OSError as err:
        lock.release()
        raise RunDirError(flag, str(raw), f"cannot be written ({disk_error_text(err)})") from None
