"""Independent DQN (Q-net; paper, Sections IV-B and V-B). TO BE WRITTEN: only the config is here."""

from __future__ import annotations

from dataclasses import dataclass

from ..config import boolean, float_in, int_in, param


@dataclass
class DQNConfig:
    episodes: int = param(27_000, int_in(1, 10**9), "training episodes (paper: 27,000)")
    hidden: int = param(100, int_in(1, 4096), "neurons in each of the two hidden layers")
    gamma: float = param(0.99, float_in(0.0, 1.0), "discount factor")
    epsilon_decay: float = param(14.0, float_in(0.0, 1000.0), "lambda of epsilon = exp(-lambda * episode / episodes)")
    lr_start: float = param(0.005, float_in(0.0, 1.0, lo_open=True), "Adam step size at the start")
    lr_end: float = param(0.00005, float_in(0.0, 1.0, lo_open=True), "Adam step size at the end")
    lr_decay: float = param(5.0, float_in(0.0, 1000.0), "lambda of the exponential step-size decay")
    n_envs: int = param(16, int_in(1, 65536), "episodes collected in parallel on the batched world")
    replay_size: int = param(50_000, int_in(1, 10**8), "replay memory (transitions)")
    batch_size: int = param(128, int_in(1, 65536), "minibatch size")
    train_every: int = param(1, int_in(1, 10**6), "batched env steps between gradient steps")
    target_every: int = param(500, int_in(1, 10**8), "gradient steps between target-network copies")
    share_parameters: bool = param(False, boolean(), "one network for all UAVs")
