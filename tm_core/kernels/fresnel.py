"""Exact unpolarised Fresnel reflectance for dielectric and conductor interfaces.

The conductor reflectance has two forms. :func:`fresnel_conductor` evaluates the textbook
amplitudes with a complex index; it is the definition, used by the tables and the flux models.
:func:`fresnel_conductor_real` is the same function rewritten in real arithmetic, several times
faster, for the per-direction hot paths (the exact top lobe of :mod:`tm_core.bsdf`, the conductor
events of the Monte Carlo engine). The two agree to rounding (a few 1e-16; tested), so either
could serve everywhere, but swapping one for the other would move every result at that level.
"""

from __future__ import annotations

import numpy as np

from tm_core.kernels.numerics import TINY

__all__ = ["fresnel_conductor", "fresnel_conductor_real", "fresnel_dielectric"]


_FMAX = float(np.finfo(np.float64).max)


def _nan_to_one(f: np.ndarray) -> np.ndarray:
    """``np.nan_to_num(f, nan=1.0)`` for f >= 0 (NaN -> 1, +inf -> the largest float) without
    its per-call ``np.finfo`` construction."""
    return np.where(np.isnan(f), 1.0, np.minimum(f, _FMAX))


def fresnel_dielectric(cos_i: np.ndarray, eta: np.ndarray, *, with_cos_t: bool = False):
    """Unpolarised Fresnel reflectance of a real-index interface.

    Parameters
    ----------
    cos_i : (...) cosine of the incident angle, in [0, 1]
    eta : (...) relative index n_transmitted / n_incident (> 0); eta < 1 has total internal
        reflection beyond the critical angle, where the result is 1.
    with_cos_t : also return the cosine of the refracted direction (0 under total reflection),
        which the reflectance is computed from: ``(F, cos_t)``.
    """
    cos_i = np.minimum(np.maximum(np.asarray(cos_i, dtype=float), 0.0), 1.0)
    eta = np.asarray(eta, dtype=float)
    # in place on buffers of the broadcast shape (one per intermediate); the operations are
    # those of the textbook form, in its order
    shape = np.broadcast_shapes(cos_i.shape, eta.shape)
    sin2_t = np.multiply(cos_i, cos_i, out=np.empty(shape))
    np.subtract(1.0, sin2_t, out=sin2_t)
    sin2_t /= eta * eta
    cos_t = np.subtract(1.0, sin2_t, out=np.empty(shape))
    np.sqrt(np.maximum(cos_t, 0.0, out=cos_t), out=cos_t)
    ec = np.multiply(eta, cos_t, out=np.empty(shape))
    ei = np.multiply(eta, cos_i, out=np.empty(shape))
    with np.errstate(divide="ignore", invalid="ignore"):
        rs = np.subtract(cos_i, ec, out=np.empty(shape))
        rs /= np.add(cos_i, ec, out=ec)
        rp = np.subtract(ei, cos_t, out=np.empty(shape))
        rp /= np.add(ei, cos_t, out=ei)
        f = np.square(rs, out=rs)
        f += np.square(rp, out=rp)
        f *= 0.5
    if not (eta.ndim == 0 and eta > 1.0):
        # eta = 1 is no interface (F = 0), also at grazing incidence where the formula is 0/0;
        # (into a denser side there is no total reflection (sin2_t < 1) and cos_t > 0: no 0/0)
        f = np.where(eta == 1.0, 0.0, np.where(sin2_t >= 1.0, 1.0, _nan_to_one(f)))
    return (f, cos_t) if with_cos_t else f


def fresnel_conductor(cos_i: np.ndarray, eta: np.ndarray, kappa: np.ndarray) -> np.ndarray:
    """Unpolarised Fresnel reflectance of a complex index eta + i kappa (relative to the incident
    side); arguments broadcast.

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


def fresnel_conductor_real(cos_i: np.ndarray, eta: np.ndarray, kappa: np.ndarray) -> np.ndarray:
    """:func:`fresnel_conductor` in real arithmetic (arguments broadcast; no complex temporaries).

    The closed form of the amplitudes (Born and Wolf; Pharr, Jakob and Humphreys, "Physically
    Based Rendering", 3rd ed., 2016, section 8.2): with c = cos_i and s^2 = 1 - c^2,
    ``a^2 + b^2 = sqrt((eta^2 - kappa^2 - s^2)^2 + 4 eta^2 kappa^2)``,
    ``a = sqrt((a^2 + b^2 + eta^2 - kappa^2 - s^2) / 2)``,
    ``Rs = (a^2 + b^2 - 2 a c + c^2) / (a^2 + b^2 + 2 a c + c^2)``,
    ``Rp = Rs (c^2 (a^2 + b^2) - 2 a c s^2 + s^4) / (c^2 (a^2 + b^2) + 2 a c s^2 + s^4)``,
    F = (Rs + Rp) / 2. Exact for kappa = 0 too (total internal reflection gives a = 0, F = 1);
    eta = 1, kappa = 0 gives 0, also at grazing incidence; NaN propagates. ``eta`` and ``kappa``
    enter only through ``eta^2 - kappa^2`` and ``4 eta^2 kappa^2``: give them the channel axis
    and ``cos_i`` the direction axis, and those are computed once per channel.

    >>> import numpy as np
    >>> c, eta, kappa = np.linspace(0.0, 1.0, 5), np.array([[0.2], [1.5]]), np.array([[3.0], [0.0]])
    >>> bool(np.allclose(fresnel_conductor_real(c, eta, kappa), fresnel_conductor(c, eta, kappa),
    ...                  rtol=0.0, atol=1e-15))
    True
    """
    c = np.clip(cos_i, 0.0, 1.0)
    eta = np.asarray(eta, dtype=float)
    kappa = np.asarray(kappa, dtype=float)
    c2 = c * c
    s2 = 1.0 - c2
    t0 = (np.square(eta) - np.square(kappa)) - s2
    ab2 = np.sqrt(t0 * t0 + 4.0 * np.square(eta * kappa))  # a^2 + b^2
    a = np.sqrt(np.maximum(0.5 * (ab2 + t0), 0.0))
    two_ac = 2.0 * a * c
    # The denominators vanish only with no interface (eta = 1, kappa = 0) at grazing incidence,
    # where the numerators vanish too: floored at TINY.
    rs = (ab2 - two_ac + c2) / np.maximum(ab2 + two_ac + c2, TINY)
    u = c2 * ab2 + s2 * s2
    v = two_ac * s2
    rp = rs * (u - v) / np.maximum(u + v, TINY)
    f = np.clip(0.5 * (rs + rp), 0.0, 1.0)
    # eta = 1 + 0i is no interface: 0, also at grazing incidence where the form above is 0/0.
    return np.where((eta == 1.0) & (kappa == 0.0), 0.0, f)
