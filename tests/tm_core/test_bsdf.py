"""The lobe-mixture BSDF: evaluate / pdf / sample / albedo on synthetic mixtures
(docs/kernels.md#the-lobe-mixture-bsdf)."""

from __future__ import annotations

import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
from hypothesis import given, settings

import tm_core
from tm_core import Conductor, Dielectric, Medium, Stack, bsdf
from tm_core.kernels import ggx, tables
from tm_core.kernels.fresnel import fresnel_conductor
from tm_core.lobes import Lobes, TopLobe
from tm_core.testing import (
    direction_from_angles,
    directional_albedo_by_integration,
    integrate_hemisphere,
)

RGB = 3
GOLD_ETA = np.array([0.18, 0.54, 1.36])
GOLD_K = np.array([3.42, 2.23, 1.86])


def make_lobes(mu, energy, alpha, retro, *, normalized=True, top=None):
    """A synthetic mixture with batch shape ``np.shape(mu)`` (energies/alphas broadcast)."""
    mu = np.asarray(mu, dtype=float)
    energy = np.asarray(energy, dtype=float)
    alpha = np.asarray(alpha, dtype=float)
    n_lobes = energy.shape[-2]
    return Lobes(
        cos_theta_i=mu,
        energy=np.broadcast_to(energy, mu.shape + energy.shape[-2:]).copy(),
        alpha=np.broadcast_to(alpha, mu.shape + (n_lobes,)).copy(),
        retro=np.asarray(retro, dtype=bool),
        flux=("primary",) + ("forward",) * (n_lobes - 1),
        component=np.arange(n_lobes),
        normalized=normalized,
        top=top,
    )


# Mixtures used across the tests: energies (L, C), alphas (L,), retro flags (L,).
MIXTURES = {
    "sharp": ([[0.6, 0.5, 0.4]], [0.05], [False]),
    "rough": ([[0.3, 0.5, 0.7]], [1.0], [False]),
    "retro": ([[0.2, 0.1, 0.05], [0.1, 0.1, 0.1]], [0.3, 1.0], [True, True]),
    "mixed": (
        [[0.3, 0.2, 0.1], [0.1, 0.2, 0.3], [0.05, 0.05, 0.0], [0.02, 0.03, 0.04]],
        [0.05, 1.0, 0.4, 1.0],
        [False, False, True, True],
    ),
}
DIELECTRIC_TOP = TopLobe(eta=np.full(RGB, 1.5), kappa=np.zeros(RGB), alpha=0.1)
CONDUCTOR_TOP = TopLobe(eta=GOLD_ETA, kappa=GOLD_K, alpha=0.2)
THETAS = [0.0, 60.0, 85.0]


def mixture(name, theta_deg, *, normalized=True, top=None):
    e, a, r = MIXTURES[name]
    mu = np.cos(np.radians(theta_deg))
    if top is not None:  # lobe 0 becomes the top interface: give it its own weight
        e = [[0.04, 0.04, 0.04]] + list(e)
        a = [top.alpha] + list(a)
        r = [False] + list(r)
    return make_lobes(mu, e, a, r, normalized=normalized, top=top)


def wi_of(theta_deg):
    return direction_from_angles(theta_deg, 0.0)


def random_dirs(rng, n, upper=True):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    if upper:
        v[:, 2] = np.abs(v[:, 2])
    return v


# ----------------------------------------------------------------------------------------------
# evaluate
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("retro", [False, True])
def test_single_lobe_is_the_ggx_microfacet_brdf(retro):
    rng = np.random.default_rng(1)
    wi = wi_of(50.0)
    wo = random_dirs(rng, 500)
    lobes = make_lobes(np.cos(np.radians(50.0)), [[1.0, 0.5, 0.25]], [0.3], [retro],
                       normalized=False)
    proxy = ggx.flip(wi) if retro else wi
    ref = ggx.microfacet_reflection(np.broadcast_to(proxy, wo.shape), wo, 0.3)
    f = bsdf.evaluate(lobes, wi, wo)
    np.testing.assert_allclose(f, ref[:, None] * [1.0, 0.5, 0.25], rtol=1e-12, atol=0)


def test_normalized_lobe_is_divided_by_gd():
    rng = np.random.default_rng(2)
    wi, wo = wi_of(70.0), random_dirs(rng, 200)
    mu = np.cos(np.radians(70.0))
    args = (mu, [[0.5, 0.5, 0.5]], [0.6], [False])
    plain = bsdf.evaluate(make_lobes(*args, normalized=False), wi, wo)
    norm = bsdf.evaluate(make_lobes(*args, normalized=True), wi, wo)
    np.testing.assert_allclose(norm, plain / tables.gd(mu, 0.6), rtol=1e-12)


def test_top_lobe_is_the_exact_interface_brdf():
    rng = np.random.default_rng(3)
    wi, wo = wi_of(40.0), random_dirs(rng, 300)
    mu = np.cos(np.radians(40.0))
    top = CONDUCTOR_TOP
    # lobe 0 has a fitted alpha (0.7) that evaluate must ignore, and e_0 = 0 in the blue channel
    lobes = make_lobes(mu, [[0.9, 0.8, 0.0]], [0.7], [False], top=top)
    h = ggx.normalize(wi + wo)
    fr = fresnel_conductor(np.sum(wi * h, axis=-1)[:, None], top.eta, top.kappa)
    ref = fr * ggx.microfacet_reflection(np.broadcast_to(wi, wo.shape), wo, top.alpha)[:, None]
    ref[:, 2] = 0.0
    np.testing.assert_allclose(bsdf.evaluate(lobes, wi, wo), ref, rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize(
    "top", [None, DIELECTRIC_TOP, CONDUCTOR_TOP], ids=["no_top", "coat", "gold"]
)
@pytest.mark.parametrize("normalized", [True, False], ids=["normalized", "plain"])
@pytest.mark.parametrize("theta_deg", THETAS)
def test_albedo_matches_integral_of_f_cos(theta_deg, normalized, top):
    lobes = mixture("mixed", theta_deg, normalized=normalized, top=top)
    wi = wi_of(theta_deg)
    integral = directional_albedo_by_integration(lambda a, b: bsdf.evaluate(lobes, a, b), wi, 256)
    np.testing.assert_allclose(integral, bsdf.albedo(lobes), rtol=0.01)


@pytest.mark.parametrize("theta_deg", THETAS)
def test_each_normalized_lobe_integrates_to_its_energy(theta_deg):
    # A tighter check than the 1 % albedo test: per lobe, limited by the GD table only.
    wi = wi_of(theta_deg)
    for e, a, r in zip(*MIXTURES["mixed"], strict=True):
        lobes = make_lobes(np.cos(np.radians(theta_deg)), [e], [a], [r])
        integral = directional_albedo_by_integration(
            lambda x, y, lobes=lobes: bsdf.evaluate(lobes, x, y), wi, 256
        )
        np.testing.assert_allclose(integral, e, rtol=3e-3, atol=1e-12)


def test_albedo_shapes_and_top_mask():
    mu = np.array([[1.0, 0.5], [0.2, 0.9]])
    lobes = make_lobes(mu, [[0.0, 0.1, 0.2], [0.1, 0.1, 0.1]], [0.1, 0.5], [False, True],
                       top=DIELECTRIC_TOP)
    a = bsdf.albedo(lobes)
    assert a.shape == (2, 2, RGB)
    fgd = tables.fgd(mu[..., None], DIELECTRIC_TOP.alpha, DIELECTRIC_TOP.eta, DIELECTRIC_TOP.kappa)
    expected = 0.1 + np.where([False, True, True], fgd, 0.0)
    np.testing.assert_allclose(a, expected, rtol=1e-12)


def test_below_horizon_gives_zero():
    lobes = mixture("mixed", 30.0, top=DIELECTRIC_TOP)
    wi, wo_up = wi_of(30.0), direction_from_angles(45.0, 170.0)
    for a, b in [(wi, -wo_up), (wi * [1, 1, -1], wo_up), (wi, wo_up * [1, 1, 0])]:
        assert np.all(bsdf.evaluate(lobes, a, b) == 0.0)
        assert bsdf.pdf(lobes, a, b) == 0.0
    assert np.all(bsdf.evaluate(lobes, wi, wo_up) > 0)
    s = bsdf.sample(lobes, wi * [1, 1, -1], np.full(3, 0.3))
    assert s.lobe == -1 and s.pdf == 0.0 and np.all(s.weight == 0.0) and np.all(s.wo == 0.0)


def test_bad_shapes_raise():
    lobes = mixture("sharp", 0.0)
    with pytest.raises(ValueError, match="wo: expected shape"):
        bsdf.evaluate(lobes, wi_of(0.0), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="u: expected shape"):
        bsdf.sample(lobes, wi_of(0.0), np.zeros(2))


# ----------------------------------------------------------------------------------------------
# pdf
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(MIXTURES))
@pytest.mark.parametrize("theta_deg", THETAS)
def test_pdf_integrates_to_one(name, theta_deg):
    lobes = mixture(name, theta_deg, top=DIELECTRIC_TOP if name == "mixed" else None)
    wi = wi_of(theta_deg)
    total = integrate_hemisphere(lambda wo: bsdf.pdf(lobes, wi, wo))
    assert abs(total - 1.0) < 1e-3


def test_pdf_is_the_weighted_vndf_mixture():
    rng = np.random.default_rng(4)
    theta = 60.0
    lobes = mixture("mixed", theta)
    wi, wo = wi_of(theta), random_dirs(rng, 400)
    mu = np.cos(np.radians(theta))
    e, a, r = (np.asarray(x) for x in MIXTURES["mixed"])
    w = e.mean(axis=-1)
    ref = sum(
        wj * ggx.reflection_pdf(np.broadcast_to(ggx.flip(wi) if rj else wi, wo.shape), wo, aj)
        / tables.upper_fraction(mu, aj)
        for wj, aj, rj in zip(w, a, r, strict=True)
    ) / w.sum()
    np.testing.assert_allclose(bsdf.pdf(lobes, wi, wo), ref, rtol=1e-12)


def test_zero_weights_give_zero_pdf_and_invalid_samples():
    lobes = make_lobes(0.5, np.zeros((2, RGB)), [0.2, 0.5], [False, True])
    wi = direction_from_angles(60.0, 0.0)
    u = np.random.default_rng(5).random((10, 3))
    assert np.all(bsdf.pdf(lobes, wi, random_dirs(np.random.default_rng(6), 10)) == 0.0)
    s = bsdf.sample(lobes, wi, u)
    assert np.all(s.lobe == -1) and np.all(s.pdf == 0) and np.all(s.weight == 0)


# ----------------------------------------------------------------------------------------------
# sample
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("top", [None, CONDUCTOR_TOP], ids=["no_top", "gold"])
@pytest.mark.parametrize("theta_deg", THETAS)
def test_weight_is_evaluate_cos_over_pdf(theta_deg, top):
    lobes = mixture("mixed", theta_deg, top=top)
    wi = wi_of(theta_deg)
    u = np.random.default_rng(7).random((2000, 3))
    s = bsdf.sample(lobes, wi, u)
    ok = s.pdf > 0
    assert ok.mean() > 0.999
    assert np.all(s.wo[ok, 2] > 0)
    np.testing.assert_allclose(np.linalg.norm(s.wo[ok], axis=-1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(s.pdf[ok], bsdf.pdf(lobes, wi, s.wo[ok]), rtol=1e-12)
    ref = bsdf.evaluate(lobes, wi, s.wo[ok]) * s.wo[ok, 2:3] / s.pdf[ok, None]
    np.testing.assert_allclose(s.weight[ok], ref, rtol=1e-12)


def test_sample_mean_weight_estimates_albedo():
    # Unbiasedness of the estimator f cos / pdf, through the top lobe's different alpha too.
    theta = 60.0
    lobes = mixture("mixed", theta, top=CONDUCTOR_TOP)
    u = np.random.default_rng(8).random((200_000, 3))
    w = bsdf.sample(lobes, wi_of(theta), u).weight
    mean, err = w.mean(axis=0), w.std(axis=0) / np.sqrt(len(w))
    np.testing.assert_array_less(np.abs(mean - bsdf.albedo(lobes)), 5 * err + 2e-3)


def test_lobe_is_picked_by_channel_mean_energy():
    lobes = mixture("mixed", 30.0)
    u = np.random.default_rng(9).random((100_000, 3))
    picked = bsdf.sample(lobes, wi_of(30.0), u).lobe
    w = np.asarray(MIXTURES["mixed"][0]).mean(axis=-1)
    p = w / w.sum()
    freq = np.bincount(picked, minlength=len(p)) / len(picked)
    np.testing.assert_array_less(np.abs(freq - p), 5 * np.sqrt(p * (1 - p) / len(picked)))


def test_zero_weight_lobes_are_never_picked():
    e = [[0.0, 0.0, 0.0], [0.2, 0.2, 0.2], [0.0, 0.0, 0.0], [0.1, 0.1, 0.1], [0.0, 0.0, 0.0]]
    lobes = make_lobes(0.8, e, [0.2] * 5, [False] * 5)
    u = np.random.default_rng(10).random((20_000, 3))
    u[:3, 0] = [0.0, np.nextafter(1.0, 0.0), 2.0 / 3.0]  # both ends and the CDF step exactly
    picked = bsdf.sample(lobes, direction_from_angles(np.degrees(np.arccos(0.8))), u).lobe
    assert set(np.unique(picked)) == {1, 3}


def test_redraws_keep_samples_above_the_horizon():
    # Grazing incidence on a rough lobe: ~8 % of raw VNDF reflections go below the horizon.
    theta = 85.0
    lobes = mixture("rough", theta)
    wi = wi_of(theta)
    u = np.random.default_rng(11).random((50_000, 3))
    raw = ggx.reflect(wi, ggx.sample_vndf(np.broadcast_to(wi, u.shape), 1.0, u[:, 1], u[:, 2]))
    below = raw[:, 2] <= 0
    assert 0.05 < below.mean() < 0.12
    s = bsdf.sample(lobes, wi, u)
    assert np.all(s.lobe == 0) and np.all(s.wo[:, 2] > 0)
    np.testing.assert_array_equal(s.wo[~below], raw[~below])  # first draws are used unchanged
    assert not np.any(np.all(np.isclose(s.wo[below], raw[below]), axis=-1))


def test_rehashed_uniforms_are_uniform_and_decorrelated():
    from scipy import stats

    u = np.random.default_rng(12).random((50_000, 3))
    r1, r2 = bsdf._rehash_uniforms(u, 0)
    s1, _ = bsdf._rehash_uniforms(u, 1)
    for r in (r1, r2, s1):
        assert np.all((r >= 0) & (r < 1))
        assert stats.kstest(r, "uniform").pvalue > 1e-3
    for a, b in [(r1, u[:, 1]), (r1, u[:, 2]), (r2, u[:, 2]), (r1, r2), (r1, s1)]:
        assert abs(np.corrcoef(a, b)[0, 1]) < 0.02
    # Nearby inputs (one ulp apart) give unrelated outputs: not a rotation or shift of u.
    v = u.copy()
    v[:, 0] = np.nextafter(v[:, 0], 2.0)
    d1, _ = bsdf._rehash_uniforms(v, 0)
    assert abs(np.corrcoef(r1, d1)[0, 1]) < 0.02


def test_sample_is_deterministic_and_independent_of_the_batch():
    theta = 85.0
    lobes = mixture("mixed", theta, top=DIELECTRIC_TOP)
    wi = wi_of(theta)
    u = np.random.default_rng(13).random((3000, 3))
    a, b = bsdf.sample(lobes, wi, u), bsdf.sample(lobes, wi, u.copy())
    c = bsdf.sample(lobes, wi, u[1234:1240])
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(a, c, strict=True):
        np.testing.assert_array_equal(x[1234:1240], y)


# ----------------------------------------------------------------------------------------------
# batching and broadcasting
# ----------------------------------------------------------------------------------------------


def test_batched_equals_one_at_a_time():
    rng = np.random.default_rng(14)
    thetas = np.array([0.0, 30.0, 60.0, 85.0])
    mus = np.cos(np.radians(thetas))
    e = rng.random((len(thetas), 3, RGB)) * 0.3
    alpha = rng.uniform(0.05, 1.0, size=(len(thetas), 3))
    retro = [False, True, False]
    batched = make_lobes(mus, e, alpha, retro, top=DIELECTRIC_TOP)
    wi = direction_from_angles(thetas, 0.0)  # (4, 3)
    wo = random_dirs(rng, 5 * len(thetas)).reshape(5, len(thetas), 3)  # broadcasts with (4,)
    u = rng.random((5, len(thetas), 3))
    f, p = bsdf.evaluate(batched, wi, wo), bsdf.pdf(batched, wi, wo)
    s = bsdf.sample(batched, wi, u)
    alb = bsdf.albedo(batched)
    assert f.shape == (5, 4, RGB) and p.shape == (5, 4) and s.weight.shape == (5, 4, RGB)
    assert s.wo.shape == (5, 4, 3) and s.lobe.shape == (5, 4) and alb.shape == (4, RGB)
    for k in range(len(thetas)):
        one = make_lobes(mus[k], e[k], alpha[k], retro, top=DIELECTRIC_TOP)
        np.testing.assert_allclose(bsdf.evaluate(one, wi[k], wo[:, k]), f[:, k], rtol=1e-13)
        np.testing.assert_allclose(bsdf.pdf(one, wi[k], wo[:, k]), p[:, k], rtol=1e-13)
        np.testing.assert_allclose(bsdf.albedo(one), alb[k], rtol=1e-13)
        sk = bsdf.sample(one, wi[k], u[:, k])
        for x, y in zip(sk, s, strict=True):
            np.testing.assert_allclose(x, y[:, k], rtol=1e-13)
        for j in range(5):  # and fully scalar
            np.testing.assert_allclose(bsdf.evaluate(one, wi[k], wo[j, k]), f[j, k], rtol=1e-13)


def test_one_lobe_set_broadcasts_over_many_directions():
    lobes = mixture("mixed", 60.0)
    rng = np.random.default_rng(15)
    wo = random_dirs(rng, 24).reshape(2, 3, 4, 3)
    f = bsdf.evaluate(lobes, wi_of(60.0), wo)
    assert f.shape == (2, 3, 4, RGB)
    np.testing.assert_allclose(
        f.reshape(-1, RGB), bsdf.evaluate(lobes, wi_of(60.0), wo.reshape(-1, 3))
    )


# ----------------------------------------------------------------------------------------------
# fast internal paths equal the reference implementations
# ----------------------------------------------------------------------------------------------


def test_fast_table_lookup_equals_tables():
    rng = np.random.default_rng(16)
    edges_mu = [0.0, 1e-9, 0.5, 1.0, 1.0, 0.0, 0.5]
    edges_alpha = [0.0, 0.0, 1e-4, 1.0, 0.0, 1.0, 5e-5]  # nodes, corners, below ALPHA_MIN
    mu = np.concatenate([rng.random(4000), rng.random(1000) ** 4, edges_mu])
    alpha = np.concatenate([rng.random(4000), rng.random(1000) ** 4, edges_alpha])
    # the lookup evaluate / pdf use (mu (n,), alpha (L, n) with L = 1)
    gd, up = bsdf._ss_lookup(mu, alpha[None], ("gd", "upper"))
    np.testing.assert_allclose(gd[0], tables.gd(mu, alpha), rtol=0, atol=1e-14)
    np.testing.assert_allclose(up[0], tables.upper_fraction(mu, alpha), rtol=0, atol=1e-14)


# ----------------------------------------------------------------------------------------------
# real TM6 stacks through the public API (tm_core.brdf / pdf / sample / albedo)
# ----------------------------------------------------------------------------------------------

GOLD = Conductor(ior=(0.18, 0.54, 1.36), k=(3.42, 2.23, 1.86), alpha=0.05)
DUSTY_GOLD = Stack((Dielectric(1.5, 0.1), Medium(1.0, 0.755, (0.0, 0.1, 0.3), 0.9), GOLD),
                   name="dusty_gold")
TWO_COATS = Stack(
    (
        Dielectric(1.5, 0.2),
        Medium(0.5, 1.0, (0.1, 0.05, 0.0), 0.5),
        Dielectric(1.3, 0.3),
        Medium(0.3, 0.5, 0.05, 0.0),
        Conductor(ior=(0.18, 0.54, 1.36), k=(3.42, 2.23, 1.86), alpha=0.2),
    ),
    name="two_coats",
)
BARE_GOLD = Stack((Conductor(ior=(0.18, 0.54, 1.36), k=(3.42, 2.23, 1.86), alpha=0.3),),
                  name="bare_gold")
TM6_STACKS = [DUSTY_GOLD, TWO_COATS, BARE_GOLD]


@pytest.mark.parametrize("stack", TM6_STACKS, ids=lambda s: s.name)
@pytest.mark.parametrize("theta_deg", THETAS)
def test_tm6_albedo_matches_integral_of_brdf(stack, theta_deg):
    wi = wi_of(theta_deg)
    integral = directional_albedo_by_integration(lambda a, b: tm_core.brdf(stack, a, b), wi, 256)
    albedo = tm_core.albedo(stack, np.cos(np.radians(theta_deg)))
    np.testing.assert_allclose(integral, albedo, rtol=0.01)


@pytest.mark.parametrize("stack", TM6_STACKS, ids=lambda s: s.name)
@pytest.mark.parametrize("theta_deg", THETAS)
def test_tm6_pdf_integrates_to_one(stack, theta_deg):
    wi = wi_of(theta_deg)
    total = integrate_hemisphere(lambda wo: tm_core.pdf(stack, wi[None], wo))  # lobes once
    assert abs(total - 1.0) < 1e-3


def test_tm6_api_is_the_mixture_of_its_lobes():
    rng = np.random.default_rng(17)
    n = 300
    wi = random_dirs(rng, n)
    wi[:, 2] = np.maximum(wi[:, 2], 0.02)
    wi /= np.linalg.norm(wi, axis=-1, keepdims=True)
    wo, u = random_dirs(rng, n), rng.random((n, 3))
    lobes = tm_core.lobes(DUSTY_GOLD, wi[:, 2])
    f = tm_core.brdf(DUSTY_GOLD, wi, wo)
    np.testing.assert_allclose(f, bsdf.evaluate(lobes, wi, wo), rtol=1e-12)
    np.testing.assert_allclose(tm_core.pdf(DUSTY_GOLD, wi, wo), bsdf.pdf(lobes, wi, wo), rtol=1e-12)
    s = tm_core.sample(DUSTY_GOLD, wi, u)
    assert np.all(s.lobe >= 0)
    np.testing.assert_allclose(
        s.weight, tm_core.brdf(DUSTY_GOLD, wi, s.wo) * s.wo[:, 2:] / s.pdf[:, None], rtol=1e-12
    )
    for k in (0, 17, 299):  # batched == one at a time, through the model too
        np.testing.assert_allclose(tm_core.brdf(DUSTY_GOLD, wi[k], wo[k]), f[k], rtol=1e-12)
        one = tm_core.sample(DUSTY_GOLD, wi[k], u[k])
        np.testing.assert_allclose(one.wo, s.wo[k], rtol=1e-12)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(shapes=hnp.mutually_broadcastable_shapes(num_shapes=3, min_dims=0, max_dims=3, max_side=3))
def test_any_leading_shapes_broadcast(shapes):
    # lobes batch, wi batch, wo batch: results have the broadcast shape and equal the values on
    # explicitly broadcast, flattened inputs.
    (b_lobes, b_wi, b_wo), batch = shapes.input_shapes, shapes.result_shape
    rng = np.random.default_rng(len(b_lobes) * 100 + len(b_wi) * 10 + len(b_wo))
    e = rng.random(b_lobes + (3, RGB)) * 0.3
    alpha = rng.uniform(0.05, 1.0, b_lobes + (3,))
    mu = rng.uniform(0.1, 1.0, b_lobes)
    lobes = make_lobes(mu, e, alpha, [False, True, False], top=DIELECTRIC_TOP)
    wi = random_dirs(rng, int(np.prod(b_wi, dtype=int))).reshape(b_wi + (3,))
    wo = random_dirs(rng, int(np.prod(b_wo, dtype=int))).reshape(b_wo + (3,))
    u = rng.random(b_wo + (3,))
    f, p, s = bsdf.evaluate(lobes, wi, wo), bsdf.pdf(lobes, wi, wo), bsdf.sample(lobes, wi, u)
    assert f.shape == batch + (RGB,) and p.shape == batch and s.wo.shape == batch + (3,)
    flat = make_lobes(
        np.broadcast_to(mu, batch).ravel(),
        np.broadcast_to(e, batch + (3, RGB)).reshape(-1, 3, RGB),
        np.broadcast_to(alpha, batch + (3,)).reshape(-1, 3),
        [False, True, False],
        top=DIELECTRIC_TOP,
    )
    wi_f = np.broadcast_to(wi, batch + (3,)).reshape(-1, 3)
    wo_f = np.broadcast_to(wo, batch + (3,)).reshape(-1, 3)
    np.testing.assert_allclose(f.reshape(-1, RGB), bsdf.evaluate(flat, wi_f, wo_f), rtol=1e-13)
    np.testing.assert_allclose(p.reshape(-1), bsdf.pdf(flat, wi_f, wo_f), rtol=1e-13)
    sf = bsdf.sample(flat, wi_f, np.broadcast_to(u, batch + (3,)).reshape(-1, 3))
    np.testing.assert_allclose(s.weight.reshape(-1, RGB), sf.weight, rtol=1e-13)


# ------------------------------------------------------------------ lobe centres (Lobes.centre)
def _centred(centre, retro=None):
    e = np.array([[0.2, 0.3, 0.1], [0.1, 0.1, 0.2], [0.3, 0.1, 0.1]])
    k = np.asarray(centre, dtype=float)
    return Lobes(np.array(0.6), e, np.array([0.3, 0.15, 0.6]),
                 k < 0 if retro is None else np.asarray(retro), ("primary", "backward", "forward"),
                 np.zeros(3, dtype=int), centre=k)


def test_centres_plus_minus_one_are_the_mirror_and_retro_lobes():
    rng = np.random.default_rng(11)
    wo = rng.normal(size=(500, 3))
    wo[:, 2] = np.abs(wo[:, 2])
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    wi = np.array([0.6, 0.48, 0.64])
    a = _centred([1.0, -1.0, 1.0])
    b = Lobes(a.cos_theta_i, a.energy, a.alpha, a.retro, a.flux, a.component)
    np.testing.assert_allclose(bsdf.evaluate(a, wi, wo), bsdf.evaluate(b, wi, wo), rtol=1e-12)
    np.testing.assert_allclose(bsdf.pdf(a, wi, wo), bsdf.pdf(b, wi, wo), rtol=1e-12)


def test_centre_zero_is_a_lobe_around_the_normal():
    """k = 0: the proxy is the normal, so f does not depend on wi (and f cos peaks there)."""
    lobes = _centred([0.0, 0.0, 0.0])
    t = np.radians(np.arange(0.0, 85.0, 5.0))
    wo = np.stack([np.sin(t), 0 * t, np.cos(t)], axis=-1)
    f1 = bsdf.evaluate(lobes, np.array([0.0, 0.0, 1.0]), wo)
    f2 = bsdf.evaluate(lobes, np.array([0.8, 0.0, 0.6]), wo)
    np.testing.assert_allclose(f1, f2, rtol=1e-12)
    assert np.all(np.diff(f1[:, 0] * wo[:, 2]) < 0)


def test_centre_is_validated():
    with pytest.raises(ValueError, match=r"centre must have shape \(3,\) and values in"):
        _centred([1.0, 2.0, 0.0])
    with pytest.raises(ValueError, match="retro must equal centre < 0"):
        _centred([1.0, 0.0, 0.5], retro=[False, True, False])
