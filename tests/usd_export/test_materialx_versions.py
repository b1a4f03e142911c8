"""The exports in the MaterialX releases users have (1.38.10 ... 1.39.5), and the versions table.

Each example and each stack of the validation suite is exported alone at the default
(``usd_export.convert([stack], "mtlx")``, what ``layertm convert NAME.json -o NAME.mtlx``
writes) and handed to MaterialX 1.38.10, 1.39.0, 1.39.4 and 1.39.5, each installed from the
registry in its own cached venv (tests/usd_export/mtlx_versions.py, ``.venv/mtlx-<version>/``):
the document must be read, validate against that release's data library, and give GLSL, OSL
and MDL code for its material. A ``materialx="1.39.5"`` document (a retroreflective lobe) loads
in 1.39.5 and is refused by the older releases, each with its own message. Each release's data
library declares exactly the features ``usd_export.versions.FEATURES`` says it has.

A case listed in KNOWN_FAILURES is a strict xfail (the message as measured), so the export that
fixes it turns it into an unexpected pass (then remove the entry). None is listed today.
Timing: the probes take about 2 s CPU for the four releases with the venvs cached (the exports'
fits about 3 s more); the first run also makes the four venvs (40-55 MB each, one ``pip
install`` each: about 6 s each on a quiet machine, 25 s each under load, at most
``INSTALL_TIMEOUT`` each).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from tests.usd_export import mtlx_versions as mv

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = tuple(p.stem for p in sorted((ROOT / "examples").glob("*.json")))
SUITE = tuple(f"validation/{p.stem}" for p in sorted((ROOT / "examples" / "validation")
                                                      .glob("*.json")))
#: (version, document) -> what that release says of today's default export (measured).
KNOWN_FAILURES: dict[tuple[str, str], str] = {}


def _cases() -> list[Any]:
    return [pytest.param(v, n, id=f"{v}-{n}",
                         marks=[pytest.mark.xfail(strict=True, reason=KNOWN_FAILURES[v, n])]
                         if (v, n) in KNOWN_FAILURES else [])
            for v in mv.VERSIONS for n in EXAMPLES + SUITE]


@pytest.fixture(scope="module")
def exports() -> dict[str, bytes]:
    """example or suite name -> its default ``.mtlx`` export (one material per document)."""
    import usd_export
    from service.schema import parse_stack

    return {n: usd_export.convert([parse_stack((ROOT / "examples" / f"{n}.json").read_bytes())],
                                  "mtlx").data
            for n in EXAMPLES + SUITE}


_REPORTS: dict[str, dict[str, mv.Report]] = {}


def _installed(version: str) -> None:
    """Skip if the release cannot be installed (no registry, no ensurepip, ...)."""
    try:
        mv.venv_python(version)
    except Exception as exc:
        err = getattr(exc, "stderr", b"") or b""
        pytest.skip(f"cannot install materialx=={version}: {exc} {err.decode()[-300:]}")


def _reports(version: str, exports: dict[str, bytes]) -> dict[str, mv.Report]:
    """One probe run per release and test session."""
    if version not in _REPORTS:
        _installed(version)
        _REPORTS[version] = mv.check(version, exports)
    return _REPORTS[version]


@pytest.mark.slow
@pytest.mark.parametrize(("version", "name"), _cases())
def test_default_export_loads_validates_and_generates(exports: dict[str, bytes], version: str,
                                                       name: str) -> None:
    report = _reports(version, exports)[name]
    problems = report.failures()
    assert not problems, f"MaterialX {version} on {name}.mtlx:\n" + "\n".join(problems)
    assert len(report.generated) == 1


@pytest.mark.slow
@pytest.mark.parametrize("version", mv.VERSIONS)
def test_a_textured_layered_document_loads_validates_and_generates(version: str) -> None:
    """The bake's kind of document (image, extract, convert, texcoord nodes feeding a coat over
    a sum) at the default: the same in every release."""
    from tests.usd_export.test_textures import SPEC
    from usd_export import materialx

    _installed(version)
    report = mv.check(version, {"textured": materialx.to_mtlx_bytes([SPEC])})["textured"]
    assert report.failures() == [] and list(report.generated) == ["Baked"]


#: What each older release says of a 1.39.5 document (measured): 1.38.10 refuses the 1.39
#: document as a future version, 1.39.0-1.39.4 the input their node definition lacks.
REFUSALS_1395 = {
    "1.38.10": "Future document version",
    "1.39.0": "Input 'retroreflective' doesn't match declaration",
    "1.39.4": "Input 'retroreflective' doesn't match declaration",
}


@pytest.mark.slow
@pytest.mark.parametrize("version", mv.VERSIONS)
def test_a_1395_document_loads_in_1395_and_is_refused_clearly_before(version: str) -> None:
    from usd_export import materialx
    from usd_export.material import MaterialSpec, preview_params
    from usd_export.network import GSLobe, Network

    lobes = (GSLobe((0.5, 0.4, 0.3), (0.9, 0.9, 0.9), 5.0, 0.3),
             GSLobe((0.1, 0.1, 0.1), (0.1, 0.1, 0.1), 3.0, 0.5, retro=True))
    net = Network.sum_of(lobes)
    spec = MaterialSpec("Retro", net, {}, preview_params(lobes, ((0.5,) * 3, (0.1,) * 3)))
    data = materialx.to_mtlx_bytes([spec], materialx="1.39.5")
    _installed(version)
    problems = mv.check(version, {"retro": data})["retro"].failures()
    if version == "1.39.5":
        assert problems == []
    else:
        assert problems and REFUSALS_1395[version] in problems[0], problems


#: feature -> (node definition, input) that carries it.
FEATURE_INPUTS = {
    "color82": ("ND_generalized_schlick_bsdf", "color82"),
    "thinfilm": ("ND_dielectric_bsdf", "thinfilm_thickness"),
    "oren_nayar_energy_compensation": ("ND_oren_nayar_diffuse_bsdf", "energy_compensation"),
    "sheen_mode": ("ND_sheen_bsdf", "mode"),
    "surface_thin_walled": ("ND_surface", "thin_walled"),
    "open_pbr_surface": ("ND_open_pbr_surface_surfaceshader", "base_color"),
    "retroreflective": ("ND_generalized_schlick_bsdf", "retroreflective"),
}
#: What the default writes besides those: every node and input must be declared everywhere.
PORTABLE_INPUTS = [("ND_generalized_schlick_bsdf", i) for i in
                   ("weight", "color0", "color90", "exponent", "roughness")] + [
    ("ND_dielectric_bsdf", i) for i in ("weight", "ior", "roughness", "scatter_mode")] + [
    ("ND_oren_nayar_diffuse_bsdf", i) for i in ("weight", "color", "roughness")] + [
    ("ND_layer_bsdf", "top"), ("ND_layer_bsdf", "base"), ("ND_add_bsdf", "in1"),
    ("ND_surface", "bsdf"), ("ND_image_color3", "file"), ("ND_image_float", "uaddressmode"),
    ("ND_image_vector4", "texcoord"), ("ND_texcoord_vector2", "index"),
    ("ND_extract_color3", "index"), ("ND_extract_vector4", "in"),
    ("ND_convert_float_vector2", "in"), ("ND_convert_float_color3", "in")]


@pytest.mark.slow
@pytest.mark.parametrize("version", mv.VERSIONS)
def test_each_release_declares_the_features_the_versions_table_gives_it(version: str) -> None:
    from usd_export import versions as vs

    assert set(FEATURE_INPUTS) == set(vs.FEATURES)
    line = "1.39.5" if version == "1.39.5" else version.rsplit(".", 1)[0]   # "1.39.4" -> "1.39"
    _installed(version)
    pairs = [FEATURE_INPUTS[f] for f in sorted(vs.FEATURES)] + PORTABLE_INPUTS
    got = mv.declared(version, pairs)
    want = [vs.supports(line, f) for f in sorted(vs.FEATURES)] + [True] * len(PORTABLE_INPUTS)
    assert dict(zip(map(str, pairs), got, strict=True)) == \
        dict(zip(map(str, pairs), want, strict=True))


def test_the_portable_document_renders_as_the_1_39_one() -> None:
    """In the pinned MaterialX, the default (1.38) document, upgraded on reading, gives the same
    GLSL, OSL and MDL as the same material written as 1.39: the upgrade changes nothing."""
    import MaterialX as mx
    from MaterialX import PyMaterialXGenGlsl, PyMaterialXGenMdl, PyMaterialXGenOsl
    from MaterialX import PyMaterialXGenShader as mx_gen

    from tests.usd_export.test_usd import NET
    from usd_export import materialx
    from usd_export.material import MaterialSpec

    def code(data: bytes, cls: Any) -> str:
        doc = mx.createDocument()
        mx.readFromXmlString(doc, data.decode())
        doc.setDataLibrary(materialx.data_library())
        gen = cls.create()
        ctx = mx_gen.GenContext(gen)
        ctx.registerSourceCodeSearchPath(mx.getDefaultDataSearchPath())
        return str(gen.generate("Gold", doc.getNode("Gold"), ctx)
                   .getSourceCode(mx_gen.PIXEL_STAGE))

    spec = MaterialSpec("Gold", NET, {})
    old = materialx.to_mtlx_bytes([spec])
    new = materialx.to_mtlx_bytes([spec], materialx="1.39")
    assert b'version="1.38"' in old and b'version="1.39"' in new
    for cls in (PyMaterialXGenGlsl.GlslShaderGenerator, PyMaterialXGenOsl.OslShaderGenerator,
                PyMaterialXGenMdl.MdlShaderGenerator):
        assert code(old, cls) == code(new, cls)


# -- usd_export.versions: the option's values and the features (fast, the installed MaterialX) --

def test_supports_follows_the_oldest_release_of_each_feature() -> None:
    from usd_export import versions as vs

    assert vs.DEFAULT_MATERIALX in vs.MATERIALX_VERSIONS
    assert not vs.supports("1.38", "color82") and vs.supports("1.39", "color82")
    assert not vs.supports("1.39", "retroreflective") and vs.supports("1.39.5", "retroreflective")
    assert not any(vs.supports(vs.DEFAULT_MATERIALX, f) for f in vs.FEATURES)
    assert [vs.document_version(v) for v in vs.MATERIALX_VERSIONS] == ["1.38", "1.39", "1.39"]


@pytest.mark.parametrize("bad", ["1.39.4", "1.40", "", None, 1.39])
def test_an_unknown_materialx_value_is_refused_naming_the_option(bad: object) -> None:
    from usd_export import versions as vs

    with pytest.raises(ValueError, match=r"materialx: must be one of 1\.38, 1\.39, 1\.39\.5"):
        vs.check_materialx(bad)
    with pytest.raises(ValueError, match="materialx"):
        vs.supports(bad, "color82")  # type: ignore[arg-type]  # the bad value is the point


def test_unknown_feature_is_refused() -> None:
    from usd_export import versions as vs

    with pytest.raises(ValueError, match="feature: must be one of"):
        vs.supports("1.39", "colour82")


def test_every_feature_is_declared_by_the_installed_materialx() -> None:
    """The pinned MaterialX (1.39.5) declares every feature (the older releases: slow test)."""
    from usd_export import versions as vs
    from usd_export.materialx import data_library

    lib = data_library()
    for feature in vs.FEATURES:
        nodedef, inp = FEATURE_INPUTS[feature]
        nd = lib.getNodeDef(nodedef)
        assert nd is not None and nd.getActiveInput(inp) is not None, (nodedef, inp)
