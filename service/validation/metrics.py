"""The comparisons of the harness: lobe shape against the Monte Carlo slice, and reciprocity."""

from __future__ import annotations

import math

import numpy as np

import tm_core
from tm_core.api import LobeModel

__all__ = ["lobe_l1", "reciprocity_error", "reciprocity_pairs"]


def lobe_l1(
    model_fcos: np.ndarray, mc_fcos: np.ndarray, mc_stderr: np.ndarray
) -> tuple[float, float]:
    """Relative L1 distance of an in-plane f cos slice to the mc slice, and its noise floor.

    Parameters
    ----------
    model_fcos, mc_fcos, mc_stderr : (M, C) arrays on the same outgoing directions.

    Returns
    -------
    (sum |f_model - f_mc| / sum f_mc, sqrt(2/pi) sum s.e. / sum f_mc): the second number is the
    expected value of the first for a model equal to the true BRDF (Gaussian mc noise), the
    floor below which the metric cannot resolve a difference. Both are NaN if the mc slice sums
    to zero or less.
    """
    total = float(np.sum(mc_fcos))
    if not total > 0:
        return float("nan"), float("nan")
    return (float(np.sum(np.abs(model_fcos - mc_fcos)) / total),
            float(math.sqrt(2.0 / math.pi) * np.sum(mc_stderr) / total))


def reciprocity_pairs(n_pairs: int = 400, seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """(wi, wo), each (n_pairs, 3): cosines uniform in (0.05, 1], azimuths uniform in [0, 2 pi)."""
    rng = np.random.default_rng(seed)
    mu = rng.uniform(0.05, 1.0, (2, n_pairs))
    phi = rng.uniform(0.0, 2 * np.pi, (2, n_pairs))
    s = np.sqrt(1 - mu * mu)
    w = np.stack([s * np.cos(phi), s * np.sin(phi), mu], axis=-1)
    return w[0], w[1]


def reciprocity_error(
    stack: tm_core.Stack, model: str | LobeModel, wi: np.ndarray, wo: np.ndarray
) -> float:
    """sum |f(wi, wo) - f(wo, wi)| / sum (f(wi, wo) + f(wo, wi)) / 2 over the pairs and channels.

    0 for a reciprocal BRDF (and where the BRDF vanishes on every pair).
    """
    a = np.asarray(tm_core.brdf(stack, wi, wo, model=model))
    b = np.asarray(tm_core.brdf(stack, wo, wi, model=model))
    den = np.sum(0.5 * (a + b))
    return float(np.sum(np.abs(a - b)) / den) if den > 0 else 0.0
