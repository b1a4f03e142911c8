"""tmx is the default model everywhere (Python API, CLI, HTTP, export), and tm6 stays available.

One constant, ``tm_core.api.DEFAULT_MODEL``, sets the default; every layer takes it from there.
Each check that the default is tmx is paired with one that ``model="tm6"`` / ``--model tm6``
still gives tm6's own numbers, and the two differ on the stacks used (so neither check can pass
by accident).
"""

from __future__ import annotations

import inspect
import json
import math
import re
import typing
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

import tm_core
import usd_export
from service import pictures
from service.app import create_app
from service.cli import build_parser, main
from service.operations import defaults as _common
from service.operations.albedo import albedo_json
from service.operations.brdf import brdf_json, directions
from service.operations.lobes import lobes_json
from service.routes import _common as routes_common
from service.schema import parse_stack
from service.settings import Settings
from tm_core.api import DEFAULT_MODEL

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
DUSTY = EXAMPLES / "dusty_gold.json"
COATED = {
    "name": "coated_gold",
    "layers": [
        {"type": "dielectric", "ior": 1.5, "alpha": 0.2},
        {"type": "conductor", "material": "gold", "alpha": 0.1},
    ],
}
THETA = [0, 45, 75]
WO = [[40, 180], [60, 0], [20, 90]]


@pytest.fixture(scope="module")
def client() -> TestClient:
    return TestClient(create_app(Settings(warm_up=False)))


def _mu(theta):
    return np.cos(np.radians(theta))


def _dirs(theta_i, wo_deg):
    return directions(theta_i, [tuple(w) for w in wo_deg])


# --------------------------------------------------------------------------- one constant


def test_the_default_is_tmx_and_every_layer_takes_it_from_tm_core_api():
    assert DEFAULT_MODEL == "tmx"
    assert _common.ANALYTIC_MODELS[0] == DEFAULT_MODEL
    assert set(_common.ANALYTIC_MODELS) == set(tm_core.MODELS)
    # brdf and albedo also take the reference models (the noise-free angular solution)
    assert (*_common.ANALYTIC_MODELS, *tm_core.api.REFERENCE_MODELS, "mc") == _common.MODELS
    # the HTTP request types offer the same models as the CLI
    assert set(typing.get_args(routes_common.Model)) == set(_common.ANALYTIC_MODELS)
    assert set(typing.get_args(routes_common.ModelOrMC)) == set(_common.MODELS)
    functions = [
        tm_core.lobes, tm_core.albedo, tm_core.brdf, tm_core.pdf, tm_core.sample,
        usd_export.convert, usd_export.fit_stack,
        pictures.exported_network, pictures.render_sphere, pictures.preview_png,
        pictures.plot_png, albedo_json, brdf_json, lobes_json,
    ]  # fmt: skip
    for fn in functions:
        assert inspect.signature(fn).parameters["model"].default == DEFAULT_MODEL, fn.__qualname__


# --------------------------------------------------------------------------- CLI


def _subparser(name: str):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return parser, sub.choices[name]


MINIMAL = {
    "albedo": [str(DUSTY)],
    "lobes": [str(DUSTY)],
    "brdf": [str(DUSTY), "--theta-i", "30", "--wo", "40,180"],
    "convert": [str(DUSTY), "-o", "x.usda"],
    "preview": [str(DUSTY), "-o", "x.png"],
    "plot": [str(DUSTY), "-o", "x.png"],
}


@pytest.mark.parametrize("command", sorted(MINIMAL))
def test_cli_model_option_defaults_to_tmx_and_offers_tm6(command):
    parser, sub = _subparser(command)
    assert parser.parse_args([command, *MINIMAL[command]]).model == "tmx"
    for model in ("tm6", "belcour"):
        assert parser.parse_args([command, *MINIMAL[command], "--model", model]).model == model
    text = " ".join(sub.format_help().split())
    assert re.search(r"\(default:? tmx\b", text), text
    assert "{tmx,tm6,belcour" in text


def _cli_json(capsys, *argv):
    assert main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_cli_albedo_brdf_lobes_default_to_tmx_and_model_tm6_gives_tm6(capsys):
    stack = parse_stack(DUSTY.read_bytes())
    mu = _mu(THETA)
    theta = [str(t) for t in THETA]
    wo = [f"{t},{p}" for t, p in WO]
    wi, wo_v = _dirs(30, WO)
    wi = np.broadcast_to(wi, wo_v.shape)
    albedo, f = {}, {}
    for argv, model in (([], "tmx"), (["--model", "tm6"], "tm6")):
        a = _cli_json(capsys, "albedo", str(DUSTY), "--theta", *theta, *argv)
        assert a["model"] == model
        np.testing.assert_allclose(a["albedo"], tm_core.albedo(stack, mu, model=model), rtol=1e-12)
        b = _cli_json(capsys, "brdf", str(DUSTY), "--theta-i", "30", "--wo", *wo, *argv)
        assert b["model"] == model
        np.testing.assert_allclose(b["f"], tm_core.brdf(stack, wi, wo_v, model=model), rtol=1e-12)
        lob = _cli_json(capsys, "lobes", str(DUSTY), "--theta", *theta, *argv)
        ref = tm_core.lobes(stack, mu, model=model)
        for i, item in enumerate(lob):  # the lobes of zero weight are not listed
            listed = ref.energy[i][np.any(ref.energy[i] != 0, axis=1)]
            np.testing.assert_allclose([x["weight"] for x in item["lobes"]], listed,
                                       rtol=1e-12, atol=1e-15)
        albedo[model], f[model] = np.array(a["albedo"]), np.array(b["f"])
    assert np.abs(albedo["tmx"] - albedo["tm6"]).max() > 1e-3
    assert np.abs(f["tmx"] - f["tm6"]).max() > 1e-3


def test_cli_preview_defaults_to_tmx(tmp_path, capsys):
    out = {}
    for argv in ([], ["--model", "tmx"], ["--model", "tm6"]):
        path = tmp_path / f"p{len(out)}.png"
        assert main(["preview", str(DUSTY), "-o", str(path), "--size", "16", "--spp", "2",
                     "--model-only", *argv]) == 0
        out[" ".join(argv)] = path.read_bytes()
    capsys.readouterr()
    assert out[""] == out["--model tmx"] != out["--model tm6"]


def test_cli_plot_with_model_tm6_and_compare(tmp_path, capsys):
    path = tmp_path / "lobes.png"
    assert main(["plot", str(DUSTY), "-o", str(path), "--model", "tm6", "--compare",
                 "tmx,belcour", "--quiet"]) == 0
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["plot", str(DUSTY), "-o", str(path), "--compare", "pbrt"]) == 2
    assert "choose from tmx, tm6, belcour, angular, mc" in capsys.readouterr().err


# --------------------------------------------------------------------------- HTTP


@pytest.mark.parametrize(
    "schema", ["LobesRequest", "AlbedoRequest", "BrdfRequest", "ConvertRequest", "PreviewRequest"]
)
def test_openapi_says_tmx_is_the_default(client, schema):
    spec = client.get("/openapi.json").json()
    prop = spec["components"]["schemas"][schema]["properties"]["model"]
    assert prop["default"] == "tmx"
    assert {"tmx", "tm6", "belcour"} <= set(prop["enum"])
    assert "tmx (default)" in prop["description"] and "tm6" in prop["description"]


def test_http_model_routes_default_to_tmx_and_model_tm6_gives_tm6(client):
    stack = parse_stack(COATED)
    wi, wo_v = _dirs(30, WO)
    wi = np.broadcast_to(wi, wo_v.shape)
    albedo = {}
    for extra, model in (({}, "tmx"), ({"model": "tm6"}, "tm6")):
        r = client.post("/v1/albedo", json={"stack": COATED, "theta_deg": THETA, **extra})
        assert r.status_code == 200, r.text
        assert r.json()["model"] == model
        np.testing.assert_allclose(r.json()["albedo"], tm_core.albedo(stack, _mu(THETA),
                                                                      model=model), rtol=1e-12)
        albedo[model] = np.array(r.json()["albedo"])
        r = client.post("/v1/brdf", json={"stack": COATED, "theta_i_deg": 30, "wo_deg": WO,
                                          **extra})
        assert r.status_code == 200 and r.json()["model"] == model
        np.testing.assert_allclose(r.json()["f"], tm_core.brdf(stack, wi, wo_v, model=model),
                                   rtol=1e-12)
        r = client.post("/v1/lobes", json={"stack": COATED, "theta_deg": THETA, **extra})
        assert r.status_code == 200
        assert r.json() == lobes_json(stack, THETA, model)
    assert np.abs(albedo["tmx"] - albedo["tm6"]).max() > 1e-3


def test_http_convert_defaults_to_tmx_and_records_it(client, tmp_path):
    from pxr import Usd

    stack = parse_stack(COATED)
    for extra, model in (({}, "tmx"), ({"model": "tm6"}, "tm6")):
        r = client.post("/v1/convert", json={"stack": COATED, "max_lobes": 4, **extra})
        assert r.status_code == 200, r.text
        assert r.content == usd_export.convert([stack], "usda", max_lobes=4, model=model).data
        path = tmp_path / f"{model}.usda"
        path.write_bytes(r.content)
        stage = Usd.Stage.Open(str(path))
        mat = stage.GetPrimAtPath("/World/Looks/coated_gold")
        assert mat.GetCustomDataByKey("layertm:model") == model
    r = client.post("/v1/convert", json={"stack": COATED, "model": "mc"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == "model"


def test_http_preview_defaults_to_tmx(client):
    body = {"stack": COATED, "size": 16, "spp": 1}
    default = client.post("/v1/preview", json=body)
    assert default.status_code == 200, default.text
    stack = parse_stack(COATED)
    expected, _ = pictures.preview_png(
        stack, size=16, spp=1, light=(45.0, 135.0), env=_common.PREVIEW_ENV, seed=0, model="tmx",
        network=pictures.exported_network(stack, max_lobes=8, model="tmx"),
    )
    assert default.content == expected
    tm6 = client.post("/v1/preview", json={**body, "model": "tm6"})
    assert tm6.status_code == 200 and tm6.content != default.content


def test_the_stacks_used_tell_tmx_from_tm6():
    """The stacks above tell the models apart at the angles used (a guard on the tests)."""
    stack = parse_stack(COATED)
    a, b = tm_core.albedo(stack, _mu(THETA)), tm_core.albedo(stack, _mu(THETA), model="tm6")
    assert np.abs(a - b).max() > 1e-3
    assert math.isclose(float(np.abs(a - tm_core.albedo(stack, _mu(THETA), model="tmx")).max()),
                        0.0)
