"""The walk's view of a stack (components and regions) and the exit chain of BRDF estimates.

Layout
------
The stack is resolved into non-null components (index-matched interfaces and zero-thickness media
are dropped) and grouped into *regions*: the runs of media between two consecutive surfaces. The
top surface is the first dielectric when the stack starts with one; otherwise the media sit
directly under the ambient (an index-matched, invisible top). Region ``r`` lies below surface
``r`` and above surface ``r + 1``; the last surface is the base.

Exit chain
----------
For ``f(wi, wo)`` the walk starts from ``wi``; the exit side is summarised by a *chain*: the
importance arriving from ``wo``, refracted into region 0 (sampled with the GGX transmission of a
rough top, deterministic for a smooth or absent top) and then propagated through every delta
event below it (smooth interfaces, a smooth conductor, media crossed without collision). Smooth
events keep the horizontal direction, so in region ``r`` the chain travels only along
``d_r = (h_r, -mu_r)`` (down) and its mirror (up); the sums over all delta sequences, ``D_r``
(down, at the top of region r) and ``U_r`` (up, at its bottom), solve a 2R x 2R linear system
exactly: no chain length cap, no Russian roulette on that side. How the walk connects to the
chain is described in :mod:`tm_core.mc.walk`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from tm_core.kernels.fresnel import fresnel_conductor_real, fresnel_dielectric
from tm_core.kernels.ggx import SMOOTH_ALPHA
from tm_core.stack import Component, Stack

__all__ = ["Chain", "Layout", "WalkComponent", "build_chain", "build_layout"]


def _zeros() -> np.ndarray:
    return np.zeros(1)


@dataclass(slots=True)
class WalkComponent:
    """One non-null component of the stack as the walk sees it.

    ``kind``: "iface" (a dielectric interface), "medium", "conductor" or "diffuse" (the
    Lambertian base). Only the fields of its kind are meaningful; the others keep their defaults.
    """

    kind: Literal["iface", "medium", "conductor", "diffuse"]
    #: Indices above and below (a medium has one index: n_below = n_above).
    n_above: float = 1.0
    n_below: float = 1.0
    #: GGX roughness of a surface, and whether it is below ``SMOOTH_ALPHA`` (a delta event).
    alpha: float = 0.0
    smooth: bool = True
    #: Medium: thickness, scattering and extinction coefficients (C,), HG asymmetry, and how the
    #: walk crosses it: "scatter" (free flights), "absorb" (sigma_s = 0: crossed
    #: deterministically, the transmittance as weight) or "vacuum" (sigma_t = 0).
    thickness: float = 0.0
    sigma_s: np.ndarray = field(default_factory=_zeros)
    sigma_t: np.ndarray = field(default_factory=_zeros)
    g: float = 0.0
    mode: Literal["scatter", "absorb", "vacuum"] = "scatter"
    #: Medium: its region, and the optical depths (C,) from the region's top to the medium's top
    #: and from the medium's bottom to the region's bottom.
    region: int = 0
    od_top: np.ndarray = field(default_factory=_zeros)
    od_bot: np.ndarray = field(default_factory=_zeros)
    #: Surface: the region above (-1: the ambient) and below (the number of regions for the base).
    above: int = -1
    below: int = 0
    #: Conductor base: complex index eta + i kappa (C,) relative to the medium above.
    eta: np.ndarray = field(default_factory=lambda: np.ones(1))
    kappa: np.ndarray = field(default_factory=_zeros)
    #: Medium: single-scattering albedo sigma_s / sigma_t (C,); Lambertian base: its albedo (C,).
    albedo: np.ndarray = field(default_factory=_zeros)


@dataclass(slots=True)
class Layout:
    """The walk's view of a stack (see the module docstring)."""

    comps: list[WalkComponent]
    n_channels: int
    n_ambient: float
    #: (R,) index of each region.
    region_n: np.ndarray
    #: (R, C) total optical depth of each region.
    region_od: np.ndarray
    #: Component index of surface r (None: the invisible top), R + 1 entries.
    surfaces: list[int | None]
    #: The top dielectric, None if the stack starts with a medium.
    top: WalkComponent | None

    @property
    def n_regions(self) -> int:
        return len(self.region_n)

    @property
    def rough_top(self) -> bool:
        return self.top is not None and not self.top.smooth


def _component(comp: Component) -> WalkComponent:
    """The walk's view of a non-null stack component."""
    if comp.kind == "interface":
        return WalkComponent("iface", n_above=comp.n_above, n_below=comp.n_below,
                             alpha=comp.alpha, smooth=comp.alpha < SMOOTH_ALPHA)
    if comp.kind == "medium":
        ss = np.asarray(comp.sigma_s, dtype=float)
        st = ss + np.asarray(comp.sigma_a, dtype=float)
        mode: Literal["scatter", "absorb", "vacuum"] = (
            "vacuum" if not np.any(st > 0) else "absorb" if not np.any(ss > 0) else "scatter")
        alb = np.divide(ss, st, out=np.zeros_like(st), where=st > 0)
        return WalkComponent("medium", n_above=comp.n_above, n_below=comp.n_above,
                             thickness=comp.thickness, sigma_s=ss, sigma_t=st, g=comp.g,
                             mode=mode, albedo=alb)
    if comp.kind == "conductor":
        return WalkComponent("conductor", n_above=comp.n_above, alpha=comp.alpha,
                             smooth=comp.alpha < SMOOTH_ALPHA,
                             eta=np.asarray(comp.eta, dtype=float),
                             kappa=np.asarray(comp.kappa, dtype=float))
    return WalkComponent("diffuse", n_above=comp.n_above, smooth=False,
                         albedo=np.asarray(comp.albedo, dtype=float))


def build_layout(stack: Stack) -> Layout:
    """Resolve a stack into non-null components and regions."""
    C = stack.n_channels
    comps = [_component(comp) for comp in stack.components() if not comp.is_null]
    top = comps[0] if comps[0].kind == "iface" else None
    surfaces: list[int | None] = [0 if top is not None else None]
    region_n: list[float] = [comps[0].n_below if top is not None else stack.ambient_ior]
    region_od: list[np.ndarray] = [np.zeros(C)]
    r = 0
    for i, cp in enumerate(comps):
        if cp.kind == "medium":
            cp.region = r
            cp.od_top = region_od[r].copy()
            region_od[r] = region_od[r] + cp.sigma_t * cp.thickness
        elif i == 0 and top is not None:
            cp.above, cp.below = -1, 0
        else:
            cp.above = r
            cp.below = r + 1
            surfaces.append(i)
            if cp.kind == "iface":
                r += 1
                region_n.append(cp.n_below)
                region_od.append(np.zeros(C))
    for cp in comps:
        if cp.kind == "medium":
            cp.od_bot = region_od[cp.region] - cp.od_top - cp.sigma_t * cp.thickness
    return Layout(comps, C, stack.ambient_ior, np.asarray(region_n), np.asarray(region_od),
                  surfaces, top)


@dataclass(slots=True)
class Chain:
    """Chain families per region for a batch of K chains (see the module docstring)."""

    #: (K, R, 2) horizontal part of the downward chain travel direction.
    hvec: np.ndarray
    #: (K, R) its |cos| (1 where the chain does not reach region r).
    mu: np.ndarray
    #: (K, R, C) at the top of region r, travelling down.
    D: np.ndarray
    #: (K, R, C) at the bottom of region r, travelling up.
    U: np.ndarray
    #: (K, R, C) transmittance across region r along the chain direction.
    tau: np.ndarray
    #: (K,) density of the sampled exit direction (rough top), None otherwise.
    pdf: np.ndarray | None

    def away(self, r: int, rows: np.ndarray, up: bool) -> np.ndarray:
        """(m, 3) travel directions from a vertex in region r into the chains ``rows`` (m,): up,
        against the down family ``D`` (``up``), or down, against the up family ``U``."""
        hv = self.hvec[rows, r]
        mu = self.mu[rows, r]
        return np.concatenate([-hv, (mu if up else -mu)[:, None]], axis=1)


def build_chain(lay: Layout, h0: np.ndarray, d_init: np.ndarray, pdf: np.ndarray | None) -> Chain:
    """Solve the delta-event sums for chains entering region 0 with horizontal travel ``h0``.

    Parameters
    ----------
    lay : Layout
    h0 : (K, 2) horizontal component of the chain's travel direction in region 0
    d_init : (K, C) chain weight entering region 0 (0 for failed samples)
    pdf : (K,) or None, density of the sampled region-0 direction (rough top)
    """
    R, C = lay.n_regions, lay.n_channels
    n_r = lay.region_n
    s0 = np.sqrt(np.sum(h0 * h0, axis=-1))
    s = s0[:, None] * n_r[0] / n_r[None, :]  # (K, R) sin of the chain direction per region
    # the chain reaches region r if it refracts into every region down to r (no TIR; a margin of
    # 1e-12 keeps mu away from 0)
    reach = np.logical_and.accumulate(s < 1.0 - 1e-12, axis=1)
    mu = np.where(reach, np.sqrt(np.maximum(1.0 - s * s, 0.0)), 1.0)
    hvec = h0[:, None, :] * (n_r[0] / n_r)[None, :, None]
    tau = np.where(reach[..., None], np.exp(-lay.region_od[None] / mu[..., None]), 0.0)
    # unknowns: D_r at index r, U_r at index R + r; x = b + A x
    A = np.zeros((len(h0), C, 2 * R, 2 * R))
    b = np.zeros((len(h0), C, 2 * R))
    b[:, :, 0] = np.where(reach[:, :1], d_init, 0.0)
    top = lay.top
    if top is not None and top.smooth:
        f_top = fresnel_dielectric(mu[:, 0], lay.n_ambient / n_r[0])
        A[:, :, 0, R] = f_top[:, None] * tau[:, 0]
    for k in range(1, R):
        idx = lay.surfaces[k]
        assert idx is not None  # only the top surface may be invisible
        if not lay.comps[idx].smooth:
            continue
        ok = reach[:, k]
        f = fresnel_dielectric(mu[:, k - 1], n_r[k] / n_r[k - 1])
        t_dn = np.where(ok, (1 - f) * (n_r[k - 1] / n_r[k]) ** 2 * mu[:, k - 1] / mu[:, k], 0.0)
        t_up = np.where(ok, (1 - f) * (n_r[k] / n_r[k - 1]) ** 2 * mu[:, k] / mu[:, k - 1], 0.0)
        fr = np.where(ok, f, 0.0)
        A[:, :, k, k - 1] = t_dn[:, None] * tau[:, k - 1]
        A[:, :, k, R + k] = fr[:, None] * tau[:, k]
        A[:, :, R + k - 1, k - 1] = f[:, None] * tau[:, k - 1]
        A[:, :, R + k - 1, R + k] = t_up[:, None] * tau[:, k]
    base = lay.comps[-1]
    if base.kind == "conductor" and base.smooth:
        fb = fresnel_conductor_real(mu[:, R - 1][:, None], base.eta, base.kappa)
        A[:, :, 2 * R - 1, R - 1] = np.where(reach[:, R - 1:R], fb, 0.0) * tau[:, R - 1]
    M = np.eye(2 * R) - A
    x = np.linalg.solve(M, b[..., None])[..., 0]  # (K, C, 2R)
    x = np.where(np.isfinite(x), np.maximum(x, 0.0), 0.0)
    D = np.moveaxis(x[..., :R], 1, 2)
    U = np.moveaxis(x[..., R:], 1, 2)
    return Chain(hvec, mu, D, U, tau, pdf)
