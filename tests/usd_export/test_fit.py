"""The fit: known generalized-Schlick lobes are recovered; merging rules; determinism."""

from __future__ import annotations

import numpy as np
import pytest

from usd_export import fit, merge
from usd_export import network as nw
from usd_export.network import GSLobe

MU = np.cos(np.radians(fit.FIT_THETA_DEG))


def _target(lobe: GSLobe, alpha=None, retro=None, members=(0,), fixed=None) -> fit.LobeTarget:
    e = nw.albedo([lobe], MU)
    a = np.full(MU.size, lobe.alpha if alpha is None else alpha)
    return fit.LobeTarget(e, a, lobe.retro if retro is None else retro, members, fixed)


#: The soft-minimum search gives up some exactness for continuity: where the best weight is
#: on its bound 1 and the error falls towards it along a slope (not a parabola), its damped
#: polish stops short (measured; the local search before it recovered both within 2.4e-4).
_SHORT = "the soft-minimum search stops short of a weight on its bound 1: measured "


@pytest.mark.parametrize("lobe", [
    pytest.param(GSLobe((0.04, 0.04, 0.04), (1.0, 1.0, 1.0), 5.0, 0.1), marks=pytest.mark.xfail(
        strict=True, reason=_SHORT + "1.3e-3 (w 0.991, p 4.95)")),
    GSLobe((0.9, 0.6, 0.3), (0.95, 0.8, 0.6), 3.0, 0.3),
    GSLobe((0.2, 0.1, 0.05), (0.02, 0.01, 0.0), 1.5, 1.0, True),
    GSLobe((0.5, 0.5, 0.5), (0.5, 0.5, 0.5), 5.0, 0.6),
    GSLobe((0.7, 0.3, 0.1), (0.1, 0.05, 0.0), 1.2, 1e-4),  # exponents >= 1 (EXPONENT_RANGE)
    # exponents just above the floor: the polish's stencil is moved inside the box, so a soft
    # minimum on p = 1 still sees the cost above it (with a clipped stencil: 5e-3 at p 1.08)
    GSLobe((0.7, 0.3, 0.1), (0.1, 0.05, 0.0), 1.08, 0.1),
    GSLobe((0.7, 0.3, 0.1), (0.1, 0.05, 0.0), 1.15, 0.1),
    pytest.param(GSLobe((0.7, 0.3, 0.1), (0.1, 0.05, 0.0), 1.15, 0.4), marks=pytest.mark.xfail(
        strict=True, reason=_SHORT + "2.7e-3 (w 0.788, p 1.07)")),
])
def test_fit_recovers_the_energy_of_a_representable_lobe(lobe):
    got, energy = fit.fit_target(_target(lobe))
    assert got.alpha == pytest.approx(lobe.alpha) and got.retro == lobe.retro
    # 5e-4: the exponent is located on binned moments and written to 4 significant digits
    np.testing.assert_allclose(energy, nw.albedo([lobe], MU), atol=5e-4)
    # the returned energy is the evaluator's albedo of the parameters actually written
    np.testing.assert_allclose(energy, nw.albedo([got], MU), atol=1e-12)


def test_fit_one_channel_and_vectorised_equals_one_by_one():
    a = _target(GSLobe((0.3,), (0.8,), 4.0, 0.2))
    b = _target(GSLobe((0.6, 0.5, 0.4), (0.6, 0.5, 0.4), 5.0, 0.7))
    lb, e = fit.fit_target(a)
    assert len(lb.color0) == 1 and e.shape == (MU.size, 1)
    together = fit.fit_targets([b, _target(GSLobe((0.1, 0.2, 0.3), (0.5, 0.5, 0.5), 2.0, 0.4))])
    alone = fit.fit_target(b)
    assert together[0][0] == alone[0]


def test_representative_alpha_is_energy_weighted_and_fixed_alpha_wins():
    e = np.ones((MU.size, 3))
    t = fit.LobeTarget(e, np.linspace(0.2, 0.6, MU.size), False, (0,))
    a = fit.representative_alpha(t)
    assert 0.2 < a < 0.6
    heavy_low = fit.LobeTarget(e * np.linspace(1, 0, MU.size)[:, None], t.alpha, False, (0,))
    assert fit.representative_alpha(heavy_low) < a
    assert fit.representative_alpha(fit.LobeTarget(e, t.alpha, False, (0,), 0.05)) == 0.05


def _flat(e, alpha, retro=False, i=0, fixed=None):
    return fit.LobeTarget(np.full((MU.size, 3), e), np.full(MU.size, alpha), retro, (i,), fixed)


def test_merge_drops_empty_merges_negligible_and_alike_keeps_retro_apart():
    ts = [_flat(0.04, 0.05, i=0, fixed=0.05), _flat(0.5, 0.3, i=1), _flat(0.3, 0.32, i=2),
          _flat(1e-4, 0.9, i=3), _flat(0.0, 1.0, i=4), _flat(0.05, 1.0, True, i=5),
          _flat(0.02, 1.0, True, i=6)]
    groups = merge.merge_targets(ts, max_lobes=8)
    members = sorted(g.members for g in groups)
    # 4 (no energy) dropped; 1 and 2 alike; 3 negligible -> its nearest same-retro lobe; 5+6 alike
    assert members == [(0,), (1, 2, 3), (5, 6)]
    assert [g.retro for g in sorted(groups, key=lambda g: g.members)] == [False, False, True]
    total = sum(t.energy for t in ts)
    np.testing.assert_allclose(sum(g.energy for g in groups), total - ts[4].energy)


def test_merge_respects_max_lobes_and_is_deterministic():
    ts = [_flat(0.05 + 0.01 * i, 0.05 * 1.5**i, i % 3 == 2, i=i) for i in range(9)]
    for n in (1, 2, 3, 5, 8):
        g1 = merge.merge_targets(ts, n)
        g2 = merge.merge_targets(list(ts), n)
        assert len(g1) <= n
        assert [g.members for g in g1] == [g.members for g in g2]
        assert sorted(sum((g.members for g in g1), ())) == list(range(9))


def test_round_sig():
    np.testing.assert_array_equal(fit.round_sig(np.array([0.123456789, 123456.789, 0.0, -2e-9])),
                                  [0.123457, 123457.0, 0.0, -2e-9])


def test_joint_balance_makes_the_sum_follow_the_total_albedo():
    # a sharp Fresnel-like lobe (representable) plus a rough base lobe whose energy falls at
    # grazing like a coat's transmission (not representable on its own)
    sharp = _target(GSLobe((0.04,) * 3, (1.0,) * 3, 5.0, 0.05), fixed=0.05)
    base_e = np.array([0.9, 0.6, 0.3]) * (0.85 * (1 - (1 - MU) ** 5))[:, None]
    base = fit.LobeTarget(base_e, np.full(MU.size, 0.35), False, (1,))
    total = sharp.energy + base.energy
    alone = sum(e for _, e in fit.fit_targets([sharp, base]))
    joint = fit.fit_targets([sharp, base], balance=0.05)
    together = sum(e for _, e in joint)
    assert np.abs(together - total).max() < 0.5 * np.abs(alone - total).max()
    # only colours move: roughness, exponent and weight are the per-lobe fit's
    for (a, _), (b, _) in zip(fit.fit_targets([sharp, base]), joint, strict=True):
        assert (a.alpha, a.exponent, a.weight, a.retro) == (b.alpha, b.exponent, b.weight, b.retro)
    # and the energies returned are the evaluator's albedo of the written lobes
    np.testing.assert_allclose(together, nw.albedo([lb for lb, _ in joint], MU), atol=1e-12)


# --- the layered network and the topology-constrained fit ----------------------------------

def _coated(coat_alpha: float = 0.05, thickness: float = 0.3):
    import tm_core

    return tm_core.Stack([tm_core.Dielectric(1.5, coat_alpha),
                          tm_core.Medium(thickness, (0.4, 0.3, 0.2), (0.2, 0.3, 0.5), 0.3),
                          tm_core.Conductor((0.18, 0.54, 1.33), (3.4, 2.23, 1.87), 0.3)])


def test_a_coated_stack_exports_a_neutral_dielectric_coat_layered_over_the_rest():
    from usd_export import fit_stack

    f = fit_stack(_coated())
    root = f.network.root
    assert isinstance(root, nw.Layer) and isinstance(root.top, nw.Scale)
    assert root.top.child == nw.DielectricBsdf(1.5, 0.05) and not root.top.view.above_one
    assert f.topology[0] == "layer" and f.groups[0] == (0,)
    # the coat's reflection (its own albedo) is equal in every channel
    coat = f.lobe_albedo[0]
    np.testing.assert_allclose(coat, np.broadcast_to(coat[:, :1], coat.shape), atol=1e-12)
    # what each leaf contributes under the layer adds up to the network's albedo
    np.testing.assert_allclose(f.albedo_export, nw.albedo(f.network, MU), atol=2e-3)


def test_topology_fit_writes_the_given_tree_and_varies_smoothly():
    from usd_export import fit_stack
    from usd_export.bake import solve as grid_solve

    ref = fit_stack(_coated())
    # one fitting path: a stack fitted into its own tree and groups is its free fit (view
    # scales and roughness curves included)
    assert any(getattr(lf, "alpha_view", None) is not None for lf in ref.network.leaves)
    assert fit_stack(_coated(), topology=ref.topology, groups=ref.groups).network == ref.network
    ref = fit_stack(_coated(), view_scale=False)  # the bake's fits
    assert fit_stack(_coated(), topology=ref.topology, groups=ref.groups).network == ref.network
    thick = [0.2, 0.21, 0.22, 0.23, 0.24]
    fits = [fit_stack(_coated(thickness=t), topology=ref.topology, groups=ref.groups)
            for t in thick]
    assert all(f.topology == ref.topology and f.groups == ref.groups for f in fits)
    # what the bake needs: the blend of neighbouring fits' parameters is the fit between them
    # (albedo within the bake's tolerance 0.0025 at 0-85 deg; a jump would show here)
    mu = np.cos(np.radians(grid_solve.CHECK_THETA_DEG))
    for a, mid, b in zip(fits, fits[1:], fits[2:], strict=False):  # consecutive triples
        vec = 0.5 * (grid_solve.leaf_vector(a.network) + grid_solve.leaf_vector(b.network))
        blend = grid_solve.with_leaf_vector(ref.network, vec)
        assert np.abs(nw.albedo(blend, mu) - nw.albedo(mid.network, mu)).max() <= 0.0025
    again = fit_stack(_coated(thickness=0.22), topology=ref.topology, groups=ref.groups)
    assert again.network == fits[2].network   # deterministic
    with pytest.raises(ValueError, match="topology"):
        import tm_core

        bare = tm_core.Stack([tm_core.Conductor((0.18, 0.54, 1.33), (3.4, 2.23, 1.87), 0.3)])
        fit_stack(bare, topology=ref.topology)


def test_the_fit_has_no_jump_where_a_local_search_had_one():
    # The bake's example stack at the middle of its three fields, its coat's roughness moved
    # across 0.2846-0.2884, where the (weight, exponent) local search of the previous release
    # moved to another minimum: every lobe changed at once and the exported albedo at 0 deg
    # fell 0.746 -> 0.721: the largest second difference of the exported albedo along this
    # path was 0.0225. The model's is 3.9e-4 here, the soft-minimum search's 9.8e-4.
    import tm_core
    from usd_export import fit_stack
    from usd_export.bake import solve as grid_solve

    def dusty(alpha: float) -> tm_core.Stack:
        return tm_core.Stack((
            tm_core.Dielectric(1.5, alpha),
            tm_core.Medium(1.1, (0.755,) * 3, (0.0, 0.1, 0.35), 0.9),
            tm_core.Conductor((0.18, 0.54, 1.36), (3.42, 2.23, 1.86), 0.05)))

    ref = fit_stack(dusty(0.173), brdf_errors=False)
    mu = np.cos(np.radians(grid_solve.CHECK_THETA_DEG))
    alphas = np.linspace(0.276, 0.296, 9)
    alb = np.array([nw.albedo(fit_stack(dusty(a), topology=ref.topology, groups=ref.groups,
                                        brdf_errors=False).network, mu) for a in alphas])
    model = np.array([tm_core.albedo(dusty(a), mu, model="tmx") for a in alphas])
    second = lambda x: np.abs(x[2:] - 2.0 * x[1:-1] + x[:-2]).max()  # noqa: E731
    assert second(model) < 1e-3
    assert second(alb) <= 2e-3


def test_given_groups_merge_their_members_like_the_merge():
    ts = [_flat(0.04, 0.05, i=0, fixed=0.05), _flat(0.5, 0.3, i=1), _flat(0.3, 0.32, i=2),
          _flat(1e-9, 0.9, i=3)]
    merged = merge.merge_targets(ts, max_lobes=8)
    again = merge.given_groups(ts, [g.members for g in merged], [g.retro for g in merged])
    for g, h in zip(merged, again, strict=True):
        assert g.members == h.members and g.retro == h.retro
        np.testing.assert_allclose(h.energy, g.energy, rtol=1e-12)
        np.testing.assert_allclose(h.alpha, g.alpha, rtol=1e-12)
    # a group whose members are absent here is black; a wrong count is refused
    assert merge.given_groups(ts, [(7,)], [False])[0].peak == 0.0
    with pytest.raises(ValueError, match="groups"):
        merge.given_groups(ts, [(0,), (1,)], [False])


def test_exported_exponents_stay_where_float32_agrees_with_float64():
    # every exponent the fitter can choose lies in EXPONENT_RANGE, where the Schlick weight
    # (1 - V.H)^p moves by less than 1e-3 of the lobe's colour scale when V.H carries float32
    # rounding (1.2e-7: a dot product of normalised float32 vectors), down to 1 - V.H = 1e-7
    # (0.03 deg from back-scatter); the old floor 0.078 did not (the moire)
    lo, hi = fit.EXPONENT_RANGE
    # the search clips the exponent to the range: targets that want p < 1 (a lobe whose
    # Fresnel rises late) or p > 40 get the bounds
    late = _target(GSLobe((0.1,) * 3, (0.9,) * 3, 0.3, 0.3))
    early = _target(GSLobe((0.1,) * 3, (0.9,) * 3, 80.0, 0.3))
    got = [lb.exponent for lb, _ in fit.fit_targets([late, early])]
    assert all(lo <= p <= hi for p in got) and got[0] == lo
    one_minus_x = np.geomspace(1e-7, 1.0, 400)

    def worst(p: float) -> float:
        s = np.power(one_minus_x, p)
        moved = np.power(np.maximum(one_minus_x - 1.2e-7, 0.0), p)
        return float(np.max(np.abs(moved - s)))

    assert max(worst(p) for p in (lo, 5.0, hi)) <= 1e-3
    assert worst(0.078) > 1e-2


# --- fit quality on the examples (measured; moved here from test_convert.py) ----------------

FIT_MODELS = ("tmx", "tm6")
#: Measured with this fitter (default max_lobes 8, materialx 1.38, the view scales of
#: usd_export.view on) as (albedo rms, albedo max over 0-89 deg, albedo max over 0-80 deg, BRDF
#: relative L1) at the fit angles; the bounds are 25 % above.
#: `layertm convert examples/NAME.json -o x.usda [--model tm6]` prints the first, second and
#: fourth. Without the view scales the largest errors were 0.043-0.117 at 86-89 deg (tmx):
#: MaterialX's layer scales what is under the coat by the coat's throughput at the view
#: direction only, and its compensation adds up to 0.047 to the coat's own reflection there
#: (docs/export.md, "The fit" and section 13).
MEASURED = {
    ("tmx", "coated_gold"): (0.0006935, 0.003526, 0.00318, 0.04051),
    ("tmx", "dusty_gold"): (0.0004821, 0.001757, 0.00176, 0.07615),
    ("tmx", "lacquered_copper"): (0.0005845, 0.002825, 0.00283, 0.06357),
    ("tmx", "pigmented_aluminium"): (0.0001847, 0.0006163, 0.000616, 0.05642),
    ("tmx", "two_coat_chromium"): (0.0003075, 0.001321, 0.00114, 0.03342),
    ("tm6", "coated_gold"): (0.000461, 0.001317, 0.0013, 0.07798),
    ("tm6", "dusty_gold"): (0.0003488, 0.001424, 0.00142, 0.1528),
    ("tm6", "lacquered_copper"): (0.0004035, 0.00159, 0.00159, 0.1091),
    ("tm6", "pigmented_aluminium"): (0.000173, 0.0006754, 0.000675, 0.1124),
    ("tm6", "two_coat_chromium"): (0.0002788, 0.0008102, 0.000742, 0.07915),
}
#: The acceptance target of the exported albedo: within this of the model at every angle.
ALBEDO_TARGET = 0.005


ROOT_EXAMPLES = __import__("pathlib").Path(__file__).resolve().parents[2] / "examples"


@pytest.fixture(scope="module")
def example_fits():
    from pathlib import Path

    from service.schema import parse_stack
    from usd_export import fit_stack

    root = Path(__file__).resolve().parents[2] / "examples"
    return {(model, name): fit_stack(parse_stack((root / f"{name}.json").read_bytes()),
                                     model=model) for model, name in MEASURED}


@pytest.mark.slow  # the fixture fits 10 stacks (~1.5 s CPU)
@pytest.mark.parametrize(("model", "name"), sorted(MEASURED))
def test_example_fit_errors_within_stated_bounds(model, name, example_fits):
    f = example_fits[model, name]
    rms, mx, mx80, l1 = (1.25 * v for v in MEASURED[model, name])
    e = f.errors
    le80 = np.abs(f.albedo_export - f.albedo_model)[fit.FIT_THETA_DEG <= 80].max()
    assert e.albedo_rms <= rms and e.albedo_max <= mx and e.brdf_rel_l1 <= l1, e
    assert le80 <= mx80
    # the coat is a neutral dielectric, its reflection equal in every channel
    coat = f.lobe_albedo[0]
    assert isinstance(f.network.root, nw.Layer)
    np.testing.assert_allclose(coat, np.broadcast_to(coat[:, :1], coat.shape), atol=1e-12)


@pytest.mark.slow  # shares the 10 fits of example_fits
@pytest.mark.parametrize(("model", "name"), sorted(MEASURED))
def test_example_meets_the_albedo_target(model, name, example_fits):
    f = example_fits[model, name]
    assert np.abs(f.albedo_export - f.albedo_model).max() <= ALBEDO_TARGET
    # between the fit angles too (every 0.5 deg; measured 0.0041 at most, tmx lacquered_copper)
    import tm_core
    from service.schema import parse_stack
    from tm_core import bsdf

    theta = np.linspace(0.0, 89.0, 179)
    mu = np.cos(np.radians(theta))
    stack = parse_stack((ROOT_EXAMPLES / f"{name}.json").read_bytes())
    model_albedo = np.asarray(bsdf.albedo(tm_core.lobes(stack, mu, model=model)))
    assert np.abs(nw.albedo(f.network, mu) - model_albedo).max() <= ALBEDO_TARGET


@pytest.mark.parametrize("model", FIT_MODELS)
def test_a_bare_conductor_meets_the_energy_target(model):
    # one lobe and its view scale; measured albedo max 0.00067, BRDF L1 0.0063 (the tree's two
    # lobes of one roughness, usd_export.pair: 0.0064, 0.0061). tests/usd_export/test_pair.py
    # has the smooth metals.
    import tm_core
    from usd_export import fit_stack

    gold = tm_core.Stack((tm_core.Conductor((0.18, 0.42, 1.37), (3.42, 2.35, 1.77), 0.05),))
    f = fit_stack(gold, model=model)
    assert len(f.lobes) == 1
    assert f.errors.albedo_max <= 0.001 and f.errors.brdf_rel_l1 <= 0.008
    tree = fit_stack(gold, model=model, view_scale=False)
    assert len(tree.lobes) == 2 and tree.errors.albedo_max <= 0.008


def test_synthetic_fit_is_within_its_bounds(synthetic_model):
    # The synthetic lobes (base alpha 0.3 -> 0.45 with a gentle fall to grazing) under a coat.
    # Measured: albedo rms 0.0159, max 0.0577 (86 deg), BRDF L1 0.0707. Bounds 25 % above.
    import tm_core
    from usd_export import fit_stack

    gold = tm_core.Stack((tm_core.Dielectric(1.5, 0.05),
                          tm_core.Medium(0.5, 0.3, (0.05, 0.1, 0.3), 0.5),
                          tm_core.Conductor((0.2, 0.5, 1.3), (3.4, 2.2, 1.9), 0.2)))
    e = fit_stack(gold, model=synthetic_model).errors
    assert e.albedo_rms < 0.02 and e.albedo_max < 0.072
    assert e.brdf_rel_l1 < 0.089


def test_retroreflective_lobes_only_where_the_materialx_version_has_them():
    from usd_export import fit_stack

    stack = _coated()
    portable = fit_stack(stack)                       # materialx "1.38", the default
    newest = fit_stack(stack, materialx="1.39.5")
    assert not portable.retro and newest.retro
    assert all("retroreflective" not in [n for n, _, _ in lf.inputs()]
               for lf in portable.network.leaves)
    with pytest.raises(ValueError, match="materialx"):
        fit_stack(stack, materialx="1.37")


def test_fit_stack_without_the_brdf_errors_is_the_same_fit():
    # the bake skips the BRDF error grid: the network, albedos and albedo errors are unchanged
    import tm_core
    from usd_export import fit_stack

    stack = tm_core.Stack((tm_core.Dielectric(1.5, 0.2),
                           tm_core.Conductor((0.18, 0.54, 1.36), (3.42, 2.23, 1.86), 0.1)))
    full, quick = fit_stack(stack), fit_stack(stack, brdf_errors=False)
    assert quick.network == full.network
    np.testing.assert_array_equal(quick.albedo_export, full.albedo_export)
    assert quick.errors.albedo_max == full.errors.albedo_max
    assert np.isnan(quick.errors.brdf_rel_l1) and np.isnan(quick.errors.brdf_rel_l2)
    assert np.isfinite(full.errors.brdf_rel_l1)
