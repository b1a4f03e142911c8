"""Textured inputs (the bake's maps): image nodes in .mtlx, UsdUVTexture in the USD preview.

A ``TextureRef`` replaces one input's constant. The MaterialX side must validate, read the file
relative to the document with no colour transform, and keep validating and generating in every
MaterialX release (the 1.38 document); the USD side must resolve its asset paths relative to the
layer, also after the folder moves, and satisfy USD's own MaterialX support (usdMtlx, slow).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdShade

from tests.usd_export import mtlx_versions as mv
from usd_export import materialx, usd
from usd_export.material import PREVIEW_NODE, MaterialSpec, TextureRef, check_textures
from usd_export.network import Add, DielectricBsdf, GSLobe, Layer, Network, OrenNayarBsdf

NET = Network(Layer(DielectricBsdf(1.5, 0.05),
                    Add((GSLobe((0.8, 0.6, 0.4), (0.9, 0.8, 0.7), 3.5, 0.35),
                         OrenNayarBsdf((0.3, 0.2, 0.1), 0.5, 0.8)))))
PREVIEW = usd.PreviewParams((0.2, 0.1, 0.05), (0.5, 0.4, 0.3), 0.6)
#: One of each way of reading: a colour map, a one-channel roughness map (vector2), a channel
#: of a packed map (G: through extract), a one-channel map on a colour (grey), the fourth
#: channel (A: vector4 + extract), and the preview's colour and roughness.
TEXTURES = {
    ("lobe1", "color0"): TextureRef("maps/lobe1_color0.exr", "RGB"),
    ("lobe1", "roughness"): TextureRef("maps/lobe1_roughness.exr", "R"),
    ("lobe1", "exponent"): TextureRef("maps/packed.exr", "G"),
    ("lobe2", "color"): TextureRef("maps/lobe1_roughness.exr", "R"),
    ("lobe0", "ior"): TextureRef("maps/packed.exr", "A"),
    (PREVIEW_NODE, "diffuseColor"): TextureRef("maps/preview_diffuse.exr", "RGB"),
    (PREVIEW_NODE, "roughness"): TextureRef("maps/packed.exr", "B"),
}
SPEC = MaterialSpec("Baked", NET, {"model": "tmx"}, PREVIEW, TEXTURES)


def _write_maps(folder: Path) -> None:
    """Small real OpenEXR files at the paths TEXTURES names (float32, 4 x 4)."""
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    (folder / "maps").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(7)
    files = {"lobe1_color0.exr": {"RGB": rng.random((4, 4, 3), dtype=np.float32)},
             "lobe1_roughness.exr": {"R": rng.random((4, 4), dtype=np.float32)},
             "packed.exr": {"RGBA": rng.random((4, 4, 4), dtype=np.float32)},
             "preview_diffuse.exr": {"RGB": rng.random((4, 4, 3), dtype=np.float32)}}
    for name, channels in files.items():
        OpenEXR.File(header, channels).write(str(folder / "maps" / name))


def _export(folder: Path) -> tuple[Path, Path]:
    """material.mtlx, material.usda and their maps in ``folder``."""
    _write_maps(folder)
    mtlx, usda = folder / "material.mtlx", folder / "material.usda"
    mtlx.write_bytes(materialx.to_mtlx_bytes([SPEC]))
    usda.write_bytes(usd.to_usd_bytes([SPEC], "usda", sphere=False))
    return mtlx, usda


def _read(path: Path):
    import MaterialX as mx

    doc = mx.createDocument()
    mx.readFromXmlFile(doc, str(path))
    return doc


def test_texture_refs_are_checked_naming_the_field():
    for kwargs, match in [({"path": "/abs/x.exr"}, "texture path"),
                          ({"path": "C:/x.exr"}, "texture path"),
                          ({"path": "maps\\x.exr"}, "texture path"),
                          ({"path": ""}, "texture path"),
                          ({"path": "x.exr", "channel": "Y"}, "texture channel")]:
        with pytest.raises(ValueError, match=match):
            TextureRef(**kwargs)
    for textures, match in [
        ({("lobe9", "color0"): TextureRef("x.exr")}, r"no such input of material 'M'; inputs: "),
        ({("lobe1", "exponent"): TextureRef("x.exr", "RGB")}, "a float input cannot read"),
        ({("lobe0", "scatter_mode"): TextureRef("x.exr")}, r"string input .*not texturable"),
        ({(PREVIEW_NODE, "diffuseColor"): TextureRef("x.exr", "R")}, r"use one of RGB"),
        ({("lobe1", "color0"): "x.exr"}, "must be a TextureRef"),
    ]:
        with pytest.raises(ValueError, match=r"textures\[.*" + match):
            check_textures(NET, textures, "M")  # type: ignore[arg-type]  # bad on purpose
        with pytest.raises(ValueError, match=r"textures\["):
            materialx.to_mtlx_bytes([MaterialSpec("M", NET, {}, PREVIEW, textures)])


def test_mtlx_reads_each_map_through_an_image_node_relative_to_the_document(tmp_path):
    import MaterialX as mx

    mtlx, _ = _export(tmp_path / "a")
    doc = _read(mtlx)
    assert doc.getVersionString() == "1.39"   # the 1.38 document, upgraded on reading
    ok, msg = materialx.validate(doc)
    assert ok, msg
    graph = doc.getNodeGraph("NG_Baked")
    images = {n.getName(): n for n in graph.getNodes() if n.getCategory() == "image"}
    assert {n: im.getType() for n, im in images.items()} == {
        "lobe1_color0_image": "color3", "lobe1_roughness_image": "float",
        "lobe1_exponent_image": "color3", "lobe2_color_image": "float",
        "lobe0_ior_image": "vector4"}
    for im in images.values():
        file = im.getInput("file")
        assert file.getType() == "filename" and not file.getColorSpace()  # read raw
        assert im.getInput("texcoord").getNodeName() == "uv"
        assert im.getInputValue("uaddressmode") == "clamp"
    assert graph.getNode("uv").getCategory() == "texcoord"
    # the lobes read them (through extract for one channel of several, convert for a
    # one-channel map on a colour or a vector2)
    lobe1 = graph.getNode("lobe1")
    assert lobe1.getInput("color0").getNodeName() == "lobe1_color0_image"
    assert lobe1.getInput("roughness").getNodeName() == "lobe1_roughness_convert"
    assert graph.getNode("lobe1_roughness_convert").getType() == "vector2"
    ext = graph.getNode("lobe1_exponent_extract")
    assert lobe1.getInput("exponent").getNodeName() == ext.getName()
    assert ext.getInputValue("index") == 1
    assert graph.getNode("lobe0_ior_extract").getInputValue("index") == 3
    assert graph.getNode("lobe2").getInput("color").getNodeName() == "lobe2_color_convert"
    assert not any(n.getName().startswith(PREVIEW_NODE) for n in graph.getNodes())  # USD only
    # untextured inputs keep their constants
    assert tuple(lobe1.getInputValue("color90").asTuple()) == pytest.approx((0.9, 0.8, 0.7))
    # the paths resolve against the document's folder, also after the folder moves
    shutil.move(str(tmp_path / "a"), str(tmp_path / "b"))
    moved = _read(tmp_path / "b" / "material.mtlx")
    search = mx.FileSearchPath(str(tmp_path / "b"))
    for im in moved.getNodeGraph("NG_Baked").getNodes("image"):
        found = search.find(mx.FilePath(im.getInputValue("file")))
        assert Path(found.asString()).is_file(), im.getInputValue("file")


def test_glsl_reads_the_maps_without_a_colour_transform(tmp_path):
    """With colour management on (MaterialX's default system, target lin_rec709), the maps get
    no transform; the same document with an sRGB file does (so the check can fail)."""
    import MaterialX as mx
    from MaterialX import PyMaterialXGenGlsl as mx_glsl
    from MaterialX import PyMaterialXGenShader as mx_gen

    def pixel_code(doc) -> str:
        lib = materialx.data_library()
        doc.setDataLibrary(lib)
        gen = mx_glsl.GlslShaderGenerator.create()
        cms = mx_gen.DefaultColorManagementSystem.create(gen.getTarget())
        cms.loadLibrary(lib)
        gen.setColorManagementSystem(cms)
        ctx = mx_gen.GenContext(gen)
        ctx.registerSourceCodeSearchPath(mx.getDefaultDataSearchPath())
        ctx.getOptions().targetColorSpaceOverride = "lin_rec709"
        return str(gen.generate("Baked", doc.getNode("Baked"), ctx)
                   .getSourceCode(mx_gen.PIXEL_STAGE))

    mtlx, _ = _export(tmp_path)
    code = pixel_code(_read(mtlx))
    assert "mx_image_color3" in code and "mx_image_float" in code
    assert "srgb_texture_to_lin_rec709" not in code
    srgb = _read(mtlx)
    srgb.getNodeGraph("NG_Baked").getNode("lobe1_color0_image").getInput("file") \
        .setColorSpace("srgb_texture")
    assert "srgb_texture_to_lin_rec709" in pixel_code(srgb)


def test_usd_maps_resolve_relative_to_the_layer_after_the_folder_moves(tmp_path):
    _export(tmp_path / "a")
    shutil.move(str(tmp_path / "a"), str(tmp_path / "b"))
    stage = Usd.Stage.Open(str(tmp_path / "b" / "material.usda"))
    mat = UsdShade.Material(stage.GetPrimAtPath("/World/Looks/Baked"))
    assets = {}
    for prim in Usd.PrimRange(mat.GetPrim()):
        if prim.IsA(UsdShade.Shader):
            for i in UsdShade.Shader(prim).GetInputs():
                if i.GetTypeName() == Sdf.ValueTypeNames.Asset:
                    assets[f"{prim.GetName()}.{i.GetBaseName()}"] = i.Get()
    assert len(assets) == 7   # five image nodes, two preview textures
    for where, asset in assets.items():
        assert asset.path.startswith("./maps/"), where   # anchored at the layer
        assert Path(asset.resolvedPath).is_file(), where
        assert Path(asset.resolvedPath).parent.parent == tmp_path / "b"
    # the preview: UsdUVTexture on the st primvar, raw data, clamped; colour -> rgb, B -> b
    pv = UsdShade.Shader(mat.GetPrim().GetChild(PREVIEW_NODE))
    diffuse = pv.GetInput("diffuseColor").GetConnectedSources()[0][0]
    tex = UsdShade.Shader(diffuse.source.GetPrim())
    assert tex.GetIdAttr().Get() == "UsdUVTexture" and diffuse.sourceName == "rgb"
    assert tex.GetInput("sourceColorSpace").Get() == "raw"
    assert tex.GetInput("wrapS").Get() == "clamp" and tex.GetInput("wrapT").Get() == "clamp"
    st = tex.GetInput("st").GetConnectedSources()[0][0]
    reader = UsdShade.Shader(st.source.GetPrim())
    assert reader.GetIdAttr().Get() == "UsdPrimvarReader_float2"
    assert reader.GetInput("varname").Get() == "st"
    rough = pv.GetInput("roughness").GetConnectedSources()[0][0]
    assert rough.sourceName == "b"
    assert rough.source.GetOutput("b").GetTypeName() == Sdf.ValueTypeNames.Float
    assert tuple(pv.GetInput("specularColor").Get()) == pytest.approx(PREVIEW.specular)


@pytest.mark.slow
def test_usd_own_materialx_support_reads_and_validates_the_textured_files(tmp_path):
    """usdMtlx (USD's MaterialX reader and shader registry, from usd-exchange in a side venv)
    opens the .mtlx as USD with every image, and finds no error at all in the .usda; the
    assets resolve in both."""
    try:
        mv.usdex_python()
    except Exception as exc:  # pip or venv failed: no registry, no ensurepip, ...
        pytest.skip(f"cannot install {mv.USDEX}: {exc}")
    mtlx, usda = _export(tmp_path)
    rep = mv.usd_probe([mtlx], [usda])
    m = rep["mtlx"][str(mtlx)]
    assert m["materials"] == ["/MaterialX/Materials/Baked"]
    ids = sorted(s["id"] for s in m["shaders"] if s["path"].startswith(m["materials"][0]))
    assert ids.count("ND_image_color3") == 2 and ids.count("ND_image_float") == 2
    assert "ND_image_vector4" in ids and "ND_layer_bsdf" in ids
    assert "ND_dielectric_bsdf" in ids and "ND_oren_nayar_diffuse_bsdf" in ids
    for s in m["shaders"] + rep["usd"][str(usda)]["shaders"]:
        for name, (path, resolved) in s["assets"].items():
            assert resolved and Path(resolved).is_file(), (s["path"], name, path)
    u = rep["usd"][str(usda)]
    assert u["errors"] == []
    assert sum(bool(s["assets"]) for s in u["shaders"]) == 7
