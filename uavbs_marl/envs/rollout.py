"""Fly a policy through the world and measure it: the one evaluation loop for every learner and baseline.

A policy is any callable ``policy(world) -> actions`` returning an int array [B, N] of moves for the
current state of the `World` (integer cells in ``world.state.pos``, time in ``world.state.t``,
normalised observations from ``world.observations()``).

With ``expected=True`` the world uses the expected rate of every link instead of a fading draw, so
the mean sum rate of a deterministic policy is exactly its *expected* mean sum rate (the figure of
merit of the paper and of `summary.json`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .world import World, flight_actions

Policy = Callable[[World], np.ndarray]


@dataclass
class Rollout:
    mean_sum_rate: np.ndarray  # [B] mean over the T steps of the sum of all served links' rates
    returns: np.ndarray  # [B, N] undiscounted sum of each UAV's rewards
    safety: np.ndarray  # [B, N] safety-controller activations
    bumps: np.ndarray  # [B, N] boundary hits
    collisions: np.ndarray  # [B, N] steps in collision
    landed: np.ndarray  # [B] bool: every UAV landed (on its landing cell with no flight left, t = T)
    cells: np.ndarray  # [B, T + 1, N, 2] visited cells from t = 0 to t = T
    energy: np.ndarray | None = None  # [B, N] propulsion energy of the flight, J (the sum of its steps'; 0 without
    # an [energy] model)


def rollout(
    scenario,
    policy: Policy,
    n_envs: int = 1,
    seed: int = 0,
    association: str = "max_snr",
    reward_sharing: str = "team",
    expected: bool = True,
    maps=None,
) -> Rollout:
    """Fly `n_envs` episodes of `policy` in lockstep and collect what happened. With `maps` (scenarios over the
    grid of `scenario`, a family's), episode b flies maps[b % len(maps)]."""
    sc = scenario.expected if expected else scenario
    pool = None if maps is None else [m.expected if expected else m for m in maps]
    world = World(sc, n_envs, association, reward_sharing, maps=pool)
    world.reset(seed=seed)
    if pool is not None:
        world.assign(np.arange(n_envs) % len(pool))
    B, N, T = n_envs, sc.n_uavs, sc.flight_time
    cells = np.empty((B, T + 1, N, 2), dtype=np.int64)
    cells[:, 0] = world.state.pos
    total = np.zeros(B)
    returns = np.zeros((B, N))
    safety = np.zeros((B, N), dtype=np.int64)
    bumps = np.zeros((B, N), dtype=np.int64)
    collisions = np.zeros((B, N), dtype=np.int64)
    energy = np.zeros((B, N))
    for t in range(T):
        out = world.step(np.asarray(policy(world), dtype=np.int64))
        cells[:, t + 1] = world.state.pos
        total += out.link_rate.sum(axis=(1, 2))
        returns += out.reward
        safety += out.safety
        bumps += out.bump
        collisions += out.collide
        energy += out.energy
    landed = (cells[:, T] == sc.landing[None]).all(axis=(1, 2))
    return Rollout(total / T, returns, safety, bumps, collisions, landed, cells, energy)


def random_policy(seed: int = 0) -> Policy:
    """Uniformly random moves (the safety controller still brings the UAVs home)."""
    rng = np.random.default_rng(seed)

    def act(world: World) -> np.ndarray:
        return rng.integers(0, world.n_actions, size=(world.n_envs, world.n_uavs))

    return act


def masked_random_policy(seed=0) -> Policy:
    """Uniformly random moves among those the action mask allows (`World.action_masks`: no boundary hit, no safety
    override), so a flight of one UAV pays no penalty; `seed`: anything `np.random.default_rng` takes."""
    rng = np.random.default_rng(seed)

    def act(world: World) -> np.ndarray:
        # a uniform draw per move, zero where the mask forbids it: the largest is uniform among the allowed
        u = rng.random((world.n_envs, world.n_uavs, world.n_actions)) * world.action_masks()
        return u.argmax(axis=2)

    return act


def flight_policy(cells: np.ndarray) -> Policy:
    """Replay a planned team flight, cells [T + 1, N, 2], in every environment of the batch. A stay in
    place is flown as a hover with `scenario.hover`, else as a boundary hit (the first blocked move,
    `world.flight_actions`)."""
    cells = np.asarray(cells, dtype=np.int64)
    actions = None

    def act(world: World) -> np.ndarray:
        nonlocal actions
        if actions is None:
            actions = np.stack([flight_actions(world.scenario.free_mask, cells[:, n], world.scenario.hover,
                                                  world.scenario.battery) for n in range(cells.shape[1])],
                               axis=1)  # [T, N]
        return np.broadcast_to(actions[world.t], (world.n_envs, world.n_uavs))

    return act
