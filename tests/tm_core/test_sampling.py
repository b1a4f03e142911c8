"""Chi-square tests of ``bsdf.sample`` against ``bsdf.pdf``, and of the test library itself."""

from __future__ import annotations

import numpy as np
import pytest
from test_bsdf import (
    CONDUCTOR_TOP,
    DIELECTRIC_TOP,
    MIXTURES,
    THETAS,
    TM6_STACKS,
    mixture,
    wi_of,
)

import tm_core
from tm_core import bsdf, testing
from tm_core.kernels import ggx
from tm_core.testing import chi2_test, chi2_test_lobes, direction_from_angles

CASES = [(name, None) for name in sorted(MIXTURES)]
CASES += [("mixed", DIELECTRIC_TOP), ("sharp", CONDUCTOR_TOP)]
#: Every chi-square test of this module that must accept, for the Sidak correction.
N_TESTS = (len(CASES) + len(TM6_STACKS)) * len(THETAS) + 2


@pytest.mark.parametrize("theta_deg", THETAS)
@pytest.mark.parametrize(
    ("name", "top"), CASES, ids=[n + ("" if t is None else "+top") for n, t in CASES]
)
def test_sample_matches_pdf(name, top, theta_deg, tmp_path):
    lobes = mixture(name, theta_deg, top=top)
    result = chi2_test_lobes(
        lobes, wi_of(theta_deg), n_samples=200_000, seed=17, n_tests=N_TESTS,
        dump_dir=tmp_path, name=f"{name}_{theta_deg:g}",
    )
    assert result.accepted, result.report
    assert result.dof > 100  # the histogram resolves the lobes (not everything pooled)


def test_sample_matches_pdf_off_the_xz_plane(tmp_path):
    # wi at azimuth 120 deg: the cells follow wi's plane of incidence.
    lobes = mixture("mixed", 70.0)
    wi = direction_from_angles(70.0, 120.0)
    result = chi2_test_lobes(lobes, wi, seed=3, n_tests=N_TESTS, dump_dir=tmp_path)
    assert result.accepted, result.report


def test_sample_matches_pdf_with_a_batch_of_lobes():
    # One lobe set per sample (batch shape (N,)), as a renderer would call it.
    n = 100_000
    lobes = mixture("mixed", 60.0)
    batched = type(lobes)(
        cos_theta_i=np.full(n, lobes.cos_theta_i),
        energy=np.broadcast_to(lobes.energy, (n,) + lobes.energy.shape),
        alpha=np.broadcast_to(lobes.alpha, (n,) + lobes.alpha.shape),
        retro=lobes.retro, flux=lobes.flux, component=lobes.component,
    )
    wi = np.broadcast_to(wi_of(60.0), (n, 3))
    result = chi2_test(
        lambda u: bsdf.sample(batched, wi, u).wo,
        lambda wo: bsdf.pdf(lobes, wi_of(60.0), wo),
        n_samples=n, seed=5, n_tests=N_TESTS,
    )
    assert result.accepted, result.report


# ----------------------------------------------------------------------------------------------
# The test library: it accepts a correct sampler and rejects wrong ones.
# ----------------------------------------------------------------------------------------------


def _cosine_sampler(u):
    r, phi = np.sqrt(u[:, 1]), 2 * np.pi * u[:, 2]
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u[:, 1])], axis=-1)


def _ggx_pair(alpha_sample, alpha_pdf, theta_deg=60.0):
    wi = wi_of(theta_deg)

    def sample(u):
        wo = ggx.reflect(wi, ggx.sample_vndf(np.broadcast_to(wi, u.shape), alpha_sample,
                                             u[:, 1], u[:, 2]))
        return np.where(wo[:, 2:] > 0, wo, 0.0)

    def pdf(wo):
        return ggx.reflection_pdf(np.broadcast_to(wi, wo.shape), wo, alpha_pdf)

    return sample, pdf


def test_chi2_accepts_cosine_sampling():
    result = chi2_test(_cosine_sampler, lambda wo: wo[:, 2] / np.pi, warp="mu", phi_warp=0.0,
                       seed=1)
    assert result.accepted, result.report
    assert abs(result.pdf_integral - 1) < 1e-9


def test_chi2_accepts_raw_vndf_reflection_with_losses():
    # Raw VNDF reflection loses the draws below the horizon; its pdf integrates to that fraction.
    sample, pdf = _ggx_pair(0.5, 0.5, 80.0)
    result = chi2_test(sample, pdf, seed=2)
    assert result.accepted, result.report
    assert 0.9 < result.valid_fraction < 0.99


def test_chi2_rejects_a_slightly_wrong_roughness():
    sample, pdf = _ggx_pair(0.30, 0.32)
    result = chi2_test(sample, pdf, seed=3)
    assert not result.accepted and result.p_value < 1e-6, result.report


def test_chi2_rejects_a_mirrored_azimuth():
    sample, pdf = _ggx_pair(0.3, 0.3)
    result = chi2_test(lambda u: sample(u) * [-1, 1, 1], pdf, seed=4)
    assert not result.accepted and result.p_value < 1e-6, result.report


def test_chi2_rejects_samples_outside_the_support():
    # pdf claims a cone of 30 deg around the normal only; samples are cosine-distributed.
    def cone_pdf(wo):
        c = np.cos(np.radians(30.0))
        return np.where(wo[:, 2] > c, 1.0 / (2 * np.pi * (1 - c)), 0.0)

    result = chi2_test(_cosine_sampler, cone_pdf, seed=6, integral_tol=1.0)
    assert not result.accepted and "expected count ~0" in result.reason, result.report


def test_chi2_rejects_a_pdf_that_does_not_integrate_to_one():
    result = chi2_test(_cosine_sampler, lambda wo: 1.01 * wo[:, 2] / np.pi, seed=5)
    assert not result.accepted and "> 1" in result.reason


def test_chi2_dumps_histograms(tmp_path):
    result = chi2_test(_cosine_sampler, lambda wo: wo[:, 2] / np.pi, res=(8, 16), n_samples=1000,
                       dump_dir=tmp_path, name="cos")
    data = np.load(result.dump)
    assert data["observed"].shape == data["expected"].shape == (8, 16)
    assert data["observed"].sum() == 1000
    assert "cos: accepted" in result.report or "cos: REJECTED" in result.report


def test_sidak_threshold():
    assert testing.sidak_threshold(0.01, 1) == pytest.approx(0.01)
    t = testing.sidak_threshold(0.01, 20)
    assert (1 - t) ** 20 == pytest.approx(0.99)
    with pytest.raises(ValueError, match="significance"):
        testing.sidak_threshold(1.5, 2)


def test_hemisphere_quadrature_integrates_known_functions():
    wo, w = testing.hemisphere_quadrature(64, 128)
    assert w.sum() == pytest.approx(2 * np.pi, rel=1e-13)
    assert np.sum(w * wo[:, 2]) == pytest.approx(np.pi, rel=1e-13)
    assert np.sum(w * wo[:, 0] ** 2) == pytest.approx(2 * np.pi / 3, rel=1e-12)
    lambertian = testing.directional_albedo_by_integration(
        lambda wi, wo: np.full(wo.shape[:-1] + (2,), 0.5 / np.pi), wi_of(30.0), 64
    )
    np.testing.assert_allclose(lambertian, 0.5, rtol=1e-13)


@pytest.mark.parametrize("theta_deg", [0.0, 60.0, 85.0])
def test_quadrature_resolves_a_sharp_grazing_lobe(theta_deg):
    # The reference: a 4x finer grid. GGX alpha 0.05 is 0.5 deg wide in azimuth at 85 deg.
    wi = wi_of(theta_deg)[None]

    def fn(wo):
        return ggx.reflection_pdf(np.broadcast_to(wi, wo.shape), wo, 0.05)

    fine = testing.integrate_hemisphere(fn, 1024, 2048)
    assert testing.integrate_hemisphere(fn) == pytest.approx(fine, rel=1e-5)


@pytest.mark.parametrize("theta_deg", THETAS)
@pytest.mark.parametrize("stack", TM6_STACKS, ids=lambda s: s.name)
def test_tm6_sample_matches_pdf(stack, theta_deg, tmp_path):
    wi = wi_of(theta_deg)
    lobes = tm_core.lobes(stack, np.cos(np.radians(theta_deg)))
    result = chi2_test_lobes(
        lobes, wi, n_samples=200_000, seed=23, n_tests=N_TESTS, dump_dir=tmp_path,
        name=f"{stack.name}_{theta_deg:g}",
    )
    assert result.accepted, result.report
