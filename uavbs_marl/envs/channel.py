"""The radio channel of the paper, equations (3)-(5), written once.

    R_k = log2(1 + P/N * L_k),   L_k = d_k^-alpha * 10^(X/10) * beta,   X ~ Rayleigh(sigma)

The deterministic part ``g = P/N * d^-alpha * beta`` (the *large-scale gain*) depends only on the
cell and the user, so it is computed once per scenario; the fading term is drawn per link and time
step inside the compiled step (`rate`), and its expectation over X is computed here by Gauss-Legendre
quadrature (`expected_rate`), accurate to about 1e-12 for the gains that occur.

The random numbers come from a counter-free splitmix64 generator whose whole state is one uint64
per environment, so a batch of B worlds carries B independent, reproducible streams and the
PettingZoo path (B = 1) draws exactly what the batched path draws for the same seed.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._numba_cache import readonly

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_INV53 = 1.0 / 9007199254740992.0  # 2**-53
_LN10_OVER_10 = np.log(10.0) / 10.0
_INV_LN2 = 1.0 / np.log(2.0)


@njit(cache=True, inline="always")
def splitmix64(state):
    """One step of splitmix64: returns (new_state, 64 random bits)."""
    state = state + _GOLDEN
    z = state
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    return state, z ^ (z >> _S31)


@njit(cache=True, inline="always")
def uniform(rng, b):
    """A uniform number in [0, 1) from stream b of the array of generator states `rng`."""
    s, z = splitmix64(rng[b])
    rng[b] = s
    return (z >> _S11) * _INV53


def seed_state(seed: int, stream: int = 0) -> np.uint64:
    """Generator state for a seed (any Python int) and a stream index, well mixed."""
    s = np.uint64((int(seed) * 0x2545F4914F6CDD1D + int(stream) * 0x632BE59BD9B4E019) & 0xFFFFFFFFFFFFFFFF)
    for _ in range(2):  # scramble so that nearby seeds give unrelated streams
        s, z = splitmix64(s)
        s = np.uint64(z)
    return s


@njit(cache=True, inline="always")
def rayleigh(u, sigma):
    """Inverse-CDF sample of a Rayleigh(sigma) variable from a uniform u in [0, 1)."""
    return sigma * np.sqrt(-2.0 * np.log(1.0 - u))


@njit(cache=True, inline="always")
def fading_factor(fading_db):
    """10^(X/10), as exp(X ln(10) / 10): the same number, cheaper to compute."""
    return np.exp(fading_db * _LN10_OVER_10)


@njit(cache=True, inline="always")
def rate_of_factor(gain, factor):
    """log2(1 + gain * factor), as ln(v) / ln(2): `rate` with the fading's factor 10^(X/10) given."""
    return np.log(1.0 + gain * factor) * _INV_LN2


@njit(cache=True, inline="always")
def rate(gain, fading_db):
    """Equations (3) and (5): log2(1 + P/N * d^-alpha * beta * 10^(X/10)), with gain = P/N d^-alpha beta."""
    return rate_of_factor(gain, fading_factor(fading_db))


def large_scale_gain(
    snr_db: float, distance_m: np.ndarray, pathloss_exponent: float, shadowed: np.ndarray, shadow_attenuation: float
) -> np.ndarray:
    """P/N * d^-alpha * beta_shadow, with beta = shadow_attenuation where shadowed and 1 elsewhere (eq. 5)."""
    beta = np.where(shadowed, shadow_attenuation, 1.0)
    return 10.0 ** (snr_db / 10.0) * distance_m ** (-pathloss_exponent) * beta


_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(256)


@njit(cache=True)
def _expected_rate(g, sigma, nodes, weights):
    """The expected rate of each gain of the flat array g."""
    out = np.empty(g.size)
    # The Rayleigh density x/sigma^2 exp(-x^2 / 2 sigma^2) is below 1e-30 past 12 sigma.
    half = 6.0 * sigma
    # what depends on the node only, once: its weight times the density, and rate()'s 10^(X/10) (the same
    # operations in the same order as computed per gain, so the same numbers: one log per gain and node)
    coef = np.empty(nodes.size)
    fade = np.empty(nodes.size)
    for j in range(nodes.size):
        x = half * (nodes[j] + 1.0)
        pdf = x / (sigma * sigma) * np.exp(-x * x / (2.0 * sigma * sigma))
        coef[j] = weights[j] * half * pdf
        fade[j] = fading_factor(x)
    for i in range(g.size):
        acc = 0.0
        for j in range(nodes.size):
            acc += coef[j] * rate_of_factor(g[i], fade[j])
        out[i] = acc
    return out


def expected_rate(gain: np.ndarray, sigma: float) -> np.ndarray:
    """E_X[log2(1 + gain * 10^(X/10))] for X ~ Rayleigh(sigma), elementwise (sigma = 0: no fading)."""
    gain = np.asarray(gain, dtype=np.float64)
    if sigma == 0.0:
        return np.log2(1.0 + gain)
    # flat and read-only: one compiled form for every shape
    return _expected_rate(readonly(gain.ravel(), np.float64), float(sigma), _GL_NODES, _GL_WEIGHTS).reshape(gain.shape)


# ---------------------------------------------------------------------- co-channel interference
# With shared links a served user's rate is log2(1 + S_s / (1 + I)), I = sum of the other transmitting
# UAVs' S_j, every S_n = g_n 10^(X_n/10) with independent fading. Its expectation is an integral over
# the fading of every link; Hamdi's lemma turns it into one integral over z for any number of links:
#
#     E[ln(1 + S / (1 + I))] = int_0^inf e^-z / z * (1 - M_S(z)) * prod_j M_j(z) dz,
#     M_n(z) = E[exp(-z S_n)]  (the moment generating function of one link, a 1-D integral over X).
#
# (From ln(1 + a) = int_0^inf (1 - e^-az) e^-z / z dz with a = S / (1 + I), then the same with
# a = S + I and a = I: ln(1 + S/(1+I)) = ln(1 + S + I) - ln(1 + I), and independence factors the
# expectation of e^-z(S + I).) With z = e^u the integrand is smooth and bounded in u, so a
# Gauss-Legendre rule in u evaluates it; the weights, e^-z and 1/ln 2 fold into the serving link's
# table A and the interferers contribute M: rate = sum_q A_s[q] prod_j M_j[q].
# Nodes per unit of u: 3.5 gives 1e-13 against a direct 2-D quadrature over both links' fading.
NODES_PER_UNIT = 3.5
MIN_NODES = 128
# Past z = 40, e^-z < 5e-18; below z = 1e-14 / (largest S), 1 - M_S(z) < 1e-14 relative.
_Z_MAX = 40.0


@njit(cache=True)
def _mgf_tables(gain, sigma, u_nodes, u_weights, x_nodes, x_weights, table_a, table_m):
    """table_m[i, q] = E[exp(-z_q g_i 10^(X/10))], table_a[i, q] = w_q e^-z_q (1 - table_m[i, q]) / ln 2."""
    half = 6.0 * sigma
    for i in range(gain.size):
        g = gain[i]
        for q in range(u_nodes.size):
            z = np.exp(u_nodes[q])
            m = 0.0
            one_minus = 0.0
            if sigma == 0.0:
                m = np.exp(-z * g)
                one_minus = -np.expm1(-z * g)
            else:
                for j in range(x_nodes.size):
                    x = half * (x_nodes[j] + 1.0)
                    w = x_weights[j] * half * x / (sigma * sigma) * np.exp(-x * x / (2.0 * sigma * sigma))
                    c = z * g * np.exp(x * _LN10_OVER_10)
                    m += w * np.exp(-c)
                    one_minus += w * -np.expm1(-c)
            table_m[i, q] = m
            table_a[i, q] = u_weights[q] * np.exp(-z) * one_minus * _INV_LN2


def interference_tables(gain: np.ndarray, sigma: float, nodes: int | None = None):
    """(A, M), each gain.shape + (Q,): the tables of the shared-link expected rate (see above).

    The u range covers every gain in `gain` (its lower end follows the largest S); Q = `nodes`, by
    default NODES_PER_UNIT per unit of u (at least MIN_NODES)."""
    gain = np.ascontiguousarray(gain, dtype=np.float64)
    g_max = float(gain.max(initial=0.0)) * 10.0 ** (12.0 * sigma / 10.0)  # S at the largest X of the rule
    u_lo = np.log(1e-14 / max(g_max, 1e-300)) if g_max > 0 else np.log(1e-14)
    u_hi = np.log(_Z_MAX)
    if nodes is None:
        nodes = max(MIN_NODES, int(np.ceil(NODES_PER_UNIT * (u_hi - u_lo))))
    t, w = np.polynomial.legendre.leggauss(nodes)
    u = u_lo + (u_hi - u_lo) * (t + 1.0) / 2.0
    w = w * (u_hi - u_lo) / 2.0
    a = np.empty((gain.size, nodes))
    m = np.empty((gain.size, nodes))
    _mgf_tables(readonly(gain.ravel(), np.float64), float(sigma), u, w, _GL_NODES, _GL_WEIGHTS, a, m)
    return a.reshape(gain.shape + (nodes,)), m.reshape(gain.shape + (nodes,))


@njit(cache=True, inline="always")
def received_power(gain, fading_db):
    """S = P/N d^-alpha beta 10^(X/10), the received signal over the noise (what `rate` takes the log of)."""
    return gain * np.exp(fading_db * _LN10_OVER_10)


@njit(cache=True, inline="always")
def sinr_rate(signal, interference):
    """log2(1 + S / (1 + I)) with S = g 10^(X/10) of the serving link and I the others' sum (shared links)."""
    return np.log(1.0 + signal / (1.0 + interference)) * _INV_LN2


# ---------------------------------------------------------------------- probabilistic line of sight
# Al-Hourani, Kandeepan and Lardner (2014, "Optimal LAP altitude for maximum coverage", IEEE Wireless Commun.
# Lett. 3(6)): an air-to-ground link is in line of sight with the probability
#
#     P_LoS(theta) = 1 / (1 + a exp(-b (theta - a))),   theta = the elevation angle in degrees,
#
# and its path loss is the free-space one plus an excess loss eta_LoS or eta_NLoS (dB). Here the free-space part
# is the project's P/N d^-alpha, so a link's large-scale gain is P/N d^-alpha 10^(-eta/10), eta by its state.
# (a, b) are the paper's fit to ray tracing over ITU-R P.1410's built-up settings (envs.families.CITY_PRESETS, the
# same names), with its excess losses eta_LoS and eta_NLoS at 2 GHz: (a, b, eta_LoS, eta_NLoS) per preset.
AL_HOURANI_PRESETS = {
    "suburban": (4.88, 0.43, 0.1, 21.0),
    "urban": (9.61, 0.16, 1.0, 20.0),
    "dense_urban": (12.08, 0.11, 1.6, 23.0),
    "high_rise": (27.23, 0.08, 2.3, 34.0),
}
_LOS_SALT = np.uint64(0xD1B54A32D192ED03)
_TWO53 = 9007199254740992.0


def elevation_deg(altitude_m, horizontal_m) -> np.ndarray:
    """The elevation angle, in degrees, of a UAV at `altitude_m` seen from a user `horizontal_m` away on the ground."""
    return np.degrees(np.arctan2(altitude_m, horizontal_m))


def los_probability(theta_deg, a: float, b: float) -> np.ndarray:
    """Al-Hourani et al.'s P_LoS(theta) = 1 / (1 + a exp(-b (theta - a))), theta in degrees."""
    return 1.0 / (1.0 + a * np.exp(-b * (np.asarray(theta_deg, dtype=np.float64) - a)))


def excess_factor(eta_db: float) -> float:
    """10^(-eta/10): the factor an excess loss of eta dB puts on the gain."""
    return 10.0 ** (-eta_db / 10.0)


def los_mixture_rate(p_los: np.ndarray, gain_los: np.ndarray, gain_nlos: np.ndarray, sigma: float) -> np.ndarray:
    """The exact expected rate under the LoS mixture: P_LoS E[rate | LoS] + (1 - P_LoS) E[rate | NLoS], each the
    expectation over the fading (`expected_rate`, the same quadrature as every other expected rate)."""
    return p_los * expected_rate(gain_los, sigma) + (1.0 - p_los) * expected_rate(gain_nlos, sigma)


@njit(cache=True, inline="always")
def los_uniform(u):
    """The uniform number in [0, 1) of a link's line-of-sight draw, from the uniform u of its fading draw: a
    splitmix64 hash of u's 53 bits with a salt of its own. A second number per link and step that takes nothing
    from the fading stream (the stream, and every draw of the default channel, stay as they are), the same in the
    batched and the PettingZoo path, and as independent of u as the generator's outputs are of each other."""
    _, z = splitmix64(np.uint64(u * _TWO53) ^ _LOS_SALT)
    return (z >> _S11) * _INV53
