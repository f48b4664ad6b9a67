"""uavbs_v0: the UAV base-station world as a PettingZoo environment (ParallelEnv, and AEC via `env()`).

    from uavbs_marl.envs import uavbs_v0
    env = uavbs_v0.parallel_env(n_uavs=2)           # ParallelEnv
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample(mask=infos[a]["action_mask"]) for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)

`raw_env` is a thin adapter over `World(scenario, n_envs=1)`: it checks the actions, calls the
world's compiled step and turns its arrays into PettingZoo's per-agent dicts. The physics exist
only in `world.py`, so the learners' batched fast path and this env fly identically (tested in
tests/test_fast_path.py).
"""

from __future__ import annotations

import os
import warnings

import numpy as np
from gymnasium.spaces import Box, Dict, Discrete
from pettingzoo import ParallelEnv
from pettingzoo.utils import parallel_to_aec, wrappers

from ..validation import ConfigError, check_bool, check_choice, check_int
from .families import HELD_OUT_START, MAX_HELD_OUT
from .pool import POOL_STREAM
from .render import FlightRenderer
from .scenario import Scenario
from .world import ACTIONS, N_ACTIONS, OBSERVATIONS, World, observation_high, observation_size

RENDER_MODES = ("human", "rgb_array")
SEED_MAX = 2**63 - 1  # the config's train.seed has the same range


def check_seed(seed) -> int:
    """The one seed rule of both env faces (and of the config's `train.seed`): an integer
    0..2**63-1. A negative or larger seed is refused rather than wrapped: wrapping would make
    seed 0 and seed 2**64 the same episode."""
    return check_int("seed", seed, 0, SEED_MAX)


def info_spec(n_users: int, n_actions: int = N_ACTIONS, energy: bool = False,
              ) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Shape and dtype (as `np.asarray(value)` gives them) of every info value, per agent. They are
    the same from reset on, for every N and both association modes: libraries such as TorchRL and
    Tianshou size their buffers from the first infos they see. n_actions: the scenario's (`world.n_actions`: 5
    with hover); energy: the scenario has an energy model (the keys "energy" and "energy_used")."""
    k = (n_users,)
    spec = {"rates": (k, np.float64), "served_users": (k, np.bool_)}
    spec.update(dict.fromkeys(("safety_activations", "boundary_hits", "collisions", "t"), ((), np.int64)))
    spec.update(dict.fromkeys(("safety", "boundary_hit", "collision", "early_landing", "landed"), ((), np.bool_)))
    spec["action_mask"] = ((n_actions,), np.int8)
    if energy:
        spec.update(dict.fromkeys(("energy", "energy_used"), ((), np.float64)))
    return {key: (shape, np.dtype(dtype)) for key, (shape, dtype) in spec.items()}


def observation_space(dim: int, action_mask_in_obs: bool, high: float = 1.0, n_actions: int = N_ACTIONS):
    """The Box of (x, y, t[, others]) (or of a map view, whose counts of users and of other UAVs in a cell reach
    `high`); with the mask, PettingZoo's classic-env Dict {"observation": Box, "action_mask": Box(0, 1, (4,),
    int8)} that Tianshou, TorchRL and RLlib's masking modules read."""
    box = Box(0.0, float(high), (dim,), np.float32)
    if not action_mask_in_obs:
        return box
    return Dict({"observation": box, "action_mask": Box(0, 1, (n_actions,), np.int8)})


def resolve_scenario(scenario, n_uavs) -> Scenario:
    """A Scenario from the `scenario` keyword (a Scenario, a TOML path, a `[scenario]` table as a dict, as
    `Scenario.to_dict` gives one: what a Gymnasium EnvSpec can store, or None for the paper's), with `n_uavs` UAVs
    if given (landing cells by the rule of `Scenario.with_n_uavs`)."""
    if scenario is None:
        scenario = Scenario.paper()
    elif isinstance(scenario, (str, os.PathLike)):
        scenario = Scenario.load(scenario)
    elif isinstance(scenario, dict):
        scenario = Scenario.from_dict(scenario)
    elif not isinstance(scenario, Scenario):
        raise ConfigError("scenario", scenario, "must be a uavbs_marl.Scenario, a path to a TOML file, a [scenario] "
                          "table (dict), or None")
    if n_uavs is not None:
        scenario = scenario.with_n_uavs(n_uavs)
    return scenario


def resolve_family(family, scenario, n_uavs):
    """(Family, template) of the `family` keyword (an `ExperimentConfig` with a family, as `load_config` reads
    one), or (None, None)."""
    if family is None:
        return None, None
    if scenario is not None:
        raise ConfigError("scenario", scenario, "must be None with family=...: the family draws every map")
    fam, template = getattr(family, "family", None), getattr(family, "template", None)
    if fam is None:
        raise ConfigError("family", type(family).__name__, "must be an ExperimentConfig with a [scenario.family] "
                          "table: family=uavbs_marl.config.load_config(\"configs/family_uniform_n1.toml\")")
    if n_uavs is not None:
        template = template.with_n_uavs(n_uavs)
    return fam, template


def check_render_mode(render_mode, modes=RENDER_MODES):
    if render_mode is not None and render_mode not in modes:
        raise ConfigError("render_mode", render_mode, "must be None or one of " + ", ".join(map(repr, modes)))
    return render_mode


def as_action(agent, a, n_actions: int = N_ACTIONS) -> int:
    """The action 0..n_actions - 1 of one agent (0..3 the moves, 4 stay with hover), from a Python or NumPy
    integer (or a 0-d integer array).

    Anything else (a float, a bool, a string, an out-of-range number) is refused: a silently
    converted action would fly a different trajectory than the caller meant."""
    if type(a) is int:
        v = a
    elif isinstance(a, np.integer) or (isinstance(a, np.ndarray) and a.ndim == 0 and a.dtype.kind in "iu"):
        v = int(a)
    else:
        raise ValueError(f"action of {agent!r} must be an integer 0..{n_actions - 1} ({_action_names(n_actions)}), "
                         f"got {a!r} of type {type(a).__name__}")
    if not 0 <= v < n_actions:
        raise ValueError(f"action of {agent!r} must be in 0..{n_actions - 1} ({_action_names(n_actions)}), got {v}")
    return v


def _action_names(n_actions: int) -> str:
    return ", ".join(f"{i} {name}" for i, name in enumerate(ACTIONS[:n_actions]))


class EpisodeInfo:
    """Builds the per-UAV info dicts from the world's last step and keeps the episode's event counts.

    Shared by the PettingZoo and the Gymnasium faces so both report the same keys."""

    def __init__(self, world: World):
        self.world = world
        n, k = world.n_uavs, world.n_users  # a family's largest K: the same info shapes on every map
        self.n = n
        self.all_mode = world.association == "all"
        self.counts = [[0] * n, [0] * n, [0] * n]  # safety activations, boundary hits, collisions
        self._zero_rates = np.zeros(k)
        self._no_users = np.zeros(k, dtype=np.bool_)
        self._all_users = np.ones(k, dtype=np.bool_)
        self.energy = world.scenario.energy is not None
        self.energy_used = [0.0] * n

    def reset(self) -> list[dict]:
        self.counts = [[0] * self.n, [0] * self.n, [0] * self.n]
        self.energy_used = [0.0] * self.n
        # the users this episode's map has (a family's map may have fewer than the info's K)
        k = len(self._all_users)
        self._present = np.arange(k) < self.world.static.n_users[self.world.state.map[0]]
        masks = self.world.action_masks()[0].astype(np.int8)
        t = self.world.t
        infos = [{
            "rates": self._zero_rates.copy(), "served_users": self._no_users.copy(),
            "safety_activations": 0, "boundary_hits": 0, "collisions": 0,
            "safety": False, "boundary_hit": False, "collision": False, "early_landing": False,
            "landed": False, "action_mask": masks[n], "t": t,
        } for n in range(self.n)]
        if self.energy:
            for info in infos:
                info["energy"] = 0.0
                info["energy_used"] = 0.0
        return infos

    def step(self, out) -> list[dict]:
        world = self.world
        # one conversion per array, not per agent: tolist() is cheaper than N scalar reads
        safety = out.safety[0].tolist()
        bump = out.bump[0].tolist()
        collide = out.collide[0].tolist()
        early = out.early_landing[0].tolist()
        rates = out.link_rate[0].copy()  # fresh: the world reuses its output arrays
        masks = world.action_masks()[0].astype(np.int8)  # int8, as Discrete.sample(mask=...) wants
        t = world.t
        # landed: back on its own landing cell at the end of the flight, or held there early
        home = (world.state.pos[0] == world.scenario.landing).all(axis=1).tolist()
        over = t >= world.scenario.flight_time
        c_s, c_b, c_c = self.counts
        # 'all': every UAV serves every user; max_snr with one UAV: it serves them all too
        serves_all = self.all_mode or self.n == 1
        served = out.served[0]
        present = self._present
        infos = []
        for n in range(self.n):
            c_s[n] += safety[n]
            c_b[n] += bump[n]
            c_c[n] += collide[n]
            # bool [K], fixed length; a user the map does not have is served by nobody (-1)
            users = present.copy() if serves_all else served == n
            infos.append({
                "rates": rates[n], "served_users": users,
                "safety_activations": c_s[n], "boundary_hits": c_b[n], "collisions": c_c[n],
                "safety": safety[n], "boundary_hit": bump[n], "collision": collide[n],
                "early_landing": early[n], "landed": home[n] and (over or early[n]),
                "action_mask": masks[n], "t": t,
            })
        if self.energy:
            step = out.energy[0].tolist()
            for n, info in enumerate(infos):
                self.energy_used[n] += step[n]
                info["energy"] = step[n]
                info["energy_used"] = self.energy_used[n]
        return infos


class raw_env(ParallelEnv):
    """UAV base stations serving ground users on a grid (Bayerlein et al., SPAWC 2018), N UAVs.

    ## Description

    N UAVs carry base stations over a city block of W x H cells. Each starts on its own landing
    cell, flies one cell per time step at constant altitude, and must be back on its landing cell
    after the flight time T (50 steps in the paper). On the ground K users receive data; a user's
    rate is log2(1 + P/N d^-alpha beta 10^(X/10)) (eq. 3-5 of the paper): d is the 3-D distance,
    beta the shadowing attenuation (obstacles in the line of sight), X ~ Rayleigh(sigma) fading in
    dB drawn per link and step. The UAVs must learn trajectories that keep the users' sum rate high:
    near the users and out of the obstacles' shadow. `Scenario.paper()` (the default) is the paper's
    15 x 15 map with two users and one obstacle, one UAV starting and landing at (0, 0).

    Agents are named "uav_0", "uav_1", ...; all act at every step, so the ParallelEnv is the
    natural face (`parallel_env`); `env()` gives the AEC form.

    ## Action Space

    `Discrete(4)` per UAV: 0 up (+y), 1 right (+x), 2 down (-y), 3 left (-x) (the paper's order); with
    `scenario.hover`, `Discrete(5)`, 4 stay (hover in place for the step: a legal step, no penalty; the safety
    controller overrides it as it does a move).
    Actions are Python or NumPy integers; anything else raises ValueError.

    * **Boundary hit**: a move off the grid or into an obstacle leaves the UAV where it is and costs
      the boundary penalty.
    * **Safety controller** (paper, Section V-B): if the cell a move leads to (staying put after a
      boundary hit included) is farther from the landing cell than the moves that remain, the move
      is replaced by the first move (in action order) along a shortest path home and the safety
      penalty is charged (a boundary hit of the replaced move is then void). So every UAV is back
      on its landing cell at t = T, whatever the policy.
    * **Early landing**: a flight home and back has an even number of moves, so only after a
      boundary hit changed the parity can a UAV be back on its landing cell one move early, with
      no time for an excursion; it then stays landed for the last step, with no penalty
      (info "early_landing").
    * `infos[agent]["action_mask"]` (int8[4]) marks the moves that neither hit a boundary nor
      trigger the safety controller; `action_space(agent).sample(mask=...)` takes it directly.

    ## Observation Space

    `Box(0, 1, (D,), float32)` per UAV: (x / (W-1), y / (H-1), t / T), the UAV's cell and the time,
    as in the paper, so D = 3. With `observe_others=True` the other UAVs' (x, y), normalised the
    same way and in index order, follow: D = 3 + 2 (N - 1). `state()` (space `state_space`,
    `Box(0, 1, (2 N + 1,), float32)`) is the global state: every UAV's (x, y) normalised, then t / T.

    With `observation="map"` each UAV sees the grid instead (Bayerlein et al. 2021's map-based observation):
    `Box(0, max(1, K, N - 1), (6 W H + 1,), float32)`, six W x H channels flattened in C order, then the
    time left (T - t) / T. The channels (`World.map_observations`): 1 inside an obstacle; the number of
    users in the cell now (walking users where they are at t); the expected sum rate a lone UAV in the cell
    would get in this step, over the best cell's (in [0, 1]); 1 on this UAV's cell; the number of the other
    UAVs in the cell; 1 on this UAV's landing cell. `"map_centred"`: the same on a (2W - 1) x (2H - 1)
    window whose centre is the UAV's cell (beyond the grid: obstacle), so D = 6 (2W - 1) (2H - 1) + 1.
    `observe_others` must then be False.

    With `action_mask_in_obs=True` each observation is instead the Dict of PettingZoo's classic
    envs, `{"observation": Box as above, "action_mask": Box(0, 1, (4,), int8)}` (the mask as in
    infos). Which library reads the mask where:

    * TorchRL `PettingZooWrapper`: `infos[agent]["action_mask"]` (default observations) or the
      Dict; it then masks its action spec and outputs `(group, "action_mask")`;
    * Tianshou `PettingZooEnv` (on `env()`): the Dict; with a Box it marks every move allowed;
    * RLlib: the Dict, read by a masking RLModule of the user's (RLlib's example module expects
      the key "observations"); RLlib's PPO trains on the default Box too;
    * SB3-contrib `MaskablePPO`: the Gymnasium face's `action_masks()` method (default Box).

    Masks are optional: every move is legal, the mask only marks the moves that would be penalised.

    ## Rewards

    After all UAVs moved, each user is associated:

    * `association="max_snr"` (default): every user is served by the one UAV with the largest
      large-scale gain (no fading) to it, ties to the lower index; the other UAVs' links to it
      carry no rate;
    * `association="all"`: every UAV serves every user on its own link (the rates add up).

    The sum rate is the total over all served links. Each UAV's reward is, with
    `reward_sharing="team"` (default), the sum rate; with `reward_sharing="own"`, the rate of the
    links it serves; with `reward_sharing="difference"`, the sum rate minus the sum rate had it not
    flown (Wolpert and Tumer's difference reward: under max_snr, over the users it serves, its rate
    minus the rate of the UAV that would serve them instead; under all, its own rate); minus its
    penalties of the step: the boundary penalty, the safety penalty,
    and the collision penalty when two UAVs share a cell that is nobody's landing cell (both pay).
    The penalties (1.0 each by default) and the fading (`Scenario.fading=False` rewards the
    expected rate instead of a draw) are fields of the `Scenario`. A move's reward is earned at
    the cell it arrives in.

    With `Scenario.links="shared"` (association max_snr) all UAVs use one band: the user served by
    UAV s gets log2(1 + S_s / (1 + sum_{j != s, j transmits} S_j)), S_n = P/N d_n^-alpha
    10^(X_n/10) beta_n, where a UAV transmits when it serves someone (or always, with
    `Scenario.idle_transmit`); the difference reward then also removes the UAV's interference.

    ## Starting State

    Every UAV on its landing cell, t = 0. The fading generator is seeded by `reset(seed=...)`
    (stream 0 of the seed, or stream b with `options={"stream": b}`: then the env flies exactly as
    member b of a batched `World` reset with the same seed). Seeds are integers 0..2**63-1 on both
    faces (as the config's `train.seed`); others raise ConfigError. Without a seed the streams
    continue, or, at the first reset, are seeded from the OS.

    ## Episode End

    The episode ends after T steps, when the safety controller has brought every UAV back to its
    landing cell: all agents terminate together (terminations True, truncations False) and `agents`
    becomes []. There is no truncation. Stepping after the end raises RuntimeError; call reset().

    ## Arguments

    ```python
    uavbs_v0.parallel_env(n_uavs=None, scenario=None, association="max_snr", reward_sharing="team",
                          observe_others=False, action_mask_in_obs=False, render_mode=None,
                          observation="position", family=None)
    ```

    * `n_uavs`: number of UAVs; replaces the scenario's (None: keep it). The first min(n, N) landing
      cells are kept; further UAVs land on the free cells nearest (by flight distance, then x, then
      y) to the first landing cell (`Scenario.with_n_uavs`).
    * `scenario`: a `uavbs_marl.Scenario`, a path to a TOML file with a `[scenario]` table, or None
      for `Scenario.paper()`.
    * `association`: "max_snr" or "all" (see Rewards).
    * `reward_sharing`: "team", "own" or "difference" (see Rewards).
    * `observe_others`: append the other UAVs' positions to each observation.
    * `action_mask_in_obs`: Dict observations with the action mask (see Observation Space).
    * `observation`: "position" (the paper's), "map" or "map_centred" (see Observation Space).
    * `family`: an `ExperimentConfig` with a `[scenario.family]` (`uavbs_marl.config.load_config(PATH)`): every
      reset flies a new map of its training split, drawn from the reset's seed (the same seed, the same
      map), or the map of `options={"map": SEED}` (a training seed, or a held-out one,
      `envs.families.HELD_OUT_START + i`). `scenario` is then not given; a map view is the natural
      observation. The spaces and the info shapes are the family's (K padded to its largest: a user a
      map does not have is never served, its rate 0).
    * `render_mode`: None, "rgb_array" (`render()` returns an RGB uint8 array [h, w, 3] of the map as
      in the paper's Fig. 2, with the trajectories so far) or "human" (a matplotlib window, redrawn
      at every step).

    Bad values raise `uavbs_marl.ConfigError` (a ValueError) naming the argument.

    ## Info

    Every value has one shape and dtype (as `np.asarray` gives them) for the whole episode, from
    reset on, for every N and both association modes (`info_spec(K)` lists them; K users):

    | key | shape, dtype | meaning |
    |---|---|---|
    | "rates" | [K] float64 | this UAV's rate to each user in the step, 0 where it does not serve it (zeros at reset) |
    | "served_users" | [K] bool | True for the users this UAV serves in the step (all False at reset) |
    | "safety_activations", "boundary_hits", "collisions" | () int | counts so far in the episode |
    | "safety", "boundary_hit", "collision" | () bool | events of the step |
    | "early_landing" | () bool | held on the landing cell: no excursion fits in the time left |
    | "landed" | () bool | on its landing cell with the flight over (True for every UAV at t = T) or held there early |
    | "action_mask" | [A] int8 | 1 for the actions of the next step that are neither a boundary hit nor overridden (A = 4, 5 with hover) |
    | "energy", "energy_used" | () float | with an [energy] model only: the step's propulsion energy (J), and the episode's so far |
    | "t" | () int | the time after the step (0 at reset) |
    """

    metadata = {"name": "uavbs_v0", "render_modes": list(RENDER_MODES), "render_fps": 10, "is_parallelizable": True}

    def __init__(self, n_uavs=None, scenario=None, association="max_snr", reward_sharing="team",
                 observe_others=False, action_mask_in_obs=False, render_mode=None, observation="position",
                 family=None):
        self.family, self.template = resolve_family(family, scenario, n_uavs)
        self.scenario = resolve_scenario(scenario, n_uavs) if family is None else \
            self.family.draw(self.template, self.family.train_seed(0))
        self.association, self.reward_sharing = association, reward_sharing  # checked by the world, once (below)
        self.observe_others = check_bool("observe_others", observe_others)
        self.observation = check_choice("observation", observation, OBSERVATIONS)
        if self.observe_others and self.observation != "position":
            raise ConfigError("observe_others", True, "must be false with a map observation (the other UAVs are "
                              "its other_uavs channel)")
        self.action_mask_in_obs = check_bool("action_mask_in_obs", action_mask_in_obs)
        self.render_mode = check_render_mode(render_mode)
        n_users = None if self.family is None else self.family.max_users
        self.world = World(self.scenario, 1, self.association, self.reward_sharing, n_users=n_users)
        self._map_rng = None  # a family's map draws, seeded at reset
        sc = self.scenario
        n = sc.n_uavs
        self.possible_agents = [f"uav_{i}" for i in range(n)]
        self.agents = []
        dim = observation_size(n, self.observe_others, self.observation, sc.width, sc.height)
        high = observation_high(self.observation, self.world.n_users, n)
        # one space object per agent, returned as is on every call (so seeding it sticks)
        self.observation_spaces = {a: observation_space(dim, self.action_mask_in_obs, high, self.world.n_actions)
                                   for a in self.possible_agents}
        self.action_spaces = {a: Discrete(self.world.n_actions) for a in self.possible_agents}
        self.state_space = Box(0.0, 1.0, (2 * n + 1,), np.float32)
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._actions = np.zeros((1, n), dtype=np.int64)
        self._info = EpisodeInfo(self.world)
        self._false = dict.fromkeys(self.possible_agents, False)
        self._true = dict.fromkeys(self.possible_agents, True)
        self._cells = np.zeros((sc.flight_time + 1, n, 2), dtype=np.int64)  # trajectory, for render()
        self._renderer = FlightRenderer(self.scenario, render_mode, self.metadata["render_fps"])
        self._maps = {}  # a family's maps drawn so far, by map seed
        self._started = False

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent):
        return self.observation_spaces[agent]

    def action_space(self, agent):
        return self.action_spaces[agent]

    # ------------------------------------------------------------------ episode
    def reset(self, seed=None, options=None):
        """Start an episode; returns (observations, infos). `seed` seeds the fading (stream 0, or
        `options["stream"]`) and, with a family, the map's draw (or `options["map"]`). Unknown option keys
        are ignored with a warning."""
        stream = 0
        known = ("stream", "map") if self.family is not None else ("stream",)
        if options is not None:
            if not isinstance(options, dict):
                raise ConfigError("options", options, "must be a dict or None")
            unknown = [k for k in options if k not in known]
            if unknown:
                warnings.warn(f"uavbs_v0.reset: unknown options {unknown} ignored (known: "
                              f"{', '.join(map(repr, known))})", stacklevel=2)
            if "stream" in options:
                stream = check_int("options['stream']", options["stream"], 0, (1 << 62))
                if seed is None:
                    raise ConfigError("options['stream']", stream, "needs a seed: reset(seed=..., options=...)")
        if seed is not None:
            self.world.seed(check_seed(seed), stream)
        if self.family is not None:
            self._fly_map(seed, (options or {}).get("map"))
        self.world.reset()
        self.agents = self.possible_agents[:]
        self._started = True
        self._cells[0] = self.world.state.pos[0]
        infos = self._info.reset()
        obs = self._observe(infos)
        if self.render_mode == "human":
            self.render()
        return ({a: obs[i] for i, a in enumerate(self.agents)},
                {a: infos[i] for i, a in enumerate(self.agents)})

    def _fly_map(self, seed, map_seed) -> None:
        """A family's map for this episode: `map_seed`, or the next draw of the training split (seeded by the
        reset's seed: `envs.pool.POOL_STREAM`, as a learner's pool draws)."""
        if map_seed is None:
            if seed is not None or self._map_rng is None:
                base = seed if seed is not None else int(np.random.SeedSequence().entropy % (1 << 63))
                self._map_rng = np.random.default_rng([base, POOL_STREAM])
            map_seed = int(self.family.draw_train_seeds(self._map_rng, 1)[0])
        else:
            map_seed = check_int("options['map']", map_seed, 0, HELD_OUT_START + MAX_HELD_OUT - 1)
            if map_seed < HELD_OUT_START and self.family.train_maps and map_seed >= self.family.train_maps:
                raise ConfigError("options['map']", map_seed, f"must be a training map below train_maps = "
                                  f"{self.family.train_maps}, or a held-out one (>= {HELD_OUT_START})")
        if map_seed not in self._maps:
            if len(self._maps) >= 256:  # a few hundred maps kept: a library that resets often redraws none
                self._maps.pop(next(iter(self._maps)))
            self._maps[map_seed] = self.family.draw(self.template, map_seed)
        self.scenario = self._maps[map_seed]
        self.world.set_maps([self.scenario])
        self._renderer.close()  # drawn again for the new map
        self._renderer.scenario = self.scenario

    def _observe(self, infos):
        obs = self.world.observations(self.observe_others, self.observation)[0]
        if not self.action_mask_in_obs:
            return obs
        return [{"observation": obs[i], "action_mask": info["action_mask"].copy()} for i, info in enumerate(infos)]

    def step(self, actions):
        """Move every UAV; `actions` maps each live agent to a move 0..3.

        Returns (observations, rewards, terminations, truncations, infos), dicts keyed by agent."""
        if not self.agents:
            raise RuntimeError("uavbs_v0: the episode has ended (t = T, all UAVs landed)" if self._started
                               else "uavbs_v0: call reset() before step()")
        possible = self.possible_agents
        act = self._actions
        if not isinstance(actions, dict) or len(actions) != len(possible):
            self._refuse(actions)
        try:
            for i, agent in enumerate(possible):
                a = actions[agent]
                if type(a) is not int or not 0 <= a <= 3:
                    a = as_action(agent, a, self.world.n_actions)
                act[0, i] = a
        except KeyError:
            self._refuse(actions)  # same size but another key: name what is wrong
        world = self.world
        out = world.step(act)
        t = world.t
        pos = world.state.pos[0]
        self._cells[t] = pos
        rew = out.reward[0].tolist()
        infos = self._info.step(out)
        obs = self._observe(infos)
        agents = self.agents
        done = t >= self.scenario.flight_time
        result = ({a: obs[i] for i, a in enumerate(agents)},
                  {a: rew[i] for i, a in enumerate(agents)},
                  dict(self._true if done else self._false),
                  dict(self._false),
                  {a: infos[i] for i, a in enumerate(agents)})
        if done:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return result

    def _refuse(self, actions):
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict agent -> move, got {type(actions).__name__}")
        unknown = [a for a in actions if a not in self._index]
        if unknown:
            raise KeyError(f"unknown agent(s) {unknown} in actions; agents are {self.possible_agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise KeyError(f"no action for live agent(s) {missing}: every UAV moves at every step")
        raise KeyError(f"actions must hold exactly the agents {self.agents}, got {list(actions)}")

    def state(self) -> np.ndarray:
        """float32 [2 N + 1]: every UAV's (x / (W-1), y / (H-1)) in index order, then t / T."""
        return self.world.global_state()[0]

    # ------------------------------------------------------------------ rendering
    def trajectory(self) -> np.ndarray:
        """int [t + 1, N, 2]: the cells visited so far in this episode (entry 0: the landing cells)."""
        return self._cells[: self.world.t + 1].copy()

    def render(self):
        """"rgb_array": an RGB uint8 array [h, w, 3] of the map with the trajectories so far;
        "human": draws into a matplotlib window (returns None); no render_mode: warns, returns None."""
        if self.render_mode is None:
            warnings.warn("uavbs_v0.render() called without a render_mode; pass render_mode='rgb_array' "
                          "or 'human' to the constructor", stacklevel=2)
            return None
        return self._renderer.draw(self._cells, self.world.t, self._started)

    def close(self):
        self._renderer.close()


def parallel_env(**kwargs) -> raw_env:
    """The ParallelEnv (no wrappers: `raw_env` checks its inputs itself, and wrappers cost speed)."""
    return raw_env(**kwargs)


def env(**kwargs):
    """The AEC form: `parallel_to_aec(raw_env(...))` with PettingZoo's usual wrappers."""
    aec = parallel_to_aec(raw_env(**kwargs))
    aec = wrappers.AssertOutOfBoundsWrapper(aec)
    return wrappers.OrderEnforcingWrapper(aec)
