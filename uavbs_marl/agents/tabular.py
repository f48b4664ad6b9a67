"""Independent tabular Q-learning (paper, Sections IV-A and V-B). TO BE WRITTEN: only the config is here."""

from __future__ import annotations

from dataclasses import dataclass

from ..config import boolean, float_in, int_in, param


@dataclass
class TabularConfig:
    episodes: int = param(800_000, int_in(1, 10**9), "training episodes (paper: 800,000)")
    alpha: float = param(0.3, float_in(0.0, 1.0, lo_open=True), "constant learning rate of update (11)")
    gamma: float = param(0.99, float_in(0.0, 1.0), "discount factor")
    epsilon_decay: float = param(14.0, float_in(0.0, 1000.0), "lambda: epsilon = exp(-lambda * episode / episodes)")
    q_init: float | None = param(None, float_in(-1e9, 1e9), "initial Q-value (default: optimistic, the largest possible return)")
    share_parameters: bool = param(False, boolean(), "one table for all UAVs")
