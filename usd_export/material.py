"""What both writers write for one material: its nodes, named, and the textures of its inputs.

The exported network (``usd_export.network``) is a tree: leaves are BSDF nodes with a MaterialX
``category`` and ``inputs()``; ``Layer(top, base)`` is ``ND_layer_bsdf``; ``Add(parts)`` a chain
of two-input ``ND_add_bsdf`` nodes. :func:`written_nodes` walks it once, depth first (a layer's
top before its base, parts in order, each node after the nodes it reads), and names every node:

* leaves ``lobe0``, ``lobe1``, ... in the order of ``Network.leaves``;
* layers ``layer0``, ``layer1``, ... and adds ``sum0``, ``sum1``, ... in the order written;
* a view scale (``Scale``, :func:`view_nodes`) ``view<i>_...``, ending in ``view<i>_out``, and
  once per material what the scales share: the geometry (``view_normal``, ``view_direction``,
  ``view_dot``, ``view_d``) and the hinges of each knot set (``knots<j>_knot<k>``,
  ``knots<j>_hinge<k>``, :func:`hinge_nodes`, written before the nodes that read them);
* a lobe's roughness curve (``GSLobe.alpha_view``, :func:`roughness_nodes`) ``lobe<i>_alpha_...``,
  ending in ``lobe<i>_alpha_out`` (a ``combine2``) that the lobe's ``roughness`` reads; it uses
  the hinges of the knots it shares with a view scale.

The names depend only on the tree's shape, so two materials of one topology have the same node
names (what a bake needs: its texture maps are keyed by node and input name). Both writers use
this walk, so the ``.mtlx`` nodes and the USD shader prims have the same names.

A texture replaces one input's constant: :class:`TextureRef` names an image file (a path
relative to the written document) and the channel to read. :func:`check_textures` checks a
mapping ``{(node_name, input_name): TextureRef}`` against the network (and the preview inputs,
``PREVIEW_NODE``), naming the field of anything wrong.
"""

from __future__ import annotations

import posixpath
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

from usd_export.network import Add, GSLobe, Input, Layer, Network, Scale, Value
from usd_export.view import ViewScale

__all__ = [
    "CHANNELS",
    "PREVIEW_INPUTS",
    "PREVIEW_NODE",
    "BsdfLeaf",
    "MaterialSpec",
    "PreviewParams",
    "TextureRef",
    "WrittenNode",
    "check_textures",
    "hinge_nodes",
    "node_inputs",
    "preview_params",
    "roughness_nodes",
    "view_nodes",
    "written_nodes",
]

#: Channels a :class:`TextureRef` may read: one of the file's first four channels (in the file's
#: order, named as RGBA: "R" is the first), or its first three as a colour.
CHANNELS = ("R", "G", "B", "A", "RGB")
#: Name of the UsdPreviewSurface shader (USD only) and the inputs a texture may drive there.
PREVIEW_NODE = "PreviewSurface"
PREVIEW_INPUTS: dict[str, str] = {"diffuseColor": "color3", "specularColor": "color3",
                                  "roughness": "float"}
#: Lobes rougher than this (GGX alpha), retroreflective lobes and lobes without a GGX
#: roughness (diffuse, sheen) go to the preview's diffuse term.
PREVIEW_DIFFUSE_ALPHA = 0.5
#: MaterialX types a texture can drive, and the channels each accepts.
_TEXTURABLE = {"float": ("R", "G", "B", "A"), "vector2": ("R", "G", "B", "A"),
               "color3": CHANNELS}


class BsdfLeaf(Protocol):
    """A leaf of the network: one pbrlib BSDF node (``usd_export.network``'s leaf classes)."""

    category: ClassVar[str]

    def inputs(self) -> tuple[Input, ...]: ...


@dataclass(frozen=True, slots=True)
class TextureRef:
    """An image that drives one node input.

    path : str      the file, relative to the written document or layer, with "/" separators
                    (an OpenEXR file: the values are linear data and are read raw, without a
                    colour transform)
    channel : str   which of the file's channels: "R", "G", "B" or "A" (the first to fourth
                    channel, whatever the file calls them) for any texturable input, or "RGB"
                    (the first three) for a ``color3`` input. A one-channel map drives a colour
                    as grey and a ``vector2`` roughness as (alpha, alpha).
    """

    path: str
    channel: str = "R"

    def __post_init__(self) -> None:
        p = self.path
        if not isinstance(p, str) or not p or "\\" in p or posixpath.isabs(p) or ":" in p:
            raise ValueError(f"texture path: must be a relative path with '/' separators, "
                             f"got {p!r}")
        if self.channel not in CHANNELS:
            raise ValueError(f"texture channel: must be one of {', '.join(CHANNELS)}, "
                             f"got {self.channel!r}")


@dataclass(frozen=True, slots=True)
class WrittenNode:
    """One node as written: its unique ``name``, MaterialX ``category``, its value inputs, its
    connected inputs (input name, name of the node it reads) and its output ``type`` (BSDF for
    the tree; float, vector3 or color3 for the view scale's nodes)."""

    name: str
    category: str
    inputs: tuple[Input, ...]
    links: tuple[tuple[str, str], ...] = ()
    type: str = "BSDF"


#: The view scales' shared nodes: ``view_d`` = clamp(dot(normal, viewdirection), -1, 0) is -N.V
#: (MaterialX's view direction points from the viewer to the surface; both in world space).
_VIEW_GEOMETRY = (
    WrittenNode("view_normal", "normal", (("space", "string", "world"),), type="vector3"),
    WrittenNode("view_direction", "viewdirection", (("space", "string", "world"),),
                type="vector3"),
    WrittenNode("view_dot", "dotproduct", (), (("in1", "view_normal"), ("in2", "view_direction")),
                type="float"),
    WrittenNode("view_d", "clamp", (("low", "float", -1.0), ("high", "float", 0.0)),
                (("in", "view_dot"),), type="float"),
)


def hinge_nodes(knots: tuple[float, ...], prefix: str) -> tuple[WrittenNode, ...]:
    """``<prefix>_hinge<k>`` = max(view_d + x_k, 0) = max(x_k - N.V, 0) for each knot x_k (written
    once per material and knot set: the scales of one material share them)."""
    out: list[WrittenNode] = []
    for k, x in enumerate(knots):
        out += [
            WrittenNode(f"{prefix}_knot{k}", "add", (("in2", "float", float(x)),),
                        (("in1", "view_d"),), type="float"),
            WrittenNode(f"{prefix}_hinge{k}", "max", (("in2", "float", 0.0),),
                        (("in1", f"{prefix}_knot{k}"),), type="float"),
        ]
    return tuple(out)


def _curve_nodes(view: ViewScale, prefix: str, hinges: Sequence[str], mtype: str
                 ) -> list[WrittenNode]:
    """g = (c0 + (-c1) d) + sum_k b_k hinge_k with d = -N.V, by ``<prefix>_sum<k>`` =
    ``<prefix>_sum<k-1>`` + ``<prefix>_term<k>``, then ``<prefix>_low`` = clamp(g, 0, 1);
    ``hinges`` the hinge node of each knot. ``mtype`` "color3" (the curve's colours) or "float"
    (its first channel)."""

    def val(c: tuple[float, ...]) -> Value:
        return c if mtype == "color3" else float(c[0])

    p = prefix
    out = [
        WrittenNode(f"{p}_linear", "multiply",
                    (("in1", mtype, val(tuple(-v for v in view.c1))),),
                    (("in2", "view_d"),), type=mtype),
        WrittenNode(f"{p}_sum0", "add", (("in2", mtype, val(view.c0)),),
                    (("in1", f"{p}_linear"),), type=mtype),
    ]
    for k, b in enumerate(view.b):
        out += [
            WrittenNode(f"{p}_term{k}", "multiply", (("in1", mtype, val(b)),),
                        (("in2", hinges[k]),), type=mtype),
            WrittenNode(f"{p}_sum{k + 1}", "add", (),
                        (("in1", f"{p}_sum{k}"), ("in2", f"{p}_term{k}")), type=mtype),
        ]
    unit = (("low", "float", 0.0), ("high", "float", 1.0))
    out.append(WrittenNode(f"{p}_low", "clamp", unit, (("in", f"{p}_sum{len(view.knots)}"),),
                           type=mtype))
    return out


def roughness_nodes(curve: ViewScale, prefix: str, hinges: Sequence[str]
                    ) -> tuple[WrittenNode, ...]:
    """The nodes of a lobe's roughness alpha(N.V) = clamp(g, 0, 1) (``GSLobe.alpha_view``; g as
    in :func:`view_nodes`, grey, written as floats), named ``<prefix>_...``; the last one,
    ``<prefix>_out``, the ``combine2`` (alpha, alpha) the lobe's ``roughness`` reads."""
    out = _curve_nodes(curve, prefix, hinges, "float")
    low = out[-1].name
    out.append(WrittenNode(f"{prefix}_out", "combine2", (), (("in1", low), ("in2", low)),
                           type="vector2"))
    return tuple(out)


def view_nodes(view: ViewScale, bsdf: str, prefix: str, hinges: Sequence[str]
               ) -> tuple[WrittenNode, ...]:
    """The nodes of ``bsdf`` times g(N.V) (:mod:`usd_export.view`), named ``<prefix>_...``, the
    last one the product; they read ``view_d`` (``_VIEW_GEOMETRY``) and ``hinges``, the hinge
    node of each knot (:func:`hinge_nodes`), written once per material.

    g = (c0 + (-c1) d) + sum_k b_k hinge_k with d = -N.V, by ``<prefix>_sum<k>`` =
    ``<prefix>_sum<k-1>`` + ``<prefix>_term<k>``. MaterialX's ``multiply`` of a BSDF by a
    colour clamps the colour to [0, 1] (``mx_multiply_bsdf_color3.glsl``), so a scale
    ``above_one`` is ``multiply(bsdf, clamp(g, 0, 1)) + multiply(bsdf, clamp(g - 1, 0, 1))``
    (exact for g in [0, 2] whether a renderer clamps there or not), else
    ``multiply(bsdf, clamp(g, 0, 1))``."""
    p = prefix
    out = _curve_nodes(view, p, hinges, "color3")
    g = f"{p}_sum{len(view.knots)}"
    unit = (("low", "float", 0.0), ("high", "float", 1.0))
    if not view.above_one:
        out.append(WrittenNode(f"{p}_out", "multiply", (), (("in1", bsdf), ("in2", f"{p}_low"))))
        return tuple(out)
    out += [
        WrittenNode(f"{p}_excess", "subtract", (("in2", "float", 1.0),), (("in1", g),),
                    type="color3"),
        WrittenNode(f"{p}_high", "clamp", unit, (("in", f"{p}_excess"),), type="color3"),
        WrittenNode(f"{p}_bsdf_low", "multiply", (), (("in1", bsdf), ("in2", f"{p}_low"))),
        WrittenNode(f"{p}_bsdf_high", "multiply", (), (("in1", bsdf), ("in2", f"{p}_high"))),
        WrittenNode(f"{p}_out", "add", (), (("in1", f"{p}_bsdf_low"), ("in2", f"{p}_bsdf_high"))),
    ]
    return tuple(out)


def written_nodes(network: Network) -> tuple[tuple[WrittenNode, ...], str]:
    """Every node of ``network`` in the order written, and the name of the root node."""
    out: list[WrittenNode] = []
    counts = {"lobe": 0, "layer": 0, "sum": 0, "view": 0, "knots": 0}
    hinge_of: dict[float, str] = {}  # knot -> its hinge node, over every knot set written

    def new(prefix: str) -> str:
        name = f"{prefix}{counts[prefix]}"
        counts[prefix] += 1
        return name

    def hinges(knots: tuple[float, ...]) -> list[str]:
        """The hinge node of each knot; the view geometry and a new set for knots not written."""
        if not hinge_of:
            out.extend(_VIEW_GEOMETRY)
        missing = tuple(x for x in knots if x not in hinge_of)
        if missing:
            prefix = new("knots")
            out.extend(hinge_nodes(missing, prefix))
            hinge_of.update({x: f"{prefix}_hinge{k}" for k, x in enumerate(missing)})
        return [hinge_of[x] for x in knots]

    def walk(node: Any) -> str:
        if isinstance(node, Scale):
            names = hinges(node.view.knots)
            child = walk(node.child)
            out.extend(view_nodes(node.view, child, new("view"), names))
            return out[-1].name
        if isinstance(node, Layer):
            top, base = walk(node.top), walk(node.base)
            name = new("layer")
            out.append(WrittenNode(name, "layer", (), (("top", top), ("base", base))))
            return name
        if isinstance(node, Add):
            prev = walk(node.parts[0])
            for part in node.parts[1:]:
                nxt = walk(part)
                name = new("sum")
                out.append(WrittenNode(name, "add", (), (("in1", prev), ("in2", nxt))))
                prev = name
            return prev
        leaf: BsdfLeaf = node
        name = new("lobe")
        if isinstance(leaf, GSLobe) and leaf.alpha_view is not None:
            curve = roughness_nodes(leaf.alpha_view, f"{name}_alpha",
                                    hinges(leaf.alpha_view.knots))
            out.extend(curve)
            inputs = tuple(i for i in leaf.inputs() if i[0] != "roughness")
            out.append(WrittenNode(name, leaf.category, inputs, (("roughness", curve[-1].name),)))
            return name
        out.append(WrittenNode(name, leaf.category, tuple(leaf.inputs())))
        return name

    root = walk(network.root)
    return tuple(out), root


def node_inputs(network: Network) -> list[tuple[str, str, str, Value]]:
    """``(node_name, input_name, type, value)`` of every value input, in the order written."""
    nodes, _ = written_nodes(network)
    return [(n.name, name, mtype, value) for n in nodes for name, mtype, value in n.inputs]


@dataclass(frozen=True)
class PreviewParams:
    """UsdPreviewSurface inputs (specular workflow)."""

    diffuse: tuple[float, float, float]
    specular: tuple[float, float, float]
    roughness: float


def _unit(v: float) -> float:
    """``v`` rounded to 6 decimals and clamped to [0, 1]."""
    return float(min(max(round(v, 6), 0.0), 1.0))


def _ggx_alpha(leaf: BsdfLeaf) -> float | None:
    """The leaf's GGX alpha if it is a forward microfacet lobe (else None: it looks matte)."""
    ins = {name: (mtype, value) for name, mtype, value in leaf.inputs()}
    if ins.get("retroreflective", ("", False))[1] is True:
        return None
    mtype, value = ins.get("roughness", ("", 0.0))
    if mtype != "vector2" or not isinstance(value, tuple):
        return None
    return float(sum(value) / len(value))


def preview_params(leaves: Sequence[BsdfLeaf], normal_albedo: Sequence[Sequence[float]]
                   ) -> PreviewParams:
    """Best single-lobe approximation for UsdPreviewSurface (specular workflow).

    ``normal_albedo`` is each leaf's RGB directional albedo at normal incidence, as it reaches
    the viewer (under a layer: after the top's throughput). The forward GGX lobes with alpha
    <= ``PREVIEW_DIFFUSE_ALPHA`` become one specular lobe: specularColor = their summed albedo,
    roughness = sqrt(energy-weighted alpha) (UsdPreviewSurface squares it; 0.5 ** 0.5 without
    such a lobe). The other leaves (rougher, retroreflective, diffuse, sheen) become
    diffuseColor: their summed albedo. Colours clamped to [0, 1]. Lossy by construction.
    """
    spec = [0.0, 0.0, 0.0]
    diff = [0.0, 0.0, 0.0]
    wsum = asum = 0.0
    for leaf, e in zip(leaves, normal_albedo, strict=True):
        alpha = _ggx_alpha(leaf)
        sharp = alpha is not None and alpha <= PREVIEW_DIFFUSE_ALPHA
        target = spec if sharp else diff
        for c in range(3):
            target[c] += float(e[c])
        if sharp and alpha is not None:
            w = sum(float(v) for v in e) / 3.0
            wsum += w
            asum += w * alpha
    alpha_mean = asum / wsum if wsum > 0 else 0.5
    d0, d1, d2 = (_unit(v) for v in diff)
    s0, s1, s2 = (_unit(v) for v in spec)
    return PreviewParams((d0, d1, d2), (s0, s1, s2), _unit(alpha_mean ** 0.5))


@dataclass(frozen=True)
class MaterialSpec:
    """One material to write.

    name : str                  valid and unique (``usd_export.names.unique_names``)
    network : Network           the tree of BSDF nodes
    provenance : mapping        the provenance record (docs/export.md; JSON-able values)
    preview : PreviewParams     the UsdPreviewSurface fallback (USD only; None: from nothing,
                                black with roughness sqrt(0.5))
    textures : mapping          ``{(node_name, input_name): TextureRef}``: inputs read from
                                images instead of their constants (:func:`check_textures`)
    """

    name: str
    network: Network
    provenance: Mapping[str, Any]
    preview: PreviewParams | None = None
    textures: Mapping[tuple[str, str], TextureRef] = field(default_factory=dict)


def check_textures(network: Network, textures: Mapping[tuple[str, str], TextureRef] | None,
                   name: str = "") -> dict[tuple[str, str], tuple[str, TextureRef]]:
    """``{(node, input): (MaterialX type, TextureRef)}`` of ``textures``, checked.

    Keys must name a value input of ``network`` (``node_inputs``) of type float, vector2 or
    color3, or a preview input (``(PREVIEW_NODE, "diffuseColor" | "specularColor" |
    "roughness")``); "RGB" only for a colour, and for the preview's colours only "RGB".
    Raises ValueError naming ``textures`` and the key.
    """
    if not textures:
        return {}
    types = {(n, i): t for n, i, t, _ in node_inputs(network)}
    types.update({(PREVIEW_NODE, i): t for i, t in PREVIEW_INPUTS.items()})
    where = f" of material {name!r}" if name else ""
    out: dict[tuple[str, str], tuple[str, TextureRef]] = {}
    for key in sorted(textures):
        ref = textures[key]
        if not isinstance(ref, TextureRef):
            raise ValueError(f"textures[{key!r}]: must be a TextureRef, got {type(ref).__name__}")
        if key not in types:
            raise ValueError(f"textures[{key!r}]: no such input{where}; inputs: "
                             + ", ".join(f"{n}.{i}" for n, i in sorted(types)))
        mtype = types[key]
        allowed = _TEXTURABLE.get(mtype, ())
        if key[0] == PREVIEW_NODE:   # UsdUVTexture: rgb to a colour, one channel to a float
            allowed = ("RGB",) if mtype == "color3" else ("R", "G", "B", "A")
        if ref.channel not in allowed:
            raise ValueError(f"textures[{key!r}]: a {mtype} input cannot read channel "
                             f"{ref.channel!r}" + (f" (use one of {', '.join(allowed)})"
                                                   if allowed else " (not texturable)"))
        out[key] = (mtype, ref)
    return out
