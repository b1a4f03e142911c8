"""tmx's lobes fitted to the angular solution (``Features(fit=True)``; ``docs/tmx.md`` § Lobes
fitted to the angular solution).

The light that leaves the top surface is split as without the option: lobe 0 is the top
surface's own reflection (the exact top lobe of a rough interface or conductor, with the
ordinate energy of component 0); everything that went below it (for a stack that starts with a
medium: everything) is a mixture of GGX lobes of a fixed basis, :data:`CENTRES` x
:data:`ALPHAS` (centres between the mirror direction and the normal, and the retro direction:
``tm_core.lobes.Lobes.centre``), whose shares are fitted to the angular solution
(:func:`tm_core.models.angular.solve` at ``FIT_ORDERS`` orders and ``FIT_N_MU`` ordinates) at
the incident angles :data:`FIT_THETA_DEG`: non-negative least squares on f cos(theta_o) over a
product quadrature of the hemisphere, per channel. The shares are interpolated linearly in the
incident angle and multiply the ordinate energy of what went below the top at the asked cosine,
so the albedo is the same as without the option. With a smooth or absent top the purely
specular paths (not in the angular f) keep their energy in a narrow mirror lobe.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from tm_core.cache import bounded_cache
from tm_core.kernels.ggx import ALPHA_MIN, SMOOTH_ALPHA
from tm_core.lobes import Flux, Lobes, TopLobe
from tm_core.stack import Stack

__all__ = ["ALPHAS", "CENTRES", "FIT_N_MU", "FIT_ORDERS", "FIT_THETA_DEG", "FitNodes",
           "fit_nodes", "fitted_lobes"]

#: Incident angles (degrees) of the fits; other angles interpolate linearly in the angle.
FIT_THETA_DEG = np.array([0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 87.0])
#: Centres of the basis lobes (``Lobes.centre``): 1 mirror ... 0 the normal, -1 retro.
CENTRES = (1.0, 0.8, 0.6, 0.4, 0.2, 0.0, -1.0)
#: Roughnesses of the basis lobes.
ALPHAS = (0.04, 0.08, 0.13, 0.2, 0.3, 0.45, 0.65, 1.0)
#: Resolution of the angular solution the lobes are fitted to (docs/tmx.md: the fit's in-plane
#: error against the default resolution's solution moved by < 0.002 between 16 / 16 and 40 / 64).
FIT_ORDERS = 16
FIT_N_MU = 16
#: Roughness of the lobe that carries the purely specular paths under a smooth or absent top.
DELTA_ALPHA = 1e-3
#: Quadrature of the fit: Gauss-Legendre cosines and azimuths on [0, pi] (f is even in phi).
N_COS, N_PHI = 16, 13


class FitNodes(NamedTuple):
    """The fit of one stack: shares (M, B, C) of the kept basis lobes at ``FIT_THETA_DEG`` (per
    channel, summing to 1 where anything went below the top), their centres and roughnesses
    (B,), and the kept top lobe's description (its component index, or -1 for none)."""

    share: np.ndarray
    centre: np.ndarray
    alpha: np.ndarray
    c0: int
    top: TopLobe | None
    top_alpha: float


def _hemisphere() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cosines, azimuths (from the retro side) and weights of the fit's quadrature."""
    x, w = np.polynomial.legendre.leggauss(N_COS)
    mu, w_mu = 0.5 * (x + 1.0), 0.5 * w
    phi = np.linspace(0.0, np.pi, N_PHI)
    w_phi = np.full(N_PHI, np.pi / (N_PHI - 1))
    w_phi[[0, -1]] *= 0.5
    m, p = np.meshgrid(mu, phi, indexing="ij")
    s = np.sqrt(1.0 - m * m)
    wo = np.stack([s * np.cos(p), s * np.sin(p), m], axis=-1).reshape(-1, 3)
    return wo, m.ravel(), (2.0 * np.outer(w_mu, w_phi)).ravel()


def _basis() -> tuple[np.ndarray, np.ndarray]:
    """The basis lobes' centres and roughnesses (B,), plus the narrow mirror lobe last."""
    centre = np.array([k for k in CENTRES for _ in ALPHAS] + [1.0])
    alpha = np.array([a for _ in CENTRES for a in ALPHAS] + [DELTA_ALPHA])
    return centre, alpha


def _columns(mu_i: float, wo: np.ndarray, centre: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """f cos(theta_o) (n, B) of each basis lobe with unit energy, for wi in the x-z plane: one
    mixture of one lobe per roughness (a batch) for each distinct centre."""
    from tm_core import bsdf

    wi = np.array([np.sqrt(max(1.0 - mu_i * mu_i, 0.0)), 0.0, mu_i])
    out = np.zeros((wo.shape[0], centre.size))
    flux: tuple[Flux, ...] = ("forward",)
    for k in np.unique(centre):
        sel = np.flatnonzero(centre == k)
        one = Lobes(np.full(sel.size, mu_i), np.ones((sel.size, 1, 1)), alpha[sel, None],
                    np.array([k < 0]), flux, np.zeros(1, dtype=int), centre=np.array([k]))
        out[:, sel] = bsdf.evaluate(one, wi, wo[:, None, :])[..., 0]
    return out * wo[:, 2:3]


@bounded_cache(maxsize=64)
def fit_nodes(stack: Stack) -> FitNodes:
    """The shares of the basis lobes at ``FIT_THETA_DEG`` (cached per stack)."""
    from tm_core import bsdf
    from tm_core.models import angular
    from tm_core.models.common import top_lobe

    comps = stack.components()
    n_ch = stack.n_channels
    c0 = next(k for k, c in enumerate(comps) if not c.is_null)
    kept = comps[c0].kind != "medium"
    top = top_lobe(comps, c0, n_ch) if kept else None
    rough_top = top is not None and top.alpha >= SMOOTH_ALPHA
    top_alpha = max(comps[c0].alpha, ALPHA_MIN) if kept else 0.0
    from tm_core.models import ordinates
    from tm_core.models.tmx import top_albedos

    sol = angular.solve(stack, orders=FIT_ORDERS, n_mu=FIT_N_MU)
    mu_nodes = np.cos(np.radians(FIT_THETA_DEG))
    R = ordinates.partial_reflectances(stack, mu_nodes, top=top_albedos(stack, mu_nodes, "ss"))
    below_nodes = R[:, -1] - (R[:, c0] if kept else 0.0)  # (M, C)
    delta = _specular_below(stack, c0, kept, mu_nodes) if not rough_top else 0 * below_nodes
    wo, _, weight = _hemisphere()
    # imported here: scipy.optimize takes ~0.4 s to import, which every process that loads tmx
    # (the default model) paid while this option is off by default
    from scipy.optimize import nnls

    centre, alpha = _basis()
    share = np.zeros((FIT_THETA_DEG.size, centre.size, n_ch))
    sqrt_w = np.sqrt(weight)
    for m, theta in enumerate(FIT_THETA_DEG):
        mu_i = float(np.cos(np.radians(theta)))
        wi = np.array([np.sqrt(1.0 - mu_i * mu_i), 0.0, mu_i])
        target = sol.f(wi, wo) * wo[:, 2:3]  # (n, C)
        if rough_top:
            one = Lobes(np.array(mu_i), np.ones((1, n_ch)), np.array([top_alpha]),
                        np.array([False]), ("primary",), np.array([c0]), top=top)
            target = target - bsdf.evaluate(one, wi, wo) * wo[:, 2:3]
        cols = _columns(mu_i, wo, centre, alpha)
        below = below_nodes[m]
        for c in range(n_ch):
            x, _ = nnls(cols[:, :-1] * sqrt_w[:, None], np.maximum(target[:, c], 0.0) * sqrt_w)
            total = float(x.sum())
            # the purely specular paths (not in f) go to the narrow mirror lobe
            spec = min(float(delta[m, c]) / float(below[c]), 1.0) if below[c] > 0 else 0.0
            if total > 0:
                share[m, :-1, c] = (1.0 - spec) * x / total
                share[m, -1, c] = spec
            else:
                share[m, -1, c] = 1.0
    keep = np.flatnonzero(np.any(share > 0, axis=(0, 2)))
    return FitNodes(share[:, keep], centre[keep], alpha[keep], c0 if kept else -1, top, top_alpha)


def _specular_below(stack: Stack, c0: int, kept: bool, mu: np.ndarray) -> np.ndarray:
    """(M, C) albedo of the purely specular paths that went below the top (a smooth or absent
    top), by the angular solution's scalar adding of the delta coefficients."""
    from tm_core.models.angular.solver import delta_reflectance

    comps = tuple(c for c in stack.components() if not c.is_null)
    n_ch = stack.n_channels
    s = stack.ambient_ior * np.sqrt(np.maximum(1.0 - mu * mu, 0.0))
    spec = delta_reflectance(comps, s, n_ch)
    if kept:
        spec = spec - delta_reflectance(comps[:1], s, n_ch)
    return np.maximum(spec, 0.0).T


def fitted_lobes(stack: Stack, mu_in: np.ndarray, R: np.ndarray) -> Lobes:
    """The fitted mixture at cosines ``mu_in`` (...) from the ordinate partial reflectances ``R``
    (N, K, C) at ``mu_in.ravel()``: lobe 0 the kept top lobe (energy ``R[:, c0]``), then the
    basis lobes with the shares interpolated in the angle times the energy below the top."""
    fit = fit_nodes(stack)
    mu0 = mu_in.reshape(-1)
    theta = np.degrees(np.arccos(np.clip(mu0, 0.0, 1.0)))
    nodes = FIT_THETA_DEG
    k1 = np.clip(np.searchsorted(nodes, theta), 1, nodes.size - 1)
    t = np.clip((theta - nodes[k1 - 1]) / (nodes[k1] - nodes[k1 - 1]), 0.0, 1.0)
    share = fit.share[k1 - 1] * (1.0 - t)[:, None, None] + fit.share[k1] * t[:, None, None]
    total = R[:, -1]  # (N, C)
    n_b = fit.centre.size
    fluxes: tuple[Flux, ...] = tuple("backward" if k < 0 else "forward" for k in fit.centre)
    if fit.c0 >= 0:
        e0 = np.maximum(R[:, fit.c0], 0.0)
        below = np.maximum(total - e0, 0.0)
        energy = np.concatenate([e0[:, None], share * below[:, None]], axis=1)
        alpha = np.concatenate([np.full((mu0.size, 1), fit.top_alpha),
                                np.broadcast_to(fit.alpha, (mu0.size, n_b))], axis=1)
        centre = np.concatenate([[1.0], fit.centre])
        fluxes = ("primary", *fluxes)
        component = np.array([fit.c0] + [fit.c0 + 1] * n_b)
    else:
        energy = share * np.maximum(total, 0.0)[:, None]
        alpha = np.broadcast_to(fit.alpha, (mu0.size, n_b))
        centre = fit.centre
        component = np.zeros(n_b, dtype=int)
    batch = mu_in.shape
    return Lobes(
        cos_theta_i=mu_in,
        energy=energy.reshape(*batch, *energy.shape[1:]),
        alpha=np.ascontiguousarray(alpha).reshape(*batch, alpha.shape[1]),
        retro=centre < 0,
        flux=fluxes,
        component=np.minimum(component, len(stack.components()) - 1),
        normalized=True,
        top=fit.top,
        centre=centre,
    )
