"""The channel of the paper, equations (3)-(5), its expectation over the fading, and the generator."""

import math

import numpy as np
import pytest
from numba import njit

from uavbs_marl import Scenario
from uavbs_marl.envs.channel import expected_rate, large_scale_gain, rate, rayleigh, seed_state, uniform

# ---------------------------------------------------------------------- equations (3)-(5), literally
# P/N = 20 dB, UAV at H = 20 m above a point 3 m and 4 m away from the user along x and y.
PN = 10 ** (20 / 10)  # = 100
D = math.sqrt(20**2 + 3**2 + 4**2)  # eq. (4): sqrt(425) m


def _paper_rate(pn, d, alpha, x, beta):
    """Eq. (3) with (5), typed in from the paper: log2(1 + P/N d^-alpha 10^(X/10) beta)."""
    return math.log2(1 + pn * d ** (-alpha) * 10 ** (x / 10) * beta)


@pytest.mark.parametrize("beta", [1.0, 0.01])
@pytest.mark.parametrize("x", [0.0, 0.3, 1.2533, 4.0])
def test_rate_is_equations_3_to_5(beta, x):
    shadowed = beta != 1.0
    gain = large_scale_gain(20.0, np.array([D]), 2.0, np.array([shadowed]), 0.01)[0]
    assert gain == pytest.approx(100 / 425 * beta, rel=1e-14)
    assert rate(gain, x) == pytest.approx(_paper_rate(PN, D, 2.0, x, beta), rel=1e-13)


def test_rate_hand_values():
    # log2(1 + 100/425) and log2(1 + 100/425 * 10^0.1): numbers worked out on paper
    assert rate(100 / 425, 0.0) == pytest.approx(0.3048545815, abs=1e-9)
    assert rate(100 / 425, 1.0) == pytest.approx(math.log2(1 + 0.2352941176470588 * 1.2589254117941673), rel=1e-13)
    assert rate(0.0, 3.0) == 0.0


def test_large_scale_gain_other_exponent_and_arrays():
    d = np.array([[D, 2 * D], [20.0, 1.0]])
    sh = np.array([[False, True], [True, False]])
    g = large_scale_gain(20.0, d, 3.0, sh, 0.01)
    want = np.array([[100 * 425**-1.5, 100 * (2 * D) ** -3 * 0.01], [100 * 20.0**-3 * 0.01, 100.0]])
    np.testing.assert_allclose(g, want, rtol=1e-13)


def test_paper_gain_map_cell_by_hand():
    sc = Scenario.paper()
    pn = 10 ** (23.52 / 10)
    # cell (0, 0) has its centre at (0.5, 0.5); user 1 at (5, 12) is in sight, user 2 (12, 8) is not
    d1_sq = 20**2 + 4.5**2 + 11.5**2
    d2_sq = 20**2 + 11.5**2 + 7.5**2
    assert sc.distance_map()[0, 0, 0] == pytest.approx(math.sqrt(d1_sq), rel=1e-14)
    assert sc.gain_map[0, 0, 0] == pytest.approx(pn / d1_sq, rel=1e-13)
    assert sc.gain_map[1, 0, 0] == pytest.approx(pn / d2_sq * 0.01, rel=1e-13)
    # cells of 2 m double the horizontal offsets (the altitude stays 20 m)
    sc2 = sc.replace(cell_size=2.0)
    assert sc2.distance_map()[0, 0, 0] == pytest.approx(math.sqrt(400 + 9.0**2 + 23.0**2), rel=1e-14)


# ---------------------------------------------------------------------- expectation over the fading
GAINS = [1e-4, 100 / 425, 1.0, 50.0, 1e4]


def _expected_by_trapezoid(g, sigma, n):
    x = np.linspace(0.0, 16.0 * sigma, n)  # the density is < 1e-50 beyond 16 sigma
    pdf = x / sigma**2 * np.exp(-(x**2) / (2 * sigma**2))
    return np.trapezoid(pdf * np.log2(1 + g * 10 ** (x / 10)), x)


@pytest.mark.parametrize("sigma", [0.5, 1.0, 3.0])
def test_expected_rate_against_trapezoid(sigma):
    got = expected_rate(np.array(GAINS), sigma)
    coarse = np.array([_expected_by_trapezoid(g, sigma, 100_001) for g in GAINS])
    fine = np.array([_expected_by_trapezoid(g, sigma, 200_001) for g in GAINS])
    # the trapezoid rule alone is good to ~5e-10 here (error ~ h^2); Richardson extrapolation of the
    # two grids cancels the h^2 term, leaving ~1e-14, which tests the claimed ~1e-12 accuracy
    np.testing.assert_allclose(got, fine, rtol=1e-8)
    np.testing.assert_allclose(got, (4 * fine - coarse) / 3, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("sigma", [1.0, 2.0])
def test_expected_rate_against_monte_carlo(sigma):
    n = 1_000_000
    x = np.random.default_rng(7).rayleigh(sigma, size=n)  # numpy's generator: independent of ours
    got = expected_rate(np.array(GAINS), sigma)
    for g, e in zip(GAINS, got):
        r = np.log2(1 + g * 10 ** (x / 10))
        se = r.std() / math.sqrt(n)
        assert abs(r.mean() - e) < 5 * se, (g, r.mean(), e, se)


def test_expected_rate_without_fading_and_small_sigma():
    g = np.array(GAINS)
    np.testing.assert_allclose(expected_rate(g, 0.0), np.log2(1 + g), rtol=1e-15)
    # continuity at sigma -> 0: E[X] = 1.25 sigma, so the rate moves by about g/(1+g) * 0.29 sigma
    np.testing.assert_allclose(expected_rate(g, 1e-6), np.log2(1 + g), atol=1e-6)
    # shapes are kept and fading helps on average here (X > 0: 10^(X/10) > 1)
    m = np.array([[0.1, 1.0], [10.0, 100.0]])
    assert expected_rate(m, 1.0).shape == (2, 2)
    assert (expected_rate(m, 1.0) > np.log2(1 + m)).all()


# ---------------------------------------------------------------------- splitmix64 generator
@njit
def _draw(rng, b, n):
    out = np.empty(n)
    for i in range(n):
        out[i] = uniform(rng, b)
    return out


@njit
def _draw_rayleigh(rng, n, sigma):
    out = np.empty(n)
    for i in range(n):
        out[i] = rayleigh(uniform(rng, 0), sigma)
    return out


def test_splitmix64_reference_values():
    # splitmix64 from state 0 (Vigna's reference splitmix64.c): e220a8397b1dcdaf, 6e789e6aa1b965f4, ...
    rng = np.zeros(1, dtype=np.uint64)
    want = [0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4, 0x06C45D188009454F, 0xF88BB8A8724C81EC]
    got = _draw(rng, 0, 4)
    assert got.tolist() == [(w >> 11) / 2**53 for w in want]


def test_uniform_range_moments_reproducible():
    n = 200_000
    rng = np.array([seed_state(3, 0)], dtype=np.uint64)
    u = _draw(rng, 0, n)
    assert u.min() >= 0.0 and u.max() < 1.0
    assert abs(u.mean() - 0.5) < 5 * math.sqrt(1 / 12 / n)
    # standard error of the sample variance: sqrt((mu4 - var^2) / n) = sqrt((1/80 - 1/144) / n)
    assert abs(u.var() - 1 / 12) < 5 * math.sqrt(1 / 180 / n)
    hist = np.bincount((u * 20).astype(int), minlength=20)
    expect = n / 20
    chi2 = ((hist - expect) ** 2 / expect).sum()
    assert chi2 < 50  # 19 degrees of freedom: P(chi2 > 50) ~ 1e-4
    # reproducible: the same seed gives the same stream, and the state advanced
    again = _draw(np.array([seed_state(3, 0)], dtype=np.uint64), 0, n)
    np.testing.assert_array_equal(u, again)
    assert rng[0] != seed_state(3, 0)
    # the largest value: (2^53 - 1) / 2^53 < 1
    assert (2**53 - 1) * 2.0**-53 < 1.0


def test_streams_and_seeds_differ():
    n = 50_000
    states = np.array([seed_state(0, 0), seed_state(0, 1), seed_state(1, 0), seed_state(2**40, 5)], dtype=np.uint64)
    assert len(set(states.tolist())) == 4
    draws = np.stack([_draw(states, b, n) for b in range(4)])
    for i in range(4):
        for j in range(i + 1, 4):
            assert (draws[i] != draws[j]).mean() > 0.999
            assert abs(np.corrcoef(draws[i], draws[j])[0, 1]) < 5 / math.sqrt(n)
    # drawing from stream 1 does not touch stream 0
    st = np.array([seed_state(9, 0), seed_state(9, 1)], dtype=np.uint64)
    s0 = st[0]
    _draw(st, 1, 10)
    assert st[0] == s0


def test_rayleigh_samples_moments():
    sigma, n = 1.7, 400_000
    x = _draw_rayleigh(np.array([seed_state(11, 0)], dtype=np.uint64), n, sigma)
    mean, var = sigma * math.sqrt(math.pi / 2), (4 - math.pi) / 2 * sigma**2
    assert (x >= 0).all()
    assert abs(x.mean() - mean) < 5 * math.sqrt(var / n)
    # standard error of the sample variance: sqrt((mu4 - var^2) / n), mu4 the 4th central moment;
    # for Rayleigh E[X^4] = 8 sigma^4, so mu4 = 8s^4 - 4 m E[X^3] + 6 m^2 E[X^2] - 3 m^4
    ex2, ex3 = 2 * sigma**2, 3 * math.sqrt(math.pi / 2) * sigma**3
    mu4 = 8 * sigma**4 - 4 * mean * ex3 + 6 * mean**2 * ex2 - 3 * mean**4
    assert abs(x.var() - var) < 5 * math.sqrt((mu4 - var**2) / n)


def test_rayleigh_is_the_inverse_cdf():
    u = np.array([0.0, 1e-9, 0.25, 0.5, 0.9, 1 - 2**-53])
    x = np.array([rayleigh(v, 2.0) for v in u])
    cdf = 1 - np.exp(-(x**2) / (2 * 2.0**2))  # F(x) = 1 - exp(-x^2 / 2 sigma^2)
    np.testing.assert_allclose(cdf, u, rtol=1e-9, atol=1e-15)
    assert np.isfinite(x).all() and x[0] == 0.0


# ---------------------------------------------------------------------- calibration against Fig. 3
def test_paper_calibration():
    """P/N = 23.52 dB puts the exact optimum just above Fig. 3's Q-net plateau (1.35-1.37) and a
    random flight near Fig. 3's early level (about 0.75-1.1 in the first episodes)."""
    from uavbs_marl.envs.rollout import random_policy, rollout
    from uavbs_marl.references.optimal import optimal_single

    sc = Scenario.paper()
    assert sc.snr_db == 23.52
    best = optimal_single(sc).value
    assert 1.37 < best < 1.45
    rnd = rollout(sc, random_policy(0), n_envs=4000, seed=0, expected=True).mean_sum_rate
    assert 0.6 < rnd.mean() < 1.0
    assert rnd.max() <= best + 1e-9  # no flight beats the optimum
