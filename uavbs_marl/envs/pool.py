"""The training maps of a family that a learner's `World` flies: a pool of drawn maps, refreshed as training goes.

A learner over a family (`[scenario.family]`) keeps `size` maps of the family's training split in its World's pool
(`World(maps=...)`); at every reset of the batch each environment is given a map of the pool, drawn uniformly, and
`refresh` maps of the pool are first replaced by new draws. A map costs its drawing and its precomputed arrays
(gains, expected rates, distances home: tens of milliseconds on a 20 x 20 grid) once, when it enters the pool; the
step costs the same whatever the number of maps. So:

- `train_maps = n` (the family's distinct training maps) with n <= size: the pool holds all n maps, never
  refreshed: training sees exactly those n maps;
- n > size, or unlimited (0): the pool is a moving window over the split, `refresh` new draws per reset (with
  replacement, from the split's seeds: an unlimited split has 2^31 of them).

The held-out split is never drawn (`Family.draw_train_seeds` cannot reach it). Everything is drawn from one
generator seeded by the run's seed, and `state_dict` / `load_state_dict` carry it and the pool's seeds, so a
resumed run draws the maps an uninterrupted one would.
"""

from __future__ import annotations

import numpy as np

from ..validation import check_int
from .world import World

POOL_STREAM = 0x6D6170  # "map": the pool's generator is (seed, POOL_STREAM), apart from every other stream of a run


class MapPool:
    """`size` training maps of `family` over `template`, `refresh` of them redrawn at each reset (see the module).

    Args:
        family: the `Family`.
        template: the scenario its maps share (`ExperimentConfig.template`).
        size: maps in the pool (at most the split's count).
        refresh: maps replaced by new draws at each reset (0: never; ignored when the pool holds the whole split).
        seed: the run's seed.
    """

    def __init__(self, family, template, size: int, refresh: int, seed: int):
        self.family, self.template = family, template
        self.size = check_int("env.map_pool", size, 1, 1 << 20)
        self.refresh = check_int("env.map_refresh", refresh, 0, self.size)
        self.seed = check_int("seed", seed, 0, 2**63 - 1)
        self.rng = np.random.default_rng([self.seed, POOL_STREAM])
        n = family.train_maps
        if n and n <= self.size:  # the whole split
            self.seeds = list(range(n))
            self.refresh = 0
        else:
            self.seeds = [int(s) for s in family.draw_train_seeds(self.rng, self.size)]
        self._maps = {}

    @property
    def max_users(self) -> int:
        return self.family.max_users

    def maps(self) -> list:
        """The pool's scenarios, in slot order (each drawn once and kept while it is in the pool)."""
        self._maps = {s: self._maps[s] if s in self._maps else self.family.draw(self.template, s) for s in self.seeds}
        return [self._maps[s] for s in self.seeds]

    def reset(self, world) -> None:
        """Before a batch's episodes: refresh `refresh` slots with new draws, then give each environment a map."""
        if self.refresh:
            slots = self.rng.choice(self.size, size=self.refresh, replace=False)
            new = self.family.draw_train_seeds(self.rng, self.refresh)
            for slot, s in zip(slots.tolist(), new.tolist()):
                self.seeds[slot] = int(s)
            world.set_maps(self.maps())
        world.assign(self.rng.integers(0, len(self.seeds), size=world.n_envs))

    def state_dict(self) -> dict:
        return {"seeds": list(self.seeds), "rng": self.rng.bit_generator.state}

    def load_state_dict(self, d: dict, world) -> None:
        """Continue from a `state_dict`: the same maps in the same slots, the same generator."""
        seeds = [int(s) for s in d["seeds"]]
        if len(seeds) != len(self.seeds):
            raise ValueError(f"the checkpoint's map pool holds {len(seeds)} maps, this learner's {len(self.seeds)}")
        self.seeds = seeds
        self.rng.bit_generator.state = d["rng"]
        world.set_maps(self.maps())


def pool_world(scenario, n_envs: int, association: str, reward_sharing: str, pool: MapPool | None) -> World:
    """A learner's batched World: of `scenario` alone, or flying `pool`'s maps (outputs sized for the family's
    largest K, so that no refresh changes a shape)."""
    if pool is None:
        return World(scenario, n_envs, association, reward_sharing)
    return World(scenario, n_envs, association, reward_sharing, maps=pool.maps(), n_users=pool.max_users)


def start_rollout(world: World, pool: MapPool | None, seed: int, seeded: bool) -> bool:
    """Reset a learner's `world` for its next batch of episodes: new draws into `pool` (if any) and each
    environment's map, then the world seeded by `seed` the first time only, so that the fading streams continue
    from one batch to the next. Returns True: the world is seeded (the learner keeps it, and its checkpoint)."""
    if pool is not None:
        pool.reset(world)
    if seeded:
        world.reset()
    else:
        world.reset(seed=seed)
    return True


def map_signature(view: str, pool: MapPool | None) -> dict:
    """What a map-reading learner adds to its checkpoint's signature: its view and its family's pool; nothing for
    the paper's observation on one map, so that checkpoints written before maps existed still load."""
    sig = {} if view == "position" else {"observation": view}
    if pool is not None:
        sig.update(family=pool.family.to_dict(), map_pool=[pool.size, pool.refresh])
    return sig
