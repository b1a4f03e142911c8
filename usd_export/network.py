"""NumPy evaluator of the exported network, as MaterialX 1.39.5's GLSL computes it (in float64).

The exported material is a sum (``add_bsdf``) of ``generalized_schlick_bsdf`` lobes with
``color82 = 1``, isotropic roughness ``(alpha, alpha)`` and optional ``retroreflective``. This
module restates, in vectorised NumPy, what ``pbrlib/genglsl/mx_generalized_schlick_bsdf.glsl`` and
``lib/mx_microfacet_specular.glsl`` compute for direct lighting (``CLOSURE_TYPE_REFLECTION``):

    f cos(theta_o) = weight D(H) F(V.H) G2(N.L, N.V) comp / (4 N.V)               (per lobe)
    F(x)   = color0 + (color90 - color0) (1 - x)^exponent        (Hoffman-Schlick, F82 term = 0
                                                                  because color82 = 1)
    G2     = height-correlated Smith,
             2 NL NV / (NV sqrt(a2 + (1-a2) NL^2) + NL sqrt(a2 + (1-a2) NV^2))
    comp   = 1 + F (1 - Ess) / Ess,  Ess = Ess(N.V, alpha): MaterialX's rational fit
             ``mx_ggx_dir_albedo_analytic`` with F0 = F90 = 1 (the default
             DIRECTIONAL_ALBEDO_METHOD 0) -- MaterialX's multiple-scattering compensation
             (docs/export.md, section 9).

``V`` is the direction to the viewer (our ``wi``), ``L`` the light (our ``wo``). A retroreflective
lobe replaces V by reflect(-V, N) = flip(V) before everything else. GLSL clamps
N.V, N.L, V.H to [1e-8, 1], alpha to [1e-8, 1] and colours to >= 0; so do we. Directions below the
horizon give 0 (a light below the surface does not illuminate it).

This evaluator is the measuring stick of the fit (``usd_export.fit``): the fit errors stored in
the exported files compare it with the model, so it must agree with MaterialX, not with us. The
tests read the Ess coefficients and the Fresnel and compensation expressions from the installed
MaterialX's GLSL source. Below: a deterministic quadrature of one lobe's reflected hemisphere
(:func:`vndf_quadrature`) and the albedo moments the fitter works with (:func:`schlick_moments`,
:func:`energy_from_moments`).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "EPS",
    "GSLobe",
    "albedo",
    "compensation",
    "energy_from_moments",
    "ess_analytic",
    "evaluate",
    "schlick",
    "schlick_moments",
    "vndf_quadrature",
]

#: GLSL's M_FLOAT_EPS (stdlib/genglsl/lib/mx_math.glsl): the clamp floor of cosines and alpha.
EPS = 1e-8

# Coefficients of MaterialX's rational quadratic fit of the GGX directional albedo
# (mx_ggx_dir_albedo_analytic), rows: 1, x, y, xy, x2, y2, x2 y, x y2, x2 y2 with x = N.V,
# y = alpha; columns: numerator A, numerator B, denominator A, denominator B.
_ESS_COEFFS = np.array(
    [
        [0.1003, 0.9345, 1.0, 1.0],
        [-0.6303, -2.323, -1.765, 0.2281],
        [9.748, 2.229, 8.263, 15.94],
        [-2.038, -3.748, 11.53, -55.83],
        [29.34, 1.424, 28.96, 13.08],
        [-8.245, -0.7684, -7.507, 41.26],
        [-26.44, 1.436, -36.11, 54.9],
        [19.99, 0.2913, 15.86, 300.2],
        [-5.448, 0.6286, 33.37, -285.1],
    ]
)


@dataclass(frozen=True, slots=True)
class GSLobe:
    """One exported ``generalized_schlick_bsdf`` lobe (color82 = 1).

    color0, color90 : tuple of C float   Schlick curve at V.H = 1 and V.H = 0, in [0, 1] (C = 3
                                         in the files; the fitter works with the model's C)
    exponent : float                     Schlick exponent, > 0
    alpha : float                        GGX roughness (isotropic, MaterialX ``roughness = (a, a)``)
    retro : bool                         ``retroreflective``
    weight : float                       the node's ``weight``, in (0, 1]. It scales the response
                                         but not the compensation's F, so weight w with colours
                                         c / w keeps the linear energy and raises the
                                         compensation term: a dim rough lobe written as a
                                         "bright lobe at low weight" keeps its energy flat in mu
    """

    color0: tuple[float, ...]
    color90: tuple[float, ...]
    exponent: float
    alpha: float
    retro: bool = False
    weight: float = 1.0

    def to_dict(self) -> dict[str, object]:
        return {
            "color0": list(self.color0),
            "color90": list(self.color90),
            "exponent": self.exponent,
            "alpha": self.alpha,
            "retroreflective": self.retro,
            "weight": self.weight,
        }


def _params(lobes: Sequence[GSLobe]) -> tuple[np.ndarray, ...]:
    """Lobe parameters as arrays, clamped like GLSL: c0, c90 (K, C) >= 0; exponent (K,); alpha
    (K,) in [EPS, 1]; retro (K,) bool; weight (K,)."""
    if not lobes:
        raise ValueError("lobes: need at least one lobe")
    c0 = np.maximum(np.array([lb.color0 for lb in lobes], dtype=float), 0.0)
    c90 = np.maximum(np.array([lb.color90 for lb in lobes], dtype=float), 0.0)
    p = np.array([lb.exponent for lb in lobes], dtype=float)
    a = np.clip(np.array([lb.alpha for lb in lobes], dtype=float), EPS, 1.0)
    r = np.array([lb.retro for lb in lobes], dtype=bool)
    wt = np.array([lb.weight for lb in lobes], dtype=float)
    return c0, c90, p, a, r, wt


def ess_analytic(cos_v: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """MaterialX's fitted GGX directional albedo, F0 = F90 = 1 (``mx_ggx_dir_albedo_analytic``).

    Parameters
    ----------
    cos_v : (...) array_like   N.V, in (0, 1] (clamped like GLSL)
    alpha : (...) array_like   GGX roughness, broadcasts with ``cos_v``

    Returns
    -------
    (...) ndarray   A + B of the split-sum fit, each clipped to [0, 1] as in GLSL.
    """
    x = np.clip(np.asarray(cos_v, dtype=float), EPS, 1.0)
    y = np.clip(np.asarray(alpha, dtype=float), EPS, 1.0)
    x, y = np.broadcast_arrays(x, y)
    terms = np.stack([np.ones_like(x), x, y, x * y, x * x, y * y, x * x * y, x * y * y,
                      x * x * y * y], axis=-1)
    r = terms @ _ESS_COEFFS
    ab = np.clip(r[..., :2] / r[..., 2:], 0.0, 1.0)
    return ab[..., 0] + ab[..., 1]


def compensation(cos_v: np.ndarray, alpha: np.ndarray, fresnel: np.ndarray) -> np.ndarray:
    """MaterialX's energy compensation ``1 + F (1 - Ess) / Ess`` (``mx_ggx_energy_compensation``).

    Parameters
    ----------
    cos_v, alpha : (...) array_like   N.V and GGX roughness
    fresnel : (..., C) array_like     the lobe's Fresnel (here: the Schlick weight at V.H)

    Returns
    -------
    (..., C) ndarray
    """
    e = ess_analytic(cos_v, alpha)[..., None]
    return 1.0 + np.asarray(fresnel, dtype=float) * (1.0 - e) / e


def schlick(x: np.ndarray, color0: np.ndarray, color90: np.ndarray, exponent: np.ndarray
            ) -> np.ndarray:
    """Generalized Schlick weight with color82 = 1: c0 + (c90 - c0) (1 - x)^p.

    x : (...) cosine (V.H), clamped to [0, 1]; color0, color90 : (..., C); exponent : (...)
    Returns (..., C).
    """
    s = np.power(1.0 - np.clip(x, 0.0, 1.0), exponent)[..., None]
    return color0 + (color90 - color0) * s


def _lambda_terms(cos_t: np.ndarray, a2: np.ndarray) -> np.ndarray:
    return np.sqrt(a2 + (1.0 - a2) * np.square(cos_t))


def _g2(cos_l: np.ndarray, cos_v: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Height-correlated Smith G2 of ``mx_ggx_smith_G2`` (cosines already clamped)."""
    a2 = np.square(alpha)
    den = _lambda_terms(cos_l, a2) * cos_v + _lambda_terms(cos_v, a2) * cos_l
    return 2.0 * cos_l * cos_v / den


def _ndf(cos_h: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """``mx_ggx_NDF`` for isotropic alpha: 1 / (pi a^2 (|h_t|^2 / a^2 + h_z^2)^2)."""
    a2 = np.square(alpha)
    c2 = np.square(cos_h)
    denom = (1.0 - c2) / a2 + c2
    return 1.0 / (np.pi * a2 * np.square(denom))


def evaluate(lobes: Sequence[GSLobe], wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """f cos(theta_o) of the exported network (sum of all lobes), as MaterialX GLSL renders it.

    Parameters
    ----------
    lobes : sequence of GSLobe (K lobes, C channels each)
    wi : (..., 3) unit vectors   direction to the viewer (MaterialX V), local frame, z = normal
    wo : (..., 3) unit vectors   direction to the light (MaterialX L); broadcasts with ``wi``

    Returns
    -------
    (..., C) ndarray   0 where either direction is below the horizon.
    """
    c0, c90, p, a, retro, wt = _params(lobes)
    wi = np.asarray(wi, dtype=float)[..., None, :]          # (..., 1, 3)
    wo = np.asarray(wo, dtype=float)[..., None, :]
    v = np.where(retro[:, None], wi * np.array([-1.0, -1.0, 1.0]), wi)  # (..., K, 3)
    h = v + wo
    n = np.linalg.norm(h, axis=-1, keepdims=True)
    h = np.divide(h, n, out=np.zeros_like(h), where=n > 0)
    cos_v = np.clip(v[..., 2], EPS, 1.0)
    cos_l = np.clip(wo[..., 2], EPS, 1.0)
    cos_vh = np.clip(np.sum(v * h, axis=-1), EPS, 1.0)
    f = schlick(cos_vh, c0, c90, p)                          # (..., K, C)
    d = _ndf(h[..., 2], a)
    g = _g2(cos_l, cos_v, a)
    comp = compensation(cos_v, a, f)
    resp = (wt * d * g / (4.0 * cos_v))[..., None] * f * comp
    up = ((wi[..., 2] > 0) & (wo[..., 2] > 0))[..., None]
    return np.where(up, resp, 0.0).sum(axis=-2)


# ---------------------------------------------------------------------------------------------
# Quadrature of a GGX lobe's reflected hemisphere in the space of visible normals.
# ---------------------------------------------------------------------------------------------

@functools.lru_cache(maxsize=8)
def _gauss01(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1] (cached, read-only)."""
    x, w = np.polynomial.legendre.leggauss(n)
    x, w = 0.5 * (x + 1.0), 0.5 * w
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


def _cap_point(mu: np.ndarray, sin_v: np.ndarray, vx: np.ndarray, vz: np.ndarray, a: np.ndarray,
               t: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """V.H and N.L for the cap point (t, phi) of the VNDF construction (see vndf_quadrature)."""
    st = np.sin(t)
    hx = (st * np.cos(phi) + vx) * a
    hy = st * np.sin(phi) * a
    hz = np.maximum(np.cos(t) + vz, 0.0)
    hn = np.sqrt(hx * hx + hy * hy + hz * hz)
    hn = np.where(hn > 0, hn, 1.0)
    vdh = (sin_v * hx + mu * hz) / hn
    return vdh, 2.0 * vdh * hz / hn - mu


def vndf_quadrature(cos_v: np.ndarray, alpha: np.ndarray | float, n_phi: int = 16,
                    n_t: int = 16) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Deterministic quadrature nodes for integrals of a GGX lobe over reflected directions.

    For a view direction V = (sqrt(1 - mu^2), 0, mu), maps a grid of the VNDF construction's
    spherical cap (Dupuy & Benyoub 2023, the one MaterialX samples with) to microfacet normals H
    and reflected directions L = reflect(V, H). Then

        integral  phi(V.H) D(H) G2(L, V) / (4 N.V) dL  =  sum_q  w_q phi(x_q)

    with x_q = V.H and w_q = (cap measure) * G2 / G1(V), because the VNDF reflection density is
    D G1(V) / (4 N.V). The cap is uniform in z = cos t on (-V'.z, 1]; for each azimuth (midpoints
    on [0, pi], doubled by the symmetry about the plane of incidence) the polar angle t is
    integrated with Gauss-Legendre up to where L crosses the horizon (found by bisection, so the
    integrand is smooth on the panel), in two panels: the last ~6 alpha before the cap's rim,
    where H sweeps the whole GGX tail within a tiny angle, get half the nodes.
    Accuracy (default 16 x 16 nodes, against 256 x 256): better than 1e-3 absolute on albedos
    for alpha in [1e-4, 1] up to 85 deg incidence, 2e-3 up to 89 deg (the horizon kink).

    Parameters
    ----------
    cos_v : (M,) array   N.V, in (0, 1]
    alpha : float or (M,) array   GGX roughness
    n_phi, n_t : int   azimuths on [0, pi] and polar nodes (Q = n_phi * n_t nodes)

    Returns
    -------
    x : (M, Q) V.H, clamped to [1e-8, 1]
    w : (M, Q) weights (G2 height-correlated as in MaterialX)
    cos_l : (M, Q) N.L of the reflected direction
    """
    mu = np.clip(np.asarray(cos_v, dtype=float), EPS, 1.0).reshape(-1)[:, None, None]
    a = np.clip(np.broadcast_to(np.asarray(alpha, dtype=float).reshape(-1), (mu.shape[0],)),
                EPS, 1.0)[:, None, None]
    sin_v = np.sqrt(np.maximum(1.0 - mu * mu, 0.0))
    # View in the unit-roughness configuration.
    vx, vz = sin_v * a, mu
    nv = np.sqrt(vx * vx + vz * vz)
    vx, vz = vx / nv, vz / nv
    t_max = np.arccos(-vz)                                             # the cap's rim
    phi = (np.pi * (np.arange(n_phi) + 0.5) / n_phi)[None, :, None]    # (1, P, 1)
    # Horizon crossing along each azimuth: L.z(t) > 0 near the pole, bisect where it changes.
    lo = np.zeros(mu.shape[:1] + (n_phi, 1))
    hi = np.broadcast_to(t_max, lo.shape).copy()
    _, lz_rim = _cap_point(mu, sin_v, vx, vz, a, hi, phi)
    crosses = lz_rim < 0
    lz_lo = np.ones_like(lo)
    lz_hi = np.where(crosses, lz_rim, -1.0)
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        _, lz = _cap_point(mu, sin_v, vx, vz, a, mid, phi)
        up = lz > 0
        lo, lz_lo = np.where(up, mid, lo), np.where(up, lz, lz_lo)
        hi, lz_hi = np.where(up, hi, mid), np.where(up, lz_hi, lz)
    # One false-position step on the bracket (width t_max / 4096): error ~ 1e-8 rad.
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.clip(lz_lo / (lz_lo - lz_hi), 0.0, 1.0)
    t_top = np.where(crosses, lo + np.nan_to_num(frac) * (hi - lo), t_max)
    t_split = t_top - np.minimum(6.0 * a, 0.5 * t_top)
    tau, wt = _gauss01(n_t // 2)
    t = np.concatenate([t_split * tau, t_split + (t_top - t_split) * tau], axis=-1)   # (M,P,T)
    dt = np.concatenate([np.broadcast_to(t_split * wt, t_split.shape[:2] + (tau.size,)),
                         (t_top - t_split) * wt], axis=-1)
    vdh, lz = _cap_point(mu, sin_v, vx, vz, a, t, phi)
    # Cap measure: uniform in z over a (1 + V'.z) long interval, 2 pi in azimuth (P midpoints
    # on [0, pi] each stand for 2 pi / (2 P)... doubled by symmetry: weight 1 / P per azimuth).
    w = dt * np.sin(t) / (1.0 + vz) / n_phi
    x = np.clip(vdh, EPS, 1.0)
    cos_l = np.clip(lz, EPS, 1.0)
    a2 = a * a
    lam_v = 0.5 * (np.sqrt(1.0 + a2 * (1.0 - mu * mu) / (mu * mu)) - 1.0)
    lam_l = 0.5 * (np.sqrt(1.0 + a2 * (1.0 - cos_l * cos_l) / (cos_l * cos_l)) - 1.0)
    # MaterialX's G2 is exactly the height-correlated form 1 / (1 + Lambda_V + Lambda_L).
    w = np.where(lz > 0, w * (1.0 + lam_v) / (1.0 + lam_v + lam_l), 0.0)
    m = mu.shape[0]
    return x.reshape(m, -1), w.reshape(m, -1), cos_l.reshape(m, -1)


def schlick_moments(x: np.ndarray, w: np.ndarray, exponent: np.ndarray | float) -> np.ndarray:
    """Moments of a lobe's directional albedo over its quadrature, for the energy model of ``fit``.

    The albedo of a lobe with Schlick weight F = c0 (1 - s) + c90 s, s = (1 - V.H)^p, is

        E(mu) = c0 m0 + c90 m1 + k(mu) (c0^2 m2 + 2 c0 c90 m3 + c90^2 m4),   k = (1 - Ess) / Ess

    (:func:`energy_from_moments`), with m0..m4 the integrals of (1-s), s, (1-s)^2, s(1-s), s^2
    against D G2 / (4 N.V) dL.

    Parameters
    ----------
    x, w : (..., Q) ndarray   V.H and weights of the quadrature nodes (:func:`vndf_quadrature`)
    exponent : float or ndarray   p, broadcasting against ``x``

    Returns
    -------
    (..., 5) ndarray   m0..m4.
    """
    s = np.power(1.0 - x, exponent)
    t = 1.0 - s
    return np.stack([(w * t).sum(-1), (w * s).sum(-1), (w * t * t).sum(-1),
                     (w * s * t).sum(-1), (w * s * s).sum(-1)], axis=-1)


def albedo(lobes: Sequence[GSLobe], cos_theta: np.ndarray, n_phi: int = 16, n_t: int = 16
           ) -> np.ndarray:
    """Directional albedo (..., C) of the network at view cosines ``cos_theta`` (...), in (0, 1].

    Integrates each lobe (compensation included) with its own VNDF quadrature and sums them,
    all lobes in one vectorised pass; a retroreflective lobe has the same albedo as its mirror
    twin (the flip is an isometry of the hemisphere).
    """
    c0, c90, p, a, _, wt = _params(lobes)
    mu = np.asarray(cos_theta, dtype=float)
    flat = mu.reshape(-1)
    k, m = a.size, flat.size
    x, w, _ = vndf_quadrature(np.tile(flat, k), np.repeat(a, m), n_phi, n_t)   # (K*M, Q)
    mom = schlick_moments(x.reshape(k, m, -1), w.reshape(k, m, -1), p[:, None, None])  # (K,M,5)
    kk = (1.0 - (e := ess_analytic(flat[None, :], a[:, None]))) / e              # (K, M)
    out = (wt[:, None, None] * energy_from_moments(mom, kk, c0[:, None, :], c90[:, None, :])).sum(0)
    return out.reshape(mu.shape + (-1,))


def energy_from_moments(mom: np.ndarray, k: np.ndarray, c0: np.ndarray, c90: np.ndarray
                        ) -> np.ndarray:
    """Lobe albedo from :func:`schlick_moments`: c0 m0 + c90 m1 + k (c0^2 m2 + 2 c0 c90 m3
    + c90^2 m4), for node weight 1 (multiply by the weight).

    mom : (..., 5); k : (...) = (1 - Ess) / Ess; c0, c90 : (..., C). Returns (..., C).
    """
    m = [mom[..., i, None] for i in range(5)]
    kk = k[..., None]
    return c0 * m[0] + c90 * m[1] + kk * (c0 * c0 * m[2] + 2.0 * c0 * c90 * m[3] + c90 * c90 * m[4])
