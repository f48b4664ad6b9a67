"""The exact energy efficiency optimum of one UAV: bits per joule over the flight, by Dinkelbach's method.

A flight's energy efficiency is its bits over its propulsion energy, B step_s sum_t R_t / E (`envs.energy`), a ratio
of two sums over the steps, so no single DP maximises it. Dinkelbach (1967, "On nonlinear fractional
programming", Management Science 13(7)): with F(lam) = max over flights of sum_t R_t - lam E, the optimal ratio
lam* is the root of F, and the iteration lam_{k+1} = R(x_k) / E(x_k), x_k the flight of F(lam_k), increases
strictly to it in finitely many steps (finitely many flights), superlinearly. Each F(lam) is one exact DP
(`optimal.battery_dp`: the state (t, x, y, steps in place), with or without a battery), so the optimum is exact;
the certificate is F(lam*) = 0 (no flight has sum R - lam* E > 0, so none has a larger ratio). The flights are the
env's own: hovers (with `scenario.hover`), boundary hits, the last step held landed (which spends nothing) and the
battery's budget.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..envs.rollout import rollout
from ..validation import ConfigError
from .optimal import Plan, plan_battery, step_rates

# Stop when F(lam) is at most this share of the flight's sum of rates (the DPs' sums differ in their last bits)
TOLERANCE = 1e-12
MAX_ITERATIONS = 100


@dataclass
class Efficiency:
    bits_per_joule: float  # the optimum: B step_s sum_t R_t / E of the best flight
    mean_sum_rate: float  # that flight's mean sum rate (bit/s/Hz)
    energy_j: float  # and its propulsion energy
    plan: Plan  # the flight (its value: the mean of R_t - lam* e_t, 0 at the optimum)
    lambdas: list  # Dinkelbach's iterates lam_k (sum rate per joule)
    certificate: float  # F(lam*) / T: the best mean of R_t - lam* e_t over every flight, 0 up to TOLERANCE


def max_bits_per_joule(scenario, uav: int = 0) -> Efficiency:
    """The flight of UAV `uav` alone with the most bits per joule (module docstring); `scenario` needs [energy]."""
    energy = scenario.energy
    if energy is None:
        raise ConfigError("energy", None, "an energy model ([energy]) is needed for bits per joule")
    sc = scenario.expected
    reward = np.ascontiguousarray(step_rates(sc).sum(axis=1))  # [T, W, H]
    T = sc.flight_time
    lam = 0.0
    lambdas = [lam]
    for _ in range(MAX_ITERATIONS):
        plan = plan_battery(sc, reward, uav, lam)
        rate, joules = _flown(sc, plan, uav)
        f = T * (rate - lam * joules / T)  # F(lam): sum of rates less lam times the energy, of the best flight
        if f <= TOLERANCE * max(1.0, T * rate):
            break
        lam = T * rate / joules
        lambdas.append(lam)
    else:
        raise RuntimeError(f"Dinkelbach's method did not converge in {MAX_ITERATIONS} DPs")
    return Efficiency(bits_per_joule=energy.bandwidth_hz * energy.step_s * lam, mean_sum_rate=rate, energy_j=joules,
                      plan=plan, lambdas=lambdas, certificate=plan.value)


def _flown(sc, plan: Plan, uav: int) -> tuple[float, float]:
    """(mean sum rate, energy) of the plan's flight, flown by the world (UAV `uav` alone)."""
    one = sc.replace(landing=sc.landing[uav:uav + 1]) if sc.n_uavs > 1 else sc
    r = rollout(one, lambda w: np.broadcast_to(plan.actions[w.t], (w.n_envs, 1)))
    return float(r.mean_sum_rate[0]), float(r.energy[0, 0])
