"""Class matrices of a dielectric interface and of the conductor base (``docs/tmx.md`` § The
changes against TM6, C1, C2, C3 and C5): TM6's factors
(:class:`tm_core.models.tm6.InterfaceFactors`) for the primary, the single-scattering
transmission of the microfacet convention, diffuse transport of the scattered families, and the
trapped class under a coat."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from tm_core.kernels.ggx import SMOOTH_ALPHA
from tm_core.models import tm6
from tm_core.models.common import FgdFn, ratio
from tm_core.models.tmx.algebra import B, ClassMatrices, F, P, T, set_entry
from tm_core.models.tmx.features import Features
from tm_core.models.tmx.single import (
    InterfaceAverages,
    diffuse_interface,
    mu_grid,
    return_statistics,
    rho_hemi,
    ss_dielectric,
)
from tm_core.stack import Component

__all__ = ["InterfaceContext", "conductor_classes", "interface_classes"]

RATIO_EPS = tm6.RATIO_EPS


class InterfaceContext(NamedTuple):
    """What an interface's class matrices take from the rest of the stack, each (n,):

    w_f_dn, w_f_up : lobe-like (specular) fraction of the F light arriving from above / below
    g_rt : round-trip retention of trapped light (the media below twice, and the substack's
        returned asymmetry)
    x_p : TIR fraction of the primary lobe coming back up (eta > 1; ``None`` for eta < 1)
    s_prev : specular share of the trapped light arriving from a coat higher up
    g_base : asymmetry of the primary light that the substack below returns
    """

    w_f_dn: np.ndarray
    w_f_up: np.ndarray
    g_rt: np.ndarray
    x_p: np.ndarray | None
    s_prev: np.ndarray
    g_base: np.ndarray


def interface_classes(f: tm6.InterfaceFactors, comp: Component, microfacet: str,
                      ctx: InterfaceContext,
                      features: Features) -> tuple[ClassMatrices, np.ndarray]:
    """Class matrices of a dielectric interface, and the specular share s_T (n,) of the trapped
    light below it (passed on as ``s_prev`` to the components below)."""
    dif = diffuse_interface(float(comp.alpha), f.eta, microfacet)
    if f.eta < 1.0:
        return _into_rarer(f, float(comp.alpha), microfacet, ctx, dif), ctx.s_prev
    return _coat(f, float(comp.alpha), microfacet, ctx, features, dif)


def _into_rarer(f: tm6.InterfaceFactors, alpha: float, microfacet: str, ctx: InterfaceContext,
                dif: InterfaceAverages) -> ClassMatrices:
    """eta < 1, into a rarer medium: no trapping below. TM6's factors, the transmissions scaled
    by the single-scattering / conserving ratio at the mean direction; trapped light from above
    keeps its specular share."""
    out = ClassMatrices()
    e, g, g_r = f.e, f.g, f.g_r
    n = f.mu.size
    lam = np.ones(n)
    if microfacet == "ss":
        _, t_ss = ss_dielectric(f.mu, alpha, f.eta)
        lam = np.minimum(ratio(t_ss, 1.0 - e.r, RATIO_EPS), 1.0)
    w_dn, w_up, s_prev = ctx.w_f_dn, ctx.w_f_up, ctx.s_prev
    set_entry(out.R, P, P, e.r, g_r)
    set_entry(out.T, P, P, e.t * lam, g.t)
    set_entry(out.Rp, P, P, e.r_up, g_r)
    set_entry(out.Tp, P, P, e.t_up * lam, g.t_up)
    set_entry(out.R, T, T, s_prev * e.r + (1.0 - s_prev) * dif.r_d, g_r)
    set_entry(out.T, T, T, s_prev * e.t * lam, g.t)
    set_entry(out.T, F, T, (1.0 - s_prev) * dif.t_d, g.ts)
    for X in (F, B):
        set_entry(out.R, X, X, w_dn * e.rs + (1.0 - w_dn) * dif.r_d, g_r)
        set_entry(out.T, X, X, w_dn * e.ts * lam + (1.0 - w_dn) * dif.t_d, g.ts)
        set_entry(out.Rp, X, X, w_up * e.rs_up + (1.0 - w_up) * dif.r_di, g_r)
        set_entry(out.Tp, X, X, w_up * e.ts_up * lam + (1.0 - w_up) * dif.t_di, g.ts_up)
    set_entry(out.Rp, T, T, s_prev * e.r_up + (1.0 - s_prev) * dif.r_di, g_r)
    set_entry(out.Tp, T, T, s_prev * e.t_up * lam + (1.0 - s_prev) * dif.t_di, g.ts_up)
    return out


class _CoatAlbedos(NamedTuple):
    """A coat's albedos at the mean directions (n,): transmission down at mu (``t_dn``), and
    reflection and transmission from below at the refracted mean direction (``r_in``, ``t_in``)."""

    t_dn: np.ndarray
    r_in: np.ndarray
    t_in: np.ndarray


def _coat_albedos(f: tm6.InterfaceFactors, alpha: float, microfacet: str) -> _CoatAlbedos:
    r = f.e.r
    if microfacet == "ss":
        _, t_ss = ss_dielectric(f.mu, alpha, f.eta)
        r_in, t_in = ss_dielectric(f.mu_t, alpha, 1.0 / f.eta)
        return _CoatAlbedos(t_ss, r_in, t_in)
    # TM6: the upward factors reuse the downward value at mu
    return _CoatAlbedos(1.0 - r, r, 1.0 - r)


def _coat(f: tm6.InterfaceFactors, alpha: float, microfacet: str, ctx: InterfaceContext,
          features: Features, dif: InterfaceAverages) -> tuple[ClassMatrices, np.ndarray]:
    """eta > 1, a coat over a denser medium: the primary with TIR memory, the scattered families
    diffuse, light reflected back down by the coat from below trapped (class T)."""
    out = ClassMatrices()
    alb = _coat_albedos(f, alpha, microfacet)
    s_T = _coat_primary(out, f, alpha, microfacet, ctx, features, dif, alb)
    _coat_families(out, f, ctx, features, dif, alb)
    _coat_trapped(out, f, ctx, dif, alb, s_T)
    return out, s_T


def _coat_primary(out: ClassMatrices, f: tm6.InterfaceFactors, alpha: float, microfacet: str,
                  ctx: InterfaceContext, features: Features, dif: InterfaceAverages,
                  alb: _CoatAlbedos) -> np.ndarray:
    """The primary: down exactly TM6 (t from the convention); up the in-cone part plus the
    trapped part. Returns the in-cone (specular, memory-free) share s_T of the light the coat
    reflects back down."""
    assert ctx.x_p is not None
    x_p = np.asarray(ctx.x_p).reshape(f.mu.size)
    tp_up = (1.0 - x_p) * alb.t_in + x_p * dif.t_trap
    rp_up = (1.0 - x_p) * alb.r_in + x_p * dif.r_trap
    rs_in = (1.0 - x_p) * alb.r_in
    if microfacet == "ss" and alpha >= SMOOTH_ALPHA and features.first_return:
        # the retained part of the returning primary is the mirror image of the light this coat
        # transmitted: its reflection (and the share of it in the escape cone) are expectations
        # over that distribution
        re_, rc = (np.interp(f.mu, mu_grid(), v) for v in return_statistics(alpha, f.eta))
        gb = np.clip(ctx.g_base, 0.0, 1.0)
        rs_in = gb * rc * ratio(rp_up, gb * re_ + (1.0 - gb) * dif.r_di, RATIO_EPS)
    set_entry(out.R, P, P, f.e.r, f.g_r)
    set_entry(out.T, P, P, alb.t_dn, f.g.t)
    set_entry(out.Tp, P, P, tp_up, f.g.t_up)
    set_entry(out.Rp, T if features.trap else P, P, rp_up, f.g_r)  # reflected back down: trapped
    return np.clip(ratio(rs_in, rp_up, RATIO_EPS), 0.0, 1.0)


def _coat_families(out: ClassMatrices, f: tm6.InterfaceFactors, ctx: InterfaceContext,
                   features: Features, dif: InterfaceAverages, alb: _CoatAlbedos) -> None:
    """The scattered families: F with its lobe-like fraction as the primary, the rest (and all
    of B) as diffuse light; from below with TM6's secondary TIR fraction x_s."""
    r = f.e.r
    x_s = np.clip(1.0 - ratio(f.e.ts_up, 1.0 - r, RATIO_EPS), 0.0, 1.0)
    x_s = np.where(1.0 - r > 0, x_s, 1.0)
    for X in (F, B):
        wd = ctx.w_f_dn if X == F else 0.0
        wu = ctx.w_f_up if X == F else 0.0
        set_entry(out.R, X, X, wd * r + (1.0 - wd) * dif.r_d, f.g_r)
        set_entry(out.T, X, X, wd * alb.t_dn + (1.0 - wd) * dif.t_d, f.g.ts)
        lobe_t = (1.0 - x_s) * alb.t_in + x_s * dif.t_trap
        lobe_r = (1.0 - x_s) * alb.r_in + x_s * dif.r_trap
        set_entry(out.Tp, X, X, wu * lobe_t + (1.0 - wu) * dif.t_di, f.g.ts_up)
        set_entry(out.Rp, T if features.trap else X, X, wu * lobe_r + (1.0 - wu) * dif.r_di,
                  f.g_r)


def _coat_trapped(out: ClassMatrices, f: tm6.InterfaceFactors, ctx: InterfaceContext,
                  dif: InterfaceAverages, alb: _CoatAlbedos, s_T: np.ndarray) -> None:
    """The trapped class. From above (light trapped under a coat higher up): its specular share
    s_prev meets the interface like the primary, the rest as diffuse light (and leaves the
    trapped class). From below: the retained part with the memory statistics (s_T), the
    randomised part diffuse."""
    r, s_prev = f.e.r, ctx.s_prev
    g_rt = np.clip(ctx.g_rt, 0.0, 1.0)
    set_entry(out.R, T, T, s_prev * r + (1.0 - s_prev) * dif.r_d, f.g_r)
    set_entry(out.T, T, T, s_prev * alb.t_dn, f.g.t)
    set_entry(out.T, F, T, (1.0 - s_prev) * dif.t_d, f.g.ts)
    mem_t = s_T * alb.t_in + (1.0 - s_T) * dif.t_trap
    mem_r = s_T * alb.r_in + (1.0 - s_T) * dif.r_trap
    set_entry(out.Tp, T, T, g_rt * mem_t + (1.0 - g_rt) * dif.t_di, f.g.ts_up)
    set_entry(out.Rp, T, T, g_rt * mem_r + (1.0 - g_rt) * dif.r_di, f.g_r)


def conductor_classes(f: tm6.ConductorFactors, comp: Component, fgd: FgdFn,
                      w_f_dn: np.ndarray, s_T: np.ndarray) -> ClassMatrices:
    """Class matrices of the conductor base: the primary and the trapped light's specular share
    s_T with FGD, the lobe-like fraction ``w_f_dn`` of F likewise, the rest (and B) with the
    hemispherical albedo."""
    out = ClassMatrices(conductor=True)
    rho = f.rho.T  # (C, n)
    g_c = float(f.g_r[0]) if f.g_r.size else 1.0
    rho_d = rho_hemi(fgd, float(comp.alpha), tuple(comp.eta), tuple(comp.kappa))[:, None]
    set_entry(out.R, P, P, rho, g_c)
    set_entry(out.R, F, F, w_f_dn * rho + (1.0 - w_f_dn) * rho_d, g_c)
    set_entry(out.R, B, B, rho_d + 0.0 * rho, g_c)
    set_entry(out.R, T, T, s_T * rho + (1.0 - s_T) * rho_d, g_c)
    return out
