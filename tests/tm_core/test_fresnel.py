"""Exact Fresnel reflectance: closed forms, total internal reflection and identities."""

from __future__ import annotations

import numpy as np
import pytest

from tm_core.kernels.fresnel import fresnel_conductor, fresnel_conductor_real, fresnel_dielectric


@pytest.mark.parametrize("n", [1.0, 1.33, 1.5, 2.4, 0.5, 1 / 1.5])
def test_normal_incidence(n):
    expected = ((n - 1) / (n + 1)) ** 2
    assert fresnel_dielectric(1.0, n) == pytest.approx(expected, abs=1e-14)
    assert fresnel_conductor(1.0, n, 0.0) == pytest.approx(expected, abs=1e-14)


@pytest.mark.parametrize(("n", "k"), [(0.18, 3.42), (1.36, 1.86), (2.0, 0.5), (0.05, 4.0)])
def test_conductor_normal_incidence(n, k):
    expected = ((n - 1) ** 2 + k**2) / ((n + 1) ** 2 + k**2)
    assert fresnel_conductor(1.0, n, k) == pytest.approx(expected, abs=1e-13)


def test_grazing_incidence_reflects_everything():
    for eta in (0.5, 1.5, 3.0):
        assert fresnel_dielectric(0.0, eta) == pytest.approx(1.0, abs=1e-12)
        assert fresnel_conductor(0.0, eta, 2.0) == pytest.approx(1.0, abs=1e-12)


def test_total_internal_reflection():
    eta = 1 / 1.5
    cos_crit = np.sqrt(1 - eta**2)
    cos_i = np.linspace(0.0, cos_crit - 1e-9, 50)
    np.testing.assert_array_equal(fresnel_dielectric(cos_i, eta), 1.0)
    np.testing.assert_allclose(fresnel_conductor(cos_i, eta, 0.0), 1.0, atol=1e-12)
    # and continuity: just inside the critical angle the reflectance approaches 1
    assert fresnel_dielectric(cos_crit + 1e-10, eta) > 0.999


def test_brewster_angle_p_polarisation_vanishes():
    """At Brewster's angle R_p = 0, so the unpolarised reflectance is R_s / 2."""
    n = 1.5
    theta_b = np.arctan(n)
    ci = np.cos(theta_b)
    ct = np.sqrt(1 - (1 - ci**2) / n**2)
    rs = ((ci - n * ct) / (ci + n * ct)) ** 2
    assert fresnel_dielectric(ci, n) == pytest.approx(0.5 * rs, rel=1e-12)


def test_kappa_to_zero_equals_dielectric():
    cos_i = np.linspace(0.0, 1.0, 201)
    for eta in (0.4, 0.8, 1.0, 1.5, 3.0):
        np.testing.assert_allclose(
            fresnel_conductor(cos_i, eta, 0.0), fresnel_dielectric(cos_i, eta), atol=1e-12
        )
        # A tiny absorption moves the result continuously. Inside TIR the change is first order in
        # kappa (the evanescent wave is absorbed), elsewhere second order: test O(kappa) scaling
        # away from the critical angle.
        far = np.abs(cos_i - np.sqrt(max(1 - eta**2, 0))) > 1e-2
        dev = [
            np.max(np.abs(fresnel_conductor(cos_i, eta, k) - fresnel_dielectric(cos_i, eta))[far])
            for k in (1e-6, 1e-8)
        ]
        assert dev[0] < 1e-3
        assert dev[1] <= 0.011 * dev[0] + 1e-15


def test_reciprocity_of_refraction():
    """F(eta) at cos_i equals F(1/eta) at the refracted cosine cos_t (Stokes relations)."""
    cos_i = np.linspace(0.0, 1.0, 101)
    for eta in (1.33, 1.5, 2.4):
        cos_t = np.sqrt(1 - (1 - cos_i**2) / eta**2)
        np.testing.assert_allclose(
            fresnel_dielectric(cos_t, 1 / eta), fresnel_dielectric(cos_i, eta), atol=1e-12
        )
        np.testing.assert_allclose(fresnel_conductor(cos_t, 1 / eta, 0.0),
                                   fresnel_conductor(cos_i, eta, 0.0), atol=1e-12)


def test_range_and_broadcasting():
    rng = np.random.default_rng(0)
    cos_i = rng.uniform(size=(4, 1, 1))
    eta = rng.uniform(0.1, 4.0, size=(1, 5, 1))
    kappa = rng.uniform(0.0, 10.0, size=(1, 1, 6))
    f = fresnel_conductor(cos_i, eta, kappa)
    assert f.shape == (4, 5, 6)
    assert np.all((f >= 0) & (f <= 1))
    fd = fresnel_dielectric(cos_i, eta)
    assert fd.shape == (4, 5, 1)
    assert np.all((fd >= 0) & (fd <= 1))


def test_real_form_equals_complex_form():
    cos = np.concatenate([np.linspace(0.0, 1.0, 2001), [1e-12, 1 - 1e-12]])
    eta = np.array([1.5, 1.0, 0.6, 1 / 1.5, 0.18, 2.5, 0.03, 4.0])
    kappa = np.array([0.0, 0.0, 0.0, 0.0, 3.42, 0.7, 0.0, 9.0])
    fast = fresnel_conductor_real(cos, eta[:, None], kappa[:, None])  # (C, n)
    np.testing.assert_array_equal(fresnel_conductor_real(cos[:, None], eta, kappa), fast.T)
    # Both forms lose ~1e-8 to cancellation within 1e-4 of a critical angle; elsewhere 1e-12.
    ref = fresnel_conductor(cos[:, None], eta, kappa).T
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-8)
    diel = kappa == 0
    np.testing.assert_allclose(fast[diel], fresnel_dielectric(cos[:, None], eta[diel]).T,
                               rtol=0, atol=1e-8)
    mu_c = np.sqrt(np.clip(1 - eta[diel] ** 2, 0, 1))[:, None]
    far = np.abs(cos - mu_c) > 1e-4
    np.testing.assert_allclose(fast[diel][far], fresnel_dielectric(cos[:, None], eta[diel]).T[far],
                               rtol=0, atol=1e-12)
    np.testing.assert_array_equal(fast[1], 0.0)  # eta = 1, kappa = 0: no interface
