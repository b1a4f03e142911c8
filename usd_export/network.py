"""The exported network as a tree of MaterialX nodes, and its NumPy evaluator as MaterialX
1.39.5's GLSL computes it (in float64). One module for the nodes and their evaluation (~900
lines): the writers, the fitter and the tests read both together.

A material is a :class:`Network`: a tree whose leaves are BSDF nodes (frozen dataclasses with
their MaterialX ``category`` and ``inputs()``: :class:`GSLobe` = ``generalized_schlick_bsdf``,
:class:`DielectricBsdf`, :class:`OrenNayarBsdf`) and whose inner nodes are :class:`Layer`
(``layer``: top + base * top throughput) and :class:`Add` (``add``). This module restates, in
vectorised NumPy, what ``pbrlib/genglsl/mx_*_bsdf.glsl`` and ``lib/mx_microfacet_specular.glsl``
compute for direct lighting (``CLOSURE_TYPE_REFLECTION``), per microfacet leaf:

    f cos(theta_o) = weight D(H) F(V.H) G2(N.L, N.V) comp / (4 N.V)
    F(x)   = color0 + (color90 - color0) (1 - x)^exponent   (Hoffman-Schlick, F82 term = 0
             because color82 = 1), or the exact dielectric Fresnel for ``dielectric_bsdf``
    G2     = height-correlated Smith,
             2 NL NV / (NV sqrt(a2 + (1-a2) NL^2) + NL sqrt(a2 + (1-a2) NV^2))
    comp   = 1 + F (1 - Ess) / Ess,  Ess = Ess(N.V, alpha): MaterialX's rational fit
             ``mx_ggx_dir_albedo_analytic`` with F0 = F90 = 1 (the default
             DIRECTIONAL_ALBEDO_METHOD 0) -- MaterialX's multiple-scattering compensation

and each node's throughput (what a ``layer`` above multiplies the base by): 1 - weight
(F0 A + F90 B) comp for the microfacet leaves (the Schlick one averaged over RGB), 0 for
Oren-Nayar, the product for a layer, max(t1 + t2 - 1, 0) for an add (docs/export.md, section 9).

``V`` is the direction to the viewer (our ``wi``), ``L`` the light (our ``wo``). A retroreflective
lobe replaces V by reflect(-V, N) = flip(V) before everything else. GLSL clamps
N.V, N.L, V.H to [1e-8, 1], alpha to [1e-8, 1] and colours to >= 0; so do we. Directions below the
horizon give 0 (a light below the surface does not illuminate it).

This evaluator is the measuring stick of the fit (``usd_export.fit``): the fit errors stored in
the exported files compare it with the model, so it must agree with MaterialX, not with us
(tests/usd_export/test_glsl.py compares it with MaterialX's compiled GLSL). Below: a
deterministic quadrature of one lobe's reflected hemisphere (:func:`vndf_quadrature`, also
under a coat), the albedo moments the fitter works with (:func:`schlick_moments`,
:func:`energy_from_moments`), and the albedo of a network (:func:`albedo`, :func:`leaf_albedos`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import ClassVar, NamedTuple, TypeAlias

import numpy as np

from tm_core.kernels.fresnel import fresnel_dielectric
from usd_export.view import ViewScale

__all__ = [
    "ALPHA_VIEW",
    "EPS",
    "VIEW_SCALE",
    "Add",
    "DielectricBsdf",
    "GSLobe",
    "Input",
    "Layer",
    "Leaf",
    "Network",
    "Node",
    "OrenNayarBsdf",
    "Scale",
    "Value",
    "albedo",
    "combine",
    "compensation",
    "energy_from_moments",
    "ess_analytic",
    "ess_split",
    "evaluate",
    "ior_to_f0",
    "leaf_albedos",
    "leaf_directions",
    "schlick",
    "schlick_moments",
    "unscaled",
    "vndf_quadrature",
]

#: GLSL's M_FLOAT_EPS (stdlib/genglsl/lib/mx_math.glsl): the clamp floor of cosines and alpha.
EPS = 1e-8

# Coefficients of MaterialX's rational quadratic fit of the GGX directional albedo
# (mx_ggx_dir_albedo_analytic), rows: 1, x, y, xy, x2, y2, x2 y, x y2, x2 y2 with x = N.V,
# y = alpha; columns: numerator A, numerator B, denominator A, denominator B.
_ESS_COEFFS = np.array(
    [
        [0.1003, 0.9345, 1.0, 1.0],
        [-0.6303, -2.323, -1.765, 0.2281],
        [9.748, 2.229, 8.263, 15.94],
        [-2.038, -3.748, 11.53, -55.83],
        [29.34, 1.424, 28.96, 13.08],
        [-8.245, -0.7684, -7.507, 41.26],
        [-26.44, 1.436, -36.11, 54.9],
        [19.99, 0.2913, 15.86, 300.2],
        [-5.448, 0.6286, 33.37, -285.1],
    ]
)


#: A MaterialX input's value as written: float, colour / vector (tuple), boolean or string.
Value: TypeAlias = float | tuple[float, ...] | bool | str
#: (MaterialX input name, MaterialX type, value) of one input a node writes.
Input: TypeAlias = tuple[str, str, Value]


def _color3(c: tuple[float, ...]) -> tuple[float, float, float]:
    """A colour of 1 or 3 channels as MaterialX ``color3`` (one channel becomes grey)."""
    v = tuple(float(x) for x in c)
    if len(v) == 1:
        return (v[0], v[0], v[0])
    if len(v) != 3:
        raise ValueError(f"colour: need 1 or 3 channels, got {len(v)}")
    return (v[0], v[1], v[2])


def _weight_input(weight: float) -> tuple[Input, ...]:
    """``weight``, always written (so that a node's input names never depend on its values)."""
    return (("weight", "float", float(weight)),)


@dataclass(frozen=True, slots=True)
class GSLobe:
    """One exported ``generalized_schlick_bsdf`` lobe (a leaf of the network).

    color0, color90 : tuple of C float   Schlick curve at V.H = 1 and V.H = 0, in [0, 1] (C = 3
                                         in the files; the fitter works with the model's C)
    exponent : float                     Schlick exponent, > 0
    alpha : float                        GGX roughness (isotropic, MaterialX ``roughness = (a, a)``)
    retro : bool                         ``retroreflective`` (MaterialX >= 1.39.5 only)
    weight : float                       the node's ``weight``, in (0, 1]. It scales the response
                                         but not the compensation's F, so weight w with colours
                                         c / w keeps the linear energy and raises the
                                         compensation term: a dim rough lobe written as a
                                         "bright lobe at low weight" keeps its energy flat in mu
    alpha_view : ViewScale or None       if set, the roughness is this grey curve of N.V
                                         (``ViewScale.at``, channel 0; ``above_one`` False, so in
                                         [0, 1]) instead of ``alpha``, which then stays the
                                         lobe's representative roughness (the preview's); the
                                         model's lobes under a rough coat widen from about 0.13
                                         at normal view to 0.83 at 80 deg

    ``color82`` is never written: its default (1, 1, 1) switches the F82 term off in 1.39, and
    MaterialX 1.38 has no such input, so both read the same curve.
    """

    category: ClassVar[str] = "generalized_schlick_bsdf"

    color0: tuple[float, ...]
    color90: tuple[float, ...]
    exponent: float
    alpha: float
    retro: bool = False
    weight: float = 1.0
    alpha_view: ViewScale | None = None

    def __post_init__(self) -> None:
        if self.alpha_view is not None and self.alpha_view.above_one:
            raise ValueError("GSLobe.alpha_view: a roughness curve must have above_one=False")

    def alpha_at(self, cos_v: np.ndarray | float) -> np.ndarray | float:
        """The roughness at view cosines ``cos_v`` (...): ``alpha``, or the curve there."""
        if self.alpha_view is None:
            return self.alpha
        return self.alpha_view.at(cos_v)[..., 0]

    def inputs(self) -> tuple[Input, ...]:
        """The inputs written: weight, color0, color90, exponent, roughness, [retroreflective]
        (with ``alpha_view`` the writer connects ``roughness`` to the curve's nodes instead)."""
        out = _weight_input(self.weight) + (
            ("color0", "color3", _color3(self.color0)),
            ("color90", "color3", _color3(self.color90)),
            ("exponent", "float", float(self.exponent)),
            ("roughness", "vector2", (float(self.alpha), float(self.alpha))),
        )
        return out + ((("retroreflective", "boolean", True),) if self.retro else ())

    def to_dict(self) -> dict[str, object]:
        return {
            "color0": list(self.color0),
            "color90": list(self.color90),
            "exponent": self.exponent,
            "alpha": self.alpha,
            "retroreflective": self.retro,
            "weight": self.weight,
        } | ({} if self.alpha_view is None else {"alpha_view": self.alpha_view.to_dict()})


@dataclass(frozen=True, slots=True)
class DielectricBsdf:
    """``dielectric_bsdf`` in reflection (``scatter_mode`` R): a neutral dielectric interface.

    ior : float      index of refraction (exact dielectric Fresnel, F0 = ((n-1)/(n+1))^2, F90 = 1)
    alpha : float    GGX roughness (isotropic)
    weight : float   the node's weight

    ``tint`` is left at its default (1, 1, 1): the interface reflects neutrally; what a coloured
    coat absorbs tints what is under it (:class:`Layer`), not its reflection.
    """

    category: ClassVar[str] = "dielectric_bsdf"

    ior: float
    alpha: float
    weight: float = 1.0

    def inputs(self) -> tuple[Input, ...]:
        """The inputs written: weight, ior, roughness, scatter_mode = "R"."""
        return _weight_input(self.weight) + (
            ("ior", "float", float(self.ior)),
            ("roughness", "vector2", (float(self.alpha), float(self.alpha))),
            ("scatter_mode", "string", "R"),
        )


@dataclass(frozen=True, slots=True)
class OrenNayarBsdf:
    """``oren_nayar_diffuse_bsdf`` (without energy compensation, the 1.38 form).

    color : tuple of C float   albedo colour, in [0, 1]
    roughness : float          Oren-Nayar sigma (MaterialX ``roughness``), >= 0
    weight : float             the node's weight
    """

    category: ClassVar[str] = "oren_nayar_diffuse_bsdf"

    color: tuple[float, ...]
    roughness: float
    weight: float = 1.0

    def inputs(self) -> tuple[Input, ...]:
        """The inputs written: weight, color, roughness."""
        return _weight_input(self.weight) + (
            ("color", "color3", _color3(self.color)),
            ("roughness", "float", float(self.roughness)),
        )


#: A leaf of the network: one pbrlib BSDF node.
Leaf: TypeAlias = GSLobe | DielectricBsdf | OrenNayarBsdf


@dataclass(frozen=True, slots=True)
class Layer:
    """``layer`` (ND_layer_bsdf): ``top`` over ``base``; the base's response is scaled by the
    top's throughput (1 minus its directional albedo as MaterialX estimates it)."""

    category: ClassVar[str] = "layer"

    top: Node
    base: Node


@dataclass(frozen=True, slots=True)
class Add:
    """``add`` (ND_add_bsdf) of two or more parts, written as a chain of two-input nodes."""

    category: ClassVar[str] = "add"

    parts: tuple[Node, ...]

    def __post_init__(self) -> None:
        if len(self.parts) < 2:
            raise ValueError(f"Add: needs at least two parts, got {len(self.parts)}")


@dataclass(frozen=True, slots=True)
class Scale:
    """``child`` times a colour curve of N.V (:class:`usd_export.view.ViewScale`), written as
    ``multiply`` nodes (:func:`usd_export.material.view_nodes`): its response is scaled, its
    throughput the written product's (``ViewScale.throughput``)."""

    category: ClassVar[str] = "multiply"

    child: Node
    view: ViewScale


#: A node of the network: a leaf BSDF or a combinator.
Node: TypeAlias = GSLobe | DielectricBsdf | OrenNayarBsdf | Layer | Add | Scale


#: The first entry of a :class:`Scale`'s topology.
VIEW_SCALE = "view_scale"
#: The last entry of a :class:`GSLobe`'s topology whose roughness is a curve of N.V (with its
#: knot count).
ALPHA_VIEW = "alpha_view"


def unscaled(topology: tuple[object, ...]) -> tuple[tuple[object, ...], bool]:
    """A ``Network.topology`` without its :class:`Scale` nodes, and whether it had any."""
    if topology and topology[0] == VIEW_SCALE:
        inner = topology[3]
        assert isinstance(inner, tuple)
        return unscaled(inner)[0], True
    if topology and topology[0] in ("layer", "add"):
        parts = [unscaled(p) if isinstance(p, tuple) else (p, False) for p in topology[1:]]
        return (topology[0],) + tuple(p for p, _ in parts), any(s for _, s in parts)
    return topology, False


def _leaves(node: Node) -> Iterator[Leaf]:
    if isinstance(node, Scale):
        yield from _leaves(node.child)
    elif isinstance(node, Layer):
        yield from _leaves(node.top)
        yield from _leaves(node.base)
    elif isinstance(node, Add):
        for part in node.parts:
            yield from _leaves(part)
    else:
        yield node


def _shape(node: Node) -> tuple[object, ...]:
    if isinstance(node, Scale):
        return (VIEW_SCALE, len(node.view.knots), node.view.above_one, _shape(node.child))
    if isinstance(node, Layer):
        return ("layer", _shape(node.top), _shape(node.base))
    if isinstance(node, Add):
        return ("add",) + tuple(_shape(p) for p in node.parts)
    names = tuple(name for name, _, _ in node.inputs())
    if isinstance(node, GSLobe) and node.alpha_view is not None:
        return (node.category,) + names + ((ALPHA_VIEW, len(node.alpha_view.knots)),)
    return (node.category,) + names


@dataclass(frozen=True, slots=True)
class Network:
    """One exported material: the tree of BSDF nodes under its ``surface``.

    root : Node   a leaf, :class:`Layer`, :class:`Add` or :class:`Scale`
    """

    root: Node

    @property
    def leaves(self) -> tuple[Leaf, ...]:
        """The leaf nodes, depth first (a layer's top before its base), the order written."""
        return tuple(_leaves(self.root))

    @property
    def topology(self) -> tuple[object, ...]:
        """Hashable shape of the tree: nested tuples of node categories and, for leaves, the
        names of the inputs written (values left out). Equal for two networks iff they write
        the same tree of categories with the same input names."""
        return _shape(self.root)

    @classmethod
    def sum_of(cls, lobes: Sequence[Leaf]) -> Network:
        """The network of a plain sum of leaves (one leaf alone, else one :class:`Add`)."""
        if not lobes:
            raise ValueError("lobes: need at least one lobe")
        return cls(lobes[0] if len(lobes) == 1 else Add(tuple(lobes)))


def _params(lobes: Sequence[GSLobe]) -> tuple[np.ndarray, ...]:
    """Lobe parameters as arrays, clamped like GLSL: c0, c90 (K, C) >= 0; exponent (K,); alpha
    (K,) in [EPS, 1]; retro (K,) bool; weight (K,)."""
    if not lobes:
        raise ValueError("lobes: need at least one lobe")
    c0 = np.maximum(np.array([lb.color0 for lb in lobes], dtype=float), 0.0)
    c90 = np.maximum(np.array([lb.color90 for lb in lobes], dtype=float), 0.0)
    p = np.array([lb.exponent for lb in lobes], dtype=float)
    a = np.clip(np.array([lb.alpha for lb in lobes], dtype=float), EPS, 1.0)
    r = np.array([lb.retro for lb in lobes], dtype=bool)
    wt = np.array([lb.weight for lb in lobes], dtype=float)
    return c0, c90, p, a, r, wt


def ess_split(cos_v: np.ndarray | float, alpha: np.ndarray | float
              ) -> tuple[np.ndarray, np.ndarray]:
    """The split-sum terms A, B of ``mx_ggx_dir_albedo_analytic`` (albedo = F0 A + F90 B)."""
    x = np.clip(np.asarray(cos_v, dtype=float), EPS, 1.0)
    y = np.clip(np.asarray(alpha, dtype=float), EPS, 1.0)
    x, y = np.broadcast_arrays(x, y)
    terms = np.stack([np.ones_like(x), x, y, x * y, x * x, y * y, x * x * y, x * y * y,
                      x * x * y * y], axis=-1)
    r = terms @ _ESS_COEFFS
    ab = np.clip(r[..., :2] / r[..., 2:], 0.0, 1.0)
    return ab[..., 0], ab[..., 1]


def ess_analytic(cos_v: np.ndarray | float, alpha: np.ndarray | float) -> np.ndarray:
    """MaterialX's fitted GGX directional albedo, F0 = F90 = 1 (``mx_ggx_dir_albedo_analytic``).

    Parameters
    ----------
    cos_v : (...) array_like   N.V, in (0, 1] (clamped like GLSL)
    alpha : (...) array_like   GGX roughness, broadcasts with ``cos_v``

    Returns
    -------
    (...) ndarray   A + B of the split-sum fit, each clipped to [0, 1] as in GLSL.
    """
    a, b = ess_split(cos_v, alpha)
    return a + b


def compensation(cos_v: np.ndarray | float, alpha: np.ndarray | float, fresnel: np.ndarray
                 ) -> np.ndarray:
    """MaterialX's energy compensation ``1 + F (1 - Ess) / Ess`` (``mx_ggx_energy_compensation``).

    Parameters
    ----------
    cos_v, alpha : (...) array_like   N.V and GGX roughness
    fresnel : (..., C) array_like     the lobe's Fresnel (here: the Schlick weight at V.H)

    Returns
    -------
    (..., C) ndarray
    """
    e = ess_analytic(cos_v, alpha)[..., None]
    return 1.0 + np.asarray(fresnel, dtype=float) * (1.0 - e) / e


def schlick(x: np.ndarray, color0: np.ndarray, color90: np.ndarray, exponent: np.ndarray
            ) -> np.ndarray:
    """Generalized Schlick weight with color82 = 1: c0 + (c90 - c0) (1 - x)^p.

    x : (...) cosine (V.H), clamped to [0, 1]; color0, color90 : (..., C); exponent : (...)
    Returns (..., C).
    """
    s = np.power(1.0 - np.clip(x, 0.0, 1.0), exponent)[..., None]
    return color0 + (color90 - color0) * s


def _lambda_terms(cos_t: np.ndarray, a2: np.ndarray | float) -> np.ndarray:
    return np.sqrt(a2 + (1.0 - a2) * np.square(cos_t))


def _g2(cos_l: np.ndarray, cos_v: np.ndarray, alpha: np.ndarray | float) -> np.ndarray:
    """Height-correlated Smith G2 of ``mx_ggx_smith_G2`` (cosines already clamped)."""
    a2 = np.square(alpha)
    den = _lambda_terms(cos_l, a2) * cos_v + _lambda_terms(cos_v, a2) * cos_l
    return 2.0 * cos_l * cos_v / den


def _ndf(cos_h: np.ndarray, alpha: np.ndarray | float) -> np.ndarray:
    """``mx_ggx_NDF`` for isotropic alpha: 1 / (pi a^2 (|h_t|^2 / a^2 + h_z^2)^2)."""
    a2 = np.square(alpha)
    c2 = np.square(cos_h)
    denom = (1.0 - c2) / a2 + c2
    return 1.0 / (np.pi * a2 * np.square(denom))


def evaluate(net: Network | Sequence[GSLobe], wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """f cos(theta_o) of the exported network, as MaterialX GLSL renders it under a direct light.

    Parameters
    ----------
    net : Network, or a sequence of GSLobe (their sum)
    wi : (..., 3) unit vectors   direction to the viewer (MaterialX V), local frame, z = normal
    wo : (..., 3) unit vectors   direction to the light (MaterialX L); broadcasts with ``wi``

    Every numeric input of a leaf (weight, alpha / roughness, exponent, ior: a number or an
    array broadcasting with the directions' leading shape (...); colours: (C,) or (..., C)) may
    vary per point, e.g. a baked material's inputs at each pixel; numbers give the same bits as
    ever. ``retro`` is one boolean per leaf.

    Returns
    -------
    (..., C) ndarray   0 where either direction is below the horizon; C the largest channel
    count of the leaves.
    """
    if not isinstance(net, Network):
        if not any(lb.alpha_view is not None for lb in net):
            return _evaluate_sum(net, wi, wo)
        net = Network.sum_of(net)
    wi = np.asarray(wi, dtype=float)
    wo = np.asarray(wo, dtype=float)
    resp, _ = _direct(net.root, _Dirs.of(wi, wo), None, [0])
    up = ((wi[..., 2] > 0) & (wo[..., 2] > 0))[..., None]
    return np.where(up, resp, 0.0)


class _Dirs:
    """V, L and their products, shared by the leaves of one evaluation (CLOSURE_TYPE_REFLECTION).

    ``flip`` gives the retroreflective variant (V replaced by reflect(-V, N)), cached.
    """

    def __init__(self, v: np.ndarray, l: np.ndarray) -> None:  # noqa: E741  (GLSL's L)
        self.v, self.l = v, l
        h = v + l
        n = np.linalg.norm(h, axis=-1, keepdims=True)
        self.h = np.divide(h, n, out=np.zeros_like(h), where=n > 0)
        self.cos_v = np.clip(v[..., 2], EPS, 1.0)
        self.cos_l = np.clip(l[..., 2], EPS, 1.0)
        self.cos_vh = np.clip(np.sum(v * self.h, axis=-1), EPS, 1.0)
        self.cos_h = self.h[..., 2]
        self.cos_lv = np.clip(np.sum(l * v, axis=-1), EPS, 1.0)
        self._flipped: _Dirs | None = None

    @classmethod
    def of(cls, wi: np.ndarray, wo: np.ndarray) -> _Dirs:
        wi, wo = np.broadcast_arrays(wi, wo)
        return cls(wi, wo)

    def flipped(self) -> _Dirs:
        if self._flipped is None:
            self._flipped = _Dirs(self.v * np.array([-1.0, -1.0, 1.0]), self.l)
        return self._flipped


def _per_point(value: object) -> np.ndarray:
    """A leaf's scalar input as a float array: 0-d for a number, else per point (broadcasting
    with the directions' leading shape)."""
    return np.asarray(value, dtype=float)


def _alpha(value: object) -> np.ndarray:
    """A leaf's GGX roughness clamped like GLSL, to [EPS, 1] (0-d or per point)."""
    return np.clip(_per_point(value), EPS, 1.0)


def _microfacet(d: _Dirs, alpha: float | np.ndarray) -> np.ndarray:
    """D G2 / (4 N.V) of ``mx_ggx_NDF`` and ``mx_ggx_smith_G2`` (alpha clamped like GLSL)."""
    a = _alpha(alpha)
    return _ndf(d.cos_h, a) * _g2(d.cos_l, d.cos_v, a) / (4.0 * d.cos_v)


def _gs_direct(lb: GSLobe, d: _Dirs) -> tuple[np.ndarray, np.ndarray]:
    """``mx_generalized_schlick_bsdf``: response (..., C) and throughput (..., 1)."""
    d = d.flipped() if lb.retro else d
    c0 = np.maximum(np.asarray(lb.color0, dtype=float), 0.0)
    c90 = np.maximum(np.asarray(lb.color90, dtype=float), 0.0)
    a = _alpha(lb.alpha_at(d.cos_v))
    w = _per_point(lb.weight)
    f = schlick(d.cos_vh, c0, c90, _per_point(lb.exponent))
    comp = compensation(d.cos_v, a, f)
    resp = (w * _microfacet(d, a))[..., None] * f * comp
    ea, eb = ess_split(d.cos_v, a)
    dir_albedo = (c0 * ea[..., None] + c90 * eb[..., None]) * comp
    # The GLSL averages the three channels (dot with 1/3); a grey lobe's one channel is that.
    return resp, 1.0 - w[..., None] * dir_albedo.mean(axis=-1, keepdims=True)


def ior_to_f0(ior: float) -> float:
    """``mx_ior_to_f0``: ((n - 1) / (n + 1))^2, the normal-incidence reflectance of index n."""
    return float(_f0_of(ior))


def _f0_of(ior: float | np.ndarray) -> np.ndarray:
    """:func:`ior_to_f0` of a 0-d or per-point index (the one formula)."""
    n = _per_point(ior)
    if n.ndim == 0:  # in Python floats, as it always was (bit for bit)
        return np.asarray(((float(n) - 1.0) / (float(n) + 1.0)) ** 2)
    return np.square((n - 1.0) / (n + 1.0))


def _dielectric_direct(lb: DielectricBsdf, d: _Dirs) -> tuple[np.ndarray, np.ndarray]:
    """``mx_dielectric_bsdf`` in reflection: response and throughput, (..., 1) each (neutral)."""
    a = _alpha(lb.alpha)
    w = _per_point(lb.weight)
    f = fresnel_dielectric(d.cos_vh, _per_point(lb.ior))[..., None]
    comp = compensation(d.cos_v, a, f)
    resp = (w * _microfacet(d, a))[..., None] * f * comp
    ea, eb = ess_split(d.cos_v, a)
    dir_albedo = (_f0_of(lb.ior) * ea + eb)[..., None] * comp
    return resp, 1.0 - w[..., None] * dir_albedo


def _oren_nayar_direct(lb: OrenNayarBsdf, d: _Dirs) -> tuple[np.ndarray, np.ndarray]:
    """``mx_oren_nayar_diffuse_bsdf`` (energy_compensation false): response; throughput 0."""
    s = d.cos_lv - d.cos_l * d.cos_v
    stinv = np.where(s > 0.0, s / np.maximum(d.cos_l, d.cos_v), 0.0)
    sigma = _per_point(lb.roughness)
    sigma2 = float(sigma) ** 2 if sigma.ndim == 0 else np.square(sigma)
    a = 1.0 - 0.5 * (sigma2 / (sigma2 + 0.33))
    b = 0.45 * sigma2 / (sigma2 + 0.09)
    color = np.asarray(lb.color, dtype=float)
    resp = ((a + b * stinv) * _per_point(lb.weight) * d.cos_l / np.pi)[..., None] * color
    return resp, np.zeros(resp.shape[:-1] + (1,))


def _leaf_direct(leaf: Leaf, d: _Dirs) -> tuple[np.ndarray, np.ndarray]:
    """A leaf's response and throughput; its inputs numbers or per-point arrays (evaluate)."""
    weight = _per_point(leaf.weight)
    if weight.ndim == 0 and weight < EPS:  # the GLSL returns the initial BSDF: no response,
        z = np.zeros(d.cos_v.shape + (1,))  # throughput 1
        return z, z + 1.0
    if isinstance(leaf, GSLobe):
        resp, thr = _gs_direct(leaf, d)
    elif isinstance(leaf, DielectricBsdf):
        resp, thr = _dielectric_direct(leaf, d)
    else:
        resp, thr = _oren_nayar_direct(leaf, d)
    if weight.ndim == 0:
        return resp, thr
    off = (weight < EPS)[..., None]
    return np.where(off, 0.0, resp), np.where(off, 1.0, thr)


def combine(node: Node, leaf: Callable[[Leaf], tuple[np.ndarray, np.ndarray]],
            cos_v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Response and throughput of ``node`` from its leaves' (``leaf(l)``, visited depth first,
    a layer's top before its base), by MaterialX's combinators: ``mx_layer_bsdf`` (top +
    base x the top's throughput), ``mx_add_bsdf`` (sum; throughput max(t1 + t2 - 1, 0)) and a
    view scale's products at view cosines ``cos_v`` (``ViewScale.at``, ``.throughput``). One
    walk for the direct lights (:func:`evaluate`) and the environment
    (``usd_export.environment``)."""
    if isinstance(node, Scale):
        resp, thr = combine(node.child, leaf, cos_v)
        return resp * node.view.at(cos_v), node.view.throughput(thr)
    if isinstance(node, Layer):
        rt, tt = combine(node.top, leaf, cos_v)
        rb, tb = combine(node.base, leaf, cos_v)
        return rt + rb * tt, tt * tb
    if isinstance(node, Add):
        resp, thr = combine(node.parts[0], leaf, cos_v)
        for part in node.parts[1:]:
            r, t = combine(part, leaf, cos_v)
            resp, thr = resp + r, np.maximum(thr + t - 1.0, 0.0)
        return resp, thr
    return leaf(node)


def _direct(node: Node, d: _Dirs, only: int | None, counter: list[int]
            ) -> tuple[np.ndarray, np.ndarray]:
    """Response and throughput of ``node`` under a direct light (:func:`combine`).

    ``only``: keep the response of that leaf alone (depth-first index; ``counter`` counts the
    leaves visited), the others still give their throughputs (for per-leaf albedos).
    """
    def leaf(lf: Leaf) -> tuple[np.ndarray, np.ndarray]:
        index = counter[0]
        counter[0] += 1
        resp, thr = _leaf_direct(lf, d)
        if only is not None and index != only:
            resp = np.zeros_like(resp)
        return resp, thr

    return combine(node, leaf, d.cos_v)


def _evaluate_sum(lobes: Sequence[GSLobe], wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """f cos(theta_o) of a sum of lobes, as MaterialX GLSL renders it (all lobes at once).

    Parameters
    ----------
    lobes : sequence of GSLobe (K lobes, C channels each)
    wi : (..., 3) unit vectors   direction to the viewer (MaterialX V), local frame, z = normal
    wo : (..., 3) unit vectors   direction to the light (MaterialX L); broadcasts with ``wi``

    Returns
    -------
    (..., C) ndarray   0 where either direction is below the horizon.
    """
    c0, c90, p, a, retro, wt = _params(lobes)
    wi = np.asarray(wi, dtype=float)[..., None, :]          # (..., 1, 3)
    wo = np.asarray(wo, dtype=float)[..., None, :]
    v = np.where(retro[:, None], wi * np.array([-1.0, -1.0, 1.0]), wi)  # (..., K, 3)
    h = v + wo
    n = np.linalg.norm(h, axis=-1, keepdims=True)
    h = np.divide(h, n, out=np.zeros_like(h), where=n > 0)
    cos_v = np.clip(v[..., 2], EPS, 1.0)
    cos_l = np.clip(wo[..., 2], EPS, 1.0)
    cos_vh = np.clip(np.sum(v * h, axis=-1), EPS, 1.0)
    f = schlick(cos_vh, c0, c90, p)                          # (..., K, C)
    d = _ndf(h[..., 2], a)
    g = _g2(cos_l, cos_v, a)
    comp = compensation(cos_v, a, f)
    resp = (wt * d * g / (4.0 * cos_v))[..., None] * f * comp
    up = ((wi[..., 2] > 0) & (wo[..., 2] > 0))[..., None]
    return np.where(up, resp, 0.0).sum(axis=-2)


# ---------------------------------------------------------------------------------------------
# Quadrature of a GGX lobe's reflected hemisphere in the space of visible normals.
# ---------------------------------------------------------------------------------------------

@functools.lru_cache(maxsize=8)
def _gauss01(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1] (cached, read-only)."""
    x, w = np.polynomial.legendre.leggauss(n)
    x, w = 0.5 * (x + 1.0), 0.5 * w
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


def _cap_point(mu: np.ndarray, sin_v: np.ndarray, vx: np.ndarray, vz: np.ndarray, a: np.ndarray,
               t: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """V.H and N.L for the cap point (t, phi) of the VNDF construction (see vndf_quadrature)."""
    st = np.sin(t)
    hx = (st * np.cos(phi) + vx) * a
    hy = st * np.sin(phi) * a
    hz = np.maximum(np.cos(t) + vz, 0.0)
    hn = np.sqrt(hx * hx + hy * hy + hz * hz)
    hn = np.where(hn > 0, hn, 1.0)
    vdh = (sin_v * hx + mu * hz) / hn
    return vdh, 2.0 * vdh * hz / hn - mu


def vndf_quadrature(cos_v: np.ndarray, alpha: np.ndarray | float, n_phi: int = 16,
                    n_t: int = 16, under: Leaf | None = None, retro: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Deterministic quadrature nodes for integrals of a GGX lobe over reflected directions.

    For a view direction V = (sqrt(1 - mu^2), 0, mu), maps a grid of the VNDF construction's
    spherical cap (Dupuy & Benyoub 2023, the one MaterialX samples with) to microfacet normals H
    and reflected directions L = reflect(V, H). Then

        integral  phi(V.H) D(H) G2(L, V) / (4 N.V) dL  =  sum_q  w_q phi(x_q)

    with x_q = V.H and w_q = (cap measure) * G2 / G1(V), because the VNDF reflection density is
    D G1(V) / (4 N.V). The cap is uniform in z = cos t on (-V'.z, 1]; for each azimuth (midpoints
    on [0, pi], doubled by the symmetry about the plane of incidence) the polar angle t is
    integrated with Gauss-Legendre up to where L crosses the horizon (found by bisection, so the
    integrand is smooth on the panel), in two panels: the last ~6 alpha before the cap's rim,
    where H sweeps the whole GGX tail within a tiny angle, get half the nodes.
    Accuracy (default 16 x 16 nodes, against 256 x 256): better than 1e-3 absolute on albedos
    for alpha in [1e-4, 1] up to 85 deg incidence, 2e-3 up to 89 deg (the horizon kink).

    With ``under`` (a neutral leaf, e.g. the coat's :class:`DielectricBsdf`), each weight is
    also multiplied by that leaf's throughput at the node's (V, L) (its channel mean), so the
    integrals are those of a lobe under ``Layer(under, lobe)`` as MaterialX evaluates it; the
    throughput depends on L (through V.H in the compensation), not on the lobe's colours.
    ``retro`` (M,) bool marks rows of a retroreflective lobe (its L mirrored for the throughput).

    Parameters
    ----------
    cos_v : (M,) array   N.V, in (0, 1]
    alpha : float or (M,) array   GGX roughness
    n_phi, n_t : int   azimuths on [0, pi] and polar nodes (Q = n_phi * n_t nodes)
    under : Leaf or None   the node layered above the lobe
    retro : (M,) bool array or None

    Returns
    -------
    x : (M, Q) V.H, clamped to [1e-8, 1]
    w : (M, Q) weights (G2 height-correlated as in MaterialX)
    cos_l : (M, Q) N.L of the reflected direction
    """
    cap = _vndf_cap(cos_v, alpha, n_phi, n_t)
    mu, a, lz = cap.mu, cap.a, cap.lz
    x = np.clip(cap.vdh, EPS, 1.0)
    cos_l = np.clip(lz, EPS, 1.0)
    a2 = a * a
    lam_v = 0.5 * (np.sqrt(1.0 + a2 * (1.0 - mu * mu) / (mu * mu)) - 1.0)
    lam_l = 0.5 * (np.sqrt(1.0 + a2 * (1.0 - cos_l * cos_l) / (cos_l * cos_l)) - 1.0)
    # MaterialX's G2 is exactly the height-correlated form 1 / (1 + Lambda_V + Lambda_L).
    w = np.where(lz > 0, cap.w * (1.0 + lam_v) / (1.0 + lam_v + lam_l), 0.0)
    if under is not None:
        w = w * _throughput_at_nodes(under, cap, retro)
    m = mu.shape[0]
    return x.reshape(m, -1), w.reshape(m, -1), cos_l.reshape(m, -1)


def _throughput_at_nodes(under: Leaf, cap: _Cap, retro: np.ndarray | None) -> np.ndarray:
    """Channel mean of ``under``'s throughput at each cap node's (V, L), (M, P, T).

    For a forward lobe L = reflect(V, H) has half vector H, so the V.H the throughput's
    compensation sees is the node's own; only retroreflective rows (L mirrored) and leaves
    other than a dielectric need the directions built.
    """
    flipped = None if retro is None else np.asarray(retro, dtype=bool).reshape(-1)
    if isinstance(under, DielectricBsdf) and (flipped is None or not flipped.any()):
        a = float(np.clip(under.alpha, EPS, 1.0))
        f = fresnel_dielectric(np.clip(cap.vdh, EPS, 1.0), np.asarray(under.ior, dtype=float))
        ea, eb = ess_split(cap.mu, a)
        comp = 1.0 + f * (1.0 - (ea + eb)) / (ea + eb)
        return np.where(under.weight < EPS, 1.0,
                        1.0 - under.weight * (ior_to_f0(under.ior) * ea + eb) * comp)
    sin_v = np.sqrt(np.maximum(1.0 - cap.mu * cap.mu, 0.0))
    v = np.stack([sin_v, np.zeros_like(sin_v), cap.mu], axis=-1)            # (M, 1, 1, 3)
    wo = 2.0 * cap.vdh[..., None] * cap.h - v
    if flipped is not None:
        flip = np.where(flipped[:, None, None, None], -1.0, 1.0)
        wo = wo * np.concatenate([flip, flip, np.ones_like(flip)], axis=-1)
    _, thr = _leaf_direct(under, _Dirs.of(v, wo))
    return thr.mean(axis=-1)


class _Cap(NamedTuple):
    """Nodes of the VNDF cap (:func:`vndf_quadrature`), each (M, P, T) or broadcasting to it."""

    mu: np.ndarray       # N.V (M, 1, 1)
    a: np.ndarray        # alpha (M, 1, 1)
    h: np.ndarray        # microfacet normals (M, P, T, 3)
    vdh: np.ndarray      # V.H
    lz: np.ndarray       # N.L of L = reflect(V, H) (may be <= 0 on no node but at the rim)
    w: np.ndarray        # cap measure (sums to 1 over the cap, both halves)


def _vndf_cap(cos_v: np.ndarray, alpha: np.ndarray | float, n_phi: int, n_t: int) -> _Cap:
    """The cap grid of :func:`vndf_quadrature` for views V = (sqrt(1 - mu^2), 0, mu)."""
    mu = np.clip(np.asarray(cos_v, dtype=float), EPS, 1.0).reshape(-1)[:, None, None]
    a = np.clip(np.broadcast_to(np.asarray(alpha, dtype=float).reshape(-1), (mu.shape[0],)),
                EPS, 1.0)[:, None, None]
    sin_v = np.sqrt(np.maximum(1.0 - mu * mu, 0.0))
    # View in the unit-roughness configuration.
    vx, vz = sin_v * a, mu
    nv = np.sqrt(vx * vx + vz * vz)
    vx, vz = vx / nv, vz / nv
    t_max = np.arccos(-vz)                                             # the cap's rim
    phi = (np.pi * (np.arange(n_phi) + 0.5) / n_phi)[None, :, None]    # (1, P, 1)
    # Horizon crossing along each azimuth: L.z(t) > 0 near the pole, bisect where it changes.
    lo = np.zeros(mu.shape[:1] + (n_phi, 1))
    hi = np.broadcast_to(t_max, lo.shape).copy()
    _, lz_rim = _cap_point(mu, sin_v, vx, vz, a, hi, phi)
    crosses = lz_rim < 0
    lz_lo = np.ones_like(lo)
    lz_hi = np.where(crosses, lz_rim, -1.0)
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        _, lz = _cap_point(mu, sin_v, vx, vz, a, mid, phi)
        up = lz > 0
        lo, lz_lo = np.where(up, mid, lo), np.where(up, lz, lz_lo)
        hi, lz_hi = np.where(up, hi, mid), np.where(up, lz_hi, lz)
    # One false-position step on the bracket (width t_max / 4096): error ~ 1e-8 rad.
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.clip(lz_lo / (lz_lo - lz_hi), 0.0, 1.0)
    t_top = np.where(crosses, lo + np.nan_to_num(frac) * (hi - lo), t_max)
    t_split = t_top - np.minimum(6.0 * a, 0.5 * t_top)
    tau, wt = _gauss01(n_t // 2)
    t = np.concatenate([t_split * tau, t_split + (t_top - t_split) * tau], axis=-1)   # (M,P,T)
    dt = np.concatenate([np.broadcast_to(t_split * wt, t_split.shape[:2] + (tau.size,)),
                         (t_top - t_split) * wt], axis=-1)
    vdh, lz = _cap_point(mu, sin_v, vx, vz, a, t, phi)
    st = np.sin(t)
    h = np.stack([(st * np.cos(phi) + vx) * a, st * np.sin(phi) * a,
                  np.maximum(np.cos(t) + vz, 0.0) + 0.0 * t], axis=-1)
    hn = np.linalg.norm(h, axis=-1, keepdims=True)
    h = h / np.where(hn > 0, hn, 1.0)
    # Cap measure: uniform in z over a (1 + V'.z) long interval, 2 pi in azimuth (P midpoints
    # on [0, pi] each stand for 2 pi / (2 P)... doubled by symmetry: weight 1 / P per azimuth).
    w = dt * np.sin(t) / (1.0 + vz) / n_phi
    return _Cap(mu, a, h, vdh, lz, w)


def schlick_moments(x: np.ndarray, w: np.ndarray, exponent: np.ndarray | float) -> np.ndarray:
    """Moments of a lobe's directional albedo over its quadrature, for the energy model of ``fit``.

    The albedo of a lobe with Schlick weight F = c0 (1 - s) + c90 s, s = (1 - V.H)^p, is

        E(mu) = c0 m0 + c90 m1 + k(mu) (c0^2 m2 + 2 c0 c90 m3 + c90^2 m4),   k = (1 - Ess) / Ess

    (:func:`energy_from_moments`), with m0..m4 the integrals of (1-s), s, (1-s)^2, s(1-s), s^2
    against D G2 / (4 N.V) dL.

    Parameters
    ----------
    x, w : (..., Q) ndarray   V.H and weights of the quadrature nodes (:func:`vndf_quadrature`)
    exponent : float or ndarray   p, broadcasting against ``x``

    Returns
    -------
    (..., 5) ndarray   m0..m4.
    """
    s = np.power(1.0 - x, exponent)
    t = 1.0 - s
    return np.stack([(w * t).sum(-1), (w * s).sum(-1), (w * t * t).sum(-1),
                     (w * s * t).sum(-1), (w * s * s).sum(-1)], axis=-1)


def albedo(net: Network | Sequence[GSLobe], cos_theta: np.ndarray, n_phi: int = 16,
           n_t: int = 16) -> np.ndarray:
    """Directional albedo (..., C) of the network at view cosines ``cos_theta`` (...), in (0, 1].

    The integral over light directions of :func:`evaluate` (MaterialX's direct-light path). Each
    leaf's response, scaled by the throughputs above it, is integrated on nodes adapted to that
    leaf (:func:`leaf_directions`); the sum over leaves is the albedo. A sequence of GSLobe
    (their sum) takes a faster path with the same nodes (:func:`vndf_quadrature`).
    """
    if not isinstance(net, Network):
        if not any(lb.alpha_view is not None for lb in net):
            return _albedo_sum(net, cos_theta, n_phi, n_t)
        net = Network.sum_of(net)
    if isinstance(net.root, DielectricBsdf):   # alone: its own cap nodes, no directions
        lb = net.root
        mu = np.asarray(cos_theta, dtype=float)
        x, w, _ = vndf_quadrature(mu.reshape(-1), lb.alpha, n_phi, n_t)
        f = fresnel_dielectric(x, np.asarray(lb.ior, dtype=float))
        comp = compensation(mu.reshape(-1)[:, None], lb.alpha, f[..., None])[..., 0]
        e = lb.weight * (w * f * comp).sum(-1) if lb.weight >= EPS else 0.0 * mu.reshape(-1)
        return e.reshape(mu.shape + (1,))
    return leaf_albedos(net, cos_theta, n_phi, n_t).sum(axis=0)


def leaf_albedos(net: Network, cos_theta: np.ndarray, n_phi: int = 16, n_t: int = 16
                 ) -> np.ndarray:
    """Albedo of each leaf as it reaches the viewer (under the layers above it), (K, ..., C)."""
    mu = np.clip(np.asarray(cos_theta, dtype=float), EPS, 1.0)
    flat = mu.reshape(-1)
    wi = np.stack([np.sqrt(1.0 - flat * flat), np.zeros_like(flat), flat], axis=-1)[:, None, :]
    out = []
    for k, leaf in enumerate(net.leaves):
        wo, dw = leaf_directions(leaf, flat, n_phi, n_t)
        resp, _ = _direct(net.root, _Dirs.of(wi, wo), k, [0])
        out.append(np.einsum("mqc,mq->mc", resp, dw))
    c = max(o.shape[-1] for o in out)
    return np.stack([np.broadcast_to(o, o.shape[:-1] + (c,)) for o in out]).reshape(
        (len(out),) + mu.shape + (c,))


def leaf_directions(leaf: Leaf, cos_v: np.ndarray, n_phi: int = 16, n_t: int = 16
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Light directions (M, Q, 3) and solid-angle weights (M, Q) adapted to one leaf's lobe.

    For views V = (sqrt(1 - mu^2), 0, mu): microfacet leaves use the VNDF cap of
    :func:`vndf_quadrature` (weights: cap measure / VNDF reflection density D G1(V) / (4 N.V));
    a retroreflective lobe the same nodes mirrored; diffuse leaves a cosine-graded grid
    (u = cos^2 theta_l by Gauss-Legendre, azimuth midpoints). Azimuths cover [0, pi] with doubled
    weights: every node of the network is isotropic, so the integrands are symmetric about the
    plane of incidence. Directions below the horizon have weight 0.
    """
    mu = np.clip(np.asarray(cos_v, dtype=float), EPS, 1.0).reshape(-1)
    if isinstance(leaf, OrenNayarBsdf):
        u, wu = _gauss01(n_t)
        ph = np.pi * (np.arange(n_phi) + 0.5) / n_phi
        cl = np.sqrt(u)[None, :]
        sl = np.sqrt(1.0 - u)[None, :]
        wo = np.stack([sl * np.cos(ph)[:, None], sl * np.sin(ph)[:, None],
                       np.broadcast_to(cl, (n_phi, n_t))], axis=-1).reshape(-1, 3)
        dw = np.broadcast_to((2.0 * np.pi / n_phi) * wu / (2.0 * cl), (n_phi, n_t)).reshape(-1)
        return (np.broadcast_to(wo, (mu.size,) + wo.shape),
                np.broadcast_to(dw, (mu.size, dw.size)))
    cap = _vndf_cap(mu, leaf.alpha_at(mu) if isinstance(leaf, GSLobe) else leaf.alpha, n_phi, n_t)
    sin_v = np.sqrt(np.maximum(1.0 - cap.mu * cap.mu, 0.0))
    v = np.stack([sin_v, np.zeros_like(sin_v), cap.mu], axis=-1)         # (M, 1, 1, 3)
    wo = 2.0 * cap.vdh[..., None] * cap.h - v
    a2 = cap.a * cap.a
    lam_v = 0.5 * (np.sqrt(1.0 + a2 * (1.0 - cap.mu ** 2) / cap.mu ** 2) - 1.0)
    pdf = _ndf(cap.h[..., 2], cap.a) / (1.0 + lam_v) / (4.0 * cap.mu)
    with np.errstate(divide="ignore", invalid="ignore"):
        dw = np.where((cap.lz > 0) & (pdf > 0), cap.w / pdf, 0.0)
    if isinstance(leaf, GSLobe) and leaf.retro:
        wo = wo * np.array([-1.0, -1.0, 1.0])
    m = mu.size
    return wo.reshape(m, -1, 3), dw.reshape(m, -1)


def _albedo_sum(lobes: Sequence[GSLobe], cos_theta: np.ndarray, n_phi: int = 16, n_t: int = 16
                ) -> np.ndarray:
    """Directional albedo (..., C) of a sum of lobes at view cosines ``cos_theta`` (...).

    Integrates each lobe (compensation included) with its own VNDF quadrature and sums them,
    all lobes in one vectorised pass; a retroreflective lobe has the same albedo as its mirror
    twin (the flip is an isometry of the hemisphere).
    """
    c0, c90, p, a, _, wt = _params(lobes)
    mu = np.asarray(cos_theta, dtype=float)
    flat = mu.reshape(-1)
    k, m = a.size, flat.size
    x, w, _ = vndf_quadrature(np.tile(flat, k), np.repeat(a, m), n_phi, n_t)   # (K*M, Q)
    mom = schlick_moments(x.reshape(k, m, -1), w.reshape(k, m, -1), p[:, None, None])  # (K,M,5)
    kk = (1.0 - (e := ess_analytic(flat[None, :], a[:, None]))) / e              # (K, M)
    out = (wt[:, None, None] * energy_from_moments(mom, kk, c0[:, None, :], c90[:, None, :])).sum(0)
    return out.reshape(mu.shape + (-1,))


def energy_from_moments(mom: np.ndarray, k: np.ndarray, c0: np.ndarray, c90: np.ndarray
                        ) -> np.ndarray:
    """Lobe albedo from :func:`schlick_moments`: c0 m0 + c90 m1 + k (c0^2 m2 + 2 c0 c90 m3
    + c90^2 m4), for node weight 1 (multiply by the weight).

    mom : (..., 5); k : (...) = (1 - Ess) / Ess; c0, c90 : (..., C). Returns (..., C).
    """
    m = [mom[..., i, None] for i in range(5)]
    kk = k[..., None]
    return c0 * m[0] + c90 * m[1] + kk * (c0 * c0 * m[2] + 2.0 * c0 * c90 * m[3] + c90 * c90 * m[4])
