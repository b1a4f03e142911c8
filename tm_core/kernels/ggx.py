"""Isotropic GGX (Trowbridge-Reitz) microfacet kernels, vectorised over leading axes.

Conventions: local frame with z along the normal; directions are unit vectors pointing away from
the surface; Smith masking is the *uncorrelated* product G2 = G1(wi) G1(wo)
(docs/kernels.md#conventions).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "ALPHA_MIN",
    "GRAZING_COS",
    "SMOOTH_ALPHA",
    "flip",
    "microfacet_reflection",
    "ndf",
    "normalize",
    "reflect",
    "reflection_pdf",
    "reflection_terms",
    "sample_vndf",
    "smith_g1",
    "smith_lambda",
    "vndf_pdf",
]

#: Smallest GGX alpha used in evaluation: a smooth lobe is represented by this (D peak 3e7 / sr).
ALPHA_MIN = 1e-4
#: Below this cosine a direction is grazing: Lambda -> inf, G1 -> 0.
GRAZING_COS = 1e-7
#: GGX roughness below which an interface is smooth: every model and the Monte Carlo engine treat
#: it as a delta event (a mirror reflection or a refraction), not as a microfacet lobe. The value
#: is pbrt-v4's. (A fitted lobe may still carry a smaller alpha: evaluation floors it at
#: ALPHA_MIN.)
SMOOTH_ALPHA = 1e-3


def normalize(v: np.ndarray) -> np.ndarray:
    """Unit vectors along the last axis (zero vectors stay zero)."""
    v = np.asarray(v, dtype=float)
    # the sum of squares in the order of np.linalg.norm (the same bits), without its copies
    n = np.sqrt(np.add.reduce(v * v, axis=-1, keepdims=True))
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)


def flip(w: np.ndarray) -> np.ndarray:
    """Mirror about the normal's plane of incidence: (x, y, z) -> (-x, -y, z)."""
    return np.asarray(w, dtype=float) * np.array([-1.0, -1.0, 1.0])


def reflect(w: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Reflect ``w`` (pointing away) about the microfacet normal ``h``: 2 (w.h) h - w."""
    return 2.0 * np.sum(w * h, axis=-1, keepdims=True) * h - w


def ndf(cos_theta_h: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """GGX normal distribution D(h), per steradian of microfacet normals; 0 below the horizon.

    Normalised so that the integral of D(h) cos(theta_h) over the hemisphere is 1.
    """
    a2 = np.square(np.maximum(alpha, ALPHA_MIN))
    c2 = np.square(cos_theta_h)
    denom = np.pi * np.square(c2 * (a2 - 1.0) + 1.0)
    return np.where(cos_theta_h > 0, a2 / denom, 0.0)


def smith_lambda(cos_theta: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Smith Lambda of isotropic GGX; 0 at normal incidence, +inf at grazing."""
    c2 = np.maximum(np.square(cos_theta), GRAZING_COS**2)
    tan2 = (1.0 - c2) / c2
    a2 = np.square(np.maximum(alpha, ALPHA_MIN))
    lam = 0.5 * (np.sqrt(1.0 + a2 * tan2) - 1.0)
    return np.where(np.abs(cos_theta) > GRAZING_COS, lam, np.inf)


def smith_g1(cos_theta: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Smith masking G1 = 1 / (1 + Lambda) for a direction with cosine ``cos_theta`` (> 0): 0 at
    and below GRAZING_COS. Computed as 2 / (1 + sqrt(1 + a^2 tan^2)), the same value as through
    :func:`smith_lambda` (to the last bit on 25 600 random cosines) in half the operations."""
    c2 = np.maximum(np.square(cos_theta), GRAZING_COS**2)
    a2 = np.square(np.maximum(alpha, ALPHA_MIN))
    g = 2.0 / (1.0 + np.sqrt(1.0 + a2 * ((1.0 - c2) / c2)))
    return np.where(cos_theta > GRAZING_COS, g, 0.0)


def sample_vndf(wi: np.ndarray, alpha: np.ndarray, u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """Sample a microfacet normal from the distribution of visible normals seen from ``wi``.

    Spherical-cap construction of the visible hemisphere (Dupuy and Benyoub 2023): stretch the
    view to the unit-roughness configuration, sample the cap of directions around it, unstretch.

    Parameters
    ----------
    wi : (..., 3) unit vectors with z > 0
    alpha : (...) GGX roughness
    u1, u2 : (...) uniforms in [0, 1)

    Returns
    -------
    (..., 3) unit microfacet normals with z >= 0.
    """
    wi = np.asarray(wi, dtype=float)
    batch = np.broadcast_shapes(wi.shape[:-1], np.shape(alpha), np.shape(u1), np.shape(u2))
    out = np.zeros(batch + (3,))
    sample_vndf_components(wi, alpha, u1, u2, out=(out[..., 0], out[..., 1], out[..., 2]))
    return out


def sample_vndf_components(wi: np.ndarray, alpha: np.ndarray, u1: np.ndarray, u2: np.ndarray,
                           out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`sample_vndf` as its three components (x, y, z), each of the batch shape (written
    into ``out``, zero-filled arrays of that shape, if given; contiguous ones are faster to
    compute with than the strided components of one (..., 3) array)."""
    # Computed per component, each on the broadcast shape of its own operands (a view that
    # varies along fewer axes than the batch costs less), in the operations and order of the
    # vector form: stretch wi by (alpha, alpha, 1), normalise, sample the cap, unstretch.
    a = np.maximum(np.asarray(alpha, dtype=float), ALPHA_MIN)
    wi = np.asarray(wi, dtype=float)
    u1, u2 = np.asarray(u1), np.asarray(u2)
    batch = np.broadcast_shapes(wi.shape[:-1], a.shape, u1.shape, u2.shape)
    sx, sy, sz = wi[..., 0] * a, wi[..., 1] * a, wi[..., 2]
    n_s = np.sqrt(sx * sx + sy * sy + sz * sz)
    sx, sy, sz = (np.divide(x, n_s, out=np.zeros(np.broadcast_shapes(x.shape, n_s.shape)),
                            where=n_s > 0) for x in (sx, sy, sz))
    phi = 2.0 * np.pi * u1
    z = (1.0 - u2) * (1.0 + sz) - sz
    sin_t = np.sqrt(np.clip(1.0 - z * z, 0.0, 1.0))
    hx = np.multiply(sin_t, np.cos(phi),
                     out=np.empty(np.broadcast_shapes(sin_t.shape, phi.shape, sx.shape, a.shape)))
    hx += sx
    hx *= a
    hy = np.multiply(sin_t, np.sin(phi),
                     out=np.empty(np.broadcast_shapes(sin_t.shape, phi.shape, sy.shape, a.shape)))
    hy += sy
    hy *= a
    hz = np.maximum(z + sz, 0.0)
    n_h = np.square(hx, out=np.empty(np.broadcast_shapes(hx.shape, hy.shape, hz.shape)))
    n_h += np.square(hy)
    n_h += np.square(hz)
    np.sqrt(n_h, out=n_h)
    if out is None:
        out = (np.zeros(batch), np.zeros(batch), np.zeros(batch))
    pos = n_h > 0
    for x, o in zip((hx, hy, hz), out, strict=True):
        np.divide(x, n_h, out=o, where=pos)
    return out


def vndf_pdf(wi: np.ndarray, h: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Density of ``sample_vndf`` over microfacet normals: G1(wi) max(0, wi.h) D(h) / wi.z."""
    cos_i = wi[..., 2]
    wih = np.maximum(np.sum(wi * h, axis=-1), 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        p = smith_g1(cos_i, alpha) * wih * ndf(h[..., 2], alpha) / cos_i
    return np.where(cos_i > GRAZING_COS, p, 0.0)


def reflection_terms(
    cos_i: np.ndarray, cos_o: np.ndarray, cos_h: np.ndarray, alpha: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The single-scattering GGX reflection with F = 1 and its VNDF sampling density, unmasked.

    f = D(h) G1(wi) G1(wo) / (4 wi.z wo.z) (no cosine) and p = G1(wi) D(h) / (4 wi.z), the
    solid-angle density of wo = reflect(wi, h) with h from ``sample_vndf``, from the cosines of
    wi, wo and the half vector h. The one definition of both: the callers apply their own horizon
    and half-vector masks (division by zero gives inf / nan there, which they replace).
    """
    d = ndf(cos_h, alpha)
    g1_i = smith_g1(cos_i, alpha)
    with np.errstate(divide="ignore", invalid="ignore"):
        f = d * g1_i * smith_g1(cos_o, alpha) / (4.0 * cos_i * cos_o)
        p = g1_i * d / (4.0 * cos_i)
    return f, p


def reflection_pdf(wi: np.ndarray, wo: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Solid-angle density of wo = reflect(wi, h) with h from ``sample_vndf``.

    Equals G1(wi) D(h) / (4 wi.z) with h = normalize(wi + wo); 0 if either is below the horizon.
    """
    h = normalize(wi + wo)
    cos_i, cos_o = wi[..., 2], wo[..., 2]
    ok = (cos_i > GRAZING_COS) & (cos_o > 0) & (np.sum(wi * h, axis=-1) > 0)
    _, p = reflection_terms(cos_i, cos_o, h[..., 2], alpha)
    return np.where(ok, p, 0.0)


def microfacet_reflection(wi: np.ndarray, wo: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Single-scattering GGX reflection with F = 1: D G1(wi) G1(wo) / (4 wi.z wo.z) (f, no cosine).

    Returns (...) ; 0 where either direction is below the horizon.
    """
    h = normalize(wi + wo)
    cos_i, cos_o = wi[..., 2], wo[..., 2]
    ok = (cos_i > GRAZING_COS) & (cos_o > GRAZING_COS)
    f, _ = reflection_terms(cos_i, cos_o, h[..., 2], alpha)
    return np.where(ok, f, 0.0)
