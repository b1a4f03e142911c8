"""A baked material read back (usd_export.bake.read) and evaluated per point
(usd_export.bake.pointwise): the image node's look-up conventions, the network and its mapped
inputs as written, per-point albedos against each point's own network, and the errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.usd_export import bakes
from usd_export import network as nw
from usd_export.bake import exr_bytes
from usd_export.bake.pointwise import GSLobePoints, leaf_albedos, points_of
from usd_export.bake.read import BakedError, MapLookup, read_baked, sample_map
from usd_export.material import MaterialSpec, TextureRef
from usd_export.materialx import to_mtlx_bytes

MU_NODES = np.linspace(0.02, 1.0, 25)


def _lookup(texels: np.ndarray, mode: str = "clamp", closest: bool = False) -> MapLookup:
    return MapLookup(Path("x.exr"), texels[..., None], mode, mode, closest,
                     np.array([-1.0]))


def test_texel_centres_follow_materialx_uv_lower_left_origin():
    # MaterialX: uv (0, 0) is the image's lower-left corner; the file's row 0 is its top.
    h, w = 4, 8
    marker = np.zeros((h, w))
    marker[0, 1] = 1.0                         # top row, second column
    lk = _lookup(marker)
    u, v = (1 + 0.5) / w, 1.0 - (0 + 0.5) / h
    assert sample_map(lk, np.array([u]), np.array([v]))[0, 0] == 1.0
    # the same texel seen from the bottom-left convention's other rows: nothing
    assert sample_map(lk, np.array([u]), np.array([1.0 - v]))[0, 0] == 0.0
    # bilinear: half-way to the next texel centre is half the marker
    got = sample_map(lk, np.array([u + 0.5 / w, u]), np.array([v, v - 0.5 / h]))[:, 0]
    np.testing.assert_allclose(got, [0.5, 0.5])


def test_address_modes_and_closest_filter():
    ramp = np.tile(np.arange(4.0), (2, 1))     # columns 0..3
    u = np.array([-0.1, 1.1, 0.3])
    v = np.full(3, 0.5)
    np.testing.assert_allclose(sample_map(_lookup(ramp, "clamp", True), u, v)[:, 0], [0, 3, 1])
    np.testing.assert_allclose(sample_map(_lookup(ramp, "periodic", True), u, v)[:, 0],
                               [3, 0, 1])
    np.testing.assert_allclose(sample_map(_lookup(ramp, "mirror", True), u, v)[:, 0], [0, 3, 1])
    np.testing.assert_allclose(sample_map(_lookup(ramp, "constant", True), u, v)[:, 0],
                               [-1, -1, 1])
    # linear with clamp: the edge texel extends past the last centre
    np.testing.assert_allclose(sample_map(_lookup(ramp), np.array([0.01, 0.99]),
                                          v[:2])[:, 0], [0.0, 3.0])


def test_a_constant_folder_reads_back_as_its_network(tmp_path):
    folder = bakes.write_folder(tmp_path, bakes.constant())
    mat = read_baked(folder)
    assert mat.network.topology == bakes.COATED.topology
    assert {(m.node, m.input) for m in mat.inputs} == {(n, i) for n, i, _, _ in bakes.MAPPED}
    assert mat.map_size == (8, 8)
    assert read_baked(folder / "material.mtlx").network.topology == mat.network.topology
    rng = np.random.default_rng(3)
    u, v = rng.random(50), rng.random(50)
    pts = mat.points(u, v)
    for node, _, leaf, field in bakes.MAPPED:
        got = np.asarray(getattr(pts[leaf], field))
        want = bakes.value(bakes.COATED, leaf, field)
        np.testing.assert_allclose(got, np.broadcast_to(want, got.shape), rtol=1e-6,
                                   err_msg=f"{node}.{field}")
    # the constants not mapped are the document's
    assert isinstance(pts[2], GSLobePoints)
    np.testing.assert_array_equal(pts[2].exponent, 3.0)


def test_per_point_albedos_of_a_constant_network_are_the_networks():
    net = bakes.COATED
    mu = np.linspace(0.05, 1.0, 40)
    pts = [points_of(leaf, mu.size) for leaf in net.leaves]
    got = leaf_albedos(net, pts, mu, MU_NODES)
    table = np.moveaxis(nw.leaf_albedos(net, MU_NODES), 0, 1)                 # (M, K, C)
    table = np.broadcast_to(table, table.shape[:2] + (3,))
    pos = np.interp(mu, MU_NODES, np.arange(MU_NODES.size))
    i = np.minimum(pos.astype(int), MU_NODES.size - 2)
    t = (pos - i)[:, None, None]
    want = (1 - t) * table[i] + t * table[i + 1]
    np.testing.assert_allclose(got.albedo, want, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(got.alpha[0], [lf.alpha for lf in net.leaves])


def _own_network_albedos(pts, k: int, mu: float) -> np.ndarray:
    """Leaf albedos (K, 3) of point k's own network (scalar leaves), interpolated in mu as the
    per-point evaluation does."""
    coat = nw.DielectricBsdf(float(pts[0].ior[k]), float(pts[0].alpha[k]),
                             float(pts[0].weight[k]))
    lobes = tuple(nw.GSLobe(tuple(p.color0[k]), tuple(p.color90[k]), float(p.exponent[k]),
                            float(p.alpha[k]), p.retro, float(p.weight[k])) for p in pts[1:])
    net = nw.Network(nw.Layer(coat, nw.Add(lobes)))
    pos = float(np.interp(mu, MU_NODES, np.arange(MU_NODES.size)))
    i = min(int(pos), MU_NODES.size - 2)
    la = nw.leaf_albedos(net, MU_NODES[i:i + 2])
    la = np.broadcast_to(la, la.shape[:2] + (3,))
    return (1 - (pos - i)) * la[:, 0] + (pos - i) * la[:, 1]


def test_per_point_albedos_match_each_points_own_network():
    # Roughnesses, an exponent and the coat's roughness and weight vary (interpolated in the
    # table); colours and weights per point (exact).
    rng = np.random.default_rng(7)
    n = 400
    coat = nw.DielectricBsdf(1.5, 0.1)
    lobe = nw.GSLobe((0.5, 0.5, 0.5), (0.1, 0.1, 0.1), 5.0, 0.3)
    pts = (
        points_of(coat, n, {"alpha": rng.uniform(0.05, 0.3, n),
                            "weight": rng.uniform(0.5, 1.0, n)}),
        points_of(lobe, n, {"alpha": rng.uniform(0.1, 0.4, n), "color0": rng.random((n, 3)),
                            "color90": rng.random((n, 3)), "weight": rng.random(n)}),
        points_of(lobe, n, {"alpha": rng.uniform(0.4, 1.0, n),
                            "exponent": rng.uniform(2.0, 6.0, n)}),
    )
    net = nw.Network(nw.Layer(coat, nw.Add((lobe, lobe))))
    mu = rng.uniform(0.05, 1.0, n)
    got = leaf_albedos(net, pts, mu, MU_NODES)
    worst = 0.0
    for k in range(0, n, 20):
        want = _own_network_albedos(pts, k, float(mu[k]))
        worst = max(worst, float(np.abs(got.albedo[k] - want).max()))
    assert worst < 1e-3, worst        # 9 nodes per axis over these ranges; 1e-15 if constant


def test_a_varying_coat_index_is_tabulated_too():
    n = 60
    rng = np.random.default_rng(8)
    coat = nw.DielectricBsdf(1.5, 0.1)
    lobe = nw.GSLobe((0.5, 0.4, 0.3), (0.1, 0.1, 0.1), 5.0, 0.3)
    pts = (points_of(coat, n, {"ior": rng.uniform(1.3, 1.8, n)}), points_of(lobe, n))
    net = nw.Network(nw.Layer(coat, lobe))
    mu = rng.uniform(0.05, 1.0, n)
    got = leaf_albedos(net, pts, mu, MU_NODES)
    for k in range(0, n, 10):
        c = nw.DielectricBsdf(float(pts[0].ior[k]), 0.1)
        one = nw.Network(nw.Layer(c, lobe))
        pos = float(np.interp(mu[k], MU_NODES, np.arange(MU_NODES.size)))
        i = min(int(pos), MU_NODES.size - 2)
        la = nw.leaf_albedos(one, MU_NODES[i:i + 2])
        want = (1 - (pos - i)) * la[:, 0] + (pos - i) * la[:, 1]
        np.testing.assert_allclose(got.albedo[k], np.broadcast_to(want, (2, 3)), atol=5e-4)


def test_unsupported_layouts_are_refused():
    lobe = nw.GSLobe((0.5,), (0.1,), 5.0, 0.3)
    nested = nw.Network(nw.Layer(nw.DielectricBsdf(1.5, 0.1),
                                 nw.Layer(nw.DielectricBsdf(1.4, 0.2), lobe)))
    pts = [points_of(lf, 3) for lf in nested.leaves]
    with pytest.raises(ValueError, match="evaluated per point"):
        leaf_albedos(nested, pts, np.ones(3), MU_NODES)
    flat = nw.Network(lobe)
    with pytest.raises(ValueError, match="points: need one LeafPoints"):
        leaf_albedos(flat, [points_of(nw.DielectricBsdf(1.5, 0.1), 3)], np.ones(3), MU_NODES)


def test_what_is_not_a_baked_material_is_named(tmp_path):
    with pytest.raises(BakedError, match="not a baked material folder"):
        read_baked(tmp_path)
    with pytest.raises(BakedError, match=r"not a bake folder or a \.mtlx"):
        read_baked(tmp_path / "stack.json")
    folder = bakes.write_folder(tmp_path / "b", bakes.constant())
    (folder / "maps" / "lobe1.color0.exr").unlink()
    with pytest.raises(BakedError, match=r"image 'lobe1_color0_image': "
                                         r"maps/lobe1\.color0\.exr: no such file"):
        read_baked(folder)
    # a colour map with one channel only
    (folder / "maps" / "lobe1.color0.exr").write_bytes(exr_bytes({"Y": np.ones((8, 8))},
                                                                 tile=8))
    with pytest.raises(BakedError, match="has channels Y; the image reads R, G, B"):
        read_baked(folder)
    (folder / "material.mtlx").write_text("<materialx version='1.38'><nodegraph")
    with pytest.raises(BakedError, match="not a readable MaterialX document"):
        read_baked(folder)


def test_extract_and_convert_chains_read_the_named_channel(tmp_path):
    # one RGB map drives a float input through extract (G) and the coat's vector2 roughness
    # through extract + convert (B), as usd_export.materialx writes one channel of several
    (tmp_path / "maps").mkdir()
    r, g, b = np.full((4, 4), 0.9), np.full((4, 4), 0.6), np.full((4, 4), 0.2)
    (tmp_path / "maps" / "rgb.exr").write_bytes(exr_bytes({"R": r, "G": g, "B": b}, tile=4))
    textures = {("lobe1", "weight"): TextureRef("maps/rgb.exr", "G"),
                ("lobe0", "roughness"): TextureRef("maps/rgb.exr", "B")}
    spec = MaterialSpec("chains", bakes.COATED, {}, None, textures)
    (tmp_path / "material.mtlx").write_bytes(to_mtlx_bytes([spec]))
    text = (tmp_path / "material.mtlx").read_text()
    assert "<extract" in text and "<convert" in text
    pts = read_baked(tmp_path).points(np.array([0.3]), np.array([0.6]))
    assert pts[1].weight[0] == pytest.approx(0.6) and pts[0].alpha[0] == pytest.approx(0.2)


def test_an_exported_mtlx_previews_and_an_openpbr_one_is_named(tmp_path):
    spec = MaterialSpec("plain", bakes.COATED, {}, None, {})
    (tmp_path / "plain.mtlx").write_bytes(to_mtlx_bytes([spec]))
    mat = read_baked(tmp_path / "plain.mtlx")
    assert mat.inputs == () and mat.map_size is None
    assert mat.network.topology == bakes.COATED.topology
    for got, want in zip(mat.network.leaves, bakes.COATED.leaves, strict=True):
        back_of = {n: v for n, _, v in got.inputs()}
        for name, mtype, value in want.inputs():        # MaterialX holds float32 values
            if mtype == "string":
                assert back_of[name] == value
                continue
            back = back_of[name]
            np.testing.assert_allclose(np.asarray(back, dtype=float),
                                       np.asarray(value, dtype=float), rtol=1e-7, err_msg=name)
    doc = (tmp_path / "plain.mtlx").read_text().replace('category="surface"', "")
    (tmp_path / "other.mtlx").write_text(doc.replace("<surface ", "<standard_surface ")
                                         .replace("</surface>", "</standard_surface>"))
    with pytest.raises(BakedError, match="its surfaceshader is 'standard_surface', not "
                                         "'surface'"):
        read_baked(tmp_path / "other.mtlx")


def test_negative_colours_are_clamped_as_materialx_does():
    lobe = nw.GSLobe((0.5, 0.0, 0.2), (0.1, 0.0, 0.1), 5.0, 0.3)
    mu = np.array([0.5, 0.9])
    neg = points_of(lobe, 2, {"color0": np.array([[0.5, -0.3, 0.2]] * 2)})
    got = leaf_albedos(nw.Network(lobe), [neg], mu, MU_NODES).albedo
    want = leaf_albedos(nw.Network(lobe), [points_of(lobe, 2)], mu, MU_NODES).albedo
    np.testing.assert_array_equal(got, want)


def test_an_image_input_away_from_its_default_is_refused(tmp_path):
    folder = bakes.write_folder(tmp_path, bakes.constant())
    doc = (folder / "material.mtlx").read_text()
    tag = '<input name="vaddressmode" type="string" value="clamp" />'
    assert tag in doc
    (folder / "material.mtlx").write_text(doc.replace(
        tag, tag + '<input name="frameoffset" type="integer" value="3" />', 1))
    with pytest.raises(BakedError, match="input 'frameoffset' = '3' is not read by the preview"):
        read_baked(folder)
