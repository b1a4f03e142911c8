"""A network whose inputs vary from one shading point to the next (a baked material looked up
per pixel): each leaf's directional albedo at every point, as MaterialX's direct-light path
gives it (:mod:`usd_export.network`), vectorised over the points.

The inputs of P points are :class:`LeafPoints` (one per leaf, arrays over the points).
:func:`leaf_albedos` returns what the filtered sphere renderer needs (``service.pictures``):
every leaf's albedo as it reaches the viewer, under the layers above it, at each point's view
cosine. The albedo of a point's network is, per leaf,

* a ``generalized_schlick_bsdf`` (weight w, colours c0, c90, exponent p, roughness alpha,
  under an optional ``dielectric_bsdf`` coat):
  ``w [c0 m0 + c90 m1 + k (c0^2 m2 + 2 c0 c90 m3 + c90^2 m4)]``
  (:func:`usd_export.network.energy_from_moments`), with k = (1 - Ess) / Ess and the moments
  m0..m4 of the lobe's reflected hemisphere under the coat's throughput
  (:func:`usd_export.network.vndf_quadrature`,
  :func:`~usd_export.network.schlick_moments`);
* the coat: ``w`` times its Fresnel-weighted, energy-compensated GGX albedo;
* an ``oren_nayar_diffuse_bsdf``: ``w color g``, g its albedo at colour 1 (under the coat).

Everything that enters linearly (weights, colours) or quadratically (colours, through the
energy compensation) is applied per point exactly. What does not (roughnesses, exponents, the
coat's index and weight) is tabulated: on the view cosines ``mu_nodes`` times, per varying
input, ``AXIS_NODES`` values over the points' range (in log alpha for a roughness; 2 for a
coat's weight, which enters the throughput linearly; one for an input that is the same at
every point), and interpolated multilinearly. Along the view cosine the albedos themselves are
interpolated linearly between ``mu_nodes`` (as ``service.pictures`` does for a constant
network), so that a network whose inputs are the same at every point gives that network's
leaf albedos (:func:`usd_export.network.leaf_albedos`) to float rounding. The table costs
O(len(mu_nodes) x product of the axes' nodes) quadratures per leaf, independent of P.

:func:`network_at` gives the network of P points itself (every leaf's inputs arrays over the
points), which :func:`usd_export.network.evaluate` takes for f cos(theta_o) per point (a
directional light, a Monte Carlo sample per pixel).

Layouts evaluated: a leaf, an ``add`` of leaves, and a ``layer`` of a ``dielectric_bsdf`` over
either (the layouts ``usd_export`` writes); others raise ValueError.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import NamedTuple, TypeAlias

import numpy as np

from tm_core.kernels.fresnel import fresnel_dielectric
from usd_export.network import (
    EPS,
    Add,
    DielectricBsdf,
    GSLobe,
    Layer,
    Leaf,
    Network,
    Node,
    OrenNayarBsdf,
    Scale,
    compensation,
    energy_from_moments,
    ess_analytic,
    schlick_moments,
    vndf_quadrature,
)
from usd_export.network import leaf_albedos as network_leaf_albedos

__all__ = ["AXIS_NODES", "DielectricPoints", "GSLobePoints", "LeafPoints", "OrenNayarPoints",
           "PointAlbedos", "leaf_albedos", "network_at", "points_of"]

#: Table nodes per varying roughness (equally spaced in log alpha), exponent or index (equally
#: spaced) over the points' range. At 9, per-point albedos are within 8e-4 of each point's own
#: network with a coat alpha of 0.05-0.3, lobe alphas of 0.1-0.4 and 0.4-1 and exponents of
#: 2-6 (tests/usd_export/test_bake_read.py); the sum over the leaves within 4.7e-4 at 40
#: pixels of the example bake's preview (examples/textured).
AXIS_NODES = 9


class GSLobePoints(NamedTuple):
    """A ``generalized_schlick_bsdf`` at P points: colours (P, C), the others (P,)."""

    color0: np.ndarray
    color90: np.ndarray
    exponent: np.ndarray
    alpha: np.ndarray
    weight: np.ndarray
    retro: bool


class DielectricPoints(NamedTuple):
    """A ``dielectric_bsdf`` (reflection) at P points, each (P,)."""

    ior: np.ndarray
    alpha: np.ndarray
    weight: np.ndarray


class OrenNayarPoints(NamedTuple):
    """An ``oren_nayar_diffuse_bsdf`` at P points: colour (P, C), the others (P,)."""

    color: np.ndarray
    roughness: np.ndarray
    weight: np.ndarray


#: One leaf's inputs at P points.
LeafPoints: TypeAlias = GSLobePoints | DielectricPoints | OrenNayarPoints


def points_of(leaf: Leaf, n: int, values: Mapping[str, np.ndarray] | None = None
              ) -> LeafPoints:
    """``leaf``'s inputs at ``n`` points: its own values, except the fields in ``values``
    (field name -> (n,) or (n, C) array, e.g. ``{"alpha": ...}``)."""
    given = dict(values or {})

    def col(name: str, const: tuple[float, ...]) -> np.ndarray:
        a = given.pop(name, None)
        return np.broadcast_to(np.asarray(const, dtype=float), (n, len(const))) if a is None \
            else np.asarray(a, dtype=float).reshape(n, -1)

    def num(name: str, const: float) -> np.ndarray:
        a = given.pop(name, None)
        return np.full(n, float(const)) if a is None else np.asarray(a, dtype=float).reshape(n)

    out: LeafPoints
    if isinstance(leaf, GSLobe):
        out = GSLobePoints(col("color0", leaf.color0), col("color90", leaf.color90),
                           num("exponent", leaf.exponent), num("alpha", leaf.alpha),
                           num("weight", leaf.weight), bool(leaf.retro))
    elif isinstance(leaf, DielectricBsdf):
        out = DielectricPoints(num("ior", leaf.ior), num("alpha", leaf.alpha),
                               num("weight", leaf.weight))
    else:
        out = OrenNayarPoints(col("color", leaf.color), num("roughness", leaf.roughness),
                              num("weight", leaf.weight))
    if given:
        raise ValueError(f"values: {type(leaf).__name__} has no field {sorted(given)[0]!r}")
    return out


def network_at(net: Network, points: Sequence[LeafPoints]) -> Network:
    """``net`` with every leaf's inputs replaced by its arrays over P points (one LeafPoints per
    leaf, depth first): for :func:`usd_export.network.evaluate` with directions (P, 3).

    Any layout is rebuilt (its leaves' fields then hold (P,) and (P, C) arrays, not numbers:
    such a network is for evaluation, not for writing). ValueError if ``points`` do not match
    the leaves.
    """
    leaves = net.leaves
    _check_points(leaves, points)
    it = iter(points)

    def rebuild(node: Node) -> Node:
        if isinstance(node, Scale):
            return Scale(rebuild(node.child), node.view)
        if isinstance(node, Layer):
            return Layer(rebuild(node.top), rebuild(node.base))
        if isinstance(node, Add):
            return Add(tuple(rebuild(p) for p in node.parts))
        pts = next(it)
        # the fields hold arrays here (evaluate broadcasts them), hence **dict of Any
        fields: dict[str, object] = {k: v for k, v in pts._asdict().items() if k != "retro"}
        return dataclasses.replace(node, **fields)  # type: ignore[arg-type]  # arrays, see above

    return Network(rebuild(net.root))


class PointAlbedos(NamedTuple):
    """Per-point leaf albedos: albedo (P, K, C) as each leaf reaches the viewer; alpha (P, K)
    each leaf's GGX roughness (1 for a diffuse leaf); retro (K,) bool."""

    albedo: np.ndarray
    alpha: np.ndarray
    retro: np.ndarray


class _Axis(NamedTuple):
    """One tabulated input: its nodes and, per point, the lower node and the fraction."""

    nodes: np.ndarray
    lower: np.ndarray
    frac: np.ndarray

    @classmethod
    def of(cls, values: np.ndarray, n: int, log: bool = False) -> _Axis:
        """``n`` nodes over the range of ``values`` (one node if they are all equal), equally
        spaced, or in the logarithm with ``log`` (for a roughness: the albedos bend most at
        small alpha); the points interpolate linearly in the nodes' spacing."""
        lo, hi = float(values.min()), float(values.max())
        if not hi > lo:
            return cls(np.array([lo]), np.zeros(values.size, dtype=int), np.zeros(values.size))
        log = log and lo > 0.0
        nodes = np.geomspace(lo, hi, n) if log else np.linspace(lo, hi, n)
        x = np.log(values) if log else values
        pos = np.interp(x, np.log(nodes) if log else nodes, np.arange(n, dtype=float))
        lower = np.minimum(pos.astype(int), n - 2)
        return cls(nodes, lower, pos - lower)


def _corners(table: np.ndarray, first: np.ndarray, axes: Sequence[_Axis]) -> np.ndarray:
    """Multilinear interpolation of ``table`` (M, n1, ..., nd, ...) at the points: the first
    axis at per-point indices ``first`` (P,), the others by ``axes``; returns (P, ...)."""
    out = np.zeros((first.size,) + table.shape[1 + len(axes):])
    live = [k for k, ax in enumerate(axes) if ax.nodes.size > 1]
    for corner in range(1 << len(live)):
        index: list[np.ndarray] = [first]
        weight = np.ones(first.size)
        for k, ax in enumerate(axes):
            if k in live:
                up = (corner >> live.index(k)) & 1
                index.append(ax.lower + up)
                weight = weight * (ax.frac if up else 1.0 - ax.frac)
            else:
                index.append(np.zeros(first.size, dtype=int))
        term = table[tuple(index)]
        out += term * weight.reshape((-1,) + (1,) * (term.ndim - 1))
    return out


def _coat_of(net: Network) -> DielectricBsdf | None:
    """The top coat of the layouts evaluated (None without one); ValueError for others."""
    root = net.root
    coat = None
    if isinstance(root, Layer):
        if not isinstance(root.top, DielectricBsdf):
            raise ValueError("network: a layer whose top is not a dielectric_bsdf is not "
                             "evaluated per point")
        coat, root = root.top, root.base
    parts = root.parts if isinstance(root, Add) else (root,)
    if any(isinstance(p, (Layer, Add, DielectricBsdf)) for p in parts):
        raise ValueError("network: only generalized_schlick_bsdf and oren_nayar_diffuse_bsdf "
                         "leaves under one dielectric_bsdf coat are evaluated per point")
    return coat


def leaf_albedos(net: Network, points: Sequence[LeafPoints], cos_theta: np.ndarray,
                 mu_nodes: np.ndarray, axis_nodes: int = AXIS_NODES) -> PointAlbedos:
    """Every leaf's albedo at P points, each with its own inputs and view cosine.

    Parameters
    ----------
    net : Network   the layout and the leaves' kinds (its values are not used)
    points : one LeafPoints per leaf of ``net`` (depth first), arrays over P points
    cos_theta : (P,) view cosines
    mu_nodes : (M,) increasing view cosines the albedos are tabulated at (M >= 2); a point's
        albedo is interpolated linearly between them (clamped at the ends)
    axis_nodes : table nodes per varying non-linear input (>= 2)

    Returns
    -------
    PointAlbedos with albedo (P, K, 3) (a grey leaf repeated to three channels).

    Raises
    ------
    ValueError
        A layout other than those evaluated, or ``points`` that do not match the leaves.

    Examples
    --------
    One grey lobe whose roughness differs at three points, seen at normal incidence:

    >>> lobe = GSLobe((0.9,), (0.1,), 5.0, 0.3)
    >>> pts = [points_of(lobe, 3, {"alpha": np.array([0.1, 0.3, 0.6])})]
    >>> out = leaf_albedos(Network(lobe), pts, np.ones(3), np.linspace(0.02, 1.0, 25))
    >>> out.albedo.shape, out.alpha[:, 0].tolist()
    ((3, 1, 3), [0.1, 0.3, 0.6])
    """
    coat = _coat_of(net)
    leaves = net.leaves
    _check_points(leaves, points)
    mu = np.asarray(cos_theta, dtype=float).reshape(-1)
    nodes = np.asarray(mu_nodes, dtype=float)
    m = np.clip(mu, nodes[0], nodes[-1])
    pos = np.interp(m, nodes, np.arange(nodes.size, dtype=float))
    i = np.minimum(pos.astype(int), nodes.size - 2)
    t = (pos - i)[:, None]
    coat_pts: DielectricPoints | None = None
    coat_axes: list[_Axis] = []
    if coat is not None and isinstance(points[0], DielectricPoints):
        coat_pts = points[0]
        coat_axes = [_Axis.of(coat_pts.alpha, axis_nodes, log=True),
                     _Axis.of(coat_pts.ior, axis_nodes), _Axis.of(coat_pts.weight, 2)]
    albedos, alphas = [], []
    for pts in points:
        if isinstance(pts, DielectricPoints):
            alb = _coat_albedo(pts, nodes, i, t, coat_axes[:2])
            alphas.append(pts.alpha)
        elif isinstance(pts, GSLobePoints):
            alb = _lobe_albedo(pts, nodes, i, t, coat_pts, coat_axes, axis_nodes)
            alphas.append(pts.alpha)
        else:
            alb = _diffuse_albedo(pts, nodes, i, t, coat_pts, coat_axes, axis_nodes)
            alphas.append(np.ones(mu.size))
        albedos.append(np.broadcast_to(alb, alb.shape[:1] + (3,)) if alb.shape[1] == 1 else alb)
    retro = np.array([isinstance(p, GSLobePoints) and p.retro for p in points], dtype=bool)
    return PointAlbedos(np.stack(albedos, axis=1), np.stack(alphas, axis=1), retro)


def _check_points(leaves: Sequence[Leaf], points: Sequence[LeafPoints]) -> None:
    """ValueError unless ``points`` holds one LeafPoints of each leaf's kind, in order."""
    if len(points) != len(leaves) or any(
            not isinstance(p, _POINTS_OF[type(lf)]) for p, lf in zip(points, leaves, strict=False)):
        raise ValueError(f"points: need one LeafPoints of the leaf's kind per leaf "
                         f"({len(leaves)})")


#: The LeafPoints type of each leaf type.
_POINTS_OF: dict[type, type] = {GSLobe: GSLobePoints, DielectricBsdf: DielectricPoints,
                                OrenNayarBsdf: OrenNayarPoints}


def _lerp_mu(at_node: np.ndarray, at_next: np.ndarray, t: np.ndarray) -> np.ndarray:
    return (1.0 - t) * at_node + t * at_next


def _coat_albedo(pts: DielectricPoints, nodes: np.ndarray, i: np.ndarray, t: np.ndarray,
                 axes: Sequence[_Axis]) -> np.ndarray:
    """(P, 1) albedo of the top ``dielectric_bsdf``: w times its table over (mu, alpha, ior)."""
    a_nodes, n_nodes = axes[0].nodes, axes[1].nodes
    mm, aa = np.meshgrid(nodes, a_nodes, indexing="ij")
    x, w, _ = vndf_quadrature(mm.reshape(-1), aa.reshape(-1))
    table = np.empty((nodes.size, a_nodes.size, n_nodes.size))
    for j, ior in enumerate(n_nodes):
        f = fresnel_dielectric(x, np.asarray(ior))
        comp = compensation(mm.reshape(-1)[:, None], aa.reshape(-1)[:, None], f[..., None])
        table[:, :, j] = (w * f * comp[..., 0]).sum(-1).reshape(mm.shape)
    lo = _corners(table, i, axes)
    hi = _corners(table, i + 1, axes)
    live = (pts.weight >= EPS)[:, None]
    return np.where(live, pts.weight[:, None] * _lerp_mu(lo[:, None], hi[:, None], t), 0.0)


def _coats(coat_pts: DielectricPoints | None, axes: Sequence[_Axis]
           ) -> list[tuple[tuple[int, int, int], DielectricBsdf | None]]:
    """The coats at the nodes of the coat's axes (alpha, ior, weight), or one None."""
    if coat_pts is None:
        return [((0, 0, 0), None)]
    out: list[tuple[tuple[int, int, int], DielectricBsdf | None]] = []
    for ja, a in enumerate(axes[0].nodes):
        for jn, n in enumerate(axes[1].nodes):
            for jw, wt in enumerate(axes[2].nodes):
                out.append(((ja, jn, jw), DielectricBsdf(float(n), float(a), float(wt))))
    return out


def _lobe_albedo(pts: GSLobePoints, nodes: np.ndarray, i: np.ndarray, t: np.ndarray,
                 coat_pts: DielectricPoints | None, coat_axes: Sequence[_Axis],
                 axis_nodes: int) -> np.ndarray:
    """(P, C) albedo of a ``generalized_schlick_bsdf`` (under the coat, if any).

    The table holds m0, m1 and k m2, k m3, k m4 (k = (1 - Ess) / Ess at the node's view cosine
    and alpha), so that :func:`energy_from_moments` with k = 1 gives the albedo."""
    a_ax = _Axis.of(pts.alpha, axis_nodes, log=True)
    p_ax = _Axis.of(pts.exponent, axis_nodes)
    shape = (nodes.size, a_ax.nodes.size, p_ax.nodes.size) + tuple(
        ax.nodes.size for ax in coat_axes)
    table = np.empty(shape + (5,))
    mm, aa = np.meshgrid(nodes, a_ax.nodes, indexing="ij")
    e = ess_analytic(mm, aa)
    scale = np.stack([np.ones_like(e), np.ones_like(e)] + [(1.0 - e) / e] * 3, axis=-1)
    retro = np.full(mm.size, pts.retro)
    for cidx, coat in _coats(coat_pts, coat_axes):
        x, w, _ = vndf_quadrature(mm.reshape(-1), aa.reshape(-1), under=coat,
                                  retro=retro if coat is not None else None)
        for jp, p in enumerate(p_ax.nodes):
            mom = schlick_moments(x, w, p).reshape(mm.shape + (5,))
            where = (slice(None), slice(None), jp) + (cidx if coat is not None else ())
            table[where] = mom * scale
    axes = [a_ax, p_ax, *coat_axes]
    one = np.ones(pts.alpha.size)
    # colours clamped at 0 as the GLSL does (a baked map may hold -1e-35)
    c0, c90 = np.maximum(pts.color0, 0.0), np.maximum(pts.color90, 0.0)
    lo = energy_from_moments(_corners(table, i, axes), one, c0, c90)
    hi = energy_from_moments(_corners(table, i + 1, axes), one, c0, c90)
    live = (pts.weight >= EPS)[:, None]
    return np.where(live, pts.weight[:, None] * _lerp_mu(lo, hi, t), 0.0)


def _diffuse_albedo(pts: OrenNayarPoints, nodes: np.ndarray, i: np.ndarray, t: np.ndarray,
                    coat_pts: DielectricPoints | None, coat_axes: Sequence[_Axis],
                    axis_nodes: int) -> np.ndarray:
    """(P, C) albedo of an ``oren_nayar_diffuse_bsdf``: w color g(mu, sigma, coat)."""
    s_ax = _Axis.of(pts.roughness, axis_nodes)
    table = np.empty((nodes.size, s_ax.nodes.size) + tuple(ax.nodes.size for ax in coat_axes))
    for js, sigma in enumerate(s_ax.nodes):
        for cidx, coat in _coats(coat_pts, coat_axes):
            leaf = OrenNayarBsdf((1.0,), float(sigma), 1.0)
            net = Network(leaf) if coat is None else Network(Layer(coat, leaf))
            g = network_leaf_albedos(net, nodes)[-1][:, 0]
            table[(slice(None), js) + (cidx if coat is not None else ())] = g
    axes = [s_ax, *coat_axes]
    lo = _corners(table, i, axes)[:, None]
    hi = _corners(table, i + 1, axes)[:, None]
    live = (pts.weight >= EPS)[:, None]
    return np.where(live, pts.weight[:, None] * pts.color * _lerp_mu(lo, hi, t), 0.0)
