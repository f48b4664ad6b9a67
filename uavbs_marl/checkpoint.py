"""Checkpoints of learners: Q-tables as .npz, networks as torch files, both carrying the config.

A checkpoint records the resolved experiment config it was trained under, the episode count and the
accumulated wall time. Loading one checks that it is intact and belongs to the run it is loaded into
(same scenario and hyperparameters); otherwise it is refused with a message saying what differs.
Writes go to a temporary file that is renamed into place, so an interruption never leaves half a
checkpoint behind.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "uavbs-marl-checkpoint/1"
FILENAMES = {"tabular": "tabular.npz", "dqn": "dqn.pt"}


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupted, or from another run."""


def checkpoint_path(run_dir: str | Path, kind: str) -> Path:
    return Path(run_dir) / FILENAMES[kind]


def save(run_dir: str | Path, kind: str, state: dict[str, Any], config: dict[str, Any], meta: dict[str, Any]) -> Path:
    """Write learner `kind`'s state with the resolved config and meta (episode, wall_time_s)."""
    path = checkpoint_path(run_dir, kind)
    tmp = path.with_name(path.name + ".tmp")
    header = {"format": FORMAT, "kind": kind, "config": config, **meta}
    if kind == "tabular":
        arrays = {f"state/{k}": np.asarray(v) for k, v in state.items()}
        with tmp.open("wb") as fh:
            np.savez(fh, header=np.array(json.dumps(header)), **arrays)
    else:
        import torch

        torch.save({"header": header, "state": state}, tmp)
    os.replace(tmp, path)
    return path


def load(run_dir: str | Path, kind: str, config: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(state, header) of learner `kind` in run_dir; refuses corrupted or foreign checkpoints."""
    path = checkpoint_path(run_dir, kind)
    if not path.exists():
        raise CheckpointError(f"no {kind} checkpoint at {path}")
    try:
        if kind == "tabular":
            with np.load(path, allow_pickle=False) as data:
                header = json.loads(str(data["header"]))
                state = {k[len("state/"):]: _scalar(data[k]) for k in data.files if k.startswith("state/")}
        else:
            import torch

            # Our own files, holding numpy arrays and RNG states besides tensors: not weights-only.
            blob = torch.load(path, map_location="cpu", weights_only=False)
            header, state = blob["header"], blob["state"]
    except Exception as err:  # a truncated zip, bad JSON, unpickling garbage: almost anything can be raised
        raise CheckpointError(f"{path} is corrupted or not a uavbs-marl checkpoint ({type(err).__name__}: {err})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT or header.get("kind") != kind:
        raise CheckpointError(f"{path} is not a uavbs-marl {kind} checkpoint (header {header!r:.200})")
    for section in ("scenario", "env", kind):
        if header["config"].get(section) != config.get(section):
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
