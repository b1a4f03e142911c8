"""A network's albedo under MaterialX's environment lighting (FIS), as its GLSL computes it.

MaterialX renders image-based light by a different code path from its direct lights
(``CLOSURE_TYPE_INDIRECT`` in pbrlib's GLSL). For the nodes the exporter writes, with a uniform
white environment and in the limit of many samples, that path gives at view cosine mu:

* ``generalized_schlick_bsdf`` and ``dielectric_bsdf``: response = weight x comp(mu, F(mu)) x
  the FIS integral of F(V.H) G2 / G1(V) over the VNDF (``mx_environment_radiance``), where the
  direct path has comp(mu, F(V.H)) inside the integral; the compensation
  comp = 1 + F (1 - Ess) / Ess takes the Fresnel factor at N.V here. Throughput 1 - weight x
  (MaterialX's split-sum albedo x comp), with F at N.V too;
* ``layer``, ``add`` and the view scales' ``multiply`` combine responses and throughputs as under
  a direct light (``usd_export.network.combine``).

So a lobe's environment albedo is, with the moments m0..m4 of ``network.schlick_moments`` and
k = (1 - Ess) / Ess, E_env = w (c0 m0 + c90 m1) (1 + k F(mu)) against the direct light's
E = w (c0 m0 + c90 m1 + k (c0^2 m2 + 2 c0 c90 m3 + c90^2 m4)): equal for a flat Fresnel curve
(c0 = c90), apart otherwise, by more for rough lobes (large k). The integral is taken on the
nodes of ``network.vndf_quadrature`` (which are FIS's integrand's); MaterialX's 1024 spherical
Fibonacci samples approach it (docs/export.md section 10 measures the two paths with the
compiled GLSL). Oren-Nayar leaves are not modelled (the exporter does not write them).
"""

from __future__ import annotations

import numpy as np

from tm_core.kernels.fresnel import fresnel_dielectric
from usd_export.network import (
    EPS,
    DielectricBsdf,
    GSLobe,
    Leaf,
    Network,
    combine,
    compensation,
    ess_split,
    ior_to_f0,
    schlick,
    vndf_quadrature,
)

__all__ = ["environment_albedo", "leaf_environment"]


def leaf_environment(leaf: Leaf, mu: np.ndarray, n_phi: int = 16, n_t: int = 16
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Response (M, C) and throughput (M, C or 1) of one leaf under the white environment, at
    view cosines ``mu`` (M,)."""
    if isinstance(leaf, GSLobe):
        a = np.clip(np.broadcast_to(np.asarray(leaf.alpha_at(mu), dtype=float), mu.shape),
                    EPS, 1.0)
        c0 = np.maximum(np.asarray(leaf.color0, dtype=float), 0.0)
        c90 = np.maximum(np.asarray(leaf.color90, dtype=float), 0.0)
        x, w, _ = vndf_quadrature(mu, a, n_phi, n_t)   # a retro lobe: the same integral
        fg = np.einsum("mq,mqc->mc", w, schlick(x, c0, c90, np.asarray(leaf.exponent)))
        comp = compensation(mu, a, schlick(mu, c0, c90, np.asarray(leaf.exponent)))
        ea, eb = ess_split(mu, a)
        dir_albedo = (c0 * ea[:, None] + c90 * eb[:, None]) * comp
        return (leaf.weight * fg * comp,
                1.0 - leaf.weight * dir_albedo.mean(axis=-1, keepdims=True))
    if isinstance(leaf, DielectricBsdf):
        a = float(np.clip(leaf.alpha, EPS, 1.0))
        x, w, _ = vndf_quadrature(mu, a, n_phi, n_t)
        fg = (w * fresnel_dielectric(x, np.asarray(leaf.ior))).sum(-1)[:, None]
        comp = compensation(mu, a, fresnel_dielectric(mu, np.asarray(leaf.ior))[:, None])
        ea, eb = ess_split(mu, a)
        dir_albedo = (ior_to_f0(leaf.ior) * ea + eb)[:, None] * comp
        return leaf.weight * fg * comp, 1.0 - leaf.weight * dir_albedo
    raise ValueError(f"environment_albedo: a {type(leaf).__name__} leaf is not modelled")


def environment_albedo(net: Network, cos_theta: np.ndarray, n_phi: int = 16, n_t: int = 16
                       ) -> np.ndarray:
    """Albedo (..., C) of ``net`` under a uniform white environment, MaterialX's FIS path in the
    limit of many samples (module docstring), at view cosines ``cos_theta`` (...)."""
    mu = np.clip(np.asarray(cos_theta, dtype=float), EPS, 1.0)
    flat = mu.reshape(-1)
    resp, _ = combine(net.root, lambda leaf: leaf_environment(leaf, flat, n_phi, n_t), flat)
    return resp.reshape(mu.shape + (resp.shape[-1],))
