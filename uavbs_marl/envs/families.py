"""Scenario families: maps drawn from a seed, for policies that must work on maps they have not seen.

A family is the ``[scenario.family]`` table of an experiment file. The rest of ``[scenario]`` is the template
that every map shares (grid, cell size, altitude, flight time, landing cells, radio); the family draws the users
and the obstacles:

    [scenario]
    width = 15
    height = 15
    flight_time = 50
    [scenario.family]
    kind = "uniform"            # uniform | clusters | city
    users = [2, 4]              # K, drawn uniformly in [lo, hi] for each map
    obstacles = [0, 2]          # M boxes (uniform, clusters)
    obstacle_side = [1, 4]      # cells a side
    obstacle_height = [10.0, 40.0]  # metres: as tall as the altitude or more, a box blocks its cells

The kinds:

- ``uniform``: K users and M boxes placed uniformly at random.
- ``clusters``: the users in C clusters (``clusters = [lo, hi]``), each user a normal draw of standard deviation
  ``cluster_radius`` cells around its cluster's centre; boxes as in ``uniform``.
- ``city``: the built-up model of ITU-R P.1410: square buildings of equal footprint on a regular grid, covering
  the fraction ``alpha`` of the ground, ``beta`` of them per km^2, their heights Rayleigh-distributed with scale
  ``gamma`` metres. ``preset`` names the standard's settings (`CITY_PRESETS`); ``alpha``, ``beta`` or ``gamma``
  given beside it overrides the preset's value (the maps, and their digest, are then the values'). The grid's
  offset is drawn per map. Users stand in the streets. ``line_of_sight``: ``buildings`` (default) shadows the
  links the drawn buildings cut; ``statistical`` replaces that shadow by Al-Hourani et al.'s P_LoS of the same
  preset (`Family.radio`: the template's channel al_hourani), the same maps and buildings otherwise.

A key that the kind draws nothing from (``obstacles`` of a city, ``preset`` of a uniform family, ...) is refused
unless it has its default value (as a run's config.toml writes every key).

Every map is valid, or drawn again (from the same stream, so deterministically): every landing cell free, every
user outside the obstacles' footprints, and every user's cell reachable by some UAV that still gets home in time
(its flight distance from a landing cell at most T / 2).

Maps are numbered by a *map seed*. The training split is the seeds below `HELD_OUT_START`; the held-out split is
the fixed list `HELD_OUT_START + i`, i < ``held_out`` (100 by default). No training draw reaches it: `train_seed`
refuses. A map seed gives the same map on every machine: numpy's PCG64 stream of that seed (a stream numpy keeps
stable across versions), its values rounded (users to 1e-3 cells, building corners to 1e-6, heights to 1 mm) so
that a last-bit difference of a platform's log or exp can hardly move a map; tests/test_families.py checks the digests
of the shipped families' maps against values written down once, so a platform that still drew other maps would
fail loudly, never silently.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .. import checkpoint
from ..validation import ConfigError, Rule, absent_values, check_keys, float_in, int_in, one_of, param, text
from .scenario import NESTED_DEFAULTS, Scenario, flight_distances, free_cells, in_footprint

KINDS = ("uniform", "clusters", "city")
LINES_OF_SIGHT = ("buildings", "statistical")

# ITU-R P.1410-5's built-up settings: (alpha: built-up fraction of the ground, beta: buildings per km^2, gamma:
# the Rayleigh scale of the building heights in metres), as Al-Hourani et al. (2014) use them for air-to-ground
# links.
CITY_PRESETS = {
    "suburban": (0.1, 750.0, 8.0),
    "urban": (0.3, 500.0, 15.0),
    "dense_urban": (0.5, 300.0, 20.0),
    "high_rise": (0.5, 300.0, 50.0),
}

CITY_KEYS = ("alpha", "beta", "gamma")  # what a preset sets; a key of them given beside the preset overrides it
# the keys each kind draws nothing from: one given with another value than its default is refused (it would be
# ignored); at its default it is what the project writes in a run's config.toml, every key with its value
UNUSED_KEYS = {"uniform": ("clusters", "cluster_radius", "preset", "line_of_sight", *CITY_KEYS),
               "clusters": ("preset", "line_of_sight", *CITY_KEYS),
               "city": ("obstacles", "obstacle_side", "obstacle_height", "clusters", "cluster_radius")}

HELD_OUT_START = 2**31  # map seeds from here on are the held-out split; the training split lies below
MAX_DRAWS = 1000  # attempts at a valid map from one seed before the family is refused as too crowded
MAX_FAMILY_USERS = 256
MAX_FAMILY_OBSTACLES = 256
MAX_HELD_OUT = 100_000


def _range(element: Rule, what: str) -> Rule:
    """[lo, hi], each checked by `element`, lo <= hi."""
    def check(name, value):
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            raise ConfigError(name, value, f"must be [lo, hi], two {what}")
        a, b = (element(f"{name}[{i}]", v) for i, v in enumerate(value))
        if a > b:
            raise ConfigError(name, list(value), "must be [lo, hi] with lo <= hi")
        return (a, b)

    return Rule(check, f"[lo, hi], {what}, lo <= hi")


def _int_range(lo: int, hi: int) -> Rule:
    return _range(int_in(lo, hi), f"integers in [{lo}, {hi}]")


def _float_range(lo: float, hi: float) -> Rule:
    return _range(float_in(lo, hi, lo_open=True), f"numbers in ({lo:g}, {hi:g}]")


@dataclass(frozen=True)
class Family:
    """A generator of maps over one template scenario (see the module's doc for the kinds and the splits)."""

    kind: str = param("uniform", one_of(*KINDS), "how users and obstacles are drawn: uniform, clusters or city")
    users: tuple = param((2, 4), _int_range(1, MAX_FAMILY_USERS), "K, the users of a map: [lo, hi]")
    obstacles: tuple = param((0, 2), _int_range(0, MAX_FAMILY_OBSTACLES), "M, the boxes of a map (uniform, clusters)")
    obstacle_side: tuple = param((1, 4), _int_range(1, 4096), "a box's sides in cells: [lo, hi] (uniform, clusters)")
    obstacle_height: tuple = param((10.0, 40.0), _float_range(0.0, 1e6),
                                   "a box's height in metres (uniform, clusters); one at least the altitude blocks")
    clusters: tuple = param((1, 3), _int_range(1, MAX_FAMILY_USERS), "C, the users' clusters (clusters)")
    cluster_radius: float = param(1.5, float_in(0.0, 4096.0, lo_open=True),
                                  "standard deviation of a user around its cluster's centre, cells (clusters)")
    preset: str = param("", one_of("", *CITY_PRESETS), "city: ITU-R P.1410's alpha, beta and gamma (any of them given "
                                                       "beside it overrides the preset's), or \"\" for the three keys")
    alpha: float = param(0.3, float_in(0.0, 1.0, lo_open=True, hi_open=True),
                         "city: the built-up fraction of the ground (ITU-R P.1410's alpha)")
    beta: float = param(500.0, float_in(0.0, 1e6, lo_open=True), "city: buildings per km^2 (beta)")
    gamma: float = param(15.0, float_in(0.0, 1e4, lo_open=True), "city: Rayleigh scale of the heights, metres (gamma)")
    train_maps: int = param(0, int_in(0, HELD_OUT_START), "distinct training maps (seeds 0 .. n-1); 0: unlimited")
    held_out: int = param(100, int_in(1, MAX_HELD_OUT), "maps of the held-out split")
    name: str = param("", text(), "label of the family (default: the template scenario's name)")
    line_of_sight: str = param("buildings", one_of(*LINES_OF_SIGHT),
                               "city: buildings, the drawn buildings' exact shadow; statistical, Al-Hourani et al.'s "
                               "P_LoS of the preset's ITU-R setting ([scenario] channel al_hourani), the buildings "
                               "still in the way of the flight")

    # ------------------------------------------------------------------ the splits
    def train_seed(self, i: int) -> int:
        """The map seed of training map i: i itself, below HELD_OUT_START (and below train_maps if that is set)."""
        limit = self.train_maps or HELD_OUT_START
        if not 0 <= i < limit:
            raise ValueError(f"training map {i} is outside the training split [0, {limit})")
        return int(i)

    def held_out_seeds(self) -> list[int]:
        """The held-out split: a fixed list, never drawn in training."""
        return [HELD_OUT_START + i for i in range(self.held_out)]

    def draw_train_seeds(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n map seeds of the training split, drawn with `rng` (with replacement)."""
        limit = self.train_maps or HELD_OUT_START
        return rng.integers(0, limit, size=n, dtype=np.int64)

    @property
    def max_users(self) -> int:
        """The most users a map can have: the user dimension of a padded observation."""
        return self.users[1]

    # ------------------------------------------------------------------ the radio
    def radio(self, template: Scenario, section: str = "scenario.family") -> Scenario:
        """The template with the family's line of sight: as it is with `buildings`; with `statistical`, channel
        al_hourani with the los_preset of the family's ITU-R preset (the same built-up setting as the drawn
        buildings). Refused without a preset (Al-Hourani's (a, b) are fitted to the four presets only), or where
        the template's [scenario] already sets another channel or preset."""
        if self.line_of_sight == "buildings":
            return template
        field = f"{section}.line_of_sight"
        if not self.preset:
            raise ConfigError(field, self.line_of_sight, "needs a city preset (Al-Hourani et al.'s P_LoS is fitted to "
                              f"ITU-R P.1410's four settings: {', '.join(CITY_PRESETS)}), with alpha, beta and "
                              "gamma the preset's")
        if template.channel == "al_hourani" and template.los_preset != self.preset:
            raise ConfigError("scenario.los_preset", template.los_preset, f"must be the family's preset "
                              f"{self.preset!r} with line_of_sight = \"statistical\" (or leave it out)")
        return template.replace(channel="al_hourani", los_preset=self.preset)

    # ------------------------------------------------------------------ one map
    def draw(self, template: Scenario, seed: int) -> Scenario:
        """Map `seed` of this family: the template with users and obstacles drawn from the seed's own stream."""
        seed = int(seed)
        if not 0 <= seed < HELD_OUT_START + MAX_HELD_OUT:
            raise ValueError(f"map seed {seed} is outside [0, {HELD_OUT_START + MAX_HELD_OUT})")
        rng = np.random.default_rng(seed)
        draw = {"uniform": self._uniform, "clusters": self._uniform, "city": self._city}[self.kind]
        for _ in range(MAX_DRAWS):
            obstacles = draw(template, rng)
            users = self._users(template, obstacles, rng)
            if users is not None:
                label = f"h{seed - HELD_OUT_START}" if seed >= HELD_OUT_START else f"m{seed}"
                return template.replace(users=users, obstacles=obstacles, routes=[],
                                        name=f"{self.name or template.name}_{label}")
        raise ConfigError("scenario.family", self.kind, f"drew no valid map from seed {seed} in {MAX_DRAWS} attempts "
                          "(landing cells covered, or users out of reach): fewer or smaller obstacles, or a longer "
                          "flight time")

    def _uniform(self, template: Scenario, rng: np.random.Generator) -> np.ndarray:
        m = int(rng.integers(self.obstacles[0], self.obstacles[1] + 1))
        hi_x, hi_y = min(self.obstacle_side[1], template.width - 1), min(self.obstacle_side[1], template.height - 1)
        boxes = []
        for _ in range(m):
            w = int(rng.integers(min(self.obstacle_side[0], hi_x), hi_x + 1))
            h = int(rng.integers(min(self.obstacle_side[0], hi_y), hi_y + 1))
            x0 = int(rng.integers(0, template.width - w + 1))
            y0 = int(rng.integers(0, template.height - h + 1))
            z = float(rng.uniform(*self.obstacle_height)) if self.obstacle_height[0] < self.obstacle_height[1] \
                else self.obstacle_height[0]
            boxes.append([x0, y0, x0 + w, y0 + h, round(z, 3)])
        return np.array(boxes, dtype=np.float64).reshape(-1, 5)

    def city_parameters(self) -> tuple[float, float, float]:
        """(alpha, beta, gamma): the preset's, or the fields' own. (From a table, `family_from_table`: the preset's
        with the keys the table gives beside it, and the preset dropped where one of them differs.)"""
        return CITY_PRESETS[self.preset] if self.preset else (self.alpha, self.beta, self.gamma)

    def _city(self, template: Scenario, rng: np.random.Generator) -> np.ndarray:
        alpha, beta, gamma = self.city_parameters()
        pitch = 1000.0 / math.sqrt(beta) / template.cell_size  # building centre to centre, cells
        side = 1000.0 * math.sqrt(alpha / beta) / template.cell_size  # a building's side, cells
        ox, oy = rng.uniform(0.0, pitch, size=2)
        boxes = []
        for i in range(-1, int(template.width / pitch) + 2):
            for j in range(-1, int(template.height / pitch) + 2):
                x0, y0 = ox + i * pitch - pitch / 2, oy + j * pitch - pitch / 2
                x1, y1 = min(x0 + side, template.width), min(y0 + side, template.height)
                x0, y0 = max(x0, 0.0), max(y0, 0.0)
                z = float(rng.rayleigh(gamma))  # drawn for every lattice site, on the map or not: the stream
                if x1 - x0 > 1e-9 and y1 - y0 > 1e-9:  # does not depend on the clipping
                    boxes.append([round(x0, 6), round(y0, 6), round(x1, 6), round(y1, 6), round(max(z, 0.1), 3)])
        return np.array(boxes, dtype=np.float64).reshape(-1, 5)

    def _users(self, template: Scenario, obstacles: np.ndarray, rng: np.random.Generator) -> np.ndarray | None:
        """K users on the ground outside every footprint, each one's cell in reach of a UAV that still gets home in
        time; None where the obstacles cover a landing cell (the map is drawn again)."""
        free = free_cells(template.width, template.height, obstacles, template.altitude)
        if not all(free[x, y] for x, y in template.landing.tolist()):
            return None
        home = np.min([flight_distances(free, tuple(c)) for c in template.landing.tolist()], axis=0)
        reach = home <= template.flight_time // 2
        k = int(rng.integers(self.users[0], self.users[1] + 1))
        centres = None
        if self.kind == "clusters":
            c = int(rng.integers(self.clusters[0], self.clusters[1] + 1))
            centres = [self._ground_point(template, obstacles, reach, rng) for _ in range(c)]
            if any(p is None for p in centres):
                return None
        users = []
        for _ in range(k):
            if centres is None:
                p = self._ground_point(template, obstacles, reach, rng)
            else:
                p = self._near(template, obstacles, reach, rng, centres[int(rng.integers(len(centres)))])
            if p is None:
                return None
            users.append(p)
        return np.array(users, dtype=np.float64)

    @staticmethod
    def _usable(template, obstacles, reach, p) -> bool:
        x, y = min(int(p[0]), template.width - 1), min(int(p[1]), template.height - 1)
        return bool(reach[x, y]) and not in_footprint(p, obstacles)

    def _ground_point(self, template, obstacles, reach, rng, tries: int = 200):
        for _ in range(tries):
            p = np.round(rng.uniform([0.0, 0.0], [template.width, template.height]), 3)
            if self._usable(template, obstacles, reach, p):
                return p.tolist()
        return None

    def _near(self, template, obstacles, reach, rng, centre, tries: int = 200):
        for _ in range(tries):
            p = np.round(np.clip(rng.normal(centre, self.cluster_radius), 0.0, [template.width, template.height]), 3)
            if self._usable(template, obstacles, reach, p):
                return p.tolist()
        return None

    # ------------------------------------------------------------------ TOML
    def to_dict(self) -> dict:
        """The [scenario.family] table, every key: a preset's alpha, beta and gamma as the preset's values (so that
        the table read back, where a key beside the preset overrides it, draws the same maps)."""
        table = {f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v for f in fields(self)}
        table.update(zip(CITY_KEYS, self.city_parameters()))
        return table

    def digest(self, template: Scenario, seeds) -> str:
        """A short digest of the maps of `seeds` (their users and obstacles): the same on every machine."""
        h = hashlib.sha256()
        for s in seeds:
            sc = self.draw(template, s)
            h.update(json.dumps([sc.users.tolist(), sc.obstacles.tolist()]).encode())
        return h.hexdigest()[:16]


DRAWN = ("users", "obstacles", "routes")  # the template's fields a family draws (or, for routes, leaves empty)


def family_from_table(data, template_table: dict, section: str = "scenario.family") -> Family:
    """The family of a ``[scenario.family]`` table, every value checked, and the template's fields that the family
    draws refused where the table gives them (they would be silently replaced)."""
    check_keys(section, data, [f.name for f in fields(Family)])
    for name in DRAWN:
        if name in template_table:
            raise ConfigError(f"scenario.{name}", template_table[name],
                              f"is drawn by [{section}] for each map: leave it out of [scenario]")
    values = {}
    for f in fields(Family):
        v = data.get(f.name, f.default)
        values[f.name] = f.metadata["check"](f"{section}.{f.name}", v)
    kind = values["kind"]
    defaults = {f.name: f.default for f in fields(Family)}
    for name in UNUSED_KEYS[kind]:
        if name in data and values[name] != defaults[name]:
            used = [f.name for f in fields(Family) if f.name not in UNUSED_KEYS[kind] and f.name != "kind"]
            raise ConfigError(f"{section}.{name}", data[name],
                              f"is not drawn from by kind = {kind!r} (it would be ignored): leave it out, or give the "
                              f"kind that uses it; the keys of a {kind} family: {', '.join(used)}")
    if values["preset"]:
        # the preset's alpha, beta and gamma, and a key given beside it overriding the preset's (as documented): a
        # preset overridden is no longer the preset's city, so the family's maps (and digest) are the values'
        preset = dict(zip(CITY_KEYS, CITY_PRESETS[values["preset"]]))
        given = {k: values[k] for k in CITY_KEYS if k in data}
        merged = {**preset, **given}
        values.update(merged)
        if merged != preset:
            values["preset"] = ""
    return Family(**values)


def with_written_preset(table: dict) -> dict:
    """A run's config.toml as the project wrote it (`config.load_config(written=True)`): before the keys beside a
    preset overrode it, the project wrote a preset's family with the default alpha, beta and gamma, which the preset
    replaced; since, it writes the preset's own values. So, in a written table, the preset stands for all three."""
    family = table.get("scenario", {}).get("family") if isinstance(table.get("scenario"), dict) else None
    if isinstance(family, dict) and family.get("preset") and family.get("preset") in CITY_PRESETS:
        table = {**table, "scenario": {**table["scenario"],
                                       "family": {k: v for k, v in family.items() if k not in CITY_KEYS}}}
    return table


def check_fits(fam: Family, template: Scenario, section: str = "scenario.family", given=None) -> None:
    """Refuse a family whose maps cannot be drawn: more box area than half the map, boxes wider than the map, a
    city whose streets are narrower than a cell. (The config then draws the first training map: a family that cannot
    draw one is refused there, on load.) `given`: the keys the table gives, so that a city's streets name the key
    the user gave (the preset, or alpha or beta beside it)."""
    area = template.width * template.height
    if fam.kind in ("uniform", "clusters"):
        if fam.obstacle_side[0] >= min(template.width, template.height):
            raise ConfigError(f"{section}.obstacle_side", list(fam.obstacle_side),
                              f"must be below the map's shorter side ({min(template.width, template.height)} cells)")
        smallest = fam.obstacles[1] * fam.obstacle_side[0] ** 2
        if smallest > area / 2:
            raise ConfigError(f"{section}.obstacles", list(fam.obstacles),
                              f"more obstacles than fit: {fam.obstacles[1]} boxes of at least {fam.obstacle_side[0]}"
                              f" x {fam.obstacle_side[0]} cells cover more than half of the {template.width} x "
                              f"{template.height} map")
    else:
        alpha, beta, _ = fam.city_parameters()
        street = (1000.0 / math.sqrt(beta) - 1000.0 * math.sqrt(alpha / beta)) / template.cell_size
        if street < 1.0:
            given = given if isinstance(given, dict) else {}
            name = "preset" if fam.preset else next((k for k in ("alpha", "beta") if k in given),
                                                    "preset" if given.get("preset") else "alpha")
            value = {"preset": fam.preset or given.get("preset"), "alpha": alpha, "beta": beta}[name]
            raise ConfigError(f"{section}.{name}", value, f"leaves streets {street:.2f} cells wide (cells of "
                              f"{template.cell_size:g} m): a UAV could not fly between the buildings; a smaller "
                              "built-up fraction, fewer buildings, or smaller cells")


def same_family_table(a: Any, b: Any) -> bool:
    """Two versions of a family's table (a learner's signature, `checkpoint.register_comparer`): a key one of them
    lacks (added since the older was written) counts as its default."""
    defaults = absent_values(Family)
    return checkpoint.fill_absent(a, b, defaults) == checkpoint.fill_absent(b, a, defaults)


NESTED_DEFAULTS["family"] = absent_values(Family)
checkpoint.register_comparer("family", same_family_table)
