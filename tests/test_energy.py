"""The rotary-wing propulsion energy (`envs.energy`, issue 43 §2): the power of Zeng, Xu and Zhang (2019) against
values computed by hand, a step's energy in the world and the env, a flight's energy the sum of its steps', the
[energy] table's checks and summary.json's energy and bits per joule."""

import math

import numpy as np
import pytest

from uavbs_marl import ConfigError, Scenario
from uavbs_marl.config import config_from_dict
from uavbs_marl.envs import uavbs_v0
from uavbs_marl.envs.energy import Energy, bits_per_joule, least_energy_speed, least_power_speed
from uavbs_marl.envs.rollout import masked_random_policy, rollout
from uavbs_marl.envs.world import World

# Zeng, Xu and Zhang (2019), Table I, by hand:
#   P0  = delta / 8 rho s A Omega^3 R^3 = 0.012 / 8 x 1.225 x 0.05 x 0.503 x 300^3 x 0.4^3
#       = 0.0015 x 1.225 x 0.05 x 0.503 x 27,000,000 x 0.064 = 79.85628 W
#   P_i = (1 + k) W^(3/2) / sqrt(2 rho A) = 1.1 x 20^1.5 / sqrt(2 x 1.225 x 0.503)
#       = 1.1 x 89.442719 / sqrt(1.232350) = 98.386991 / 1.110113 = 88.627938 W
P0 = 79.85628
P_I = 88.627938


def test_blade_and_induced_power_and_hover():
    e = Energy()
    assert e.blade_power == pytest.approx(P0, rel=1e-9)
    assert e.induced_power == pytest.approx(P_I, rel=1e-7)
    assert e.power(0.0) == pytest.approx(e.blade_power + e.induced_power, rel=1e-15)  # P(0) = P0 + P_i
    assert e.power(0.0) == pytest.approx(168.484218, rel=1e-7)


# The speed of least power. With u = V^2 / (2 v0^2) and g(u) = sqrt(1 + u^2) - u,
#   P(V)  = P0 (1 + 3 V^2 / U^2) + P_i g^(1/2) + c V^3,  c = d0 rho s A / 2 = 0.6 x 1.225 x 0.05 x 0.503 / 2,
#   P'(V) = 6 P0 V / U^2 + (P_i / 2) g^(-1/2) (u / sqrt(1 + u^2) - 1) V / v0^2 + 3 c V^2,
# and P'(V) = 0, solved by bisection on [1, 40] m/s with these hand formulas (not the module's): V = 10.212474 m/s,
# P = 126.002716 W (Zeng et al. 2019 give V_mp ~ 10.2 m/s).
V_MIN_POWER = 10.2124738
# The speed of least energy per metre (maximum range): d/dV (P / V) = 0, that is V P'(V) = P(V), by bisection on
# [1, 60]: V = 18.295132 m/s, P = 161.522733 W, 8.828727 J/m (Zeng et al.: V_me ~ 18.3 m/s).
V_MIN_ENERGY = 18.2951325
C = 0.6 * 1.225 * 0.05 * 0.503 / 2


def hand_dpower(v):
    u = v * v / (2 * 4.03 ** 2)
    g = math.sqrt(1 + u * u) - u
    return 6 * P0 * v / 120 ** 2 + P_I / 2 / math.sqrt(g) * (u / math.sqrt(1 + u * u) - 1) * v / 4.03 ** 2 + 3 * C * v * v


def test_speed_of_least_power_and_of_least_energy_per_metre():
    e = Energy()
    assert least_power_speed(e) == pytest.approx(V_MIN_POWER, abs=2e-6)
    assert e.power(V_MIN_POWER) == pytest.approx(126.002716, rel=1e-7)
    assert abs(hand_dpower(V_MIN_POWER)) < 1e-5  # the hand derivative vanishes there
    assert least_energy_speed(e) == pytest.approx(V_MIN_ENERGY, abs=2e-6)
    assert e.power(V_MIN_ENERGY) / V_MIN_ENERGY == pytest.approx(8.828727, rel=1e-6)
    assert V_MIN_ENERGY * hand_dpower(V_MIN_ENERGY) == pytest.approx(e.power(V_MIN_ENERGY), rel=1e-6)
    # hovering costs more than moving at either speed, and both beat a fast flight's power
    assert e.power(0) > e.power(V_MIN_ENERGY) > e.power(V_MIN_POWER) < e.power(30.0)


def test_a_step_costs_the_power_times_its_duration():
    """A move at V = cell / step_s costs P(V) step_s; a hover and a boundary hit P(0) step_s; none without
    [energy]."""
    e = Energy(step_s=0.5)
    sc = Scenario.paper().replace(hover=True, energy=e)  # cells of 1 m: V = 2 m/s
    w = World(sc, 3)
    w.reset(seed=0)
    out = w.step(np.array([[0], [4], [2]]))  # up; stay; down into the edge: a boundary hit
    assert out.energy[:, 0].tolist() == [e.power(2.0) * 0.5, e.power(0.0) * 0.5, e.power(0.0) * 0.5]
    assert out.bump[:, 0].tolist() == [False, False, True]
    paper = World(Scenario.paper())
    paper.reset(seed=0)
    assert paper.step(np.array([[0]])).energy.tolist() == [[0.0]]


def test_a_flights_energy_is_the_sum_of_its_steps():
    """Over random masked flights with hovers: Rollout.energy = the sum of the steps' Out.energy = moves x
    E_move + steps in place x E_hover (from the cells), and the env's last "energy_used" is the same sum."""
    e = Energy(step_s=0.1)
    sc = Scenario.paper().with_n_uavs(2).replace(hover=True, energy=e)
    r = rollout(sc, masked_random_policy(3), n_envs=16)
    e_move, e_hover = e.step_energies(sc.cell_size)
    moved = (np.diff(r.cells, axis=1) != 0).any(axis=-1)  # [B, T, N]
    by_cells = moved.sum(axis=1) * e_move + (~moved).sum(axis=1) * e_hover
    np.testing.assert_allclose(r.energy, by_cells, rtol=1e-12)
    assert (~moved).any() and moved.any()
    env = uavbs_v0.parallel_env(scenario=sc)
    _, infos = env.reset(seed=1)
    steps = {a: [] for a in env.possible_agents}
    while env.agents:
        acts = {a: env.action_space(a).sample(mask=infos[a]["action_mask"]) for a in env.agents}
        *_, infos = env.step(acts)
        for a in infos:
            steps[a].append(infos[a]["energy"])
    for a, s in steps.items():
        assert infos[a]["energy_used"] == pytest.approx(sum(s), rel=1e-12)


def test_the_energy_table_is_checked_and_written_back():
    cfg = config_from_dict({"scenario": {"hover": True}, "energy": {"step_s": 0.1}})
    assert cfg.scenario.energy == Energy(step_s=0.1) and cfg.scenario.hover
    again = config_from_dict(cfg.to_dict())
    assert again.scenario == cfg.scenario and "energy" not in again.to_dict()["scenario"]
    assert again.to_dict()["energy"]["step_s"] == 0.1
    assert "energy" not in config_from_dict({}).to_dict() and "hover" not in config_from_dict({}).to_dict()["scenario"]
    with pytest.raises(ConfigError, match=r"energy\.speed"):
        config_from_dict({"energy": {"speed": 3}})
    with pytest.raises(ConfigError, match=r"energy\.step_s"):
        config_from_dict({"energy": {"step_s": 0}})
    with pytest.raises(ConfigError, match=r"energy\.weight"):
        config_from_dict({"energy": {"weight": -1.0}})


def test_summary_gives_energy_and_bits_per_joule():
    from uavbs_marl.experiment import summarize_policy

    cfg = config_from_dict({"scenario": {"hover": True}, "energy": {"step_s": 0.1}})
    policy = masked_random_policy(0)
    s = summarize_policy(policy, cfg, {"episode": 0, "finished": True, "wall_time_s": 0.0}, {})
    e_move, e_hover = cfg.scenario.energy.step_energies(1.0)
    assert 50 * min(e_move, e_hover) <= s["energy_j"] <= 50 * max(e_move, e_hover)
    assert s["bits_per_joule"] == pytest.approx(1e6 * s["mean_sum_rate"] * 50 * 0.1 / s["energy_j"], rel=1e-12)
    assert bits_per_joule(cfg.scenario.energy, 1.0, 50, 0.0) is None
    plain = summarize_policy(policy, config_from_dict({}), {"episode": 0, "finished": True, "wall_time_s": 0.0}, {})
    assert "energy_j" not in plain


def test_a_battery_too_small_to_get_home_is_refused_with_the_key_named():
    e = Energy(step_s=0.1)
    move, hover = e.step_energies(1.0)
    # the least flight of T = 50 steps home: 48 moves, one step in place and the last held landed (it costs nothing)
    least = 48 * move + hover
    Scenario(hover=True, energy=Energy(step_s=0.1, budget_j=least))
    with pytest.raises(ConfigError, match=r"energy\.budget_j.*at least 621\.78"):
        Scenario(hover=True, energy=Energy(step_s=0.1, budget_j=least * 0.999))
    with pytest.raises(ConfigError, match=r"energy\.budget_j"):
        config_from_dict({"scenario": {"hover": True}, "energy": {"step_s": 0.1, "budget_j": 100.0}})


def battery_map(hovers: float, hover: bool = True):
    """The 4 x 3 map of test_hover, with a battery of 8 moves' energy and `hovers` times a hover's extra."""
    from test_hover import TINY

    e = Energy(step_s=0.1)
    move, hover_e = e.step_energies(1.0)
    return Scenario(**TINY, hover=hover, energy=Energy(step_s=0.1, budget_j=8 * move + hovers * (hover_e - move)))


def test_the_battery_dp_equals_every_flight_the_env_allows():
    """The DP over (t, x, y, steps in place) equals the enumeration of every flight (5^8) the env allows under the
    battery, at three budgets; the battery binds: with less than two hovers' energy the optimum cannot hover."""
    from test_hover import every_flight

    from uavbs_marl.envs.world import STAY
    from uavbs_marl.references.optimal import optimal_single

    values = {}
    for hovers in (0.5, 1.5, 2.5):
        sc = battery_map(hovers)
        best, _ = every_flight(sc)
        plan = optimal_single(sc)
        assert plan.value == pytest.approx(best.max(), rel=1e-12), hovers
        flown = rollout(sc, lambda w, p=plan: np.broadcast_to(p.actions[w.t], (w.n_envs, 1)))
        assert flown.mean_sum_rate[0] == pytest.approx(plan.value, rel=1e-12)
        assert flown.safety.sum() == 0 and flown.energy[0, 0] <= sc.energy.budget_j
        values[hovers] = (plan.value, int((plan.actions == STAY).sum()))
    # one hover's energy buys nothing here: an odd number of steps in place ends the flight held on the landing
    # cell, and that last step's rate is lower than the oscillation's; two hovers' buys the free optimum's hovers
    assert values[0.5][1] == values[1.5][1] == 0 and values[2.5][1] == 2
    assert values[0.5][0] == values[1.5][0] < values[2.5][0]
    from test_hover import TINY
    assert values[2.5][0] == pytest.approx(optimal_single(Scenario(**TINY, hover=True)).value, rel=1e-12)
    # without the stay action, the battery's flights are the env's too (boundary hits cost a hover's energy)
    sc = battery_map(1.5, hover=False)
    best, _ = every_flight(sc)
    assert optimal_single(sc).value == pytest.approx(best.max(), rel=1e-12)


def test_the_battery_overrides_a_step_it_cannot_afford():
    sc = battery_map(1.5)
    w = World(sc)
    w.reset(seed=0)
    for a in (1, 1, 0):  # to (2, 1), the best cell
        w.step(np.array([[a]]))
    assert w.action_masks()[0, 0, 4] == 1
    out = w.step(np.array([[4]]))  # the one hover it can afford
    assert not out.safety[0, 0] and out.energy[0, 0] == pytest.approx(sc.energy.step_energies(1.0)[1])
    assert w.action_masks()[0, 0, 4] == 0  # a second one would leave it short
    out = w.step(np.array([[4]]))
    assert out.safety[0, 0] and w.state.pos[0, 0].tolist() != [2, 1]
    while not w.done:
        w.step(np.array([[4]]))
    assert w.state.pos[0, 0].tolist() == [0, 0] and w.state.used[0, 0] <= sc.energy.budget_j * (1 + 1e-9)


def every_flight_rate_and_energy(sc):
    """(sum of rates, energy) of every action sequence of one UAV, flown by the world."""
    import itertools

    from uavbs_marl.envs.world import n_actions

    T = sc.flight_time
    seqs = np.array(list(itertools.product(range(n_actions(sc)), repeat=T)), dtype=np.int64)
    world = World(sc, len(seqs))
    world.reset(seed=0)
    rate = np.zeros(len(seqs))
    joules = np.zeros(len(seqs))
    for t in range(T):
        out = world.step(np.ascontiguousarray(seqs[:, t:t + 1]))
        rate += out.link_rate.sum(axis=(1, 2))
        joules += out.energy[:, 0]
    return rate, joules


@pytest.mark.parametrize("hovers", [None, 2.5])
def test_dinkelbach_bits_per_joule_equals_every_flight(hovers):
    """The most bits per joule by Dinkelbach's method equals the best ratio over every flight (5^8) the env allows,
    without a battery and with one; F(lam*) = 0 certifies it, in a few DPs; the flight is flown as planned."""
    from test_hover import TINY

    from uavbs_marl.references.efficiency import max_bits_per_joule

    # fast moves (V = 25 m/s, P(V) = 200.2 W above the hover's 168.5 W): hovering saves energy and costs rate, so
    # the best ratio is not the best sum rate's flight
    e = Energy(step_s=0.04)
    sc = Scenario(**TINY, hover=True, energy=e) if hovers is None else battery_map(hovers).replace(
        energy=Energy(step_s=0.04, budget_j=8 * e.step_energies(1.0)[0]))
    rate, joules = every_flight_rate_and_energy(sc)
    ratio = rate / joules
    best = max_bits_per_joule(sc)
    assert best.lambdas[-1] == pytest.approx(ratio.max(), rel=1e-12)
    assert best.bits_per_joule == pytest.approx(e.bandwidth_hz * e.step_s * ratio.max(), rel=1e-12)
    assert abs(best.certificate) < 1e-9 and len(best.lambdas) <= 8
    assert 8 * best.mean_sum_rate / best.energy_j == pytest.approx(ratio.max(), rel=1e-12)
    # it trades rate for energy: less sum rate than the sum rate's optimum, more bits per joule
    from uavbs_marl.references.optimal import optimal_single
    top = optimal_single(sc)
    assert best.mean_sum_rate < top.value - 1e-3
    assert ratio.max() > ratio[np.isclose(rate, rate.max(), rtol=1e-12)].max() + 1e-6


def test_every_random_flight_keeps_the_battery_and_lands():
    """energy_n1's battery: random actions, unmasked, in 64 environments: every UAV lands with its energy within
    the budget, the battery's rule having overridden steps (counted as safety activations)."""
    from pathlib import Path

    from uavbs_marl.config import load_config
    from uavbs_marl.envs.rollout import random_policy

    sc = load_config(Path(__file__).resolve().parents[1] / "configs" / "energy_n1.toml").scenario
    r = rollout(sc, random_policy(5), n_envs=64, expected=False)
    assert r.landed.all()
    assert (r.energy <= sc.energy.budget_j * (1 + 1e-9)).all() and r.energy.max() > 0.9 * sc.energy.budget_j
    assert r.safety.sum() > 0
