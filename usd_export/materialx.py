"""The exported network as a MaterialX document (``.mtlx``), validated against the data library.

Per material ``N`` (docs/export.md, section 4)::

    <nodegraph name="NG_N">
      <generalized_schlick_bsdf name="lobe0" type="BSDF"> color0 color82=1 color90 exponent
                                          roughness=(a, a) [weight] [retroreflective] </...>
      <add name="sum1" type="BSDF"> in1 -> lobe0, in2 -> lobe1 </add>   ... one per extra lobe
      <output name="bsdf" type="BSDF" nodename="sumK" />
    </nodegraph>
    <surface name="SR_N" type="surfaceshader"> bsdf -> NG_N.bsdf </surface>
    <surfacematerial name="N" type="material"> surfaceshader -> SR_N </surfacematerial>

``weight`` is authored only when not 1 and ``retroreflective`` only when true (the input exists
since MaterialX 1.39.5: a material without retro lobes stays readable by older consumers;
docs/export.md, section 3). The provenance (the same JSON as the USD ``customData``) is the
``doc`` string of the ``surfacematerial``, written by :func:`xml_safe_json` so that the file is
well-formed XML whatever the material name holds. MaterialX is imported lazily; the data library
is loaded once per process.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Sequence
from typing import Any

from usd_export.network import GSLobe

__all__ = ["build_document", "data_library", "to_mtlx_bytes", "validate", "xml_safe_json"]

#: The MaterialX version written into documents (``<materialx version=...>``).
MTLX_VERSION = "1.39"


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


def _add_lobes(mx: Any, graph: Any, lobes: Sequence[GSLobe]) -> Any:
    """The lobe nodes and their ``add`` chain in ``graph``; returns the last node."""
    prev = None
    for i, lb in enumerate(lobes):
        n = graph.addNode("generalized_schlick_bsdf", f"lobe{i}", "BSDF")
        n.setInputValue("color0", mx.Color3(*lb.color0))
        n.setInputValue("color82", mx.Color3(1.0, 1.0, 1.0))
        n.setInputValue("color90", mx.Color3(*lb.color90))
        n.setInputValue("exponent", float(lb.exponent))
        n.setInputValue("roughness", mx.Vector2(lb.alpha, lb.alpha))
        if lb.weight != 1.0:
            n.setInputValue("weight", float(lb.weight))
        if lb.retro:
            n.setInputValue("retroreflective", True)
        if prev is not None:
            add = graph.addNode("add", f"sum{i}", "BSDF")
            add.setConnectedNode("in1", prev)
            add.setConnectedNode("in2", n)
            n = add
        prev = n
    return prev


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


def build_document(materials: Sequence[tuple[str, Sequence[GSLobe], str]]) -> Any:
    """A MaterialX document with one material per ``(name, lobes, provenance_json)``.

    Names must already be valid and unique (``usd_export.names.unique_names``).
    """
    mx = _mx()
    doc = mx.createDocument()
    doc.setVersionString(MTLX_VERSION)
    for name, lobes, provenance in materials:
        graph = doc.addNodeGraph(f"NG_{name}")
        last = _add_lobes(mx, graph, lobes)
        out = graph.addOutput("bsdf", "BSDF")
        out.setConnectedNode(last)
        surf = doc.addNode("surface", f"SR_{name}", "surfaceshader")
        inp = surf.addInput("bsdf", "BSDF")
        inp.setConnectedOutput(out)
        mat = doc.addMaterialNode(name, surf)
        if provenance:
            mat.setDocString(xml_safe_json(provenance))
    return doc


def validate(doc: Any) -> tuple[bool, str]:
    """``doc.validate()`` against the data library (attached to ``doc``; returns (ok, message)).

    Without a data library MaterialX's ``validate()`` checks nothing and answers success.
    """
    doc.setDataLibrary(data_library())
    ok, msg = doc.validate()
    return bool(ok), str(msg)


def to_mtlx_bytes(materials: Sequence[tuple[str, Sequence[GSLobe], str]]) -> bytes:
    """Build, validate and serialise; raises RuntimeError if the document does not validate."""
    mx = _mx()
    doc = build_document(materials)
    ok, msg = validate(doc)
    if not ok:
        raise RuntimeError(f"internal error: the MaterialX document does not validate: {msg}")
    doc.setDataLibrary(None)
    opts = mx.XmlWriteOptions()
    opts.writeXIncludeEnable = False
    return mx.writeToXmlString(doc, opts).encode("utf-8")
