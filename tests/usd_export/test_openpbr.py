"""The OpenPBR target: the evaluator against MaterialX's sources, the fit's physics, the files."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

import tm_core
from tm_core.presets import PRESETS
from usd_export import network
from usd_export.openpbr import OpenPBRReport, OpenPBRSurface, convert_openpbr, fit_openpbr
from usd_export.openpbr import surface as op

MX_LIB = Path(__import__("MaterialX").__file__).parent / "libraries"

GOLD = PRESETS["gold"]
#: A smooth-ish coat over gold, and dust over copper: the coat, the tint and the fuzz.
COATED_GOLD = tm_core.Stack((tm_core.Dielectric(1.5, 0.05),
                             tm_core.Conductor(GOLD[0], GOLD[1], 0.2)), name="coated_gold")
DUSTY = tm_core.Stack((tm_core.Dielectric(1.5, 0.1),
                       tm_core.Medium(1.0, (2.0, 2.0, 2.0), (0.0, 0.1, 0.3), 0.0),
                       tm_core.Conductor(PRESETS["copper"][0], PRESETS["copper"][1], 0.1)),
                      name="dusty_copper")
#: Every part at once, with values away from the clamps.
EVERYTHING = OpenPBRSurface((0.9, 0.6, 0.3), (0.7, 0.8, 0.9), 0.5, 1.0, (0.8, 0.7, 0.5), 0.4,
                            1.6, 1.0, 0.4, (0.9, 0.5, 0.2), 0.6)


def _dirs(theta_deg: np.ndarray, phi_deg: np.ndarray | float = 0.0) -> np.ndarray:
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.stack(np.broadcast_arrays(np.sin(t) * np.cos(p), np.sin(t) * np.sin(p),
                                        np.cos(t)), axis=-1)


@pytest.fixture(scope="module")
def fits() -> dict[str, object]:
    return {s.name: fit_openpbr(s) for s in (COATED_GOLD, DUSTY)}


# ---------------------------------------------------------------- the evaluator vs MaterialX

def test_split_sum_terms_add_up_to_the_networks_ess() -> None:
    mu, alpha = np.linspace(0.02, 1.0, 25), np.array([1e-4, 0.05, 0.3, 0.7, 1.0])
    for a in alpha:
        ab = op._split_sum(mu, float(a))
        np.testing.assert_allclose(ab.sum(-1), network.ess_analytic(mu, a), rtol=0, atol=1e-12)


def test_the_constants_are_materialxs() -> None:
    sheen = (MX_LIB / "pbrlib/genglsl/lib/mx_microfacet_sheen.glsl").read_text()
    for c in ("0.0206607", "1.58491", "0.0379424", "1.32227", "-0.193854", "-1.14885", "1.7932",
              "0.95943", "0.046391", "0.000654023", "-0.0207818", "0.119681", "1.26264",
              "-1.92021", "2.58126", "0.813703", "0.310327", "2.60994", "0.0000254053",
              "1.71228", "1.71506", "1.34174", "clamp(roughness, 0.01, 1.0)"):
        assert c in sheen, c
    spec = (MX_LIB / "pbrlib/genglsl/lib/mx_microfacet_specular.glsl").read_text()
    assert "const float COS_THETA_MAX = 1.0 / 7.0;" in spec
    graph = (MX_LIB / "bxdf/open_pbr_surface.mtlx").read_text()
    for needle in ('<input name="in2" type="float" value="4.0" />', 'value="0.25"',
                   'name="Kcoat"', '<input name="mode" type="string" value="zeltner" />'):
        assert needle in graph, needle


def test_hoffman_schlick_passes_through_f0_f82_and_one() -> None:
    f0, f82 = np.array([0.9, 0.6, 0.3]), np.array([0.7, 0.8, 0.95])
    np.testing.assert_allclose(op.hoffman_schlick(np.array(1.0), f0, f82), f0, atol=1e-15)
    np.testing.assert_allclose(op.hoffman_schlick(np.array(0.0), f0, f82), 1.0, atol=1e-15)
    schlick = f0 + (1 - f0) * (6 / 7) ** 5
    np.testing.assert_allclose(op.hoffman_schlick(np.array(1 / 7), f0, f82), schlick * f82,
                               rtol=1e-12)
    # With F82 = 1 it is the plain Schlick curve of usd_export.network.
    x = np.linspace(0, 1, 11)
    np.testing.assert_allclose(op.hoffman_schlick(x, f0, np.ones(3)),
                               network.schlick(x, f0, np.ones(3), 5.0), atol=1e-14)


def test_albedo_is_the_integral_of_evaluate() -> None:
    """The quadrature albedo equals a brute-force integral of f cos over the hemisphere."""
    n_t, n_p = 400, 200
    t = (np.arange(n_t) + 0.5) / n_t * (np.pi / 2)
    p = (np.arange(n_p) + 0.5) / n_p * np.pi                    # symmetric about the plane
    wo = _dirs(np.degrees(t)[:, None], np.degrees(p)[None, :])
    dw = (np.pi / 2 / n_t) * (np.pi / n_p) * 2.0 * np.sin(t)[:, None]
    rough = dataclasses.replace(EVERYTHING, coat_roughness=0.6, specular_roughness=0.7)
    for theta in (0.0, 40.0, 70.0):
        wi = _dirs(np.array(theta))
        brute = np.sum(op.evaluate(rough, wi, wo) * dw[..., None], axis=(0, 1))
        quad = op.albedo(rough, np.cos(np.radians(theta)))
        np.testing.assert_allclose(quad, brute, rtol=0, atol=2.5e-3)


def test_the_fuzz_ltc_integrates_to_one() -> None:
    n_t, n_p = 300, 300
    t = (np.arange(n_t) + 0.5) / n_t * (np.pi / 2)
    p = (np.arange(n_p) + 0.5) / n_p * 2 * np.pi
    wo = _dirs(np.degrees(t)[:, None], np.degrees(p)[None, :])
    dw = (np.pi / 2 / n_t) * (2 * np.pi / n_p) * np.sin(t)[:, None]
    for theta in (0.0, 50.0, 80.0):
        wi = _dirs(np.array(theta))
        mu = np.cos(np.radians(theta))
        for r in (0.2, 0.6, 1.0):
            total = np.sum(op._zeltner_ltc(wi, wo, np.array(mu), r) * dw)
            assert abs(total - 1.0) < 2e-3, (theta, r, total)


def test_below_the_horizon_is_zero() -> None:
    wi, wo = _dirs(np.array(30.0)), _dirs(np.array(100.0))
    assert np.all(op.evaluate(EVERYTHING, wi, wo) == 0)
    assert np.all(op.evaluate(EVERYTHING, wo, wi) == 0)


# ---------------------------------------------------------------- the fit's physics

@pytest.mark.slow
def test_fitted_surfaces_conserve_energy(fits: dict[str, object]) -> None:
    mu = np.cos(np.radians(np.r_[0:89:1.0, 89.0]))
    for name, fit in fits.items():
        a = op.albedo(fit.surface, mu)  # type: ignore[attr-defined]
        assert a.max() <= 1.0, (name, float(a.max()))


@pytest.mark.slow
def test_the_coat_reflects_neutrally_and_physically(fits: dict[str, object]) -> None:
    """The coat is the stack's interface (index, roughness), and its reflection is grey."""
    fit = fits["coated_gold"]
    s = fit.surface  # type: ignore[attr-defined]
    assert (s.coat_weight, s.coat_ior) == (1.0, 1.5)
    assert s.coat_roughness == pytest.approx(np.sqrt(0.05), rel=1e-5)
    wi = _dirs(np.array([0.0, 30.0, 60.0, 80.0]))[:, None, :]
    wo = _dirs(np.linspace(0, 85, 18)[None, :], 180.0)
    coat = op.evaluate(s, wi, wo) - op.evaluate(s, wi, wo, coat_reflection=False)
    assert coat.max() > 0
    spread = np.abs(coat - coat.mean(axis=-1, keepdims=True)).max()
    assert spread <= 1e-3 * coat.max()
    assert all(name != "coat_color" or v == (1.0, 1.0, 1.0) for name, _, v in s.inputs())


@pytest.mark.slow
def test_fits_follow_the_model(fits: dict[str, object]) -> None:
    """Regression bounds, about 10 % over what was measured (0.060 / 0.074 and 0.105 / 0.346:
    docs/openpbr.md): a worse fit fails."""
    for name, albedo_max, l1 in (("coated_gold", 0.066, 0.082), ("dusty_copper", 0.115, 0.38)):
        e = fits[name].errors  # type: ignore[attr-defined]
        assert e.albedo_max <= albedo_max and e.brdf_rel_l1 <= l1, (name, e)
    dusty = fits["dusty_copper"].surface  # type: ignore[attr-defined]
    assert dusty.coat_color != (1.0, 1.0, 1.0)        # the medium absorbs under the coat


def test_a_stack_without_a_conductor_base_is_refused() -> None:
    stack = tm_core.Stack((tm_core.Dielectric(1.5, 0.1), tm_core.Diffuse(0.5)))
    with pytest.raises(ValueError, match=r"^stack: the openpbr target needs a conductor base"):
        fit_openpbr(stack)


def test_a_black_stack_fits_with_finite_errors() -> None:
    # an opaque absorber over the metal and no interface on top: the model's BRDF is zero, so
    # the relative BRDF errors are 0 (as the lobe target's), not a division by zero (the
    # service runs the fit with divide/invalid/over raising: it answered 422 to a valid stack)
    black = tm_core.Stack((tm_core.Medium(10.0, 0.0, 1e5), tm_core.Conductor(GOLD[0], GOLD[1])))
    with np.errstate(divide="raise", over="raise", invalid="raise"):
        errors = fit_openpbr(black, "tmx").errors
    assert (errors.brdf_rel_l1, errors.brdf_rel_l2) == (0.0, 0.0)
    assert np.isfinite(errors.albedo_max)


# ---------------------------------------------------------------- the files

BARE = tm_core.Stack((tm_core.Conductor(GOLD[0], GOLD[1], 0.3),), name="bare gold")


@pytest.fixture(scope="module")
def files(fits: dict[str, object]) -> dict[str, bytes]:
    """Both formats of a library of two materials (the fit is the module's, done once)."""
    from usd_export.openpbr import preview, provenance
    from usd_export.openpbr.files import OpenPBRMaterial, to_mtlx_bytes, to_usd_bytes

    mats = [OpenPBRMaterial(name, f.surface, provenance(stack, f), preview(f.surface))
            for name, stack, f in (("bare_gold", BARE, fit_openpbr(BARE)),
                                   ("coated_gold", COATED_GOLD, fits["coated_gold"]))]
    return {"mtlx": to_mtlx_bytes(mats), "usda": to_usd_bytes(mats, "usda")}


def test_convert_refuses_bad_arguments() -> None:
    with pytest.raises(ValueError, match=r"^fmt: "):
        convert_openpbr([BARE], "obj")
    with pytest.raises(ValueError, match=r"^stacks: "):
        convert_openpbr([], "mtlx")
    with pytest.raises(ValueError, match=r"^names: "):
        convert_openpbr([BARE], "mtlx", names=["a", "b"])
    with pytest.raises(ValueError, match=r"^materialx: .*1\.39 or later.*got 1\.38"):
        convert_openpbr([BARE], "mtlx", materialx="1.38")
    with pytest.raises(ValueError, match=r"^materialx: must be one of"):
        convert_openpbr([BARE], "mtlx", materialx="2.0")


@pytest.mark.slow
def test_the_mtlx_document_is_open_pbr_surfaces_with_provenance(files: dict[str, bytes]) -> None:
    import MaterialX as mx

    from usd_export.materialx import validate

    doc = mx.createDocument()
    mx.readFromXmlString(doc, files["mtlx"].decode())
    assert doc.getVersionString() == "1.39"
    assert validate(doc)[0]
    mats = doc.getMaterialNodes()
    assert [m.getName() for m in mats] == ["bare_gold", "coated_gold"]
    for m in mats:
        shader = m.getConnectedNode("surfaceshader")
        assert shader.getCategory() == "open_pbr_surface"
        prov = json.loads(m.getDocString())
        assert prov["target"] == "openpbr" and prov["minMaterialXVersion"] == "1.39"
        assert json.loads(prov["sourceStack"])["name"] in ("bare gold", "coated_gold")
    bare = mats[0].getConnectedNode("surfaceshader")
    assert bare.getInput("coat_weight") is None and bare.getInput("fuzz_weight") is None
    assert convert_openpbr([BARE, COATED_GOLD], "mtlx").data == files["mtlx"]   # the same


@pytest.mark.slow
def test_the_usd_library_opens_and_holds_the_same_network(files: dict[str, bytes],
                                                          tmp_path: Path) -> None:
    from pxr import Usd, UsdShade

    from usd_export.materialx import validate
    from usd_export.testing import usd_material_to_mtlx

    path = tmp_path / "lib.usda"
    path.write_bytes(files["usda"])
    stage = Usd.Stage.Open(str(path))
    for name in ("bare_gold", "coated_gold"):
        prim = stage.GetPrimAtPath(f"/World/Looks/{name}")
        assert prim.GetCustomDataByKey("layertm:target") == "openpbr"
        mat = UsdShade.Material(prim)
        doc = usd_material_to_mtlx(prim)
        ok, msg = validate(doc)
        assert ok, msg
        (node,) = [n for n in doc.getNodes() if n.getCategory() == "open_pbr_surface"]
        surf = UsdShade.Shader(stage.GetPrimAtPath(f"/World/Looks/{name}/Surface"))
        assert surf.GetIdAttr().Get() == "ND_open_pbr_surface_surfaceshader"
        assert node.getInputValue("specular_roughness") == pytest.approx(
            surf.GetInput("specular_roughness").Get())
        preview = mat.GetSurfaceOutput().GetConnectedSources()[0][0].source.GetPrim()
        assert preview.GetAttribute("info:id").Get() == "UsdPreviewSurface"
    binding = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath("/World/Spheres/coated_gold"))
    assert str(binding.GetDirectBinding().GetMaterialPath()) == "/World/Looks/coated_gold"


@pytest.mark.slow
@pytest.mark.parametrize("version", ["1.39.0", "1.39.5"])
def test_materialx_releases_read_validate_and_generate(files: dict[str, bytes],
                                                       version: str) -> None:
    from tests.usd_export import mtlx_versions

    try:
        reports = mtlx_versions.check(version, {"lib": files["mtlx"]})
    except (OSError, RuntimeError) as e:  # no registry to make the venv from
        pytest.skip(f"MaterialX {version} venv unavailable: {e}")
    assert reports["lib"].failures() == []


@pytest.mark.slow
def test_materialx_1_38_cannot_read_it(files: dict[str, bytes]) -> None:
    """Why the service refuses ``--target openpbr --materialx 1.38``."""
    from tests.usd_export import mtlx_versions

    try:
        reports = mtlx_versions.check("1.38.10", {"lib": files["mtlx"]})
    except (OSError, RuntimeError) as e:
        pytest.skip(f"MaterialX 1.38.10 venv unavailable: {e}")
    assert reports["lib"].failures() != []


def test_reports_have_the_service_fields() -> None:
    names = {f.name for f in dataclasses.fields(OpenPBRReport)}
    assert {"name", "errors", "min_materialx", "n_model_lobes", "model"} <= names


# ---------------------------------------------------------------- against MaterialX's GLSL

@pytest.mark.slow
def test_the_evaluator_is_materialxs_glsl() -> None:
    """Every part at once (metal, coat, tint, darkening, fuzz) on the harness's 550 (view,
    light) pairs: float32 GLSL against float64 NumPy. Measured 3.5e-6 relative. Views exactly
    along the normal are left out: there MaterialX's zeltner sheen builds its frame from
    V - N (N.V), which is float32 rounding noise when V = N (measured: 0.083 instead of
    0.0028 at a light 80 deg off, against 0.0028 at a view 0.01 deg off)."""
    from tests.usd_export import glsl_harness as gh
    from tests.usd_export.openpbr_glsl import glsl_shader
    from usd_export.openpbr import preview
    from usd_export.openpbr.files import OpenPBRMaterial, to_mtlx_bytes

    try:
        gh.gl_context()
    except gh.GLUnavailableError as e:
        pytest.skip(str(e))
    text = to_mtlx_bytes([OpenPBRMaterial("everything", EVERYTHING, {}, preview(EVERYTHING))])
    wi, wo = gh.grid()
    keep = wi[:, 2] < np.cos(np.radians(0.5))
    wi, wo = wi[keep], wo[keep]
    got = gh.Renderer(glsl_shader(text.decode(), "everything")).direct(wi, wo)
    want = op.evaluate(EVERYTHING, wi, wo)
    rel = np.abs(got - want) / np.maximum(np.abs(want), 1e-3)
    assert rel.max() < 3e-5, float(rel.max())


@pytest.mark.slow
def test_usds_own_materialx_support_reads_both_files(files: dict[str, bytes],
                                                     tmp_path: Path) -> None:
    """usdMtlx (usd-exchange's USD build, in its side venv) opens the .mtlx as USD materials
    whose surface is the OpenPBR node, and USD's validators find nothing wrong in the .usda."""
    from tests.usd_export import mtlx_versions as mv

    (tmp_path / "lib.mtlx").write_bytes(files["mtlx"])
    (tmp_path / "lib.usda").write_bytes(files["usda"])
    try:
        rep = mv.usd_probe([tmp_path / "lib.mtlx"], [tmp_path / "lib.usda"])
    except (OSError, RuntimeError) as e:  # no registry to make the venv from
        pytest.skip(f"usd-exchange venv unavailable: {e}")
    assert rep["usd"][str(tmp_path / "lib.usda")]["errors"] == []
    m = rep["mtlx"][str(tmp_path / "lib.mtlx")]
    assert m["materials"] == ["/MaterialX/Materials/bare_gold", "/MaterialX/Materials/coated_gold"]
    opbr = [s["path"] for s in m["shaders"] if s["id"] == "ND_open_pbr_surface_surfaceshader"]
    for name in ("bare_gold", "coated_gold"):   # the shader, and its instance in the material
        assert [p for p in opbr if p.endswith(f"SR_{name}")] != [], opbr
    assert {s["id"] for s in m["shaders"]} == {"ND_open_pbr_surface_surfaceshader"}, m
