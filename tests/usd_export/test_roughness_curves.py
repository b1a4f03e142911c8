"""Roughness curves of N.V (``GSLobe.alpha_view``, ``usd_export.fit.alpha_curve``): the lobe as
evaluated, which lobes get one, what they do to the fit, and who refuses them."""

from __future__ import annotations

import numpy as np
import pytest

from usd_export import network as nw
from usd_export.fit import ALPHA_KNOTS, FIT_THETA_DEG, LobeTarget, alpha_curve, fit_targets
from usd_export.network import GSLobe, Network
from usd_export.view import ViewScale

CURVE = ViewScale.from_values(ALPHA_KNOTS, np.linspace(0.9, 0.1, len(ALPHA_KNOTS) + 2)[:, None]
                              * np.ones(3), above_one=False)
MU_FIT = np.cos(np.radians(FIT_THETA_DEG))


def _dirs(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    v[:, 2] = np.abs(v[:, 2]) + 0.05
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.mark.parametrize("retro", [False, True])
def test_a_curved_lobe_is_the_constant_lobe_at_the_curves_roughness_for_each_view(retro):
    rng = np.random.default_rng(7)
    wi, wo = _dirs(rng, 400), _dirs(rng, 400)
    curved = GSLobe((0.8, 0.5, 0.2), (0.3, 0.6, 1.0), 2.0, 0.4, retro, 0.7, CURVE)
    got = nw.evaluate(Network(curved), wi, wo)
    alpha = CURVE.at(wi[:, 2])[:, 0]
    for i in range(0, 400, 37):  # point by point, each view its own constant lobe
        lobe = GSLobe(curved.color0, curved.color90, 2.0, float(alpha[i]), retro, 0.7)
        want = nw.evaluate(Network(lobe), wi[i], wo[i])
        np.testing.assert_allclose(got[i], want, rtol=1e-12, atol=1e-15)
    # its albedo likewise, from any view (the quadrature placed at the curve's roughness)
    mu = np.array([1.0, 0.7, 0.3, 0.08])
    for m, a in zip(mu, CURVE.at(mu)[:, 0], strict=True):
        lobe = GSLobe(curved.color0, curved.color90, 2.0, float(a), retro, 0.7)
        np.testing.assert_allclose(nw.albedo(Network(curved), np.array([m])),
                                   nw.albedo(Network(lobe), np.array([m])), rtol=1e-12)
    # a plain list of lobes takes the same path
    np.testing.assert_allclose(nw.evaluate([curved], wi, wo), got, rtol=1e-12)


def test_a_curve_above_one_is_refused():
    above = ViewScale.from_values(ALPHA_KNOTS, np.full((len(ALPHA_KNOTS) + 2, 3), 0.5))
    with pytest.raises(ValueError, match="above_one=False"):
        GSLobe((0.5,) * 3, (0.5,) * 3, 5.0, 0.5, alpha_view=above)


def _target(alpha: np.ndarray, members: tuple[int, ...] = (1,), fixed: float | None = None
            ) -> LobeTarget:
    energy = np.full((FIT_THETA_DEG.size, 3), 0.3)
    return LobeTarget(energy, alpha, False, members, fixed)


def test_which_lobes_get_a_curve():
    widening = 0.13 + 0.7 * (1.0 - MU_FIT) ** 2
    curve = alpha_curve(_target(widening))
    assert curve is not None and not curve.above_one
    # it follows the model's roughness (piecewise linear through 5 knots: within 0.02)
    assert np.abs(curve.at(MU_FIT)[:, 0] - widening).max() <= 0.02
    assert alpha_curve(_target(np.full(MU_FIT.size, 0.3))) is None          # constant
    assert alpha_curve(_target(0.3 * (1 + 0.1 * (1 - MU_FIT)))) is None     # within 15 %
    assert alpha_curve(_target(widening, members=(1, 2))) is None           # a merged group
    assert alpha_curve(_target(widening, members=(1, 2)), force=True) is not None
    assert alpha_curve(_target(widening, fixed=0.3)) is None                # the exact top lobe


def test_the_fit_uses_the_curves_roughness_and_a_forced_flag_per_target():
    widening = 0.13 + 0.7 * (1.0 - MU_FIT) ** 2
    targets = [_target(widening), _target(np.full(MU_FIT.size, 0.3), members=(2,))]
    (curved, e_curved), (flat, _) = fit_targets(targets, alpha_view=True)
    assert curved.alpha_view is not None and flat.alpha_view is None
    # the reported albedo is the written lobe's
    np.testing.assert_allclose(e_curved, nw.albedo(Network(curved), MU_FIT)[:, :3], atol=2e-3)
    forced = fit_targets(targets, alpha_view=(False, True))
    assert forced[0][0].alpha_view is None and forced[1][0].alpha_view is not None
    with pytest.raises(ValueError, match="one flag per target"):
        fit_targets(targets, alpha_view=(True,))


def test_a_rough_coat_over_a_mirror_keeps_its_albedo_and_gains_its_shape():
    # light through a clear alpha 0.3 coat widens from GGX alpha 0.13 at normal view to 0.83 at
    # 80 deg; measured: BRDF rel. L1 0.33 with one roughness per lobe, 0.13 with the curves
    import tm_core
    from usd_export import fit_stack

    stack = tm_core.Stack((tm_core.Dielectric(1.5, 0.3),
                           tm_core.Conductor((0.001,) * 3, (1000.0,) * 3, 0.0)))
    curved, flat = fit_stack(stack), fit_stack(stack, view_roughness=False)
    assert sum(lb.alpha_view is not None for lb in curved.network.leaves
               if isinstance(lb, GSLobe)) == 2
    assert all(getattr(lb, "alpha_view", None) is None for lb in flat.network.leaves)
    assert curved.errors.brdf_rel_l1 <= 0.5 * flat.errors.brdf_rel_l1
    assert curved.errors.albedo_max <= 0.005 and flat.errors.albedo_max <= 0.005


def test_the_bake_refuses_a_curve():
    from usd_export.bake import solve

    net = Network(GSLobe((0.5,) * 3, (0.5,) * 3, 5.0, 0.5, alpha_view=CURVE))
    with pytest.raises(ValueError, match="alpha_view"):
        solve.leaf_vector(net)
