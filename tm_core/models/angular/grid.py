"""The ordinates of the angular solution, their bins, and the visible-normal quadrature.

Ordinates
---------
One set of ordinates is shared by every region of a stack: nodes of the Snell invariant
``s = n sin(theta)``, which a smooth interface conserves. A region of index ``n`` uses the nodes
with ``s < n``. The nodes are Gauss-Legendre in the region cosine on each segment
``[b_(j-1), b_j]`` of ``s`` between consecutive distinct indices of the stack (``b_0 = 0``), in
the region of index ``b_j``, so that each segment is resolved where it is most grazing
(:func:`segment_counts` per segment). Node ``k`` carries the weight ``W_k`` of the measure
``s ds = n^2 mu dmu`` (the etendue per radian of azimuth, the same in every region), and a bin
``[e_k, e_(k+1))`` of ``s`` with exactly that measure.

Fourier projection
------------------
Scattering is represented per azimuthal Fourier order ``m``: a component that sends a unit flux
arriving at node ``i`` (travel azimuth 0) into travel directions with flux density ``K(phi)`` per
radian of azimuth and per bin ``o`` has the matrix entry ``M_m[o, i] = integral of K(phi)
cos(m phi)`` (:mod:`tm_core.models.angular.components` builds them). Order 0 is the flux: the
column sums of ``M_0`` are the component's directional albedos.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tm_core.cache import bounded_cache
from tm_core.kernels.numerics import gauss_legendre
from tm_core.models import ordinates

__all__ = ["Grid", "make_grid", "segment_counts", "vndf_quadrature"]


@dataclass(frozen=True, eq=False)
class Grid(ordinates.Grid):
    """Ordinates shared by the regions of a stack (see the module docstring): the ordinates'
    grid (``breaks``, ``s``, ``edges``, ``count``, ``mu``) with the nodes' weights.

    ``weight`` (N,) the nodes' weights in ``s ds``.
    """

    weight: np.ndarray

    def bins(self, n: float, s: np.ndarray) -> np.ndarray:
        """Bin index (< count(n)) of each invariant ``s`` in a region of index ``n``."""
        m = self.count(n)
        return np.minimum(np.searchsorted(self.edges[1:m], s, side="right"), m - 1)


def segment_counts(n_mu: int, n_segments: int) -> tuple[int, ...]:
    """Ordinates per segment: ``n_mu`` on the first one (the directions that reach the ambient
    when it has the smallest index), a quarter as many (at least 8) on the others, which hold
    light that only scattering brings out."""
    return (n_mu,) + (max(8, n_mu // 4),) * (n_segments - 1)


@bounded_cache(maxsize=32)
def make_grid(breaks: tuple[float, ...], n_mu: int) -> Grid:
    """Ordinates for the sorted distinct indices ``breaks``: :func:`segment_counts` of them per
    segment."""
    s_all, w_all, e_all = [], [], [np.zeros(1)]
    lo = 0.0
    for b, count in zip(breaks, segment_counts(n_mu, len(breaks)), strict=True):
        x, w = gauss_legendre(count)
        mu_hi = np.sqrt(max(1.0 - (lo / b) ** 2, 0.0))
        mu = 0.5 * mu_hi * (x + 1.0)[::-1]  # descending mu = ascending s
        wm = 0.5 * mu_hi * w[::-1]
        s_all.append(b * np.sqrt(1.0 - mu * mu))
        measure = b * b * wm * mu
        w_all.append(measure)
        edges = np.sqrt(lo * lo + 2.0 * np.cumsum(measure))
        edges[-1] = b
        e_all.append(edges)
        lo = b
    return Grid(breaks, np.concatenate(s_all), np.concatenate(e_all), np.concatenate(w_all))


@bounded_cache(maxsize=16)
def vndf_quadrature(n_az: int, n_h: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A deterministic quadrature of the VNDF sampler's uniforms: (u1, u2, weight), flat.

    u1 (the azimuth of the visible normal) by the midpoint rule on [0, 1/2) with ``n_az`` nodes
    (an incidence in the x-z plane makes the azimuths phi and -phi mirror images, and every
    Fourier order is even in phi); u2 = 1 - (1 - v)^2 with ``n_h`` midpoint nodes in v, crowded
    towards u2 = 1, the rim of the visible cap, where the grazing microfacets are. The weights
    sum to 1.
    """
    u1 = (np.arange(n_az) + 0.5) / (2 * n_az)
    v = (np.arange(n_h) + 0.5) / n_h
    u2 = 1.0 - (1.0 - v) ** 2
    w2 = 2.0 * (1.0 - v) / n_h
    a, b = np.meshgrid(u1, u2, indexing="ij")
    w = np.broadcast_to(w2 / n_az, a.shape)
    return a.ravel(), b.ravel(), w.ravel().copy()
