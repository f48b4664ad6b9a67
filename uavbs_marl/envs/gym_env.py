"""UAVBS-v0: the single-UAV world (N = 1, the paper's setting) as a Gymnasium environment.

    import gymnasium, uavbs_marl
    env = gymnasium.make("uavbs_marl/UAVBS-v0")            # or UAVBSEnv(scenario=...)

A thin adapter over `World(scenario, n_envs=1)`, like `uavbs_v0.raw_env`, with the same
observations, rewards, infos and rules (see `uavbs_v0.raw_env` for the full description).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.spaces import Discrete

from ..validation import ConfigError, check_bool, check_choice
from . import GYM_ENV_ID as ENV_ID  # noqa: F401 (re-exported: the id to pass to gymnasium.make)
from .render import FlightRenderer
from .uavbs_v0 import (
    RENDER_MODES,
    EpisodeInfo,
    as_action,
    check_render_mode,
    check_seed,
    observation_space,
    resolve_scenario,
)
from .world import OBSERVATIONS, World, observation_high, observation_size


class UAVBSEnv(gym.Env):
    """One UAV base station serving ground users on a grid (Bayerlein et al., SPAWC 2018).

    ## Description

    A UAV carries a base station over W x H cells at constant altitude, starting from its landing
    cell, and must land there again after the flight time T (50 steps in the paper). Every step it
    moves one cell; the K ground users' sum rate log2(1 + P/N d^-alpha beta 10^(X/10)) (distance
    d, shadowing beta behind obstacles, Rayleigh fading X in dB) is its reward. The default map is
    the paper's (`Scenario.paper()`: 15 x 15 cells, two users, one obstacle, landing at (0, 0)).

    ## Action Space

    `Discrete(4)`: 0 up (+y), 1 right (+x), 2 down (-y), 3 left (-x). A move off the grid or into
    an obstacle leaves the UAV in place (a boundary hit, penalised). The safety controller replaces
    a move after which the UAV could not reach home in time by the first move along a shortest path
    home (penalised); after a boundary hit changed the parity of the way home, the UAV may be home
    one move early and then stays landed for the last step, unpenalised (info "early_landing").
    `info["action_mask"]` and `env.action_masks()` (int8 [4], the method SB3-contrib's
    MaskablePPO calls) mark the moves that do neither; `env.action_space.sample(mask=...)` takes it.

    ## Observation Space

    `Box(0, 1, (3,), float32)`: (x / (W-1), y / (H-1), t / T). With `observation="map"` or `"map_centred"`,
    the map view of `uavbs_v0` (its Observation Space: five channels over the grid or a window centred on the
    UAV, then the time left). With `action_mask_in_obs=True`:
    `Dict({"observation": that Box, "action_mask": Box(0, 1, (4,), int8)})`.

    ## Rewards

    The users' sum rate in the cell the move arrives in (a fading draw, or its expectation when
    `Scenario.fading` is false), minus the boundary and safety penalties of the step (1.0 each by
    default, fields of the `Scenario`).

    ## Starting State

    The UAV on its landing cell, t = 0; `reset(seed=s)` seeds the fading (stream 0 of s, as env 0
    of a batched `World` reset with seed s). Seeds are integers 0..2**63-1, as on `uavbs_v0`.

    ## Episode End

    Termination after T steps, with the UAV on its landing cell (guaranteed by the safety
    controller). No truncation. Stepping after the end raises RuntimeError.

    ## Arguments

    ```python
    gymnasium.make("uavbs_marl/UAVBS-v0", scenario=None, action_mask_in_obs=False, render_mode=None,
                   observation="position")
    ```

    * `scenario`: a `uavbs_marl.Scenario` with one landing cell, a path to a TOML file with a
      `[scenario]` table, or None for the paper's. For several UAVs use `uavbs_v0`.
    * `action_mask_in_obs`: Dict observations with the action mask (see Observation Space).
    * `observation`: "position" (the paper's), "map" or "map_centred" (see Observation Space).
    * `render_mode`: None, "rgb_array" (RGB uint8 [h, w, 3] of the map with the trajectory so far)
      or "human" (a matplotlib window).

    ## Info

    As in `uavbs_v0` (its Info section: one shape and dtype per key for the whole episode):
    "rates" [K] float64, "served_users" [K] bool, "safety_activations", "boundary_hits",
    "collisions" () int, "safety", "boundary_hit", "collision", "early_landing", "landed" () bool,
    "action_mask" [4] int8 ([5] with scenario.hover), "t" () int; with an [energy] model "energy",
    "energy_used" () float (J: the step's, the episode's so far).
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(self, scenario=None, action_mask_in_obs=False, render_mode=None, observation="position"):
        self.scenario = resolve_scenario(scenario, None)
        if self.scenario.n_uavs != 1:
            raise ConfigError("scenario.landing", self.scenario.landing.tolist(),
                              "the Gymnasium env flies one UAV (one landing cell); use "
                              "uavbs_marl.envs.uavbs_v0 for several, or scenario.with_n_uavs(1)")
        self.action_mask_in_obs = check_bool("action_mask_in_obs", action_mask_in_obs)
        self.render_mode = check_render_mode(render_mode)
        self.world = World(self.scenario, 1)
        self.observation = check_choice("observation", observation, OBSERVATIONS)
        sc = self.scenario
        self.observation_space = observation_space(
            observation_size(1, False, self.observation, sc.width, sc.height), self.action_mask_in_obs,
            observation_high(self.observation, sc.n_users, 1), self.world.n_actions)
        self.action_space = Discrete(self.world.n_actions)
        self._actions = np.zeros((1, 1), dtype=np.int64)
        self._info = EpisodeInfo(self.world)
        self._cells = np.zeros((self.scenario.flight_time + 1, 1, 2), dtype=np.int64)
        self._renderer = FlightRenderer(self.scenario, render_mode, self.metadata["render_fps"])
        self._started = False

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            seed = check_seed(seed)  # before Gymnasium's own seeding, which has another rule
        super().reset(seed=seed)
        if seed is not None:
            self.world.seed(seed)
        self.world.reset()
        self._started = True
        self._cells[0] = self.world.state.pos[0]
        info = self._info.reset()[0]
        if self.render_mode == "human":
            self.render()
        return self._observe(info), info

    def _observe(self, info):
        obs = self.world.observations(view=self.observation)[0, 0]
        if self.action_mask_in_obs:
            return {"observation": obs, "action_mask": info["action_mask"].copy()}
        return obs

    def action_masks(self) -> np.ndarray:
        """int8 [4]: 1 for the moves that neither hit a boundary nor trigger the safety controller
        (what SB3-contrib's MaskablePPO asks for before each step)."""
        return self.world.action_masks()[0, 0].astype(np.int8)

    def step(self, action):
        if not self._started:
            raise RuntimeError("UAVBS-v0: call reset() before step()")
        if self.world.done:
            raise RuntimeError("UAVBS-v0: the episode has ended (t = T, the UAV has landed): call reset()")
        if type(action) is not int or not 0 <= action <= 3:
            action = as_action("the UAV", action, self.world.n_actions)
        self._actions[0, 0] = action
        out = self.world.step(self._actions)
        t = self.world.t
        self._cells[t] = self.world.state.pos[0]
        info = self._info.step(out)[0]
        if self.render_mode == "human":
            self.render()
        return (self._observe(info), float(out.reward[0, 0]),
                t >= self.scenario.flight_time, False, info)

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("UAVBS-v0: render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        return self._renderer.draw(self._cells, self.world.t, self._started)

    def close(self):
        self._renderer.close()
