"""N-flux (discrete-ordinate) transfer matrices: the energy solver of ``model="tmx"``.

(Over 600 lines: one solver whose grid, component matrices, importance tables and per-direction
pass share the grid's conventions; its tests reach into the component matrices.)

TM6 and its four-class extension carry light in a handful of fluxes per depth, each with one
path cosine; the measured errors of both (``docs/tmx.md``) come from what those few numbers cannot
hold: the angular distribution of light trapped under a coat, the path lengths of diffuse light,
the part of HG scattering that crosses the horizontal. This module keeps the transfer-matrix
formalism (per-component matrices on a flux vector, media from a thin-slab generator and a matrix
exponential, composition by the adding form) but lets the flux vector resolve the polar angle:
one flux per *ordinate*, i.e. per bin of the Snell invariant s = n sin(theta), in each direction.

Why s: across a smooth interface s is conserved, and so is the flux in an s-bin (the etendue
n^2 mu dmu dphi = s ds dphi is invariant), so with one set of s-bins shared by every region a
smooth interface is a *diagonal* matrix (Fresnel on the diagonal, total internal reflection where
s >= n_below) and nothing is smeared. A region of index n uses the bins with s < n; the bins are
Gauss-Legendre in the region cosine mu on each segment between consecutive indices of the stack
(so each segment is resolved in the region where it is most grazing; regions joined by a null
interface, and indices closer than INDEX_MATCH_EPS, share one breakpoint: :func:`region_indices`,
the one definition the grid and every component matrix use). Every matrix holds the
fraction of the flux of an input bin that leaves in each output bin (the azimuthal mean, Fourier
order 0, is all the energy needs), so column sums are directional albedos and energy
conservation is exact when the component conserves it.

Components (each from both sides where light can arrive, in the microfacet convention of
``tm_core.mc``):

* smooth dielectric interface (alpha < SMOOTH_ALPHA = 1e-3): diagonal Fresnel reflection and
  transmission;
  near-smooth (alpha < NEAR_SMOOTH_ALPHA = 0.01): diagonal too, with the single-scattering
  albedos, the beam carried through (its lobes are narrower than a bin);
* rough dielectric: the single-scattering GGX interaction of Walter et al. 2007 (VNDF from the
  arrival side, F(x.h) G1 of the leaving direction, uncorrelated Smith), integrated by a
  deterministic quadrature of the VNDF sampler's uniforms and binned by outgoing s;
  ``microfacet="conserving"`` rescales the transmission so that R + T = 1 per bin (TM6's 1 - FGD);
* medium: the order-0 HG phase matrix (each bin's share: the azimuth integrated exactly, a
  Gauss rule in the HG quantile, :func:`scattered_below`), the generator
  G = [[-S_t + P S_s, P' S_s], [-P' S_s, S_t - P S_s]] (S = sigma / mu per bin) exponentiated
  over a thin slab and doubled to the thickness (adding of identical slabs, no overflow at any
  optical depth);
* conductor base: diagonal exact Fresnel (smooth), diagonal single-scattering albedo
  (near-smooth) or single-scattering GGX (rough; the Fresnel factor interpolated from nodes of
  wi.h, ``N_FRESNEL``).

The incident light is a collimated beam at s0 = n0 sin(theta_i), which is generally not an
ordinate. It is carried exactly, as a *beam* (a flux with its own direction), through smooth
interfaces and the unscattered part of media (the Airy sum of a smooth stack is exact). What it
sheds at a rough interface, a rough base or by scattering is the component's scattered response
to a beam at s0, interpolated between the responses of the two neighbouring ordinates, and is
carried on by the ordinate system. Because the ordinate system does not depend on theta_i, its
response is reduced once per stack to one number per ordinate (the *importance* of a flux in
each bin at each level for the reflectance of each partial stack), and the per-direction work is
a scalar adding pass for the beam plus interpolation: constant cost per direction.

Returned: the cumulative reflectances R_0c of the partial stacks 0..c (light transmitted below
component c lost), whose differences are the energies of the components' lobes.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise
from typing import NamedTuple

import numpy as np

from tm_core.cache import bounded_cache
from tm_core.kernels.fresnel import fresnel_conductor, fresnel_conductor_real, fresnel_dielectric
from tm_core.kernels.ggx import SMOOTH_ALPHA, sample_vndf_components, smith_g1
from tm_core.kernels.hg import hg_cdf, hg_quantile
from tm_core.kernels.numerics import gauss_legendre
from tm_core.models.common import DIRECTION_BLOCK, TINY, bounded_stack, positive_ratio
from tm_core.stack import INDEX_MATCH_EPS, Component, Stack

__all__ = [
    "MAX_FULL_SEGMENTS",
    "NEAR_SMOOTH_ALPHA",
    "N_CURVE",
    "N_SEGMENT",
    "Grid",
    "curve_nodes",
    "grid",
    "partial_reflectances",
    "region_indices",
    "scattered_below",
    "specular_albedos",
    "ss_albedos",
    "ss_curve",
    "vndf_scatter",
    "vndf_uniforms",
]

#: Ordinates per segment of the Snell invariant (between consecutive indices of the stack).
N_SEGMENT = 16
#: Below this roughness a rough interface or base keeps the direction of the light it reflects and
#: transmits (a diagonal matrix, the beam carried on) with its single-scattering albedos: its lobes
#: are narrower than an ordinate bin, and binning their grazing light to the neighbouring
#: ordinates was 0.006-0.009 too dark at mu 0.005-0.02 (alpha 1e-3 to 3e-3).
NEAR_SMOOTH_ALPHA = 0.01
#: Quadrature size (per ordinate): VNDF uniforms per axis.
N_VNDF = 40
#: Largest optical depth per ordinate cosine of the thin slab that is exponentiated (0.5 keeps
#: the generator's 1-norm times the thickness <= 1, as ``_expm_unit`` needs).
THIN = 0.5


# --------------------------------------------------------------------------------------------
# The ordinates
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Grid:
    """Ordinates shared by all regions of a stack.

    ``s`` (n,) ascending Snell invariants of the ordinates, ``edges`` (n + 1,) their bin edges
    (the bins have the ordinates' quadrature weights in the measure s ds), ``breaks`` the sorted
    distinct indices of the stack's regions.
    """

    breaks: tuple[float, ...]
    s: np.ndarray
    edges: np.ndarray

    def count(self, n: float) -> int:
        """Number of ordinates inside a region of index ``n`` (those with s < n)."""
        return int(np.searchsorted(self.s, n))

    def mu(self, n: float) -> np.ndarray:
        """Cosines of the ordinates of a region of index ``n`` (ascending s, descending mu)."""
        m = self.count(n)
        return np.sqrt(np.maximum(1.0 - np.square(self.s[:m] / n), 0.0))


@bounded_cache(maxsize=64)
def grid(breaks: tuple[float, ...], n_segment: int = N_SEGMENT) -> Grid:
    """Ordinates for the sorted distinct region indices ``breaks``: ``n_segment`` Gauss-Legendre
    cosines on each segment [b_(j-1), b_j] of s (b_0 = 0), in the region of index b_j."""
    x, w = gauss_legendre(n_segment)
    s_all, e_all = [], [np.zeros(1)]
    lo = 0.0
    for b in breaks:
        mu_hi = np.sqrt(max(1.0 - (lo / b) ** 2, 0.0))
        mu = 0.5 * mu_hi * (x + 1.0)[::-1]  # descending mu = ascending s
        wm = 0.5 * mu_hi * w[::-1]
        s_all.append(b * np.sqrt(1.0 - mu * mu))
        measure = b * b * wm * mu  # weight in s ds
        edges = np.sqrt(lo * lo + 2.0 * np.cumsum(measure))
        edges[-1] = b
        e_all.append(edges)
        lo = b
    return Grid(breaks, np.concatenate(s_all), np.concatenate(e_all))


#: Cells of the uniform look-up table that :func:`_bins` uses instead of a binary search, and the
#: most edges a cell may hold for it (beyond, the binary search is used).
BIN_CELLS = 8192
BIN_STEPS = 3


@bounded_cache(maxsize=256)
def _bin_lookup(g: Grid, m: int) -> tuple[np.ndarray, np.ndarray, float, int] | None:
    """For :func:`_bins`: the count of interior edges at or below the start of each of
    ``BIN_CELLS`` uniform cells of [0, edges[m]], the interior edges padded with -inf and +inf,
    the cells per unit of s and the most edges in a cell; None if that exceeds ``BIN_STEPS``."""
    inner = g.edges[1:m]
    scale = BIN_CELLS / float(g.edges[m])
    lut = np.searchsorted(inner, np.arange(BIN_CELLS) / scale, side="right")
    steps = int(max(np.max(np.diff(lut), initial=0), inner.size - lut[-1]))
    if steps > BIN_STEPS:
        return None
    padded = np.concatenate([[-np.inf], inner, [np.inf]])
    for x in (lut, padded):
        x.setflags(write=False)
    return lut, padded, scale, steps


def _bins(g: Grid, m: int, s: np.ndarray) -> np.ndarray:
    """Bin index (< m) of each Snell invariant ``s`` among the first ``m`` ordinates: the number
    of interior edges at or below s (the binary search ``searchsorted(edges, s, "right")``,
    found from a uniform look-up table and comparisons with the edges of the cell and one below
    it, which give the same counts and are several times faster)."""
    look = _bin_lookup(g, m)
    if look is None:
        return np.minimum(np.searchsorted(g.edges[1:m], s, side="right"), m - 1)
    lut, padded, scale, steps = look
    k = lut[np.minimum((np.maximum(s, 0.0) * scale).astype(np.intp), BIN_CELLS - 1)]
    k = k - (padded[k] > s)  # s below its cell's start (rounding of the cell index)
    for _ in range(steps):  # the edges above the cell's start at or below s
        k = k + (padded[k + 1] <= s)
    return np.minimum(k, m - 1)


def _deposit(g: Grid, m: int, s: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(..., m, n_in) matrix: weights ``w`` (..., n_in, Q) (quadrature weights included) binned
    by the invariants ``s`` (n_in, Q) into the first ``m`` ordinates, summed over the Q points."""
    n_in, q = s.shape
    idx = (_bins(g, m, s) * n_in + np.arange(n_in)[:, None]).ravel()
    lead = w.shape[:-2]
    flat = w.reshape((-1, n_in * q))
    out = np.stack([np.bincount(idx, weights=row, minlength=m * n_in) for row in flat])
    return out.reshape(lead + (m, n_in))


# --------------------------------------------------------------------------------------------
# Component matrices (cached per parameter set and ordinate grid; direction-independent)
# --------------------------------------------------------------------------------------------
@bounded_cache(maxsize=8)
def vndf_uniforms(n_u: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quadrature over the VNDF sampler's uniforms: (u1, u2, weight), flat (n_u^2 / 2,) each,
    weights summing to 1. u1 (azimuth of the visible normal) by the midpoint rule on [0, 1/2)
    only: an incidence in the x-z plane makes the azimuths phi and -phi give the same leaving
    cosines. u2 = 1 - (1 - v)^2 with v by the midpoint rule: the nodes crowd towards u2 = 1, the
    rim of the visible cap, where the grazing microfacets of the masking loss are (the plain
    midpoint rule overestimates the albedo of alpha = 0.05 gold by 2.6e-3 with 40 nodes; this one
    is within 5e-4 of the FGD table for alpha 0.02-0.5)."""
    u1 = (np.arange(n_u // 2) + 0.5) / n_u
    v = (np.arange(n_u) + 0.5) / n_u
    u2 = 1.0 - (1.0 - v) ** 2
    w2 = 2.0 * (1.0 - v) / n_u
    a, b = np.meshgrid(u1, u2, indexing="ij")
    w = np.broadcast_to(w2 / (n_u // 2), a.shape)
    return a.ravel(), b.ravel(), w.ravel().copy()


def _unit_cos(mu: np.ndarray) -> np.ndarray:
    """Directions (M, 1, 3) pointing away, in the x-z plane, with cosines ``mu`` (M,)."""
    m = np.maximum(mu, 1e-6)[:, None]
    return np.stack(np.broadcast_arrays(np.sqrt(1 - m * m), 0.0 * m, m), axis=-1)


class _Normals(NamedTuple):
    """The quadrature's visible normals for incident cosines (M,): the incident directions
    ``wi`` (M, 1, 3), the normals' components ``hx, hy, hz`` (M, Q) each (contiguous: the
    scattering's arithmetic on strided components of one (M, Q, 3) array was a fifth slower),
    the cosines ``c`` = wi.h (M, Q) clipped to [0, 1] and the quadrature weights ``q`` (Q,);
    read-only (cached)."""

    wi: np.ndarray
    hx: np.ndarray
    hy: np.ndarray
    hz: np.ndarray
    c: np.ndarray
    q: np.ndarray


@bounded_cache(maxsize=64)
def _normals(mu: tuple[float, ...], alpha: float, n_u: int) -> _Normals:
    """:func:`_visible_normals`, computed once per roughness and direction set: a rough
    interface's reflection, refraction and the other side's albedo curves share it."""
    u1, u2, q = vndf_uniforms(n_u)
    wi = _unit_cos(np.asarray(mu, dtype=float))
    # the uniforms are an (n_u / 2) x n_u product grid (row-major): sampled on its axes, so that
    # the sampler's terms of the azimuth and of the height are computed once per node
    k = n_u // 2
    hx, hy, hz = sample_vndf_components(
        wi[:, :, None], np.asarray(alpha), u1.reshape(k, n_u)[:, :1], u2.reshape(k, n_u)[:1, :])
    hx, hy, hz = (x.reshape(wi.shape[0], -1) for x in (hx, hy, hz))
    # wi.h by components (wi.y = 0)
    c = wi[..., 0] * hx
    c += wi[..., 2] * hz
    np.clip(c, 0.0, 1.0, out=c)
    for x in (wi, hx, hy, hz, c):
        x.setflags(write=False)
    return _Normals(wi, hx, hy, hz, c, q)


def _visible_normals(mu: np.ndarray, alpha: float, n_u: int) -> _Normals:
    """Incident directions wi (M, 1, 3) for cosines ``mu``, the components of the quadrature's
    visible normals (M, Q) each, the cosines wi.h (M, Q) and the quadrature weights (Q,)
    (:class:`_Normals`; cached, read-only)."""
    return _normals(tuple(map(float, np.ravel(mu))), float(alpha), int(n_u))


def vndf_scatter(mu: np.ndarray, alpha: float, eta: float, n_u: int = N_VNDF):
    """Single-scattering rough dielectric interaction (Walter 2007, as ``tm_core.mc``) for light
    arriving with cosines ``mu`` (M,) from the side of index 1 into relative index ``eta``, by a
    deterministic quadrature of the VNDF sampler's uniforms (:func:`vndf_uniforms`: n_u / 2
    azimuths x n_u rim-crowded heights).

    Returns (|cos| reflected, weight F G1; |cos| refracted, weight (1 - F) G1), each (M, Q),
    the weights including the quadrature's; invalid directions have weight 0. The sums of the
    weights are the R_ss, T_ss albedos.
    """
    wi, hx, hy, hz, c, q = _visible_normals(mu, alpha, n_u)
    # In-place arithmetic on the (M, Q) points (each temporary allocated once); the values are
    # those of the vector form to the last bit (tested against it).
    fr, cos_t = fresnel_dielectric(c, np.asarray(eta), with_cos_t=True)
    a = np.asarray(alpha)
    # reflected: 2 (wi.h) h - wi; its masking 0 below the horizon (smith_g1 is 0 at cos <= 1e-7)
    yr_z = 2.0 * c
    yr_z *= hz
    yr_z -= wi[..., 2]
    w_r = smith_g1(yr_z, a)
    w_r *= fr
    w_r *= q
    # refracted: -wi / eta + (wi.h / eta - cos_t) h, by components (wi.y = 0), normalised
    k = c / eta
    k -= cos_t
    yt_x = k * hx
    yt_x -= wi[..., 0] / eta
    yt_z = k * hz
    yt_z -= wi[..., 2] / eta
    k *= hy
    norm = np.square(yt_x, out=yt_x)
    norm += np.square(k, out=k)
    norm += np.square(yt_z)
    yt_z /= np.sqrt(norm, out=norm)
    np.negative(yt_z, out=yt_z)  # the refracted direction's depth below the interface
    w_t = smith_g1(yt_z, a)  # 0 unless it goes below (yt_z > 1e-7)
    w_t *= np.subtract(1.0, fr, out=fr)  # 0 under total reflection (fr = 1)
    w_t *= q
    return (np.minimum(np.abs(yr_z, out=yr_z), 1.0, out=yr_z), w_r,
            np.minimum(np.abs(yt_z, out=yt_z), 1.0, out=yt_z), w_t)


def _s_of(mu: np.ndarray, n: float) -> np.ndarray:
    return n * np.sqrt(np.maximum(1.0 - mu * mu, 0.0))


@bounded_cache(maxsize=8)
def curve_nodes(n: int) -> np.ndarray:
    """``n`` cosines on [0, 1] for albedo curves, dense at grazing: linspace(0, 1, n)^1.5."""
    return np.linspace(0.0, 1.0, n) ** 1.5


#: Nodes of the single-scattering albedo curves of near-smooth components.
N_CURVE = 129
_CURVE_MU = curve_nodes(N_CURVE)


def ss_albedos(scatter: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
               ) -> tuple[np.ndarray, np.ndarray]:
    """Single-scattering albedos (R_ss, T_ss) (M,) of a rough dielectric from its
    :func:`vndf_scatter` result: the sums of the reflected and refracted weights."""
    _, w_r, _, w_t = scatter
    return w_r.sum(axis=1), w_t.sum(axis=1)


@bounded_cache(maxsize=256)
def ss_curve(alpha: float, eta: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`ss_albedos` on ``curve_nodes(N_CURVE)`` with ``N_VNDF`` uniforms per axis (light
    from the side of index 1 into relative index ``eta``), for near-smooth components. (tmx's
    averages use the same albedos on 65 nodes with 32 uniforms, ``tmx.single``.)"""
    return ss_albedos(vndf_scatter(_CURVE_MU, alpha, eta))


@bounded_cache(maxsize=256)
def _ss_conductor_curve(alpha: float, eta: tuple[float, ...],
                        kappa: tuple[float, ...]) -> np.ndarray:
    """Single-scattering albedo (C, M) of a rough conductor on ``_CURVE_MU``."""
    _, fr_g1 = _conductor_scatter(_CURVE_MU, alpha, eta, kappa)
    return fr_g1.sum(axis=-1)


def specular_albedos(kind: str, alpha: float, eta, kappa, mu: np.ndarray, microfacet: str):
    """(r, t) at cosines ``mu`` of a component that keeps the light's direction: a smooth one
    (exact Fresnel) or a near-smooth one (alpha < NEAR_SMOOTH_ALPHA: its single-scattering
    albedos; ``conserving``: t = 1 - r). ``eta`` is the relative index of the far side (a float
    for a dielectric; per-channel arrays (C,) with ``kappa`` for a conductor, then r is (C, ...)
    and t = 0)."""
    if kind == "conductor":
        e, k = np.asarray(eta, dtype=float), np.asarray(kappa, dtype=float)
        if alpha < SMOOTH_ALPHA:
            lead = (-1,) + (1,) * mu.ndim
            r = fresnel_conductor(mu[None], e.reshape(lead), k.reshape(lead))
        else:
            curve = _ss_conductor_curve(float(alpha), tuple(map(float, e)), tuple(map(float, k)))
            r = np.stack([np.interp(mu, _CURVE_MU, c) for c in curve])
        return r, np.zeros_like(r)
    if alpha < SMOOTH_ALPHA:
        r = fresnel_dielectric(mu, eta)
        return r, 1.0 - r
    r_c, t_c = ss_curve(float(alpha), float(eta))
    r = np.interp(mu, _CURVE_MU, r_c)
    if microfacet == "conserving":
        return r, 1.0 - r
    t = np.minimum(np.interp(mu, _CURVE_MU, t_c), 1.0 - r)
    return r, t


@bounded_cache(maxsize=256)
def _interface(alpha: float, n_a: float, n_b: float, g: Grid, microfacet: str):
    """Grid matrices (R, T, R', T') (out, in) of a dielectric interface (index n_a above, n_b
    below) and their scattered (non-specular) parts."""
    m_a, m_b = g.count(n_a), g.count(n_b)
    mu_a, mu_b = g.mu(n_a), g.mu(n_b)
    if alpha < NEAR_SMOOTH_ALPHA:  # diagonal: the direction is kept
        r_a, t_a = specular_albedos("interface", alpha, n_b / n_a, 0.0, mu_a, microfacet)
        r_b, t_b = specular_albedos("interface", alpha, n_a / n_b, 0.0, mu_b, microfacet)
        k = np.arange(min(m_a, m_b))
        T = np.zeros((m_b, m_a))
        Tb = np.zeros((m_a, m_b))
        T[k, k] = t_a[k]
        Tb[k, k] = t_b[k]
        full = (np.diag(r_a), T, np.diag(r_b), Tb)
        return full, tuple(np.zeros_like(x) for x in full)
    out = []
    for n_x, n_y, m_x, m_y, mu_x in ((n_a, n_b, m_a, m_b, mu_a), (n_b, n_a, m_b, m_a, mu_b)):
        zr, wr, zt, wt = vndf_scatter(mu_x, alpha, n_y / n_x)
        R = _deposit(g, m_x, _s_of(zr, n_x), wr)
        T = _deposit(g, m_y, _s_of(zt, n_y), wt)
        if microfacet == "conserving":  # transmission rescaled per column: R + T = 1
            r_sum, t_sum = R.sum(0), T.sum(0)
            T = T * positive_ratio(1.0 - r_sum, t_sum)
            R = R * np.divide(1.0, r_sum, out=np.ones_like(r_sum), where=(t_sum <= 0) & (r_sum > 0))
            lost = (r_sum <= 0) & (t_sum <= 0)  # no valid leaving direction: reflect it back
            R[np.flatnonzero(lost), np.flatnonzero(lost)] = 1.0
        out += [R, T]
    scattered = tuple(out)
    return scattered, scattered


#: A conductor's Fresnel factor depends on wi.h only, and the quadrature has a point per
#: (ordinate, uniform) for every channel: the factor is evaluated at ``N_FRESNEL`` nodes of wi.h
#: (even in sqrt(wi.h), which follows its fast change at grazing) per channel and interpolated
#: linearly to the points, where its largest second difference over the nodes is at most
#: ``FRESNEL_D2_MAX`` (the interpolation error is about an eighth of it: <= 2.6e-5 for every
#: preset metal under any ambient index from 1 to 2, whose largest is 2.1e-4, chromium under air);
#: weak absorbers with a near-critical kink (kappa ~ 0, eta < 1) keep the factor per point. A
#: linear interpolation per point and channel costs a fifth of the real-arithmetic Fresnel
#: factor there (0.8 against 4.1 ms on a rough base's 32 x 800 points, 3 channels).
N_FRESNEL = 257
FRESNEL_D2_MAX = 8e-4
_FRESNEL_U = np.linspace(0.0, 1.0, N_FRESNEL)


def _fresnel_nodes(eta: tuple[float, ...], kappa: tuple[float, ...]) -> np.ndarray | None:
    """The Fresnel factor (C, N_FRESNEL) at the nodes wi.h = u^2, or None where its linear
    interpolant between them is not within tolerance (``FRESNEL_D2_MAX``)."""
    f = fresnel_conductor_real(np.square(_FRESNEL_U)[None], np.asarray(eta)[:, None],
                               np.asarray(kappa)[:, None])
    return f if float(np.max(np.abs(np.diff(f, 2, axis=-1)))) <= FRESNEL_D2_MAX else None


def _conductor_scatter(mu: np.ndarray, alpha: float, eta: tuple, kappa: tuple, *,
                       exact: bool = False):
    """Single-scattering rough conductor: leaving |cos| (M, Q) and weights F G1 (C, M, Q)
    (quadrature weights included) for cosines ``mu`` (M,); the Fresnel factor interpolated from
    ``N_FRESNEL`` nodes where that is within tolerance (:func:`_fresnel_nodes`), else (or with
    ``exact``) the real-arithmetic factor (equal to the complex form to a few 1e-16) at every
    point and channel."""
    wi, _, _, hz, c, q = _visible_normals(mu, alpha, N_VNDF)
    yz = 2.0 * c * hz - wi[..., 2]
    g1q = np.where(yz > 1e-7, smith_g1(np.abs(yz), np.asarray(alpha)), 0.0) * q
    f = None if exact else _fresnel_nodes(tuple(map(float, eta)), tuple(map(float, kappa)))
    if f is None:
        fr = fresnel_conductor_real(c[None], np.asarray(eta)[:, None, None],
                                    np.asarray(kappa)[:, None, None])
    else:
        # linear interpolation in u = sqrt(wi.h) between the uniform nodes: the cell and its
        # weight found once for every channel
        x = np.sqrt(c)
        x *= N_FRESNEL - 1
        i = np.minimum(x.astype(np.intp), N_FRESNEL - 2)
        x -= i
        lo = f[:, :-1]
        fr = np.take(lo, i, axis=1)
        fr += np.take(np.diff(f, axis=1), i, axis=1) * x
    return np.clip(yz, 0.0, 1.0), fr * g1q[None]


@bounded_cache(maxsize=256)
def _conductor(alpha: float, eta: tuple[float, ...], kappa: tuple[float, ...], n_a: float, g: Grid):
    """Grid reflection matrix (C, out, in) of the conductor base and its scattered part."""
    mu = g.mu(n_a)
    if alpha < NEAR_SMOOTH_ALPHA:
        r, _ = specular_albedos("conductor", alpha, eta, kappa, mu, "ss")
        R = r[:, None, :] * np.eye(mu.size)
        return R, np.zeros_like(R)
    yz, w = _conductor_scatter(mu, alpha, eta, kappa)
    R = _deposit(g, mu.size, _s_of(yz, n_a), w)
    return R, R


#: Gauss-Legendre nodes per threshold of the phase matrices' quadrature (:func:`_phase`), in
#: tau on [0, 1] with u = (1 - cos(pi tau)) / 2 over the HG quantiles of the transition range.
N_PHASE = 16
_PX, _PW = np.polynomial.legendre.leggauss(N_PHASE)
_PHASE_U = 0.5 * (1.0 - np.cos(0.5 * np.pi * (_PX + 1.0)))
_PHASE_W = 0.25 * np.pi * np.sin(0.5 * np.pi * (_PX + 1.0)) * _PW


def scattered_below(t: np.ndarray, mu: np.ndarray, gg: float) -> np.ndarray:
    """(M, T): the fraction of the light scattered (HG ``gg``) from a direction of cosine ``mu``
    (M,) to the axis whose cosine to the axis is at most each threshold ``t`` (T,).

    For a scattering angle Theta the leaving cosine is mu cos(Theta) + sin_i sin(Theta) cos(phi)
    with phi uniform: all of it is above t or below t unless Theta lies between
    |theta_t - theta_i| and min(theta_t + theta_i, 2 pi - theta_t - theta_i), and in between the
    fraction below t is 1 - arccos(x) / pi, x = (t - mu cos Theta) / (sin_i sin Theta) (the
    azimuth exactly). The HG mass of the two outer ranges is exact (:func:`hg_cdf`); the inner
    one is a Gauss-Legendre rule in the HG quantile, substituted so that the square-root ends of
    the fraction become smooth."""
    th_i = np.arccos(np.clip(mu, -1.0, 1.0))[:, None]
    th_t = np.arccos(np.clip(t, -1.0, 1.0))[None, :]
    u_lo = hg_cdf(np.cos(np.minimum(th_t + th_i, 2.0 * np.pi - th_t - th_i)), gg)
    u_hi = hg_cdf(np.cos(np.abs(th_t - th_i)), gg)
    # the outer ranges: small Theta (u above u_hi) stays near the incidence, below t iff
    # theta_i > theta_t; large Theta (u below u_lo) all below t iff theta_i + theta_t < pi
    out = (th_i > th_t) * (1.0 - u_hi) + (th_i + th_t < np.pi) * u_lo
    c = hg_quantile(u_lo[..., None] + (u_hi - u_lo)[..., None] * _PHASE_U, gg)  # (M, T, N)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = ((t[None, :, None] - mu[:, None, None] * c)
             / (np.sqrt(1.0 - mu * mu)[:, None, None] * np.sqrt(np.maximum(1.0 - c * c, 0.0))))
    frac = 1.0 - np.arccos(np.clip(np.nan_to_num(x, nan=0.0), -1.0, 1.0)) / np.pi
    return out + (u_hi - u_lo) * (frac @ _PHASE_W)


@bounded_cache(maxsize=128)
def _phase(gg: float, n: float, g: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Order-0 HG phase matrices of a region: (P_same, P_reverse) (out, in), the fractions of the
    light scattered from a down ordinate that leave down / up in each bin (columns of the sum
    are 1): differences of :func:`scattered_below` at the bins' edges in the leaving cosine,
    +-z_k for the edges s_k (a bin's exact share, within ~1e-5 at ``N_PHASE`` nodes; negative
    rounding of a tiny share is clipped and the column renormalised)."""
    mu = g.mu(n)
    m = mu.size
    z = np.sqrt(np.maximum(1.0 - np.square(g.edges[1:m] / n), 0.0))  # interior edges, descending
    t = np.concatenate([z, [0.0], -z[::-1]])
    cdf = np.concatenate([np.ones((m, 1)), scattered_below(t, mu, gg), np.zeros((m, 1))], axis=1)
    share = np.maximum(cdf[:, :-1] - cdf[:, 1:], 0.0)  # (in, 2m): down bins 0..m-1, up m-1..0
    share /= share.sum(axis=1, keepdims=True)
    return np.ascontiguousarray(share[:, :m].T), np.ascontiguousarray(share[:, m:][:, ::-1].T)


#: Smallest optical depth of a thin slab of a channel that shares its slices with a thicker one:
#: a slab splits into 2^k slices set by its thickest channel, and a channel whose slices are
#: thinner than this (its coefficients over 1e6 times smaller) would lose its attenuation to
#: rounding (1 - x with x below the resolution of 1) and gain energy over the doublings; such
#: channels get their own slices.
SLICE_MIN = 1e-6


def _doublings(tau: float) -> int:
    """Doublings k of a slab of (largest) optical depth ``tau`` along an ordinate: the thin slab
    of depth tau / 2^k <= ``THIN`` is exponentiated."""
    return max(0, int(np.ceil(np.log2(max(tau / THIN, 1.0)))))


def _expm_unit(x: np.ndarray) -> np.ndarray:
    """exp(x) for (..., n, n) matrices of 1-norm <= 1: the Taylor series to order 15 (truncation
    < 1 / 16! = 5e-14), by Paterson-Stockmeyer in powers of x^4 (7 products instead of scipy's
    scaling and squaring, which this norm does not need)."""
    eye = np.eye(x.shape[-1])
    x2 = x @ x
    pw = (eye, x, x2, x2 @ x)
    x4 = x2 @ x2
    coef = [1.0]
    for i in range(1, 16):
        coef.append(coef[-1] / i)
    out = np.asarray(sum(coef[12 + i] * pw[i] for i in range(4)))
    for j in (2, 1, 0):
        out = sum(coef[4 * j + i] * pw[i] for i in range(4)) + out @ x4
    return out


@bounded_cache(maxsize=256)
def _medium(sigma_s: tuple[float, ...], sigma_a: tuple[float, ...], gg: float, d: float, n: float,
            g: Grid):
    """Grid matrices (R, T) (C, m, m) of a homogeneous HG slab (the same from both sides), and
    the unscattered transmission (C, m) on the ordinates."""
    mu = g.mu(n)
    m = mu.size
    ss = np.asarray(sigma_s)[:, None]
    st = ss + np.asarray(sigma_a)[:, None]
    spec = np.exp(-st * d / mu[None, :])
    eye = np.eye(m)
    if np.all(ss == 0.0):
        return np.zeros((ss.shape[0], m, m)), spec[:, None, :] * eye, spec
    pairs = list(zip(sigma_s, sigma_a, strict=True))
    distinct = list(dict.fromkeys(pairs))
    if len(distinct) < len(pairs):  # channels with the same coefficients (a grey medium): once
        one = _medium(tuple(x for x, _ in distinct), tuple(y for _, y in distinct), gg, d, n, g)
        pick = [distinct.index(q) for q in pairs]
        return one[0][pick], one[1][pick], one[2][pick]
    p_same, p_rev = _phase(gg, n, g)
    S = (ss / mu)[:, None, :]  # (C, 1, m): scales the input columns
    Sig = (st / mu)[:, None, :] * eye
    gen = np.empty((ss.shape[0], 2 * m, 2 * m))
    gen[:, :m, :m] = -Sig + p_same * S
    gen[:, :m, m:] = p_rev * S
    gen[:, m:, :m] = -p_rev * S
    gen[:, m:, m:] = Sig - p_same * S
    tau_c = np.max(st / mu, axis=1) * d  # per channel; the generator's 1-norm is <= 2 tau / d
    k = _doublings(float(np.max(tau_c)))
    thin = (tau_c > 0.0) & (tau_c * 2.0**-k < SLICE_MIN)
    if k > 0 and thin.any():  # channels far thinner than the thickest: each group its own slices
        parts = [_medium(tuple(np.asarray(sigma_s)[sel]), tuple(np.asarray(sigma_a)[sel]),
                         gg, d, n, g) for sel in (thin, ~thin)]
        out = [np.empty((ss.shape[0],) + x.shape[1:]) for x in parts[0]]
        for sel, part in zip((thin, ~thin), parts, strict=True):
            for o, x in zip(out, part, strict=True):
                o[sel] = x
        return out[0], out[1], out[2]
    M = _expm_unit(gen * (d / 2.0**k))
    R = -np.linalg.solve(M[:, m:, m:], M[:, m:, :m])
    T = M[:, :m, :m] + M[:, :m, m:] @ R
    for _ in range(k):  # doubling: two identical slabs
        TX = T @ np.linalg.inv(eye - R @ R)
        R = R + TX @ R @ T
        T = TX @ T
    return R, T, spec


# --------------------------------------------------------------------------------------------
# The stack
# --------------------------------------------------------------------------------------------
@dataclass(eq=False)
class _Op:
    """One component on the grid: matrices (C, out, in) for light from above (R: up above, T: down
    below) and from below (Rb: down below, Tb: up above), their scattered parts (``*_s``), and the
    region indices above and below; the base (a conductor) has only R and R_s."""

    comp: Component
    n_a: float
    n_b: float
    R: np.ndarray
    T: np.ndarray | None
    Rb: np.ndarray | None
    Tb: np.ndarray | None
    R_s: np.ndarray
    T_s: np.ndarray | None
    Rb_s: np.ndarray | None
    Tb_s: np.ndarray | None
    spec: np.ndarray | None = None  # medium: the unscattered transmission (C, m) on the ordinates


def _through(op: _Op) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                np.ndarray]:
    """(T, Rb, Tb, T_s, Rb_s, Tb_s) of a component light passes through (all but the base)."""
    assert op.T is not None and op.Rb is not None and op.Tb is not None
    assert op.T_s is not None and op.Rb_s is not None and op.Tb_s is not None
    return op.T, op.Rb, op.Tb, op.T_s, op.Rb_s, op.Tb_s


def region_indices(comps: list[Component]) -> tuple[tuple[float, ...], list[tuple[float, float]]]:
    """The grid's breakpoints and the region indices (above, below) of each component.

    One definition of the regions serves the grid and every component matrix, so that the
    ordinate counts of two components meeting at a level agree:

    * a region is the part of the stack between two interfaces that are not null (a null,
      index-matched interface, ``Component.is_null``, is dropped from the system, so the indices
      on its two sides are one region);
    * region indices closer than ``INDEX_MATCH_EPS`` (relative, between neighbours in ascending
      order) share one breakpoint, the index of the topmost of those regions: a segment of the
      Snell invariant thinner than that would hold ordinates of cosine ~0 (to rounding), and it
      would resolve nothing the model can tell apart.

    Returns the sorted distinct breakpoints and, per component, the breakpoints of its regions
    above and below (the same for a medium; NaN below the base). For stacks whose region indices
    are all distinct by more than ``INDEX_MATCH_EPS`` these are the components' own indices.
    """
    raw = [comps[0].n_above]  # index of each region, top to bottom
    where = []  # (region above, region below) of each component
    for c in comps:
        top = len(raw) - 1
        if c.kind == "interface" and not c.is_null:
            raw.append(c.n_below)
        where.append((top, len(raw) - 1))
    order = sorted(range(len(raw)), key=lambda r: raw[r])
    group = [0] * len(raw)  # groups of regions sharing a breakpoint, numbered in ascending index
    for prev, r in pairwise(order):
        group[r] = group[prev] + (raw[r] / raw[prev] - 1.0 >= INDEX_MATCH_EPS)
    topmost: dict[int, int] = {}
    for r in range(len(raw)):  # top to bottom: the first region met in a group is its topmost
        topmost.setdefault(group[r], r)
    rep = [topmost[group[r]] for r in range(len(raw))]
    breaks = tuple(sorted({raw[r] for r in rep}))
    pairs = [(raw[rep[a]], raw[rep[b]] if c.kind != "conductor" else float("nan"))
             for c, (a, b) in zip(comps, where, strict=True)]
    return breaks, pairs


def _ops(comp: Component, g: Grid, n_ch: int, microfacet: str, n_a: float, n_b: float) -> _Op:
    """The component ``comp`` on the grid, between regions of (breakpoint) indices n_a, n_b."""
    if comp.kind == "interface":
        (R, T, Rb, Tb), (R_s, T_s, Rb_s, Tb_s) = _interface(
            float(comp.alpha), n_a, n_b, g, microfacet)
        mats = (np.broadcast_to(x, (n_ch,) + x.shape) for x in (R, T, Rb, Tb, R_s, T_s, Rb_s, Tb_s))
        return _Op(comp, n_a, n_b, *mats)
    if comp.kind == "medium":
        R, T, spec = _medium(tuple(map(float, comp.sigma_s)), tuple(map(float, comp.sigma_a)),
                             float(comp.g), float(comp.thickness), n_a, g)
        T_s = T - spec[:, None, :] * np.eye(spec.shape[-1])
        return _Op(comp, n_a, n_a, R, T, R, T, R, T_s, R, T_s, spec)
    if comp.kind == "conductor":
        R, R_s = _conductor(float(comp.alpha), tuple(map(float, comp.eta)),
                            tuple(map(float, comp.kappa)), n_a, g)
        return _Op(comp, n_a, float("nan"), R, None, None, None, R_s, None, None, None)
    raise ValueError(f"layers[{comp.layer}]: a {comp.kind} base is not supported by tmx")


def _beam(op: _Op, s0: np.ndarray, n_ch: int, microfacet: str):
    """Beam scalars (N, C) r, t, r', t' of a component for the beam at invariant ``s0`` (N,)."""
    c = op.comp
    mu_a = np.sqrt(np.maximum(1.0 - np.square(s0 / op.n_a), 0.0))[:, None]
    zero = np.zeros((s0.size, n_ch))
    if c.kind == "interface":
        if c.alpha >= NEAR_SMOOTH_ALPHA:
            return zero, zero, zero, zero
        mu_b = np.sqrt(np.maximum(1.0 - np.square(s0 / op.n_b), 0.0))[:, None]
        r_a, t_a = specular_albedos("interface", c.alpha, op.n_b / op.n_a, 0.0, mu_a, microfacet)
        r_b, t_b = specular_albedos("interface", c.alpha, op.n_a / op.n_b, 0.0, mu_b, microfacet)
        one = np.ones((1, n_ch))
        return r_a * one, t_a * one, r_b * one, t_b * one
    if c.kind == "medium":
        st = (np.asarray(c.sigma_s) + np.asarray(c.sigma_a))[None, :]
        with np.errstate(divide="ignore"):
            t = np.exp(-st * c.thickness / np.maximum(mu_a, TINY))
        return zero, t, zero, t
    if c.alpha >= NEAR_SMOOTH_ALPHA:
        return zero, zero, zero, zero
    r, _ = specular_albedos("conductor", c.alpha, c.eta, c.kappa, mu_a[:, 0], "ss")
    return r.T, zero, zero, zero


def _interp(g: Grid, n: float, s0: np.ndarray):
    """Linear interpolation weights of ``s0`` (N,) between the ordinates of a region of index n,
    in the region's cosine (smooth at grazing, where s is not): (k0, k1, t), values at s0 =
    (1 - t) v[k0] + t v[k1]; clamped at the ends."""
    x = -g.mu(n)  # ascending
    x0 = -np.sqrt(np.maximum(1.0 - np.square(s0 / n), 0.0))
    k1 = np.clip(np.searchsorted(x, x0), 1, x.size - 1)
    k0 = k1 - 1
    t = np.clip((x0 - x[k0]) / (x[k1] - x[k0]), 0.0, 1.0)
    return k0, k1, t


def _at(table: np.ndarray, w) -> np.ndarray:
    """table (K, m, C) at the interpolation weights ``w`` of N directions -> (K, N, C)."""
    k0, k1, t = w
    return table[:, k0] * (1.0 - t)[:, None] + table[:, k1] * t[:, None]


#: Relative leak added to the diagonal of every (I - loop) matrix: ordinates that are totally
#: reflected on both sides of a lossless region are a closed loop (a singular matrix) that no
#: light reaches; with the leak their importance is the series limit 0, and any other loop
#: changes by 1e-12 of itself.
LEAK = 1e-12


def _importance(ops: list[_Op], u0: np.ndarray, m_lev: list[int]):
    """Shed tables of the ordinate system. For each component j: A_j (K, C, m_j) over the
    ordinates above j (a beam arriving from above) and B_j (K, C, m_(j+1)) over those below j
    (from below): the reflectance of partial stack c (axis 0; zero for c < j) due to a unit flux
    of the component's scattered response to a beam at each ordinate. ``u0`` (C, m_0): escape
    weights of the top ordinates (1: flux). Also A_T (K, C, m_0): the part of A_0 due to the
    light the top component transmits (the rest of A_0 is its reflection, escaping at once)."""
    K = len(ops)
    n_ch = u0.shape[0]
    eyes = {m: (1.0 + LEAK) * np.eye(m) for m in set(m_lev)}
    # Top-down: escape weights u_j of an up flux at level j (above component j), and the
    # reflectance R'_(0..j-1) from below of the components above it (Ru_j).
    u, Ru = [u0], [np.zeros((n_ch, m_lev[0], m_lev[0]))]
    for j in range(K - 1):
        op = ops[j]
        T, Rb, Tb = _through(op)[:3]
        XTb = np.linalg.solve(eyes[m_lev[j]] - op.R @ Ru[j], Tb)
        u.append(np.einsum("cm,cmk->ck", u[j], XTb))
        Ru.append(Rb + T @ Ru[j] @ XTb)
    A = [np.zeros((K, n_ch, m_lev[j])) for j in range(K)]
    A_T = np.zeros((K, n_ch, m_lev[0]))  # the transmitted part of A_0 alone
    B: list[np.ndarray | None] = [np.zeros((K, n_ch, m_lev[j + 1])) if j < K - 1 else None
                                  for j in range(K)]
    for c in range(K):
        # substack j+1..c: reflectance from above, importance of an up flux
        S_next: np.ndarray | None = None
        imp_next = np.zeros(0)
        for j in range(c, -1, -1):
            op = ops[j]
            if S_next is None:
                S = op.R
            else:
                T, Rb, Tb = _through(op)[:3]
                Y = np.linalg.solve(eyes[m_lev[j + 1]] - Rb @ S_next, T)
                S = op.R + Tb @ S_next @ Y
            # importance of an up flux at level j: u_j (I - S Ru_j)^-1, S = R_(j..c) from above
            lhs = np.swapaxes(eyes[m_lev[j]] - S @ Ru[j], -1, -2)
            imp = np.linalg.solve(lhs, u[j][..., None])[..., 0]
            A[j][c] = np.einsum("cm,cmk->ck", imp, op.R_s)
            Bj = B[j]
            if S_next is not None and Bj is not None:
                T_s, Rb_s, Tb_s = _through(op)[3:]
                dn = np.einsum("cm,cmk->ck", imp_next, S_next)  # importance of a down flux
                shed = np.einsum("cm,cmk->ck", dn, T_s)
                A[j][c] += shed
                if j == 0:
                    A_T[c] = shed
                Bj[c] = (np.einsum("cm,cmk->ck", dn, Rb_s)
                         + np.einsum("cm,cmk->ck", imp, Tb_s))
            S_next, imp_next = S, imp
    return A, B, A_T


#: Bound on block x K x (K + 1) of the beam pass, which holds K + 1 arrays of K x block x C:
#: the block of directions shrinks with the component count (<= ~50 MB at any K).
BEAM_PASS_ENTRIES = 2_000_000
#: Up to this many distinct region indices every segment gets ``n_segment`` ordinates; beyond, the
#: total is kept at about ``MAX_FULL_SEGMENTS * n_segment`` (at least 2 per segment), so that the
#: cost of a stack with many distinct indices stays bounded (the matrices grow with the ordinate
#: count cubed: 32 distinct indices took 17 s with 16 per segment).
MAX_FULL_SEGMENTS = 4


def _per_segment(n_segment: int, n_indices: int) -> int:
    """Ordinates per segment for a stack with ``n_indices`` distinct region indices."""
    if n_indices <= MAX_FULL_SEGMENTS:
        return n_segment
    return max(2, (MAX_FULL_SEGMENTS * n_segment) // n_indices)


class _System(NamedTuple):
    """The direction-independent part for a stack: the grid, the non-null components on it
    (``ops``), their shed tables (A, B, A_T of :func:`_importance`, a medium's per unit of
    collided beam, stored (K, m, C): ordinates before channels, so that a gather at the
    directions' ordinates is contiguous), the column sums of the top's scattered transmission
    (``t_sum``, (1, m, C)), which components are active and how many there are."""

    grid: Grid
    ops: list[_Op]
    A: list[np.ndarray]
    B: list[np.ndarray | None]
    A_T: np.ndarray
    t_sum: np.ndarray | None
    active: list[int]
    n_comps: int


@bounded_cache(maxsize=64)
def _system(stack: Stack, microfacet: str, n_segment: int) -> _System:
    """The direction-independent part for a stack: grid, component matrices, shed tables."""
    comps = stack.components()
    n_ch = stack.n_channels
    breaks, regions = region_indices(comps)
    g = grid(breaks, _per_segment(n_segment, len(breaks)))
    active = [i for i, c in enumerate(comps) if not c.is_null]
    ops = [_ops(comps[i], g, n_ch, microfacet, *regions[i]) for i in active]
    m_lev = [g.count(op.n_a) for op in ops]
    A, B, A_T = _importance(ops, np.ones((n_ch, m_lev[0])), m_lev)
    # A medium's sheds per unit of collided beam (1 - unscattered transmission): smooth in the
    # cosine, so the interpolation times the exact collided fraction at s0 keeps a lossless
    # medium exactly conservative (the unscattered part alone varies fast near grazing).
    for j, op in enumerate(ops):
        if op.spec is not None:  # a medium
            coll = 1.0 - op.spec  # the collided fraction on the ordinates
            inv = positive_ratio(1.0, coll, TINY)
            A[j] = A[j] * inv[None]
            Bj = B[j]
            if Bj is not None:
                B[j] = Bj * inv[None]
    t_sum = ops[0].T_s.sum(axis=-2)[None] if ops[0].T_s is not None else None

    def lay(x: np.ndarray) -> np.ndarray:  # (..., C, m) -> (..., m, C), contiguous, read-only
        out = np.ascontiguousarray(np.swapaxes(x, -1, -2))
        out.setflags(write=False)
        return out

    return _System(g, ops, [lay(a) for a in A], [None if b is None else lay(b) for b in B],
                   lay(A_T), None if t_sum is None else lay(t_sum), active, len(comps))


def _directions(system: _System, s0: np.ndarray, top: tuple[np.ndarray, np.ndarray] | None,
                n_ch: int, microfacet: str) -> np.ndarray:
    """The per-direction part for beams at invariants ``s0`` (N,): the beam by scalar adding,
    for every partial stack c at once (axis 0), and its sheds through the importance tables.
    Component j contributes to the partial stacks c >= j only (its tables are 0 for c < j, the
    beam below it is 0 for c <= j), so each step works on those. Returns (N, K, C)."""
    g, ops, A, B, A_T, t_sum = (system.grid, system.ops, system.A, system.B, system.A_T,
                                system.t_sum)
    K, N = len(ops), s0.size
    beams = [_beam(op, s0, n_ch, microfacet) for op in ops]
    c0 = ops[0].comp
    if top is not None and c0.kind != "medium" and c0.alpha < NEAR_SMOOTH_ALPHA:
        beams[0] = (top[0], top[1]) + beams[0][2:]  # a (near-)smooth top: the beam takes (r0, t0)
    weights: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def interp(n: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # one per region index
        if n not in weights:
            weights[n] = _interp(g, n, s0)
        return weights[n]

    with np.errstate(divide="ignore", invalid="ignore"):
        # beam reflectance of the stack j..c from above, for the partial stacks c (0 for c < j)
        rho = [np.zeros((K, N, n_ch)) for _ in range(K + 1)]
        for j in range(K - 1, -1, -1):
            r, t, rb, tb = beams[j]
            below = rho[j + 1][j:]
            # 1 - rb rho = 0: the beam between two total reflectors, which it cannot have
            # entered (the numerator is 0 there)
            rho[j][j:] = r + positive_ratio(tb * below * t, 1.0 - rb * below)
        R = rho[0]  # (K, N, C): the beam escaping specularly, then the sheds added
        D = np.ones((K, N, n_ch))  # beam flux arriving at component j from above (for c >= j)
        for j in range(K):
            r, t, rb, tb = beams[j]
            D_next = positive_ratio(t * D[j + 1:], 1.0 - rb * rho[j + 1][j + 1:])
            w_a = interp(ops[j].n_a)
            if j == 0 and top is not None and ops[0].R_s.any():
                # the rough top's first interaction with its exact albedos: reflection escapes,
                # the transmitted shed keeps its interpolated distribution, scaled to t0
                r0, t0 = top
                R += r0[None]
                if t_sum is not None:
                    ts = _at(t_sum, w_a)[0]
                    scale = positive_ratio(t0, ts, 1e-12)
                    R += scale[None] * _at(A_T, w_a)
            else:
                coll = 1.0 - t if ops[j].comp.kind == "medium" else 1.0
                R[j:] += D[j:] * coll * _at(A[j][j:], w_a)
            Bj = B[j]
            if Bj is not None:  # j < K - 1: the beam coming back up to j from below
                coll = 1.0 - tb if ops[j].comp.kind == "medium" else 1.0
                R[j + 1:] += (rho[j + 1][j + 1:] * D_next * coll
                              * _at(Bj[j + 1:], interp(ops[j].n_b)))
            D[j + 1:] = D_next
    return np.moveaxis(R, 0, 1)


def partial_reflectances(
    stack: Stack, cos_theta_i: np.ndarray, *, microfacet: str = "ss", n_segment: int = N_SEGMENT,
    top: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Cumulative reflectances of the partial stacks 0..c.

    Parameters
    ----------
    stack : Stack
        Dielectrics and media over a conductor base.
    cos_theta_i : (...) incident cosines in (0, 1]
    microfacet : "ss" (single-scattering GGX, as ``tm_core.mc``) or "conserving" (R + T = 1 for
        every rough interface, TM6's convention)
    n_segment : ordinates per segment of the Snell invariant (for stacks with more than
        ``MAX_FULL_SEGMENTS`` distinct region indices, fewer: see :func:`_per_segment`)
    top : optional (r0, t0), each (N, C) for the N = ``cos_theta_i.size`` flattened directions:
        the directional reflection and transmission albedos of the top component, interface or
        conductor (t0 = 0), used for the beam's first interaction from above instead of the
        exact Fresnel factors, the near-smooth albedo curve or the interpolation between
        ordinates (so that a mixture whose top lobe is integrated from a table sums to this
        solution: ``tm_core.models.tmx`` passes the FGD table's r0). Ignored for a medium on top.

    Returns
    -------
    (..., K, C) the reflectance of partial stack c (components 0..c of ``stack.components()``, the
    light transmitted below c lost; a null component repeats the previous value). The last one is
    the directional albedo.
    """
    if microfacet not in ("ss", "conserving"):
        raise ValueError(f"microfacet: must be 'ss' or 'conserving', got {microfacet!r}")
    if int(n_segment) != n_segment or n_segment < 2:
        raise ValueError(f"n_segment: must be an integer >= 2, got {n_segment!r}")
    mu_in = np.asarray(cos_theta_i, dtype=float)
    if not np.all(np.isfinite(mu_in)) or np.any((mu_in <= 0.0) | (mu_in > 1.0)):
        raise ValueError("cos_theta_i: must be finite and in (0, 1]")
    mu0 = mu_in.reshape(-1)
    stack = bounded_stack(stack)  # extreme coefficients as their finite equivalents
    n_ch, n0 = stack.n_channels, stack.ambient_ior
    if top is not None:
        top = (np.broadcast_to(np.asarray(top[0], dtype=float), (mu0.size, n_ch)),
               np.broadcast_to(np.asarray(top[1], dtype=float), (mu0.size, n_ch)))
    comps = stack.components()
    if top is not None and [c.kind for c in comps if not c.is_null] == ["conductor"]:
        # a bare base: its first interaction is all there is (no ordinate system to build)
        return np.broadcast_to(top[0][:, None, :], (mu0.size, len(comps), n_ch)).reshape(
            mu_in.shape + (len(comps), n_ch))
    system = _system(stack, microfacet, int(n_segment))
    active, n_comps = system.active, system.n_comps
    K = len(system.ops)
    s0 = n0 * np.sqrt(np.maximum(1.0 - mu0 * mu0, 0.0))
    R = np.empty((mu0.size, K, n_ch))
    # blocks: bounded temporaries (the beam pass holds K + 1 arrays of K x block x C)
    block = max(64, min(DIRECTION_BLOCK, BEAM_PASS_ENTRIES // (K * (K + 1))))
    for lo in range(0, mu0.size, block):
        sl = slice(lo, lo + block)
        R[sl] = _directions(system, s0[sl], None if top is None else (top[0][sl], top[1][sl]),
                            n_ch, microfacet)
    pos = np.searchsorted(np.asarray(active), np.arange(n_comps), side="right") - 1
    out = np.where(pos[None, :, None] >= 0, R[:, np.maximum(pos, 0)], 0.0)
    return out.reshape(mu_in.shape + (n_comps, n_ch))
