"""Replay memory: a ring buffer of transitions on the learner's device, kept apart as CleanRL keeps its buffer.

One row per (environment, time step), all UAVs of that step together. The fields and their shapes
are the learner's choice: the independent DQN stores (obs, act, rew, next_obs, done) with one reward
per UAV, the value-decomposition learners one team reward and, for QMIX, the global states.

    memory = ReplayMemory(50_000, {"obs": ((N, D), torch.float32), "done": ((), torch.float32)}, device)
    memory.add(obs=obs_np, done=np.zeros(B))           # B rows; the oldest are overwritten when full
    batch = memory.sample(128, generator)               # dict of [128, ...] tensors

Sampling is uniform with replacement over the rows stored so far, drawn with the caller's torch
generator, so a run (and a resumed run: `state_dict` keeps the rows and the write position) is
reproducible.
"""

from __future__ import annotations

import numpy as np
import torch


class ReplayMemory:
    """`capacity` rows of the named `fields` ({name: (shape of one row, torch dtype)}) on `device`."""

    def __init__(self, capacity: int, fields: dict[str, tuple[tuple[int, ...], torch.dtype]], device: torch.device):
        self.capacity = int(capacity)
        self.device = device
        self.data = {name: torch.zeros((self.capacity, *shape), dtype=dtype, device=device)
                     for name, (shape, dtype) in fields.items()}
        self.ptr = 0  # the next row to write
        self.size = 0  # rows holding a transition

    def __len__(self) -> int:
        return self.size

    def add(self, **rows) -> None:
        """Store B new rows: every field, as arrays (numpy or torch) of shape [B, ...] or scalars
        (broadcast to all B rows, e.g. the `done` flag of a step all environments share)."""
        if rows.keys() != self.data.keys():
            raise ValueError(f"add() needs exactly the fields {sorted(self.data)}, got {sorted(rows)}")
        n = next(len(v) for v in rows.values() if np.ndim(v) > 0)
        idx = (self.ptr + torch.arange(n, device=self.device)) % self.capacity
        for name, value in rows.items():
            buf = self.data[name]
            if np.ndim(value) == 0:
                buf[idx] = float(value) if buf.is_floating_point() else int(value)
            else:
                if isinstance(value, np.ndarray):
                    value = torch.from_numpy(value)
                buf[idx] = value.to(device=self.device, dtype=buf.dtype)
        self.ptr = (self.ptr + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        """`batch_size` rows drawn uniformly with replacement (one randint call on `generator`)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay memory")
        idx = torch.randint(self.size, (batch_size,), device=self.device, generator=generator)
        return {name: buf[idx] for name, buf in self.data.items()}

    def state_dict(self) -> dict:
        """The stored rows (on the CPU) and the write position."""
        d = {name: buf[: self.size].cpu().clone() for name, buf in self.data.items()}
        d.update(ptr=self.ptr, size=self.size)
        return d

    def load_state_dict(self, d: dict) -> None:
        missing = sorted((set(self.data) | {"ptr", "size"}) - set(d))
        if missing:
            raise ValueError(f"replay memory state lacks {', '.join(missing)}")
        n = int(d["size"])
        if not 0 <= n <= self.capacity or not 0 <= int(d["ptr"]) < self.capacity:
            raise ValueError(f"replay memory state of size {n}, position {d['ptr']} "
                             f"does not fit capacity {self.capacity}")
        for name, buf in self.data.items():
            rows = d[name]
            if tuple(rows.shape) != (n, *buf.shape[1:]):
                raise ValueError(f"replay memory field {name!r} has shape {tuple(rows.shape)}, "
                                 f"expected {(n, *buf.shape[1:])}")
            buf[:n] = rows.to(self.device)
        self.ptr, self.size = int(d["ptr"]), n
