"""The published OpenAPI document agrees with the service, checked by schemathesis.

Schemathesis generates requests from ``/openapi.json`` (schema-valid ones and ones that break
it) and runs every one of its checks on each answer, against the application in-process (ASGI):
no 5xx, documented status codes, content types and headers, answers that conform to the
declared response models, schema-valid bodies accepted (2xx) and invalid ones rejected (4xx).

The few rules that JSON Schema cannot state are applied to the *schema-valid* bodies before
they are sent (:func:`map_case`), each documented in the API's descriptions: the base is the
last layer; a diffuse base is for the mc model only; samples x angles (or directions) stay
within ``max_mc_work``; size^2 x spp within ``max_preview_work``; angles x lobes within
``max_lobe_entries``; a conversion's ``materialx`` suits its ``target`` (1.38 has no OpenPBR).
They also keep the valid bodies cheap (few layers, angles, samples,
pixels) so that the run stays within about a minute: heavy requests are the load tests'
subject. Every other field, value and bound of the schema is taken as generated.

Deterministic (``derandomize``): the same examples on every run.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import replace
from typing import Any

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, Phase, settings

from service.app import create_app
from service.routes.lobes import MAX_LOBE_ENTRIES
from service.settings import LIMITS, Settings
from usd_export.materialx import xml_safe_json
from usd_export.versions import supports

schemathesis = pytest.importorskip("schemathesis", reason="schemathesis is not installed")
from schemathesis.generation.modes import GenerationMode  # noqa: E402  (after the skip)

# the Monte Carlo deadline (20 s: a busy machine) under the request deadline (30 s), so that a slow
# mc run ends in its documented 422, not in the 503 of the deadline that kills its slot
APP = create_app(
    Settings(warm_up=False, limits=replace(LIMITS, mc_seconds=20.0, request_seconds=30.0))
)
# the document as the app builds it (what GET /openapi.json answers), loaded without a request so
# that collecting this module starts no CPU slots; the calls go to APP in-process (ASGI)
SCHEMA = schemathesis.openapi.from_dict(APP.openapi())
SCHEMA.app = APP
SCHEMA.location = "/openapi.json"

GOLD = {"type": "conductor", "material": "gold"}
#: Sizes of the cheap valid bodies (see the module docstring).
CHEAP = {"layers": 6, "angles": 6, "samples": 32, "size": 24, "spp": 2}


def _valid_stack(stack: Any, model: str | None) -> Any:
    """The stack with one base, last (a conductor unless the mc model takes a diffuse one)."""
    if not isinstance(stack, dict) or not isinstance(stack.get("layers"), list):
        return stack
    layers = [x for x in stack["layers"] if isinstance(x, dict)]
    above = [x for x in layers if x.get("type") in ("dielectric", "medium")]
    bases = [x for x in layers if x.get("type") in ("conductor", "diffuse")]
    base = bases[-1] if bases else GOLD
    if base.get("type") == "diffuse" and model != "mc":
        base = GOLD
    return {**stack, "layers": [*above[: CHEAP["layers"] - 1], base]}


def _cheap(path: str, body: dict[str, Any]) -> dict[str, Any]:
    body = dict(body)
    for key in ("theta_deg", "wo_deg"):
        if isinstance(body.get(key), list):
            body[key] = body[key][: CHEAP["angles"]]
    # integer fields may come as 8 or 8.0 (JSON Schema's integer)
    for key in ("samples", "size", "spp"):
        if isinstance(body.get(key), int | float) and not isinstance(body.get(key), bool):
            body[key] = min(body[key], CHEAP[key])
    lobes = body.get("max_lobes")
    if path == "/v1/preview" and isinstance(lobes, int | float) and not isinstance(lobes, bool):
        body["max_lobes"] = min(lobes, 4)
    if body.get("model") == "mc":  # an absent samples is the default, 100000 per direction
        body.setdefault("samples", CHEAP["samples"])
    if path == "/v1/preview":  # an absent size or spp is the default picture (256 px, 16 spp)
        body.setdefault("size", CHEAP["size"])
        body.setdefault("spp", CHEAP["spp"])
    # materialx must suit target (the convert route's description: 1.38 cannot read OpenPBR)
    mx = body.get("materialx")
    openpbr = path == "/v1/convert" and body.get("target") == "openpbr"
    if openpbr and mx and not supports(str(mx), "open_pbr_surface"):
        body["materialx"] = None
    return body


@SCHEMA.hook
def map_case(context: Any, case: Any) -> Any:
    """Bring a schema-valid body within the rules JSON Schema cannot state (docstring above)."""
    if case.meta is None or case.meta.generation.mode != GenerationMode.POSITIVE:
        return case
    if isinstance(case.body, dict) and "stack" in case.body:
        body = _cheap(case.path, case.body)
        body["stack"] = _valid_stack(body["stack"], body.get("model", "tmx"))
        case.body = body
    return case


@pytest.mark.slow
@SCHEMA.parametrize()
@settings(
    max_examples=30,
    deadline=None,
    derandomize=True,
    phases=[Phase.explicit, Phase.reuse, Phase.generate, Phase.shrink],
    suppress_health_check=list(HealthCheck),
)
def test_the_service_conforms_to_its_openapi_document(case: Any) -> None:
    if case.operation.path in PENDING:
        pytest.skip(PENDING[case.operation.path])
    # every check schemathesis has; 60 s, not its 10 s default: the documented preview example
    # (256 px, 16 spp: ~3 s of CPU) took over 10 s in a CPU slot of a machine at load ~12
    case.call_and_validate(timeout=60)


#: Operations the fuzzer skips, with why (none: every operation is checked).
PENDING: dict[str, str] = {}


# ---------------------------------------------------------------- what the fuzzer found, pinned

STACK = {"layers": [{"type": "dielectric", "ior": 1.5, "alpha": 0.1}, GOLD]}


@pytest.fixture(scope="module")
def client() -> Any:
    # an application of its own: schemathesis runs the lifespan of APP in its event loop
    with TestClient(create_app(Settings(warm_up=False)), raise_server_exceptions=False) as c:
        yield c


def test_every_json_answer_has_a_response_model(client: TestClient) -> None:
    doc = client.get("/openapi.json").json()
    for path, ops in doc["paths"].items():
        if path == "/healthz":
            continue  # routes/health.py is not this file's owner's: its model is asked for
        for method, op in ops.items():
            content = op["responses"]["200"].get("content", {})
            if "application/json" in content:
                assert content["application/json"]["schema"], (method, path)


def test_integer_fields_say_integer_and_limits_are_named(client: TestClient) -> None:
    # JSON Schema's "integer" takes 8.0 (no fractional part): so does the service
    r = client.post("/v1/convert", json={"stack": STACK, "max_lobes": 2.0})
    assert r.status_code == 200
    r = client.post("/v1/convert", json={"stack": STACK, "max_lobes": 2.5})
    assert r.json()["detail"] == [{"loc": "max_lobes", "msg": "must be an integer, got 2.5"}]
    r = client.post("/v1/convert", json={"stack": STACK, "max_lobes": True})
    assert r.json()["detail"] == [{"loc": "max_lobes", "msg": "must be an integer, got a boolean"}]
    r = client.post("/v1/albedo", json={"stack": STACK, "theta_deg": [0], "seed": 2**32})
    assert r.json()["detail"] == [{"loc": "seed", "msg": "must be <= 4294967295 (2**32 - 1: "
                                   "seeds are unsigned 32-bit integers)"}]
    r = client.post("/v1/albedo", json={"stack": STACK, "theta_deg": [0], "model": "mc",
                                        "samples": LIMITS.max_mc_samples + 1})
    assert r.json()["detail"] == [
        {"loc": "samples", "msg": f"must be <= {LIMITS.max_mc_samples} (limit max_mc_samples)"}
    ]


def test_the_index_range_is_in_the_openapi_document(client: TestClient) -> None:
    doc = client.get("/openapi.json").json()
    ior = doc["components"]["schemas"]["DielectricSpec"]["properties"]["ior"]
    assert (ior["minimum"], ior["maximum"]) == (1e-3, 1e3)


def test_a_lobes_answer_is_bounded_and_the_limit_named(client: TestClient) -> None:
    coats = [{"type": "dielectric", "ior": 1.3 + 0.01 * i} for i in range(40)]
    stack = {"layers": [*coats, GOLD]}
    theta = [i * 0.35 for i in range(LIMITS.max_angles)]
    r = client.post("/v1/lobes", json={"stack": stack, "theta_deg": theta, "model": "belcour"})
    assert r.status_code == 422, r.text
    [problem] = r.json()["detail"]
    assert problem["loc"] == "theta_deg" and "(limit max_lobe_entries)" in problem["msg"]
    assert f"over the answer limit {MAX_LOBE_ENTRIES}" in problem["msg"]
    fit = int(problem["msg"].rsplit("at most ", 1)[1].split()[0])
    r = client.post("/v1/lobes", json={"stack": stack, "theta_deg": theta[:fit],
                                       "model": "belcour"})
    assert r.status_code == 200 and len(r.content) < 1_500_000


@pytest.mark.parametrize("name", ["a<b", "x & y \"q\" 'z'", "ctl\x01\x1f\x7f", "]]>--><!--"])
def test_an_mtlx_is_well_formed_xml_whatever_the_name(client: TestClient, name: str) -> None:
    r = client.post("/v1/convert", json={"stack": {**STACK, "name": name}, "format": "mtlx",
                                         "max_lobes": 2})
    assert r.status_code == 200, r.text
    root = ET.fromstring(r.content)  # a strict XML parser: not well-formed raises
    [doc] = [e.get("doc") for e in root.iter() if e.get("doc")]
    assert json.loads(json.loads(doc)["sourceStack"])["name"] == name


def test_xml_safe_json_keeps_the_value() -> None:
    text = json.dumps({"a": "<&>\x01\u00e9", "b": [1.5, None]})
    safe = xml_safe_json(text)
    assert json.loads(safe) == json.loads(text)
    assert not set(safe) & set("<>&") and safe.isascii() and safe.isprintable()


def test_malformed_json_over_http_has_the_cli_message(client: TestClient) -> None:
    import service.app

    if "malformed_json_problems" not in vars(service.app):
        pytest.skip("service/app.py does not yet answer through malformed_json_problems (asked)")
    body = b'{"stack": {"layers": [{"type": "conductor", "material": "gold"},]}, "theta_deg": [0]}'
    r = client.post("/v1/lobes", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 400
    assert r.json()["detail"] == [{"loc": "body", "msg": "malformed JSON: invalid JSON at line 1, "
                                   "column 64: trailing comma before the end of the array (JSON "
                                   "allows none)"}]


def test_with_an_api_key_the_docs_are_public_and_the_api_is_not() -> None:
    import service.app
    from service.routes.docs import DOCS_PUBLIC_PATHS

    if not DOCS_PUBLIC_PATHS <= service.app.PUBLIC_PATHS:
        pytest.skip("service/app.py does not yet let DOCS_PUBLIC_PATHS through (asked)")
    app = create_app(Settings(warm_up=False, api_key="k"))
    with TestClient(app, raise_server_exceptions=False) as c:
        for path in sorted(DOCS_PUBLIC_PATHS):
            assert c.get(path).status_code == 200, path
        assert c.get("/v1/presets").status_code == 401
        assert c.get("/metrics").status_code == 401
        assert c.get("/v1/presets", headers={"Authorization": "Bearer k"}).status_code == 200


def test_malformed_json_problems_decode_the_body_again() -> None:
    from service.http_errors import malformed_json_problems

    err = {"type": "json_invalid", "loc": ("body", 14), "ctx": {"error": "Expecting value"}}
    assert malformed_json_problems([err], '{"stack": {},\n}') == [
        {"loc": "body", "msg": "malformed JSON: invalid JSON at line 1, column 13: trailing "
         "comma before the end of the object (JSON allows none)"}
    ]
    assert malformed_json_problems([{"type": "missing", "loc": ("body", "stack")}], "{}") is None
