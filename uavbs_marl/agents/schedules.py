"""Exploration and step-size schedules of the paper (Section V-B), shared by both learners.

* `epsilon(episode, episodes, decay)`: the random-action probability, exponentially decreasing over
  training, ``exp(-decay * episode / episodes)``: 1 at episode 0, ``e^-decay`` at ``episode = episodes``
  (paper: decay lambda_action = 14, so epsilon falls from 1 towards e^-14 = 8.3e-7).
* `step_size(episode, episodes, start, end, decay)`: a quantity decayed exponentially with constant
  `decay` over training from exactly `start` (first episode) to exactly `end` (last episode)
  (paper, Q-net: the gradient step size from 0.005 to 0.00005 with lambda_gradient = 5):

      f = episode / (episodes - 1)            (0 at the first episode, 1 at the last; f = 0 if episodes = 1)
      step_size = end + (start - end) * (exp(-decay f) - exp(-decay)) / (1 - exp(-decay))

  i.e. an exponential ``exp(-decay f)`` rescaled so that its ends are pinned to `start` and `end`
  (a plain ``start * exp(-decay f)`` would not reach `end` for a given decay constant). decay = 0 is
  the limit of the formula, a straight line from `start` to `end`. Episodes past the last keep
  `end` (f is clipped to 1), so extra training never gets a smaller value than planned.

Both take Python numbers or numpy arrays (elementwise) and return a float or an array.
`epsilon_nb` and `step_size_nb` are the same formulas for scalars, compiled with numba, for use
inside compiled training loops (called there with the same float64 arguments they give the same
value as the numpy versions to within an ulp; the loops record the value they used).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def _check(episodes, decay) -> None:
    if not (isinstance(episodes, (int, np.integer)) and not isinstance(episodes, bool)) or episodes < 1:
        raise ValueError(f"episodes = {episodes!r}: must be an integer >= 1 (the length of training)")
    if not np.isfinite(decay) or decay < 0:
        raise ValueError(f"decay = {decay!r}: must be a finite number >= 0")


def _out(value, like):
    return float(value) if np.ndim(like) == 0 else value


def epsilon(episode, episodes, decay):
    """exp(-decay * episode / episodes): the epsilon-greedy random-action probability at `episode`."""
    _check(episodes, decay)
    e = np.asarray(episode, dtype=np.float64)
    return _out(np.exp(-float(decay) * e / float(episodes)), episode)


def step_size(episode, episodes, start, end, decay):
    """Exponential decay with constant `decay` from exactly `start` (episode 0) to exactly `end`
    (episode episodes - 1); see the module docstring for the formula."""
    _check(episodes, decay)
    for name, v in (("start", start), ("end", end)):
        if not np.isfinite(v):
            raise ValueError(f"{name} = {v!r}: must be a finite number")
    e = np.asarray(episode, dtype=np.float64)
    f = np.minimum(e / (episodes - 1), 1.0) if episodes > 1 else np.zeros_like(e)
    d = float(decay)
    if d == 0.0:
        w = 1.0 - f
    else:
        # (exp(-d f) - exp(-d)) / (1 - exp(-d)), written with expm1 so small decays keep their precision
        w = np.exp(-d * f) * np.expm1(-d * (1.0 - f)) / np.expm1(-d)
    return _out(end + (start - end) * w, episode)


@njit(cache=True, inline="always")
def epsilon_nb(episode, episodes, decay):
    """Compiled scalar `epsilon` (no argument checks: the caller validated them)."""
    return math.exp(-decay * episode / episodes)


@njit(cache=True, inline="always")
def step_size_nb(episode, episodes, start, end, decay):
    """Compiled scalar `step_size` (no argument checks: the caller validated them)."""
    f = 0.0
    if episodes > 1:
        f = min(episode / (episodes - 1), 1.0)
    if decay == 0.0:
        w = 1.0 - f
    else:
        w = math.exp(-decay * f) * math.expm1(-decay * (1.0 - f)) / math.expm1(-decay)
    return end + (start - end) * w
