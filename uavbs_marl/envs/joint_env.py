"""UAVBSJoint-v0: N UAVs flown as one Gymnasium agent, the joint view that offline-RL datasets of N >= 2 need.

    import gymnasium, uavbs_marl
    env = gymnasium.make("uavbs_marl/UAVBSJoint-v0", scenario="configs/paper_n2.toml")

A thin adapter over `World(scenario, n_envs=1)`, as `gym_env.UAVBSEnv` is for one UAV: the same cells, moves, rates
and rules (the world's step, nothing of its own), seen by one agent that chooses every UAV's move at once.

* **Action:** `MultiDiscrete([4] * N)`: UAV n's move (0 up, 1 right, 2 down, 3 left), in landing-cell order.
* **Observation:** the UAVs' observations side by side, `Box(0, high, (N * D,), float32)`: UAV 0's D values
  (`world.observations(view=...)`: (x, y, t), or its map view), then UAV 1's, and so on.
* **Reward:** the team's: the users' sum rate of the step, minus every UAV's boundary, safety and collision
  penalties. (With team reward sharing each UAV of the PettingZoo env gets the sum rate minus its own penalties;
  the joint agent is all of them, so it pays all the penalties, and earns the sum rate once.) The world computes
  it, with reward sharing "own": the UAVs' own rewards add up to exactly that.
* **Info:** "action_mask" int8 [N, 4] (1: the move neither hits a boundary nor triggers the safety controller, as in
  `UAVBSEnv`), "sum_rate" (the step's, float), "safety", "boundary_hit", "collision" bool [N], "t" int.
* **Episode:** terminated after T steps (every UAV home), never truncated; `reset(seed=s)` seeds the fading as
  `UAVBSEnv` does (stream 0 of s).

With N = 1 the view equals `UAVBSEnv` but for the action, a MultiDiscrete([4]).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.spaces import Box, MultiDiscrete

from ..validation import check_choice
from .uavbs_v0 import as_action, check_seed, resolve_scenario
from .world import OBSERVATIONS, World, observation_high, observation_size


class JointUAVBSEnv(gym.Env):
    """N UAV base stations as one agent (the module's doc: the joint action, observation, reward and info).

    Args:
        scenario: a `Scenario`, a TOML path, a `[scenario]` table (dict), or None for the paper's.
        n_uavs: replaces the scenario's count (landing cells by `Scenario.with_n_uavs`'s rule).
        association: "max_snr" or "all" (the experiment's env.association).
        observation: "position", "map" or "map_centred": each UAV's view (env.observation).
    """

    metadata = {"render_modes": []}

    def __init__(self, scenario=None, n_uavs=None, association="max_snr", observation="position"):
        self.scenario = resolve_scenario(scenario, n_uavs)
        self.observation = check_choice("observation", observation, OBSERVATIONS)
        sc = self.scenario
        n = sc.n_uavs
        # "own": each UAV's reward is the rate of the users it serves less its penalties, so their sum is the
        # team's sum rate less all the penalties (the joint reward), computed by the world's one step
        self.world = World(sc, 1, association, "own")
        self.n_uavs = n
        dim = observation_size(n, False, self.observation, sc.width, sc.height)
        high = float(observation_high(self.observation, sc.n_users, n))
        self.observation_space = Box(0.0, high, (n * dim,), np.float32)
        self.action_space = MultiDiscrete([self.world.n_actions] * n)
        self._actions = np.zeros((1, n), dtype=np.int64)
        self._started = False

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            seed = check_seed(seed)
        super().reset(seed=seed)
        if seed is not None:
            self.world.seed(seed)
        self.world.reset()
        self._started = True
        none = np.zeros(self.n_uavs, dtype=np.bool_)
        return self._observe(), self._info(0.0, none, none, none)

    def _observe(self) -> np.ndarray:
        return self.world.observations(view=self.observation)[0].reshape(-1)

    def _info(self, sum_rate, safety, bump, collide) -> dict:
        return {"action_mask": self.world.action_masks()[0].astype(np.int8), "sum_rate": float(sum_rate),
                "safety": safety, "boundary_hit": bump, "collision": collide, "t": self.world.t}

    def action_masks(self) -> np.ndarray:
        """int8 [N, 4]: each UAV's moves that neither hit a boundary nor trigger the safety controller."""
        return self.world.action_masks()[0].astype(np.int8)

    def step(self, action):
        if not self._started:
            raise RuntimeError("UAVBSJoint-v0: call reset() before step()")
        if self.world.done:
            raise RuntimeError("UAVBSJoint-v0: the episode has ended (t = T, every UAV has landed): call reset()")
        moves = np.asarray(action)
        if moves.shape != (self.n_uavs,):
            raise ValueError(f"UAVBSJoint-v0: the joint action must be {self.n_uavs} moves (one per UAV), got "
                             f"shape {moves.shape}")
        for n in range(self.n_uavs):
            self._actions[0, n] = as_action(f"UAV {n}", moves[n].item(), self.world.n_actions)
        out = self.world.step(self._actions)
        info = self._info(out.link_rate[0].sum(), out.safety[0].copy(), out.bump[0].copy(), out.collide[0].copy())
        terminated = self.world.t >= self.scenario.flight_time
        return self._observe(), float(out.reward[0].sum()), terminated, False, info
