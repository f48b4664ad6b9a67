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
def rate(gain, fading_db):
    """Equations (3) and (5): log2(1 + P/N * d^-alpha * beta * 10^(X/10)), with gain = P/N d^-alpha beta."""
    # 10^(X/10) = exp(X ln(10) / 10) and log2(v) = ln(v) / ln(2): the same numbers, cheaper to compute.
    return np.log(1.0 + gain * np.exp(fading_db * _LN10_OVER_10)) * _INV_LN2


def large_scale_gain(
    snr_db: float, distance_m: np.ndarray, pathloss_exponent: float, shadowed: np.ndarray, shadow_attenuation: float
) -> np.ndarray:
    """P/N * d^-alpha * beta_shadow, with beta = shadow_attenuation where shadowed and 1 elsewhere (eq. 5)."""
    beta = np.where(shadowed, shadow_attenuation, 1.0)
    return 10.0 ** (snr_db / 10.0) * distance_m ** (-pathloss_exponent) * beta


_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(256)


@njit(cache=True)
def _expected_rate(gain, sigma, nodes, weights):
    out = np.empty(gain.size)
    g = gain.ravel()
    # The Rayleigh density x/sigma^2 exp(-x^2 / 2 sigma^2) is below 1e-30 past 12 sigma.
    half = 6.0 * sigma
    for i in range(g.size):
        acc = 0.0
        for j in range(nodes.size):
            x = half * (nodes[j] + 1.0)
            pdf = x / (sigma * sigma) * np.exp(-x * x / (2.0 * sigma * sigma))
            acc += weights[j] * half * pdf * rate(g[i], x)
        out[i] = acc
    return out.reshape(gain.shape)


def expected_rate(gain: np.ndarray, sigma: float) -> np.ndarray:
    """E_X[log2(1 + gain * 10^(X/10))] for X ~ Rayleigh(sigma), elementwise (sigma = 0: no fading)."""
    gain = np.asarray(gain, dtype=np.float64)
    if sigma == 0.0:
        return np.log2(1.0 + gain)
    return _expected_rate(gain, float(sigma), _GL_NODES, _GL_WEIGHTS)
