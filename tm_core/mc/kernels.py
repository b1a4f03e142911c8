"""Vectorised scattering kernels of the Monte Carlo reference (``tm_core.mc``).

Everything here works on flat batches of walks: directions are (n, 3) arrays in the stack's frame
(z up, towards the ambient), spectral values are (n, C).

Direction conventions
---------------------
* A *travel* direction is the direction in which light propagates (the walk state).
* For surface kernels, ``x`` and ``y`` are *away* directions (pointing away from the surface) on the
  light's origin side and on its destination side: light arrives travelling along ``-x`` and leaves
  along ``y``. A walk arriving with travel ``w`` has ``x = -w``; it leaves with travel ``y``.

Transport mode
--------------
All surface values are in *flux form*: ``f(x -> y)`` is normalised so that the integral of
``f |cos y|`` over ``y`` is the fraction of the arriving flux that leaves (reflection plus
transmission is at most 1). For a transmission from index ``n_x`` into ``n_y`` the flux form is
``(n_x / n_y)^2`` times the radiance form. Along a path that starts and ends in the ambient these
factors telescope to 1, so the product of flux-form values is the radiance path contribution
(pbrt-v4 obtains the same product with a radiance-mode walk and an importance-mode exit sample).
"""

from __future__ import annotations

import numpy as np

from tm_core.kernels.fresnel import fresnel_conductor_real, fresnel_dielectric
from tm_core.kernels.ggx import GRAZING_COS, ndf, reflection_terms, sample_vndf, smith_g1
from tm_core.kernels.hg import hg_phase, sample_hg
from tm_core.kernels.numerics import TINY

__all__ = [
    "FLIP_Z",
    "TINY",
    "conductor_eval",
    "conductor_sample",
    "dielectric_eval",
    "dielectric_sample",
    "dielectric_trans_pdf",
    "diffuse_eval",
    "diffuse_sample",
    "hg_scatter",
    "phase_eval",
    "smooth_refract",
    "unit",
]

#: Multiplies a direction into its mirror image about the surface plane: (x, y, z) -> (x, y, -z).
FLIP_Z = np.array([1.0, 1.0, -1.0])


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", a, b)


def unit(v: np.ndarray) -> np.ndarray:
    """Unit vectors along the last axis of ``v`` (..., 3); a zero vector stays zero.

    Kept apart from ``tm_core.kernels.ggx.normalize``: its ``np.linalg.norm`` rounds differently
    from this ``einsum``, and switching would move every estimate in the last bits."""
    n = np.sqrt(_dot(v, v))[..., None]
    return v / np.maximum(n, TINY)


def _onb(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing ``w`` (n, 3) to an orthonormal basis (Duff et al. 2017)."""
    x, y, z = w[:, 0], w[:, 1], w[:, 2]
    s = np.where(z >= 0.0, 1.0, -1.0)
    a = -1.0 / (s + z)
    b = x * y * a
    t1 = np.stack([1.0 + s * x * x * a, s * b, -s * x], axis=-1)
    t2 = np.stack([b, s + y * y * a, -y], axis=-1)
    return t1, t2


# --------------------------------------------------------------------------------------------
# media
# --------------------------------------------------------------------------------------------
def hg_scatter(w: np.ndarray, g: float, u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """New travel directions (n, 3) scattered from travel ``w`` by HG(g); the weight is 1."""
    cos_t = sample_hg(np.full(len(w), g), u1)
    sin_t = np.sqrt(np.maximum(1.0 - cos_t * cos_t, 0.0))
    phi = 2.0 * np.pi * u2
    t1, t2 = _onb(w)
    out = (cos_t[:, None] * w + (sin_t * np.cos(phi))[:, None] * t1
           + (sin_t * np.sin(phi))[:, None] * t2)
    return unit(out)


def phase_eval(w_in: np.ndarray, w_out: np.ndarray, g: float) -> np.ndarray:
    """HG phase value (= sampling pdf) between travel directions, per steradian."""
    return hg_phase(np.clip(_dot(w_in, w_out), -1.0, 1.0), g)


# --------------------------------------------------------------------------------------------
# smooth dielectric
# --------------------------------------------------------------------------------------------
def smooth_refract(w: np.ndarray, eta_ratio: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Refract travel directions through a flat interface (Snell).

    ``eta_ratio`` = n_from / n_to. Returns (new travel directions, total-internal-reflection mask);
    TIR entries carry the mirrored direction.
    """
    sin2_to = eta_ratio * eta_ratio * (1.0 - w[:, 2] * w[:, 2])
    tir = sin2_to >= 1.0
    cos_to = np.sqrt(np.maximum(1.0 - sin2_to, 0.0))
    out = np.empty_like(w)
    out[:, 0] = w[:, 0] * eta_ratio
    out[:, 1] = w[:, 1] * eta_ratio
    out[:, 2] = np.copysign(cos_to, w[:, 2])
    out[tir] = w[tir] * FLIP_Z
    return unit(out), tir


# --------------------------------------------------------------------------------------------
# rough dielectric (Walter et al. 2007 with VNDF sampling)
# --------------------------------------------------------------------------------------------
def _local(v: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Express ``v`` in the frame whose +z is the side ``up`` (+1 or -1 per walk)."""
    out = v.copy()
    out[:, 2] *= up
    return out


def dielectric_sample(
    w: np.ndarray,
    n_above: float,
    n_below: float,
    alpha: float,
    u1: np.ndarray,
    u2: np.ndarray,
    u3: np.ndarray,
    transmit_only: bool = False,
    need_pdf: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """Sample a rough dielectric for walks arriving with travel ``w`` (n, 3).

    A visible normal is sampled from the arrival side, then reflection or refraction is chosen with
    the microfacet Fresnel probability (``transmit_only``: refraction is forced and the Fresnel
    transmittance becomes a weight).

    Returns
    -------
    w_new : (n, 3) leaving travel directions
    weight : (n,) flux-form weight f |cos| / pdf (G1 of the leaving direction; 0 if invalid)
    pdf : (n,) solid-angle density of ``w_new`` (full density; the conditional one if
        transmit_only); None unless ``need_pdf``
    refracted : (n,) bool
    """
    up = np.where(w[:, 2] < 0.0, 1.0, -1.0)  # +1: arrival from above
    x = _local(-w, up)
    n_x = np.where(up > 0, n_above, n_below)
    n_y = np.where(up > 0, n_below, n_above)
    a = np.full(len(w), alpha)
    h = sample_vndf(x, a, u1, u2)
    c_i = np.clip(_dot(x, h), 0.0, 1.0)
    eta_t = n_y / n_x
    fr = fresnel_dielectric(c_i, eta_t)
    refr = fr < 1.0 if transmit_only else u3 >= fr
    # reflection
    y_r = 2.0 * c_i[:, None] * h - x
    # refraction
    sin2_t = (1.0 - c_i * c_i) / (eta_t * eta_t)
    cos_t = np.sqrt(np.maximum(1.0 - sin2_t, 0.0))
    y_t = -x / eta_t[:, None] + (c_i / eta_t - cos_t)[:, None] * h
    y = np.where(refr[:, None], y_t, y_r)
    y = unit(y)
    ok = np.where(refr, y[:, 2] < -GRAZING_COS, y[:, 2] > GRAZING_COS)
    weight = np.where(ok, smith_g1(np.abs(y[:, 2]), a), 0.0)
    if transmit_only:
        weight = weight * (1.0 - fr)
    w_new = _local(y, up)
    if not need_pdf:
        return w_new, weight, None, refr
    _, pdf_full, pdf_t = dielectric_eval(-w, w_new, n_above, n_below, alpha)
    pdf = pdf_t if transmit_only else pdf_full
    weight = np.where(pdf > 0, weight, 0.0)
    return w_new, weight, pdf, refr


def dielectric_eval(
    x: np.ndarray, y: np.ndarray, n_above: float, n_below: float, alpha: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flux-form rough dielectric f(x -> y) and the sampling densities of ``y`` given ``x``.

    Parameters
    ----------
    x, y : (n, 3) away directions (light origin side, destination side), global frame
    n_above, n_below : indices above and below the interface
    alpha : GGX roughness

    Returns
    -------
    f : (n,) flux-form BSDF value (no cosine)
    pdf : (n,) density of ``dielectric_sample`` producing ``y`` from arrival ``-x``
    pdf_t : (n,) the same with ``transmit_only`` (0 for reflection geometry)
    """
    up = np.where(x[:, 2] > 0.0, 1.0, -1.0)
    xl = _local(x, up)
    yl = _local(y, up)
    n_x = np.where(up > 0, n_above, n_below)
    n_y = np.where(up > 0, n_below, n_above)
    a = np.full(len(x), alpha)
    cx = np.abs(xl[:, 2])
    cy = np.abs(yl[:, 2])
    refl = yl[:, 2] > 0.0
    h = np.where(refl[:, None], xl + yl, -(n_x[:, None] * xl + n_y[:, None] * yl))
    h = unit(h)
    h = h * np.where(h[:, 2] < 0.0, -1.0, 1.0)[:, None]
    xh = _dot(xl, h)
    yh = _dot(yl, h)
    valid = (cx > GRAZING_COS) & (cy > GRAZING_COS) & (xh > 0.0)
    valid &= np.where(refl, yh > 0.0, yh < 0.0)
    fr = fresnel_dielectric(np.clip(xh, 0.0, 1.0), n_y / n_x)
    d = ndf(h[:, 2], a)
    g1x = smith_g1(cx, a)
    g1y = smith_g1(cy, a)
    with np.errstate(divide="ignore", invalid="ignore"):
        # reflection
        f_r = fr * d * g1x * g1y / (4.0 * cx * cy)
        p_r = fr * g1x * d / (4.0 * cx)
        # transmission (Walter et al. 2007, flux form: n_y^2 in the numerator)
        den = np.square(n_x * xh + n_y * yh)
        jac = n_y * n_y * np.abs(yh) / den  # d omega_h / d omega_y
        f_t = (xh * np.abs(yh) * n_y * n_y * (1.0 - fr) * d * g1x * g1y) / (cx * cy * den)
        p_tc = g1x * xh * d / cx * jac
        f = np.where(refl, f_r, f_t)
        pdf = np.where(refl, p_r, (1.0 - fr) * p_tc)
        pdf_t = np.where(refl, 0.0, p_tc)
    f = np.where(valid & np.isfinite(f), f, 0.0)
    pdf = np.where(valid & np.isfinite(pdf), pdf, 0.0)
    pdf_t = np.where(valid & np.isfinite(pdf_t) & (fr < 1.0), pdf_t, 0.0)
    return f, pdf, pdf_t


def dielectric_trans_pdf(
    y: np.ndarray, x: np.ndarray, n_above: float, n_below: float, alpha: float
) -> np.ndarray:
    """Density of a transmit-only sample from arrival ``-y`` producing away direction ``x``.

    This is the density of the presampled exit direction (sampled from the exit side ``y``).
    """
    return dielectric_eval(y, x, n_above, n_below, alpha)[2]


# --------------------------------------------------------------------------------------------
# conductor base
# --------------------------------------------------------------------------------------------
def conductor_sample(
    w: np.ndarray, eta: np.ndarray, kappa: np.ndarray, alpha: float, u1: np.ndarray, u2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample a rough conductor (single scattering) for walks arriving with travel ``w`` (z < 0).

    Returns (leaving travel directions (n, 3), spectral weight (n, C), pdf (n,)).
    """
    x = -w
    a = np.full(len(w), alpha)
    h = sample_vndf(x, a, u1, u2)
    c_i = np.clip(_dot(x, h), 0.0, 1.0)
    y = unit(2.0 * c_i[:, None] * h - x)
    ok = y[:, 2] > GRAZING_COS
    fr = fresnel_conductor_real(c_i[:, None], eta, kappa)
    weight = fr * np.where(ok, smith_g1(y[:, 2], a), 0.0)[:, None]
    _, pdf = reflection_terms(x[:, 2], y[:, 2], h[:, 2], a)
    pdf = np.where(ok & np.isfinite(pdf), pdf, 0.0)
    return y, weight, pdf


def conductor_eval(
    x: np.ndarray, y: np.ndarray, eta: np.ndarray, kappa: np.ndarray, alpha: float
) -> tuple[np.ndarray, np.ndarray]:
    """Rough conductor f(x -> y) (n, C) and the sampling pdf of ``y`` (n,); x, y away, z > 0."""
    a = np.full(len(x), alpha)
    cx, cy = x[:, 2], y[:, 2]
    h = unit(x + y)
    xh = _dot(x, h)
    ok = (cx > GRAZING_COS) & (cy > GRAZING_COS) & (xh > 0)
    f1, pdf = reflection_terms(cx, cy, h[:, 2], a)
    f1 = np.where(ok & np.isfinite(f1), f1, 0.0)
    pdf = np.where(ok & np.isfinite(pdf), pdf, 0.0)
    fr = fresnel_conductor_real(np.clip(xh, 0.0, 1.0)[:, None], eta, kappa)
    return fr * f1[:, None], pdf


# --------------------------------------------------------------------------------------------
# Lambertian base
# --------------------------------------------------------------------------------------------
def diffuse_sample(u1: np.ndarray, u2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cosine-distributed travel directions (n, 3) with z > 0 and their pdf cos/pi."""
    r = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    z = np.sqrt(np.maximum(1.0 - u1, 0.0))
    y = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)
    return y, z / np.pi


def diffuse_eval(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lambertian f / albedo (= 1/pi above the horizon) and the cosine pdf of ``y``."""
    ok = y[:, 2] > 0
    return np.where(ok, 1.0 / np.pi, 0.0), np.where(ok, y[:, 2] / np.pi, 0.0)


