"""Propulsion energy of a rotary-wing UAV: the ``[energy]`` table of an experiment file.

The power a rotary-wing UAV draws in level flight at speed V (m/s) is eq. (12) of Zeng, Xu and Zhang (2019,
"Energy minimization for wireless communication with rotary-wing UAV", IEEE Trans. Wireless Commun. 18(4)):

    P(V) = P0 (1 + 3 V^2 / U_tip^2)                                  blade profile
         + P_i (sqrt(1 + V^4 / (4 v0^4)) - V^2 / (2 v0^2))^(1/2)     induced
         + d0 rho s A V^3 / 2                                        parasite

with P0 = (delta / 8) rho s A Omega^3 R^3 and P_i = (1 + k) W^(3/2) / sqrt(2 rho A), that paper's Table I:
U_tip = 120 m/s (the blade tip speed), v0 = 4.03 m/s (the mean rotor induced velocity in hover), d0 = 0.6
(fuselage drag ratio), rho = 1.225 kg/m^3 (air density), s = 0.05 (rotor solidity), A = 0.503 m^2 (rotor disc
area), delta = 0.012 (profile drag coefficient), Omega = 300 rad/s (blade angular velocity), R = 0.4 m (rotor
radius), k = 0.1 (incremental correction factor to induced power), W = 20 N (aircraft weight). So
P0 = 79.86 W, P_i = 88.63 W, and hovering, P(0) = P0 + P_i = 168.49 W.

In the world a step lasts `step_s` seconds, and a move crosses one cell (`scenario.cell_size` metres) at constant
speed V = cell_size / step_s: a move costs P(V) step_s joules, a step in place (a hover, or a boundary hit)
P(0) step_s. A UAV held landed on its landing cell (the early landing of the safety rule) spends nothing.
Acceleration is not modelled (the paper's model is for level flight at constant speed). The energy efficiency
of a flight is its bits over its energy, B x (mean sum rate) x T x step_s / E (`bits_per_joule`; B the band's
width, `bandwidth_hz`; the sum rate in bit/s/Hz).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numba import njit

from ..validation import ConfigError, check_keys, float_in, param

# The four moves (world.DX, DY; this module is below the world)
_DX = np.array([0, 1, 0, -1], dtype=np.int64)
_DY = np.array([1, 0, -1, 0], dtype=np.int64)
# The battery's rule compares sums of step energies added in different orders: a budget is met within this share
BUDGET_SLACK = 1e-9


@dataclass(frozen=True)
class Energy:
    """The [energy] table: a step's duration and the rotary-wing UAV's parameters (Zeng, Xu and Zhang 2019)."""

    step_s: float = param(1.0, float_in(1e-6, 1e6, lo_open=True), "duration of a step in seconds: a move's speed "
                          "is scenario.cell_size / step_s")
    u_tip: float = param(120.0, float_in(0.0, 1e4, lo_open=True), "U_tip, the rotor blade's tip speed, m/s")
    v0: float = param(4.03, float_in(0.0, 1e4, lo_open=True), "v0, the mean rotor induced velocity in hover, m/s")
    d0: float = param(0.6, float_in(0.0, 1e3), "d0, the fuselage drag ratio")
    rho: float = param(1.225, float_in(0.0, 1e3, lo_open=True), "rho, the air density, kg/m^3")
    solidity: float = param(0.05, float_in(0.0, 1.0, lo_open=True), "s, the rotor solidity")
    disc_area: float = param(0.503, float_in(0.0, 1e4, lo_open=True), "A, the rotor disc area, m^2")
    delta: float = param(0.012, float_in(0.0, 10.0), "delta, the profile drag coefficient (P0)")
    omega: float = param(300.0, float_in(0.0, 1e5), "Omega, the blade angular velocity, rad/s (P0)")
    radius: float = param(0.4, float_in(0.0, 1e3), "R, the rotor radius, m (P0)")
    k: float = param(0.1, float_in(0.0, 10.0), "k, the incremental correction factor of the induced power (P_i)")
    weight: float = param(20.0, float_in(0.0, 1e6, lo_open=True), "W, the aircraft weight, N (P_i)")
    budget_j: float = param(0.0, float_in(0.0, 1e12), "the battery, J: every UAV's propulsion energy over the "
                            "flight at most this (the safety rule keeps it so); 0: no battery")
    bandwidth_hz: float = param(1e6, float_in(0.0, 1e12, lo_open=True), "the band's width B, Hz: the bits of a "
                                "step are B x its sum rate (bit/s/Hz) x step_s (bits per joule)")

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            object.__setattr__(self, f.name, f.metadata["check"](f"energy.{f.name}", value))

    @classmethod
    def from_dict(cls, data: Any, section: str = "energy") -> Energy:
        check_keys(section, data, [f.name for f in fields(cls)])
        try:
            return cls(**data)
        except ConfigError as err:
            if section != "energy" and err.field.startswith("energy."):
                raise ConfigError(section + err.field[len("energy"):], err.value, err.allowed) from None
            raise

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def blade_power(self) -> float:
        """P0 = (delta / 8) rho s A Omega^3 R^3, watts."""
        return self.delta / 8 * self.rho * self.solidity * self.disc_area * self.omega ** 3 * self.radius ** 3

    @property
    def induced_power(self) -> float:
        """P_i = (1 + k) W^(3/2) / sqrt(2 rho A), watts."""
        return (1 + self.k) * self.weight ** 1.5 / math.sqrt(2 * self.rho * self.disc_area)

    def power(self, speed: float) -> float:
        """P(V) in watts at level speed V (m/s), eq. (12) of Zeng, Xu and Zhang (2019)."""
        v2 = speed * speed
        v02 = self.v0 * self.v0
        induced = math.sqrt(max(math.sqrt(1 + v2 * v2 / (4 * v02 * v02)) - v2 / (2 * v02), 0.0))
        return (self.blade_power * (1 + 3 * v2 / self.u_tip ** 2) + self.induced_power * induced
                + 0.5 * self.d0 * self.rho * self.solidity * self.disc_area * speed ** 3)

    @property
    def budget_with_slack(self) -> float:
        """The budget the battery's rule compares with: budget_j (1 + BUDGET_SLACK)."""
        return self.budget_j * (1 + BUDGET_SLACK)

    def speed(self, cell_size: float) -> float:
        """A move's speed, m/s: one cell of `cell_size` metres in one step."""
        return cell_size / self.step_s

    def step_energies(self, cell_size: float) -> tuple[float, float]:
        """(joules of a move, joules of a step in place)."""
        return self.power(self.speed(cell_size)) * self.step_s, self.power(0.0) * self.step_s


def bits_per_joule(energy: Energy, mean_sum_rate: float, flight_time: int, joules: float) -> float | None:
    """The flight's bits over its propulsion energy: B x mean sum rate x T x step_s / E (None where E = 0)."""
    if joules <= 0:
        return None
    return energy.bandwidth_hz * mean_sum_rate * flight_time * energy.step_s / joules


def check_energy(name: str, value: Any) -> Energy | None:
    """The scenario's `energy` field: None (no energy model), an `Energy`, or its table."""
    if value is None or isinstance(value, Energy):
        return value
    return Energy.from_dict(value, name)


def step_energies(scenario) -> tuple[float, float]:
    """(move, hover) energy in joules per step of `scenario`; (0, 0) without an energy model."""
    energy = getattr(scenario, "energy", None)
    if energy is None:
        return 0.0, 0.0
    return energy.step_energies(scenario.cell_size)


def least_power_speed(energy: Energy, hi: float = 100.0) -> float:
    """The speed V >= 0 of least power P(V) (golden-section search on [0, hi]; P is unimodal there)."""
    return _argmin(energy.power, 0.0, hi)


def least_energy_speed(energy: Energy, hi: float = 100.0) -> float:
    """The speed of least energy per metre, argmin P(V) / V (the maximum-range speed)."""
    return _argmin(lambda v: energy.power(v) / v, 1e-6, hi)


def _argmin(f, lo: float, hi: float, tol: float = 1e-10) -> float:
    g = (math.sqrt(5) - 1) / 2
    a, b = lo, hi
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    while b - a > tol:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    return (a + b) / 2


@njit(cache=True)
def energy_need(free, dist, stay, flight_time, move_energy, hover_energy):
    """need [T + 1, W, H]: the least propulsion energy of r more steps from a cell that end on the landing cell
    (dist: moves to it), by the step's rules: a move to a free neighbour (move_energy), a step in place where
    `stay` (a hover, or a boundary hit: hover_energy), held landed on the landing cell at the last step (0);
    inf where no such flight exists."""
    w, h = free.shape
    need = np.full((flight_time + 1, w, h), np.inf)
    for x in range(w):
        for y in range(h):
            if dist[x, y] == 0:
                need[0, x, y] = 0.0
    for r in range(1, flight_time + 1):
        for x in range(w):
            for y in range(h):
                if not free[x, y] or dist[x, y] > r:
                    continue
                best = np.inf
                for a in range(4):
                    cx = x + _DX[a]
                    cy = y + _DY[a]
                    if 0 <= cx < w and 0 <= cy < h and free[cx, cy] and dist[cx, cy] <= r - 1:
                        best = min(best, move_energy + need[r - 1, cx, cy])
                if stay[x, y] and dist[x, y] <= r - 1:
                    best = min(best, hover_energy + need[r - 1, x, y])
                if dist[x, y] == 0 and r == 1:
                    best = 0.0
                need[r, x, y] = best
    return need


def stay_cells(free: np.ndarray, hover: bool) -> np.ndarray:
    """bool [W, H]: the free cells where a UAV can stay in place for a step: every one with the stay action
    (`hover`), else those with a blocked neighbour (a boundary hit)."""
    if hover:
        return np.array(free, dtype=np.bool_)
    w, h = free.shape
    padded = np.zeros((w + 2, h + 2), dtype=np.bool_)
    padded[1:-1, 1:-1] = free
    blocked = ~padded[2:, 1:-1] | ~padded[:-2, 1:-1] | ~padded[1:-1, 2:] | ~padded[1:-1, :-2]
    return blocked & free


def energy_needs(scenario) -> np.ndarray:
    """[N, T + 1, W, H]: each UAV's `energy_need` on `scenario` (which has an energy model)."""
    move, hover = step_energies(scenario)
    free = np.ascontiguousarray(scenario.free_mask, dtype=np.bool_)
    stay = stay_cells(free, scenario.hover)
    return np.stack([energy_need(free, np.ascontiguousarray(d, dtype=np.int64), stay, scenario.flight_time, move,
                                 hover) for d in scenario.distance_home])


def check_budget(scenario) -> None:
    """Refuse a battery too small to fly the flight time from the landing cell and back (`energy_need`)."""
    energy = scenario.energy
    if energy is None or energy.budget_j <= 0:
        return
    need = energy_needs(scenario)
    least = max(float(need[n, scenario.flight_time, x, y]) for n, (x, y) in enumerate(scenario.landing.tolist()))
    if least > energy.budget_with_slack:
        raise ConfigError("energy.budget_j", energy.budget_j,
                          f"must be at least {least:.6g} J: the least propulsion energy of a flight of "
                          f"{scenario.flight_time} steps from the landing cell back to it")
