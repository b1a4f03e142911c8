"""A bare conductor's export: one lobe and its view scale by default; the tree alone
(``view_scale=False``) two Schlick lobes of one roughness (usd_export.pair)."""

from __future__ import annotations

import numpy as np
import pytest

import tm_core
from tm_core.presets import preset
from usd_export import fit_stack
from usd_export import network as nw
from usd_export.fit import EXPONENT_RANGE, FIT_THETA_DEG
from usd_export.network import GSLobe
from usd_export.pair import PAIR_WEIGHT_MIN

MU = np.cos(np.radians(FIT_THETA_DEG))


def _bare(metal: str, alpha: float) -> tm_core.Stack:
    n, k = preset(metal)
    return tm_core.Stack((tm_core.Conductor(n, k, alpha),), name=f"bare {metal}")


# measured (largest albedo error at 0-89 deg): the default (one lobe and its view scale), the
# pair alone (the tree), then one lobe alone (max_lobes=1, no view scale: the fit before the
# pair); the bounds of the first two are 25 % above their figures, the lobe's 5 % below
@pytest.mark.parametrize(("metal", "scaled", "pair", "single"), [
    ("gold", 0.00138, 0.00361, 0.0427), ("aluminium", 0.00187, 0.00339, 0.0870),
    ("silver", 0.00148, 0.00277, 0.0416)])
def test_a_smooth_bare_metal_is_followed_where_one_lobe_could_not(metal, scaled, pair, single):
    stack = _bare(metal, 0.0)
    f = fit_stack(stack)
    assert len(f.lobes) == 1 and f.errors.albedo_max <= 1.25 * scaled
    assert fit_stack(stack, view_scale=False).errors.albedo_max <= 1.25 * pair
    assert f.errors.brdf_rel_l1 <= 0.005                     # measured 0.00015-0.00044
    assert fit_stack(stack, max_lobes=1, view_scale=False).errors.albedo_max >= 0.95 * single


def test_the_pair_is_two_forward_lobes_of_one_roughness_as_rendered():
    f = fit_stack(_bare("gold", 0.1), view_scale=False)
    a, b = f.lobes
    assert isinstance(a, GSLobe) and isinstance(b, GSLobe)
    assert a.alpha == b.alpha and not a.retro and not b.retro
    for lobe in (a, b):
        assert EXPONENT_RANGE[0] <= lobe.exponent <= EXPONENT_RANGE[1]
        assert PAIR_WEIGHT_MIN <= lobe.weight <= 1.0
        assert min(lobe.color0 + lobe.color90) >= 0.0 and max(lobe.color0 + lobe.color90) <= 1.0
    assert f.groups == ((0,), (0,))
    # the reported albedo is the exported network's, as MaterialX's direct lights render it
    np.testing.assert_allclose(f.albedo_export, nw.albedo(f.network, MU), atol=1e-9)
    np.testing.assert_allclose(f.lobe_albedo.sum(0), f.albedo_export, atol=1e-12)
    assert f.errors.lobe_max == f.errors.albedo_max   # the pair's own error


def test_a_pair_fits_again_into_its_own_tree():
    stack = _bare("aluminium", 0.02)
    f = fit_stack(stack, view_scale=False)
    assert len(f.lobes) == 2
    assert fit_stack(stack, topology=f.topology, groups=f.groups).network == f.network
    assert fit_stack(stack, topology=f.topology).network == f.network
    other = fit_stack(_bare("aluminium", 0.03), topology=f.topology, groups=f.groups)
    assert other.topology == f.topology and other.errors.albedo_max <= 0.01
    coated = tm_core.Stack((tm_core.Dielectric(1.5, 0.05),) + stack.layers)
    with pytest.raises(ValueError, match="topology"):
        fit_stack(coated, topology=f.topology)


def test_only_a_lone_lobe_without_a_coat_is_paired():
    n, k = preset("gold")
    single = fit_stack(_bare("gold", 0.05), max_lobes=1)
    assert len(single.lobes) == 1
    coated = fit_stack(tm_core.Stack((tm_core.Dielectric(1.5, 0.05),
                                      tm_core.Conductor(n, k, 0.05))))
    assert len(set(coated.groups)) == len(coated.groups)          # no group written twice
    medium = fit_stack(tm_core.Stack((tm_core.Medium(1.0, 0.5, 0.5, 0.0),
                                      tm_core.Conductor(n, k, 0.05))))
    assert len(medium.groups) > 1                 # several lobes: not a lone one, not paired
    assert len(set(medium.groups)) == len(medium.groups)


def test_the_pair_is_deterministic():
    a = fit_stack(_bare("copper", 0.2), brdf_errors=False)
    b = fit_stack(_bare("copper", 0.2), brdf_errors=False)
    assert a.network == b.network


def test_the_bake_fits_a_bare_conductor_with_one_lobe():
    # the pair is not continuous in the stack; the bake interpolates fits (docs/bake.md)
    from usd_export.bake.solve import FitJob, fit_point

    got = fit_point(FitJob(_bare("gold", 0.1), (), (), None))
    assert len(got.network.leaves) == 1
    assert got.network == fit_stack(_bare("gold", 0.1), pair=False, view_scale=False).network
    assert len(fit_stack(_bare("gold", 0.1), view_scale=False).lobes) == 2
