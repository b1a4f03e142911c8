"""GGX kernels: normalisation, Smith identities and the visible-normal sampler."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate, stats

from tm_core.kernels import tables
from tm_core.kernels.ggx import (
    flip,
    microfacet_reflection,
    ndf,
    normalize,
    reflect,
    reflection_pdf,
    sample_vndf,
    smith_g1,
    smith_lambda,
    vndf_pdf,
)
from tm_core.testing import gauss_legendre


def wi_of(mu):
    return np.array([np.sqrt(1.0 - mu * mu), 0.0, mu])


def h_grid(alpha, n_t=24, t_panels=16, n_phi=24, phi_panels=16):
    """Product rule over microfacet normals: stretched polar angle t (tan theta = alpha tan t), phi.

    Returns h (N, 3) and solid-angle weights (N,).
    """
    t, wt = gauss_legendre(n_t, t_panels, 0.0, 0.5 * np.pi)
    phi, wphi = gauss_legendre(n_phi, phi_panels, 0.0, 2.0 * np.pi)
    theta = np.arctan(alpha * np.tan(t))
    dtheta = alpha / (np.cos(t) ** 2 * (1.0 + (alpha * np.tan(t)) ** 2))
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    h = np.stack(np.broadcast_arrays(st * np.cos(phi), st * np.sin(phi), ct), axis=-1)
    h = h.reshape(-1, 3)
    w = ((wt * dtheta)[:, None] * st * wphi[None, :]).ravel()
    return h, w


@pytest.mark.parametrize("alpha", [1e-3, 0.05, 0.3, 1.0])
def test_ndf_projected_area_is_one(alpha):
    """Integral of D(h) cos(theta_h) over the hemisphere of normals = 1."""
    h, w = h_grid(alpha)
    assert np.sum(ndf(h[:, 2], alpha) * h[:, 2] * w) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("alpha", [0.05, 0.5, 1.0])
def test_ndf_closed_form_integral_by_quad(alpha):
    """Same normalisation with adaptive 1-D quadrature in theta_h (independent of the grid)."""
    val, _ = integrate.quad(lambda th: 2 * np.pi * ndf(np.cos(th), alpha) * np.cos(th) * np.sin(th),
                            0, np.pi / 2, points=[np.arctan(alpha)], limit=200, epsabs=1e-12)
    assert val == pytest.approx(1.0, abs=1e-8)
    assert ndf(-0.5, alpha) == 0.0


@pytest.mark.parametrize("alpha", [0.05, 0.4, 1.0])
@pytest.mark.parametrize("mu", [1.0, 0.5, 0.05])
def test_vndf_pdf_normalised(alpha, mu):
    """Smith's projected-area identity: integral of G1(wi) max(0, wi.h) D(h) dh = wi.z."""
    h, w = h_grid(alpha)
    assert np.sum(vndf_pdf(wi_of(mu), h, alpha) * w) == pytest.approx(1.0, abs=2e-6)


def test_smith_g1_limits():
    alpha = np.array([1e-3, 0.1, 0.5, 1.0])
    np.testing.assert_array_equal(smith_g1(1.0, alpha), 1.0)
    np.testing.assert_array_equal(smith_g1(0.0, alpha), 0.0)
    np.testing.assert_array_equal(smith_g1(-0.3, alpha), 0.0)
    assert smith_g1(0.5, 1e-6) == pytest.approx(1.0, abs=1e-7)  # smooth (alpha floored at 1e-4)
    mu = np.linspace(0.01, 1.0, 100)
    assert np.all(np.diff(smith_g1(mu, 0.5)) > 0)
    assert np.all(np.diff(smith_g1(0.3, np.linspace(0.0, 1.0, 100))) <= 0)
    # alpha = 1 closed form: Lambda = (1 / cos - 1) / 2
    np.testing.assert_allclose(smith_lambda(mu, 1.0), 0.5 * (1 / mu - 1), rtol=1e-12)
    assert np.isinf(smith_lambda(0.0, 0.5))


def test_sample_vndf_returns_visible_unit_normals():
    rng = np.random.default_rng(0)
    wi = normalize(rng.normal(size=(1000, 3)) * [1, 1, 0] + [0, 0, 0.05])
    alpha = rng.uniform(0.0, 1.0, 1000)
    h = sample_vndf(wi, alpha, rng.uniform(size=1000), rng.uniform(size=1000))
    np.testing.assert_allclose(np.linalg.norm(h, axis=-1), 1.0, atol=1e-12)
    assert np.all(h[:, 2] >= 0)
    assert np.all(np.sum(wi * h, axis=-1) >= -1e-12)


def _sample_vndf_vector_form(wi, alpha, u1, u2):
    """The sampler in its textbook vector form on the full batch (stretch, normalise, sample the
    cap, unstretch, normalise), with np.linalg.norm: the reference of the test below."""
    a = np.maximum(np.asarray(alpha, dtype=float), 1e-4)[..., None]
    batch = np.broadcast_shapes(wi.shape[:-1], a.shape[:-1], np.shape(u1), np.shape(u2))
    wi = np.broadcast_to(wi, batch + (3,))
    scale = np.concatenate([np.broadcast_to(a, batch + (2,)), np.ones(batch + (1,))], axis=-1)
    v = wi * scale
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    ws = np.divide(v, n, out=np.zeros_like(v), where=n > 0)
    phi = 2.0 * np.pi * np.asarray(u1)
    z = (1.0 - np.asarray(u2)) * (1.0 + ws[..., 2]) - ws[..., 2]
    sin_t = np.sqrt(np.clip(1.0 - z * z, 0.0, 1.0))
    h = (np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), z], axis=-1) + ws) * scale
    h[..., 2] = np.maximum(h[..., 2], 0.0)
    n = np.linalg.norm(h, axis=-1, keepdims=True)
    return np.divide(h, n, out=np.zeros_like(h), where=n > 0)


def test_sample_vndf_and_normalize_equal_their_vector_forms_bit_for_bit():
    """The component-wise sampler (each term on its operands' own broadcast shape) and
    normalize give the vector form's bits: on a flat batch with per-sample alpha, on a product
    grid of uniforms broadcast against the directions (as the ordinate quadrature calls it),
    for a direction along the normal and for zero vectors."""
    rng = np.random.default_rng(5)
    wi = normalize(rng.normal(size=(500, 3)) * [1, 1, 0] + [0, 0, 0.05])
    wi[:, 2] = np.abs(wi[:, 2])
    alpha, u1, u2 = rng.uniform(0.0, 1.0, 500), rng.uniform(size=500), rng.uniform(size=500)
    cases = [(wi, alpha, u1, u2),
             (wi[:40, None, None], np.asarray(0.2), u1[:8, None], u2[None, :30]),
             (np.array([0.0, 0.0, 1.0]), 1e-5, u1, u2),
             (np.zeros((4, 3)), 0.3, u1[:4], u2[:4])]
    for args in cases:
        np.testing.assert_array_equal(sample_vndf(*args), _sample_vndf_vector_form(*args))
    v = rng.normal(size=(300, 3))
    v[:3] = 0.0
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    np.testing.assert_array_equal(normalize(v), np.divide(v, n, out=np.zeros_like(v), where=n > 0))


@pytest.mark.slow
@pytest.mark.parametrize(("mu", "alpha"), [(1.0, 0.3), (0.5, 0.1), (0.5, 0.8), (0.087, 0.5)])
def test_sample_vndf_matches_vndf_pdf_chi2(mu, alpha):
    """Chi-square of sample_vndf against vndf_pdf on a (stretched polar angle, phi) grid."""
    rng = np.random.default_rng(1234)
    n = 200_000
    wi = wi_of(mu)
    h = sample_vndf(np.broadcast_to(wi, (n, 3)), alpha, rng.uniform(size=n), rng.uniform(size=n))
    nb_t, nb_p = 12, 16
    t = np.arctan2(np.sqrt(h[:, 0] ** 2 + h[:, 1] ** 2), alpha * h[:, 2])  # stretched angle
    phi = np.mod(np.arctan2(h[:, 1], h[:, 0]), 2 * np.pi)
    obs, _, _ = np.histogram2d(t, phi, bins=[nb_t, nb_p], range=[[0, np.pi / 2], [0, 2 * np.pi]])
    # expected cell probabilities: Gauss-Legendre inside each cell (the grid aligns with the cells)
    hq, wq = h_grid(alpha, n_t=8, t_panels=nb_t, n_phi=8, phi_panels=nb_p)
    p = (vndf_pdf(wi, hq, alpha) * wq).reshape(nb_t, 8, nb_p, 8).sum(axis=(1, 3))
    assert p.sum() == pytest.approx(1.0, abs=1e-5)
    exp = p.ravel() * n
    keep = exp > 20  # pool the sparse cells into one
    obs_k = np.append(obs.ravel()[keep], obs.ravel()[~keep].sum())
    exp_k = np.append(exp[keep], exp[~keep].sum())
    obs_k, exp_k = obs_k[exp_k > 0], exp_k[exp_k > 0]
    res = stats.chisquare(obs_k, exp_k * obs_k.sum() / exp_k.sum())
    assert res.pvalue > 1e-3, res


def _wo_grid(mu, alpha, n=16, panels=32):
    """Product rule over upper-hemisphere outgoing directions, polar angle psi about the mirror.

    tan(psi / 2) = a tan(v) resolves the peak; for each azimuth chi about the mirror direction the
    horizon wo.z = 0 sits at psi_max(chi) = pi/2 + atan2(sin(theta_i) cos(chi), mu), which is the
    exact upper limit of v, so the grid never straddles the horizon.
    """
    a = max(alpha, 1e-3)
    s = np.sqrt(1 - mu * mu)
    x, wx = gauss_legendre(n, panels, 0.0, 1.0)
    chi, wchi = gauss_legendre(n, panels, 0.0, 2 * np.pi)
    psi_max = 0.5 * np.pi + np.arctan2(s * np.cos(chi), mu)  # (n_chi,)
    v_max = np.arctan(np.tan(0.5 * psi_max) / a)
    v = x[:, None] * v_max[None, :]  # (n_v, n_chi)
    psi = 2 * np.arctan(a * np.tan(v))
    dpsi = 2 * a / (np.cos(v) ** 2 * (1 + (a * np.tan(v)) ** 2)) * v_max[None, :]
    m = flip(wi_of(mu))
    e1 = np.array([mu, 0.0, s])
    e2 = np.array([0.0, 1.0, 0.0])
    sp, cp = np.sin(psi)[..., None], np.cos(psi)[..., None]
    wo = cp * m + sp * (np.cos(chi)[None, :, None] * e1 + np.sin(chi)[None, :, None] * e2)
    w = wx[:, None] * dpsi * np.sin(psi) * wchi[None, :]
    return wo.reshape(-1, 3), w.ravel()


@pytest.mark.parametrize(
    ("mu", "alpha"), [(1.0, 0.5), (0.6, 0.2), (0.3, 0.9), (0.1, 0.3), (0.8, 0.02)]
)
def test_reflection_pdf_integrates_to_upper_fraction(mu, alpha):
    wo, w = _wo_grid(mu, alpha)
    total = np.sum(reflection_pdf(wi_of(mu), wo, alpha) * w)
    assert total == pytest.approx(float(tables.upper_fraction(mu, alpha)), abs=1e-3)
    assert total <= 1.0 + 1e-6


@pytest.mark.parametrize(("mu", "alpha"), [(1.0, 0.5), (0.508, 0.508), (0.2, 0.1)])
def test_microfacet_reflection_albedo_is_gd(mu, alpha):
    wo, w = _wo_grid(mu, alpha)
    albedo = np.sum(microfacet_reflection(wi_of(mu), wo, alpha) * np.maximum(wo[:, 2], 0) * w)
    assert albedo == pytest.approx(float(tables.gd(mu, alpha)), abs=1e-3)


def test_microfacet_reflection_reciprocal_and_pdf_consistent():
    rng = np.random.default_rng(5)
    wi = normalize(rng.normal(size=(500, 3)) * [1, 1, 1] + [0, 0, 1.5])
    wo = normalize(rng.normal(size=(500, 3)) * [1, 1, 1] + [0, 0, 1.5])
    wi[:, 2], wo[:, 2] = np.abs(wi[:, 2]), np.abs(wo[:, 2])
    alpha = rng.uniform(0.01, 1.0, 500)
    np.testing.assert_allclose(
        microfacet_reflection(wi, wo, alpha), microfacet_reflection(wo, wi, alpha), rtol=1e-12
    )
    # f cos(theta_o) / pdf = G1(wo): the VNDF sampling weight of a reflection lobe
    f = microfacet_reflection(wi, wo, alpha)
    p = reflection_pdf(wi, wo, alpha)
    np.testing.assert_allclose(f * wo[:, 2] / p, smith_g1(wo[:, 2], alpha), rtol=1e-10)


def test_reflect_and_flip():
    rng = np.random.default_rng(9)
    w = normalize(rng.normal(size=(50, 3)))
    h = normalize(rng.normal(size=(50, 3)))
    r = reflect(w, h)
    np.testing.assert_allclose(np.linalg.norm(r, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(r * h, -1), np.sum(w * h, -1), atol=1e-12)
    np.testing.assert_allclose(reflect(w, np.array([0.0, 0.0, 1.0])), flip(w), atol=1e-12)
    np.testing.assert_array_equal(normalize(np.zeros((2, 3))), 0.0)
