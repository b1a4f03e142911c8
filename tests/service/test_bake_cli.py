"""``layertm bake``: every bad input is exit 2, one line naming the field, and no OUT/; a good
bake writes its files; the other commands refuse a textured stack in one line."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from service.cli import main
from usd_export.bake import exr_bytes

STACK = {
    "name": "dusty_gold_textured",
    "layers": [
        {"type": "dielectric", "ior": 1.5, "alpha": 0.1},
        {"type": "medium", "thickness": {"texture": "dust.exr", "channel": "R", "scale": 1.2,
                                         "offset": 0.4},
         "sigma_s": 0.755, "sigma_a": [0.0, 0.1, 0.3], "g": 0.9},
        {"type": "conductor", "ior": [0.18, 0.54, 1.36], "k": [3.42, 2.23, 1.86],
         "alpha": 0.05},
    ],
}


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    y, x = np.mgrid[0:8, 0:8] / 7.0
    (tmp_path / "dust.exr").write_bytes(exr_bytes({"R": x, "G": y}, tile=8))
    Image.fromarray(np.full((4, 4), 128, dtype=np.uint8)).save(tmp_path / "small.png")
    (tmp_path / "broken.exr").write_bytes(b"\x76\x2f\x31\x01 truncated")
    return tmp_path


def _write(folder: Path, doc: dict) -> str:
    path = folder / "stack.json"
    path.write_text(json.dumps(doc))
    return str(path)


def _thickness(**ref: object) -> dict:
    doc = copy.deepcopy(STACK)
    doc["layers"][1]["thickness"] = ref
    return doc


BAD = [
    (_thickness(texture="missing.exr"), "layers[1].thickness.texture: missing.exr: no such file"),
    (_thickness(texture="broken.exr"), "layers[1].thickness.texture: broken.exr: unreadable "
     "OpenEXR file"),
    (_thickness(texture="dust.exr", channel="B"),
     "layers[1].thickness.channel: dust.exr has no channel 'B' (it has G, R)"),
    (_thickness(texture="dust.exr"), "layers[1].thickness.channel: dust.exr has 2 channels "
     "(G, R): name one"),
    (_thickness(texture="dust.exr", channel="R", scale=-1.0, offset=0.5),
     "layers[1].thickness: texel (row 0, column 7) of dust.exr maps to -0.5: must be in "
     "[0, 1e+06]"),
]


@pytest.mark.parametrize(("doc", "expected"), BAD)
def test_a_bad_texture_is_one_line_naming_the_field_and_leaves_no_output(folder, capsys, doc,
                                                                         expected):
    out = folder / "OUT"
    assert main(["bake", _write(folder, doc), "-o", str(out), "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"layertm: error: {folder / 'stack.json'}: {expected}"), err[0]
    assert not out.exists()


def test_sizes_that_disagree_are_named(folder, capsys):
    doc = copy.deepcopy(STACK)
    doc["layers"][2]["alpha"] = {"texture": "small.png"}
    out = folder / "OUT"
    assert main(["bake", _write(folder, doc), "-o", str(out), "--workers", "1"]) == 2
    [line] = capsys.readouterr().err.strip().splitlines()
    assert line.endswith("layers[2].alpha.texture: small.png is 4 x 4 texels, but dust.exr "
                         "(layers[1].thickness) is 8 x 8")
    assert not out.exists()


def test_a_stack_without_textures_and_bad_options_are_refused(folder, capsys):
    plain = copy.deepcopy(STACK)
    plain["layers"][1]["thickness"] = 1.0
    out = folder / "OUT"
    assert main(["bake", _write(folder, plain), "-o", str(out)]) == 2
    [line] = capsys.readouterr().err.strip().splitlines()
    assert "no texture references: nothing varies" in line
    for option in (["--tile", "8"], ["--size", "0"], ["--tolerance", "0"]):
        assert main(["bake", _write(folder, STACK), "-o", str(out), *option]) == 2
        [line] = capsys.readouterr().err.strip().splitlines()
        assert f"argument {option[0]}" in line
    assert not out.exists()


@pytest.mark.parametrize("command", [["convert", "-o", "x.mtlx"], ["lobes"]])
def test_other_commands_refuse_a_textured_stack_in_one_line(folder, capsys, command):
    path = _write(folder, STACK)
    args = [command[0], path, *command[1:]]
    if command[0] == "convert":
        args[-1] = str(folder / "x.mtlx")
    assert main(args) == 2
    [line] = capsys.readouterr().err.strip().splitlines()
    assert line.endswith("layers[1].thickness: a texture reference: only 'layertm bake' reads "
                         "textured stacks")


def test_a_bake_writes_the_maps_and_documents_and_reports_them(folder, capsys):
    out = folder / "OUT"
    assert main(["bake", _write(folder, _thickness(texture="dust.exr", channel="R", scale=1.2,
                                                   offset=0.4)),
                 "-o", str(out), "--workers", "1", "--quiet", "--json", "--max-fits", "5",
                 "--half"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["size"] == [8, 8] and report["parameters"] == ["layers[1].thickness"]
    assert report["engine"] == "in this process" and report["tilesComputed"] == 1
    assert (out / "material.mtlx").is_file() and (out / "material.usda").is_file()
    for m in report["maps"]:
        assert (out / m["path"]).is_file()
    assert set(report["cpuSeconds"]) == {"solving", "fitting", "checking",
                                         "interpolating", "writing"}


def test_the_http_service_answers_a_textured_stack_with_a_422_naming_the_field():
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.settings import Settings

    client = TestClient(create_app(Settings(warm_up=False)))
    answer = client.post("/v1/lobes", json={"stack": STACK, "theta_deg": [0.0]})
    assert answer.status_code == 422
    assert answer.json()["detail"] == [{
        "loc": "stack.layers[1].thickness",
        "msg": "a texture reference: only 'layertm bake' reads textured stacks"}]
