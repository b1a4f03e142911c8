"""The UsdShade network: reopened by usd-core, walked, converted to MaterialX, validated, GLSL."""

from __future__ import annotations

import json

import pytest
from pxr import Sdf, Usd, UsdGeom, UsdShade

from usd_export import materialx, usd
from usd_export.testing import usd_material_to_mtlx

PROV = {"sourceStack": '{"layers":[]}', "model": "tm6", "fit": {"albedoMaxError": 0.01}}


def _spec(name, lobes):
    normal = tuple(lb.color0 for lb in lobes)
    return usd.MaterialSpec(name, tuple(lobes), normal, PROV)


def _open(data: bytes, fmt: str, tmp_path, stem: str = "x") -> Usd.Stage:
    path = tmp_path / f"{stem}.{fmt}"   # a new name each time: USD caches opened layers
    path.write_bytes(data)
    stage = Usd.Stage.Open(str(path))
    assert stage is not None
    return stage


def _walk(mat: UsdShade.Material) -> list[UsdShade.Shader]:
    """All shaders reachable from outputs:mtlx:surface, checking port types on the way."""
    out = mat.GetSurfaceOutput("mtlx")
    src = out.GetConnectedSources()[0]
    assert len(src) == 1
    surf = UsdShade.Shader(src[0].source.GetPrim())
    assert surf.GetIdAttr().Get() == "ND_surface"
    assert src[0].sourceName == "surface"
    term = surf.GetOutput("surface")
    assert term.GetTypeName() == Sdf.ValueTypeNames.Token and not term.HasRenderType()
    bsdf = surf.GetInput("bsdf")
    assert bsdf.GetTypeName() == Sdf.ValueTypeNames.Token and bsdf.GetRenderType() == "BSDF"
    ng_src = bsdf.GetConnectedSources()[0][0]
    ng = UsdShade.NodeGraph(ng_src.source.GetPrim())
    assert ng and ng.GetPrim().GetName() == "Lobes" and ng_src.sourceName == "bsdf"
    assert ng.GetOutput("bsdf").GetRenderType() == "BSDF"
    found: list[UsdShade.Shader] = []

    def visit(output) -> None:
        prim = output.GetPrim()
        if prim.IsA(UsdShade.NodeGraph):
            nxt = output.GetConnectedSources()[0][0]
            visit(nxt.source.GetOutput(nxt.sourceName))
            return
        sh = UsdShade.Shader(prim)
        assert output.GetTypeName() == Sdf.ValueTypeNames.Token
        assert output.GetRenderType() == "BSDF"
        found.append(sh)
        if sh.GetIdAttr().Get() == "ND_add_bsdf":
            for name in ("in1", "in2"):
                i = sh.GetInput(name)
                assert i.GetTypeName() == Sdf.ValueTypeNames.Token and i.GetRenderType() == "BSDF"
                s = i.GetConnectedSources()[0][0]
                visit(s.source.GetOutput(s.sourceName))
        else:
            assert sh.GetIdAttr().Get() == "ND_generalized_schlick_bsdf"

    visit(ng.GetOutput("bsdf"))
    return found


@pytest.mark.parametrize("fmt", ["usda", "usdc"])
def test_stage_reopens_and_network_walks_to_every_lobe(fmt, lobes, tmp_path):
    data = usd.to_usd_bytes([_spec("Gold", lobes)], fmt)
    if fmt == "usdc":
        assert data[:8] == b"PXR-USDC"
    stage = _open(data, fmt, tmp_path)
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/World")
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    mat = UsdShade.Material(stage.GetPrimAtPath("/World/Looks/Gold"))
    assert mat
    # usd-core does not know the schema (docs/export.md, section 5): read the authored list op,
    # not GetAppliedSchemas()
    assert "MaterialXConfigAPI" in mat.GetPrim().GetMetadata("apiSchemas").GetAddedOrExplicitItems()
    assert mat.GetPrim().GetAttribute("config:mtlx:version").Get() == "1.39"
    shaders = _walk(mat)
    schlick = sorted((s for s in shaders if s.GetIdAttr().Get() == "ND_generalized_schlick_bsdf"),
                     key=lambda s: s.GetPrim().GetName())
    adds = [s for s in shaders if s.GetIdAttr().Get() == "ND_add_bsdf"]
    assert len(schlick) == len(lobes) and len(adds) == len(lobes) - 1
    T = Sdf.ValueTypeNames
    for sh, lb in zip(schlick, lobes, strict=True):
        types = {i.GetBaseName(): i.GetTypeName() for i in sh.GetInputs()}
        assert types["color0"] == T.Color3f and types["color90"] == T.Color3f
        assert types["color82"] == T.Color3f and types["roughness"] == T.Float2
        assert types["exponent"] == T.Float
        assert tuple(sh.GetInput("color0").Get()) == pytest.approx(lb.color0, rel=1e-6)
        assert tuple(sh.GetInput("color82").Get()) == (1.0, 1.0, 1.0)
        assert tuple(sh.GetInput("roughness").Get()) == pytest.approx((lb.alpha,) * 2, rel=1e-6)
        retro = sh.GetInput("retroreflective")
        if lb.retro:
            assert retro.GetTypeName() == T.Bool and retro.Get() is True
        else:
            assert not retro  # authored only when true: older MaterialX lacks the input


def test_preview_fallback_binding_and_provenance(lobes, tmp_path):
    stage = _open(usd.to_usd_bytes([_spec("Gold", lobes)], "usda"), "usda", tmp_path)
    mat = UsdShade.Material(stage.GetPrimAtPath("/World/Looks/Gold"))
    src = mat.ComputeSurfaceSource("")[0]
    assert src.GetIdAttr().Get() == "UsdPreviewSurface"
    assert mat.ComputeSurfaceSource("mtlx")[0].GetIdAttr().Get() == "ND_surface"
    assert src.GetInput("useSpecularWorkflow").Get() == 1
    sphere = stage.GetPrimAtPath("/World/Sphere")
    assert sphere.IsA(UsdGeom.Sphere)
    bound = UsdShade.MaterialBindingAPI(sphere).ComputeBoundMaterial()[0]
    assert bound.GetPath() == mat.GetPath()
    prim = mat.GetPrim()
    assert prim.GetCustomDataByKey("layertm:model") == "tm6"
    assert json.loads(prim.GetCustomDataByKey("layertm:sourceStack")) == {"layers": []}
    assert prim.GetCustomDataByKey("layertm:fit:albedoMaxError") == 0.01


def test_library_has_one_material_and_sphere_each_and_no_sphere_option(lobes, tmp_path):
    specs = [_spec("A", lobes), _spec("B", lobes[:1])]
    stage = _open(usd.to_usd_bytes(specs, "usda"), "usda", tmp_path)
    for name in ["A", "B"]:
        sph = stage.GetPrimAtPath(f"/World/Spheres/{name}")
        assert UsdShade.MaterialBindingAPI(sph).ComputeBoundMaterial()[0].GetPath() == \
            Sdf.Path(f"/World/Looks/{name}")
    # a single lobe needs no add node
    assert [s.GetIdAttr().Get() for s in _walk(UsdShade.Material(
        stage.GetPrimAtPath("/World/Looks/B")))] == ["ND_generalized_schlick_bsdf"]
    bare = _open(usd.to_usd_bytes(specs, "usda", sphere=False), "usda", tmp_path, "bare")
    assert not bare.GetPrimAtPath("/World/Spheres") and not bare.GetPrimAtPath("/World/Sphere")


@pytest.mark.parametrize("fmt", ["usda", "usdc"])
def test_usd_network_converts_to_valid_materialx_and_generates_glsl(fmt, lobes, tmp_path):
    import MaterialX as mx
    from MaterialX import PyMaterialXGenGlsl as mx_glsl
    from MaterialX import PyMaterialXGenShader as mx_gen

    stage = _open(usd.to_usd_bytes([_spec("Gold", lobes)], fmt), fmt, tmp_path)
    doc = usd_material_to_mtlx(stage.GetPrimAtPath("/World/Looks/Gold"))
    ok, msg = doc.validate()
    assert ok, msg
    ids = sorted(n.getNodeDefString() or n.getNodeDef().getName() for n in doc.getNodes()
                 if n.getType() == "BSDF")
    assert ids.count("ND_generalized_schlick_bsdf") == 3 and ids.count("ND_add_bsdf") == 2
    gen = mx_glsl.GlslShaderGenerator.create()
    ctx = mx_gen.GenContext(gen)
    ctx.registerSourceCodeSearchPath(mx.getDefaultDataSearchPath())
    # FIS, the default: MaterialX 1.39.5 emits GLSL that does not compile with
    # SPECULAR_ENVIRONMENT_NONE (an undeclared u_refractionTwoSided)
    fis = mx_gen.HwSpecularEnvironmentMethod.SPECULAR_ENVIRONMENT_FIS
    assert ctx.getOptions().hwSpecularEnvironmentMethod == fis
    shader = gen.generate("Gold", doc.getNode("Gold"), ctx)
    src = shader.getSourceCode(mx_gen.PIXEL_STAGE)
    assert "mx_generalized_schlick_bsdf" in src and "mx_add_bsdf" in src
    assert "#define DIRECTIONAL_ALBEDO_METHOD 0" in src   # the analytic Ess our evaluator uses


def test_usdvalidation_reports_only_missing_mtlx_sdr_nodes(lobes, tmp_path):
    UsdValidation = pytest.importorskip("pxr.UsdValidation")
    path = tmp_path / "x.usda"
    path.write_bytes(usd.to_usd_bytes([_spec("Gold", lobes)], "usda"))
    vals = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(vals).Validate(Usd.Stage.Open(str(path)))
    names = {e.GetName() for e in errors}
    # usd-core has no registry entries for MaterialX nodes: only those false positives are allowed.
    assert names <= {"MissingShaderIdInRegistry"}, [(e.GetName(), e.GetMessage()) for e in errors]


def test_mtlx_document_validates_and_reads_back(lobes):
    data = materialx.to_mtlx_bytes([("Gold", lobes, '{"a":1}'), ("Two", lobes[:2], "")])
    import MaterialX as mx

    doc = mx.createDocument()
    mx.readFromXmlString(doc, data.decode())
    ok, msg = materialx.validate(doc)
    assert ok, msg
    assert [m.getName() for m in doc.getMaterialNodes()] == ["Gold", "Two"]
    ng = doc.getNodeGraph("NG_Gold")
    retro = [n.getName() for n in ng.getNodes() if n.getInput("retroreflective") is not None]
    assert retro == ["lobe2"]
    assert doc.getNode("Gold").getDocString() == '{"a":1}'


def test_materialx_rejects_a_wrong_type_so_validation_is_not_vacuous(lobes):
    doc = materialx.build_document([("Gold", lobes, "")])
    doc.getNodeGraph("NG_Gold").getNode("lobe0").getInput("roughness").setType("float")
    assert not materialx.validate(doc)[0]
