"""What every learner is to the trainer, the evaluator and the sweep: the `Learner` protocol.

A learner is a plain class (no base class to inherit); anything with these members can be trained
through the CLIs once it is registered (`agents.registry.register`):

* `cfg`: its hyperparameters, the dataclass of its TOML table; `cfg.episodes` is the training length;
* `episode`: episodes trained so far;
* `train(n, should_stop=None)`: train the next n episodes (a learner may round n up to a multiple of
  its batch, as long as `episode` says how many it ran) and return one value per episode for each
  name in `METRICS`. A learner that can be stopped inside a chunk asks `should_stop()` and raises
  `TrainingInterrupted` (its state is then discarded and the last checkpoint loaded);
* `policy(world)`: actions [B, N] for the current state of a `World` (greedy: what is evaluated);
* `state_dict()` / `load_state_dict(d)`: everything needed to continue training bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

# The per-episode metrics every learner's train() returns, in the column order of metrics.csv.
METRICS = ("mean_sum_rate", "return", "safety", "bumps", "collisions", "epsilon", "step_size", "loss")


class TrainingInterrupted(Exception):
    """`train`'s should_stop fired inside a chunk: the learner is mid-rollout (memory, networks and
    generators moved on, the episode counter not), so its state must be discarded and the last
    checkpoint loaded instead."""


class Learner(Protocol):
    cfg: Any
    episode: int

    def train(self, n_episodes: int, should_stop: Callable[[], bool] | None = None) -> dict[str, np.ndarray]: ...

    def policy(self, world) -> np.ndarray: ...

    def state_dict(self) -> dict: ...

    def load_state_dict(self, d: dict) -> None: ...
