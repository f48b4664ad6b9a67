"""Checkpoints of learners: Q-tables as .npz, networks as torch files, both carrying the config.

A checkpoint records the resolved experiment config it was trained under, the episode count and the
accumulated wall time. Every checkpoint file, whatever its payload format, is

    UAVBS-CHECKPOINT/2 sha256=<hex digest of the payload> size=<payload bytes> format=<name>\n
    <payload: an .npz archive or a torch.save file>

and loading verifies the digest and size before it parses anything, so a flipped or missing byte
anywhere in the file is refused (torch does not check its own CRCs, and a zip's CRC leaves its
headers unchecked). It also checks that the checkpoint belongs to the run it is loaded into (same
scenario and hyperparameters). Writes go to a temporary file that is fsynced and renamed into place
(`rundir.atomic_write`), so an interruption never leaves half a checkpoint behind.

Payload formats are registered per learner kind (`register`): a file name, an encoder of
(header, state) to bytes and a decoder back. The checksum framing is the same for all.
"""

from __future__ import annotations

import hashlib
import io
import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .rundir import atomic_write, register_checkpoint_file, unregister_checkpoint_file
from .validation import absent_values

FORMAT = "uavbs-marl-checkpoint/1"  # the header inside the payload (kind, config, episode, ...)
MAGIC = b"UAVBS-CHECKPOINT/2"
_FRAME = re.compile(rb"UAVBS-CHECKPOINT/2 sha256=([0-9a-f]{64}) size=([0-9]{1,15}) format=([a-z0-9_.-]{1,32})\n")
RECOVER = ("restore the file from a copy, or start the run over with --out DIR --force (the run's other files "
           "are left as they are)")


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupted, or from another run."""


@dataclass(frozen=True)
class Format:
    filename: str
    encode: Callable[[dict, dict], bytes]  # (header, state) -> payload
    decode: Callable[[bytes], tuple[dict, dict]]  # payload -> (header, state)


FORMATS: dict[str, Format] = {}


def register(kind: str, filename: str, encode: Callable[[dict, dict], bytes],
             decode: Callable[[bytes], tuple[dict, dict]]) -> None:
    """Add (or replace) learner `kind`'s checkpoint format; its file becomes one of the run directory's."""
    register_checkpoint_file(kind, filename)
    FORMATS[kind] = Format(filename, encode, decode)


def unregister(kind: str) -> None:
    """Remove learner `kind`'s checkpoint format and its run-directory file (the inverse of `register`)."""
    FORMATS.pop(kind, None)
    SECTION_DEFAULTS.pop(kind, None)
    unregister_checkpoint_file(kind)


# What a missing key of a config table meant (`register_defaults`): a checkpoint written before a key existed
# was trained with the value of runs before it (its default, or its `param(before=...)`), so a missing key compares
# as that value (a new option does not orphan old runs, and a changed default does not pass for the old one).
SECTION_DEFAULTS: dict[str, dict[str, Any]] = {}


def register_defaults(section: str, config_class) -> None:
    """Record what a missing key of table `section` (fields of `config_class`) meant: `validation.absent_values`."""
    SECTION_DEFAULTS[section] = absent_values(config_class)


def with_absent_values(section: str, table: Any) -> Any:
    """Table `section` with each key it lacks set to what it meant when written (`register_defaults`)."""
    return {**SECTION_DEFAULTS.get(section, {}), **table} if isinstance(table, dict) else table


# Tables compared other than by equality (`register_comparer`): the scenario's (envs.scenario registers it). A key
# one side has and the other lacks was added after the older side was written, which ran with the key's default: a
# new scenario option (channel, hover, ...) at its default leaves every checkpoint written before it loadable. Used
# both for a checkpoint's config tables (`load`) and for the learners' signatures (`signature_diff`).
COMPARERS: dict[str, Callable[[Any, Any], bool]] = {}


def register_comparer(name: str, same: Callable[[Any, Any], bool]) -> None:
    """Compare config table (and signature entry) `name` of two versions with `same(a, b)` instead of ==."""
    COMPARERS[name] = same


def fill_absent(x: Any, other: Any, defaults: dict[str, Any]) -> Any:
    """x with each key that `other` has and x lacks set to its default (x itself where either is no table)."""
    if not (isinstance(x, dict) and isinstance(other, dict)):
        return x
    return {**{k: defaults[k] for k in other if k not in x and k in defaults}, **x}


def _same(name: str, a: Any, b: Any) -> bool:
    return COMPARERS[name](a, b) if name in COMPARERS else a == b


def _same_table(section: str, a: Any, b: Any) -> bool:
    """Whether two versions of config table `section` are one configuration (`register_defaults`, `COMPARERS`)."""
    return _same(section, with_absent_values(section, a), with_absent_values(section, b))


def signature_diff(mine: dict, theirs: dict) -> list[str]:
    """The keys in which two learner signatures (a learner's and its checkpoint's) differ, sorted; an entry with a
    comparer (the scenario, the family) compared by it."""
    return sorted(k for k in set(mine) | set(theirs) if not _same(k, theirs.get(k), mine.get(k)))


def checkpoint_path(run_dir: str | Path, kind: str) -> Path:
    return Path(run_dir) / FORMATS[kind].filename


# --------------------------------------------------------------------------------------------------
# the checksum frame, common to every format


def frame(payload: bytes, fmt: str) -> bytes:
    digest = hashlib.sha256(payload).hexdigest()
    return MAGIC + f" sha256={digest} size={len(payload)} format={fmt}\n".encode() + payload


def unframe(data: bytes, path: Path, fmt: str) -> bytes:
    """The verified payload of a file framed for format `fmt`; CheckpointError naming `path` if anything is off."""
    m = _FRAME.match(data[:200])
    if m is None:
        if data[:2] == b"PK":  # a bare zip: written before checksums existed
            raise CheckpointError(f"{path} has no checksum (written by an older uavbs-marl) and cannot be verified; "
                                  f"retrain: start the run over with --out DIR --force")
        raise CheckpointError(f"{path} is corrupted or not a uavbs-marl checkpoint (its checksum header is damaged "
                              f"or missing); {RECOVER}")
    if m.group(3).decode() != fmt:
        raise CheckpointError(f"{path} holds a {m.group(3).decode()!r} checkpoint where a {fmt!r} one belongs; {RECOVER}")
    payload = data[m.end():]
    if len(payload) != int(m.group(2)):
        raise CheckpointError(f"{path} is corrupted: {len(payload)} bytes of payload where {int(m.group(2))} were "
                              f"written (truncated or appended to); {RECOVER}")
    if hashlib.sha256(payload).hexdigest() != m.group(1).decode():
        raise CheckpointError(f"{path} is corrupted: its sha256 checksum does not match its contents; {RECOVER}")
    return payload


# --------------------------------------------------------------------------------------------------
# payload formats


def npz_encode(header: dict, state: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, header=np.array(json.dumps(header)), **{f"state/{k}": np.asarray(v) for k, v in state.items()})
    return buf.getvalue()


def npz_decode(payload: bytes) -> tuple[dict, dict]:
    with np.load(io.BytesIO(payload), allow_pickle=False) as data:
        header = json.loads(str(data["header"]))
        state = {k[len("state/"):]: _scalar(data[k]) for k in data.files if k.startswith("state/")}
    return header, state


def torch_encode(header: dict, state: dict) -> bytes:
    import torch  # only a torch learner's checkpoint needs torch: reading a table's stays free of it

    buf = io.BytesIO()
    torch.save({"header": header, "state": state}, buf)
    return buf.getvalue()


def torch_decode(payload: bytes) -> tuple[dict, dict]:
    import torch  # as in torch_encode

    # Our own, checksum-verified files, holding numpy arrays and RNG states besides tensors: not weights-only.
    blob = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=False)
    return blob["header"], blob["state"]


# The learners' formats are registered by `agents.registry` (each learner's file is named after it).


# --------------------------------------------------------------------------------------------------
# save and load


def save(run_dir: str | Path, kind: str, state: dict[str, Any], config: dict[str, Any], meta: dict[str, Any]) -> Path:
    """Write learner `kind`'s state with the resolved config and meta (episode, wall_time_s)."""
    fmt = FORMATS[kind]
    header = {"format": FORMAT, "kind": kind, "config": config, **meta}
    return atomic_write(checkpoint_path(run_dir, kind), frame(fmt.encode(header, state), kind))


def load(run_dir: str | Path, kind: str, config: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(state, header) of learner `kind` in run_dir; refuses corrupted or foreign checkpoints."""
    path = checkpoint_path(run_dir, kind)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"no {kind} checkpoint at {path}") from None
    except OSError as err:
        raise CheckpointError(f"{path} cannot be read ({err.strerror})") from None
    payload = unframe(data, path, kind)
    try:
        header, state = FORMATS[kind].decode(payload)
    except Exception as err:  # intact bytes but not what this kind writes: almost anything can be raised
        raise CheckpointError(f"{path} is corrupted or not a uavbs-marl checkpoint ({type(err).__name__}: {err})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT or header.get("kind") != kind:
        raise CheckpointError(f"{path} is not a uavbs-marl {kind} checkpoint (header {header!r:.200})")
    for section in ("scenario", "env", kind):
        if not _same_table(section, header["config"].get(section), config.get(section)):
            raise CheckpointError(
                f"{path} was trained with another [{section}] configuration than this run's config.toml: "
                f"{_diff(header['config'].get(section), config.get(section))}")
    return state, header


def _scalar(arr: np.ndarray):
    return arr.item() if arr.ndim == 0 else arr


def _diff(a: Any, b: Any) -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        keys = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        return "; ".join(f"{k}: checkpoint {a.get(k)!r:.80} vs run {b.get(k)!r:.80}" for k in keys)
    return f"checkpoint {a!r:.80} vs run {b!r:.80}"
