"""MaterialX's environment lighting of the exported networks (usd_export.environment) and the
fit that makes it agree with the direct lights (fit_targets(environment=True)). The NumPy model
is checked against MaterialX's compiled GLSL in test_glsl.py."""

from __future__ import annotations

import numpy as np
import pytest

from usd_export import network as nw
from usd_export.environment import environment_albedo
from usd_export.fit import environment_moments
from usd_export.network import DielectricBsdf, GSLobe, Layer, Network

MU = np.cos(np.radians(np.arange(0.0, 86.0, 5.0)))


def test_a_lobes_environment_albedo_is_its_moment_model():
    rng = np.random.default_rng(11)
    for _ in range(6):
        c0, c90 = rng.uniform(0.0, 1.0, 3), rng.uniform(0.0, 1.0, 3)
        p, alpha, w = rng.uniform(1.0, 10.0), rng.uniform(0.05, 1.0), rng.uniform(0.3, 1.0)
        lobe = GSLobe(tuple(c0), tuple(c90), p, alpha, False, w)
        x, q, _ = nw.vndf_quadrature(MU, alpha)
        mom = nw.schlick_moments(x, q, p)[None]                              # (1, M, 5)
        k = ((1.0 - nw.ess_analytic(MU, alpha)) / nw.ess_analytic(MU, alpha))[None]
        direct = w * nw.energy_from_moments(mom, k, c0[None, None], c90[None, None])[0]
        env = w * nw.energy_from_moments(environment_moments(mom, MU, np.array([p])), k,
                                          c0[None, None], c90[None, None])[0]
        np.testing.assert_allclose(direct, nw.albedo(Network(lobe), MU), atol=1e-12)
        np.testing.assert_allclose(env, environment_albedo(Network(lobe), MU), atol=1e-12)


def test_a_flat_lobe_looks_the_same_under_both_and_a_curved_one_does_not():
    flat = Network(GSLobe((0.6, 0.5, 0.4), (0.6, 0.5, 0.4), 5.0, 0.8, False, 0.7))
    np.testing.assert_allclose(environment_albedo(flat, MU), nw.albedo(flat, MU), atol=1e-12)
    curved = Network(GSLobe((0.1, 0.1, 0.1), (1.0, 1.0, 1.0), 1.0, 0.8, False, 0.7))
    assert np.abs(environment_albedo(curved, MU) - nw.albedo(curved, MU)).max() > 0.02
    # a layer takes its coat's throughput at N.V under the environment
    coated = Network(Layer(DielectricBsdf(1.5, 0.3), flat.root))
    gap = np.abs(environment_albedo(coated, MU) - nw.albedo(coated, MU)).max()
    assert 1e-4 < gap < 0.05


def test_the_default_export_agrees_under_both_paths_where_the_tree_did_not():
    # a rough uncoated absorbing medium over rough gold (fig1-like): measured gap with the
    # colours fitted for both paths 3e-4, the tree alone 0.035
    import tm_core
    from tm_core.presets import preset
    from usd_export import fit_stack

    stack = tm_core.Stack((tm_core.Medium(1.0, 0.755, (0.0, 0.1, 0.3), 0.0),
                           tm_core.Conductor(*preset("gold"), 0.2)))
    fit, tree = fit_stack(stack), fit_stack(stack, view_scale=False)
    gap = np.abs(environment_albedo(fit.network, MU) - nw.albedo(fit.network, MU)).max()
    tree_gap = np.abs(environment_albedo(tree.network, MU) - nw.albedo(tree.network, MU)).max()
    assert gap <= 0.005 < tree_gap
    assert fit.errors.albedo_max <= 0.005


@pytest.mark.parametrize("alpha", [0.0, 0.1, 0.7])
def test_a_bare_conductor_is_one_lobe_with_its_scale_and_the_tree_a_pair(alpha):
    import tm_core
    from tm_core.presets import preset
    from usd_export import fit_stack

    stack = tm_core.Stack((tm_core.Conductor(*preset("copper"), alpha),))
    fit, tree = fit_stack(stack), fit_stack(stack, view_scale=False)
    assert len(fit.network.leaves) == 1 and len(tree.network.leaves) == 2
    assert fit.errors.albedo_max <= 0.005
    gap = np.abs(environment_albedo(fit.network, MU) - nw.albedo(fit.network, MU)).max()
    assert gap <= 1e-3


def test_the_report_says_how_far_the_environment_lighting_is():
    import json

    import tm_core
    import usd_export

    stack = tm_core.Stack((tm_core.Dielectric(1.5, 0.1),
                           tm_core.Medium(0.5, 0.5, (0.05, 0.1, 0.3), 0.3),
                           tm_core.Conductor((0.18, 0.42, 1.37), (3.42, 2.35, 1.77), 0.2)))
    from usd_export.pipeline import ENV_THETA_DEG

    fit = usd_export.fit_stack(stack)
    mu = np.cos(np.radians(ENV_THETA_DEG))
    gap = np.abs(environment_albedo(fit.network, mu) - nw.albedo(fit.network, mu)).max()
    assert fit.errors.environment_gap == pytest.approx(gap, rel=1e-3, abs=1e-6)
    assert 0.0 < fit.errors.environment_gap < 0.02
    report = usd_export.convert([stack], "mtlx").materials[0].to_dict()
    assert report["fit"]["environmentAlbedoGap"] == fit.errors.environment_gap
    json.dumps(report, allow_nan=False)
    # not measured: not written (no NaN in the files' JSON)
    quick = usd_export.fit_stack(stack, brdf_errors=False)
    assert np.isnan(quick.errors.environment_gap)
    assert "environmentAlbedoGap" not in quick.errors.to_dict()
