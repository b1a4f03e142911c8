"""Henyey-Greenstein phase function and the fitted HG <-> GGX functions of the TM6 release.

The fits are those of Randrianandrasana, Callet and Lucas (2021), "Transfer matrix based layered
materials rendering"; formulas, constants and values: docs/kernels.md#henyey-greenstein-functions.
"""

from __future__ import annotations

import numpy as np

from tm_core.kernels.ggx import ALPHA_MIN

__all__ = [
    "G_FIT_A0",
    "G_FIT_C",
    "G_FIT_P",
    "G_FLOOR",
    "HG_ISOTROPIC",
    "backscatter_fraction_exact",
    "backscatter_fraction_fit",
    "ggx_to_hg",
    "hg_cdf",
    "hg_phase",
    "hg_quantile",
    "hg_to_ggx",
    "refract_asymmetry",
    "sample_hg",
]

#: The constants c, alpha_0 and p of G(alpha) = -c + (1 + c) / (1 + (alpha / alpha_0)^p).
G_FIT_C = 0.085
G_FIT_A0 = 0.5
G_FIT_P = 1.3
#: alpha(g) floors g here: every g <= 0.2 maps to alpha = 1.
G_FLOOR = 0.2
#: Below this |g| :func:`sample_hg` samples the phase function as isotropic: its inversion is 0/0
#: at g = 0. (:func:`hg_cdf` and :func:`hg_quantile` are exact at every g.)
HG_ISOTROPIC = 1e-3


def hg_phase(cos_theta: np.ndarray, g: np.ndarray | float) -> np.ndarray:
    """HG phase function per steradian; ``cos_theta`` between propagation directions."""
    g = np.asarray(g, dtype=float)
    denom = 1.0 + g * g - 2.0 * g * np.asarray(cos_theta)
    return (1.0 - g * g) / (4.0 * np.pi * denom * np.sqrt(denom))


def sample_hg(g: np.ndarray | float, u: np.ndarray) -> np.ndarray:
    """Cosine (to the propagation direction) of an HG-distributed scattering direction."""
    g = np.asarray(g, dtype=float)
    u = np.asarray(u, dtype=float)
    small = np.abs(g) < HG_ISOTROPIC  # nearly isotropic: the inversion below is 0/0 at g = 0
    gs = np.where(small, 1.0, g)
    s = (1.0 - gs * gs) / (1.0 - gs + 2.0 * gs * u)
    cos_hg = (1.0 + gs * gs - s * s) / (2.0 * gs)
    return np.clip(np.where(small, 1.0 - 2.0 * u, cos_hg), -1.0, 1.0)


def hg_cdf(cos_theta: np.ndarray, g: float) -> np.ndarray:
    """P(cos <= ``cos_theta``) of the HG scattering cosine, in a form without cancellation at any
    g (g = 0 included): (1 - g)(1 + c) / ((1 + g + s) s), s = sqrt(1 + g^2 - 2 g c)."""
    c = np.asarray(cos_theta, dtype=float)
    s = np.sqrt(np.maximum(1.0 + g * g - 2.0 * g * c, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (1.0 - g) * (1.0 + c) / ((1.0 + g + s) * s)
    return np.clip(np.nan_to_num(u, nan=1.0), 0.0, 1.0)


def hg_quantile(u: np.ndarray, g: float) -> np.ndarray:
    """The inverse of :func:`hg_cdf`, without cancellation at any g:
    c = (2u(1 - g)(1 + g^2) + 2g u^2 (1 + g^2) - (1 - g)^2) / (1 - g + 2gu)^2 (the same map as
    :func:`sample_hg` for |g| >= HG_ISOTROPIC, to ~1e-13; sample_hg, which the Monte Carlo
    reference uses, is isotropic below)."""
    u = np.asarray(u, dtype=float)
    a = 1.0 + g * g
    d = 1.0 - g + 2.0 * g * u
    return np.clip((2.0 * u * (1.0 - g) * a + 2.0 * g * u * u * a - (1.0 - g) ** 2) / (d * d),
                   -1.0, 1.0)


def ggx_to_hg(alpha: np.ndarray) -> np.ndarray:
    """G(alpha): HG asymmetry equivalent to a GGX lobe (paper Eq. 15, release fit)."""
    a = np.minimum(np.maximum(np.asarray(alpha, dtype=float), 0.0), 1.0)
    g = -G_FIT_C + (1.0 + G_FIT_C) / (1.0 + (a / G_FIT_A0) ** G_FIT_P)
    return np.minimum(np.maximum(g, 0.0), 1.0)


def hg_to_ggx(g: np.ndarray) -> np.ndarray:
    """alpha(g): inverse of ``ggx_to_hg``; g is floored at 0.2, alpha clamped to [ALPHA_MIN, 1]."""
    # clip to [-1, 1], then floor at G_FLOOR, in one step
    g = np.minimum(np.maximum(np.asarray(g, dtype=float), G_FLOOR), 1.0)
    x = np.maximum((1.0 + G_FIT_C) / (g + G_FIT_C) - 1.0, 0.0)
    # x ** (1 / G_FIT_P) as exp(log(x) / G_FIT_P): ~1.6x faster than pow, equal to ~6e-16
    # relative; x = 0 (g = 1) gives exp(-inf) = 0 as pow does.
    with np.errstate(divide="ignore"):
        a = G_FIT_A0 * np.exp(np.log(x) * (1.0 / G_FIT_P))
    return np.minimum(np.maximum(a, ALPHA_MIN), 1.0)


def backscatter_fraction_fit(g: np.ndarray) -> np.ndarray:
    """B(g): the release's quadratic fit of the HG mass beyond 90 degrees of the beam.

    Clamped to [0, 0.5] for g >= 0 (so B(0) = 0.5, the exact isotropic value) and 1 - B(|g|) for
    g < 0.
    """
    g = np.asarray(g, dtype=float)
    a = np.abs(g)
    b = np.minimum(np.maximum(0.5039 - 0.8254 * a + 0.3226 * a * a, 0.0), 0.5)
    return np.where(g < 0, 1.0 - b, b)


def backscatter_fraction_exact(g: np.ndarray) -> np.ndarray:
    """Exact HG probability of scattering more than 90 degrees from the propagation direction."""
    g = np.asarray(g, dtype=float)
    small = np.abs(g) < 1e-6
    gs = np.where(small, 0.5, g)
    b = (1.0 - gs * gs) / (2.0 * gs) * (1.0 / np.sqrt(1.0 + gs * gs) - 1.0 / (1.0 + gs))
    # Near g = 0 the series is 1/2 - 3g/4 + O(g^3).
    return np.where(small, 0.5 - 0.75 * g, b)


def refract_asymmetry(g: np.ndarray, eta_ratio: np.ndarray) -> np.ndarray:
    """h(g; n_i/n_j) = min(1, sqrt(max(0, 1 - (1 - g^2) (n_i/n_j)^(3/4)))) (paper Eq. 17)."""
    g = np.asarray(g, dtype=float)
    v = 1.0 - (1.0 - g * g) * np.asarray(eta_ratio, dtype=float) ** 0.75
    return np.minimum(1.0, np.sqrt(np.maximum(v, 0.0)))
