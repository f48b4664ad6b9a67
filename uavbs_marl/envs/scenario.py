"""The scenario: grid, users, obstacles, radio and rewards. Everything the world needs, as data.

A Scenario is immutable once built and validated; all derived arrays (shadowing, gains, expected
rates, distances home) are computed from it on demand and cached. It loads from and saves to TOML
(the ``[scenario]`` table of an experiment file), and its defaults are the paper's (SPAWC 2018, Fig. 2).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from functools import cached_property, lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from .. import checkpoint, resources
from ..validation import (
    MAX_COORDINATE,
    ConfigError,
    Rule,
    absent_values,
    boolean,
    check_float,
    check_int,
    check_keys,
    check_points,
    dump_toml,
    float_in,
    int_in,
    one_of,
    param,
    points,
    read_toml,
    text,
)
from .channel import (
    AL_HOURANI_PRESETS,
    elevation_deg,
    excess_factor,
    expected_rate,
    interference_tables,
    large_scale_gain,
    los_mixture_rate,
    los_probability,
)
from .energy import Energy, check_budget, check_energy
from .shadow import ground_segments_cross_boxes, shadow_map

UNREACHABLE = 1 << 30
LINKS = ("orthogonal", "shared")
ROUTE_ENDS = ("loop", "bounce")
CHANNELS = ("deterministic", "al_hourani")
MAX_WAYPOINTS = 4096


def _check_routes(name, value):
    if not isinstance(value, (list, tuple)):
        raise ConfigError(name, value, "must be a list with one list of [x, y] waypoints per user (or [])")
    return [[list(map(float, p)) for p in check_points(f"{name}[{k}]", r, 2, "x, y", MAX_WAYPOINTS)]
            for k, r in enumerate(value)]
# Counts of the list fields (the size of the maps they make is checked by `resources.check_scenario`).
MAX_USERS = 4096
MAX_OBSTACLES = 4096
MAX_UAVS = 64

# P/N for the paper scenario. The paper does not give it (nor the cell length). With cells of 1 m
# (H = 20 m is then the dominant part of every distance, as in the figure's geometry), the value is
# chosen so that the exact optimum of the expected mean sum rate over the 50-step flight is 1.40
# bit/s/Hz: just above the 1.35-1.37 plateau of the Q-net curve in Fig. 3 (bisection on P/N, in
# dB to two decimals). At this value a random flight with the safety controller earns about 0.77,
# the level of the dip in Fig. 3's first episodes.
# `tests/test_channel.py::test_paper_calibration` recomputes the optimum from this number.
PAPER_SNR_DB = 23.52


# A closed flight on a grid has an even number of moves, and the UAV must be able to leave and come
# back at least once: T must be even and >= 2. One message for every bad T, so that it states the
# whole rule (a bare range check would tell T = 0 that 1 is allowed).
_FLIGHT_TIME_RULE = ("must be an even integer in [2, 1000000] (a flight that starts and ends on the landing "
                     "cell makes an even number of moves)")


def _check_flight_time(name, value):
    try:
        t = check_int(name, value, 2, 1_000_000)
    except ConfigError:
        raise ConfigError(name, value, _FLIGHT_TIME_RULE) from None
    if t % 2:
        raise ConfigError(name, value, _FLIGHT_TIME_RULE)
    return t


def _check_users(name, value):
    rows = check_points(name, value, 2, "x, y", MAX_USERS)
    if len(rows) == 0:
        raise ConfigError(name, value, "must hold at least one user")
    return rows


def _check_landing(name, value):
    rows = check_points(name, value, 2, "x, y", MAX_UAVS)
    if len(rows) == 0:
        raise ConfigError(name, value, "must hold at least one cell (one per UAV)")
    for i, (x, y) in enumerate(rows):
        if not (float(x).is_integer() and float(y).is_integer()):
            raise ConfigError(f"{name}[{i}]", [x, y], "must be integer cell indices")
    return rows


# Keys written only where they differ from their default (the options of issue 43): the paper's tables, and with
# them the config files, checkpoints' signatures, tables' digests and the references' cache keys, stay what they were.
OPTIONAL_KEYS = {"hover": False, "energy": None}


@dataclass(frozen=True, eq=False)
class Scenario:
    """A UAV base-station scenario. Lengths of the grid are in cells, heights and `cell_size` in metres.

    Attributes:
        width, height: grid size in cells; cell (i, j) spans [i, i+1] x [j, j+1].
        cell_size: length of a cell side in metres.
        altitude: the UAVs' constant flight altitude H in metres.
        flight_time: T, the number of moves in an episode.
        users: float array [K, 2], ground positions in grid units.
        obstacles: float array [M, 5] of (x0, y0, x1, y1, height): footprint in grid units, height in
            metres. An obstacle at least as tall as the altitude blocks the cells whose centres lie in
            its footprint; a lower one only shadows.
        landing: int array [N, 2], the cell each UAV starts from and must land on.
        snr_db: P/N in dB (transmit power over noise power, at 1 m).
        pathloss_exponent: alpha.
        shadow_attenuation: beta in the shadow (1 elsewhere).
        rayleigh_scale: sigma of the Rayleigh fading X.
        fading: draw X per link and step; if false, the reward uses the rate's expectation over X.
        boundary_penalty, safety_penalty, collision_penalty: subtracted from the reward per event.
        links: "orthogonal" (the paper: every UAV-user link on its own channel) or "shared" (every UAV
            transmits on one band: a served user's rate is log2(1 + SINR), the other transmitting
            UAVs' received powers adding to the noise; `envs.world` states the formula).
        idle_transmit: with shared links, whether a UAV serving no user still transmits (and
            interferes). Default false: a base station with nobody to serve is silent.
        routes: moving users. Empty (default): every user stands at `users`. Else one list of
            waypoints per user ([] for a user who stands): user k walks the polyline users[k],
            routes[k][0], routes[k][1], ... at `user_speed` cells per step, and at its end either
            goes on around the closed polygon back to users[k] ("loop") or turns back ("bounce").
            Positions are fixed functions of t, so (x, y, t) stays the state.
        channel: "deterministic" (the paper: beta where an obstacle cuts the line of sight, eq. 5) or
            "al_hourani" (probabilistic line of sight, Al-Hourani et al. 2014: a link is in line of sight with
            probability P_LoS(theta) of its elevation angle, drawn per link and step, and its gain is P/N d^-alpha
            10^(-eta_LoS/10) or 10^(-eta_NLoS/10); the obstacles still block flight, their shadow is replaced by
            the statistics). `envs.channel` states the formulas.
        los_preset: with channel "al_hourani", the built-up setting of (a, b, eta_LoS, eta_NLoS)
            (`envs.channel.AL_HOURANI_PRESETS`, named like ITU-R P.1410's presets of the city family).
    """

    width: int = param(15, int_in(2, 4096), "grid cells along x")
    height: int = param(15, int_in(2, 4096), "grid cells along y")
    # Lengths are bounded so every distance, gain and line-of-sight parameter stays a finite float
    # (altitude / cell_size is the UAV's height in cells; d >= altitude, and d^-alpha <= 0.1^-10).
    cell_size: float = param(1.0, float_in(0.001, 100_000.0), "length of a cell side in metres")
    altitude: float = param(20.0, float_in(0.1, 100_000.0), "flight altitude H in metres (paper: 20)")
    flight_time: int = param(50, Rule(_check_flight_time, "even integer in [2, 1000000]"), "T, moves per episode (paper: 50)")
    users: np.ndarray = param(np.array([[5.0, 12.0], [12.0, 8.0]]), Rule(_check_users, f"list of [x, y], 1 to {MAX_USERS}; on the map"),
                              "ground positions of the K users, grid units")
    obstacles: np.ndarray = param(np.array([[9.0, 3.0, 11.0, 7.0, 20.0]]),
                                  points(5, "x0, y0, x1, y1, height", max_rows=MAX_OBSTACLES,
                                         more=f"footprint on the map, x0 < x1, y0 < y1, 0 < height <= {MAX_COORDINATE:g} m"),
                                  "cuboids: footprint in grid units, height in metres")
    landing: np.ndarray = param(np.array([[0, 0]]), Rule(_check_landing, f"list of [x, y] integer cells, 1 to {MAX_UAVS}; free, distinct"),
                                "start and landing cell of each UAV (their number is N)")
    snr_db: float = param(PAPER_SNR_DB, float_in(-200.0, 300.0), "P/N in dB (calibrated, see PAPER_SNR_DB)")
    pathloss_exponent: float = param(2.0, float_in(0.0, 10.0), "alpha (paper: 2)")
    shadow_attenuation: float = param(0.01, float_in(0.0, 1.0, lo_open=True), "beta in the shadow (paper: 0.01)")
    rayleigh_scale: float = param(1.0, float_in(0.0, 100.0), "sigma of the Rayleigh fading X (paper: 1)")
    fading: bool = param(True, boolean(), "draw X per link and step; false: rewards use the expected rate")
    boundary_penalty: float = param(1.0, float_in(0.0, 1e6), "subtracted for a move off the grid or into an obstacle")
    safety_penalty: float = param(1.0, float_in(0.0, 1e6), "subtracted when the safety controller overrides a move")
    collision_penalty: float = param(1.0, float_in(0.0, 1e6), "subtracted from both UAVs in one cell in flight")
    name: str = param("paper", text(), "label of the scenario (run directory names)")
    links: str = param("orthogonal", one_of(*LINKS),
                       "orthogonal: each UAV-user link on its own channel (paper); shared: one band, rate "
                       "log2(1 + SINR) with the other transmitting UAVs as interference (association max_snr)")
    idle_transmit: bool = param(False, boolean(), "shared links: a UAV serving no user still transmits "
                                "(false: it is silent and does not interfere)")
    routes: list = param([], Rule(_check_routes, f"[] or one list of [x, y] waypoints per user (up to "
                                                 f"{MAX_WAYPOINTS}), on the map and outside obstacles"),
                         "moving users: waypoints per user, walked from the user's position ([] : stands)")
    user_speed: float = param(0.0, float_in(0.0, 1e6), "moving users: cells walked per step along the route")
    route_end: str = param("loop", one_of(*ROUTE_ENDS),
                           "moving users at the route's end: loop (back to the start) or bounce (turn back)")
    channel: str = param("deterministic", one_of(*CHANNELS),
                         "line of sight: deterministic, the obstacles' exact shadow (beta; paper); al_hourani, "
                         "in line of sight with probability P_LoS(elevation) (Al-Hourani et al. 2014), drawn per "
                         "link and step, excess losses eta_LoS / eta_NLoS instead of beta")
    los_preset: str = param("urban", one_of(*AL_HOURANI_PRESETS),
                            "channel al_hourani: the built-up setting of (a, b, eta_LoS, eta_NLoS), named like "
                            "ITU-R P.1410's presets")
    hover: bool = param(False, boolean(), "adds action 4, stay: the UAV hovers in place for a step (false: the "
                        "paper's UAV always moves)")
    # The [energy] table of an experiment file (`envs.energy.Energy`); None: no energy model. Not a key of
    # [scenario]: `config` moves the [energy] table here (a scenario file may give it as [scenario.energy]).
    energy: Energy | None = param(None, Rule(check_energy, "the [energy] table"), "propulsion energy ([energy])")

    # ------------------------------------------------------------------ construction and checks
    def __post_init__(self):
        d = self.to_dict()
        _validate(d)
        # Refuse a scenario whose maps would not fit, before computing any (the geometry checks below
        # already need the free mask and the distances home).
        resources.check_scenario_size(d["width"], d["height"], len(d["users"]), len(d["obstacles"]),
                                      len(d["landing"]))
        object.__setattr__(self, "users", np.array(d["users"], dtype=np.float64).reshape(-1, 2))
        object.__setattr__(self, "obstacles", np.array(d["obstacles"], dtype=np.float64).reshape(-1, 5))
        object.__setattr__(self, "landing", np.array(d["landing"], dtype=np.int64).reshape(-1, 2))
        object.__setattr__(self, "routes", [list(map(list, r)) for r in d["routes"]])
        object.__setattr__(self, "energy", check_energy("scenario.energy", self.energy))
        for name in ("cell_size", "altitude", "snr_db", "user_speed", "pathloss_exponent", "shadow_attenuation",
                     "rayleigh_scale", "boundary_penalty", "safety_penalty", "collision_penalty"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for arr in (self.users, self.obstacles, self.landing):
            arr.setflags(write=False)
        _validate_geometry(self)
        check_budget(self)

    @classmethod
    def paper(cls) -> Scenario:
        """The scenario of Fig. 2: 15 x 15 cells, two users, one obstacle, start and landing at (0, 0)."""
        return cls()

    @classmethod
    def from_dict(cls, data: dict[str, Any], section: str = "scenario") -> Scenario:
        """Build from a TOML-style table, refusing unknown keys and bad values with a clear message."""
        check_keys(section, data, [f.name for f in fields(cls)])
        try:
            return cls(**data)
        except ConfigError as err:
            if section != "scenario" and err.field.startswith("scenario."):
                raise ConfigError(section + err.field[len("scenario"):], err.value, err.allowed) from None
            raise

    def to_dict(self) -> dict[str, Any]:
        """Plain Python values (lists, floats), as written to TOML; `OPTIONAL_KEYS` only where they are not their
        default (`energy` as its table)."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in OPTIONAL_KEYS:
                if v != OPTIONAL_KEYS[f.name]:
                    out[f.name] = v.to_dict() if isinstance(v, Energy) else v
                continue
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
        return out

    @classmethod
    def load(cls, path: str | Path) -> Scenario:
        """Read the ``[scenario]`` table of a TOML file (a scenario file or a whole experiment config)."""
        data = read_toml(path, "scenario file")
        if "scenario" not in data:
            raise ConfigError("scenario", None, f"{path} has no [scenario] table")
        return cls.from_dict(data["scenario"])

    def save(self, path: str | Path) -> None:
        """Write as a TOML file with one ``[scenario]`` table; `Scenario.load` reads it back exactly."""
        Path(path).write_text(dump_toml({"scenario": self.to_dict()}))

    def replace(self, **changes) -> Scenario:
        return replace(self, **changes)

    @cached_property
    def expected(self) -> Scenario:
        """This scenario without fading (expected rates), built once: its derived maps, the interference
        tables above all, are then computed once however often the solvers ask for them."""
        return self.replace(fading=False) if self.fading else self

    def with_n_uavs(self, n_uavs: int) -> Scenario:
        """The same scenario flown by `n_uavs` UAVs.

        The rule: the first min(n, N) landing cells are kept; further UAVs land on the free cells
        nearest (by flight distance, then x, then y) to the first landing cell that no UAV uses yet.
        """
        n_uavs = check_int("n_uavs", n_uavs, 1, MAX_UAVS)
        if n_uavs == self.n_uavs:
            return self
        cells = [tuple(c) for c in self.landing[:n_uavs].tolist()]
        if n_uavs > len(cells):
            dist = self.distances_from(tuple(self.landing[0]))
            xs, ys = np.nonzero(dist < UNREACHABLE)
            order = np.lexsort((ys, xs, dist[xs, ys]))  # by distance, then x, then y
            for x, y in zip(xs[order].tolist(), ys[order].tolist()):
                if len(cells) == n_uavs:
                    break
                if (x, y) not in cells:
                    cells.append((x, y))
            if len(cells) < n_uavs:
                raise ConfigError("n_uavs", n_uavs, f"must be at most the {len(cells)} reachable free cells")
        return replace(self, landing=np.array(cells, dtype=np.int64))

    @classmethod
    def random(
        cls,
        width: int = 30,
        height: int = 30,
        n_users: int = 4,
        n_obstacles: int = 4,
        seed: int = 0,
        n_uavs: int = 1,
        flight_time: int | None = None,
        max_obstacle_side: int = 5,
        **radio: Any,
    ) -> Scenario:
        """A seeded random scenario: obstacles of 1..max_obstacle_side cells a side, as tall as the
        altitude; users anywhere on the ground outside obstacles; the first UAV lands on the first
        free cell of the bottom row, further ones by the rule of `with_n_uavs`.

        flight_time defaults to twice the flight distance to the farthest free cell (so every cell
        can be visited and the UAV still returns). All free cells are kept connected.
        """
        width = check_int("width", width, 2, 4096)
        height = check_int("height", height, 2, 4096)
        n_users = check_int("n_users", n_users, 1, MAX_USERS)
        n_obstacles = check_int("n_obstacles", n_obstacles, 0, MAX_OBSTACLES)
        seed = check_int("seed", seed)
        max_obstacle_side = check_int("max_obstacle_side", max_obstacle_side, 1, 4096)
        n_uavs = check_int("n_uavs", n_uavs, 1, MAX_UAVS)
        resources.check_scenario_size(width, height, n_users, n_obstacles, n_uavs)  # before drawing any layout
        # An obstacle is narrower than the map, so that a way around it can exist.
        side_x, side_y = min(max_obstacle_side, width - 1), min(max_obstacle_side, height - 1)
        rng = np.random.default_rng(seed)
        altitude = check_float("altitude", radio.pop("altitude", 20.0), 0.1, 100_000.0)
        for _attempt in range(1000):
            obstacles = []
            for _ in range(n_obstacles):
                w = int(rng.integers(1, side_x + 1))
                h = int(rng.integers(1, side_y + 1))
                x0 = int(rng.integers(0, width - w + 1))
                y0 = int(rng.integers(0, height - h + 1))
                obstacles.append([x0, y0, x0 + w, y0 + h, altitude])
            obs = np.array(obstacles, dtype=np.float64).reshape(-1, 5)
            free = free_cells(width, height, obs, altitude)
            landing = [(x, y) for y in range(height) for x in range(width) if free[x, y]][:1]
            if not landing:
                continue
            reach = flight_distances(free, landing[0])
            if (reach[free] >= UNREACHABLE).any():
                continue  # an enclosed pocket of free cells: draw again
            users = []
            while len(users) < n_users:
                p = rng.uniform([0, 0], [width, height])
                if not in_footprint(p, obs):
                    users.append(p.tolist())
            if flight_time is None:
                t = 2 * int(reach[free].max())
                flight_time_ = max(t, 2)
            else:
                flight_time_ = flight_time
            one = cls(width=width, height=height, altitude=altitude, flight_time=flight_time_,
                      users=np.array(users), obstacles=obs, landing=np.array(landing),
                      name=f"random{width}x{height}_k{n_users}_m{n_obstacles}_s{seed}", **radio)
            return one.with_n_uavs(n_uavs)  # further UAVs by the same rule as everywhere
        raise ConfigError("n_obstacles", n_obstacles, "too many obstacles: no connected layout was found")

    # ------------------------------------------------------------------ derived quantities
    @property
    def n_uavs(self) -> int:
        return len(self.landing)

    @property
    def battery(self) -> bool:
        """Whether the UAVs fly on a battery ([energy] budget_j > 0)."""
        return self.energy is not None and self.energy.budget_j > 0

    @property
    def n_users(self) -> int:
        return len(self.users)

    @cached_property
    def free_mask(self) -> np.ndarray:
        """bool [width, height]: cells a UAV may occupy (not inside an obstacle as tall as the altitude)."""
        m = free_cells(self.width, self.height, self.obstacles, self.altitude)
        m.setflags(write=False)
        return m

    def distances_from(self, cell) -> np.ndarray:
        """int [W, H]: moves from `cell` to every cell over the free ones."""
        return flight_distances(self.free_mask, cell)

    @cached_property
    def distance_home(self) -> np.ndarray:
        """int [N, width, height]: moves from each cell to UAV n's landing cell over free cells."""
        d = np.stack([self.distances_from(tuple(c)) for c in self.landing]).astype(np.int32)
        d.setflags(write=False)
        return d

    def shadow_map(self) -> np.ndarray:
        """bool [K, width, height]: True where cell (x, y) has no line of sight to user k."""
        return self._shadow.copy()

    @cached_property
    def _shadow(self) -> np.ndarray:
        return shadow_map(self.width, self.height, self.cell_size, self.altitude, self.users, self.obstacles)

    def distance_map(self) -> np.ndarray:
        """float [K, width, height]: UAV-user distance d_k in metres (eq. 4) from each cell centre."""
        cx = (np.arange(self.width) + 0.5)[None, :, None]
        cy = (np.arange(self.height) + 0.5)[None, None, :]
        dx = (cx - self.users[:, 0, None, None]) * self.cell_size
        dy = (cy - self.users[:, 1, None, None]) * self.cell_size
        return np.sqrt(self.altitude**2 + dx**2 + dy**2)

    @cached_property
    def gain_map(self) -> np.ndarray:
        """float [K, width, height]: the large-scale gain P/N d^-alpha beta (the SNR without fading). With channel
        al_hourani its mean over the line of sight, P_LoS g_LoS + (1 - P_LoS) g_NLoS (`los_maps`): what association
        by the best gain compares, a number of the cell and the user as with the deterministic channel."""
        if self.channel == "al_hourani":
            p, g_los, g_nlos = self.los_maps
            g = p * g_los + (1.0 - p) * g_nlos
        else:
            g = large_scale_gain(self.snr_db, self.distance_map(), self.pathloss_exponent, self._shadow,
                                 self.shadow_attenuation)
        g.setflags(write=False)
        return g

    @property
    def los(self) -> bool:
        """Whether line of sight is a random draw per link and step (channel al_hourani)."""
        return self.channel == "al_hourani"

    @cached_property
    def los_maps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(P_LoS, g_LoS, g_NLoS), each float [K, width, height], with channel al_hourani: the probability of line of
        sight at the elevation angle from user k to the cell's centre at the altitude, and the large-scale gains
        P/N d^-alpha 10^(-eta/10) in and out of line of sight (`envs.channel`)."""
        a, b, eta_los, eta_nlos = AL_HOURANI_PRESETS[self.los_preset]
        d = self.distance_map()
        horizontal = np.sqrt(np.maximum(d * d - self.altitude**2, 0.0))
        p = los_probability(elevation_deg(self.altitude, horizontal), a, b)
        free_space = large_scale_gain(self.snr_db, d, self.pathloss_exponent, np.zeros(d.shape, bool), 1.0)
        maps = (p, free_space * excess_factor(eta_los), free_space * excess_factor(eta_nlos))
        for m in maps:
            m.setflags(write=False)
        return maps

    def expected_rate_map(self) -> np.ndarray:
        """float [K, width, height]: E[R_k] over the fading, bit/s/Hz, from each cell centre."""
        return self._expected_rate.copy()

    @cached_property
    def _expected_rate(self) -> np.ndarray:
        sigma = self.rayleigh_scale
        if self.los:  # the mixture of the two states' expectations over the fading: exact
            return los_mixture_rate(*self.los_maps, sigma)
        return expected_rate(self.gain_map, sigma)

    # ------------------------------------------------------------------ moving users
    @property
    def moving(self) -> bool:
        """Some user walks a route (routes given and user_speed > 0)."""
        return self.user_speed > 0 and any(len(r) for r in self.routes)

    def user_positions(self) -> np.ndarray:
        """float [T + 1, K, 2]: every user's position at t = 0..T (static users: `users` throughout)."""
        return self._positions.copy()

    @cached_property
    def _positions(self) -> np.ndarray:
        T = self.flight_time
        pos = np.repeat(self.users[None], T + 1, axis=0)
        for k, route in enumerate(self.routes):
            if len(route) and self.user_speed > 0:
                pos[:, k] = walk(np.vstack([self.users[k], route]), self.user_speed * np.arange(T + 1), self.route_end)
        pos.setflags(write=False)
        return pos

    @cached_property
    def _step_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """(gain, expected rate), each [T, K, W, H]: the maps of step t (0-based), the users where they
        are when the UAVs arrive, at t + 1. Line of sight exactly per position (the segment-box test),
        once per distinct position of a user."""
        T, K = self.flight_time, self.n_users
        gain = np.empty((T, K, self.width, self.height))
        cache: dict = {}
        positions = self._positions[1:]
        for t in range(T):
            for k in range(K):
                key = tuple(positions[t, k].tolist())
                if key not in cache:
                    cache[key] = self.replace(users=positions[t, k][None], routes=[]).gain_map[0]
                gain[t, k] = cache[key]
        rate = expected_rate(gain, self.rayleigh_scale)
        gain.setflags(write=False)
        rate.setflags(write=False)
        return gain, rate

    def step_gain_map(self) -> np.ndarray:
        """float [T, K, W, H]: the large-scale gains of step t (users at t + 1); static users: gain_map."""
        if not self.moving:
            return np.broadcast_to(self.gain_map, (self.flight_time,) + self.gain_map.shape)
        return self._step_maps[0]

    def step_expected_rate_map(self) -> np.ndarray:
        """float [T, K, W, H]: the expected rates of step t (users at t + 1); static: expected_rate_map."""
        if not self.moving:
            return np.broadcast_to(self._expected_rate, (self.flight_time,) + self._expected_rate.shape)
        return self._step_maps[1]

    @cached_property
    def interference_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, M), each [K, W, H, Q]: the tables of the expected rate under shared links
        (`envs.channel.interference_tables`): a user served from cell c with interferers in cells
        c_j gets sum_q A[k, c, q] prod_j M[k, c_j, q] bit/s/Hz on average over every link's fading."""
        a, m = interference_tables(self.gain_map, self.rayleigh_scale)
        a.setflags(write=False)
        m.setflags(write=False)
        return a, m

    def __repr__(self) -> str:
        return (f"Scenario(name={self.name!r}, {self.width}x{self.height} cells of {self.cell_size} m, "
                f"H={self.altitude} m, T={self.flight_time}, K={self.n_users} users, "
                f"M={len(self.obstacles)} obstacles, N={self.n_uavs} UAVs, P/N={self.snr_db} dB)")

    def __eq__(self, other) -> bool:
        return isinstance(other, Scenario) and self.to_dict() == other.to_dict()

    __hash__ = None  # mutable-looking arrays inside: not hashable


# ---------------------------------------------------------------------- helpers
def walk(polyline: np.ndarray, distance: np.ndarray, end: str) -> np.ndarray:
    """Points [len(distance), 2] at the given distances along the polyline [P, 2] (P >= 2), which is
    closed back to its first point ("loop") or walked back and forth ("bounce")."""
    pts = np.asarray(polyline, dtype=np.float64)
    if end == "loop":
        pts = np.vstack([pts, pts[:1]])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    length = seg.sum()
    if length == 0:
        return np.repeat(pts[:1], len(distance), axis=0)
    s = np.asarray(distance, dtype=np.float64)
    if end == "loop":
        s = np.mod(s, length)
    else:
        s = np.mod(s, 2 * length)
        s = np.where(s > length, 2 * length - s, s)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    frac = np.where(seg[i] > 0, (s - cum[i]) / np.where(seg[i] > 0, seg[i], 1.0), 0.0)
    return pts[i] + frac[:, None] * (pts[i + 1] - pts[i])


def free_cells(width, height, obstacles, altitude) -> np.ndarray:
    """bool [W, H]: the cells whose centre no obstacle as tall as the altitude covers."""
    cx = (np.arange(width) + 0.5)[:, None]
    cy = (np.arange(height) + 0.5)[None, :]
    free = np.ones((width, height), dtype=bool)
    for x0, y0, x1, y1, h in np.asarray(obstacles).reshape(-1, 5):
        if h >= altitude:
            free &= ~((cx > x0) & (cx < x1) & (cy > y0) & (cy < y1))
    return free


def flight_distances(free: np.ndarray, cell) -> np.ndarray:
    """int [W, H]: moves from `cell` to every cell over the free ones (UNREACHABLE where there is no way)."""
    free = np.ascontiguousarray(free, dtype=bool)
    return _flight_distances(free.shape, free.tobytes(), int(cell[0]), int(cell[1])).copy()  # (the cache's own: read-only)


@lru_cache(maxsize=1024)
def _flight_distances(shape: tuple[int, int], free_bytes: bytes, x0: int, y0: int) -> np.ndarray:
    """flight_distances, once per map and cell: every Scenario built (each replace, each config loaded) checks its
    way home, and a report builds hundreds of one map (a Python BFS: 6 ms on 30 x 30)."""
    w, h = shape
    free = np.frombuffer(free_bytes, dtype=bool).reshape(shape)
    dist = np.full((w, h), UNREACHABLE, dtype=np.int64)
    if free[x0, y0]:
        _breadth_first(free, x0, y0, dist)
    dist.setflags(write=False)
    return dist


@njit(cache=True)
def _breadth_first(free, x0, y0, dist):
    """The moves from (x0, y0) to every free cell it reaches, into `dist` (UNREACHABLE elsewhere): a breadth-first
    search, compiled (a 2,048 x 2,048 map: 12 s in Python, on load, before any resource check could refuse it)."""
    w, h = free.shape
    queue = np.empty(w * h, dtype=np.int64)  # each cell enters once, as x * h + y
    dist[x0, y0] = 0
    queue[0] = x0 * h + y0
    head, tail = 0, 1
    while head < tail:
        x, y = queue[head] // h, queue[head] % h
        head += 1
        d = dist[x, y] + 1
        for k in range(4):
            nx = x + (0, 1, 0, -1)[k]
            ny = y + (1, 0, -1, 0)[k]
            if 0 <= nx < w and 0 <= ny < h and free[nx, ny] and dist[nx, ny] == UNREACHABLE:
                dist[nx, ny] = d
                queue[tail] = nx * h + ny
                tail += 1


def in_footprint(p, obstacles) -> bool:
    """Whether ground point p lies in (or on the edge of) an obstacle's footprint, whatever its height."""
    return any(x0 <= p[0] <= x1 and y0 <= p[1] <= y1 for x0, y0, x1, y1, _ in obstacles)


def inside_footprint(points: np.ndarray, footprints: np.ndarray, chunk: int = 512) -> np.ndarray:
    """bool [n]: whether each ground point [n, 2] lies strictly inside (not on the edge of) some footprint
    (x0, y0, x1, y1) of [M, 4], whatever the obstacle's height. In numpy, `chunk` points at a time (memory
    chunk x M); a route's many waypoints go through the compiled `shadow.ground_segments_cross_boxes` instead."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    out = np.zeros(len(points), dtype=bool)
    if len(footprints):
        x0, y0, x1, y1 = (np.asarray(footprints, dtype=np.float64)[None, :, i] for i in range(4))
        for a in range(0, len(points), chunk):
            x, y = points[a:a + chunk, :1], points[a:a + chunk, 1:]
            out[a:a + chunk] = ((x0 < x) & (x < x1) & (y0 < y) & (y < y1)).any(axis=1)
    return out


def _validate(d: dict[str, Any]) -> None:
    """Field-by-field checks (types, signs, finiteness, ranges): each field's own rule."""
    for f in fields(Scenario):
        f.metadata["check"]("scenario." + f.name, d.get(f.name, OPTIONAL_KEYS.get(f.name)))


def _validate_geometry(sc: Scenario) -> None:
    """Checks that need several fields together: everything on the map, users and waypoints outside the obstacles,
    walks that cross none, a way home in time. Vectorised (the waypoint and walk tests compiled,
    `shadow.ground_segments_cross_boxes`), with the verdict and the message of the first bad item in the order the
    fields are read: users, obstacles, then route by route its waypoints and then its walks, then the landing cells."""
    s = "scenario."
    W, H = sc.width, sc.height
    on_map = f"must lie on the map: 0 <= x <= {W}, 0 <= y <= {H}"
    users, obstacles = sc.users, sc.obstacles
    bad = ~((users[:, 0] >= 0) & (users[:, 0] <= W) & (users[:, 1] >= 0) & (users[:, 1] <= H))
    if bad.any():
        i = int(np.argmax(bad))
        raise ConfigError(f"{s}users[{i}]", users[i].tolist(), on_map)
    x0, y0, x1, y1, h = obstacles.T
    bad_box = ~((x0 >= 0) & (x0 < x1) & (x1 <= W) & (y0 >= 0) & (y0 < y1) & (y1 <= H))
    bad = bad_box | ~(h > 0)
    if bad.any():
        i = int(np.argmax(bad))
        if bad_box[i]:
            raise ConfigError(f"{s}obstacles[{i}]", obstacles[i].tolist(),
                              f"footprint must lie on the map with x0 < x1, y0 < y1: "
                              f"0 <= x0 < x1 <= {W}, 0 <= y0 < y1 <= {H}")
        raise ConfigError(f"{s}obstacles[{i}]", obstacles[i].tolist(), "height must be > 0 metres")
    footprints = obstacles[:, :4]
    inside = inside_footprint(users, footprints)
    if inside.any():
        i = int(np.argmax(inside))
        raise ConfigError(f"{s}users[{i}]", users[i].tolist(), "must not lie inside an obstacle (a user stands on the "
                          "ground outside every footprint, as a route's waypoints do)")
    if sc.routes and len(sc.routes) != sc.n_users:
        raise ConfigError(f"{s}routes", sc.routes, f"must hold one list of waypoints per user ({sc.n_users}), or be []")
    if any(len(r) for r in sc.routes):
        _validate_routes(sc, footprints, on_map)
    _validate_landing(sc)


def _validate_routes(sc: Scenario, footprints: np.ndarray, on_map: str) -> None:
    """Every waypoint on the map and outside every obstacle, and no walk across one: all routes' waypoints and walks
    tested at once, the first bad one of the first bad route reported."""
    s = "scenario."
    W, H = sc.width, sc.height
    lengths = np.array([len(r) for r in sc.routes])
    points = np.array([p for r in sc.routes for p in r], dtype=np.float64).reshape(-1, 2)
    first = np.concatenate([[0], np.cumsum(lengths)])  # route k's waypoints: points[first[k]:first[k + 1]]
    off = ~((points[:, 0] >= 0) & (points[:, 0] <= W) & (points[:, 1] >= 0) & (points[:, 1] <= H))
    inside = ground_segments_cross_boxes(points, points, footprints)
    # the walks: user k's position, its waypoints, and (loop) back to its position
    loop = sc.route_end == "loop"
    starts, ends, owner = [], [], []
    for k, n in enumerate(lengths.tolist()):
        if n:
            path = np.vstack([sc.users[k][None], points[first[k]:first[k + 1]]] + ([sc.users[k][None]] if loop else []))
            starts.append(path[:-1])
            ends.append(path[1:])
            owner.append(np.full(len(path) - 1, k))
    starts, ends, owner = np.concatenate(starts), np.concatenate(ends), np.concatenate(owner)
    crossing = ground_segments_cross_boxes(starts, ends, footprints)
    bad_point = off | inside
    bad_routes = set(np.repeat(np.arange(len(lengths)), lengths)[bad_point].tolist()) | set(owner[crossing].tolist())
    if not bad_routes:
        return
    k = min(bad_routes)
    route = sc.routes[k]
    mine = bad_point[first[k]:first[k + 1]]
    if mine.any():
        i = int(np.argmax(mine))
        p = list(route[i])  # as given (the message shows the user's numbers)
        if off[first[k] + i]:
            raise ConfigError(f"{s}routes[{k}][{i}]", p, on_map)
        raise ConfigError(f"{s}routes[{k}][{i}]", p, "must not lie inside an obstacle")
    j = int(np.argmax(crossing & (owner == k)))
    raise ConfigError(f"{s}routes[{k}]", route,
                      f"the walk from {starts[j].tolist()} to {ends[j].tolist()} crosses an obstacle")


def _validate_landing(sc: Scenario) -> None:
    """Shared links only with standing users; every landing cell on the grid, free, its own, and not walled in."""
    s = "scenario."
    if sc.los and (sc.moving or sc.links == "shared"):
        raise ConfigError(f"{s}channel", sc.channel, "must be \"deterministic\" with moving users or shared links "
                          "(the probabilistic line of sight is for standing users on orthogonal links)")
    if not sc.los and sc.los_preset != "urban":
        raise ConfigError(f"{s}los_preset", sc.los_preset, "is read with channel = \"al_hourani\" only: set that, "
                          "or leave los_preset out (the deterministic channel has no preset)")
    if sc.moving and sc.links == "shared":
        raise ConfigError(f"{s}links", sc.links, "must be \"orthogonal\" with moving users (shared links with "
                          "routes are not supported yet)")
    seen = set()
    for i, (x, y) in enumerate(sc.landing.tolist()):
        if not (0 <= x < sc.width and 0 <= y < sc.height):
            raise ConfigError(f"{s}landing[{i}]", [x, y],
                              f"must be a cell of the grid: 0 <= x < {sc.width}, 0 <= y < {sc.height}")
        if not sc.free_mask[x, y]:
            raise ConfigError(f"{s}landing[{i}]", [x, y], "must not lie inside an obstacle")
        if (x, y) in seen:
            raise ConfigError(f"{s}landing[{i}]", [x, y], "must differ from the other UAVs' landing cells")
        seen.add((x, y))
    for i, (x, y) in enumerate(sc.landing.tolist()):
        if sc.distance_home[i].max(initial=0, where=sc.free_mask & (sc.distance_home[i] < UNREACHABLE)) == 0:
            raise ConfigError(f"{s}landing[{i}]", [x, y], "must have a free neighbouring cell to fly to")


# How a checkpoint's [scenario] table compares with a run's (`checkpoint.register_comparer`): a key one of the two
# lacks (added since the older was written) counts as its default, in the nested tables too (envs.families adds
# scenario.family's defaults to NESTED_DEFAULTS).
NESTED_DEFAULTS: dict[str, dict[str, Any]] = {}


def same_scenario_table(a: Any, b: Any) -> bool:
    if not (isinstance(a, dict) and isinstance(b, dict)):
        return a == b
    defaults = absent_values(Scenario)
    a, b = checkpoint.fill_absent(a, b, defaults), checkpoint.fill_absent(b, a, defaults)
    for key, inner in NESTED_DEFAULTS.items():
        if isinstance(a.get(key), dict) and isinstance(b.get(key), dict):
            a = {**a, key: checkpoint.fill_absent(a[key], b[key], inner)}
            b = {**b, key: checkpoint.fill_absent(b[key], a[key], inner)}
    return a == b


checkpoint.register_comparer("scenario", same_scenario_table)
