"""usd_export.bake: images, interpolation, and a small bake checked against the exports.

A 16 x 16 bake of dusty gold with two varying parameters (the dust's thickness and its blue
absorption) is made once per module, in this process; the tests read what it wrote.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest

import tm_core
import usd_export
from usd_export import network
from usd_export.bake import ImageError, Parameter, ParameterMap, bake, exr_bytes, read_channels
from usd_export.bake import solve as grid_solve
from usd_export.material import node_inputs

DUSTY_GOLD = tm_core.Stack(
    layers=(tm_core.Dielectric(ior=1.5, alpha=0.1),
            tm_core.Medium(thickness=1.0, sigma_s=(0.755,) * 3, sigma_a=(0.0, 0.1, 0.3), g=0.9),
            tm_core.Conductor(ior=(0.18, 0.54, 1.36), k=(3.42, 2.23, 1.86), alpha=0.05)),
    name="dusty_gold")
N = 16
THICKNESS = (0.3, 1.5)
ABSORPTION = (0.1, 0.5)


def _maps() -> list[ParameterMap]:
    y, x = np.mgrid[0:N, 0:N] / (N - 1)          # corners of the ranges at the image corners
    thickness = THICKNESS[0] + (THICKNESS[1] - THICKNESS[0]) * x
    absorption = ABSORPTION[0] + (ABSORPTION[1] - ABSORPTION[0]) * y**2
    return [ParameterMap(Parameter.from_path("layers[1].thickness"), thickness),
            ParameterMap(Parameter.from_path("layers[1].sigma_a[2]"), absorption)]


@pytest.fixture(scope="module")
def baked(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("bake") / "out"
    result = bake(DUSTY_GOLD, _maps(), out, tile=16, workers=1, max_fits=45)
    return out, result


def _digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and ".bake" not in p.parts}


# --------------------------------------------------------------------------- images


@pytest.mark.parametrize("half", [False, True])
def test_exr_maps_read_back_to_the_values_written(tmp_path, half):
    rng = np.random.default_rng(0)
    planes = {"R": rng.random((20, 36)), "G": rng.random((20, 36)) * 3.0}
    path = tmp_path / "m.exr"
    path.write_bytes(exr_bytes(planes, tile=16, half=half))
    back = read_channels(path)
    dtype = np.float16 if half else np.float32
    for name, plane in planes.items():
        np.testing.assert_array_equal(back[name], plane.astype(dtype).astype(np.float64))
    assert exr_bytes(planes, tile=16, half=half) == path.read_bytes()   # deterministic


def test_png_texels_are_scaled_to_unit_range_and_16_bit_colour_is_refused(tmp_path):
    from PIL import Image

    Image.fromarray(np.array([[0, 65535]], dtype=np.uint16)).save(tmp_path / "g16.png")
    Image.fromarray(np.array([[[0, 51, 255]]], dtype=np.uint8)).save(tmp_path / "rgb.png")
    assert read_channels(tmp_path / "g16.png")["Y"].tolist() == [[0.0, 1.0]]
    rgb = read_channels(tmp_path / "rgb.png")
    assert (rgb["R"][0, 0], rgb["G"][0, 0], rgb["B"][0, 0]) == (0.0, 0.2, 1.0)
    (tmp_path / "bad.exr").write_bytes(b"not an exr")
    with pytest.raises(ImageError, match="unreadable OpenEXR"):
        read_channels(tmp_path / "bad.exr")
    with pytest.raises(ImageError, match="no such file"):
        read_channels(tmp_path / "missing.png")
    with pytest.raises(ImageError, match="unsupported image type"):
        read_channels(tmp_path / "x.tif")


# --------------------------------------------------------------------------- interpolation


def test_an_interval_is_a_jump_after_two_splits_that_kept_its_error():
    history: grid_solve.History = {}
    assert grid_solve._stalled(history, (0, 0.0, 1.0), 0.01) == 0        # never split
    m = grid_solve._split(history, 0, 0.0, 1.0, 0.01, 0)
    assert m == 0.5 and history[(0, 0.0, 0.5)] == history[(0, 0.5, 1.0)] == (0.01, 0)
    assert grid_solve._stalled(history, (0, 0.0, 0.5), 0.004) == 0        # a curve: reduced
    assert grid_solve._stalled(history, (0, 0.0, 0.5), 0.009) == 1        # once: not yet
    grid_solve._split(history, 0, 0.0, 0.5, 0.009, 1)
    assert grid_solve._stalled(history, (0, 0.0, 0.25), 0.0085) is None   # twice: a jump
    assert grid_solve._stalled(history, (0, 0.25, 0.5), 0.005) == 0


def _kinked_fits(kink: float):
    """A run_all whose 'fits' are a one-lobe network with color0 R = 0.2 + max(0, x - kink)
    at parameter point (x, y) (y changes nothing): a kink in x, the grid's y axis flat."""
    lobe = network.GSLobe(color0=(0.2, 0.3, 0.4), color90=(1.0, 1.0, 1.0), exponent=5.0,
                          alpha=0.3)
    template = network.Network(lobe)

    def fit(job: grid_solve.FitJob) -> grid_solve.FitResult:
        x = job.point[0]
        net = network.Network(network.GSLobe(color0=(0.2 + max(0.0, x - kink), 0.3, 0.4),
                                             color90=(1.0, 1.0, 1.0), exponent=5.0, alpha=0.3))
        return grid_solve.FitResult(net, template.topology, grid_solve.leaf_vector(net),
                                    np.zeros(7), {})

    return lambda fn, items: [fit(job) for job in items]


def test_the_refinement_puts_nodes_at_a_kink_and_none_on_a_flat_axis():
    params = (Parameter.from_path("layers[1].thickness"), Parameter.from_path("layers[1].g"))
    run_all = _kinked_fits(0.37)
    grid = grid_solve.solve(DUSTY_GOLD, params, [0.0, 0.0], [1.0, 1.0], run_all=run_all,
                            max_fits=60)
    x, y = grid.axes
    assert y.tolist() == [0.0, 0.5, 1.0]                  # nothing varies along y: no splits
    gaps = np.diff(x)
    finest = np.flatnonzero(gaps == gaps.min())
    assert np.all(np.abs(x[finest] - 0.37) < 0.07)        # the finest intervals at the kink
    assert gaps[0] >= 0.25                                # flat to the left: left sparse
    # and it interpolates better than even nodes as many, along a line through the kink
    even = np.linspace(0.0, 1.0, x.size)
    nodes = run_all(None, [grid_solve.FitJob(DUSTY_GOLD, params, (float(v), 0.0), None)
                           for v in even])
    fine_axes, fine = grid_solve.upsample((even,), np.stack([r.leaves for r in nodes]))
    line = np.linspace(0.2, 0.6, 41)
    truth = run_all(None, [grid_solve.FitJob(DUSTY_GOLD, params, (float(v), 0.25), None)
                           for v in line])

    def worst(vectors: np.ndarray) -> float:
        return max(float(np.abs(grid_solve.albedo_check(grid_solve.with_leaf_vector(
            grid.template, v)) - grid_solve.albedo_check(t.network)).max())
            for v, t in zip(vectors, truth, strict=True))

    uneven = np.stack([grid_solve.leaf_vector(grid.network_at((float(v), 0.25))) for v in line])
    assert worst(uneven) < 0.5 * worst(grid_solve.interpolate(fine_axes, fine, line[None]).T)


def test_the_interpolant_is_exact_for_multilinear_data_and_never_overshoots():
    axes = (np.array([0.0, 0.1, 0.15, 0.5, 1.0]), np.linspace(-1.0, 2.0, 3))  # uneven too
    a, b = np.meshgrid(*axes, indexing="ij")
    bilinear = np.stack([1.0 + 2.0 * a - b + 0.5 * a * b, a * 0 + 3.0], -1)
    fine_axes, fine = grid_solve.upsample(axes, bilinear)
    assert set(axes[0]) <= set(fine_axes[0]) and np.all(np.diff(fine_axes[0]) > 0)
    pts = np.random.default_rng(1).uniform([0.0, -1.0], [1.0, 2.0], (50, 2)).T
    got = grid_solve.interpolate(fine_axes, fine, pts)
    want = 1.0 + 2.0 * pts[0] - pts[1] + 0.5 * pts[0] * pts[1]
    np.testing.assert_allclose(got[0], want, atol=1e-12)
    np.testing.assert_allclose(got[1], 3.0, atol=1e-12)
    # a step (a lobe weight leaving 0): the interpolant stays within the nodes' values
    step = np.array([0.0, 0.0, 0.0, 1.0, 1.0])[:, None]
    _, f = grid_solve.upsample((np.linspace(0, 1, 5),), step)
    assert f.min() >= 0.0 and f.max() <= 1.0
    np.testing.assert_array_equal(f[:: (f.shape[0] - 1) // 4, 0], step[:, 0])


def test_a_lobe_that_trades_weight_for_colour_interpolates_its_energy():
    # two fits of one lobe, (weight 0.6, colour 1) and (weight 1, colour 0.6): the same energy.
    # Weight and colour interpolated apart give 0.8 x 0.8 = 0.64 between them; as products,
    # weight x colour stays 0.6, and the colour stays within the nodes' colours
    lobe = network.GSLobe(color0=(1.0, 0.5, 0.2), color90=(1.0, 1.0, 1.0), exponent=5.0,
                          alpha=0.3, weight=0.6)
    net = network.Network(network.Layer(network.DielectricBsdf(ior=1.5, alpha=0.1), lobe))
    pairs = grid_solve.weighted_colours(net)
    vec = grid_solve.leaf_vector(net)
    weight = pairs[0][1]
    assert sorted(c for c, _ in pairs) == list(range(weight - 8, weight - 2))  # 6 colours
    other = vec.copy()
    other[weight], other[weight - 8] = 1.0, 0.6        # color0's R: weight 1, colour 0.6
    axes = (np.array([0.0, 1.0]),)
    values = np.stack([vec, other])
    for p, energy in (((), 0.64), (pairs, 0.6)):
        fine_axes, fine = grid_solve.upsample(axes, values, p)
        mid = grid_solve.interpolate(fine_axes, fine, np.array([[0.5]]), p)[:, 0]
        assert mid[weight] * mid[weight - 8] == pytest.approx(energy, abs=1e-12)
        assert 0.6 <= mid[weight - 8] <= 1.0
    # between a node without the lobe (weight 0) and one with it, the colour is that node's
    zero = vec.copy()
    zero[weight] = 0.0
    fine_axes, fine = grid_solve.upsample(axes, np.stack([zero, other]), pairs)
    mid = grid_solve.interpolate(fine_axes, fine, np.array([[0.3]]), pairs)[:, 0]
    assert mid[weight - 8] == pytest.approx(0.6, abs=1e-12)
    assert mid[weight] == pytest.approx(0.3, abs=1e-12)
    # on cubic (PCHIP) axes too, every colour between the nodes stays within the nodes' range
    rng = np.random.default_rng(3)
    nodes = np.tile(vec, (7, 5, 1))
    nodes[..., weight] = rng.uniform(0.0, 1.0, (7, 5))
    nodes[..., weight - 8:weight - 2] = rng.uniform(0.2, 0.9, (7, 5, 6))
    grid_axes = (np.linspace(0.0, 1.0, 7), np.linspace(0.0, 1.0, 5))
    fine_axes, fine = grid_solve.upsample(grid_axes, nodes, pairs)
    got = grid_solve.interpolate(fine_axes, fine, rng.uniform(0.0, 1.0, (2, 400)), pairs)
    colours = got[weight - 8:weight - 2]
    per_column = nodes[..., weight - 8:weight - 2].reshape(-1, 6)
    assert (colours >= per_column.min(axis=0)[:, None] - 1e-12).all()
    assert (colours <= per_column.max(axis=0)[:, None] + 1e-12).all()


def test_stack_at_sets_one_channel_or_all_and_leaf_vectors_round_trip():
    s = grid_solve.stack_at(DUSTY_GOLD, [Parameter.from_path("layers[1].sigma_a[2]"),
                                         Parameter.from_path("layers[1].sigma_s"),
                                         Parameter.from_path("layers[0].alpha")],
                            [0.7, 0.2, 0.3])
    assert s.layers[1].sigma_a == (0.0, 0.1, 0.7) and s.layers[1].sigma_s == (0.2,) * 3
    assert s.layers[0].alpha == 0.3 and s.layers[2] == DUSTY_GOLD.layers[2]
    net = usd_export.fit_stack(DUSTY_GOLD, view_scale=False).network  # as the bake fits
    vec = grid_solve.leaf_vector(net)
    assert grid_solve.with_leaf_vector(net, vec) == net
    assert net.topology == grid_solve.with_leaf_vector(net, vec * 0.5).topology


# --------------------------------------------------------------------------- the bake


def _texel_point(r: int, c: int) -> tuple[float, float]:
    maps = _maps()
    return (float(maps[0].values[r, c]), float(maps[1].values[r, c]))


def _interpolant(out: Path, result) -> grid_solve.Grid:
    """The grid the bake solved (its state file), with its template re-fitted."""
    from usd_export.bake.run import grid_from_bytes

    centre = tuple(float(np.linspace(a, b, 3)[1]) for a, b in (THICKNESS, ABSORPTION))
    params = tuple(m.parameter for m in _maps())
    ref = grid_solve.fit_point(grid_solve.FitJob(DUSTY_GOLD, params, centre, None))
    return grid_from_bytes((out / ".bake" / "grid.npz").read_bytes(), ref.network, 2)


TEXELS = [(0, 0), (0, N - 1), (N - 1, 0), (N - 1, N - 1), (5, 9), (11, 3), (8, 8)]


def test_the_maps_hold_the_interpolated_node_inputs_of_each_texel(baked):
    out, result = baked
    grid = _interpolant(out, result)
    assert result.size == (N, N) and result.tiles_computed == 1
    planes = {m.path: read_channels(out / m.path) for m in result.maps}
    for r, c in TEXELS:
        net = grid.network_at(_texel_point(r, c))
        inputs = {(n, i): v for n, i, _, v in node_inputs(net)}
        for m in result.maps:
            if m.node == "PreviewSurface":
                continue
            texel = [planes[m.path][ch][r, c] for ch in m.channels]
            want = inputs[(m.node, m.input)]
            want = list(want[:1] if m.type == "vector2" else want) if isinstance(
                want, tuple) else [want]
            np.testing.assert_allclose(texel, want, rtol=2e-7, atol=1e-7)


def _centre_groups() -> tuple[tuple[int, ...], ...]:
    """The model lobes behind each leaf of the bake's topology (its centre's free fit)."""
    centre = tuple(float(np.linspace(a, b, 3)[1]) for a, b in (THICKNESS, ABSORPTION))
    stack = grid_solve.stack_at(DUSTY_GOLD, [m.parameter for m in _maps()], centre)
    return usd_export.fit_stack(stack).groups


def _worst_albedo_difference(out: Path, result, topology: bool,
                             texels: list[tuple[int, int]] = TEXELS) -> float:
    """Max albedo difference (0-85 deg, any channel) of the baked ``texels`` vs their own
    stacks' fits: in the bake's topology, or (``topology`` False) as ``convert`` exports them
    without the view scale (a bake writes none: docs/bake.md)."""
    grid = _interpolant(out, result)
    params = [m.parameter for m in _maps()]
    mu = np.cos(np.radians(grid_solve.CHECK_THETA_DEG))
    worst = 0.0
    for r, c in texels:
        point = _texel_point(r, c)
        stack = grid_solve.stack_at(DUSTY_GOLD, params, point)
        kwargs = ({"topology": grid.template.topology, "groups": _centre_groups()} if topology
                  else {"view_scale": False})
        own = usd_export.fit_stack(stack, **kwargs).network
        diff = np.abs(network.albedo(grid.network_at(point), mu) - network.albedo(own, mu))
        worst = max(worst, float(diff.max()))
    return worst


def test_a_baked_texel_matches_its_own_stack_fitted_in_the_bakes_topology(baked):
    # the interpolation error, on texels at the four corners of the parameter ranges and inside
    # (measured: 0.0008 at most)
    out, result = baked
    assert _worst_albedo_difference(out, result, topology=True) <= 0.0025


def test_the_bakes_measured_interpolation_bound_is_within_its_tolerance(baked):
    # measured 0.0023 (every cell checked); 0.0040 with the finest spacing at range / 32
    _, result = baked
    assert result.interpolation_error <= 0.0025


def test_a_baked_texel_matches_the_export_of_its_own_stack(baked):
    # issue 15's acceptance: convert's own export of each texel's stack (its own topology and
    # merge, chosen freely), on every texel of the bake, the corners of the ranges among them
    # (measured: 0.0016 at most; ~20 s)
    out, result = baked
    every = [(r, c) for r in range(N) for c in range(N)]
    assert _worst_albedo_difference(out, result, topology=False, texels=every) <= 0.005


def test_the_mtlx_validates_and_the_usda_resolves_its_maps_after_moving(baked, tmp_path):
    import MaterialX as mx
    from pxr import Sdf, Usd, UsdShade

    out, result = baked
    moved = tmp_path / "elsewhere" / "copy"
    shutil.copytree(out, moved)
    doc = mx.createDocument()
    mx.readFromXmlFile(doc, str(moved / "material.mtlx"))
    ok, msg = usd_export.materialx.validate(doc)
    assert ok, msg
    files = {i.getValueString() for i in doc.traverseTree()
             if isinstance(i, mx.Input) and i.getType() == "filename"}
    assert files == {m.path for m in result.maps if m.node != "PreviewSurface"}
    stage = Usd.Stage.Open(str(moved / "material.usda"))
    assets = []
    for prim in stage.Traverse():
        sh = UsdShade.Shader(prim)
        if sh and sh.GetIdAttr().Get() == "UsdUVTexture":
            value = sh.GetInput("file").Get()
            assert isinstance(value, Sdf.AssetPath)
            assets.append(Path(value.resolvedPath))
    assert assets and all(p.is_file() and moved in p.parents for p in assets)


def test_a_rerun_reuses_the_tiles_it_can_trust_and_writes_the_same_bytes(baked, tmp_path):
    out, _ = baked
    copy = tmp_path / "again"
    shutil.copytree(out, copy)
    before = _digests(copy)
    again = bake(DUSTY_GOLD, _maps(), copy, tile=16, workers=1, max_fits=45)
    assert (again.tiles_computed, again.tiles_reused) == (0, 1)
    tile = next((copy / ".bake" / "tiles").glob("*.npy"))
    tile.write_bytes(tile.read_bytes()[:-4] + b"\0\0\0\0")     # same size, other content
    third = bake(DUSTY_GOLD, _maps(), copy, tile=16, workers=1, max_fits=45)
    assert (third.tiles_computed, third.tiles_reused) == (1, 0)
    assert _digests(copy) == before


def test_bad_maps_are_refused_before_anything_is_written(tmp_path):
    bad = _maps()
    bad[1] = ParameterMap(bad[1].parameter, bad[1].values[:8])
    with pytest.raises(ValueError, match="maps: need"):
        bake(DUSTY_GOLD, bad, tmp_path / "o1", workers=1)
    nan = _maps()
    nan[0].values[3, 4] = np.nan
    with pytest.raises(ValueError, match=r"layers\[1\].thickness: texel \(row 3, column 4\)"):
        bake(DUSTY_GOLD, nan, tmp_path / "o2", workers=1)
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o2").exists()
