"""``convert``'s target and MaterialX options, through the CLI and HTTP (one spelling)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

import usd_export
from service.app import create_app
from service.cli import main
from service.operations.convert import (
    DEFAULT_TARGET,
    MATERIALX_VERSIONS,
    TARGETS,
    check_options,
    convert_stacks,
)
from service.schema import parse_stack
from service.settings import Settings
from usd_export import versions
from usd_export.openpbr import convert_openpbr

#: A bare rough conductor: the quickest OpenPBR fit (the metal's seven inputs only).
BARE_GOLD = {"name": "bare_gold", "layers": [{"type": "conductor", "material": "gold",
                                              "alpha": 0.3}]}


@pytest.fixture(scope="module")
def client() -> TestClient:
    return TestClient(create_app(Settings(warm_up=False)))


@pytest.fixture(scope="module")
def bare_gold_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("stacks") / "bare_gold.json"
    path.write_text(json.dumps(BARE_GOLD))
    return path


def _problems(r: object) -> list[tuple[str, str]]:
    body = r.json()  # type: ignore[attr-defined]  # an httpx.Response
    return [(p["loc"], p["msg"]) for p in body["detail"]]


# ------------------------------------------------------------------------------ the operation

def test_options_default_per_target_and_come_from_the_exporter() -> None:
    assert TARGETS == ("lobes", "openpbr") and DEFAULT_TARGET == "lobes"
    assert MATERIALX_VERSIONS == versions.MATERIALX_VERSIONS
    assert check_options("lobes", None) == versions.DEFAULT_MATERIALX
    assert check_options("openpbr", None) == "1.39"
    for v in MATERIALX_VERSIONS:
        assert check_options("lobes", v) == v
    assert check_options("openpbr", "1.39.5") == "1.39.5"


@pytest.mark.parametrize(("target", "materialx", "names"), [
    ("openpbr", "1.38", ("openpbr", "materialx 1.38")),
    ("uber", None, ("target", "uber")),
    ("lobes", "1.40", ("materialx", "1.40")),
])
def test_options_refused_naming_the_fields(target: str, materialx: str | None,
                                           names: tuple[str, ...]) -> None:
    with pytest.raises(ValueError, match=r"^(target|materialx): ") as e:
        check_options(target, materialx)
    assert all(n in str(e.value) for n in names), e.value


def test_the_lobes_target_passes_materialx_to_the_exporter() -> None:
    stack = parse_stack(BARE_GOLD)
    got = convert_stacks([stack], "mtlx", max_lobes=2, materialx="1.39.5")
    assert got.data == usd_export.convert([stack], "mtlx", max_lobes=2, materialx="1.39.5").data
    default = convert_stacks([stack], "mtlx", max_lobes=2)
    assert default.data == usd_export.convert([stack], "mtlx", max_lobes=2).data


# ------------------------------------------------------------------------------ CLI

@pytest.mark.slow
def test_cli_writes_the_openpbr_file(bare_gold_file: Path, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "gold.mtlx"
    code = main(["convert", str(bare_gold_file), "-o", str(out), "--target", "openpbr",
                 "--json"])
    stdout, err = capsys.readouterr()
    assert code == 0, err
    report = json.loads(stdout)
    assert report["target"] == "openpbr" and report["materialx"] == "1.39"
    (m,) = report["materials"]
    assert m["target"] == "openpbr" and m["minMaterialXVersion"] == "1.39"
    assert m["openPbrSurface"]["base_metalness"] == 1.0
    expected = convert_openpbr([parse_stack(BARE_GOLD)], "mtlx", names=["bare_gold"])
    assert out.read_bytes() == expected.data
    assert m["fit"] == expected.materials[0].to_dict()["fit"]


@pytest.mark.parametrize(("argv", "names"), [
    (["--target", "openpbr", "--materialx", "1.38"], ("--target openpbr", "--materialx 1.38")),
    (["--target", "openpbr", "--max-lobes", "3"], ("--max-lobes", "lobes only")),
    (["--target", "openpbr", "--balance", "0.1"], ("--balance", "lobes only")),
    (["--target", "openpbr", "--no-view-scale"], ("--no-view-scale", "lobes only")),
    (["--target", "uber"], ("--target", "uber")),
    (["--materialx", "1.40"], ("--materialx", "1.40")),
])
def test_cli_refuses_bad_options_in_one_line(argv: list[str], names: tuple[str, ...],
                                             bare_gold_file: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "x.mtlx"
    code = main(["convert", str(bare_gold_file), "-o", str(out), *argv])
    stdout, err = capsys.readouterr()
    assert code == 2 and stdout == "" and "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1 and all(n in lines[0] for n in names), err
    assert not out.exists()


def test_cli_help_says_when_to_pick_which(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["convert", "--help"]) == 0
    text = capsys.readouterr().out
    for phrase in ("--target {lobes,openpbr}", "uber-shaders", "--materialx VERSION",
                   "1.38.10", "open_pbr_surface", "retroreflective"):
        assert phrase in text, phrase


def test_the_view_scale_is_on_by_default_and_off_with_one_spelling(
        bare_gold_file: Path, tmp_path: Path, client: TestClient,
        capsys: pytest.CaptureFixture[str]) -> None:
    stack = parse_stack(BARE_GOLD)
    on, off = (usd_export.convert([stack], "mtlx", view_scale=v).data for v in (True, False))
    assert b"<viewdirection" in on and b"<viewdirection" not in off
    out = tmp_path / "x.mtlx"
    assert main(["convert", str(bare_gold_file), "-o", str(out), "--no-view-scale"]) == 0
    assert out.read_bytes() == off
    capsys.readouterr()
    for body, want in (({}, on), ({"view_scale": False}, off)):
        r = client.post("/v1/convert", json={"stack": BARE_GOLD, "format": "mtlx", **body})
        assert r.status_code == 200 and r.content == want
    r = client.post("/v1/convert", json={"stack": BARE_GOLD, "view_scale": "no"})
    assert r.status_code == 422 and _problems(r)[0][0] == "view_scale"


#: A clear rough coat over a mirror: the light through the coat widens towards grazing, so its
#: lobes get roughness curves of N.V by default.
ROUGH_COAT = {"name": "rough_coat", "layers": [
    {"type": "dielectric", "ior": 1.5, "alpha": 0.3},
    {"type": "conductor", "ior": 0.001, "k": 1000.0, "alpha": 0.0}]}


def test_the_roughness_curves_are_on_by_default_and_off_with_one_spelling(
        tmp_path: Path, client: TestClient, capsys: pytest.CaptureFixture[str]) -> None:
    stack = parse_stack(json.dumps(ROUGH_COAT).encode())
    on, off = (usd_export.convert([stack], "mtlx", view_roughness=v).data for v in (True, False))
    # the curve's combine2 feeds a lobe's roughness; without, the view scales stay
    assert b"<combine2" in on and b"<combine2" not in off and b"<viewdirection" in off
    src = tmp_path / "rough_coat.json"
    src.write_text(json.dumps(ROUGH_COAT))
    out = tmp_path / "x.mtlx"
    assert main(["convert", str(src), "-o", str(out), "--no-view-roughness"]) == 0
    assert out.read_bytes() == off
    assert main(["convert", str(src), "-o", str(out), "--target", "openpbr",
                 "--no-view-roughness"]) == 2
    assert "--no-view-roughness: applies to --target lobes only" in capsys.readouterr().err
    for body, want in (({}, on), ({"view_roughness": False}, off)):
        r = client.post("/v1/convert", json={"stack": ROUGH_COAT, "format": "mtlx", **body})
        assert r.status_code == 200 and r.content == want
    r = client.post("/v1/convert", json={"stack": ROUGH_COAT, "view_roughness": 0})
    assert r.status_code == 422 and _problems(r)[0][0] == "view_roughness"


#: A thin forward-scattering medium over rough aluminium: its back-scattered lobes' albedo rises
#: towards grazing faster than a Schlick curve, so they get energy curves by default.
THIN_MEDIUM = {"name": "thin_medium", "layers": [
    {"type": "medium", "thickness": 0.1, "sigma_s": 1.0, "sigma_a": 0.0, "g": 0.5},
    {"type": "conductor", "material": "aluminium", "alpha": 0.2}]}


def test_the_energy_curves_are_on_by_default_and_off_with_one_spelling(
        tmp_path: Path, client: TestClient, capsys: pytest.CaptureFixture[str]) -> None:
    stack = parse_stack(json.dumps(THIN_MEDIUM).encode())
    on, off = (usd_export.convert([stack], "mtlx", energy_curves=v) for v in (True, False))
    # more curves (view scales) with them; the total albedo is the model's either way
    assert on.data.count(b"_low\"") > off.data.count(b"_low\"") > 0
    assert on.materials[0].errors.brdf_rel_l1 < 0.5 * off.materials[0].errors.brdf_rel_l1
    assert max(m.errors.albedo_max for m in (*on.materials, *off.materials)) <= 0.005
    src = tmp_path / "thin_medium.json"
    src.write_text(json.dumps(THIN_MEDIUM))
    out = tmp_path / "x.mtlx"
    assert main(["convert", str(src), "-o", str(out), "--no-energy-curves"]) == 0
    assert out.read_bytes() == off.data
    assert main(["convert", str(src), "-o", str(out), "--target", "openpbr",
                 "--no-energy-curves"]) == 2
    assert "--no-energy-curves: applies to --target lobes only" in capsys.readouterr().err
    for body, want in (({}, on.data), ({"energy_curves": False}, off.data)):
        r = client.post("/v1/convert", json={"stack": THIN_MEDIUM, "format": "mtlx", **body})
        assert r.status_code == 200 and r.content == want
    r = client.post("/v1/convert", json={"stack": THIN_MEDIUM, "energy_curves": "yes"})
    assert r.status_code == 422 and _problems(r)[0][0] == "energy_curves"


# ------------------------------------------------------------------------------ HTTP

@pytest.mark.slow
def test_http_openpbr_is_the_exporters_file(client: TestClient) -> None:
    r = client.post("/v1/convert", json={"stack": BARE_GOLD, "format": "mtlx",
                                         "target": "openpbr", "materialx": "1.39.5"})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/xml"
    assert r.content == convert_openpbr([parse_stack(BARE_GOLD)], "mtlx",
                                        materialx="1.39.5").data
    assert b"&quot;materialx&quot;:&quot;1.39.5&quot;" in r.content   # the release asked for
    assert b"<open_pbr_surface" in r.content


@pytest.mark.parametrize(("extra", "loc", "words"), [
    ({"target": "openpbr", "materialx": "1.38"}, "materialx", ("openpbr", "1.38")),
    ({"target": "uber"}, "target", ("lobes", "openpbr")),
    ({"materialx": "1.40"}, "materialx", ("1.38",)),
])
def test_http_refuses_bad_options_naming_the_field(client: TestClient, extra: dict[str, object],
                                                   loc: str, words: tuple[str, ...]) -> None:
    r = client.post("/v1/convert", json={"stack": BARE_GOLD, **extra})
    assert r.status_code == 422, r.text
    probs = _problems(r)
    assert any(p_loc == loc and all(w in msg for w in words) for p_loc, msg in probs), probs


def test_openapi_lists_the_accepted_values(client: TestClient) -> None:
    schema = client.get("/openapi.json").json()
    props = schema["components"]["schemas"]["ConvertRequest"]["properties"]
    assert props["target"]["enum"] == list(TARGETS)
    assert props["target"]["default"] == DEFAULT_TARGET
    mtlx = props["materialx"]
    values = [s for s in mtlx.get("anyOf", [mtlx]) if "enum" in s]
    assert values and values[0]["enum"] == list(MATERIALX_VERSIONS)
