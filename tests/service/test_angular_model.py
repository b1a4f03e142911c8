"""``model="angular"`` in the front ends: ``layertm brdf/albedo --model angular`` and
``/v1/brdf``, ``/v1/albedo`` evaluate the angular solution (the same numbers as
``tm_core``); ``layertm lobes`` and ``/v1/lobes`` refuse it naming ``model``; a stack whose
angular set-up is estimated over ``request_seconds`` is refused before it takes a CPU slot."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient

import tm_core
from service.app import create_app
from service.cli import main
from service.operations.defaults import MODELS, REFERENCE_MODELS
from service.settings import Settings

#: Isotropic scattering over smooth gold: an angular set-up of ~0.1 s (order 0 only).
SPEC = {
    "layers": [
        {"type": "medium", "thickness": 1.0, "sigma_s": 0.8, "sigma_a": 0.05, "g": 0.0},
        {"type": "conductor", "material": "gold", "alpha": 0.0},
    ]
}
#: Twelve rough coats of distinct indices: the angular set-up is estimated at minutes.
BIG = {
    "layers": [{"type": "dielectric", "ior": 1.3 + 0.05 * j, "alpha": 0.2} for j in range(12)]
    + [{"type": "conductor", "material": "gold", "alpha": 0.2}]
}


def _stack() -> tm_core.Stack:
    from service.schema import parse_stack

    return parse_stack(SPEC)


def test_angular_is_offered_to_brdf_and_albedo_only():
    assert REFERENCE_MODELS == ("angular",) and "angular" in MODELS
    assert "angular" not in tm_core.MODELS  # not a lobe model


def test_cli_albedo_and_brdf_angular(tmp_path, capsys):
    path = tmp_path / "s.json"
    path.write_text(json.dumps(SPEC))
    assert main(["albedo", str(path), "--theta", "0", "60", "--model", "angular", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    want = tm_core.albedo(_stack(), np.cos(np.radians([0.0, 60.0])), model="angular")
    assert doc["model"] == "angular"
    np.testing.assert_allclose(doc["albedo"], want, rtol=1e-12)
    assert main(["brdf", str(path), "--theta-i", "30", "--wo", "40,180", "60,0", "--model",
                 "angular", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["model"] == "angular" and "stderr" not in doc
    assert np.all(np.asarray(doc["f"]) > 0)


def test_cli_lobes_refuses_angular(tmp_path, capsys):
    path = tmp_path / "s.json"
    path.write_text(json.dumps(SPEC))
    assert main(["lobes", str(path), "--model", "angular"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--model" in err[-1] and "angular" in err[-1]


@pytest.fixture(scope="module")
def client() -> TestClient:
    return TestClient(create_app(Settings(warm_up=False)))


def _problems(r) -> list[tuple[str, str]]:
    return [(p["loc"], p["msg"]) for p in r.json()["detail"]]


@pytest.mark.slow  # the CPU slots' start-up: ~15 s at load 10
def test_http_albedo_brdf_angular(client):
    r = client.post("/v1/albedo", json={"stack": SPEC, "theta_deg": [0, 60], "model": "angular"})
    assert r.status_code == 200, r.text
    want = tm_core.albedo(_stack(), np.cos(np.radians([0.0, 60.0])), model="angular")
    np.testing.assert_allclose(r.json()["albedo"], want, rtol=1e-12)
    r = client.post("/v1/brdf", json={"stack": SPEC, "theta_i_deg": 30,
                                      "wo_deg": [[40, 180]], "model": "angular"})
    assert r.status_code == 200, r.text
    assert r.json()["model"] == "angular" and r.json()["f"][0][0] > 0


def test_http_lobes_refuses_angular_naming_model(client):
    r = client.post("/v1/lobes", json={"stack": SPEC, "theta_deg": [30], "model": "angular"})
    assert r.status_code == 422
    [(loc, msg)] = _problems(r)
    assert loc == "model" and msg.startswith("angular evaluates brdf and albedo only")


@pytest.mark.parametrize("route", ["/v1/albedo", "/v1/brdf"])
def test_http_angular_over_the_time_budget_is_refused(client, route):
    body = {"stack": BIG, "model": "angular"}
    body |= {"theta_deg": [0]} if route == "/v1/albedo" else {"theta_i_deg": 0,
                                                               "wo_deg": [[10, 0]]}
    r = client.post(route, json=body)
    assert r.status_code == 422
    [(loc, msg)] = _problems(r)
    assert loc == "model" and "limit request_seconds" in msg and "use tmx" in msg
