"""A baked material read back as a MaterialX consumer reads it: the ``.mtlx`` network, its
``image`` nodes and the OpenEXR maps they name, looked up per shading point.

:func:`read_baked` takes a bake's folder (``OUT/``, whose ``material.mtlx`` it reads) or a
``.mtlx`` file and returns a :class:`BakedMaterial`: the network's tree
(:mod:`usd_export.network` leaves, constants as written) and, for every input connected to an
``image`` node (through ``extract`` and ``convert``, as the writers connect them), the map it
reads. :meth:`BakedMaterial.points` gives every leaf's inputs at a batch of texture
coordinates (u, v) as arrays (:mod:`usd_export.bake.pointwise` evaluates them).

The look-up follows MaterialX's ``image`` node:

* uv (0, 0) is the image's lower-left corner (the MaterialX specification; MaterialXView
  loads images top row first, as OpenEXR stores them, and generates with
  ``fileTextureVerticalFlip``, i.e. ``mx_transform_uv_vflip``: v -> 1 - v). Texel (row r,
  column c) of the file (row 0 at the top) has its centre at u = (c + 0.5) / W,
  v = 1 - (r + 0.5) / H;
* ``filtertype`` linear (the default): bilinear between the four nearest texel centres;
  closest: the texel under (u, v); cubic is refused;
* ``uaddressmode`` / ``vaddressmode``: clamp (what the bake writes: edge texels extend),
  periodic, mirror, or constant (the node's ``default`` outside [0, 1]);
* no ``colorspace`` (or the document's own): texels are the values; another colour space is
  refused, as are ``layer``, ``uv_scale`` / ``uv_offset`` other than the defaults and a
  ``texcoord`` from anything but a ``texcoord`` node of index 0.

Errors are :class:`BakedError` (a ValueError) naming the file and the node or input.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from usd_export.bake.images import ImageError, read_channels
from usd_export.bake.pointwise import LeafPoints, points_of
from usd_export.network import (
    Add,
    DielectricBsdf,
    GSLobe,
    Layer,
    Leaf,
    Network,
    Node,
    OrenNayarBsdf,
)

__all__ = ["MATERIAL_FILE", "BakedError", "BakedMaterial", "MapLookup", "MappedInput",
           "read_baked", "sample_map"]

#: The document a bake writes into its folder.
MATERIAL_FILE = "material.mtlx"
#: Address modes of the image node that are read.
ADDRESS_MODES = ("clamp", "periodic", "mirror", "constant")
#: Colour spaces under which texels are the values (none, or MaterialX's default working space).
RAW_COLORSPACES = ("", "lin_rec709")

#: Evaluated inputs of each leaf category: MaterialX input -> leaf field.
_FIELDS: dict[str, dict[str, str]] = {
    "generalized_schlick_bsdf": {"weight": "weight", "color0": "color0", "color90": "color90",
                                 "exponent": "exponent", "roughness": "alpha",
                                 "retroreflective": "retro"},
    "dielectric_bsdf": {"weight": "weight", "ior": "ior", "roughness": "alpha"},
    "oren_nayar_diffuse_bsdf": {"weight": "weight", "color": "color", "roughness": "roughness"},
}
#: Inputs that must keep their default (the evaluator has no term for them); others refused.
_AT_DEFAULT = ("color82", "tint", "thinfilm_thickness", "thinfilm_ior", "distribution",
               "scatter_mode", "retroreflective", "energy_compensation", "normal", "tangent")
#: Image node inputs that must keep their defaults.
_IMAGE_DEFAULTS = ("layer", "uv_scale", "uv_offset", "framerange", "frameoffset",
                   "frameendaction")
#: Channels of an image of each type, in MaterialX's order.
_IMAGE_CHANNELS = {"float": 1, "vector2": 2, "color3": 3, "vector3": 3, "color4": 4,
                   "vector4": 4}


class BakedError(ValueError):
    """A file that cannot be read as a baked material (the message names file and node)."""


@dataclass(frozen=True)
class MapLookup:
    """One ``image`` node as it is sampled.

    texels : (H, W, n) float32 (the bake's maps are float32 or half), row 0 at the top of the
        file; n the image type's channels
    uaddress, vaddress : address modes (``ADDRESS_MODES``)
    closest : True for ``filtertype`` closest, False for linear
    default : (n,) the node's ``default`` (used by address mode constant)
    """

    path: Path
    texels: np.ndarray
    uaddress: str
    vaddress: str
    closest: bool
    default: np.ndarray


@dataclass(frozen=True)
class MappedInput:
    """A leaf input read from a map: ``pick`` the image channels taken, in order (a one-channel
    source ``convert``-ed to a colour or a vector2 repeats its channel)."""

    leaf: int
    node: str
    input: str
    field: str
    lookup: MapLookup
    pick: tuple[int, ...]


def sample_map(lookup: MapLookup, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The image node's value at texture coordinates ``u``, ``v`` (P,), as (P, n) float64.

    Examples
    --------
    A map of one row and two columns: texel centres at u = 0.25 and 0.75, bilinear between.

    >>> ramp = np.array([[[0.0], [1.0]]], dtype=np.float32)
    >>> lk = MapLookup(Path("ramp.exr"), ramp, "clamp", "clamp", False, np.zeros(1))
    >>> sample_map(lk, np.array([0.1, 0.25, 0.5, 0.75]), np.full(4, 0.5))[:, 0]
    array([0. , 0. , 0.5, 1. ])
    """
    t = lookup.texels
    h, w = t.shape[:2]
    x = np.asarray(u, dtype=float) * w
    y = (1.0 - np.asarray(v, dtype=float)) * h
    if lookup.closest:
        out = t[_address(np.floor(y).astype(int), h, lookup.vaddress),
                _address(np.floor(x).astype(int), w, lookup.uaddress)].astype(float)
    else:
        x0, y0 = np.floor(x - 0.5), np.floor(y - 0.5)
        fx, fy = (x - 0.5 - x0)[:, None], (y - 0.5 - y0)[:, None]
        c0 = _address(x0.astype(int), w, lookup.uaddress)
        c1 = _address(x0.astype(int) + 1, w, lookup.uaddress)
        r0 = _address(y0.astype(int), h, lookup.vaddress)
        r1 = _address(y0.astype(int) + 1, h, lookup.vaddress)
        out = ((1 - fy) * ((1 - fx) * t[r0, c0] + fx * t[r0, c1])
               + fy * ((1 - fx) * t[r1, c0] + fx * t[r1, c1]))
    outside = np.zeros(out.shape[0], dtype=bool)
    if lookup.uaddress == "constant":
        outside |= (u < 0) | (u > 1)
    if lookup.vaddress == "constant":
        outside |= (v < 0) | (v > 1)
    return np.where(outside[:, None], lookup.default[None, :], out)


def _address(i: np.ndarray, n: int, mode: str) -> np.ndarray:
    """Texel indices ``i`` brought into [0, n) by an address mode (constant: clamped; the
    default is applied by uv)."""
    if mode == "periodic":
        return np.mod(i, n)
    if mode == "mirror":
        m = np.mod(i, 2 * n)
        return np.where(m < n, m, 2 * n - 1 - m)
    return np.clip(i, 0, n - 1)


@dataclass(frozen=True)
class BakedMaterial:
    """A material read from a ``.mtlx`` document.

    path : the document; name : the ``surfacematerial``'s name
    network : the tree with the document's constants; an input read from a map holds the
        map's value at uv (0.5, 0.5) (a placeholder: :meth:`points` gives the real values)
    inputs : every input read from a map
    provenance : the material's ``doc`` string (the layertm provenance JSON, or "")
    """

    path: Path
    name: str
    network: Network
    inputs: tuple[MappedInput, ...]
    provenance: str

    @property
    def map_size(self) -> tuple[int, int] | None:
        """(H, W) of the largest map, or None without maps."""
        sizes = [m.lookup.texels.shape[:2] for m in self.inputs]
        return max(sizes, key=lambda s: s[0] * s[1]) if sizes else None

    def points(self, u: np.ndarray, v: np.ndarray) -> tuple[LeafPoints, ...]:
        """Every leaf's inputs at texture coordinates ``u``, ``v`` (P,): one
        :class:`~usd_export.bake.pointwise.LeafPoints` per leaf, depth first."""
        u = np.asarray(u, dtype=float).reshape(-1)
        v = np.asarray(v, dtype=float).reshape(-1)
        values: dict[int, dict[str, np.ndarray]] = {}
        cache: dict[int, np.ndarray] = {}
        for m in self.inputs:
            key = id(m.lookup)
            if key not in cache:
                cache[key] = sample_map(m.lookup, u, v)
            got = cache[key][:, list(m.pick)]
            values.setdefault(m.leaf, {})[m.field] = got[:, 0] if got.shape[1] == 1 else got
        return tuple(points_of(leaf, u.size, values.get(k, {}))
                     for k, leaf in enumerate(self.network.leaves))


def read_baked(path: str | Path) -> BakedMaterial:
    """Read a bake's folder (its ``material.mtlx``) or a ``.mtlx`` document.

    Raises :class:`BakedError` for a folder without ``material.mtlx``, a document that is not
    a material of ``usd_export``'s nodes, an input the evaluator cannot honour, or a map that
    is missing or does not hold the channels its node reads.
    """
    import MaterialX as mx

    p = Path(path)
    if p.is_dir():
        doc_path = p / MATERIAL_FILE
        if not doc_path.is_file():
            raise BakedError(f"{p}: is a directory, but not a baked material folder (no "
                             f"{MATERIAL_FILE} in it)")
    elif p.suffix.lower() == ".mtlx":
        if not p.is_file():
            raise BakedError(f"{p}: no such file")
        doc_path = p
    else:
        raise BakedError(f"{p}: not a bake folder or a .mtlx document")
    doc = mx.createDocument()
    try:
        mx.readFromXmlFile(doc, str(doc_path))
    except Exception as e:  # MaterialX raises its own ExceptionParseError / IOError types
        raise BakedError(f"{doc_path}: not a readable MaterialX document ({e})") from None
    materials = doc.getMaterialNodes()
    if len(materials) != 1:
        raise BakedError(f"{doc_path}: expected one surfacematerial, found {len(materials)}")
    mat = materials[0]
    reader = _Reader(doc_path, mat.getName())
    root = reader.root_node(mat)
    tree = reader.node(root)
    return BakedMaterial(doc_path, mat.getName(), Network(tree), tuple(reader.mapped),
                         mat.getAttribute("doc") or "")


class _Reader:
    """Walks one material's BSDF tree, building leaves and collecting mapped inputs."""

    def __init__(self, doc_path: Path, name: str) -> None:
        self.doc_path = doc_path
        self.name = name
        self.mapped: list[MappedInput] = []
        self.leaf_count = 0
        self.lookups: dict[str, MapLookup] = {}

    def fail(self, what: str) -> BakedError:
        return BakedError(f"{self.doc_path}: {what}")

    def root_node(self, mat: Any) -> Any:
        shader = mat.getInput("surfaceshader")
        surface = shader.getConnectedNode() if shader is not None else None
        if surface is None or surface.getCategory() != "surface":
            what = "not connected" if surface is None else repr(surface.getCategory())
            raise self.fail(f"material {self.name!r}: its surfaceshader is {what}, not "
                            "'surface' over a BSDF network (what the lobe target writes)")
        bsdf = surface.getInput("bsdf")
        if bsdf is None:
            raise self.fail(f"surface {surface.getName()!r}: no bsdf input")
        graph_name = bsdf.getNodeGraphString()
        if graph_name:
            graph = surface.getDocument().getNodeGraph(graph_name)
            out = graph.getOutput(bsdf.getOutputString()) if graph is not None else None
            node = out.getConnectedNode() if out is not None else None
        else:
            node = bsdf.getConnectedNode()
        if node is None:
            raise self.fail(f"surface {surface.getName()!r}: its bsdf is not connected")
        return node

    def node(self, n: Any) -> Node:
        cat = n.getCategory()
        if cat == "layer":
            top = self.node(self.bsdf_input(n, "top"))
            return Layer(top, self.node(self.bsdf_input(n, "base")))
        if cat == "add":
            parts: list[Node] = []
            for name in ("in1", "in2"):
                child = self.node(self.bsdf_input(n, name))
                parts.extend(child.parts if isinstance(child, Add) else (child,))
            return Add(tuple(parts))
        if cat in _FIELDS:
            return self.leaf(n, cat)
        hint = (" (a view scale: bakes write none; convert with --no-view-scale)"
                if cat == "multiply" else "")
        raise self.fail(f"node {n.getName()!r} ({cat}): not a node the preview evaluates "
                        f"(layer, add, {', '.join(_FIELDS)}){hint}")

    def bsdf_input(self, n: Any, name: str) -> Any:
        inp = n.getInput(name)
        child = inp.getConnectedNode() if inp is not None else None
        if child is None:
            raise self.fail(f"node {n.getName()!r}: input {name!r} is not connected")
        return child

    def leaf(self, n: Any, cat: str) -> Leaf:
        from usd_export.materialx import data_library

        nodedef = data_library().getNodeDef(f"ND_{cat}")
        index = self.leaf_count
        self.leaf_count += 1
        fields = _FIELDS[cat]
        values: dict[str, Any] = {}
        for di in nodedef.getActiveInputs():
            values[di.getName()] = di.getValue()
        for inp in n.getInputs():
            iname = inp.getName()
            if iname not in fields and iname not in _AT_DEFAULT:
                raise self.fail(f"node {n.getName()!r}: input {iname!r} is not evaluated")
            src = inp.getConnectedNode()
            if src is None:
                values[iname] = inp.getValue()
                continue
            if iname not in fields or iname == "retroreflective":
                raise self.fail(f"node {n.getName()!r}: input {iname!r} is connected; only "
                                "values are read there")
            lookup, pick = self.source(src, n.getName(), iname, inp.getType())
            self.mapped.append(MappedInput(index, n.getName(), iname, fields[iname], lookup, pick))
            centre = sample_map(lookup, np.array([0.5]), np.array([0.5]))[0, list(pick)]
            values[iname] = tuple(float(c) for c in centre)
        self.check_defaults(n, cat, values, nodedef)
        return self.make_leaf(n, cat, values)

    def check_defaults(self, n: Any, cat: str, values: Mapping[str, Any], nodedef: Any) -> None:
        """Refuse a leaf input of ``_AT_DEFAULT`` away from its default, and an anisotropic
        constant roughness."""
        for iname in _AT_DEFAULT:
            if iname in _FIELDS[cat] or nodedef.getActiveInput(iname) is None:
                continue
            default = nodedef.getActiveInput(iname).getValueString()
            inp = n.getInput(iname)
            if inp is not None and not _same_value(inp.getValueString(), default):
                if iname == "scatter_mode" and inp.getValueString() == "R":
                    continue
                raise self.fail(f"node {n.getName()!r}: input {iname!r} = "
                                f"{inp.getValueString()!r} is not evaluated (only its default "
                                f"{default!r})")
        if cat != "oren_nayar_diffuse_bsdf":
            r = _numbers(values["roughness"])
            if len(r) == 2 and r[0] != r[1] and not any(
                    m.node == n.getName() and m.input == "roughness" for m in self.mapped):
                raise self.fail(f"node {n.getName()!r}: anisotropic roughness {r} is not "
                                "evaluated")

    def make_leaf(self, n: Any, cat: str, values: Mapping[str, Any]) -> Leaf:
        try:
            if cat == "generalized_schlick_bsdf":
                return GSLobe(_numbers(values["color0"]), _numbers(values["color90"]),
                              _numbers(values["exponent"])[0], _numbers(values["roughness"])[0],
                              bool(values["retroreflective"]), _numbers(values["weight"])[0])
            if cat == "dielectric_bsdf":
                return DielectricBsdf(_numbers(values["ior"])[0],
                                      _numbers(values["roughness"])[0],
                                      _numbers(values["weight"])[0])
            return OrenNayarBsdf(_numbers(values["color"]), _numbers(values["roughness"])[0],
                                 _numbers(values["weight"])[0])
        except (TypeError, IndexError, ValueError) as e:
            raise self.fail(f"node {n.getName()!r}: unreadable input value ({e})") from None

    def source(self, src: Any, node: str, iname: str, mtype: str
               ) -> tuple[MapLookup, tuple[int, ...]]:
        """The image behind ``src`` and the channels taken (through extract / convert)."""
        width = {"float": 1, "vector2": 2, "color3": 3}.get(mtype)
        if width is None:
            raise self.fail(f"node {node!r}: input {iname!r} of type {mtype} read from a map")
        chain: list[Any] = []
        cur = src
        while cur is not None and cur.getCategory() in ("convert", "extract"):
            chain.append(cur)
            inp = cur.getInput("in")
            cur = inp.getConnectedNode() if inp is not None else None
        if cur is None or cur.getCategory() != "image":
            what = "nothing" if cur is None else f"{cur.getName()!r} ({cur.getCategory()})"
            raise self.fail(f"node {node!r}: input {iname!r} is connected to {what}, not to "
                            "an image node (through extract / convert)")
        lookup = self.image(cur)
        pick: tuple[int, ...] = tuple(range(lookup.texels.shape[-1]))
        for step in reversed(chain):  # from the image towards the input
            if step.getCategory() == "extract":
                idx = int(step.getInputValue("index") or 0)
                if idx >= len(pick):
                    raise self.fail(f"node {step.getName()!r}: extract index {idx} of a "
                                    f"{len(pick)}-channel value")
                pick = (pick[idx],)
            elif len(pick) == 1:
                pick = pick * _IMAGE_CHANNELS.get(step.getType(), 1)
            else:
                pick = pick[:_IMAGE_CHANNELS.get(step.getType(), len(pick))]
        if mtype == "vector2":  # isotropic roughness: the x component
            pick = pick[:1]
        elif len(pick) != width:
            raise self.fail(f"node {node!r}: input {iname!r} ({mtype}) reads {len(pick)} "
                            "channels")
        return lookup, pick

    def check_image_defaults(self, img: Any) -> None:
        """Refuse an image input of ``_IMAGE_DEFAULTS`` set away from its default (the data
        library's, or no scale / offset for ``uv_scale`` / ``uv_offset``)."""
        from usd_export.materialx import data_library

        nodedef = data_library().getNodeDef(f"ND_image_{img.getType()}")
        identity = {"uv_scale": "1, 1", "uv_offset": "0, 0"}
        for iname in _IMAGE_DEFAULTS:
            inp = img.getInput(iname)
            if inp is None:
                continue
            spec = nodedef.getActiveInput(iname) if nodedef is not None else None
            default = spec.getValueString() if spec is not None else identity.get(iname, "")
            if inp.getConnectedNode() is not None or not _same_value(inp.getValueString(),
                                                                      default):
                raise self.fail(f"image {img.getName()!r}: input {iname!r} = "
                                f"{inp.getValueString()!r} is not read by the preview (only "
                                f"its default {default!r})")

    def image(self, img: Any) -> MapLookup:
        name = img.getName()
        if name in self.lookups:
            return self.lookups[name]
        self.check_image_defaults(img)
        cs = img.getColorSpace() or img.getInput("file").getColorSpace() or ""
        doc_cs = img.getDocument().getColorSpace() or ""
        if cs not in RAW_COLORSPACES and cs != doc_cs:
            raise self.fail(f"image {name!r}: colorspace {cs!r} (only raw values are read)")
        tc = img.getInput("texcoord")
        tc_node = tc.getConnectedNode() if tc is not None else None
        if tc_node is not None and (tc_node.getCategory() != "texcoord"
                                    or int(tc_node.getInputValue("index") or 0) != 0):
            raise self.fail(f"image {name!r}: its texcoord is not texcoord index 0")
        modes = []
        for axis in ("uaddressmode", "vaddressmode"):
            mode = str(img.getInputValue(axis) or "periodic")
            if mode not in ADDRESS_MODES:
                raise self.fail(f"image {name!r}: {axis} {mode!r} (one of {ADDRESS_MODES})")
            modes.append(mode)
        filt = str(img.getInputValue("filtertype") or "linear")
        if filt not in ("linear", "closest"):
            raise self.fail(f"image {name!r}: filtertype {filt!r} (linear or closest)")
        n = _IMAGE_CHANNELS.get(img.getType())
        if n is None:
            raise self.fail(f"image {name!r}: type {img.getType()} is not read")
        rel = img.getInput("file").getResolvedValueString() if img.getInput("file") else ""
        if not rel:
            raise self.fail(f"image {name!r}: no file")
        path = (self.doc_path.parent / rel)
        try:
            channels = read_channels(path)
        except ImageError as e:
            raise self.fail(f"image {name!r}: {rel}: {e}") from None
        texels = _channels_for(channels, n, lambda why: self.fail(f"image {name!r}: {rel}: {why}"))
        default = np.resize(np.asarray(_numbers(img.getInputValue("default") or 0.0)), n)
        lookup = MapLookup(path, texels, modes[0], modes[1], filt == "closest",
                           default.astype(float))
        self.lookups[name] = lookup
        return lookup


def _same_value(a: str, b: str) -> bool:
    """Two MaterialX value strings equal as numbers ("1, 1" == "1.0, 1.0") or as text."""
    try:
        return [float(x) for x in a.split(",")] == [float(x) for x in b.split(",")]
    except ValueError:
        return a.strip() == b.strip()


def _channels_for(channels: Mapping[str, np.ndarray], n: int, fail: Any) -> np.ndarray:
    """(H, W, n) float32 texels of an image read as ``n`` channels (RGBA order; a one-channel
    file gives its channel to a float image). A float32 or half map loses nothing; a 32-bit
    integer channel keeps 24 bits."""
    names = list(channels)
    if len(names) == 1 and n == 1:
        return channels[names[0]][..., None].astype(np.float32)
    want = ("R", "G", "B", "A")[:n] if n > 1 else ("R",)
    missing = [c for c in want if c not in channels]
    if missing:
        raise fail(f"has channels {', '.join(sorted(names))}; the image reads "
                   f"{', '.join(want)}")
    return np.stack([channels[c].astype(np.float32) for c in want], axis=-1)


def _numbers(value: Any) -> tuple[float, ...]:
    """A MaterialX value (float, Color3, Vector2, tuple) as a tuple of floats."""
    if isinstance(value, (int, float)):
        return (float(value),)
    if isinstance(value, Sequence) and not isinstance(value, str):
        return tuple(float(x) for x in value)
    try:
        return tuple(float(x) for x in value.asTuple())
    except AttributeError:
        raise TypeError(f"not a number or a vector: {value!r}") from None
