"""The writers: any network, node by node the same in .mtlx and USD; versions; the preview."""

from __future__ import annotations

import json

import pytest
from pxr import Sdf, Usd, UsdGeom, UsdShade

from usd_export import materialx, usd
from usd_export.material import MaterialSpec, node_inputs, preview_params, written_nodes
from usd_export.network import Add, DielectricBsdf, GSLobe, Layer, Network, OrenNayarBsdf

PROV = {"sourceStack": '{"layers":[]}', "model": "tm6", "fit": {"albedoMaxError": 0.01}}
#: A coat layered over a sum of a coloured Schlick lobe, a diffuse lobe and a dim rough lobe:
#: every kind of node the writers meet (leaf categories, layer, add chain).
NET = Network(Layer(DielectricBsdf(1.5, 0.05),
                    Add((GSLobe((0.8, 0.6, 0.4), (0.9, 0.8, 0.7), 3.5, 0.35),
                         OrenNayarBsdf((0.3, 0.2, 0.1), 0.5, 0.8),
                         GSLobe((0.1, 0.12, 0.14), (0.2, 0.2, 0.2), 2.0, 0.7, weight=0.5)))))
NORMAL = ((0.04, 0.04, 0.04), (0.5, 0.4, 0.3), (0.2, 0.15, 0.1), (0.05, 0.05, 0.06))


def _spec(name, network=NET, normal=NORMAL):
    return MaterialSpec(name, network, PROV, preview_params(network.leaves, normal))


def _open(data: bytes, fmt: str, tmp_path, stem: str = "x") -> Usd.Stage:
    path = tmp_path / f"{stem}.{fmt}"   # a new name each time: USD caches opened layers
    path.write_bytes(data)
    stage = Usd.Stage.Open(str(path))
    assert stage is not None
    return stage


_DOCS: list = []   # MaterialX elements are views: keep their documents alive


def _mtlx_graph(spec, **kw):
    doc = materialx.build_document([spec], **kw)
    doc.setDataLibrary(materialx.data_library())
    _DOCS.append(doc)
    return doc.getNodeGraph(f"NG_{spec.name}")


def _assert_same_network(mat: UsdShade.Material, graph) -> None:
    """The UsdShade network under ``mat`` is ``graph`` node by node: names, nodedefs, inputs
    (USD types as USD's MaterialX reader maps them), values and connections."""
    T = Sdf.ValueTypeNames
    term = mat.GetSurfaceOutput("mtlx").GetConnectedSources()[0][0]
    surf = UsdShade.Shader(term.source.GetPrim())
    assert surf.GetIdAttr().Get() == "ND_surface" and term.sourceName == "surface"
    assert not surf.GetOutput("surface").HasRenderType()
    bsdf = surf.GetInput("bsdf")
    assert bsdf.GetTypeName() == T.Token and bsdf.GetRenderType() == "BSDF"
    ng_src = bsdf.GetConnectedSources()[0][0]
    ng = UsdShade.NodeGraph(ng_src.source.GetPrim())
    assert ng.GetPrim().GetName() == "Lobes" and ng.GetOutput("bsdf").GetRenderType() == "BSDF"
    root = ng.GetOutput("bsdf").GetConnectedSources()[0][0]
    assert root.source.GetPrim().GetName() == graph.getOutput("bsdf").getNodeName()
    shaders = {p.GetName(): UsdShade.Shader(p) for p in ng.GetPrim().GetChildren()}
    assert list(shaders) == [n.getName() for n in graph.getNodes()]   # same names, same order
    for node in graph.getNodes():
        sh = shaders[node.getName()]
        assert sh.GetIdAttr().Get() == node.getNodeDef().getName()
        assert [i.GetBaseName() for i in sh.GetInputs()] == sorted(
            i.getName() for i in node.getInputs())
        for inp in node.getInputs():
            u = sh.GetInput(inp.getName())
            mtype = inp.getType()
            want = T.Token if mtype == "BSDF" else getattr(T, usd.SDF_TYPES[mtype])
            assert u.GetTypeName() == want, (node.getName(), inp.getName())
            assert (u.GetRenderType() == "BSDF") == (mtype == "BSDF")
            if inp.getNodeName():
                src = u.GetConnectedSources()[0][0]
                assert src.source.GetPrim().GetName() == inp.getNodeName()
                assert src.sourceName == "out"
            elif mtype == "filename":
                assert u.Get().path == "./" + inp.getValueString()
            elif mtype in ("color3", "vector2", "vector3", "vector4"):
                assert tuple(u.Get()) == pytest.approx(tuple(inp.getValue().asTuple()), rel=1e-6)
            elif mtype == "float":
                assert u.Get() == pytest.approx(inp.getValue(), rel=1e-6)
            else:
                assert u.Get() == inp.getValue()
        out = sh.GetOutput("out")
        assert (out.GetRenderType() == "BSDF") == (node.getType() == "BSDF")


@pytest.mark.parametrize("fmt", ["usda", "usdc"])
def test_stage_reopens_and_holds_the_mtlx_network_node_by_node(fmt, tmp_path):
    data = usd.to_usd_bytes([_spec("Gold")], fmt)
    if fmt == "usdc":
        assert data[:8] == b"PXR-USDC"
    stage = _open(data, fmt, tmp_path)
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/World")
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    mat = UsdShade.Material(stage.GetPrimAtPath("/World/Looks/Gold"))
    # usd-core does not know the schema (docs/export.md, section 5): read the authored list op
    assert "MaterialXConfigAPI" in mat.GetPrim().GetMetadata("apiSchemas").GetAddedOrExplicitItems()
    assert mat.GetPrim().GetAttribute("config:mtlx:version").Get() == "1.38"
    _assert_same_network(mat, _mtlx_graph(_spec("Gold")))


def test_nodes_are_named_by_the_tree_shape_and_node_inputs_list_what_is_written():
    nodes, root = written_nodes(NET)
    assert [(n.name, n.category) for n in nodes] == [
        ("lobe0", "dielectric_bsdf"), ("lobe1", "generalized_schlick_bsdf"),
        ("lobe2", "oren_nayar_diffuse_bsdf"), ("sum0", "add"),
        ("lobe3", "generalized_schlick_bsdf"), ("sum1", "add"), ("layer0", "layer")]
    assert root == "layer0"
    assert nodes[-1].links == (("top", "lobe0"), ("base", "sum1"))
    assert nodes[3].links == (("in1", "lobe1"), ("in2", "lobe2"))
    rows = node_inputs(NET)
    assert rows[:4] == [("lobe0", "weight", "float", 1.0), ("lobe0", "ior", "float", 1.5),
                        ("lobe0", "roughness", "vector2", (0.05, 0.05)),
                        ("lobe0", "scatter_mode", "string", "R")]
    # the .mtlx holds exactly these inputs, in this order, with these values
    graph = _mtlx_graph(_spec("Gold"))
    written = [(n.getName(), i.getName(), i.getType(), i.getValue()) for n in graph.getNodes()
               for i in n.getInputs() if i.getType() != "BSDF"]
    assert [r[:3] for r in written] == [r[:3] for r in rows]
    for (_, _, _, got), (_, _, _, want) in zip(written, rows, strict=True):
        got = tuple(got.asTuple()) if hasattr(got, "asTuple") else got
        assert got == pytest.approx(want, rel=1e-6) if not isinstance(want, str) else got == want
    # the same tree shape with other values: the same names
    other = Network(Layer(DielectricBsdf(1.3, 0.2), Add((
        GSLobe((0.1,) * 3, (0.2,) * 3, 1.5, 0.1), OrenNayarBsdf((0.5,) * 3, 0.1, 1.0),
        GSLobe((0.3,) * 3, (0.3,) * 3, 4.0, 0.9, weight=0.2)))))
    assert other.topology == NET.topology
    assert [r[:3] for r in node_inputs(other)] == [r[:3] for r in rows]


def test_materialx_option_sets_the_version_and_refuses_inputs_it_lacks(lobes):
    retro = Network.sum_of(lobes)   # the fixture's third lobe is retroreflective
    for value, version in (("1.38", "1.38"), ("1.39", "1.39"), ("1.39.5", "1.39")):
        doc = materialx.build_document([_spec("Gold")], materialx=value)
        assert doc.getVersionString() == version
    with pytest.raises(ValueError, match=r"materialx: material 'R' node lobe2 "
                                         r"\(generalized_schlick_bsdf\) writes 'retroreflective',"
                                         r" which needs materialx 1.39.5 or newer; got '1.38'"):
        materialx.to_mtlx_bytes([_spec("R", retro, NORMAL[:3])])
    with pytest.raises(ValueError, match=r"materialx: .*needs materialx 1\.39\.5.*got '1\.39'"):
        usd.to_usd_bytes([_spec("R", retro, NORMAL[:3])], "usda", materialx="1.39")
    assert materialx.check_features(retro, "1.39.5") == "1.39.5"
    assert materialx.check_features(NET, "1.38") == "1.38"
    data = materialx.to_mtlx_bytes([_spec("R", retro, NORMAL[:3])], materialx="1.39.5")
    assert b'<materialx version="1.39">' in data and b'name="retroreflective"' in data
    for bad in ("1.39.4", "1", None):
        with pytest.raises(ValueError, match=r"materialx: must be one of 1\.38, 1\.39, 1\.39\.5"):
            materialx.to_mtlx_bytes([_spec("Gold")], materialx=bad)


def test_preview_fallback_binding_and_provenance(tmp_path):
    stage = _open(usd.to_usd_bytes([_spec("Gold")], "usda"), "usda", tmp_path)
    mat = UsdShade.Material(stage.GetPrimAtPath("/World/Looks/Gold"))
    src = mat.ComputeSurfaceSource("")[0]
    assert src.GetIdAttr().Get() == "UsdPreviewSurface"
    assert mat.ComputeSurfaceSource("mtlx")[0].GetIdAttr().Get() == "ND_surface"
    assert src.GetInput("useSpecularWorkflow").Get() == 1
    # sharp forward lobes (the coat, alpha 0.05, and lobe1, alpha 0.35) are specular; the
    # Oren-Nayar lobe and the alpha 0.7 lobe diffuse
    assert tuple(src.GetInput("specularColor").Get()) == pytest.approx((0.54, 0.44, 0.34))
    assert tuple(src.GetInput("diffuseColor").Get()) == pytest.approx((0.25, 0.2, 0.16))
    w = (0.04, 0.4)
    alpha = (w[0] * 0.05 + w[1] * 0.35) / sum(w)
    assert src.GetInput("roughness").Get() == pytest.approx(alpha ** 0.5, rel=1e-5)
    sphere = stage.GetPrimAtPath("/World/Sphere")
    assert sphere.IsA(UsdGeom.Sphere)
    bound = UsdShade.MaterialBindingAPI(sphere).ComputeBoundMaterial()[0]
    assert bound.GetPath() == mat.GetPath()
    prim = mat.GetPrim()
    assert prim.GetCustomDataByKey("layertm:model") == "tm6"
    assert json.loads(prim.GetCustomDataByKey("layertm:sourceStack")) == {"layers": []}
    assert prim.GetCustomDataByKey("layertm:fit:albedoMaxError") == 0.01
    with pytest.raises(ValueError, match="preview: material 'P' needs its PreviewParams"):
        usd.to_usd_bytes([MaterialSpec("P", NET, PROV)], "usda")


def test_library_has_one_material_and_sphere_each_and_no_sphere_option(lobes, tmp_path):
    one = Network.sum_of(lobes[:1])
    specs = [_spec("A"), _spec("B", one, NORMAL[:1])]
    stage = _open(usd.to_usd_bytes(specs, "usda"), "usda", tmp_path)
    for name in ["A", "B"]:
        sph = stage.GetPrimAtPath(f"/World/Spheres/{name}")
        assert UsdShade.MaterialBindingAPI(sph).ComputeBoundMaterial()[0].GetPath() == \
            Sdf.Path(f"/World/Looks/{name}")
    # a single lobe needs no add node
    lobes_b = stage.GetPrimAtPath("/World/Looks/B/Lobes").GetChildren()
    assert [UsdShade.Shader(p).GetIdAttr().Get() for p in lobes_b] == \
        ["ND_generalized_schlick_bsdf"]
    bare = _open(usd.to_usd_bytes(specs, "usda", sphere=False), "usda", tmp_path, "bare")
    assert not bare.GetPrimAtPath("/World/Spheres") and not bare.GetPrimAtPath("/World/Sphere")


def test_mtlx_reads_back_validates_and_generates_glsl_of_every_node():
    import MaterialX as mx
    from MaterialX import PyMaterialXGenGlsl as mx_glsl
    from MaterialX import PyMaterialXGenShader as mx_gen

    data = materialx.to_mtlx_bytes([_spec("Gold"), ("Two", NET.leaves[1:3], '{"a":1}')])
    doc = mx.createDocument()
    mx.readFromXmlString(doc, data.decode())
    ok, msg = materialx.validate(doc)
    assert ok, msg
    assert [m.getName() for m in doc.getMaterialNodes()] == ["Gold", "Two"]
    assert json.loads(doc.getNode("Gold").getDocString()) == PROV
    assert doc.getNode("Two").getDocString() == '{"a":1}'
    gen = mx_glsl.GlslShaderGenerator.create()
    ctx = mx_gen.GenContext(gen)
    ctx.registerSourceCodeSearchPath(mx.getDefaultDataSearchPath())
    src = gen.generate("Gold", doc.getNode("Gold"), ctx).getSourceCode(mx_gen.PIXEL_STAGE)
    for fn in ("mx_dielectric_bsdf", "mx_generalized_schlick_bsdf", "mx_oren_nayar_diffuse_bsdf",
               "mx_add_bsdf"):
        assert fn in src
    assert "#define DIRECTIONAL_ALBEDO_METHOD 0" in src   # the analytic Ess our evaluator uses


def test_usdvalidation_reports_only_missing_mtlx_sdr_nodes(tmp_path):
    UsdValidation = pytest.importorskip("pxr.UsdValidation")
    path = tmp_path / "x.usda"
    path.write_bytes(usd.to_usd_bytes([_spec("Gold")], "usda"))
    vals = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(vals).Validate(Usd.Stage.Open(str(path)))
    names = {e.GetName() for e in errors}
    # usd-core has no registry entries for MaterialX nodes: only those false positives are allowed
    # (with usdMtlx's registry there are none: tests/usd_export/test_textures.py, slow)
    assert names <= {"MissingShaderIdInRegistry"}, [(e.GetName(), e.GetMessage()) for e in errors]
    assert errors   # the validators ran


def test_materialx_rejects_a_wrong_type_so_validation_is_not_vacuous():
    import MaterialX as mx

    doc = materialx.build_document([_spec("Gold")])
    doc.getNodeGraph("NG_Gold").getNode("lobe1").getInput("roughness").setType("float")
    back = mx.createDocument()
    mx.readFromXmlString(back, mx.writeToXmlString(doc))
    assert not materialx.validate(back)[0]


@pytest.mark.slow
def test_usd_own_materialx_support_finds_nothing_wrong_with_the_examples(tmp_path):
    """USD with usdMtlx (usd-exchange, side venv): every example's default .usda passes every
    validator, its ND_* shaders known to the registry; its .mtlx opens as a USD material."""
    from pathlib import Path

    import usd_export
    from service.schema import parse_stack
    from tests.usd_export import mtlx_versions as mv

    try:
        mv.usdex_python()
    except Exception as exc:  # pip or venv failed: no registry, no ensurepip, ...
        pytest.skip(f"cannot install {mv.USDEX}: {exc}")
    root = Path(__file__).resolve().parents[2] / "examples"
    mtlx, usda = [], []
    for path in sorted(root.glob("*.json")):
        stack = parse_stack(path.read_bytes())
        for fmt, files in (("mtlx", mtlx), ("usda", usda)):
            out = tmp_path / f"{path.stem}.{fmt}"
            out.write_bytes(usd_export.convert([stack], fmt).data)
            files.append(out)
    rep = mv.usd_probe(mtlx, usda)
    for p in usda:
        assert rep["usd"][str(p)]["errors"] == [], p.name
    for p in mtlx:
        m = rep["mtlx"][str(p)]
        assert m["materials"] == [f"/MaterialX/Materials/{p.stem}"]
        assert any(s["id"] == "ND_surface" for s in m["shaders"])


def test_both_writers_refuse_a_node_materialx_does_not_declare():
    """A leaf is written generically, so a leaf with an input its node definition lacks must be
    caught by MaterialX's validation, in the .mtlx and in the USD writer alike."""
    from dataclasses import dataclass
    from typing import ClassVar

    @dataclass(frozen=True)
    class Misspelt:
        category: ClassVar[str] = "generalized_schlick_bsdf"

        def inputs(self):
            return (("colour0", "color3", (0.5, 0.5, 0.5)),)

    net = Network.sum_of([Misspelt(), NET.leaves[1]])  # type: ignore[list-item]  # on purpose
    spec = MaterialSpec("Bad", net, {}, preview_params(net.leaves, NORMAL[:2]))
    for write in (lambda: materialx.to_mtlx_bytes([spec]),
                  lambda: usd.to_usd_bytes([spec], "usda")):
        with pytest.raises(RuntimeError, match=r"does not validate.*colour0"):
            write()
