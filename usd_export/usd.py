"""The exported network as a UsdShade material library (``.usda`` / ``.usdc``).

Layout (docs/export.md, sections 5 and 6)::

    /World                      Xform, kind component (defaultPrim; upAxis Y; metersPerUnit 1)
      /Looks                    Scope
        /<name>                 Material (MaterialXConfigAPI, config:mtlx:version "1.39",
                                customData {dictionary layertm = {...}})
          outputs:mtlx:surface  -> Surface.outputs:surface
          outputs:surface       -> PreviewSurface.outputs:surface  (universal fallback)
          /Lobes                NodeGraph, token outputs:bsdf (renderType BSDF) -> last add
            /lobe<i>            Shader ND_generalized_schlick_bsdf: color3f color0/color82/color90,
                                float exponent, float2 roughness, [float weight if != 1],
                                [bool retroreflective = 1]
            /sum<i>             Shader ND_add_bsdf: token in1/in2 (renderType BSDF)
          /Surface              Shader ND_surface: token inputs:bsdf -> Lobes.outputs:bsdf
          /PreviewSurface       Shader UsdPreviewSurface (single-lobe approximation, lossy)
      /Sphere                   preview sphere bound to the material (one material), or
      /Spheres/<name>           one sphere per material, 2.5 units apart along +X (a library)

pxr is imported lazily and once. Each call builds its own anonymous layer, so concurrent calls
share no stage. ``.usdc`` goes through a temporary file: a layer exported to a string is always
text.
"""

from __future__ import annotations

import functools
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

from usd_export.network import GSLobe

__all__ = ["MaterialSpec", "PreviewParams", "Pxr", "build_stage", "load_pxr", "preview_params",
           "to_usd_bytes"]

#: MaterialX version the network is written for (``config:mtlx:version``). It cannot tell 1.39.4
#: from 1.39.5, which ``retroreflective`` needs: the provenance records that minimum.
MTLX_CONFIG_VERSION = "1.39"
#: Lobes rougher than this (or retroreflective) go to the preview's diffuse term.
PREVIEW_DIFFUSE_ALPHA = 0.5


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


@dataclass(frozen=True)
class PreviewParams:
    """UsdPreviewSurface inputs (specular workflow)."""

    diffuse: tuple[float, float, float]
    specular: tuple[float, float, float]
    roughness: float


@dataclass(frozen=True)
class MaterialSpec:
    """One material to write: a valid unique ``name``, its lobes, the albedo of each lobe at
    normal incidence (for the preview) and the provenance (nested dict of USD-able values)."""

    name: str
    lobes: tuple[GSLobe, ...]
    normal_albedo: tuple[tuple[float, float, float], ...]
    provenance: Mapping[str, Any]


def preview_params(lobes: Sequence[GSLobe], normal_albedo: Sequence[Sequence[float]]
                   ) -> PreviewParams:
    """Best single-lobe approximation for UsdPreviewSurface (specular workflow).

    The mirror lobes with alpha <= 0.5 become one specular lobe: specularColor = their summed
    albedo at normal incidence, roughness = sqrt(energy-weighted alpha) (UsdPreviewSurface
    squares it). Rougher and retroreflective lobes, which look matte, become diffuseColor (their
    summed normal-incidence albedo). Colours clamped to [0, 1]. Lossy by construction.
    """
    spec = [0.0, 0.0, 0.0]
    diff = [0.0, 0.0, 0.0]
    wsum = asum = 0.0
    for lb, e in zip(lobes, normal_albedo, strict=True):
        target = diff if (lb.retro or lb.alpha > PREVIEW_DIFFUSE_ALPHA) else spec
        for c in range(3):
            target[c] += float(e[c])
        if target is spec:
            w = sum(float(v) for v in e) / 3.0
            wsum += w
            asum += w * lb.alpha
    alpha = asum / wsum if wsum > 0 else 0.5
    d0, d1, d2 = (_unit(v) for v in diff)
    s0, s1, s2 = (_unit(v) for v in spec)
    return PreviewParams((d0, d1, d2), (s0, s1, s2), _unit(alpha ** 0.5))


def _unit(v: float) -> float:
    """``v`` rounded to 6 decimals and clamped to [0, 1]."""
    return float(min(max(round(v, 6), 0.0), 1.0))


def _set_custom(prim: Any, prefix: str, data: Mapping[str, Any]) -> None:
    """``data`` as customData under ``prefix`` (nested mappings as nested dictionaries)."""
    for key in sorted(data):
        value = data[key]
        path = f"{prefix}:{key}"
        if isinstance(value, Mapping):
            _set_custom(prim, path, value)
        else:
            prim.SetCustomDataByKey(path, value)


def _bsdf_out(p: Pxr, prim: Any, name: str = "out") -> Any:
    o = prim.CreateOutput(name, p.Sdf.ValueTypeNames.Token)
    o.SetRenderType("BSDF")
    return o


def _bsdf_in(p: Pxr, shader: Any, name: str) -> Any:
    i = shader.CreateInput(name, p.Sdf.ValueTypeNames.Token)
    i.SetRenderType("BSDF")
    return i


def _material(p: Pxr, stage: Any, spec: MaterialSpec) -> Any:
    Sdf, UsdShade, Gf = p.Sdf, p.UsdShade, p.Gf
    T = Sdf.ValueTypeNames
    mat = UsdShade.Material.Define(stage, f"/World/Looks/{spec.name}")
    prim = mat.GetPrim()
    prim.AddAppliedSchema("MaterialXConfigAPI")
    prim.CreateAttribute("config:mtlx:version", T.String).Set(MTLX_CONFIG_VERSION)
    _set_custom(prim, "layertm", spec.provenance)

    ng = UsdShade.NodeGraph.Define(stage, mat.GetPath().AppendChild("Lobes"))
    prev = None
    for i, lb in enumerate(spec.lobes):
        sh = UsdShade.Shader.Define(stage, ng.GetPath().AppendChild(f"lobe{i}"))
        sh.CreateIdAttr("ND_generalized_schlick_bsdf")
        sh.CreateInput("color0", T.Color3f).Set(Gf.Vec3f(*lb.color0))
        sh.CreateInput("color82", T.Color3f).Set(Gf.Vec3f(1.0, 1.0, 1.0))
        sh.CreateInput("color90", T.Color3f).Set(Gf.Vec3f(*lb.color90))
        sh.CreateInput("exponent", T.Float).Set(float(lb.exponent))
        sh.CreateInput("roughness", T.Float2).Set(Gf.Vec2f(lb.alpha, lb.alpha))
        if lb.weight != 1.0:
            sh.CreateInput("weight", T.Float).Set(float(lb.weight))
        if lb.retro:
            sh.CreateInput("retroreflective", T.Bool).Set(True)
        out = _bsdf_out(p, sh)
        if prev is not None:
            add = UsdShade.Shader.Define(stage, ng.GetPath().AppendChild(f"sum{i}"))
            add.CreateIdAttr("ND_add_bsdf")
            _bsdf_in(p, add, "in1").ConnectToSource(prev)
            _bsdf_in(p, add, "in2").ConnectToSource(out)
            out = _bsdf_out(p, add)
        prev = out
    ng_out = _bsdf_out(p, ng, "bsdf")
    ng_out.ConnectToSource(prev)

    surf = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("Surface"))
    surf.CreateIdAttr("ND_surface")
    _bsdf_in(p, surf, "bsdf").ConnectToSource(ng_out)
    mat.CreateSurfaceOutput("mtlx").ConnectToSource(surf.CreateOutput("surface", T.Token))

    pv = preview_params(spec.lobes, spec.normal_albedo)
    prev_sh = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("PreviewSurface"))
    prev_sh.CreateIdAttr("UsdPreviewSurface")
    prev_sh.CreateInput("diffuseColor", T.Color3f).Set(Gf.Vec3f(*pv.diffuse))
    prev_sh.CreateInput("specularColor", T.Color3f).Set(Gf.Vec3f(*pv.specular))
    prev_sh.CreateInput("roughness", T.Float).Set(pv.roughness)
    prev_sh.CreateInput("useSpecularWorkflow", T.Int).Set(1)
    mat.CreateSurfaceOutput().ConnectToSource(prev_sh.CreateOutput("surface", T.Token))
    return mat


def build_stage(materials: Sequence[MaterialSpec], sphere: bool = True) -> tuple[Any, Any]:
    """A stage on a new anonymous layer with every material; returns (stage, layer)."""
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
    mats = [_material(p, stage, m) for m in materials]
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


def to_usd_bytes(materials: Sequence[MaterialSpec], fmt: str, sphere: bool = True) -> bytes:
    """Serialise: ``usda`` through ``layer.ExportToString()``, ``usdc`` through a temp file."""
    _, layer = build_stage(materials, sphere)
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
