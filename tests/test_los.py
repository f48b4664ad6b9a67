"""Probabilistic line of sight (`[scenario] channel = "al_hourani"`, issue 43 §3): Al-Hourani et al.'s P_LoS against
values worked by hand, the geometry of the elevation angle, the gains, the exact expected rate against an
independent quadrature, the world's Monte Carlo against that expectation, the refusals, and the references' exactness
(a flight's value flown by the world with expected rates is the DP's)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from uavbs_marl import ConfigError, Scenario
from uavbs_marl.envs.channel import AL_HOURANI_PRESETS, los_probability
from uavbs_marl.envs.rollout import flight_policy, rollout
from uavbs_marl.envs.world import World
from uavbs_marl.references.optimal import optimal_single


@pytest.mark.parametrize("preset, theta, by_hand", [
    # urban (a, b) = (9.61, 0.16) at theta = a: exp(0) = 1, P = 1 / (1 + 9.61) = 1 / 10.61
    ("urban", 9.61, 1.0 / 10.61),
    # urban at 45 deg: b (theta - a) = 0.16 x 35.39 = 5.6624; exp(-5.6624) = 0.00347417; x 9.61 = 0.0333868;
    # P = 1 / 1.0333868 = 0.967692
    ("urban", 45.0, 0.967692),
    # urban at 90 deg: 0.16 x 80.39 = 12.8624; exp(-12.8624) = 2.59377e-6; x 9.61 = 2.49261e-5; P = 0.999975
    ("urban", 90.0, 0.999975),
    # high_rise (27.23, 0.08) at 45 deg: 0.08 x 17.77 = 1.4216; exp(-1.4216) = 0.241328; x 27.23 = 6.57135;
    # P = 1 / 7.57135 = 0.132077
    ("high_rise", 45.0, 0.132077),
    # suburban (4.88, 0.43) at 10 deg: 0.43 x 5.12 = 2.2016; exp(-2.2016) = 0.110626; x 4.88 = 0.539855;
    # P = 1 / 1.539855 = 0.649412
    ("suburban", 10.0, 0.649412),
    # dense_urban (12.08, 0.11) at 30 deg: 0.11 x 17.92 = 1.9712; exp(-1.9712) = 0.139290; x 12.08 = 1.682618;
    # P = 1 / 2.682618 = 0.372770
    ("dense_urban", 30.0, 0.372770),
])
def test_los_probability_by_hand(preset, theta, by_hand):
    a, b, _, _ = AL_HOURANI_PRESETS[preset]
    assert los_probability(theta, a, b) == pytest.approx(by_hand, abs=5e-7)


def test_los_probability_is_one_half_where_a_exp_equals_one():
    """At theta = a + ln(a) / b: a exp(-b (theta - a)) = a exp(-ln a) = 1, so P = 1 / 2, for every preset; and P
    grows with the angle."""
    for a, b, _, _ in AL_HOURANI_PRESETS.values():
        assert los_probability(a + math.log(a) / b, a, b) == pytest.approx(0.5, abs=1e-12)
        p = los_probability(np.linspace(0.0, 90.0, 91), a, b)
        assert (np.diff(p) > 0).all()


def test_presets_are_the_papers_and_named_like_the_city_family():
    from uavbs_marl.envs.families import CITY_PRESETS

    assert set(AL_HOURANI_PRESETS) == set(CITY_PRESETS)
    assert AL_HOURANI_PRESETS == {"suburban": (4.88, 0.43, 0.1, 21.0), "urban": (9.61, 0.16, 1.0, 20.0),
                                  "dense_urban": (12.08, 0.11, 1.6, 23.0), "high_rise": (27.23, 0.08, 2.3, 34.0)}


def _tiny(**kw) -> Scenario:
    """4 x 4 cells of 10 m at 20 m: user 0 under cell (0, 0)'s centre, user 1 two cells (20 m) east of it."""
    base = dict(width=4, height=4, cell_size=10.0, altitude=20.0, flight_time=6, users=[[0.5, 0.5], [2.5, 0.5]],
                obstacles=[], landing=[[0, 0]], channel="al_hourani", los_preset="urban")
    return Scenario(**{**base, **kw})


def test_elevation_and_gains_by_hand():
    sc = _tiny()
    p, g_los, g_nlos = sc.los_maps
    a, b = 9.61, 0.16
    # from cell (0, 0): user 0 right below (90 deg, d = 20 m), user 1 at 20 m horizontally (45 deg, d = 20 sqrt 2 m)
    assert p[0, 0, 0] == pytest.approx(1 / (1 + a * math.exp(-b * (90 - a))), rel=1e-12)
    assert p[1, 0, 0] == pytest.approx(1 / (1 + a * math.exp(-b * (45 - a))), rel=1e-12)
    snr = 10 ** (sc.snr_db / 10)
    # P/N d^-2 10^(-eta/10): eta_LoS = 1 dB, eta_NLoS = 20 dB (urban)
    assert g_los[1, 0, 0] == pytest.approx(snr / 800.0 * 10 ** -0.1, rel=1e-12)
    assert g_nlos[1, 0, 0] == pytest.approx(snr / 800.0 * 0.01, rel=1e-12)
    # association compares the mean gain
    np.testing.assert_allclose(sc.gain_map, p * g_los + (1 - p) * g_nlos, rtol=1e-15)


def _rate_by_quad(g, sigma):
    """E[log2(1 + g 10^(X/10))], X ~ Rayleigh(sigma), by scipy's adaptive quadrature (independent of channel.py)."""
    f = lambda x: math.log2(1 + g * 10 ** (x / 10)) * x / sigma**2 * math.exp(-x * x / (2 * sigma**2))  # noqa: E731
    return quad(f, 0, 40 * sigma, epsabs=1e-13, epsrel=1e-13, limit=200)[0]


def test_expected_rate_is_the_exact_mixture():
    sc = _tiny(rayleigh_scale=1.5)
    p, g_los, g_nlos = sc.los_maps
    for k, x, y in [(0, 0, 0), (1, 0, 0), (1, 3, 3), (0, 2, 1)]:
        want = p[k, x, y] * _rate_by_quad(g_los[k, x, y], 1.5) + (1 - p[k, x, y]) * _rate_by_quad(g_nlos[k, x, y], 1.5)
        assert sc.expected_rate_map()[k, x, y] == pytest.approx(want, rel=1e-10, abs=1e-12)


def test_monte_carlo_equals_the_expected_rate():
    """The env's draws (fading and line of sight, per link and step) average to the exact expected rate: over
    10^6 link-steps (association all: every link's rate is drawn), the mean of (drawn - expected) lies within 2
    standard errors of 0 (|z| = 0.60 here; against P_LoS + 0.01 the same draws give z = -19, against the rate of
    the mean gain z = -11). The UAVs fly random moves, so the links' angles and LoS probabilities span the map."""
    sc = Scenario(width=10, height=10, cell_size=10.0, altitude=30.0, flight_time=20,
                  users=[[1.5, 8.5], [8.0, 2.0], [5.0, 5.0]], obstacles=[], landing=[[0, 0], [1, 0]],
                  channel="al_hourani", los_preset="dense_urban")
    n_envs = 8400  # x 20 steps x 2 UAVs x 3 users = 1,008,000 link-steps
    world = World(sc, n_envs, "all", "team")
    world.reset(seed=43)
    expected = sc.expected_rate_map()
    p = sc.los_maps[0]
    rng = np.random.default_rng(43)
    total = total_sq = 0.0
    count = 0
    p_seen = []
    for _ in range(sc.flight_time):
        out = world.step(rng.integers(0, 4, (n_envs, 2)))
        x, y = world.state.pos[..., 0], world.state.pos[..., 1]  # [B, N]
        want = np.stack([expected[k][x, y] for k in range(sc.n_users)], axis=-1)  # [B, N, K]
        diff = out.link_rate - want
        total += diff.sum()
        total_sq += (diff**2).sum()
        count += diff.size
        p_seen.append(np.stack([p[k][x, y] for k in range(sc.n_users)], axis=-1).ravel())
    assert count >= 1_000_000
    mean = total / count
    se = math.sqrt((total_sq / count - mean**2) / count)
    assert abs(mean) < 2 * se, (mean, se)
    p_seen = np.concatenate(p_seen)
    assert p_seen.min() < 0.3 and p_seen.max() > 0.9  # the links span both states


def test_los_changes_the_draws_not_the_fading_stream():
    """The LoS draw takes no number from the fading stream: after a flight the generators' states are those of the
    deterministic channel, and the rates differ (the draws matter)."""
    sc = _tiny()
    det = sc.replace(channel="deterministic")
    states, rates = [], []
    for s in (sc, det):
        w = World(s, 16)
        w.reset(seed=5)
        acc = []
        for t in range(s.flight_time):
            acc.append(w.step(np.full((16, 1), (0, 1, 2, 3, 2, 3)[t], np.int64)).link_rate.copy())
        states.append(w.state.rng.copy())
        rates.append(np.stack(acc))
    np.testing.assert_array_equal(states[0], states[1])
    assert not np.array_equal(rates[0], rates[1])


def test_reference_is_exact_under_the_mixture():
    """The single DP's value equals its flight flown by the world with expected rates (the mixture), and no flight
    of random moves flown home by the safety controller beats it."""
    sc = _tiny(flight_time=8, users=[[3.5, 3.5], [0.5, 3.5]], los_preset="high_rise")
    plan = optimal_single(sc)
    r = rollout(sc, flight_policy(plan.cells[:, None]), 1, 0, "max_snr", "team", expected=True)
    assert float(r.mean_sum_rate[0]) == pytest.approx(plan.value, rel=1e-12)
    rng = np.random.default_rng(0)
    for _ in range(20):
        moves = rng.integers(0, 4, (sc.flight_time, 1, 1))
        r = rollout(sc, lambda world, m=moves: m[world.t], 1, 0, "max_snr", "team", expected=True)
        assert float(r.mean_sum_rate[0]) <= plan.value + 1e-12


@pytest.mark.parametrize("changes, field, says", [
    (dict(los_preset="metropolis"), "scenario.los_preset", "'suburban', 'urban', 'dense_urban', 'high_rise'"),
    (dict(channel="ray_tracing"), "scenario.channel", "'deterministic', 'al_hourani'"),
    (dict(channel="deterministic", los_preset="high_rise"), "scenario.los_preset", "al_hourani"),
    (dict(links="shared"), "scenario.channel", "orthogonal"),
    (dict(routes=[[[3.0, 3.0]], []], user_speed=0.5), "scenario.channel", "moving users"),
])
def test_bad_channel_refused(changes, field, says):
    table = {k: v for k, v in _tiny().to_dict().items()}
    table.update(changes)
    with pytest.raises(ConfigError) as err:
        Scenario.from_dict(table)
    assert err.value.field == field
    assert says in str(err.value)


def _family_city(**family):
    import tomllib
    from pathlib import Path

    data = tomllib.loads((Path(__file__).parent.parent / "configs" / "family_city_n2.toml").read_text())
    data["scenario"]["family"].update(family)
    return data


def test_family_statistical_line_of_sight_draws_the_same_maps():
    """line_of_sight = "statistical": the same users and buildings as the buildings' family, under the P_LoS of the
    family's own preset; the config's table, written and read back, is the same config."""
    from uavbs_marl.config import config_from_dict

    stat = config_from_dict(_family_city(line_of_sight="statistical", preset="dense_urban"))
    det = config_from_dict(_family_city(preset="dense_urban"))
    assert (stat.template.channel, stat.template.los_preset) == ("al_hourani", "dense_urban")
    assert det.scenario.channel == "deterministic"
    for seed in (0, 7):
        a, b = stat.family.draw(stat.template, seed), det.family.draw(det.template, seed)
        np.testing.assert_array_equal(a.users, b.users)
        np.testing.assert_array_equal(a.obstacles, b.obstacles)
        assert a.los and not b.los
    assert config_from_dict(stat.to_dict()) == stat


@pytest.mark.parametrize("family, field, says", [
    (dict(line_of_sight="statistical", preset=""), "scenario.family.line_of_sight", "needs a city preset"),
    (dict(line_of_sight="statistical", kind="uniform", preset=""), "scenario.family.line_of_sight",
     "not drawn from by kind = 'uniform'"),
    (dict(line_of_sight="lidar"), "scenario.family.line_of_sight", "'buildings', 'statistical'"),
])
def test_bad_family_line_of_sight_refused(family, field, says):
    from uavbs_marl.config import config_from_dict

    with pytest.raises(ConfigError) as err:
        config_from_dict(_family_city(**family))
    assert err.value.field == field
    assert says in str(err.value)


def test_family_preset_and_template_preset_must_agree():
    from uavbs_marl.config import config_from_dict

    data = _family_city(line_of_sight="statistical")
    data["scenario"].update(channel="al_hourani", los_preset="high_rise")
    with pytest.raises(ConfigError) as err:
        config_from_dict(data)
    assert err.value.field == "scenario.los_preset" and "'urban'" in str(err.value)
