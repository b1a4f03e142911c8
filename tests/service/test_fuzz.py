"""Fuzz the published OpenAPI schema: no request, valid or not, may produce a 500.

A small Hypothesis-based generator (schemathesis is not a dependency) walks the request-body
schema of every POST operation (``$ref``, ``oneOf``/``anyOf``, ``const``/``enum``, objects,
arrays and tuples, bounded numbers) and produces bodies that are mostly schema-shaped, with
values pushed to and past their bounds, and with garbage (any JSON value) substituted at random
nodes. Raw byte strings and wrong content types are thrown at the same endpoints. Every answer
must be one of the documented statuses, in the documented error format.
"""

from __future__ import annotations

import json
from dataclasses import replace
from typing import Any

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from service.app import create_app
from service.settings import LIMITS, Settings

#: A short Monte Carlo deadline: thick media make walks long, and the fuzz finds them.
APP = create_app(Settings(warm_up=False, limits=replace(LIMITS, mc_seconds=0.5)))
CLIENT = TestClient(APP, raise_server_exceptions=False)
OPENAPI = CLIENT.get("/openapi.json").json()
COMPONENTS = OPENAPI["components"]["schemas"]

POST_PATHS = sorted(p for p, ops in OPENAPI["paths"].items() if "post" in ops)
GET_PATHS = sorted(p for p, ops in OPENAPI["paths"].items() if "get" in ops)

#: Generated lists are kept short (the limits themselves are tested in test_app.py), except
#: that one in a while a list just past its maxItems is produced.
MAX_LIST = 4
#: Monte Carlo samples are kept small so that the fuzz stays fast; the cap is tested elsewhere.
SMALL_INT_FIELDS = {"samples": 64}

FUZZ = settings(
    max_examples=60,  # (was 120) tests/service/test_openapi.py's schemathesis run adds its own
    deadline=None,
    derandomize=True,  # deterministic: the same examples on every run
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

garbage = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**20), max_value=10**20)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3)
    ),
    max_leaves=8,
)


def resolve(schema: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in schema:
        schema = COMPONENTS[schema["$ref"].rsplit("/", 1)[1]]
    return schema


def numbers(
    schema: dict[str, Any], integer: bool, name: str, valid: bool
) -> st.SearchStrategy[Any]:
    lo = schema.get("minimum", schema.get("exclusiveMinimum"))
    hi = schema.get("maximum", schema.get("exclusiveMaximum"))
    if integer and name in SMALL_INT_FIELDS:
        hi = min(hi, SMALL_INT_FIELDS[name]) if hi is not None else SMALL_INT_FIELDS[name]
    if integer:
        inside = st.integers(
            min_value=int(lo) if lo is not None else -1000,
            max_value=int(hi) if hi is not None else 1000,
        )
        if valid:
            return inside
        edges = [int(e) + d for e in (lo, hi) if e is not None for d in (-1, 0, 1)]
        return inside | st.sampled_from(edges or [0])
    inside = st.floats(
        min_value=float(lo) if lo is not None else -1e6,
        max_value=float(hi) if hi is not None else 1e6,
        exclude_min="exclusiveMinimum" in schema,
        exclude_max="exclusiveMaximum" in schema,
        allow_nan=False,
    )
    if valid:
        return inside
    near = [e + d for e in (lo, hi) if e is not None for d in (-1, -1e-9, 0, 1e-9, 1)]
    specials = st.sampled_from(
        [*near, 0.0, -0.0, 1e308, -1e308, 5e-324, float("nan"), float("inf")]
    )
    return st.one_of(inside, inside, specials)


def from_schema(
    schema: dict[str, Any], name: str = "", depth: int = 0, valid: bool = False
) -> st.SearchStrategy[Any]:
    """Values of the schema's shape; ``valid=False`` also pushes values past their bounds and
    puts garbage at random nodes."""
    shaped = _shaped(resolve(schema), name, depth, valid)
    if valid:
        return shaped
    return st.one_of(shaped, shaped, shaped, shaped, shaped, shaped, shaped, garbage)


def _variants(schema: dict[str, Any]) -> list[dict[str, Any]]:
    return [resolve(s) for s in schema.get("oneOf", schema.get("anyOf", []))]


def _is_base(variant: dict[str, Any]) -> bool:
    kind = variant.get("properties", {}).get("type", {})
    return kind.get("const") in ("conductor", "diffuse")


def _shaped(schema: dict[str, Any], name: str, depth: int, valid: bool) -> st.SearchStrategy[Any]:
    if "const" in schema:
        return st.just(schema["const"])
    if "enum" in schema:
        return st.sampled_from(schema["enum"])
    if schema.get("type") == "object" or "properties" in schema:
        # (a top-level oneOf of "required" sets, as on the conductor, is a rule, not a shape)
        return _objects(schema, valid)
    for key in ("oneOf", "anyOf"):
        if key in schema:
            options = schema[key]
            if valid:  # prefer a value over null
                non_null = [o for o in options if o.get("type") != "null"]
                options = non_null or options
            return st.one_of([from_schema(o, name, depth + 1, valid) for o in options])
    kind = schema.get("type")
    if kind == "array":
        if "prefixItems" in schema:
            parts = [from_schema(s, name, depth + 1, valid) for s in schema["prefixItems"]]
            tuples = st.tuples(*parts).map(list)
            return tuples if valid else tuples | st.lists(garbage, max_size=3)
        item_schema = schema.get("items", {})
        lo = schema.get("minItems", 0)
        hi = min(schema.get("maxItems", MAX_LIST), max(lo, MAX_LIST))
        if valid and name == "layers":
            # the one cross-field rule the generator knows: interfaces and media, then one base
            variants = (
                _variants(item_schema.get("items", item_schema)) or _variants(resolve(item_schema))
            )
            above = [from_schema(v, "", depth + 1, True) for v in variants if not _is_base(v)]
            bases = [from_schema(v, "", depth + 1, True) for v in variants if _is_base(v)]
            return st.tuples(
                st.lists(st.one_of(above), max_size=hi - 1), st.one_of(bases)
            ).map(lambda t: [*t[0], t[1]])
        items = from_schema(item_schema, name, depth + 1, valid)
        ok = st.lists(items, min_size=max(lo, 1) if valid else lo, max_size=hi)
        if valid:
            return ok
        strategies = [ok, ok, ok, ok, st.lists(items, max_size=max(lo - 1, 0))]
        if "maxItems" in schema and schema["maxItems"] <= 300:
            just_over = schema["maxItems"] + 1
            strategies.append(st.lists(items, min_size=just_over, max_size=just_over))
        return st.one_of(strategies)
    if kind == "integer":
        return numbers(schema, True, name, valid)
    if kind == "number":
        return numbers(schema, False, name, valid)
    if kind == "string":
        special = st.sampled_from(["", "../../etc/passwd", "http://x/y", "é\x00\"'", "a" * 300])
        return st.text(max_size=40) | special
    if kind == "boolean":
        return st.booleans()
    return garbage


def _objects(schema: dict[str, Any], valid: bool) -> st.SearchStrategy[dict[str, Any]]:
    props: dict[str, Any] = schema.get("properties", {})
    required = set(schema.get("required", ()))
    fields = {k: from_schema(v, k, 1, valid) for k, v in props.items()}
    # a conductor takes a preset material or ior and k: valid mode picks one of the two
    exclusive = {"material"} if {"material", "ior", "k"} <= set(props) else set()

    @st.composite
    def objects(draw: st.DrawFn) -> dict[str, Any]:
        out: dict[str, Any] = {}
        use_material = draw(st.booleans()) if exclusive else False
        for key, strat in fields.items():
            if valid:
                if exclusive and key in ("material", "ior", "k"):
                    keep = (key == "material") == use_material
                else:
                    keep = key in required or draw(st.booleans())
            elif key in required:
                keep = draw(st.integers(0, 19)) > 0  # nearly always present
            else:
                keep = draw(st.booleans())
            if keep:
                out[key] = draw(strat)
        if not valid and draw(st.integers(0, 9)) == 0:
            out[draw(st.text(min_size=1, max_size=6))] = draw(garbage)  # unknown field
        return out

    return objects()


def body_schema(path: str) -> dict[str, Any]:
    op = OPENAPI["paths"][path]["post"]
    return op["requestBody"]["content"]["application/json"]["schema"]


#: The documented statuses of a POST (503: no CPU slot, or the computation passed its deadline,
#: which a fuzzed 64-layer preview can on a loaded machine; it must say when to retry).
ALLOWED = {200, 400, 413, 415, 422, 503}


def check(response: Any) -> None:
    assert response.status_code != 500, response.text
    assert response.status_code in ALLOWED, (response.status_code, response.text)
    if response.status_code == 503:
        assert int(response.headers["retry-after"]) > 0
    if response.status_code != 200:
        body = response.json()
        assert isinstance(body["detail"], list) and body["detail"]
        assert all(isinstance(p["loc"], str) and isinstance(p["msg"], str) for p in body["detail"])


def encode(value: Any) -> bytes:
    return json.dumps(value, allow_nan=True).encode()  # NaN/Infinity literals included on purpose


def test_every_post_operation_is_fuzzed() -> None:
    assert POST_PATHS == ["/v1/albedo", "/v1/brdf", "/v1/convert", "/v1/lobes", "/v1/preview"]


def cheap(path: str, body: Any) -> Any:
    """Shrink a valid preview's picture so the fuzzer explores stacks, not render time.

    Only in-range integers are shrunk; out-of-range or mistyped sizes still reach the server
    (the limits themselves are tested in test_preview_endpoint.py).
    """
    if path == "/v1/preview" and isinstance(body, dict):
        body = dict(body)
        for key, small in (("size", 16), ("spp", 1)):
            v = body.get(key)
            if type(v) is int and small < v <= 4096:
                body[key] = small
    return body


@pytest.mark.slow
@pytest.mark.parametrize("path", POST_PATHS)
def test_schema_shaped_bodies_never_500(path: str) -> None:
    schema = body_schema(path)
    strategy = from_schema(schema, valid=True) | from_schema(schema)

    @FUZZ
    @given(strategy)
    def run(body: Any) -> None:
        body = cheap(path, body)
        check(CLIENT.post(path, content=encode(body), headers={"content-type": "application/json"}))

    run()


@pytest.mark.parametrize("path", POST_PATHS)
def test_garbage_bytes_and_content_types_never_500(path: str) -> None:
    ctypes = st.sampled_from(
        ["application/json", "text/plain", "application/x-www-form-urlencoded",
         "application/json; charset=latin-1", "application/merge-patch+json", ""]
    )  # fmt: skip

    @settings(FUZZ, max_examples=60)
    @given(st.binary(max_size=200) | garbage.map(encode), ctypes)
    def run(raw: bytes, ctype: str) -> None:
        headers = {"content-type": ctype} if ctype else {}
        check(CLIENT.post(path, content=raw, headers=headers))

    run()


@pytest.mark.parametrize("path", GET_PATHS)
def test_get_endpoints_answer(path: str) -> None:
    r = CLIENT.get(path)
    assert r.status_code == 200
