"""POST /v1/preview: a valid PNG of the requested size, deterministic, with its limits named;
without ``spp`` the CLI's filtered render, byte for byte."""

from __future__ import annotations

import struct

import pytest
from fastapi.testclient import TestClient

from service import pictures
from service.app import create_app
from service.operations.preview import preview
from service.schema import StackSpec
from service.settings import LIMITS, Settings

STACK = {
    "name": "coated_gold",
    "layers": [
        {"type": "dielectric", "ior": 1.5, "alpha": 0.1},
        {"type": "conductor", "material": "gold", "alpha": 0.05},
    ],
}


@pytest.fixture(scope="module")
def client() -> TestClient:
    return TestClient(create_app(Settings(warm_up=False)))


def png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def test_preview_returns_a_png_of_the_requested_size(client):
    r = client.post("/v1/preview", json={"stack": STACK, "size": 32, "spp": 2})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png"
    cap = pictures._caption_height(32)
    assert png_size(r.content) == (64, 32 + cap)  # model and network side by side
    again = client.post("/v1/preview", json={"stack": STACK, "size": 32, "spp": 2})
    assert again.content == r.content


def test_preview_model_only_and_environment_only(client):
    body = {"stack": STACK, "size": 24, "spp": 1, "network": False, "light": None,
            "env": "uniform"}
    r = client.post("/v1/preview", json=body)
    assert r.status_code == 200, r.text
    assert png_size(r.content) == (24, 24 + pictures._caption_height(24))


@pytest.mark.parametrize(
    ("change", "loc", "fragment"),
    [
        ({"size": LIMITS.max_preview_size + 1}, "size", str(LIMITS.max_preview_size)),
        ({"spp": LIMITS.max_preview_spp + 1}, "spp", str(LIMITS.max_preview_spp)),
        ({"size": 512, "spp": 64}, "spp", "max_preview_work"),
        ({"env": "cave"}, "env", ""),
        ({"light": [95, 0]}, "light[0]", "89.9"),
    ],
)
def test_preview_limits_are_named(client, change, loc, fragment):
    r = client.post("/v1/preview", json={"stack": STACK, **change})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert any(d["loc"] == loc and fragment in d["msg"] for d in detail), detail


def test_preview_rejects_a_bad_stack_with_the_cli_message(client):
    bad = {"layers": [{"type": "medium", "thickness": 1, "sigma_s": 1, "g": 1.5},
                      {"type": "conductor", "material": "gold"}]}
    r = client.post("/v1/preview", json={"stack": bad, "size": 16, "spp": 1})
    assert r.status_code == 422
    assert {"loc": "stack.layers[0].g", "msg": "must be in (-1, 1)"} in r.json()["detail"]


def test_without_spp_the_preview_is_the_clis_filtered_render(client):
    want, img = preview(StackSpec.model_validate(STACK).to_core(), size=24)
    assert img.stats.method == "filtered"
    for body in ({"stack": STACK, "size": 24}, {"stack": STACK, "size": 24, "spp": None}):
        r = client.post("/v1/preview", json=body)
        assert r.status_code == 200, r.text
        assert r.content == want             # the same PNG bytes as `layertm preview`


@pytest.mark.parametrize("spp", [0, -1, 1.5, "8"])
def test_a_bad_spp_is_named(client, spp):
    r = client.post("/v1/preview", json={"stack": STACK, "size": 16, "spp": spp})
    assert r.status_code == 422, r.text
    assert any(d["loc"] == "spp" for d in r.json()["detail"]), r.json()
