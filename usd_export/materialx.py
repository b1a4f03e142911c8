"""The exported network as a MaterialX document (``.mtlx``), validated against the data library.

Per material ``N`` (docs/export.md, section 4)::

    <materialx version="1.38">                  (``usd_export.versions.document_version``)
    <nodegraph name="NG_N">
      <texcoord name="uv" type="vector2" />     only with textures
      <image name="lobe1_color0_image" type="color3"> file, texcoord -> uv, clamp </image>
      <dielectric_bsdf name="lobe0" type="BSDF"> its inputs() </dielectric_bsdf>   (a coat)
      <generalized_schlick_bsdf name="lobe1" type="BSDF"> color0 -> lobe1_color0_image,
                                          the other inputs() </generalized_schlick_bsdf>
      <generalized_schlick_bsdf name="lobe2" ...> ... </...>      ... every leaf: its inputs()
      <add name="sum0" type="BSDF"> in1 -> lobe1, in2 -> lobe2 </add>
      <layer name="layer0" type="BSDF"> top -> lobe0, base -> sum0 </layer>
      <output name="bsdf" type="BSDF" nodename="layer0" />    (the root node)
    </nodegraph>
    <surface name="SR_N" type="surfaceshader"> bsdf -> NG_N.bsdf </surface>
    <surfacematerial name="N" type="material" doc="{provenance}"> surfaceshader -> SR_N </...>

Any leaf of ``usd_export.network`` is written generically: a node of its ``category`` with one
input per entry of ``inputs()`` (MaterialX finds its node definition, e.g.
``ND_generalized_schlick_bsdf``, from the category and the types); the names come from
``usd_export.material.written_nodes``. A texture (:class:`~usd_export.material.TextureRef`)
replaces an input's constant by an ``image`` node reading the file (path relative to the
document; no ``colorspace``, like the constants and the document: MaterialX then applies no
colour transform, so the texels are read as the values they hold; address mode clamp, so the
map's edges do not wrap), through ``extract`` for one channel of several and
``convert`` for a one-channel map on a colour or a vector2 roughness. The provenance (the same
JSON as the USD ``customData``) is the ``doc`` string of the ``surfacematerial``, written by
:func:`xml_safe_json` so that the file is well-formed XML whatever the material name holds.
MaterialX is imported lazily; the data library is loaded once per process.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Mapping, Sequence
from typing import Any

from usd_export import versions
from usd_export.material import (
    PREVIEW_NODE,
    MaterialSpec,
    TextureRef,
    WrittenNode,
    check_textures,
    node_inputs,
    written_nodes,
)
from usd_export.network import GSLobe, Network, Value

__all__ = ["TextureRef", "as_spec", "build_document", "check_features", "data_library",
           "mx_value", "node_inputs", "serialise_validated", "to_mtlx_bytes", "validate",
           "xml_safe_json"]

#: Address mode of the images (both axes): a baked map's border texels extend, never wrap.
IMAGE_ADDRESS_MODE = "clamp"
#: Index of each single channel in ``extract`` (and its image type: colour or vector4).
_CHANNEL_INDEX = {"R": 0, "G": 1, "B": 2, "A": 3}


@functools.lru_cache(maxsize=1)
def _mx() -> Any:
    """The MaterialX module, imported on first use (MaterialX has no type stubs: Any)."""
    import MaterialX as mx

    return mx


@functools.lru_cache(maxsize=1)
def data_library() -> Any:
    """The MaterialX standard data library (loaded once per process; treat as read-only)."""
    mx = _mx()
    lib = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
    return lib


def mx_value(mtype: str, value: Value) -> Any:
    """A network input's value as the MaterialX Python value of type ``mtype``."""
    mx = _mx()
    if mtype == "color3":
        return mx.Color3(*value)  # type: ignore[misc]  # a 3-tuple by the input's type
    if mtype == "vector2":
        return mx.Vector2(*value)  # type: ignore[misc]  # a 2-tuple by the input's type
    if mtype == "vector3":
        return mx.Vector3(*value)  # type: ignore[misc]  # a 3-tuple by the input's type
    if mtype == "float":
        return float(value)  # type: ignore[arg-type]  # a number by the input's type
    if mtype == "boolean":
        return bool(value)
    if mtype == "integer":
        return int(value)  # type: ignore[arg-type]  # a number by the input's type
    if mtype == "string":
        return str(value)
    raise ValueError(f"input type: {mtype!r} is not written by this exporter")


def check_features(network: Network, materialx: str, name: str = "") -> str:
    """The oldest ``materialx`` value that reads ``network``; ValueError if it is newer than
    ``materialx`` (naming the option, the node and the input that needs more)."""
    versions.check_materialx(materialx)
    nodes, _ = written_nodes(network)
    features = set()
    for node in nodes:
        for iname, _, _ in node.inputs:
            feature = versions.input_feature(node.category, iname)
            if feature is None:
                continue
            if not versions.supports(materialx, feature):
                where = f"material {name!r} " if name else ""
                raise ValueError(f"materialx: {where}node {node.name} ({node.category}) writes "
                                 f"{iname!r}, which needs materialx {versions.FEATURES[feature]}"
                                 f" or newer; got {materialx!r}")
            features.add(feature)
    return versions.oldest_materialx(features)


def _texture_nodes(mx: Any, graph: Any, node: str, input_name: str, mtype: str,
                   ref: TextureRef, uv: Any) -> Any:
    """The image (and extract / convert) nodes that give ``node.input_name``; returns the last."""
    stem = f"{node}_{input_name}"
    if ref.channel == "RGB":
        img_type = "color3"
    else:
        idx = _CHANNEL_INDEX[ref.channel]
        img_type = "float" if idx == 0 else ("color3" if idx < 3 else "vector4")
    img = graph.addNode("image", f"{stem}_image", img_type)
    img.setInputValue("file", ref.path, "filename")
    img.setConnectedNode("texcoord", uv)
    img.setInputValue("uaddressmode", IMAGE_ADDRESS_MODE)
    img.setInputValue("vaddressmode", IMAGE_ADDRESS_MODE)
    last = img
    if img_type not in ("float", mtype):
        ext = graph.addNode("extract", f"{stem}_extract", "float")
        ext.setConnectedNode("in", img)
        ext.setInputValue("index", _CHANNEL_INDEX[ref.channel])
        last = ext
    if mtype != ("color3" if ref.channel == "RGB" else "float"):
        conv = graph.addNode("convert", f"{stem}_convert", mtype)
        conv.setConnectedNode("in", last)
        last = conv
    return last


def _add_nodes(mx: Any, graph: Any, nodes: Sequence[WrittenNode],
               textures: Mapping[tuple[str, str], tuple[str, TextureRef]]) -> dict[str, Any]:
    """Every node of the material in ``graph`` (texture nodes first); name -> MaterialX node."""
    made: dict[str, Any] = {}
    sources: dict[tuple[str, str], Any] = {}
    mtlx_textures = {k: v for k, v in textures.items() if k[0] != PREVIEW_NODE}
    if mtlx_textures:
        uv = graph.addNode("texcoord", "uv", "vector2")
        for (node, iname), (mtype, ref) in sorted(mtlx_textures.items()):
            sources[node, iname] = _texture_nodes(mx, graph, node, iname, mtype, ref, uv)
    for wn in nodes:
        n = graph.addNode(wn.category, wn.name, wn.type)
        for iname, mtype, value in wn.inputs:
            src = sources.get((wn.name, iname))
            if src is not None:
                n.setConnectedNode(iname, src)
                n.getInput(iname).setType(mtype)
            else:
                n.setInputValue(iname, mx_value(mtype, value), mtype)
        for iname, child in wn.links:
            n.setConnectedNode(iname, made[child])
        made[wn.name] = n
    return made


def xml_safe_json(text: str) -> str:
    """The same JSON value as ``text``, written so that MaterialX's writer makes well-formed XML.

    The writer escapes ``&`` and ``"`` in attributes but copies ``<`` raw (a material named
    ``a<b`` made a ``.mtlx`` that strict XML parsers reject) and writes control characters as
    character references that XML 1.0 forbids. Re-encoded as ASCII JSON with ``<``, ``>`` and
    ``&`` as ``\\u`` escapes, the text holds only printable ASCII that needs no XML escaping
    beyond the writer's; a JSON reader gets the same value back.
    """
    out = json.dumps(json.loads(text), ensure_ascii=True, separators=(",", ":"))
    return out.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


#: A material as the writers take it: a spec, or the short form (name, network or lobes,
#: provenance JSON) without textures.
MaterialLike = MaterialSpec | tuple[str, Network | Sequence[GSLobe], str]


def as_spec(item: MaterialLike) -> MaterialSpec:
    """``item`` as a :class:`MaterialSpec` (a sequence of lobes becomes their sum)."""
    if isinstance(item, MaterialSpec):
        return item
    name, net, prov = item
    network = net if isinstance(net, Network) else Network.sum_of(list(net))
    return MaterialSpec(name, network, json.loads(prov) if prov else {})


def build_document(materials: Sequence[MaterialLike], *,
                   materialx: str = versions.DEFAULT_MATERIALX) -> Any:
    """A MaterialX document with one material per item of ``materials``.

    Names must already be valid and unique (``usd_export.names.unique_names``). ``materialx``
    (one of ``usd_export.versions.MATERIALX_VERSIONS``) sets the document's version; a network
    that writes an input that version lacks is refused (ValueError naming ``materialx``), and so
    is a bad texture (ValueError naming ``textures``).
    """
    mx = _mx()
    doc = mx.createDocument()
    doc.setVersionString(versions.document_version(materialx))
    for item in materials:
        spec = as_spec(item)
        check_features(spec.network, materialx, spec.name)
        textures = check_textures(spec.network, spec.textures, spec.name)
        nodes, root = written_nodes(spec.network)
        graph = doc.addNodeGraph(f"NG_{spec.name}")
        made = _add_nodes(mx, graph, nodes, textures)
        out = graph.addOutput("bsdf", "BSDF")
        out.setConnectedNode(made[root])
        surf = doc.addNode("surface", f"SR_{spec.name}", "surfaceshader")
        inp = surf.addInput("bsdf", "BSDF")
        inp.setConnectedOutput(out)
        mat = doc.addMaterialNode(spec.name, surf)
        if spec.provenance:
            mat.setDocString(xml_safe_json(json.dumps(spec.provenance, separators=(",", ":"),
                                                      sort_keys=True)))
    return doc


def validate(doc: Any) -> tuple[bool, str]:
    """``doc.validate()`` against the data library (attached to ``doc``; returns (ok, message)).

    Without a data library MaterialX's ``validate()`` checks nothing and answers success.
    """
    doc.setDataLibrary(data_library())
    ok, msg = doc.validate()
    return bool(ok), str(msg)


def serialise_validated(doc: Any) -> str:
    """``doc`` as XML text, validated as the installed MaterialX reads that text (a 1.38
    document is upgraded on reading: this MaterialX validates only its own version); raises
    RuntimeError if it does not validate."""
    mx = _mx()
    opts = mx.XmlWriteOptions()
    opts.writeXIncludeEnable = False
    text = str(mx.writeToXmlString(doc, opts))
    back = mx.createDocument()
    mx.readFromXmlString(back, text)
    ok, msg = validate(back)
    if not ok:
        raise RuntimeError(f"internal error: the MaterialX document does not validate: {msg}")
    return text


def to_mtlx_bytes(materials: Sequence[MaterialLike], *,
                  materialx: str = versions.DEFAULT_MATERIALX) -> bytes:
    """Build, serialise and validate (:func:`serialise_validated`).

    Parameters as :func:`build_document`. The bytes are deterministic (same input, same bytes).
    """
    return serialise_validated(build_document(materials, materialx=materialx)).encode("utf-8")
