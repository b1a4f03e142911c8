"""Class matrices of a homogeneous HG slab: collimated sub-beams with sources into a diffuse
(Kubelka-Munk) pair (``docs/tmx.md`` § The changes against TM6, C3, C4 and C6)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from tm_core.kernels.hg import backscatter_fraction_fit
from tm_core.models import transfer
from tm_core.models.common import TINY, ratio
from tm_core.models.tm6 import RATIO_EPS
from tm_core.models.tmx.algebra import B, ClassMatrices, F, P, T
from tm_core.models.tmx.features import Features, hg_g
from tm_core.models.tmx.single import normal_backscatter
from tm_core.stack import Component

__all__ = ["BeamWeights", "medium_classes"]


class BeamWeights(NamedTuple):
    """Weights (n,) of the collimated (mean-direction) sub-beam against the diffuse one, per
    class entering the slab: the primary from above (``p_dn``) and from below (``p_up``), the
    trapped class from above (``t_dn``) and from below (``t_up``); the rest of each beam enters
    as diffuse light."""

    p_dn: np.ndarray
    p_up: np.ndarray
    t_dn: np.ndarray
    t_up: np.ndarray


Triple = tuple[np.ndarray, np.ndarray, np.ndarray]


def _source(a: np.ndarray, b: np.ndarray, k: np.ndarray, s_f: np.ndarray, s_b: np.ndarray,
            d: float, R_d: np.ndarray, T_d: np.ndarray) -> Triple:
    """Diffuse response of a slab (KM pair a, b per depth; slab R_d, T_d) to a collimated beam
    entering at the top with decay rate k (per depth) that feeds the down flux at s_f and the up
    flux at s_b. Returns (R_src up at top, T_src down at bottom, E = exp(-k d))."""

    def solve(kk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        det = np.broadcast_to(kk * kk - (a * a - b * b), np.broadcast_shapes(kk.shape, a.shape))
        ok = det != 0  # det = 0 only without scattering (sigma_t = 0): no sources
        A = ratio(-(a + kk) * s_f - b * s_b, np.where(ok, det, 0.0), RATIO_EPS)
        Bc = ratio(-(a - kk) * s_b - b * s_f, np.where(ok, det, 0.0), RATIO_EPS)
        E = np.exp(-kk * d)
        return Bc - R_d * A - T_d * Bc * E, A * E - T_d * A - R_d * Bc * E

    gamma = np.sqrt(np.maximum(a * a - b * b, 0.0))
    # a beam decaying at the slab's own rate gamma is a 0/0 of the particular solution: the mean
    # of the solutions at k (1 +- 1e-4)
    near = np.abs(k - gamma) < 1e-4 * np.maximum(k, TINY)
    if np.any(near):
        r1, t1 = solve(np.where(near, k * (1 + 1e-4), k))
        r2, t2 = solve(np.where(near, k * (1 - 1e-4), k))
        r, t = 0.5 * (r1 + r2), 0.5 * (t1 + t2)
    else:
        r, t = solve(k)
    return r, t, np.exp(-k * d)


def _forward_g(t: np.ndarray) -> np.ndarray:
    """Scattered-only forward asymmetry (n,) of a transmitted beam t (2, C, n): the weight of the
    lobe-like part of its F light at the next components (channel mean of g-weighted / energy)."""
    return np.clip(np.mean(ratio(t[1], t[0], RATIO_EPS), axis=0), 0.0, 1.0)


def medium_classes(comp: Component, mu: np.ndarray, w: BeamWeights, n_ch: int,
                   features: Features) -> tuple[ClassMatrices, np.ndarray]:
    """Class matrices of a homogeneous HG slab (``docs/tmx.md``, C3, C4, C6) for mean cosines ``mu``
    (n,), and the scattered-only forward asymmetry (n,) of its retained down beam."""
    n = mu.size
    out = ClassMatrices()
    d = comp.thickness
    ss, sa, g = comp.sigma_s[:, None], comp.sigma_a[:, None], comp.g  # (C, 1)
    if features.delta:
        # delta-Eddington: the forward peak f = g^2 of HG stays in the beam (Joseph et al. 1976)
        fpk = max(g, 0.0) ** 2
        ss, g = ss * (1.0 - fpk), (g - fpk) / (1.0 - fpk)
    st = ss + sa
    gw = hg_g(g) if features.variance else g  # the asymmetry of the g-weighted rows
    u_mu, u_d = normal_backscatter(mu, g)  # (n,), float: the split keeps the physical g
    if not features.split:
        u_d = float(backscatter_fraction_fit(np.asarray(g)))
        u_mu = np.full(n, u_d)
    # Diffuse Kubelka-Munk pair (path factor 2), energy and g-weighted, stacked on axis 0.
    a = np.stack([2.0 * (sa + ss * u_d), 2.0 * (st - gw * ss * (1.0 - u_d))])  # (2, C, 1)
    b = np.stack([2.0 * ss * u_d, -2.0 * gw * ss * u_d])
    _, _, q, dn, gt = transfer.medium_slab(a, b, np.full((1, 1, 1), d))
    R_d0 = b * q / dn  # (2, C, 1): direction-independent
    T_d0 = np.exp(-gt) / dn
    R_d, T_d = np.broadcast_to(R_d0, (2, n_ch, n)), np.broadcast_to(T_d0, (2, n_ch, n))
    gs = np.array([1.0, gw])[:, None, None]
    gb = np.array([1.0, -gw])[:, None, None]

    def beam(inv_mu: np.ndarray, u: np.ndarray) -> Triple:
        """Collimated sub-beam with path factor inv_mu (m,) and back fraction u (m,)."""
        k = (st * inv_mu)[None]  # (1, C, m)
        sf = gs * (ss * inv_mu * (1.0 - u))[None]
        sb = gb * (ss * inv_mu * u)[None]
        return _source(a, b, k, sf, sb, d, R_d0, T_d0)

    col = beam(1.0 / mu, u_mu)  # retained (mean-direction) sub-beam, (2, C, n)
    dif = beam(np.full(1, 2.0), np.full(1, u_d))  # diffuse sub-beam: direction-independent

    def mix(wt: np.ndarray) -> Triple:
        r, t, e = (wt * x + (1.0 - wt) * y for x, y in zip(col, dif, strict=True))
        return r, t, e

    for Rm, Tm, (r_, t_, e_), (rt_, tt_, et_) in (
        (out.R, out.T, mix(w.p_dn), mix(w.t_dn)),
        (out.Rp, out.Tp, mix(w.p_up), mix(w.t_up)),
    ):
        e_ = np.broadcast_to(e_, (2, n_ch, n))
        et_ = np.broadcast_to(et_, (2, n_ch, n))
        Rm[(B, P)] = r_
        Tm[(P, P)] = e_
        Tm[(F, P)] = t_
        Rm[(B, F)] = R_d
        Rm[(F, B)] = R_d
        Tm[(F, F)] = T_d
        Tm[(B, B)] = T_d
        Rm[(B, T)] = rt_
        Tm[(T, T)] = et_
        Tm[(F, T)] = tt_
    g_fs = _forward_g(col[1])
    if features.delta and features.variance and comp.g > 0.0:
        g_fs = _peak_to_forward(out, comp, mu, w, n_ch)
    return out, g_fs


def _peak_to_forward(out: ClassMatrices, comp: Component, mu: np.ndarray, w: BeamWeights,
                     n_ch: int) -> np.ndarray:
    """Move the delta-Eddington forward peak from P to F (for the lobe split only; the energies are
    the ordinates'): the primary class then carries the truly unscattered light (exp(-sigma_t d/mu)
    for the retained part of the beam, exp(-2 sigma_t d) for its diffuse part), and the peak joins
    the forward class with the asymmetry of the full HG lobe. Returns the forward class's
    scattered-only asymmetry, which now includes the peak."""
    d, f_pk = comp.thickness, comp.g * comp.g
    ss = np.asarray(comp.sigma_s, dtype=float)[:, None]
    st = ss + np.asarray(comp.sigma_a, dtype=float)[:, None]
    g_pk = hg_g(comp.g)
    g_fs = np.zeros(0)
    for Tm, wt, down in ((out.T, w.p_dn, True), (out.Tp, w.p_up, False)):
        e0 = wt * np.exp(-st * d / mu) + (1.0 - wt) * np.exp(-2.0 * st * d)
        st_pk = st - f_pk * ss
        pk = wt * np.exp(-st_pk * d / mu) + (1.0 - wt) * np.exp(-2.0 * st_pk * d) - e0
        Tm[(P, P)] = np.stack([e0, e0])
        tf = np.array(np.broadcast_to(Tm[(F, P)], (2, n_ch, mu.size)))
        tf[0] += pk
        tf[1] += pk * g_pk
        Tm[(F, P)] = tf
        if down:
            g_fs = _forward_g(tf)
    return g_fs
