"""Belcour 2018 baseline (``model="belcour"``): closed forms, adding by hand, published behaviour.

Every expected value is built from the equations of docs/belcour.md § What is implemented or
from physics, never copied from an output.
"""

from __future__ import annotations

import numpy as np
import pytest

import tm_core
from tm_core import Conductor, Dielectric, Diffuse, Medium, Stack, mc
from tm_core.kernels import tables
from tm_core.kernels.fresnel import fresnel_conductor, fresnel_dielectric
from tm_core.models import belcour

GOLD = Conductor(ior=(0.18, 0.54, 1.36), k=(3.42, 2.23, 1.86))
GOLD_ETA = np.array([0.18, 0.54, 1.36])
GOLD_K = np.array([3.42, 2.23, 1.86])
MU = np.array([1.0, 0.9, 0.7, 0.5, 0.3, 0.1])

f = belcour.roughness_to_variance
finv = belcour.variance_to_roughness


def albedo_of(lobes):
    """What a normalized=False mixture integrates to: sum_k e_k GD(mu, alpha_k), (..., C)."""
    gd = tables.gd(np.broadcast_to(lobes.cos_theta_i[..., None], lobes.alpha.shape), lobes.alpha)
    return np.sum(lobes.energy * gd[..., None], axis=-2)


def fig1_stack(sigma_s: float, g: float) -> Stack:
    """Paper Fig. 1: air over a unit-depth non-absorbing HG medium over smooth gold."""
    return Stack((Medium(thickness=1.0, sigma_s=sigma_s, sigma_a=0.0, g=g), GOLD))


# --- the fitted maps --------------------------------------------------------------------------


def test_roughness_variance_maps_are_inverse_and_finite():
    alpha = np.linspace(0.0, 1.0, 101)
    s = f(alpha)
    assert np.all(np.isfinite(s)) and np.all(np.diff(s) > 0)
    np.testing.assert_allclose(finv(s), alpha, atol=1e-9)
    # f(alpha) = alpha^1.1 / (1 - alpha^1.1) away from the clamp.
    np.testing.assert_allclose(f(0.5), 0.5**1.1 / (1 - 0.5**1.1), rtol=1e-14)
    assert finv(np.inf) == 1.0 and finv(0.0) == 0.0


def test_hg_variance_fit_and_clamp():
    g = np.array([0.2, 0.5, 0.9])
    np.testing.assert_allclose(belcour.hg_variance(g), ((1 - g) / g) ** 0.8 / (1 + g), rtol=1e-14)
    assert belcour.hg_variance(1.0) == 0.0
    # g is clamped to [1e-4, 1]: isotropic and backward media get the 1e-4 value.
    top = ((1 - 1e-4) / 1e-4) ** 0.8 / (1 + 1e-4)
    np.testing.assert_allclose(belcour.hg_variance([0.0, -0.5]), [top, top], rtol=1e-14)


# --- closed forms -----------------------------------------------------------------------------


@pytest.mark.parametrize("alpha", [0.0, 0.3, 0.8])
def test_bare_conductor_is_one_fgd_lobe(alpha):
    stack = Stack((Conductor(ior=GOLD_ETA.tolist(), k=GOLD_K.tolist(), alpha=alpha),))
    lobes = belcour.stack_to_lobes(stack, MU)
    assert lobes.energy.shape == (MU.size, 1, 3)
    expected = tables.fgd(MU[:, None], np.full((MU.size, 3), alpha), GOLD_ETA, GOLD_K)
    np.testing.assert_allclose(lobes.energy[:, 0], expected, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(lobes.alpha[:, 0], max(alpha, 1e-4), rtol=1e-9)
    assert lobes.retro.tolist() == [False]
    assert lobes.flux == ("primary",)
    assert lobes.component.tolist() == [0]
    assert lobes.normalized is False and lobes.top is None


def test_ambient_index_divides_the_conductor_constants():
    stack = Stack((GOLD,), ambient_ior=1.33)
    lobes = belcour.stack_to_lobes(stack, MU)
    expected = tables.fgd(MU[:, None], np.zeros((MU.size, 3)), GOLD_ETA / 1.33, GOLD_K / 1.33)
    np.testing.assert_allclose(lobes.energy[:, 0], expected, rtol=1e-12)


@pytest.mark.parametrize("n_coat", [1.3, 1.5, 2.0])
def test_smooth_coat_over_smooth_conductor_matches_two_interface_adding(n_coat):
    """R = R12 + T12 R23 T21 / (1 - R21 R23), R12 = F(mu; n), R23 = F_c(mu_t; (eta, k)/n).

    Smooth coat: the temp roughness is 0, so the lookups are smooth Fresnel; the cosine inside the
    coat is always below the critical angle, so the TIR correction must not act; R21 = R12 and
    T21 = T12 by reciprocity of a smooth interface.
    """
    stack = Stack((Dielectric(n_coat, 0.0), GOLD))
    lobes = belcour.stack_to_lobes(stack, MU)
    mu_t = np.sqrt(1.0 - (1.0 - MU**2) / n_coat**2)[:, None]
    # Exact composition of the table values at the right cosines ...
    R12 = tables.fgd(MU[:, None], np.zeros((MU.size, 3)), np.full(3, n_coat), np.zeros(3))
    R23 = tables.fgd(mu_t, np.zeros((MU.size, 3)), GOLD_ETA / n_coat, GOLD_K / n_coat)
    T12 = 1.0 - R12
    np.testing.assert_allclose(lobes.energy[:, 0], R12, rtol=1e-12)
    np.testing.assert_allclose(lobes.energy[:, 1], T12 * R23 * T12 / (1 - R12 * R23), rtol=1e-12)
    # ... and the physics: analytic Fresnel, to the accuracy of the tabulated smooth Fresnel.
    F12 = fresnel_dielectric(MU, n_coat)[:, None]
    F23 = fresnel_conductor(mu_t, GOLD_ETA / n_coat, GOLD_K / n_coat)
    total = F12 + (1 - F12) ** 2 * F23 / (1 - F12 * F23)
    np.testing.assert_allclose(lobes.energy.sum(axis=-2), total, atol=5e-3)
    # Both lobes are mirror-sharp.
    np.testing.assert_allclose(lobes.alpha, 1e-4)


def test_fig1_medium_closed_form():
    """Medium directly under the ambient: e = T^2 FGD(mu, f^-1(s_HG)), T = (1 + tau) e^-tau.

    The lobe variance is s_HG twice (down and up), so alpha = f^-1(2 s_HG(g)).
    """
    for g in (0.9, 0.5):
        lobes = belcour.stack_to_lobes(fig1_stack(0.755, g), MU)
        tau = 0.755 / MU[:, None]
        T = (1 + tau) * np.exp(-tau)
        s_hg = belcour.hg_variance(g)
        a_tmp = np.full((MU.size, 3), finv(s_hg))
        expected = T * T * tables.fgd(MU[:, None], a_tmp, GOLD_ETA, GOLD_K)
        np.testing.assert_allclose(lobes.energy[:, 0], expected, rtol=1e-12)
        np.testing.assert_allclose(lobes.alpha[:, 0], finv(2 * s_hg), rtol=1e-12)


def test_absorbing_medium_transmits_beer_lambert_plus_single_scatter():
    sigma_s, sigma_a = np.array([0.2, 0.5, 1.0]), np.array([0.3, 0.1, 0.0])
    g = 0.7
    stack = Stack((Medium(0.7, sigma_s.tolist(), sigma_a.tolist(), g=g), GOLD))
    lobes = belcour.stack_to_lobes(stack, MU)
    path = 0.7 / MU[:, None]
    T = (1 + sigma_s * path) * np.exp(-(sigma_s + sigma_a) * path)
    a_tmp = np.full((MU.size, 3), finv(belcour.hg_variance(g)))
    expected = T * T * tables.fgd(MU[:, None], a_tmp, GOLD_ETA, GOLD_K)
    np.testing.assert_allclose(lobes.energy[:, 0], expected, rtol=1e-9)


def _belcour_by_hand(mu, n, a_coat, a_base, eta_b, k_b, medium=None):
    """Coat, optional medium (d, sigma_s, sigma_a, g), conductor: docs/belcour.md written out for
    one incident cosine, step by step (scalars and (3,) channel arrays)."""
    # Interface 1 (air -> coat), state: R0i = Ri0 = 0, T0i = Ti0 = 1, variances 0, j = 1.
    s_r12 = f(a_coat)
    R12 = tables.fgd(np.full(3, mu), np.full(3, finv(0.0 + s_r12)), np.full(3, n), np.zeros(3))
    T12 = 1 - R12
    mu_t = np.sqrt(1 - (1 - mu * mu) / n**2)
    s_t12 = f(a_coat * 0.5 * abs(n - 1) / n)
    s_t21 = f(a_coat * 0.5 * abs(1 / n - 1) * n)
    j12 = n * mu_t / mu
    lobe0 = (R12, finv(0.0 + 1.0 * (0.0 + s_r12 + 0.0)))
    T0i, Ri0, Ti0 = T12, R12, T12  # (R0i = R12 is not needed below)
    s_t0i = s_t12
    s_ri0 = s_r12  # (r21 s_r21 + 0) / r21
    s_ti0 = s_t21
    j0i, ji0 = j12, 1 / j12
    if medium is not None:
        # R = 0, T = (1 + sigma_s d/mu) exp(-sigma_t d/mu), s_t = s_HG(g), j = 1, D = 1.
        d, sigma_s, sigma_a, g = medium
        Tm = (1 + sigma_s * d / mu_t) * np.exp(-(sigma_s + sigma_a) * d / mu_t)
        s_hg = belcour.hg_variance(g)
        T0i, Ti0, Ri0 = T0i * Tm, Tm * Ti0, Tm * Ri0 * Tm
        s_t0i = s_t0i + s_hg
        s_ri0 = s_hg + (s_hg + s_ri0)  # (0 + m_ri (s_t12 + (s_t21 + s_ri0))) / m_ri
        s_ti0 = ji0 * s_hg + s_ti0
    # Conductor, incident cosine mu_t inside the coat; the temp roughness includes s_t0i.
    s_r23 = f(a_base)
    a_tmp = finv(s_t0i + s_r23)
    R23 = tables.fgd(np.full(3, mu_t), np.full(3, a_tmp), eta_b / n, k_b / n)
    if medium is None:
        # TIR at the coat seen from inside: Belcour's escaping fraction = 1 - our trapped one.
        # (Under a medium the reference indexing gives n_{i-1}/n_i = 1: no TIR step.)
        escape = 1.0 - tables.tir(np.array(mu_t), np.array(a_tmp), np.array(1.0 / n))
        Ri0 = Ri0 + (1 - escape) * Ti0
        Ti0 = Ti0 * escape
    D = 1 - Ri0 * R23
    m_R = T0i * R23 * Ti0 / D
    m_rr = np.mean(Ri0 * R23 / D)
    v = s_ti0 + j0i * (s_t0i + s_r23 + m_rr * (s_r23 + s_ri0))
    return np.stack([lobe0[0], m_R]), np.array([lobe0[1], finv(v)])


@pytest.mark.parametrize(
    ("a_coat", "a_base", "medium"),
    [
        (0.4, 0.2, None),
        (0.15, 0.6, None),
        (0.7, 0.0, None),
        (0.3, 0.25, (0.8, np.array([0.3, 0.5, 0.9]), np.array([0.2, 0.1, 0.0]), 0.8)),
        (0.05, 0.0, (2.0, np.array([0.1, 0.1, 0.1]), np.array([0.0, 0.5, 1.0]), -0.3)),
    ],
)
def test_coat_over_conductor_matches_spec_equations_by_hand(a_coat, a_base, medium):
    n = 1.5
    layers = [Dielectric(n, a_coat)]
    if medium is not None:
        d, sigma_s, sigma_a, g = medium
        layers.append(Medium(d, sigma_s.tolist(), sigma_a.tolist(), g))
    layers.append(Conductor(GOLD_ETA.tolist(), GOLD_K.tolist(), a_base))
    lobes = belcour.stack_to_lobes(Stack(tuple(layers)), MU)
    for i, mu in enumerate(MU):
        energy, alpha = _belcour_by_hand(mu, n, a_coat, a_base, GOLD_ETA, GOLD_K, medium)
        np.testing.assert_allclose(lobes.energy[i], energy, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(lobes.alpha[i], np.maximum(alpha, 1e-4), rtol=1e-10)


def test_tir_correction_only_dims_the_base_lobe():
    """The decoupling TIR correction moves energy from Ti0 to Ri0: it can only lower the coat's
    transmission back out, so the base lobe under a rough coat is dimmer than T R23 T / D at the
    uncorrected values, and never negative."""
    n, a = 1.5, 0.6
    lobes = belcour.stack_to_lobes(Stack((Dielectric(n, a), GOLD)), MU)
    mu_t = np.sqrt(1 - (1 - MU**2) / n**2)[:, None]
    R12 = tables.fgd(MU[:, None], np.full((MU.size, 3), a), np.full(3, n), np.zeros(3))
    a_tmp = finv(f(a * 0.5 * (n - 1) / n))
    R23 = tables.fgd(mu_t, np.full((MU.size, 3), a_tmp), GOLD_ETA / n, GOLD_K / n)
    uncorrected = (1 - R12) ** 2 * R23 / (1 - R12 * R23)
    assert np.all(lobes.energy[:, 1] <= uncorrected + 1e-12)
    assert np.all(lobes.energy[:, 1] >= 0)


# --- invariants -------------------------------------------------------------------------------


def random_stack(rng: np.random.Generator) -> Stack:
    layers: list = []
    for _ in range(rng.integers(0, 4)):
        if rng.random() < 0.5:
            layers.append(Dielectric(float(rng.uniform(1.05, 2.5)), float(rng.uniform(0, 1))))
        else:
            layers.append(
                Medium(
                    float(rng.uniform(0.0, 3.0)),
                    rng.uniform(0, 3, 3).tolist(),
                    rng.uniform(0, 1, 3).tolist(),
                    float(rng.uniform(-0.9, 0.95)),
                )
            )
    layers.append(Conductor(rng.uniform(0.1, 3, 3).tolist(), rng.uniform(0, 5, 3).tolist(),
                            float(rng.uniform(0, 1))))
    return Stack(tuple(layers), ambient_ior=float(rng.choice([1.0, 1.0, 1.33, 1.8])))


def test_random_stacks_have_nonnegative_energies_and_albedo_at_most_one():
    rng = np.random.default_rng(20180805)
    mu = np.linspace(0.02, 1.0, 25)
    for _ in range(60):
        stack = random_stack(rng)
        lobes = belcour.stack_to_lobes(stack, mu)
        assert np.all(np.isfinite(lobes.energy)) and np.all(lobes.energy >= 0)
        assert np.all((lobes.alpha >= 1e-4) & (lobes.alpha <= 1))
        assert np.all(lobes.energy.sum(axis=-2) <= 1 + 1e-9)
        alb = albedo_of(lobes)
        assert np.all(alb >= 0) and np.all(alb <= 1 + 1e-9)


def test_batched_equals_one_at_a_time():
    rng = np.random.default_rng(7)
    mu = rng.uniform(0.05, 1.0, (2, 3))
    for _ in range(10):
        stack = random_stack(rng)
        batched = belcour.stack_to_lobes(stack, mu)
        assert batched.energy.shape[:2] == (2, 3) and batched.alpha.shape[:2] == (2, 3)
        for idx in np.ndindex(mu.shape):
            single = belcour.stack_to_lobes(stack, mu[idx])
            np.testing.assert_allclose(batched.energy[idx], single.energy, rtol=1e-13, atol=0)
            np.testing.assert_allclose(batched.alpha[idx], single.alpha, rtol=1e-13, atol=0)


def test_one_mirror_lobe_per_interface_and_conductor_in_stack_order():
    stack = Stack((Dielectric(1.5, 0.2), Medium(1.0, 0.5), Dielectric(1.3, 0.1), GOLD))
    lobes = belcour.stack_to_lobes(stack, MU)
    assert lobes.component.tolist() == [0, 2, 3]
    assert lobes.retro.tolist() == [False] * 3
    assert lobes.flux == ("primary",) * 3


def test_index_matched_interface_and_empty_medium_are_no_components():
    ref = belcour.stack_to_lobes(Stack((Dielectric(1.5, 0.3), Medium(1.0, 0.4, 0.1, 0.6),
                                        GOLD)), MU)
    padded = belcour.stack_to_lobes(
        Stack((Dielectric(1.5, 0.3), Dielectric(1.5, 0.7), Medium(1.0, 0.4, 0.1, 0.6),
               Medium(0.0, 2.0, 1.0, 0.0), GOLD)),
        MU,
    )
    np.testing.assert_allclose(padded.energy[:, 1], 0.0)
    np.testing.assert_allclose(padded.energy[:, [0, 2]], ref.energy, rtol=1e-13)
    np.testing.assert_allclose(padded.alpha[:, [0, 2]], ref.alpha, rtol=1e-13)


def test_diffuse_base_is_rejected():
    stack = Stack((Dielectric(1.5), Diffuse(0.5)))
    msg = r"layers\[1\]: a diffuse base is not supported by model=.belcour. \(no analytic model"
    with pytest.raises(ValueError, match=msg):
        belcour.stack_to_lobes(stack, MU)


# --- published behaviour: Fig. 1 (forward-only media lose energy) ------------------------------


@pytest.mark.parametrize("g", [0.9, 0.0])
def test_fig1_albedo_falls_with_sigma_s_and_below_the_bare_base(g):
    sigmas = np.array([0.1, 0.3, 0.755, 1.5, 3.0])
    albedos = np.stack([albedo_of(belcour.stack_to_lobes(fig1_stack(s, g), MU)) for s in sigmas])
    # Energy loss grows with sigma_s: every scattered photon beyond the first is lost ...
    assert np.all(np.diff(albedos, axis=0) < 0)
    # ... and the non-absorbing medium makes the gold darker than bare gold.
    bare = albedo_of(belcour.stack_to_lobes(Stack((GOLD,)), MU))
    assert np.all(albedos < bare)


@pytest.mark.parametrize("g", [0.9, 0.0])
def test_fig1_belcour_is_below_tm6_for_scattering_media(g):
    """TM6 keeps the back-scattered and multiply scattered light that Belcour's medium loses."""
    for sigma_s in (0.3, 0.755, 2.0):
        stack = fig1_stack(sigma_s, g)
        b = tm_core.albedo(stack, MU, model="belcour")
        t = tm_core.albedo(stack, MU, model="tm6")
        assert np.all(b < t)


# --- through the public API -------------------------------------------------------------------


def test_api_albedo_is_the_plain_lobe_sum():
    """normalized=False: the mixture integrates to sum_k e_k GD(mu, alpha_k) (no E_ss division)."""
    stack = Stack((Dielectric(1.5, 0.3), Medium(0.5, 0.4, 0.1, 0.6),
                   Conductor(GOLD_ETA.tolist(), GOLD_K.tolist(), 0.2)))
    lobes = tm_core.lobes(stack, MU, model="belcour")
    assert lobes.normalized is False
    np.testing.assert_allclose(tm_core.albedo(stack, MU, model="belcour"), albedo_of(lobes),
                               rtol=1e-12)


def test_smooth_coat_over_smooth_conductor_agrees_with_monte_carlo():
    """Smooth interfaces, no medium: Belcour's adding is exact, so it must match the random walk."""
    stack = Stack((Dielectric(1.5, 0.0), GOLD))
    mu = np.array([1.0, 0.5, 0.2])
    est = mc.albedo(stack, mu, n_samples=20000, seed=3)
    b = tm_core.albedo(stack, mu, model="belcour")
    # 4 standard errors plus the documented smooth-Fresnel accuracy of the tables (5e-3 above).
    assert np.all(np.abs(b - est.value) <= 4 * est.stderr + 5e-3)
