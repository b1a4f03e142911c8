"""The HTTP service through TestClient: every endpoint, every error answer, auth, limits and
metrics."""

from __future__ import annotations

import copy
import dataclasses
import importlib.util
import json
import logging
import math
import re
import time
from typing import Any

import anyio
import httpx
import numpy as np
import pytest
from fastapi import APIRouter, FastAPI, Request
from fastapi.responses import JSONResponse
from fastapi.testclient import TestClient

import tm_core
from service.app import create_app
from service.routes._common import estimate_seconds, run_cpu
from service.schema import StackError, parse_stack
from service.settings import LIMITS, Settings
from service.worker_pool import CpuPool
from tm_core.presets import PRESETS

DUSTY_GOLD = {
    "name": "dusty_gold",
    "layers": [
        {"type": "dielectric", "ior": 1.5, "alpha": 0.1},
        {"type": "medium", "thickness": 1.0, "sigma_s": 0.755, "sigma_a": [0.0, 0.1, 0.3],
         "g": 0.9},
        {"type": "conductor", "material": "gold", "alpha": 0.05},
    ],
}
COATED_GOLD = {
    "name": "coated gold",
    "layers": [
        {"type": "dielectric", "ior": 1.5, "alpha": 0.2},
        {"type": "conductor", "material": "gold", "alpha": 0.1},
    ],
}
BAD_STACK = {
    "layers": [
        {"type": "medium", "thickness": -1, "sigma_s": 1, "g": 1.0},
        {"type": "conductor", "material": "unobtainium"},
        {"type": "dielectric", "ior": 1.5, "alpha": 2},
    ]
}


@pytest.fixture(scope="module")
def client() -> TestClient:
    return TestClient(create_app(Settings(warm_up=False)))


def problems(r: httpx.Response) -> list[tuple[str, str]]:
    body = r.json()
    assert set(body) == {"detail"}
    assert all(set(p) == {"loc", "msg"} for p in body["detail"])
    return [(p["loc"], p["msg"]) for p in body["detail"]]


# ------------------------------------------------------------------------------ operations


def test_healthz(client: TestClient) -> None:
    r = client.get("/healthz")
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "ok"
    assert isinstance(body["pid"], int)


def test_lifespan_imports_usd_and_materialx_once_at_start() -> None:
    with TestClient(create_app(Settings(warm_up=False))) as c:
        body = c.get("/healthz").json()
    assert body["ready"] is True
    assert body["usd"].startswith("0.26.")
    assert body["materialx"].startswith("1.39")


def test_presets_are_the_core_table(client: TestClient) -> None:
    r = client.get("/v1/presets")
    assert r.status_code == 200
    body = r.json()
    assert set(body["presets"]) == set(PRESETS)
    for name, (n, k) in PRESETS.items():
        assert body["presets"][name]["ior"] == list(n)
        assert body["presets"][name]["k"] == list(k)
        assert body["presets"][name]["source"]
    assert len(body["wavelengths_nm"]) == 3


def test_openapi_reuses_the_one_stack_schema(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    assert {"/v1/convert", "/v1/lobes", "/v1/albedo", "/v1/brdf", "/v1/presets", "/healthz",
            "/metrics"} <= set(spec["paths"])  # fmt: skip
    schemas = spec["components"]["schemas"]
    stack_refs = {
        name: schemas[name]["properties"]["stack"]
        for name in ("ConvertRequest", "LobesRequest", "AlbedoRequest", "BrdfRequest")
    }
    ref = '{"$ref": "#/components/schemas/StackSpec"}'
    assert {json.dumps(v) for v in stack_refs.values()} == {ref}
    # the limits are part of the published schema
    assert schemas["LobesRequest"]["properties"]["theta_deg"]["maxItems"] == LIMITS.max_angles
    assert schemas["BrdfRequest"]["properties"]["wo_deg"]["maxItems"] == LIMITS.max_directions
    assert schemas["StackSpec"]["properties"]["layers"]["maxItems"] == LIMITS.max_layers
    # the interactive docs come from their own router (local assets), never FastAPI's CDN page
    assert app_module_docs_off(client)


def app_module_docs_off(client: TestClient) -> bool:
    docs = client.get("/docs")
    if importlib.util.find_spec("service.routes.docs") is None:
        return docs.status_code == 404
    return docs.status_code == 200 and "cdn.jsdelivr.net" not in docs.text


# ------------------------------------------------------------------------------ convert


@pytest.mark.parametrize(
    ("fmt", "media_type"),
    [("usda", "model/vnd.usda"), ("usdc", "application/octet-stream"), ("mtlx", "application/xml")],
)
def test_convert_returns_the_exporters_file(
    client: TestClient, fmt: str, media_type: str, tmp_path
) -> None:
    import usd_export

    r = client.post("/v1/convert", json={"stack": COATED_GOLD, "format": fmt, "max_lobes": 4})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].split(";")[0] == media_type
    disposition = r.headers["content-disposition"]
    m = re.fullmatch(r'attachment; filename="([A-Za-z0-9_.-]+)"', disposition)
    assert m and m.group(1).endswith(f".{fmt}") and "coated" in m.group(1)
    # byte-identical to the in-process conversion of the same stack
    expected = usd_export.convert([parse_stack(COATED_GOLD)], fmt, max_lobes=4).data
    assert r.content == expected
    path = tmp_path / m.group(1)
    path.write_bytes(r.content)
    if fmt == "mtlx":
        import MaterialX as mx

        doc = mx.createDocument()
        mx.readFromXmlString(doc, r.text)
        assert doc.getMaterialNodes()
    else:
        from pxr import Usd, UsdShade

        stage = Usd.Stage.Open(str(path))
        materials = [p for p in stage.Traverse() if p.IsA(UsdShade.Material)]
        assert len(materials) == 1


def test_convert_sanitises_the_filename(client: TestClient) -> None:
    stack = {**COATED_GOLD, "name": '../../etc/pass"wd\r\nX-Evil: 1'}
    r = client.post("/v1/convert", json={"stack": stack, "format": "usda"})
    assert r.status_code == 200, r.text
    assert "x-evil" not in r.headers
    m = re.fullmatch(r'attachment; filename="([A-Za-z0-9_.-]+)"', r.headers["content-disposition"])
    assert m and "/" not in m.group(1) and not m.group(1).startswith(".")


def test_convert_rejects_bad_format_and_lobe_count(client: TestClient) -> None:
    r = client.post("/v1/convert", json={"stack": COATED_GOLD, "format": "obj", "max_lobes": 0})
    assert r.status_code == 422
    locs = dict(problems(r))
    assert set(locs) == {"format", "max_lobes"}
    r = client.post("/v1/convert", json={"stack": COATED_GOLD, "max_lobes": LIMITS.max_lobes + 1})
    assert problems(r) == [("max_lobes", f"must be <= {LIMITS.max_lobes}")]


def test_convert_accepts_no_paths_or_urls(client: TestClient) -> None:
    for extra in ({"output": "/tmp/x.usda"}, {"url": "http://example.com/x"}):
        r = client.post("/v1/convert", json={"stack": COATED_GOLD, **extra})
        assert r.status_code == 422
        assert problems(r) == [(next(iter(extra)), "unknown field")]


# ------------------------------------------------------------------------------ model routes


def test_lobes_are_the_models_lobes(client: TestClient) -> None:
    from service.operations.lobes import lobes_json

    r = client.post("/v1/lobes", json={"stack": DUSTY_GOLD, "theta_deg": [0, 30, 60]})
    assert r.status_code == 200, r.text
    assert r.json() == lobes_json(parse_stack(DUSTY_GOLD), [0, 30, 60], "tmx")  # the default
    first = r.json()[0]
    assert first["theta_deg"] == 0
    lob = tm_core.lobes(parse_stack(DUSTY_GOLD), 1.0, model="tmx")
    carrying = lob.energy[np.any(lob.energy != 0, axis=-1)]  # zero-weight lobes are left out
    assert len(first["lobes"]) == len(carrying)
    np.testing.assert_allclose([e["weight"] for e in first["lobes"]], carrying)


@pytest.mark.parametrize("model", ["tmx", "tm6", "belcour"])
def test_albedo_analytic(client: TestClient, model: str) -> None:
    body = {"stack": DUSTY_GOLD, "theta_deg": [0, 45, 80], "model": model}
    r = client.post("/v1/albedo", json=body)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["model"] == model and body["theta_deg"] == [0, 45, 80]
    mu = np.cos(np.radians([0, 45, 80]))
    expected = tm_core.albedo(parse_stack(DUSTY_GOLD), mu, model=model)
    np.testing.assert_allclose(body["albedo"], expected)
    assert "stderr" not in body


def test_albedo_mc_is_seeded_and_has_stderr(client: TestClient) -> None:
    from tm_core import mc

    req = {"stack": COATED_GOLD, "theta_deg": [0, 60], "model": "mc", "samples": 2000, "seed": 7}
    a = client.post("/v1/albedo", json=req)
    b = client.post("/v1/albedo", json=req)
    assert a.status_code == 200, a.text
    assert a.json() == b.json()
    body = a.json()
    assert body["samples"] == 2000 and body["seed"] == 7
    assert np.shape(body["albedo"]) == np.shape(body["stderr"]) == (2, 3)
    assert np.all(np.asarray(body["stderr"]) > 0)
    est = mc.albedo(parse_stack(COATED_GOLD), np.cos(np.radians([0, 60])), n_samples=2000, seed=7)
    np.testing.assert_allclose(body["albedo"], est.value, rtol=1e-12)  # JSON: 13 digits
    np.testing.assert_allclose(body["stderr"], est.stderr, rtol=1e-12)
    c = client.post("/v1/albedo", json={**req, "seed": 8}).json()
    assert c["albedo"] != body["albedo"]


def test_mc_run_stops_at_its_deadline() -> None:
    from dataclasses import replace

    settings = Settings(warm_up=False, limits=replace(LIMITS, mc_seconds=0.0))
    app = create_app(settings)
    c = TestClient(app)
    pool_of(app).start()  # the CPU slots' start-up is not part of the deadline
    body = {"stack": DUSTY_GOLD, "theta_deg": [0], "model": "mc", "samples": 50_000}
    t0 = time.perf_counter()
    r = c.post("/v1/albedo", json=body)
    assert time.perf_counter() - t0 < 5
    assert r.status_code == 422
    [(loc, msg)] = problems(r)
    assert loc == "samples" and "mc_seconds" in msg
    r = c.post("/v1/brdf", json={**body, "theta_i_deg": 0, "wo_deg": [[0, 0]], "theta_deg": None})
    assert r.status_code == 422  # theta_deg is not a brdf field
    del body["theta_deg"]
    r = c.post("/v1/brdf", json={**body, "theta_i_deg": 0, "wo_deg": [[0, 0]]})
    assert r.status_code == 422 and "mc_seconds" in problems(r)[0][1]


def test_brdf_mc(client: TestClient) -> None:
    req = {"stack": COATED_GOLD, "theta_i_deg": 30, "wo_deg": [[30, 180], [10, 0]], "model": "mc",
           "samples": 500}  # fmt: skip
    r = client.post("/v1/brdf", json=req)
    assert r.status_code == 200, r.text
    body = r.json()
    assert np.shape(body["f"]) == np.shape(body["stderr"]) == (2, 3)


def test_brdf_matches_the_core(client: TestClient) -> None:
    wo_deg = [[30, 180], [0, 0], [60, 90], [89.9, 10]]
    r = client.post("/v1/brdf", json={"stack": DUSTY_GOLD, "theta_i_deg": 30, "wo_deg": wo_deg})
    assert r.status_code == 200, r.text
    body = r.json()
    ti = math.radians(30)
    wi = np.array([math.sin(ti), 0, math.cos(ti)])
    t, p = np.radians(np.asarray(wo_deg, dtype=float)).T
    wo = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)
    expected = tm_core.brdf(parse_stack(DUSTY_GOLD), np.broadcast_to(wi, wo.shape), wo)
    np.testing.assert_allclose(body["f"], expected)
    assert body["theta_i_deg"] == 30 and body["wo_deg"] == wo_deg and body["model"] == "tmx"


def test_diffuse_base_only_for_mc(client: TestClient) -> None:
    stack = {"layers": [{"type": "dielectric", "ior": 1.5}, {"type": "diffuse", "albedo": 0.5}]}
    r = client.post("/v1/albedo", json={"stack": stack, "theta_deg": [0]})
    assert r.status_code == 422
    assert problems(r) == [
        ("stack.layers[1]", "a diffuse base is not supported by tmx (only the mc model accepts it)")
    ]


# ------------------------------------------------------------------------------ bad input


@pytest.mark.parametrize("path", ["/v1/convert", "/v1/lobes", "/v1/albedo", "/v1/brdf"])
def test_invalid_stack_lists_every_problem_like_the_cli(client: TestClient, path: str) -> None:
    extra = {
        "/v1/convert": {},
        "/v1/lobes": {"theta_deg": [0]},
        "/v1/albedo": {"theta_deg": [0]},
        "/v1/brdf": {"theta_i_deg": 0, "wo_deg": [[0, 0]]},
    }[path]
    r = client.post(path, json={"stack": BAD_STACK, **extra})
    assert r.status_code == 422
    with pytest.raises(StackError) as cli:
        parse_stack(BAD_STACK)
    expected = [(f"stack.{p.loc}" if p.loc else "stack", p.msg) for p in cli.value.problems]
    assert len(expected) >= 4
    assert problems(r) == expected


def test_problems_in_the_request_and_the_stack_are_listed_together(client: TestClient) -> None:
    r = client.post(
        "/v1/brdf",
        json={"stack": BAD_STACK, "theta_i_deg": 90, "wo_deg": [[0, 0, 0]], "model": "pbrt"},
    )
    assert r.status_code == 422
    locs = [loc for loc, _ in problems(r)]
    assert {"theta_i_deg", "model"} <= set(locs)
    assert any(loc.startswith("wo_deg") for loc in locs)
    assert any(loc.startswith("stack.layers[") for loc in locs)


def test_missing_fields(client: TestClient) -> None:
    r = client.post("/v1/lobes", json={})
    assert r.status_code == 422
    missing = "missing required field"
    assert dict(problems(r)) == {"stack": missing, "theta_deg": missing}


JSON = {"content-type": "application/json"}


def test_malformed_json_is_400(client: TestClient) -> None:
    r = client.post("/v1/lobes", content=b'{"stack": ', headers=JSON)
    assert r.status_code == 400
    [(loc, msg)] = problems(r)
    assert loc == "body" and msg.startswith("malformed JSON")


def test_deeply_nested_json_is_400_not_500(client: TestClient) -> None:
    r = client.post("/v1/lobes", content=b"[" * 100_000, headers=JSON)
    assert r.status_code == 400


def test_non_json_body_is_415(client: TestClient) -> None:
    r = client.post("/v1/lobes", content=b"stack=1", headers={"content-type": "text/plain"})
    assert r.status_code == 415
    assert problems(r)[0][0] == "header.content-type"


def test_nan_and_infinity_are_rejected(client: TestClient) -> None:
    raw = (b'{"stack": {"layers": [{"type": "conductor", "ior": NaN, "k": Infinity}]}, '
           b'"theta_deg": [NaN]}')
    r = client.post("/v1/lobes", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422
    locs = [loc for loc, _ in problems(r)]
    assert "stack.layers[0].ior[0]" in locs and "stack.layers[0].k[0]" in locs
    assert "theta_deg[0]" in locs


def big_body(size: int) -> bytes:
    pad = size - len(b'{"stack": {}, "pad": ""}')
    return b'{"stack": {}, "pad": "' + b"x" * pad + b'"}'


def test_body_over_256_kib_is_413(client: TestClient) -> None:
    assert LIMITS.max_body_bytes == 256 * 1024
    r = client.post("/v1/lobes", content=big_body(LIMITS.max_body_bytes + 1),
                    headers={"content-type": "application/json"})  # fmt: skip
    assert r.status_code == 413
    assert "max_body_bytes" in problems(r)[0][1]
    # exactly at the limit the body is parsed (and refused for its content, not its size)
    r = client.post("/v1/lobes", content=big_body(LIMITS.max_body_bytes),
                    headers={"content-type": "application/json"})  # fmt: skip
    assert r.status_code == 422


def test_chunked_body_without_length_is_counted(client: TestClient) -> None:
    def chunks():
        for _ in range(LIMITS.max_body_bytes // 1024 + 1):
            yield b" " * 1024

    r = client.post("/v1/lobes", content=chunks(), headers={"content-type": "application/json"})
    assert r.request.headers.get("transfer-encoding") == "chunked"
    assert "content-length" not in r.request.headers
    assert r.status_code == 413


def test_lying_content_length_is_refused_before_reading(client: TestClient) -> None:
    headers = {"content-type": "application/json", "content-length": str(10**9)}
    r = client.post("/v1/lobes", content=b"{}", headers=headers)
    assert r.status_code == 413


@pytest.mark.parametrize(
    ("path", "body", "loc", "limit"),
    [
        ("/v1/lobes", {"theta_deg": [0.0] * (LIMITS.max_angles + 1)}, "theta_deg", "max_angles"),
        ("/v1/albedo", {"theta_deg": [0.0] * (LIMITS.max_angles + 1)}, "theta_deg", "max_angles"),
        ("/v1/brdf", {"theta_i_deg": 0, "wo_deg": [[0, 0]] * (LIMITS.max_directions + 1)}, "wo_deg",
         "max_directions"),
        ("/v1/albedo", {"theta_deg": [0.0] * 20, "model": "mc", "samples": LIMITS.max_mc_samples},
         "samples", "max_mc_work"),
        ("/v1/brdf", {"theta_i_deg": 0, "wo_deg": [[0, 0]] * 11, "model": "mc", "samples": 100_000},
         "samples", "max_mc_work"),
    ],
)  # fmt: skip
def test_limits_are_named_in_the_error(client: TestClient, path, body, loc, limit) -> None:
    r = client.post(path, json={"stack": COATED_GOLD, **body})
    assert r.status_code == 422
    [(got_loc, msg)] = problems(r)
    assert got_loc == loc and limit in msg


def test_layer_limit(client: TestClient) -> None:
    stack = copy.deepcopy(COATED_GOLD)
    coats = [{"type": "dielectric", "ior": 1.5}] * LIMITS.max_layers
    stack["layers"] = coats + stack["layers"][-1:]
    r = client.post("/v1/lobes", json={"stack": stack, "theta_deg": [0]})
    assert r.status_code == 422
    [(loc, msg)] = problems(r)
    assert loc == "stack.layers" and f"at most {LIMITS.max_layers} layers" in msg


def test_samples_cap(client: TestClient) -> None:
    body = {"stack": COATED_GOLD, "theta_deg": [0], "model": "mc",
            "samples": LIMITS.max_mc_samples + 1}
    r = client.post("/v1/albedo", json=body)
    assert problems(r) == [
        ("samples", f"must be <= {LIMITS.max_mc_samples} (limit max_mc_samples)")
    ]


def test_unknown_route_and_method_use_the_error_format(client: TestClient) -> None:
    r = client.get("/v1/nothing")
    assert r.status_code == 404 and problems(r)
    r = client.get("/v1/convert")
    assert r.status_code == 405 and problems(r)


# ------------------------------------------------------------------------------ API key


def test_api_key() -> None:
    key = "s3cret-key"
    c = TestClient(create_app(Settings(api_key=key, warm_up=False)))
    assert c.get("/healthz").status_code == 200  # health is public
    wrong = ({}, {"Authorization": "Bearer wrong"}, {"Authorization": key},
             {"Authorization": f"Basic {key}"}, {"Authorization": f"Bearer {key}x"})
    for headers in wrong:
        r = c.get("/v1/presets", headers=headers)
        assert r.status_code == 401, headers
        assert r.headers["www-authenticate"].startswith("Bearer")
        assert problems(r)[0][0] == "header.authorization"
    # a POST is refused before its body is read or validated
    r = c.post("/v1/lobes", content=big_body(LIMITS.max_body_bytes + 10))
    assert r.status_code == 401
    for scheme in ("Bearer", "bearer"):
        assert c.get("/v1/presets", headers={"Authorization": f"{scheme} {key}"}).status_code == 200
    assert c.get("/metrics").status_code == 401
    # the API's description and its docs page are public (a documented choice: README, API key)
    assert c.get("/openapi.json").status_code == 200
    assert c.get("/docs").status_code == 200


def test_api_key_from_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("LAYERTM_API_KEY", "Zq9-secret")
    settings = Settings.from_env()
    assert settings.api_key == "Zq9-secret" and "Zq9" not in repr(settings)
    monkeypatch.setenv("LAYERTM_API_KEY", "")
    assert Settings.from_env().api_key is None


# ------------------------------------------------------------------------------ metrics


def parse_metrics(text: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for line in text.splitlines():
        if not line or line.startswith("#"):
            continue
        name, value = line.rsplit(" ", 1)
        out[name] = float(value)
    return out


def test_metrics_count_requests_latencies_and_errors() -> None:
    c = TestClient(create_app(Settings(warm_up=False)))
    for _ in range(3):
        assert c.get("/healthz").status_code == 200
    c.post("/v1/lobes", json={})  # 422
    c.get("/no/such/path")  # 404
    r = c.get("/metrics")
    assert r.status_code == 200
    assert r.headers["content-type"] == "text/plain; version=0.0.4; charset=utf-8"
    text = r.text
    for family, kind in [("layertm_http_requests_total", "counter"),
                         ("layertm_http_request_duration_seconds", "histogram"),
                         ("layertm_http_errors_total", "counter")]:  # fmt: skip
        assert f"# TYPE {family} {kind}" in text
    m = parse_metrics(text)
    assert m['layertm_http_requests_total{method="GET",route="/healthz",status="200"}'] == 3
    assert m['layertm_http_requests_total{method="POST",route="/v1/lobes",status="422"}'] == 1
    assert m['layertm_http_requests_total{method="GET",route="unmatched",status="404"}'] == 1
    assert m['layertm_http_errors_total{route="/v1/lobes",kind="client"}'] == 1
    # histogram: cumulative buckets ending in +Inf == count
    prefix = 'layertm_http_request_duration_seconds_bucket{method="GET",route="/healthz"'
    buckets = [v for k, v in m.items() if k.startswith(prefix)]
    assert buckets == sorted(buckets) and buckets[-1] == 3
    assert m['layertm_http_request_duration_seconds_count{method="GET",route="/healthz"}'] == 3
    assert m['layertm_http_request_duration_seconds_sum{method="GET",route="/healthz"}'] > 0
    # the scrape itself is in flight while it renders
    assert m["layertm_http_requests_in_flight"] == 1


def test_metrics_label_rejections_by_route() -> None:
    c = TestClient(create_app(Settings(api_key="k", warm_up=False)))
    c.post("/v1/convert", json={})
    m = parse_metrics(c.get("/metrics", headers={"Authorization": "Bearer k"}).text)
    assert m['layertm_http_requests_total{method="POST",route="/v1/convert",status="401"}'] == 1


# ------------------------------------------------------------------------------ concurrency


class Boom(Exception):
    """A bug in a route (the test-only routes below raise it)."""


def fault_app(**settings: Any) -> FastAPI:
    """The service plus test-only routes: a slow CPU job, a job and a route that fail."""
    app = create_app(Settings(warm_up=False, **settings))
    extra = APIRouter()

    @extra.post("/test/sleep")
    async def sleep(request: Request) -> JSONResponse:
        await run_cpu(request, time.sleep, float(request.query_params.get("s", "30")))
        return JSONResponse({"slept": True})

    @extra.get("/test/job-bug")
    async def job_bug(request: Request) -> JSONResponse:
        return JSONResponse(await run_cpu(request, len, 5))  # TypeError inside the child

    @extra.get("/test/route-bug")
    async def route_bug() -> JSONResponse:
        raise Boom("forced")

    app.include_router(extra)
    return app


async def _asgi_post(app: FastAPI, path: str, hang_up_after: float) -> list[dict]:
    """POST ``path`` with an empty body; the client goes away after ``hang_up_after`` s."""
    sent: list[dict] = []
    calls = 0

    async def receive() -> dict:
        nonlocal calls
        calls += 1
        if calls == 1:
            return {"type": "http.request", "body": b"", "more_body": False}
        await anyio.sleep(hang_up_after)
        return {"type": "http.disconnect"}

    async def send(message: dict) -> None:
        sent.append(message)

    scope = {"type": "http", "method": "POST", "path": path, "raw_path": path.encode(),
             "query_string": b"", "headers": [], "http_version": "1.1", "scheme": "http",
             "server": ("t", 80), "client": ("c", 1), "root_path": ""}  # fmt: skip
    await app(scope, receive, send)
    return sent


def test_cpu_work_does_not_block_the_event_loop() -> None:
    """A slow job runs in a CPU slot's child process: health checks keep answering meanwhile."""
    app = fault_app()

    async def main() -> tuple[float, float, int]:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as c:
            await c.post("/test/sleep?s=0")  # start the slots
            t0 = time.perf_counter()
            health_times: list[float] = []
            status = 0

            async def slow() -> None:
                nonlocal status
                status = (await c.post("/test/sleep?s=0.6")).status_code

            async def probe() -> None:
                await anyio.sleep(0.1)
                t = time.perf_counter()
                assert (await c.get("/healthz")).status_code == 200
                health_times.append(time.perf_counter() - t)

            async with anyio.create_task_group() as tg:
                tg.start_soon(slow)
                tg.start_soon(probe)
            return max(health_times), time.perf_counter() - t0, status

    worst_health, total, status = anyio.run(main)
    assert status == 200
    assert total >= 0.6 and worst_health < 0.3


def test_a_job_whose_client_goes_away_is_killed_at_once() -> None:
    app = fault_app()
    cpu = pool_of(app)
    cpu.start()  # not part of the timing

    async def main() -> tuple[float, list[dict]]:
        t0 = time.perf_counter()
        sent = await _asgi_post(app, "/test/sleep", hang_up_after=0.3)
        return time.perf_counter() - t0, sent

    elapsed, _ = anyio.run(main)
    assert elapsed < 1.5  # the job would sleep 30 s
    assert cpu.stats.killed_disconnect == 1 and cpu.stats.jobs == 1
    text = TestClient(app).get("/metrics").text
    assert "layertm_cpu_killed_disconnect_total 1" in text and "layertm_cpu_slots_busy 0" in text
    # the slot has a fresh child, which works
    with TestClient(app) as c:
        assert c.post("/test/sleep?s=0").status_code == 200


def test_a_job_past_its_deadline_is_killed_and_answered_503() -> None:
    app = fault_app(limits=dataclasses.replace(LIMITS, request_seconds=0.5))
    pool_of(app).start()  # not part of the timing
    with TestClient(app) as c:
        t0 = time.perf_counter()
        r = c.post("/test/sleep?s=30")
        elapsed = time.perf_counter() - t0
    assert r.status_code == 503 and elapsed < 2.5, (r.status_code, elapsed)
    assert r.headers["retry-after"] == "1"
    assert "limit request_seconds" in problems(r)[0][1]
    assert pool_of(app).stats.killed_deadline == 1


def test_a_full_queue_is_answered_503_with_retry_after() -> None:
    app = fault_app(cpu_threads=1, queue_max=1, queue_seconds=5.0)

    async def main() -> list[tuple[int, str | None, float]]:
        transport = httpx.ASGITransport(app=app)
        out: list[tuple[int, str | None, float]] = []
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as c:
            await c.post("/test/sleep?s=0")

            async def one(delay: float) -> None:
                await anyio.sleep(delay)
                t = time.perf_counter()
                r = await c.post("/test/sleep?s=1.0")
                out.append((r.status_code, r.headers.get("retry-after"), time.perf_counter() - t))

            async with anyio.create_task_group() as tg:
                for k in range(3):  # one runs, one waits, the third finds the queue full
                    tg.start_soon(one, 0.1 * k)
        return sorted(out)

    (ok1, _, _), (ok2, _, _), (busy, retry, t_busy) = anyio.run(main)
    assert (ok1, ok2, busy) == (200, 200, 503)
    assert retry is not None and int(retry) >= 1 and t_busy < 0.5  # refused at once
    assert pool_of(app).stats.refused_full == 1


def test_a_wait_over_queue_seconds_is_answered_503() -> None:
    app = fault_app(cpu_threads=1, queue_max=4, queue_seconds=0.3)

    async def main() -> list[int]:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as c:
            await c.post("/test/sleep?s=0")
            codes: list[int] = []

            async def one(delay: float) -> None:
                await anyio.sleep(delay)
                codes.append((await c.post("/test/sleep?s=1.5")).status_code)

            async with anyio.create_task_group() as tg:
                tg.start_soon(one, 0.0)
                tg.start_soon(one, 0.2)
        return sorted(codes)

    assert anyio.run(main) == [200, 503]


def test_an_internal_error_is_a_logged_500(caplog: pytest.LogCaptureFixture) -> None:
    with TestClient(fault_app(), raise_server_exceptions=False) as c:
        with caplog.at_level(logging.ERROR, logger="layertm.service"):
            r = c.get("/test/route-bug")
            assert r.status_code == 500 and problems(r) == [("server", "internal error")]
            r = c.get("/test/job-bug")
            assert r.status_code == 500 and problems(r) == [("server", "internal error")]
        assert c.get("/healthz").status_code == 200
    logged = "\n".join(rec.getMessage() + str(rec.exc_info) for rec in caplog.records)
    assert "Boom" in logged and "TypeError" in logged


def test_the_preview_budget_counts_the_layers(client: TestClient) -> None:
    layers = [{"type": "dielectric", "ior": 1.3 + 0.01 * i, "alpha": 0.2} for i in range(63)]
    deep = {"name": "deep", "layers": [*layers, {"type": "conductor", "material": "gold"}]}
    r = client.post("/v1/preview", json={"stack": deep, "size": 512, "spp": 16})
    assert r.status_code == 422
    (loc, msg), = problems(r)
    assert loc == "spp" and "64-layer" in msg and "limit request_seconds" in msg
    # the same picture of a two-layer stack is within the budget (not computed here)
    stack = tm_core_stack(COATED_GOLD)
    assert estimate_seconds(stack, pixels=512 * 512, spp=16, lobes=8) < LIMITS.request_seconds


def pool_of(app: FastAPI) -> CpuPool:
    cpu = getattr(app.state, "cpu_pool", None)
    if cpu is None:
        cpu = app.state.cpu_pool = CpuPool.from_settings(app.state.settings)
    return cpu


def tm_core_stack(spec: dict) -> tm_core.Stack:
    return parse_stack(spec)
# ------------------------------------------------------------------------------ CLI parity


@pytest.mark.parametrize(
    ("argv", "path", "body"),
    [
        (["lobes", "--theta", "0", "45", "--model", "belcour"], "/v1/lobes",
         {"theta_deg": [0, 45], "model": "belcour"}),
        (["lobes", "--theta", "10", "70"], "/v1/lobes", {"theta_deg": [10, 70]}),
        (["albedo", "--theta", "0", "30", "60"], "/v1/albedo", {"theta_deg": [0, 30, 60]}),
        (["brdf", "--theta-i", "30", "--wo", "40,180", "0,0", "60,90"], "/v1/brdf",
         {"theta_i_deg": 30, "wo_deg": [[40, 180], [0, 0], [60, 90]]}),
        (["albedo", "--theta", "0", "60", "--model", "mc", "--samples", "500", "--seed", "3",
          "--quiet"], "/v1/albedo",
         {"theta_deg": [0, 60], "model": "mc", "samples": 500, "seed": 3}),
        (["brdf", "--theta-i", "20", "--wo", "20,180", "--model", "mc", "--samples", "300",
          "--quiet"], "/v1/brdf",
         {"theta_i_deg": 20, "wo_deg": [[20, 180]], "model": "mc", "samples": 300}),
    ],
)  # fmt: skip
def test_same_json_as_the_cli(client: TestClient, tmp_path, capsys, argv, path, body) -> None:
    from service.cli import main

    stack_file = tmp_path / "dusty_gold.json"
    stack_file.write_text(json.dumps(DUSTY_GOLD))
    assert main([argv[0], str(stack_file), *argv[1:], "--json"]) == 0
    cli_json = json.loads(capsys.readouterr().out)
    r = client.post(path, json={"stack": DUSTY_GOLD, **body})
    assert r.status_code == 200, r.text
    assert r.json() == cli_json


def test_a_slot_over_its_memory_budget_is_replaced() -> None:
    """Worker memory stays bounded: a CPU slot whose process is over ``slot_memory_bytes`` after
    a job is replaced by a fresh one (here a budget below any process's size: every job)."""
    app = fault_app(slot_memory_bytes=1)
    cpu = pool_of(app)
    cpu.start()
    before = set(cpu.child_pids())
    with TestClient(app) as c:
        assert c.post("/test/sleep?s=0").status_code == 200
        assert c.post("/test/sleep?s=0").status_code == 200
    assert cpu.stats.recycled_memory == cpu.stats.jobs == 3  # with the start-up versions job
    assert cpu.stats.max_child_rss > 50 * 2**20  # the slot's real size was measured
    assert not before & set(cpu.child_pids())
