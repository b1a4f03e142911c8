"""``layertm preview OUT/``: a baked material on a UV sphere, every pixel shaded with the network
at its (u, v). Hand-made folders (the bake's writers, known networks in the maps) check the
picture against the networks' own previews and the orientation; one tiny real bake checks the
command end to end and its errors (one line, exit 2, no PNG)."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from service import pictures
from service.cli import main
from service.commands._common import load_stack
from service.operations.preview import preview_baked
from tests.usd_export import bakes
from tm_core import Conductor, Stack
from tm_core.presets import preset
from usd_export import fit_stack
from usd_export.bake import exr_bytes
from usd_export.bake.read import read_baked
from usd_export.network import DielectricBsdf, GSLobe, Layer, Network
from usd_export.network import albedo as network_albedo

SIZE = 48
EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
#: Any stack: its model sphere is not compared, only the network's beside it.
GOLD = Stack((Conductor(*preset("gold"), 0.2),), name="gold")


def _network_sphere(net, **scene) -> np.ndarray:
    img = pictures.render_sphere(GOLD, size=SIZE, network=pictures.network_of(net, "n"), **scene)
    assert img.network is not None
    return img.network


def _baked_sphere(folder: Path, **scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The baked sphere (linear) and the (u, v) of every pixel inside it."""
    img, _ = pictures.render_baked(read_baked(folder), size=SIZE, **scene)
    _, n, _, _ = pictures.sphere_frames(SIZE)
    u, v = pictures.sphere_uv(n)
    return img.model, u, v


def test_a_constant_bake_is_the_preview_of_its_network(tmp_path):
    folder = bakes.write_folder(tmp_path, bakes.constant())
    baked, _, _ = _baked_sphere(folder)
    want = _network_sphere(bakes.COATED)
    # float32 maps: the inputs agree to 6e-8 relative
    np.testing.assert_allclose(baked, want, rtol=2e-5, atol=1e-7)


def test_a_stacks_export_in_constant_maps_is_its_networks_preview(tmp_path):
    # convert's network of examples/coated_gold.json, every numeric input read from a map (as a
    # bake writes it: without the view scales, which the baked preview does not read)
    net = fit_stack(load_stack(str(EXAMPLES / "coated_gold.json")), view_scale=False).network
    planes = bakes.every_input(net)
    folder = bakes.write_folder(tmp_path, planes, net)
    mat = read_baked(folder)
    assert len(mat.inputs) == len(planes) and mat.network.topology == net.topology
    baked, _, _ = _baked_sphere(folder)
    np.testing.assert_allclose(baked, _network_sphere(net), rtol=2e-5, atol=1e-7)


def test_a_step_map_shows_each_halfs_network(tmp_path):
    folder = bakes.write_folder(tmp_path, bakes.step())
    baked, u, _ = _baked_sphere(folder)
    mask = pictures.sphere_frames(SIZE)[0]
    left_net, right_net = _network_sphere(bakes.COATED)[mask], _network_sphere(bakes.COATED_B)[mask]
    px = baked[mask]
    # bilinear look-up: pure texels left of column 3's centre and right of column 4's
    left, right = u < 3.5 / 8, u > 4.5 / 8
    assert left.sum() > 100 and right.sum() > 100
    np.testing.assert_allclose(px[left], left_net[left], rtol=2e-5, atol=1e-7)
    np.testing.assert_allclose(px[right], right_net[right], rtol=2e-5, atol=1e-7)
    # and the two halves' networks do differ visibly (the test can fail)
    assert np.abs(left_net - right_net).mean() > 0.02


@pytest.mark.parametrize("env", ["sky", "uniform"])
def test_a_step_map_under_a_directional_light_shows_each_halfs_network(env, tmp_path):
    # the light is f cos of every pixel's own network (per-pixel inputs in network.evaluate)
    folder = bakes.write_folder(tmp_path, bakes.step())
    baked, u, _ = _baked_sphere(folder, env=env, light=(40.0, 30.0))
    mask = pictures.sphere_frames(SIZE)[0]
    nets = [_network_sphere(n, env=env, light=(40.0, 30.0))[mask]
            for n in (bakes.COATED, bakes.COATED_B)]
    left, right = u < 3.5 / 8, u > 4.5 / 8
    np.testing.assert_allclose(baked[mask][left], nets[0][left], rtol=2e-5, atol=1e-7)
    np.testing.assert_allclose(baked[mask][right], nets[1][right], rtol=2e-5, atol=1e-7)
    # the light shows: brighter than the environment alone
    alone, _, _ = _baked_sphere(folder, env=env, light=None)
    assert (baked[mask] - alone[mask]).max() > 0.5


def test_a_sampled_bake_in_the_white_furnace_is_its_albedo(tmp_path):
    # uniform radiance 1, no light: each pixel's mean is its network's directional albedo;
    # each half's mean over its pixels within 4 standard errors (pixels independent, seeded)
    folder = bakes.write_folder(tmp_path, bakes.step())
    baked, u, _ = _baked_sphere(folder, env="uniform", light=None, spp=32, seed=5)
    mask, n, _, _ = pictures.sphere_frames(SIZE)
    mu = np.maximum(n[:, 2], 1e-4)
    for half, net in ((u < 3.5 / 8, bakes.COATED), (u > 4.5 / 8, bakes.COATED_B)):
        diff = baked[mask][half] - network_albedo(net, mu[half])
        err = diff.std(axis=0) / np.sqrt(half.sum())
        assert (np.abs(diff.mean(axis=0)) < 4 * err).all(), (diff.mean(axis=0), err)
        assert (err < 0.01).all()


def test_a_one_texel_marker_lands_where_materialx_puts_it(tmp_path):
    planes = bakes.constant()
    row, col = 1, 5                             # near the top, right of the centre
    planes[("lobe1", "color0")][row, col] = (1.0, 1.0, 1.0)
    marked, u, v = _baked_sphere(bakes.write_folder(tmp_path / "m", planes))
    plain, _, _ = _baked_sphere(bakes.write_folder(tmp_path / "p", bakes.constant()))
    mask = pictures.sphere_frames(SIZE)[0]
    diff = np.abs(marked - plain)[mask].sum(axis=-1)
    k = int(np.argmax(diff))
    # MaterialX: u = (c + 0.5) / W, v = 1 - (r + 0.5) / H at the texel's centre
    assert abs(u[k] - (col + 0.5) / 8) < 1 / 8 and abs(v[k] - (1 - (row + 0.5) / 8)) < 1 / 8
    # on the sphere: the upper half, right of the centre (u grows to the right, v upwards)
    rows, cols = np.nonzero(mask)
    assert rows[k] < SIZE / 2 and cols[k] > SIZE / 2
    # pixels more than two texels away see nothing of it
    far = (np.abs(u - (col + 0.5) / 8) > 2 / 8) | (np.abs(v - (1 - (row + 0.5) / 8)) > 2 / 8)
    assert diff[far].max() == 0.0


def test_the_sphere_uv_mapping():
    n = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                  [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    u, v = pictures.sphere_uv(n)
    np.testing.assert_allclose(u[:5], [0.5, 0.75, 0.25, 0.5, 0.5])
    np.testing.assert_allclose(v, [0.5, 0.5, 0.5, 1.0, 0.0, 0.5])
    assert u[5] in (0.0, 1.0)                   # the seam is at the back


def test_the_picture_is_one_sphere_with_a_caption(tmp_path):
    folder = bakes.write_folder(tmp_path, bakes.step())
    png, img = preview_baked(folder, size=SIZE)
    with Image.open(io.BytesIO(png)) as im:
        assert im.size[0] == SIZE and im.size[1] > SIZE            # one sphere over a caption
    assert img.network is None and img.stats.pixels == int(img.mask.sum())
    assert preview_baked(folder, size=SIZE)[0] == png          # deterministic


@pytest.fixture(scope="module")
def tiny_bake(tmp_path_factory) -> Path:
    """A real bake: a coat's roughness from a left/right step map, 8 x 8 texels, in process."""
    root = tmp_path_factory.mktemp("bake")
    x = np.zeros((8, 8))
    x[:, 4:] = 1.0
    (root / "step.exr").write_bytes(exr_bytes({"R": x}, tile=8))
    stack = {"name": "tiny", "layers": [
        {"type": "dielectric", "ior": 1.5,
         "alpha": {"texture": "step.exr", "scale": 0.25, "offset": 0.05}},
        {"type": "conductor", "ior": [0.18, 0.54, 1.36], "k": [3.42, 2.23, 1.86],
         "alpha": 0.2}]}
    (root / "step.json").write_text(json.dumps(stack))
    out = root / "OUT"
    assert main(["bake", str(root / "step.json"), "-o", str(out), "--workers", "1",
                 "--tolerance", "0.5", "--quiet"]) == 0
    return out


@pytest.mark.slow
def test_layertm_preview_of_a_bake(tiny_bake, tmp_path, capsys):
    png = tmp_path / "p.png"
    assert main(["preview", str(tiny_bake), "-o", str(png), "--size", "64", "--quiet"]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert "wrote" in capsys.readouterr().err
    assert main(["preview", str(tiny_bake / "material.mtlx"), "-o", str(png), "--size", "64",
                 "--quiet"]) == 0
    # a directional light in the sky and the sampled reference, end to end
    assert main(["preview", str(tiny_bake), "-o", str(png), "--size", "16", "--env", "sky",
                 "--spp", "4", "--quiet"]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    # the step is visible: the smooth coat's half and the rough coat's half differ
    img, _ = pictures.render_baked(read_baked(tiny_bake), size=64)
    mask, n, _, _ = pictures.sphere_frames(64)
    u, _ = pictures.sphere_uv(n)
    shown = pictures.display_encode(img.model, pictures.EXPOSURE)[mask]
    left, right = shown[u < 0.4], shown[u > 0.6]
    assert np.abs(left.std(axis=0) - right.std(axis=0)).max() > 0.01


@pytest.mark.slow
@pytest.mark.parametrize("case", ["not_a_bake", "missing_map", "model"])
def test_bad_input_is_one_line_exit_2_and_no_png(case, tiny_bake, tmp_path, capsys):
    target, extra = tiny_bake, []
    expected = {
        "not_a_bake": "is a directory, but not a baked material folder (no material.mtlx in it)",
        "missing_map": "image 'lobe0_roughness_image': maps/lobe0.roughness.exr: no such file",
        "model": "--model: does not apply to a baked material",
    }[case]
    if case == "not_a_bake":
        target = tmp_path / "empty"
        target.mkdir()
    elif case == "missing_map":
        target = tmp_path / "copy"
        shutil.copytree(tiny_bake, target)
        (target / "maps" / "lobe0.roughness.exr").unlink()
    else:
        extra = ["--model", "belcour"]
    png = tmp_path / "p.png"
    assert main(["preview", str(target), "-o", str(png), "--size", "16", *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert expected in err[0], err[0]
    assert not png.exists()


def test_a_layout_not_evaluated_per_pixel_and_a_tiny_size_are_one_line(tmp_path, capsys):
    lobe = GSLobe((0.5, 0.4, 0.3), (0.1, 0.1, 0.1), 5.0, 0.3)
    nested = Network(Layer(DielectricBsdf(1.5, 0.1), Layer(DielectricBsdf(1.4, 0.2), lobe)))
    folder = bakes.write_folder(tmp_path / "nested", {("lobe2", "color0"): np.ones((4, 4, 3))},
                                nested)
    png = tmp_path / "p.png"
    layout = f"{folder}: network: only generalized_schlick_bsdf and oren_nayar"
    for args, expected in (([str(folder)], layout),
                           ([str(folder), "--size", "4"], "--size: at least 8, got 4")):
        assert main(["preview", *args, "-o", str(png)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expected in err[0], err
        assert not png.exists()
