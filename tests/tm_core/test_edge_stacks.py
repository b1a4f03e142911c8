"""Valid but extreme stacks: every analytic model gives finite, physical lobes.

* Regression: a null (index-matched) interface whose index differs from the one above by less
  than ``INDEX_MATCH_EPS`` (e.g. ``ior 1.000000000001`` under a medium) made the ordinate system
  of tmx mismatch (``matmul: size 16 is different from 32``): the grid had a breakpoint for the
  dropped interface's index. The grid and the components now share one definition of the
  regions (``ordinates.region_indices``).
* Regression: media with coefficients such as 1e300 (thickness 5e-324 or 1e-300) made tm6 return
  NaN energies (``a * a`` overflowed in the two-flux slab), tmx crash on an infinite doubling
  count, and channels 1e6 times thinner than the thickest one of a medium gain energy in tmx's
  doubling; conductors with k up to 1.8e308 overflowed the Fresnel squares.
* Property: over stacks drawn in the ranges the service's schema accepts (any finite thickness
  and coefficient >= 0, indices in [1e-3, 1e3], alpha in [0, 1], g in (-1, 1), k >= 0), energies
  and albedos are finite and in [0, 1 + 3e-5] and roughnesses in [ALPHA_MIN, 1] for tmx, tm6 and
  belcour. (3e-5: tmx's ordinate solution of a lossless slab at the depth cap
  ``common.TAU_MAX`` gains up to ~1e-11 TAU_MAX through rounding: at most 1.06e-5 over 700
  stacks of a wider sweep.)
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import tm_core
from tm_core import Conductor, Dielectric, Medium, Stack
from tm_core.kernels.ggx import ALPHA_MIN
from tm_core.models import ordinates
from tm_core.models.common import TAU_MAX, bounded_stack
from tm_core.presets import PRESETS

MODELS = ("tmx", "tm6", "belcour")
GOLD = Conductor(*PRESETS["gold"])
TITANIUM = Conductor(*PRESETS["titanium"])
MU = np.cos(np.radians([0.0, 30.0, 60.0, 80.0, 89.0, 89.9]))
#: Energy above 1 that rounding may leave (see the module docstring).
ENERGY_SLACK = 3e-5
BIG = np.finfo(float).max


def check_physical(stack: Stack, model: str) -> None:
    """Finite lobes with energies in [0, 1 + slack], alpha in [ALPHA_MIN, 1], albedo <= 1."""
    lobes = tm_core.lobes(stack, MU, model=model)
    albedo = tm_core.albedo(stack, MU, model=model)
    for name, x in (("energy", lobes.energy), ("alpha", lobes.alpha), ("albedo", albedo)):
        assert np.all(np.isfinite(x)), f"{model}: {name} not finite for {stack}"
    assert lobes.energy.min() >= 0.0 and lobes.energy.max() <= 1.0 + ENERGY_SLACK, (model, stack)
    assert albedo.min() >= 0.0 and albedo.max() <= 1.0 + ENERGY_SLACK, (model, stack)
    assert lobes.alpha.min() >= ALPHA_MIN * (1 - 1e-12) and lobes.alpha.max() <= 1.0, (model, stack)


# --------------------------------------------------------------------------------------------
# Nearly equal indices (the grid's breakpoints)
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("ior", [1.000000000001, 1.000001, 0.999999999999])
@pytest.mark.parametrize("model", MODELS)
def test_null_interface_under_a_medium(ior: float, model: str) -> None:
    """The issue's stack: a medium, a dielectric index-matched to within 1e-12 (or 1e-6), gold."""
    stack = Stack((Medium(1.0, 1.0, 0.0, 0.0), Dielectric(ior, 0.0), GOLD))
    check_physical(stack, model)


def test_null_interface_is_the_same_as_none_for_tmx() -> None:
    med = Medium(1.0, (1.0, 0.5, 0.2), 0.1, 0.3)
    rough_gold = Conductor(*PRESETS["gold"], alpha=0.2)
    with_null = tm_core.albedo(Stack((med, Dielectric(1.000000000001, 0.1), rough_gold)), MU)
    without = tm_core.albedo(Stack((med, rough_gold)), MU)
    np.testing.assert_allclose(with_null, without, rtol=0, atol=1e-9)
    # a chain of null interfaces (each within 1e-5 of the one above) is one region too; the
    # gold below it is seen from index 1.000012 (its Fresnel factors move by ~1e-5 of 1 - F)
    chain = Stack((med, Dielectric(1.000006, 0.1), Dielectric(1.000012, 0.3), med, rough_gold))
    np.testing.assert_allclose(tm_core.albedo(chain, MU),
                               tm_core.albedo(Stack((med, med, rough_gold)), MU),
                               rtol=0, atol=1e-5)


def test_region_indices_merge_what_the_system_drops() -> None:
    med = Medium(1.0, 1.0)
    comps = Stack((med, Dielectric(1.000000000001), med, Dielectric(1.5), GOLD)).components()
    breaks, regions = ordinates.region_indices(comps)
    assert breaks == (1.0, 1.5)
    assert regions[:4] == [(1.0, 1.0), (1.0, 1.0), (1.0, 1.0), (1.0, 1.5)]
    assert regions[4][0] == 1.5 and np.isnan(regions[4][1])
    # distinct regions closer than INDEX_MATCH_EPS share the breakpoint of the topmost one
    comps = Stack((Dielectric(1.5), Dielectric(1.0 + 1e-12), GOLD), ambient_ior=1.0).components()
    breaks, regions = ordinates.region_indices(comps)
    assert breaks == (1.0, 1.5)
    assert regions[1] == (1.5, 1.0)
    # ordinary stacks: the components' own indices
    comps = Stack((Dielectric(1.5), med, Dielectric(1.3), GOLD)).components()
    breaks, regions = ordinates.region_indices(comps)
    assert breaks == (1.0, 1.3, 1.5)
    assert [r for r, _ in regions] == [c.n_above for c in comps]


# --------------------------------------------------------------------------------------------
# Huge and tiny coefficients
# --------------------------------------------------------------------------------------------
ISSUE_STACKS = {
    "thin-huge-sigma-over-titanium": Stack(
        (Dielectric(0.185), Medium(5e-324, (1e300, 1e300, 5e-324)), TITANIUM)),
    "absorbing-forward-ambient-1.5": Stack(
        (Dielectric(3.0, 0.2), Medium(1e-300, (1e300, 1.0, 1e-300), (1e9, 0, 0), 0.999999),
         Conductor((1, 1, 1), (0, 1, 1), 1e-300)), ambient_ior=1.5),
    "channels-1e20-apart": Stack(
        (Medium(1e10, (1e-10, 630.8, 1e10), 0.0, -0.5), Conductor(1000.0, (1e-300, BIG, 7.0),
                                                              1e-4))),
    "overflowing-depth": Stack((Medium(BIG, 1e300, 0.0, -0.999999), Dielectric(2.87, 0.05),
                                GOLD)),
}


@pytest.mark.parametrize("name", sorted(ISSUE_STACKS))
@pytest.mark.parametrize("model", MODELS)
def test_extreme_coefficients_give_physical_lobes(name: str, model: str) -> None:
    check_physical(ISSUE_STACKS[name], model)


def test_bounded_stack_keeps_ordinary_stacks_and_the_optical_depths() -> None:
    ordinary = Stack((Dielectric(1.5, 0.1), Medium(2.0, (0.7, 0.8, 0.9), 0.1, 0.5), GOLD))
    assert bounded_stack(ordinary) is ordinary
    thin = bounded_stack(Stack((Medium(5e-324, (1e300, 1e300, 5e-324)), GOLD)))
    med = thin.layers[0]
    assert isinstance(med, Medium) and med.thickness == 1.0
    np.testing.assert_allclose(med.sigma_s, (1e300 * 5e-324, 1e300 * 5e-324, 0.0), rtol=1e-12)
    deep = bounded_stack(Stack((Medium(BIG, (1e300, 1.0, 0.0), (1e300, 0.0, 0.0)), GOLD)))
    med = deep.layers[0]
    assert isinstance(med, Medium)
    np.testing.assert_allclose(med.sigma_s, (TAU_MAX / 2, TAU_MAX, 0.0), rtol=1e-12)
    np.testing.assert_allclose(med.sigma_a, (TAU_MAX / 2, 0.0, 0.0), rtol=1e-12)
    mirror = bounded_stack(Stack((Conductor(2.0, BIG),))).layers[0]
    assert isinstance(mirror, Conductor) and mirror.k == (2e9,)


# --------------------------------------------------------------------------------------------
# Property: any schema-valid stack
# --------------------------------------------------------------------------------------------
_POS = st.one_of(
    st.sampled_from([0.0, 5e-324, 1e-300, 1e-10, 0.3, 1.0, 7.0, 1e10, 1e300, BIG]),
    st.floats(1e-6, 1e6),
)
_SPECTRAL = st.one_of(_POS, st.tuples(_POS, _POS, _POS))
_INDEX = st.one_of(st.sampled_from([1e-3, 0.185, 1.0, 1.0 + 1e-12, 1.5, 1e3]),
                   st.floats(1e-3, 1e3))
_ALPHA = st.one_of(st.sampled_from([0.0, 5e-324, 1e-4, 0.0099, 0.5, 1.0]), st.floats(0.0, 1.0))
_G = st.one_of(st.sampled_from([-1 + 2**-52, -0.999999, 0.0, 0.999999, 1 - 2**-53]),
               st.floats(-0.99, 0.99))
_LAYER = st.one_of(
    st.builds(Dielectric, _INDEX, _ALPHA),
    st.builds(Medium, _POS, _SPECTRAL, _SPECTRAL, _G),
)
_STACK = st.builds(
    lambda layers, base, n0: Stack(tuple(layers) + (base,), ambient_ior=n0),
    st.lists(_LAYER, max_size=4),
    st.builds(Conductor, st.one_of(_INDEX, st.tuples(_INDEX, _INDEX, _INDEX)), _SPECTRAL,
              _ALPHA),
    _INDEX,
)


@pytest.mark.slow
@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(stack=_STACK)
def test_any_valid_stack_gives_physical_lobes(stack: Stack) -> None:
    with np.errstate(all="ignore"):  # the property is about the results, not the warnings
        for model in MODELS:
            check_physical(stack, model)
