"""The exported network as a UsdShade material library (``.usda`` / ``.usdc``).

Layout (docs/export.md, sections 5 and 6)::

    /World                      Xform, kind component (defaultPrim; upAxis Y; metersPerUnit 1)
      /Looks                    Scope
        /<name>                 Material (MaterialXConfigAPI, config:mtlx:version "1.38" by
                                default, customData {dictionary layertm = {...}})
          outputs:mtlx:surface  -> Surface.outputs:surface
          outputs:surface       -> PreviewSurface.outputs:surface  (universal fallback)
          /Lobes                NodeGraph, token outputs:bsdf (renderType BSDF) -> the root node
            /lobe<i>, /layer<i>, /sum<i>, [/uv, /<node>_<input>_image, ...]
                                one Shader per node of the MaterialX document's node graph,
                                info:id its nodedef (ND_generalized_schlick_bsdf, ND_layer_bsdf,
                                ND_add_bsdf, ND_image_color3, ...), the same inputs and names
          /Surface              Shader ND_surface: token inputs:bsdf -> Lobes.outputs:bsdf
          /PreviewSurface       Shader UsdPreviewSurface (single-lobe approximation, lossy)
          /PreviewSurface_<input>_texture, /PreviewSurface_st
                                UsdUVTexture + UsdPrimvarReader_float2 ("st"), only for
                                textured preview inputs
      /Sphere                   preview sphere bound to the material (one material), or
      /Spheres/<name>           one sphere per material, 2.5 units apart along +X (a library)

The MaterialX network is the node graph ``usd_export.materialx.build_document`` makes for the
same material, translated node by node (how USD's own MaterialX reader represents one): the
two files hold the same nodes, names, inputs and values. Texture files are asset paths relative
to the layer ("./maps/x.exr"); preview textures read raw data (``sourceColorSpace`` "raw") with
clamped edges. pxr is imported lazily and once. Each call builds its own anonymous layer, so
concurrent calls share no stage. ``.usdc`` goes through a temporary file: a layer exported to a
string is always text.
"""

from __future__ import annotations

import functools
import os
import tempfile
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

from usd_export import versions
from usd_export.material import (
    PREVIEW_NODE,
    MaterialSpec,
    PreviewParams,
    TextureRef,
    check_textures,
    preview_params,
)

__all__ = ["SDF_TYPES", "MaterialSpec", "PreviewParams", "Pxr", "TextureRef", "build_stage",
           "layer_bytes", "load_pxr", "preview_params", "to_usd_bytes"]

#: MaterialX value types -> USD value type names (as USD's MaterialX reader maps them).
SDF_TYPES = {"color3": "Color3f", "vector2": "Float2", "vector3": "Float3",
             "vector4": "Float4", "float": "Float", "integer": "Int", "boolean": "Bool",
             "string": "String", "filename": "Asset"}
#: Output of UsdUVTexture read by a preview input: its colour, or one channel.
_UV_OUTPUTS = {"RGB": "rgb", "R": "r", "G": "g", "B": "b", "A": "a"}


class Pxr(NamedTuple):
    """The pxr modules the writer uses (pxr has no type stubs: each is ``Any`` to mypy)."""

    Gf: Any
    Kind: Any
    Sdf: Any
    Usd: Any
    UsdGeom: Any
    UsdShade: Any


@functools.lru_cache(maxsize=1)
def load_pxr() -> Pxr:
    """Import the pxr modules (about 0.25 s, once per process)."""
    from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdShade

    return Pxr(Gf, Kind, Sdf, Usd, UsdGeom, UsdShade)


def _set_custom(prim: Any, prefix: str, data: Mapping[str, Any]) -> None:
    """``data`` as customData under ``prefix`` (nested mappings as nested dictionaries)."""
    for key in sorted(data):
        value = data[key]
        path = f"{prefix}:{key}"
        if isinstance(value, Mapping):
            _set_custom(prim, path, value)
        else:
            prim.SetCustomDataByKey(path, value)


def _anchored(path: str) -> str:
    """A document-relative texture path as an asset path anchored at the layer ("./...")."""
    return path if path.startswith(("./", "../")) else f"./{path}"


def _usd_value(p: Pxr, mtype: str, value: Any) -> Any:
    """A MaterialX input value (``Input.getValue()``) as the USD value of ``SDF_TYPES[mtype]``."""
    if mtype in ("color3", "vector3"):
        return p.Gf.Vec3f(*[float(v) for v in value])
    if mtype == "vector2":
        return p.Gf.Vec2f(*[float(v) for v in value])
    if mtype == "vector4":
        return p.Gf.Vec4f(*[float(v) for v in value])
    if mtype == "filename":
        return p.Sdf.AssetPath(_anchored(str(value)))
    if mtype == "float":
        return float(value)
    if mtype == "integer":
        return int(value)
    if mtype == "boolean":
        return bool(value)
    return str(value)


def _port_type(p: Pxr, mtype: str) -> Any:
    """The USD type of a port of MaterialX type ``mtype`` (BSDF ports are tokens)."""
    if mtype == "BSDF":
        return p.Sdf.ValueTypeNames.Token
    return getattr(p.Sdf.ValueTypeNames, SDF_TYPES[mtype])


def _network(p: Pxr, stage: Any, graph_path: Any, graph: Any) -> Any:
    """The MaterialX node graph ``graph`` as UsdShade shaders under ``graph_path``; returns the
    output of the node behind ``graph``'s output."""
    outputs: dict[str, Any] = {}
    for node in graph.getNodes():
        nd = node.getNodeDef()
        if nd is None:
            raise RuntimeError(f"internal error: no MaterialX nodedef for node {node.getName()}")
        sh = p.UsdShade.Shader.Define(stage, graph_path.AppendChild(node.getName()))
        sh.CreateIdAttr(nd.getName())
        for inp in node.getInputs():
            mtype = inp.getType()
            usd_in = sh.CreateInput(inp.getName(), _port_type(p, mtype))
            if mtype == "BSDF":
                usd_in.SetRenderType("BSDF")
            upstream = inp.getNodeName()
            if upstream:
                usd_in.ConnectToSource(outputs[upstream])
            else:
                usd_in.Set(_usd_value(p, mtype, inp.getValue()))
        out = sh.CreateOutput("out", _port_type(p, node.getType()))
        if node.getType() == "BSDF":
            out.SetRenderType("BSDF")
        outputs[node.getName()] = out
    return outputs[graph.getOutput("bsdf").getNodeName()]


def _preview(p: Pxr, stage: Any, mat: Any, pv: PreviewParams,
             textures: Mapping[tuple[str, str], tuple[str, TextureRef]]) -> Any:
    """The UsdPreviewSurface fallback (constants, or UsdUVTexture for textured inputs)."""
    T, Gf, UsdShade = p.Sdf.ValueTypeNames, p.Gf, p.UsdShade
    sh = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild(PREVIEW_NODE))
    sh.CreateIdAttr("UsdPreviewSurface")
    values = {"diffuseColor": (T.Color3f, Gf.Vec3f(*pv.diffuse)),
              "specularColor": (T.Color3f, Gf.Vec3f(*pv.specular)),
              "roughness": (T.Float, pv.roughness)}
    st = None
    for name, (vtype, value) in values.items():
        inp = sh.CreateInput(name, vtype)
        tex = textures.get((PREVIEW_NODE, name))
        if tex is None:
            inp.Set(value)
            continue
        if st is None:
            reader = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild(f"{PREVIEW_NODE}_st"))
            reader.CreateIdAttr("UsdPrimvarReader_float2")
            reader.CreateInput("varname", T.String).Set("st")
            st = reader.CreateOutput("result", T.Float2)
        _, ref = tex
        uvt = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild(
            f"{PREVIEW_NODE}_{name}_texture"))
        uvt.CreateIdAttr("UsdUVTexture")
        uvt.CreateInput("file", T.Asset).Set(p.Sdf.AssetPath(_anchored(ref.path)))
        uvt.CreateInput("st", T.Float2).ConnectToSource(st)
        uvt.CreateInput("sourceColorSpace", T.Token).Set("raw")
        uvt.CreateInput("wrapS", T.Token).Set("clamp")
        uvt.CreateInput("wrapT", T.Token).Set("clamp")
        channel = _UV_OUTPUTS[ref.channel]
        inp.ConnectToSource(uvt.CreateOutput(channel, T.Float3 if channel == "rgb" else T.Float))
    sh.CreateInput("useSpecularWorkflow", T.Int).Set(1)
    return sh.CreateOutput("surface", T.Token)


def _material(p: Pxr, stage: Any, spec: MaterialSpec, materialx: str) -> Any:
    from usd_export.materialx import build_document, data_library, serialise_validated

    Sdf, UsdShade = p.Sdf, p.UsdShade
    T = Sdf.ValueTypeNames
    if spec.preview is None:
        raise ValueError(f"preview: material {spec.name!r} needs its PreviewParams for USD")
    textures = check_textures(spec.network, spec.textures, spec.name)
    doc = build_document([spec], materialx=materialx)
    serialise_validated(doc)   # the network USD gets is the one a .mtlx would hold, valid
    doc.setDataLibrary(data_library())
    mat = UsdShade.Material.Define(stage, f"/World/Looks/{spec.name}")
    prim = mat.GetPrim()
    prim.AddAppliedSchema("MaterialXConfigAPI")
    prim.CreateAttribute("config:mtlx:version", T.String).Set(
        versions.document_version(materialx))
    _set_custom(prim, "layertm", spec.provenance)

    ng = UsdShade.NodeGraph.Define(stage, mat.GetPath().AppendChild("Lobes"))
    root = _network(p, stage, ng.GetPath(), doc.getNodeGraph(f"NG_{spec.name}"))
    ng_out = ng.CreateOutput("bsdf", T.Token)
    ng_out.SetRenderType("BSDF")
    ng_out.ConnectToSource(root)

    surf = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("Surface"))
    surf.CreateIdAttr("ND_surface")
    bsdf = surf.CreateInput("bsdf", T.Token)
    bsdf.SetRenderType("BSDF")
    bsdf.ConnectToSource(ng_out)
    mat.CreateSurfaceOutput("mtlx").ConnectToSource(surf.CreateOutput("surface", T.Token))
    mat.CreateSurfaceOutput().ConnectToSource(_preview(p, stage, mat, spec.preview, textures))
    return mat


def build_stage(materials: Sequence[MaterialSpec], sphere: bool = True, *,
                materialx: str = versions.DEFAULT_MATERIALX) -> tuple[Any, Any]:
    """A stage on a new anonymous layer with every material; returns (stage, layer).

    ``materialx`` as in ``usd_export.materialx.build_document`` (the network's MaterialX
    version, ``config:mtlx:version``); ValueError for a bad value, a network input that version
    lacks, a bad texture or a material without its preview.
    """
    p = load_pxr()
    Sdf, Usd, UsdGeom, UsdShade = p.Sdf, p.Usd, p.UsdGeom, p.UsdShade
    layer = Sdf.Layer.CreateAnonymous(".usda")
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    p.Usd.ModelAPI(world.GetPrim()).SetKind(p.Kind.Tokens.component)
    stage.SetDefaultPrim(world.GetPrim())
    stage.DefinePrim("/World/Looks", "Scope")
    mats = [_material(p, stage, m, materialx) for m in materials]
    if sphere and mats:
        single = len(mats) == 1
        if not single:
            UsdGeom.Scope.Define(stage, "/World/Spheres")
        for i, (spec, mat) in enumerate(zip(materials, mats, strict=True)):
            path = "/World/Sphere" if single else f"/World/Spheres/{spec.name}"
            sph = UsdGeom.Sphere.Define(stage, path)
            sph.CreateRadiusAttr(1.0)
            sph.CreateExtentAttr([(-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)])
            if not single:
                sph.AddTranslateOp().Set(p.Gf.Vec3d(2.5 * i, 0.0, 0.0))
            UsdShade.MaterialBindingAPI.Apply(sph.GetPrim()).Bind(mat)
    return stage, layer


def to_usd_bytes(materials: Sequence[MaterialSpec], fmt: str, sphere: bool = True, *,
                 materialx: str = versions.DEFAULT_MATERIALX) -> bytes:
    """Serialise: ``usda`` through ``layer.ExportToString()``, ``usdc`` through a temp file.

    Texture paths stay relative to the file written (write it where its maps' paths point).
    """
    _, layer = build_stage(materials, sphere, materialx=materialx)
    return layer_bytes(layer, fmt)


def layer_bytes(layer: Any, fmt: str) -> bytes:
    """The bytes of ``layer`` as ``fmt``: ``usda`` from ``layer.ExportToString()``, ``usdc``
    through a temporary file (a layer exported to a string is always text)."""
    if fmt == "usda":
        return str(layer.ExportToString()).encode("utf-8")
    if fmt != "usdc":
        raise ValueError(f"fmt: must be 'usda' or 'usdc', got {fmt!r}")
    fd, tmp = tempfile.mkstemp(suffix=".usdc", prefix="layertm-")
    os.close(fd)
    try:
        if not layer.Export(tmp):
            raise RuntimeError("internal error: USD could not export the usdc layer")
        with open(tmp, "rb") as fh:
            return fh.read()
    finally:
        os.unlink(tmp)
