"""Exact unpolarised Fresnel reflectance for dielectric and conductor interfaces."""

from __future__ import annotations

import numpy as np

__all__ = ["fresnel_conductor", "fresnel_dielectric"]


_FMAX = float(np.finfo(np.float64).max)


def _nan_to_one(f: np.ndarray) -> np.ndarray:
    """``np.nan_to_num(f, nan=1.0)`` for f >= 0 (NaN -> 1, +inf -> the largest float) without
    its per-call ``np.finfo`` construction."""
    return np.where(np.isnan(f), 1.0, np.minimum(f, _FMAX))


def fresnel_dielectric(cos_i: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """Unpolarised Fresnel reflectance of a real-index interface.

    Parameters
    ----------
    cos_i : (...) cosine of the incident angle, in [0, 1]
    eta : (...) relative index n_transmitted / n_incident (> 0); eta < 1 has total internal
        reflection beyond the critical angle, where the result is 1.
    """
    cos_i = np.minimum(np.maximum(np.asarray(cos_i, dtype=float), 0.0), 1.0)
    eta = np.asarray(eta, dtype=float)
    sin2_t = (1.0 - cos_i * cos_i) / (eta * eta)
    cos_t = np.sqrt(np.maximum(1.0 - sin2_t, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
        rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
        f = 0.5 * (rs * rs + rp * rp)
    # eta = 1 is no interface (F = 0), also at grazing incidence where the formula is 0/0.
    return np.where(eta == 1.0, 0.0, np.where(sin2_t >= 1.0, 1.0, _nan_to_one(f)))


def fresnel_conductor(cos_i: np.ndarray, eta: np.ndarray, kappa: np.ndarray) -> np.ndarray:
    """Unpolarised Fresnel reflectance of a complex index eta + i kappa (relative to the incident side).

    Valid for kappa = 0 as well (then equal to ``fresnel_dielectric``, TIR included).
    """
    cos_i = np.minimum(np.maximum(np.asarray(cos_i, dtype=float), 0.0), 1.0)
    n = np.asarray(eta, dtype=float) + 1j * np.asarray(kappa, dtype=float)
    sin2_i = 1.0 - cos_i * cos_i
    cos_t = np.sqrt(1.0 - sin2_i / (n * n) + 0j)
    with np.errstate(divide="ignore", invalid="ignore"):
        rs = (cos_i - n * cos_t) / (cos_i + n * cos_t)
        rp = (n * cos_i - cos_t) / (n * cos_i + cos_t)
        f = 0.5 * (np.abs(rs) ** 2 + np.abs(rp) ** 2)
    # n = 1 + 0i is no interface (F = 0), also at grazing incidence where the formula is 0/0.
    return np.where(n == 1.0, 0.0, np.minimum(np.maximum(_nan_to_one(f), 0.0), 1.0))
