"""Henyey-Greenstein phase function and the TM6 release fits
(docs/kernels.md#henyey-greenstein-functions)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate, stats

from tm_core.kernels import hg as hg_lib
from tm_core.kernels.hg import (
    backscatter_fraction_exact,
    backscatter_fraction_fit,
    ggx_to_hg,
    hg_phase,
    hg_to_ggx,
    refract_asymmetry,
    sample_hg,
)

# The values of docs/kernels.md#henyey-greenstein-functions (to the printed digits)
G_VALUES = [(0.0, 1.0, 1e-12), (0.05, 0.948, 5e-4), (0.1, 0.881, 5e-4), (0.2, 0.747, 5e-4),
            (0.3, 0.631, 5e-4), (0.5, 0.4575, 5e-5), (0.75, 0.318, 5e-4), (1.0, 0.228, 5e-4)]
ALPHA_VALUES = [(0.99, 0.0137, 5e-5), (0.95, 0.0486, 5e-5), (0.9, 0.0861, 5e-5), (0.8, 0.159, 5e-4),
                (0.6, 0.331, 5e-4), (0.4, 0.589, 5e-4)]


def hg_cdf(x, g):
    """P(cos theta <= x) for HG with asymmetry g != 0 (closed form)."""
    return (1 - g * g) / (2 * g) * (1 / np.sqrt(1 + g * g - 2 * g * x) - 1 / (1 + g))


@pytest.mark.parametrize(("alpha", "g", "tol"), G_VALUES)
def test_ggx_to_hg_values(alpha, g, tol):
    assert ggx_to_hg(alpha) == pytest.approx(g, abs=tol)


@pytest.mark.parametrize(("g", "alpha", "tol"), ALPHA_VALUES)
def test_hg_to_ggx_values(g, alpha, tol):
    assert hg_to_ggx(g) == pytest.approx(alpha, abs=tol)


def test_hg_to_ggx_floor_and_clamps():
    np.testing.assert_array_equal(hg_to_ggx(np.array([0.2, 0.1, 0.0, -0.5, -1.0, -3.0])), 1.0)
    assert hg_to_ggx(1.0) == 1e-4
    assert hg_to_ggx(5.0) == 1e-4
    assert ggx_to_hg(-1.0) == 1.0 and ggx_to_hg(2.0) == ggx_to_hg(1.0)


def test_round_trip_is_exact():
    alpha = np.geomspace(1e-4, 1.0, 400)
    np.testing.assert_allclose(hg_to_ggx(ggx_to_hg(alpha)), alpha, rtol=1e-9, atol=1e-12)


def test_ggx_to_hg_is_decreasing():
    g = ggx_to_hg(np.linspace(0.0, 1.0, 1001))
    assert np.all(np.diff(g) < 0)


def test_backscatter_fit_and_exact_values():
    g = np.array([0.2, 0.5, 0.9, 0.99])
    np.testing.assert_allclose(backscatter_fraction_exact(g), [0.353, 0.171, 0.0229, 0.0021],
                               atol=6e-4)
    np.testing.assert_allclose(backscatter_fraction_fit(g), [0.352, 0.172, 0.0223, 0.0029],
                               atol=6e-4)


def test_backscatter_fit_close_to_exact_everywhere():
    """The quadratic fit stays within 0.01 of the exact value (measured max: see the assert)."""
    g = np.linspace(-0.999, 0.999, 2001)
    err = np.abs(backscatter_fraction_fit(g) - backscatter_fraction_exact(g))
    assert err.max() < 0.01, err.max()


def test_backscatter_symmetry_and_clamp():
    g = np.linspace(0.0, 0.99, 50)
    np.testing.assert_allclose(backscatter_fraction_fit(-g), 1.0 - backscatter_fraction_fit(g))
    np.testing.assert_allclose(backscatter_fraction_exact(-g), 1.0 - backscatter_fraction_exact(g),
                               atol=1e-12)
    assert backscatter_fraction_fit(0.0) == 0.5
    assert backscatter_fraction_exact(0.0) == 0.5
    assert backscatter_fraction_exact(1e-7) == pytest.approx(0.5, abs=1e-6)


@pytest.mark.parametrize("g", [-0.7, 0.0, 0.3, 0.9])
def test_backscatter_exact_is_hg_mass_beyond_90_degrees(g):
    mass, _ = integrate.quad(lambda c: 2 * np.pi * hg_phase(c, g), -1.0, 0.0, epsabs=1e-12)
    assert backscatter_fraction_exact(g) == pytest.approx(mass, abs=1e-9)


@pytest.mark.parametrize("g", [-0.9, -0.3, 0.0, 0.5, 0.95])
def test_hg_phase_normalised_and_mean_cosine(g):
    norm, _ = integrate.quad(lambda c: 2 * np.pi * hg_phase(c, g), -1, 1, epsabs=1e-12,
                             points=[1.0 if g > 0 else -1.0], limit=200)
    mean, _ = integrate.quad(lambda c: 2 * np.pi * c * hg_phase(c, g), -1, 1, epsabs=1e-12,
                             limit=200)
    assert norm == pytest.approx(1.0, abs=1e-8)
    assert mean == pytest.approx(g, abs=1e-8)


def test_refract_asymmetry_values():
    assert refract_asymmetry(0.9, 1 / 1.5) == pytest.approx(0.927, abs=5e-4)
    assert refract_asymmetry(0.9, 1.5) == pytest.approx(0.862, abs=5e-4)
    assert refract_asymmetry(1.0, 1.5) == 1.0  # a collimated beam stays collimated
    assert refract_asymmetry(0.0, 5.0) == 0.0  # clamped at 0 (sqrt of a negative)


@pytest.mark.parametrize("g", [-0.8, -0.2, 0.0, 5e-4, 0.3, 0.9, 0.99])
def test_sample_hg_ks(g):
    rng = np.random.default_rng(42)
    c = sample_hg(np.full(20_000, g), rng.uniform(size=20_000))
    cdf = (lambda x: 0.5 * (x + 1)) if abs(g) < 1e-3 else (lambda x: hg_cdf(x, g))
    res = stats.kstest(c, cdf)
    assert res.pvalue > 1e-3, res


def test_sample_hg_is_inverse_cdf():
    """Deterministic check: the sample at u has CDF u (for g not tiny)."""
    u = np.linspace(0.0, 1.0, 101)[1:-1]
    for g in (-0.6, 0.4, 0.9):
        np.testing.assert_allclose(hg_cdf(sample_hg(g, u), g), u, atol=1e-9)


def test_hg_to_ggx_exp_log_form_equals_pow_form():
    """hg_to_ggx evaluates x ** (1/p) as exp(log(x) / p) (perf): equal to the pow form to 1e-14
    relative over g in [-1, 1] (including the floor at 0.2 and g = 1, where alpha = 1e-4)."""
    from tm_core.kernels import hg

    g = np.concatenate([np.linspace(-1.0, 1.0, 20001), [0.2, 1.0, 0.999999999]])
    gg = np.clip(g, -1.0, 1.0)
    gg = np.maximum(gg, hg.G_FLOOR)
    x = np.maximum((1.0 + hg.G_FIT_C) / (gg + hg.G_FIT_C) - 1.0, 0.0)
    ref = hg.G_FIT_A0 * x ** (1.0 / hg.G_FIT_P)
    ref = np.clip(ref, 1e-4, 1.0)
    np.testing.assert_allclose(hg.hg_to_ggx(g), ref, rtol=1e-14, atol=0.0)


@pytest.mark.parametrize("g", [-0.95, -1e-3, -5e-4, 0.0, 1e-9, 5e-4, 0.00099, 0.00101, 0.5, 0.95])
def test_the_library_cdf_and_quantile_are_exact_at_every_g(g):
    """hg.hg_cdf against the integral of the phase function (adaptive quadrature, and the local
    closed form above where it does not cancel), hg.hg_quantile its inverse, both without a
    branch at small |g| (the distribution is continuous in g: no jump at sample_hg's isotropic
    threshold), and equal to sample_hg's map where that one is not isotropic."""
    c = np.linspace(-1.0, 1.0, 201)
    if abs(g) > 0.05:  # the closed form above cancels as g -> 0
        np.testing.assert_allclose(hg_lib.hg_cdf(c, g), hg_cdf(c, g), rtol=0, atol=1e-13)
    for x in (-0.5, 0.3, 0.9):
        want = integrate.quad(lambda t: 2 * np.pi * hg_phase(t, g), -1, x)[0]
        assert hg_lib.hg_cdf(x, g) == pytest.approx(want, abs=1e-12)
    u = np.linspace(0.0, 1.0, 201)
    np.testing.assert_allclose(hg_lib.hg_cdf(hg_lib.hg_quantile(u, g), g), u, rtol=0, atol=1e-12)
    if abs(g) >= hg_lib.HG_ISOTROPIC:
        np.testing.assert_allclose(hg_lib.hg_quantile(u, g), sample_hg(g, u), rtol=0, atol=1e-12)
