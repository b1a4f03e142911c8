"""The view scale (usd_export.view): its curve, its fit, its written form and its effect."""

from __future__ import annotations

import numpy as np
import pytest

from usd_export import network as nw
from usd_export.network import DielectricBsdf, GSLobe, Layer, Network, Scale
from usd_export.view import G_MAX, VIEW_KNOTS, ViewScale, fit_view_scale

BREAKS = np.concatenate([[0.0], VIEW_KNOTS, [1.0]])
#: View cosines every degree and two beyond 89 (every breakpoint, 1 deg apart near grazing and
#: the one at 90 deg, sees data)
MU = np.cos(np.radians(np.r_[np.arange(0.0, 90.0, 1.0), 89.5, 89.9]))


def test_the_curve_is_piecewise_linear_through_its_values():
    rng = np.random.default_rng(3)
    values = rng.uniform(0.0, 2.0, (BREAKS.size, 3))
    v = ViewScale.from_values(VIEW_KNOTS, values)
    np.testing.assert_allclose(v.values(), values, atol=1e-12)
    mu = rng.uniform(0.0, 1.0, 200)
    want = np.stack([np.interp(mu, BREAKS, values[:, c]) for c in range(3)], axis=-1)
    np.testing.assert_allclose(v.at(mu), want, atol=1e-12)
    # as written: one product clamps g to [0, 1]
    low = ViewScale.from_values(VIEW_KNOTS, values, above_one=False)
    np.testing.assert_allclose(low.at(mu), np.clip(want, 0.0, 1.0), atol=1e-12)
    # the throughputs of the written products: t (one multiply), max(2 t - 1, 0) (an add of two)
    t = np.array([0.2, 0.6, 1.0])
    np.testing.assert_array_equal(low.throughput(t), t)
    np.testing.assert_allclose(v.throughput(t), [0.0, 0.2, 1.0])


def test_the_fit_recovers_a_curve_and_keeps_its_bounds():
    rng = np.random.default_rng(5)
    true = rng.uniform(0.5, 1.8, (BREAKS.size, 3))
    g = ViewScale.from_values(VIEW_KNOTS, true)
    exported = rng.uniform(0.2, 0.5, (MU.size, 3))
    model = exported * g.at(MU)
    np.testing.assert_allclose(fit_view_scale(MU, exported, model).values(), true, atol=1e-6)
    # a model far brighter than the network: every value at its bound
    high = fit_view_scale(MU, exported, 10.0 * exported).values()
    np.testing.assert_allclose(high, G_MAX, atol=1e-9)
    low = fit_view_scale(MU, exported, 10.0 * exported, above_one=False)
    np.testing.assert_allclose(low.values(), 1.0, atol=1e-9)
    # a black channel keeps g = 1; one channel gives a grey curve
    black = exported.copy()
    black[:, 2] = 0.0
    np.testing.assert_allclose(fit_view_scale(MU, black, model).values()[:, 2], 1.0)
    grey = fit_view_scale(MU, exported[:, :1], model[:, :1]).values()
    np.testing.assert_array_equal(grey[:, 0], grey[:, 1])


@pytest.mark.parametrize(("field", "kwargs"), [
    ("knots", {"knots": (0.5, 0.2), "b": ((0.0,) * 3,) * 2}),
    ("knots", {"knots": (0.0, 0.5), "b": ((0.0,) * 3,) * 2}),
    ("b", {"knots": (0.2, 0.5), "b": ((0.0,) * 3,)}),
    ("c0", {"knots": (0.5,), "b": ((0.0,) * 3,), "c0": (1.0, float("nan"), 1.0)}),
])
def test_a_bad_curve_is_refused_naming_the_field(field, kwargs):
    args = {"c0": (1.0, 1.0, 1.0), "c1": (0.0, 0.0, 0.0)} | kwargs
    with pytest.raises(ValueError, match=f"ViewScale.{field}"):
        ViewScale(**args)


def test_a_scale_multiplies_the_response_and_not_what_reaches_the_base():
    coat = DielectricBsdf(1.5, 0.1)
    base = GSLobe((0.8, 0.5, 0.2), (0.9, 0.9, 0.9), 2.0, 0.3)
    grey = ViewScale.from_values(VIEW_KNOTS, np.full((BREAKS.size, 3), 0.9), above_one=False)
    colour = ViewScale.from_values(VIEW_KNOTS, np.linspace(0.5, 1.5, BREAKS.size)[:, None]
                                   * np.ones(3))
    plain = Network(Layer(coat, base))
    scaled = Network(Layer(Scale(coat, grey), Scale(base, colour)))
    per_plain = nw.leaf_albedos(plain, MU)
    per = nw.leaf_albedos(scaled, MU)
    np.testing.assert_allclose(per[0], 0.9 * per_plain[0], rtol=1e-12)
    np.testing.assert_allclose(per[1], colour.at(MU) * per_plain[1], rtol=1e-12)
    assert scaled.leaves == plain.leaves
    assert nw.unscaled(scaled.topology) == (plain.topology, True)
    assert nw.unscaled(plain.topology) == (plain.topology, False)


def test_the_export_follows_the_model_albedo_with_a_neutral_coat():
    from pathlib import Path

    from service.schema import parse_stack
    from usd_export import fit_stack

    stack = parse_stack((Path(__file__).resolve().parents[2] / "examples"
                         / "lacquered_copper.json").read_bytes())
    on, off = fit_stack(stack), fit_stack(stack, view_scale=False)
    assert off.errors.albedo_max > 0.1 and on.errors.albedo_max < 0.005   # 0.117 -> 0.0029
    coat = on.network.root.top
    assert isinstance(coat, Scale) and not coat.view.above_one
    c = coat.view.values()
    np.testing.assert_array_equal(c[:, 0], c[:, 1])                  # grey: the coat stays white
    # the coat's scale brings its reflection to the model's top lobe (MaterialX's is brighter)
    assert c.min() < 0.95 and c.max() <= 1.0
    # the fit is the same fit again in its own tree
    assert fit_stack(stack, topology=on.topology, groups=on.groups).network == on.network


def test_a_breakpoint_no_angle_sees_takes_its_neighbours_line():
    # the fit angles alone (every 2 deg) see nothing between the knots 88 and 86 deg but the
    # knot at 87 deg: the smoothness term gives it its neighbours' line (here all 1.25)
    even = np.cos(np.radians(np.r_[np.arange(0.0, 89.0, 2.0), 89.0]))
    exported = np.full((even.size, 3), 0.4)
    v = fit_view_scale(even, exported, 1.25 * exported).values()
    np.testing.assert_allclose(v, 1.25, atol=1e-6)


@pytest.mark.parametrize(("coat_alpha", "base_alpha"), [(0.0, 0.0), (0.0, 0.05), (0.1, 0.3)])
def test_a_white_furnace_stays_within_1e3_of_one_from_every_view(coat_alpha, base_alpha):
    # a clear coat and a lossless medium over a near-perfect mirror: the model reflects ~1 at
    # every angle; MaterialX renders the tree alone up to 1.043 at 89.9 deg (its compensation),
    # and the view scales keep the export <= 1 (measured 1.00013 at most, between fit angles)
    import tm_core
    from tm_core import bsdf
    from usd_export import fit_stack

    stack = tm_core.Stack((tm_core.Dielectric(1.5, coat_alpha),
                           tm_core.Medium(1.0, 0.5, 0.0, 0.3),
                           tm_core.Conductor((0.01,) * 3, (50.0,) * 3, base_alpha)))
    mu = np.cos(np.radians(np.linspace(0.0, 89.9, 300)))
    scaled = nw.albedo(fit_stack(stack, brdf_errors=False).network, mu)
    tree = nw.albedo(fit_stack(stack, brdf_errors=False, view_scale=False).network, mu)
    model = np.asarray(bsdf.albedo(tm_core.lobes(stack, mu)))
    assert model.max() <= 1.0 + 1e-6
    assert scaled.max() <= 1.0 + 1e-3
    assert scaled.max() < tree.max() or tree.max() <= 1.0
    assert np.abs(scaled - model)[mu >= np.cos(np.radians(89.0))].max() <= 0.01
