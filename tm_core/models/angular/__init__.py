"""The whole angular BSDF of a layered stack from a discrete-ordinate solution, order by order in
azimuthal Fourier modes (the layered framework of Jakob, d'Eon, Jakob and Marschner 2014,
"A comprehensive framework for rendering layered materials", with the microfacet and phase
function conventions of the Monte Carlo reference ``tm_core.mc``).

>>> from tm_core.stack import Conductor, Dielectric, Stack
>>> bsdf = solve(Stack((Dielectric(1.5, 0.3), Conductor(0.2, 3.0, 0.2))), orders=8, n_mu=8)
>>> f = bsdf.f(np.array([0.0, 0.0, 1.0]), np.array([0.3, 0.0, 0.95]))
>>> f.shape, bool(f[0] > 0)
((1,), True)

Method (``docs/angular.md``):

* ordinates on a grid of the Snell invariant s = n sin(theta) shared by every region
  (:mod:`~tm_core.models.angular.grid`), so that smooth interfaces are diagonal;
* every component as four flux matrices per Fourier order m = 0..M-1 and channel, with their
  delta (direction-keeping) parts tracked separately
  (:mod:`~tm_core.models.angular.components`);
* composition by the adding method, order by order, and the tables of f on the ambient
  ordinates (:mod:`~tm_core.models.angular.solver`);
* evaluation: the top surface's own reflection at the true directions (exact, so a sharp coat
  is not smeared; with media on top, the first rough surface under them, attenuated by their
  unscattered transmission), plus the light that went below it, interpolated (cubic) in the
  cosines of both directions between the ambient ordinates and summed as a cosine series in the
  azimuth.

``f`` is the non-delta part of the BSDF, as ``tm_core.mc.brdf`` estimates it: a smooth top's
mirror reflection and every purely specular path are not in it; ``albedo`` includes them.
"""

from __future__ import annotations

from collections.abc import Callable
from contextvars import ContextVar
from dataclasses import dataclass

import numpy as np

from tm_core.cache import bounded_cache
from tm_core.kernels.fresnel import fresnel_conductor
from tm_core.kernels.ggx import GRAZING_COS, SMOOTH_ALPHA
from tm_core.mc import kernels as mck
from tm_core.models.angular.components import Quadrature, microfacet_albedo
from tm_core.models.angular.grid import make_grid
from tm_core.models.angular.solver import System, build, delta_reflectance
from tm_core.stack import Stack

__all__ = [
    "DEFAULT_N_MU",
    "DEFAULT_ORDERS",
    "AngularBSDF",
    "clear_cache",
    "quadrature_for",
    "setup_seconds",
    "solve",
]

#: Default number of azimuthal Fourier orders (m = 0 .. ORDERS - 1).
DEFAULT_ORDERS = 40
#: Default number of ordinates on the first segment of the Snell invariant (the directions that
#: reach the ambient; the other segments get a quarter, at least 8: ``grid.segment_counts``).
DEFAULT_N_MU = 64
#: Directions evaluated per block (bounded temporaries of (block, M, C)).
BLOCK = 4096


def quadrature_for(orders: int, n_mu: int) -> Quadrature:
    """The component quadratures used with ``orders`` Fourier orders and ``n_mu`` ordinates on
    the first segment: visible-normal azimuths (``orders + 8``, at least 16, on a half circle)
    and heights (``n_mu``, at least 24) for the albedos; 2 cosines per output bin and
    ``2 orders`` (at least 64) azimuth intervals on [0, pi] for the projections."""
    n_az = max(16, orders + 8)
    return Quadrature(n_az=n_az, n_h=max(24, n_mu), n_sub=2, n_phi=max(64, 2 * orders))


def _interp_weights(x: np.ndarray, nodes_desc: np.ndarray):
    """Linear interpolation of values at the descending nodes at ``x``: (k0, k1, t), the value
    (1 - t) v[k0] + t v[k1], clamped at both ends."""
    asc = nodes_desc[::-1]
    n = asc.size
    if n == 1:
        z = np.zeros(x.shape, dtype=int)
        return z, z, np.zeros(x.shape)
    j = np.clip(np.searchsorted(asc, x), 1, n - 1)
    t = np.clip((x - asc[j - 1]) / (asc[j] - asc[j - 1]), 0.0, 1.0)
    return n - j, n - 1 - j, t


def _cubic_weights(x: np.ndarray, nodes_desc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Lagrange interpolation of values at the descending nodes at ``x`` (N,): indices
    and weights (N, 4) of the four nodes around each point (fewer distinct ones at the ends,
    where x is clamped to the node range)."""
    asc = nodes_desc[::-1]
    n = asc.size
    if n < 4:
        k0, k1, t = _interp_weights(x, nodes_desc)
        return np.stack([k0, k1], axis=-1), np.stack([1 - t, t], axis=-1)
    xc = np.clip(x, asc[0], asc[-1])
    j = np.clip(np.searchsorted(asc, xc) - 2, 0, n - 4)
    idx = j[:, None] + np.arange(4)[None, :]
    xs = asc[idx]
    w = np.ones((x.size, 4))
    for k in range(4):
        for m in range(4):
            if m != k:
                w[:, k] *= (xc - xs[:, m]) / (xs[:, k] - xs[:, m])
    return n - 1 - idx, w


@dataclass(frozen=True, eq=False)
class AngularBSDF:
    """The angular solution of one stack at one resolution (made by :func:`solve`).

    ``orders``: Fourier orders M; ``n_mu``: ordinates on the first segment of the Snell
    invariant (``grid.segment_counts``); ``quadrature``: the component quadratures;
    ``system``: the tables (:class:`~tm_core.models.angular.solver.System`).
    """

    stack: Stack
    orders: int
    n_mu: int
    quadrature: Quadrature
    system: System

    def f(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """BSDF value f(wi, wo) (no cosine), (..., C), of the non-delta part.

        ``wi``, ``wo``: (..., 3) directions pointing away from the surface (broadcast, normalised
        here); 0 where either is at or below the horizon (cosine <= GRAZING_COS).
        """
        wi, wo = np.broadcast_arrays(np.asarray(wi, dtype=float), np.asarray(wo, dtype=float))
        if wi.shape[-1:] != (3,):
            raise ValueError(f"wi, wo: expected shape (..., 3), got {wi.shape}")
        shape = wi.shape[:-1]
        a = wi.reshape(-1, 3)
        b = wo.reshape(-1, 3)
        a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-300)
        b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-300)
        out = np.zeros((a.shape[0], self.system.n_channels))
        for lo in range(0, a.shape[0], BLOCK):
            sl = slice(lo, lo + BLOCK)
            out[sl] = self._f_block(a[sl], b[sl])
        return out.reshape(shape + (self.system.n_channels,))

    def _f_block(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        sy = self.system
        valid = (wi[:, 2] > GRAZING_COS) & (wo[:, 2] > GRAZING_COS)
        out = np.zeros((wi.shape[0], sy.n_channels))
        ex = sy.exact
        if ex is not None:
            if ex.kind == "interface":
                f_ex = mck.dielectric_eval(wi, wo, ex.n_above, ex.n_below, ex.alpha)[0][:, None]
            elif ex.kind == "conductor":
                f_ex = mck.conductor_eval(wi, wo, ex.eta, ex.kappa, ex.alpha)[0]
            else:
                f_ex = np.broadcast_to(ex.albedo[None, :] / np.pi, out.shape)
            if np.any(sy.exact_tau > 0):
                with np.errstate(divide="ignore"):
                    path = 1.0 / wi[:, 2:3] + 1.0 / wo[:, 2:3]
                f_ex = f_ex * np.exp(-sy.exact_tau[None, :] * np.maximum(path, 0.0))
            out += f_ex
        if sy.has_table:
            ko, wgt_o = _cubic_weights(wo[:, 2], sy.mu_e)
            ki, wgt_i = _cubic_weights(wi[:, 2], sy.mu_e)
            tab = np.zeros((wi.shape[0],) + sy.P.shape[2:])  # (N, M, C)
            for a in range(ko.shape[1]):
                for b in range(ki.shape[1]):
                    tab += (wgt_o[:, a] * wgt_i[:, b])[:, None, None] * sy.P[ko[:, a], ki[:, b]]
            dphi = (np.arctan2(wo[:, 1], wo[:, 0]) - np.arctan2(wi[:, 1], wi[:, 0]) - np.pi)
            m = np.arange(self.orders)
            c = np.cos(dphi[:, None] * m[None, :]) / np.pi
            c[:, 0] *= 0.5
            out += np.maximum(np.einsum("nm,nmc->nc", c, tab), 0.0)
        return np.where(valid[:, None], out, 0.0)

    def albedo(self, cos_theta_i: np.ndarray | float) -> np.ndarray:
        """Directional albedo (..., C): everything that leaves the top (delta parts included),
        for incident cosines in (0, 1]."""
        mu = np.asarray(cos_theta_i, dtype=float)
        if not np.all(np.isfinite(mu)) or np.any((mu <= 0) | (mu > 1)):
            raise ValueError("cos_theta_i: must be finite and in (0, 1]")
        sy = self.system
        flat = mu.reshape(-1)
        k0, k1, t = _interp_weights(flat, sy.mu_e)
        below = (1 - t)[None] * sy.albedo_e[:, k0] + t[None] * sy.albedo_e[:, k1]  # (C, N)
        top = sy.top
        if not sy.below and top is not None:  # a bare base
            if top.kind == "diffuse":
                res = np.broadcast_to(top.albedo[:, None], below.shape)
            elif top.alpha >= SMOOTH_ALPHA:
                res = microfacet_albedo(top, flat, sy.n_channels, self.quadrature)
            else:
                res = fresnel_conductor(flat[None], top.eta[:, None], top.kappa[:, None])
        elif sy.top_rough and top is not None:
            res = microfacet_albedo(top, flat, sy.n_channels, self.quadrature) + below
        else:
            s = sy.n_ambient * np.sqrt(np.maximum(1.0 - flat * flat, 0.0))
            comps = ((top,) if top is not None else ()) + sy.below
            spec = delta_reflectance(comps, s, sy.n_channels)
            res = spec + (1.0 - spec) * below
        return np.moveaxis(res, 0, -1).reshape(mu.shape + (sy.n_channels,))


#: The progress callback of the :func:`solve` call in progress in this context (not a cache key).
_PROGRESS: ContextVar[Callable[[float], None] | None] = ContextVar("angular_progress",
                                                                  default=None)


@bounded_cache(maxsize=32)
def _solve(stack: Stack, orders: int, n_mu: int) -> AngularBSDF:
    quad = quadrature_for(orders, n_mu)
    system = build(stack, orders, n_mu, quad, progress=_PROGRESS.get())
    return AngularBSDF(stack, orders, n_mu, quad, system)


def solve(stack: Stack, *, orders: int | None = None, n_mu: int | None = None,
          progress: Callable[[float], None] | None = None) -> AngularBSDF:
    """The angular solution of ``stack`` (cached per stack and resolution, under tm_core's byte
    budget: :func:`tm_core.set_cache_budget`).

    Parameters
    ----------
    stack : Stack
        Dielectrics and media over a conductor or Lambertian base.
    orders : int, optional
        Azimuthal Fourier orders M (m = 0 .. M - 1), default ``DEFAULT_ORDERS``.
    n_mu : int, optional
        Ordinates on the first segment of the Snell invariant (a quarter, at least 8, on the
        others), default ``DEFAULT_N_MU``.
    progress : callable, optional
        Receives the fraction (0 to 1) of the set-up done, after each component, when the
        solution is not cached (a progress bar; an exception raised from it stops the set-up).
    """
    m = DEFAULT_ORDERS if orders is None else int(orders)
    n = DEFAULT_N_MU if n_mu is None else int(n_mu)
    if m < 1:
        raise ValueError(f"orders: must be >= 1, got {orders!r}")
    if n < 2:
        raise ValueError(f"n_mu: must be >= 2, got {n_mu!r}")
    token = _PROGRESS.set(progress)
    try:
        return _solve(stack, m, n)
    finally:
        _PROGRESS.reset(token)


def setup_seconds(stack: Stack, *, orders: int | None = None, n_mu: int | None = None) -> float:
    """A conservative estimate of the CPU seconds (one core) of :func:`solve`'s set-up for a new
    ``stack``, from the ordinates each component works on (``docs/angular.md`` § Cost).

    With ``N`` the ordinates of a component's region (the larger of the two for an interface)
    and ``M`` the orders: a rough interface ``1.3 (N / 80)^1.6``, a rough conductor
    ``0.7 (N / 64)^1.8``, a scattering medium ``0.22 c (N / 64)^3 (1 + log2(1 + tau) / 10)``
    (``c`` its distinct channels, ``tau`` its largest optical depth), each component's adding
    ``0.02 (N / 64)^3``, all times ``M / 40``; smooth surfaces and a Lambertian base cost
    nothing. Calibrated on the blocks' CPU times at ``N`` = 64 ... 320 (2-core machine, one
    BLAS thread; the law is above every measured stack, by up to 1.5x).
    """
    m = DEFAULT_ORDERS if orders is None else int(orders)
    n = DEFAULT_N_MU if n_mu is None else int(n_mu)
    comps = [c for c in stack.components() if not c.is_null]
    idx = {stack.ambient_ior} | {c.n_below for c in comps if c.kind == "interface"}
    g = make_grid(tuple(sorted(idx)), n)
    seconds = 0.0
    for c in comps:
        size = float(max(g.count(c.n_above), g.count(c.n_below)))
        if c.kind == "medium":
            ss = np.asarray(c.sigma_s, dtype=float)
            if np.any(ss > 0):
                st = ss + np.asarray(c.sigma_a, dtype=float)
                channels = len({(a, b) for a, b in zip(ss.tolist(), st.tolist(), strict=True)})
                tau = float(np.max(st)) * c.thickness
                seconds += 0.22 * channels * (size / 64) ** 3 * (1 + np.log2(1 + tau) / 10)
        elif c.kind != "diffuse" and c.alpha >= SMOOTH_ALPHA:
            seconds += (0.7 * (size / 64) ** 1.8 if c.kind == "conductor"
                        else 1.3 * (size / 80) ** 1.6)
        seconds += 0.02 * (size / 64) ** 3
    return seconds * m / 40


def clear_cache() -> None:
    """Forget every cached solution (for benchmarks of the set-up cost)."""
    _solve.cache_clear()
