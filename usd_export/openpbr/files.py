"""The OpenPBR target's two files: a MaterialX document and a UsdShade material library.

Per material ``N`` (docs/openpbr.md)::

    .mtlx (version 1.39):
      <open_pbr_surface name="SR_N" type="surfaceshader"> the inputs of OpenPBRSurface </...>
      <surfacematerial name="N" type="material" doc="{provenance JSON}"> -> SR_N

    USD:
      /World/Looks/N        Material (MaterialXConfigAPI, config:mtlx:version "1.39",
                            customData {dictionary layertm = {...}})
        outputs:mtlx:surface -> Surface.outputs:surface
        outputs:surface      -> PreviewSurface.outputs:surface (UsdPreviewSurface, lossy)
        /Surface             Shader ND_open_pbr_surface_surfaceshader (the same inputs)
        /PreviewSurface      Shader UsdPreviewSurface, specular workflow
      /World/Sphere or /World/Spheres/N, as the lobe target writes them

The stage (``/World``, ``/World/Looks``, its metadata) comes from ``usd_export.usd.build_stage``
and the preview's values from ``usd_export.usd.preview_params``, the lobe target's rule.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from usd_export import materialx, usd
from usd_export.openpbr.surface import OpenPBRSurface

__all__ = ["MTLX_VERSION", "NODEDEF", "OpenPBRMaterial", "to_mtlx_bytes", "to_usd_bytes"]

#: The document version: ``open_pbr_surface`` is in MaterialX's data library from 1.39.0.
MTLX_VERSION = "1.39"
#: The node definition of the surface (``info:id`` in USD).
NODEDEF = "ND_open_pbr_surface_surfaceshader"


@dataclass(frozen=True)
class OpenPBRMaterial:
    """One material to write: a valid unique ``name``, its surface, the provenance (nested
    mapping of USD-able values, JSON in the ``.mtlx``) and the preview's values."""

    name: str
    surface: OpenPBRSurface
    provenance: Mapping[str, Any]
    preview: usd.PreviewParams


def _document(materials: Sequence[OpenPBRMaterial]) -> Any:
    import json

    import MaterialX as mx

    doc = mx.createDocument()
    doc.setVersionString(MTLX_VERSION)
    for m in materials:
        node = doc.addNode("open_pbr_surface", f"SR_{m.name}", "surfaceshader")
        for name, mtype, value in m.surface.inputs():
            if mtype == "color3":
                assert isinstance(value, tuple)  # the type says so (OpenPBRSurface.inputs)
                node.setInputValue(name, mx.Color3(*value))
            else:
                node.setInputValue(name, float(value))  # type: ignore[arg-type]  # float inputs
        mat = doc.addMaterialNode(m.name, node)
        mat.setDocString(materialx.xml_safe_json(json.dumps(m.provenance, sort_keys=True,
                                                            separators=(",", ":"))))
    return doc


def to_mtlx_bytes(materials: Sequence[OpenPBRMaterial]) -> bytes:
    """The validated ``.mtlx`` document (``usd_export.materialx.serialise_validated``: validated
    as read back from its text; RuntimeError if it does not validate)."""
    return materialx.serialise_validated(_document(materials)).encode("utf-8")


def _custom(prim: Any, prefix: str, data: Mapping[str, Any]) -> None:
    """``data`` as customData under ``prefix`` (nested mappings as nested dictionaries)."""
    for key in sorted(data):
        value = data[key]
        if isinstance(value, Mapping):
            _custom(prim, f"{prefix}:{key}", value)
        else:
            prim.SetCustomDataByKey(f"{prefix}:{key}", value)


def _material(p: usd.Pxr, stage: Any, m: OpenPBRMaterial) -> Any:
    T, Gf, UsdShade = p.Sdf.ValueTypeNames, p.Gf, p.UsdShade
    mat = UsdShade.Material.Define(stage, f"/World/Looks/{m.name}")
    prim = mat.GetPrim()
    prim.AddAppliedSchema("MaterialXConfigAPI")
    prim.CreateAttribute("config:mtlx:version", T.String).Set(MTLX_VERSION)
    _custom(prim, "layertm", m.provenance)
    sh = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("Surface"))
    sh.CreateIdAttr(NODEDEF)
    for name, mtype, value in m.surface.inputs():
        if mtype == "color3":
            assert isinstance(value, tuple)  # the type says so (OpenPBRSurface.inputs)
            sh.CreateInput(name, T.Color3f).Set(Gf.Vec3f(*value))
        else:
            sh.CreateInput(name, T.Float).Set(float(value))  # type: ignore[arg-type]  # float
    mat.CreateSurfaceOutput("mtlx").ConnectToSource(sh.CreateOutput("surface", T.Token))
    pv = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("PreviewSurface"))
    pv.CreateIdAttr("UsdPreviewSurface")
    pv.CreateInput("diffuseColor", T.Color3f).Set(Gf.Vec3f(*m.preview.diffuse))
    pv.CreateInput("specularColor", T.Color3f).Set(Gf.Vec3f(*m.preview.specular))
    pv.CreateInput("roughness", T.Float).Set(m.preview.roughness)
    pv.CreateInput("useSpecularWorkflow", T.Int).Set(1)
    mat.CreateSurfaceOutput().ConnectToSource(pv.CreateOutput("surface", T.Token))
    return mat


def _spheres(p: usd.Pxr, stage: Any, materials: Sequence[OpenPBRMaterial], mats: Sequence[Any]
             ) -> None:
    """One preview sphere per material, bound to it (the lobe target's layout)."""
    single = len(mats) == 1
    if not single:
        p.UsdGeom.Scope.Define(stage, "/World/Spheres")
    for i, (m, mat) in enumerate(zip(materials, mats, strict=True)):
        sph = p.UsdGeom.Sphere.Define(stage, "/World/Sphere" if single
                                      else f"/World/Spheres/{m.name}")
        sph.CreateRadiusAttr(1.0)
        sph.CreateExtentAttr([(-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)])
        if not single:
            sph.AddTranslateOp().Set(p.Gf.Vec3d(2.5 * i, 0.0, 0.0))
        p.UsdShade.MaterialBindingAPI.Apply(sph.GetPrim()).Bind(mat)


def to_usd_bytes(materials: Sequence[OpenPBRMaterial], fmt: str, sphere: bool = True) -> bytes:
    """The material library as ``usda`` (text) or ``usdc`` (binary crate) bytes."""
    if fmt not in ("usda", "usdc"):
        raise ValueError(f"fmt: must be 'usda' or 'usdc', got {fmt!r}")
    p = usd.load_pxr()
    stage, layer = usd.build_stage([], False)
    mats = [_material(p, stage, m) for m in materials]
    if sphere and mats:
        _spheres(p, stage, materials, mats)
    return usd.layer_bytes(layer, fmt)
