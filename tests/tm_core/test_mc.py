"""The Monte Carlo reference (model="mc") against physics: furnaces, closed forms, reciprocity,
consistency of the BRDF estimator with the analog albedo walk, and determinism.

Error bars: every comparison uses the estimator's own standard error (3 sigma for one number, a
chi-square over many). Sample counts are small; the seeds are fixed.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate, stats

from tm_core import mc
from tm_core.kernels.fresnel import fresnel_conductor, fresnel_conductor_real, fresnel_dielectric
from tm_core.stack import Conductor, Dielectric, Diffuse, Medium, Stack

#: A perfect mirror: n = 1, k = 1e4 gives 1 - F <= 2e-6 per reflection for mu >= 0.01
#: (4e-8 at normal incidence; checked below).
MIRROR = Conductor(ior=1.0, k=1e4)
#: What MIRROR may absorb along a walk: 50 reflections at 2e-6.
MIRROR_LOSS = 1e-4
MUS = np.array([1.0, 0.8, 0.5, 0.25])


def _dir(theta_deg: float, phi_deg: float = 0.0) -> np.ndarray:
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])


def _within(value, expected, stderr, channels: bool = False, atol_exact: float = 1e-12) -> None:
    """MC estimates agree with exact values: one number within 3 standard errors; several
    numbers by a chi-square test (p > 1e-3), which keeps the false-alarm rate of a test with
    many angles at the level of a single 3-sigma check (~0.1-0.3%) and is more sensitive to a
    bias shared by all of them. Values with a zero standard error must match to ``atol_exact``.
    ``channels``: the last axis holds colour channels, which come from the same walks and are
    correlated; each is tested on its own, at p > 1e-3 / C."""
    value, expected, stderr = (np.asarray(v, dtype=float) for v in
                               np.broadcast_arrays(value, expected, stderr))
    if channels:
        n_ch = value.shape[-1]
        for c in range(n_ch):
            _within_one(value[..., c], expected[..., c], stderr[..., c], 1e-3 / n_ch, atol_exact)
        return
    _within_one(value, expected, stderr, 1e-3, atol_exact)


def _within_one(value, expected, stderr, p_min: float, atol_exact: float) -> None:
    exact = stderr == 0
    assert np.all(np.abs(value - expected)[exact] <= atol_exact), (value, expected)
    if np.sum(~exact) == 1:
        z = (value - expected)[~exact] / stderr[~exact]
        assert abs(z[0]) <= 3.0, f"{value} vs {expected}: {z[0]:.2f} sigma"
    elif np.any(~exact):
        _chi2_ok((value - expected)[~exact], stderr[~exact], p_min)


def _chi2_ok(diff: np.ndarray, sigma: np.ndarray, p_min: float = 1e-3) -> None:
    diff, sigma = np.broadcast_arrays(diff, sigma)
    z2 = np.square(diff / sigma)
    p = stats.chi2.sf(z2.sum(), z2.size)
    assert p > p_min, f"chi2 = {z2.sum():.1f} for {z2.size} dof (p = {p:.2e}); worst {z2.max():.1f}"


# --------------------------------------------------------------------------------------------
# furnaces and exact limits (albedo walk)
# --------------------------------------------------------------------------------------------
FURNACE_STACKS = {
    "smooth coat": Stack([Dielectric(1.5), MIRROR]),
    "coat + forward medium": Stack([Dielectric(1.5), Medium(1.0, 2.0, 0.0, 0.7), MIRROR]),
    "medium under ambient, backward": Stack([Medium(1.0, 3.0, 0.0, -0.5), MIRROR]),
    "spectral media, two coats": Stack([
        Medium(0.5, (2.0, 0.5, 0.0), 0.0, 0.3),
        Dielectric(1.3),
        Medium(0.3, (1.0, 2.0, 3.0), 0.0, 0.9),
        Medium(0.3, (0.1, 4.0, 1.0), 0.0, -0.2),
        Dielectric(1.8),
        Dielectric(1.2),
        MIRROR,
    ]),
    "denser ambient (TIR going in)": Stack([Dielectric(1.2), Medium(0.5, 1.0, 0.0, 0.0), MIRROR],
                                           ambient_ior=1.6),
}


@pytest.mark.parametrize("name", [
    pytest.param(k, marks=pytest.mark.slow) if k.startswith("spectral") else k
    for k in FURNACE_STACKS])
def test_white_furnace(name):
    assert np.all(1 - fresnel_conductor(np.linspace(0.01, 1, 100), 1.0, 1e4) <= 2e-6)
    est = mc.albedo(FURNACE_STACKS[name], MUS, 4000, seed=1)
    assert np.all(np.abs(est.value - 1.0) <= 3 * est.stderr + MIRROR_LOSS), est


def test_bare_smooth_conductor_is_fresnel():
    eta, k = np.array([0.2, 0.9, 1.5]), np.array([3.0, 2.5, 2.0])
    est = mc.albedo(Stack([Conductor(tuple(eta), tuple(k))]), MUS, 200, seed=0)
    np.testing.assert_allclose(est.value, fresnel_conductor(MUS[:, None], eta, k), rtol=1e-12)
    assert np.all(est.stderr < 1e-7)  # round-off of the variance sums only


def test_conductor_index_is_relative_to_the_medium_above():
    # an index-matched coat (n = 1.5 over the ambient 1.5) leaves only the conductor, seen from 1.5
    st = Stack([Dielectric(1.5), Conductor(0.3, 3.0)], ambient_ior=1.5)
    est = mc.albedo(st, MUS, 100, seed=0)
    np.testing.assert_allclose(est.value[:, 0], fresnel_conductor(MUS, 0.2, 2.0), rtol=1e-12)


@pytest.mark.parametrize("eta", [1.33, 1.5, 2.0])
def test_smooth_dielectric_over_black_is_fresnel(eta):
    est = mc.albedo(Stack([Dielectric(eta), Diffuse(0.0)]), MUS, 20000, seed=2)
    _within(est.value[:, 0], fresnel_dielectric(MUS, eta), est.stderr[:, 0])


def test_absorbing_medium_under_smooth_coat_closed_form():
    # coat T, R (outside), R_in (inside) and a mirror F_c through a pure absorber: geometric series
    eta, tau, nc, kc = 1.5, 0.3, 0.4, 2.5
    st = Stack([Dielectric(eta), Medium(1.0, 0.0, tau), Conductor(nc, kc)])
    est = mc.albedo(st, MUS, 20000, seed=3)
    r = fresnel_dielectric(MUS, eta)
    mu_t = np.sqrt(1 - (1 - MUS**2) / eta**2)
    a = fresnel_conductor(mu_t, nc / eta, kc / eta) * np.exp(-2 * tau / mu_t)
    r_in = fresnel_dielectric(mu_t, 1 / eta)
    expected = r + (1 - r) ** 2 * a / (1 - r_in * a)
    _within(est.value[:, 0], expected, est.stderr[:, 0])


def _internal_diffuse_reflectance(eta: float) -> float:
    """K = 1 - (1 - Fbar_ext) / eta^2, the internal diffuse reflectance of a smooth coat: by
    reciprocity its diffuse transmittance from inside is the one from outside, 1 - Fbar_ext, over
    eta^2; Fbar_ext = 2 int F(mu) mu dmu from outside."""
    fbar = 2 * integrate.quad(lambda m: fresnel_dielectric(m, eta) * m, 0, 1, epsabs=1e-12)[0]
    return 1 - (1 - fbar) / eta**2


def test_internal_diffuse_reflectance_is_the_cosine_weighted_internal_fresnel():
    # the identity behind K (TIR included), checked by quadrature from the inside
    for eta in (1.3, 1.5, 1.7):
        k_in = 2 * integrate.quad(lambda m, eta=eta: fresnel_dielectric(m, 1 / eta) * m, 0, 1,
                                  points=[np.sqrt(1 - 1 / eta**2)], epsabs=1e-12)[0]
        assert k_in == pytest.approx(_internal_diffuse_reflectance(eta), abs=1e-9)


@pytest.mark.parametrize("eta, rho", [(1.3, 0.8), (1.5, 0.5), (1.7, 0.2), (1.5, 1.0)])
def test_interfaced_lambertian_closed_form(eta, rho):
    """E(mu) = F(mu) + (1 - F(mu)) rho (1 - K) / (1 - rho K): the light that enters is
    collimated, but after the first diffuse bounce it escapes with the angle-independent 1 - K."""
    k = _internal_diffuse_reflectance(eta)
    f = fresnel_dielectric(MUS, eta)
    expected = f + (1 - f) * rho * (1 - k) / (1 - rho * k)
    est = mc.albedo(Stack([Dielectric(eta), Diffuse(rho)]), MUS, 20000, seed=4)
    _within(est.value[:, 0], expected, est.stderr[:, 0])


def test_interfaced_lambertian_anchor_table():
    # values of the closed form tabulated once by hand (normal incidence): E(0) = 0.316 for
    # eta = 1.5, rho = 0.5 and 0.579 for eta = 1.7, rho = 0.8; they pin the helper above
    for eta, rho, e0 in ((1.5, 0.5, 0.316), (1.7, 0.8, 0.579)):
        k = _internal_diffuse_reflectance(eta)
        f0 = fresnel_dielectric(1.0, eta)
        assert f0 + (1 - f0) * rho * (1 - k) / (1 - rho * k) == pytest.approx(e0, abs=6e-4)


def test_spectral_medium_equals_grey_runs_per_channel():
    """Hero-channel MIS: a spectral medium gives, per channel, the grey medium of that channel."""
    ss, sa = (4.0, 1.0, 0.2), (0.05, 0.5, 0.0)
    spec = mc.albedo(Stack([Dielectric(1.4), Medium(1.0, ss, sa, 0.6), Diffuse(0.3)]),
                     MUS[1:3], 6000, seed=5)
    diff, sigma = [], []
    for c in range(3):
        grey = mc.albedo(Stack([Dielectric(1.4), Medium(1.0, ss[c], sa[c], 0.6), Diffuse(0.3)]),
                         MUS[1:3], 6000, seed=6 + c)
        diff.append(spec.value[:, c] - grey.value[:, 0])
        sigma.append(np.hypot(spec.stderr[:, c], grey.stderr[:, 0]))
    _chi2_ok(np.array(diff), np.array(sigma))


def _single_scatter_albedo(mu_i: float, tau: float, g: float) -> float:
    """Albedo of single scattering in a slab over a black base (no interface)."""
    def f(mu_o, phi):
        wi = np.array([np.sqrt(1 - mu_i**2), 0.0, -mu_i])  # travel in
        wo = np.array([np.sqrt(1 - mu_o**2) * np.cos(phi), np.sqrt(1 - mu_o**2) * np.sin(phi),
                       mu_o])
        cos = wi @ wo
        p = (1 - g * g) / (4 * np.pi * (1 + g * g - 2 * g * cos) ** 1.5)
        return p * (1 - np.exp(-tau * (1 / mu_i + 1 / mu_o))) / (mu_i + mu_o) * mu_o
    return integrate.dblquad(f, 0, 2 * np.pi, 0, 1, epsabs=1e-10)[0]


def test_thin_slab_albedo_is_single_scattering():
    tau, mu_i = 0.01, 0.5
    est = mc.albedo(Stack([Medium(1.0, tau, 0.0, 0.0), Diffuse(0.0)]), mu_i, 200_000, seed=7)
    expected = _single_scatter_albedo(mu_i, tau, 0.0)
    # double scattering is O(tau ln(1/tau)) relative to single scattering (~5% here): the
    # sample count keeps 3 sigma above it, so this is a limit test, not a multiple-scattering one
    assert 3 * est.stderr[0] > expected * tau * np.log(1 / tau)
    _within(est.value[0], expected, est.stderr[0])


# --------------------------------------------------------------------------------------------
# BRDF estimator
# --------------------------------------------------------------------------------------------
def _chandrasekhar_h(omega: float, mu: np.ndarray, n: int = 96) -> np.ndarray:
    """Chandrasekhar's H function of isotropic scattering, by Nystrom iteration of
    1/H(mu) = 1 - (omega/2) mu int_0^1 H(m) / (mu + m) dm."""
    x, wq = np.polynomial.legendre.leggauss(n)
    m, wq = 0.5 * (x + 1), 0.5 * wq
    h = np.ones(n)
    for _ in range(500):
        h_new = 1.0 / (1.0 - 0.5 * omega * m * np.sum(wq * h / (m[:, None] + m), axis=1))
        if np.max(np.abs(h_new - h)) < 1e-14:
            break
        h = h_new
    mu = np.asarray(mu, dtype=float)
    return 1.0 / (1.0 - 0.5 * omega * mu * np.sum(wq * h / (mu[..., None] + m), axis=-1))


def test_chandrasekhar_h_moment():
    # the exact zeroth moment (omega / 2) int_0^1 H = 1 - sqrt(1 - omega) checks the solver
    om = SEMI_INFINITE_OMEGA
    x, wq = np.polynomial.legendre.leggauss(200)
    h0 = 0.5 * np.sum(wq * _chandrasekhar_h(om, 0.5 * (x + 1)))
    assert 0.5 * om * h0 == pytest.approx(1 - np.sqrt(1 - om), abs=1e-9)


SEMI_INFINITE_OMEGA = 0.9
#: 200 mean free paths of an isotropic medium over a black base: a half-space to e^-200.
SEMI_INFINITE = Stack([Medium(200.0, SEMI_INFINITE_OMEGA, 1 - SEMI_INFINITE_OMEGA, 0.0),
                       Diffuse(0.0)])


def test_semi_infinite_isotropic_albedo_is_chandrasekhar():
    """Multiple scattering, exactly: E(mu) = 1 - H(mu) sqrt(1 - omega)."""
    om = SEMI_INFINITE_OMEGA
    est = mc.albedo(SEMI_INFINITE, MUS, 20000, seed=8)
    _within(est.value[:, 0], 1 - _chandrasekhar_h(om, MUS) * np.sqrt(1 - om), est.stderr[:, 0])


def test_semi_infinite_isotropic_brdf_is_chandrasekhar():
    """f(wi, wo) = omega / (4 pi) H(mu_i) H(mu_o) / (mu_i + mu_o), all orders of scattering."""
    om = SEMI_INFINITE_OMEGA
    wi = np.stack([_dir(0), _dir(30), _dir(60, 90), _dir(80)])
    wo = np.stack([_dir(45, 180), _dir(30, 180), _dir(20, 45), _dir(70, 120)])
    est = mc.brdf(SEMI_INFINITE, wi, wo, 4000, seed=9)
    mi, mo = wi[:, 2], wo[:, 2]
    expected = om / (4 * np.pi) * _chandrasekhar_h(om, mi) * _chandrasekhar_h(om, mo) / (mi + mo)
    _within(est.value[:, 0], expected, est.stderr[:, 0])


BRDF_STACKS = {
    "smooth coat / lambert": (Stack([Dielectric(1.5), Diffuse(0.5)]), True),
    "smooth coat / rough metal": (Stack([Dielectric(1.5), Conductor((0.2, 1.0), (3.0, 2.0), 0.4)]),
                                  True),
    "rough coat / lambert": (Stack([Dielectric(1.5, 0.4), Diffuse((0.2, 0.5, 0.8))]), False),
    "medium / lambert": (Stack([Medium(0.5, 1.0, 0.2, 0.5), Diffuse(0.7)]), False),
    "rough coat / medium / rough metal": (Stack([
        Dielectric(1.5, 0.3), Medium(0.5, 1.0, 0.2, 0.5), Conductor(0.2, 3.0, 0.4)]), False),
    "two coats, media / lambert": (Stack([
        Dielectric(1.3, 0.0), Medium(0.3, 2.0, 0.0, 0.7), Dielectric(1.8, 0.3), Diffuse(0.6)]),
        True),
    "denser ambient (exit sample can fail)": (Stack([
        Dielectric(1.2, 0.2), Medium(0.5, 1.0, 0.1, 0.3), Diffuse(0.5)], ambient_ior=1.5), False),
    "medium under ambient / rough coat / medium / mirror": (Stack([
        Medium(0.3, 1.0, 0.1, 0.3), Dielectric(1.5, 0.3), Medium(0.5, 1.0, 0.1, -0.3),
        Conductor(0.2, 3.0)]), False),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(BRDF_STACKS))
def test_brdf_integrates_to_albedo(name):
    """pi * mean f(wi, wo) over cosine-distributed wo equals the albedo walk (minus the smooth
    top's mirror reflection, a delta the BRDF leaves out)."""
    st, smooth_top = BRDF_STACKS[name]
    mu_i = 0.6
    wi = np.array([np.sqrt(1 - mu_i**2), 0.0, mu_i])
    alb = mc.albedo(st, mu_i, 40000, seed=9)
    e = alb.value
    if smooth_top:
        e = e - fresnel_dielectric(mu_i, st.layers[0].ior)
    rng = np.random.default_rng(10)
    m = 300
    u1, u2 = rng.random(m), rng.random(m)
    wo = np.stack([np.sqrt(u1) * np.cos(2 * np.pi * u2), np.sqrt(u1) * np.sin(2 * np.pi * u2),
                   np.sqrt(1 - u1)], axis=-1)
    f = mc.brdf(st, wi, wo, 300, seed=11).value
    vals = np.pi * f
    integral = vals.mean(axis=0)
    err = vals.std(axis=0, ddof=1) / np.sqrt(m)
    _within(integral, e, np.hypot(err, alb.stderr), channels=True)


RECIPROCITY_STACKS = {
    "rough coat / lambert": Stack([Dielectric(1.5, 0.3), Diffuse(0.6)]),
    "medium / rough metal": Stack([Medium(0.7, 1.5, 0.1, 0.6), Conductor(0.2, 3.0, 0.3)]),
    "smooth coat / medium / mirror": Stack([Dielectric(1.4), Medium(0.5, 2.0, 0.1, 0.3),
                                            Conductor(0.2, 3.0)]),
    "rough coat / rough coat / metal": Stack([Dielectric(1.3, 0.2), Medium(0.3, 1.0, 0.0, 0.8),
                                              Dielectric(1.7, 0.3), Conductor(0.2, 3.0, 0.2)]),
    "denser ambient, rough coat": Stack([Dielectric(1.2, 0.2), Medium(0.5, 1.0, 0.1, 0.3),
                                         Diffuse(0.5)], ambient_ior=1.5),
    "rough coat / smooth coat / lambert (chain through a smooth interior)": Stack([
        Dielectric(1.4, 0.25), Dielectric(1.8), Diffuse(0.7)]),
    "two consecutive spectral media / lambert": Stack([
        Dielectric(1.4, 0.3), Medium(0.3, (2.0, 0.5, 1.0), 0.1, 0.8),
        Medium(0.4, 1.0, (0.0, 0.3, 0.1), -0.3), Diffuse(0.6)]),
}


@pytest.mark.slow
def test_splitting_a_medium_changes_nothing():
    """One medium or the same medium in two consecutive parts: the same albedo and BRDF (the
    same physical stack, so any dependence on the split is a bug); an index-matched interface is
    dropped outright."""
    whole = Stack([Dielectric(1.4, 0.2), Medium(0.6, 2.0, 0.1, 0.5), Conductor(0.2, 3.0, 0.3)])
    split = Stack([Dielectric(1.4, 0.2), Medium(0.2, 2.0, 0.1, 0.5), Medium(0.4, 2.0, 0.1, 0.5),
                   Dielectric(1.4, 0.6), Conductor(0.2, 3.0, 0.3)])
    mu = np.array([0.9, 0.5, 0.2])
    a, b = mc.albedo(whole, mu, 4000, seed=25), mc.albedo(split, mu, 4000, seed=26)
    _chi2_ok(a.value - b.value, np.hypot(a.stderr, b.stderr))
    wi, wo = np.stack([_dir(30), _dir(60, 40)]), np.stack([_dir(45, 180), _dir(20, 10)])
    fa, fb = mc.brdf(whole, wi, wo, 2000, seed=27), mc.brdf(split, wi, wo, 2000, seed=28)
    _chi2_ok(fa.value - fb.value, np.hypot(fa.stderr, fb.stderr))


@pytest.mark.parametrize("name", list(RECIPROCITY_STACKS))
def test_brdf_reciprocity(name):
    st = RECIPROCITY_STACKS[name]
    wi = np.stack([_dir(20), _dir(50, 30), _dir(70, 200), _dir(35, 0)])
    wo = np.stack([_dir(60, 170), _dir(10, 250), _dir(45, 20), _dir(35, 180)])
    a = mc.brdf(st, wi, wo, 3000, seed=12)
    b = mc.brdf(st, wo, wi, 3000, seed=13)
    assert np.all(a.value > 0)
    _chi2_ok(a.value - b.value, np.hypot(a.stderr, b.stderr))


def test_brdf_top_lobe_only_without_transmission():
    # a rough dielectric over a black base: f is exactly the reflection lobe (no walk noise)
    st = Stack([Dielectric(1.5, 0.3), Diffuse(0.0)])
    wi, wo = _dir(40), np.stack([_dir(40, 180), _dir(10, 90)])
    est = mc.brdf(st, wi, wo, 100, seed=0)
    from tm_core.mc.kernels import dielectric_eval

    f = dielectric_eval(np.broadcast_to(wi, wo.shape), wo, 1.0, 1.5, 0.3)[0]
    np.testing.assert_allclose(est.value[:, 0], f, rtol=1e-12)
    assert np.all(est.stderr == 0)


def test_brdf_zero_below_the_horizon():
    st = Stack([Dielectric(1.5, 0.3), Diffuse(0.5)])
    est = mc.brdf(st, _dir(30), np.stack([_dir(120), _dir(30, 180)]), 100, seed=0)
    assert est.value[0, 0] == 0.0 and est.value[1, 0] > 0.0


# --------------------------------------------------------------------------------------------
# API contract
# --------------------------------------------------------------------------------------------
def test_deterministic_for_a_seed_and_shapes():
    st = Stack([Dielectric(1.5, 0.2), Medium(0.5, (1.0, 2.0), 0.1, 0.3), Diffuse((0.5, 0.7))])
    mu = np.array([[1.0, 0.5], [0.3, 0.9]])
    a1 = mc.albedo(st, mu, 500, seed=3)
    a2 = mc.albedo(st, mu, 500, seed=3)
    a3 = mc.albedo(st, mu, 500, seed=4)
    assert a1.value.shape == a1.stderr.shape == (2, 2, 2)
    np.testing.assert_array_equal(a1.value, a2.value)
    np.testing.assert_array_equal(a1.stderr, a2.stderr)
    assert not np.array_equal(a1.value, a3.value)
    np.testing.assert_array_equal(mc.albedo(st, 0.3, 500, seed=3).value, a1.value[1, 0])
    wi = np.broadcast_to(_dir(30), (3, 3))
    wo = np.stack([_dir(10), _dir(40, 180), _dir(60, 90)])
    b1 = mc.brdf(st, wi, wo, 300, seed=5)
    b2 = mc.brdf(st, wi, wo, 300, seed=5)
    assert b1.value.shape == (3, 2)
    np.testing.assert_array_equal(b1.value, b2.value)


def test_progress_is_reported_and_ends_at_one():
    seen: list[float] = []
    mc.albedo(Stack([Dielectric(1.5), Diffuse(0.5)]), 0.7, 2000, seed=0, progress=seen.append)
    assert seen and seen[-1] == 1.0
    assert all(0.0 <= f <= 1.0 for f in seen) and seen == sorted(seen)


def test_stats_count_walks_and_events():
    s = mc.WalkStats()
    mc.albedo(Stack([Dielectric(1.5), Diffuse(0.5)]), np.array([0.5, 1.0]), 1000, stats=s)
    assert s.walks == 2000 and s.events >= 2000 and s.seconds > 0


def test_bad_input_raises():
    st = Stack([Diffuse(0.5)])
    with pytest.raises(ValueError, match="cos_theta_i"):
        mc.albedo(st, 0.0)
    with pytest.raises(ValueError, match="n_samples"):
        mc.albedo(st, 0.5, n_samples=1)
    with pytest.raises(ValueError, match="wi, wo"):
        mc.brdf(st, np.zeros(2), np.zeros(2))


# --------------------------------------------------------------------------------------------
# rough dielectric kernel: sampled weights against quadrature of the evaluated BSDF
# --------------------------------------------------------------------------------------------
def _hemisphere_quadrature(n_mu: int = 200, n_phi: int = 128):
    """Gauss-Legendre in mu x midpoint in phi; for alpha >= 0.3 lobes good to ~1e-5."""
    x, wq = np.polynomial.legendre.leggauss(n_mu)
    mu, wmu = 0.5 * (x + 1), 0.5 * wq
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    m, p = np.meshgrid(mu, phi, indexing="ij")
    s = np.sqrt(1 - m * m)
    dirs = np.stack([s * np.cos(p), s * np.sin(p), m], axis=-1).reshape(-1, 3)
    weights = (wmu[:, None] * np.full(n_phi, 2 * np.pi / n_phi)).reshape(-1)
    return dirs, weights


@pytest.mark.parametrize("from_above", [True, False])
def test_rough_dielectric_sampling_matches_evaluation(from_above):
    """E[weight] of reflection and refraction samples = the quadrature of f |cos| (flux form),
    for arrival from the denser side too (TIR region)."""
    from tm_core.mc.kernels import dielectric_eval, dielectric_sample

    alpha, n_a, n_b = 0.4, 1.0, 1.5
    th = np.radians(50.0)
    x = np.array([np.sin(th), 0.0, np.cos(th)] if from_above else [np.sin(th), 0.0, -np.cos(th)])
    n = 200_000
    rng = np.random.default_rng(14)
    u = rng.random((n, 3))
    w_in = np.broadcast_to(-x, (n, 3)).copy()
    _, wgt, _, refr = dielectric_sample(w_in, n_a, n_b, alpha, u[:, 0], u[:, 1], u[:, 2])
    dirs, qw = _hemisphere_quadrature()
    for transmitted in (False, True):
        sel = refr == transmitted
        mc_val = np.where(sel, wgt, 0.0)
        same_side = (not transmitted)
        y = dirs if (same_side == from_above) else dirs * np.array([1, 1, -1])
        f = dielectric_eval(np.broadcast_to(x, y.shape), y, n_a, n_b, alpha)[0]
        quad = np.sum(f * np.abs(y[:, 2]) * qw)
        _within(mc_val.mean(), quad, mc_val.std() / np.sqrt(n) + 2e-4)


def test_rough_dielectric_over_black_is_the_reflection_integral():
    from tm_core.mc.kernels import dielectric_eval

    st = Stack([Dielectric(1.5, 0.3), Diffuse(0.0)])
    est = mc.albedo(st, MUS, 20000, seed=15)
    dirs, qw = _hemisphere_quadrature()
    for i, mu in enumerate(MUS):
        x = np.broadcast_to([np.sqrt(1 - mu * mu), 0.0, mu], dirs.shape)
        quad = np.sum(dielectric_eval(x, dirs, 1.0, 1.5, 0.3)[0] * dirs[:, 2] * qw)
        _within(est.value[i, 0], quad, est.stderr[i, 0] + 2e-4)


def test_conductor_fresnel_of_the_walk_equals_the_reference():
    """The real-arithmetic form the walk uses, in its layout (cosines (n, 1), channels (C,)), at
    the materials of these tests: MIRROR's k = 1e4, an index-matched base, a dielectric base
    with total internal reflection."""
    mu = np.linspace(0.0, 1.0, 1001)[:, None]
    eta = np.array([0.2, 1.0, 1.5, 3.0, 1.0, 0.05])
    kappa = np.array([3.0, 0.0, 1e-3, 1e4, 1e4, 0.0])
    np.testing.assert_allclose(fresnel_conductor_real(mu, eta, kappa),
                               fresnel_conductor(mu, eta, kappa), atol=1e-13)


# --------------------------------------------------------------------------------------------
# tm6 against mc where tm6 is exact: no medium, smooth interfaces, smooth conductor
# --------------------------------------------------------------------------------------------
TM6_EXACT_STACKS = {
    "bare conductor": Stack([Conductor((0.2, 0.9, 1.5), (3.0, 2.5, 2.0))]),
    "smooth coat / smooth conductor": Stack([Dielectric(1.5), Conductor((0.2, 0.9), (3.0, 2.5))]),
    "two smooth coats / smooth conductor": Stack([Dielectric(1.3), Dielectric(1.8),
                                                  Conductor(0.4, 2.5)]),
    "denser ambient, smooth coat": Stack([Dielectric(1.2), Conductor(1.1, 3.0)], ambient_ior=1.5),
}


@pytest.mark.parametrize("name", list(TM6_EXACT_STACKS))
def test_tm6_equals_mc_where_tm6_is_exact(name):
    import tm_core

    st = TM6_EXACT_STACKS[name]
    mu = np.cos(np.radians([0.0, 30.0, 60.0, 85.0]))
    ref = mc.albedo(st, mu, 20000, seed=16)
    tm6 = tm_core.albedo(st, mu, model="tm6")
    # stderr 0 (bare conductor): both are the exact Fresnel value
    _within(tm6, ref.value, ref.stderr, channels=True, atol_exact=1e-9)


def test_brdf_of_a_bare_rough_conductor_is_the_microfacet_brdf():
    from tm_core.mc.kernels import conductor_eval

    eta, kappa = np.array([0.2, 1.1]), np.array([3.0, 2.0])
    st = Stack([Conductor(tuple(eta), tuple(kappa), 0.3)])
    wi = np.broadcast_to(_dir(40), (3, 3))
    wo = np.stack([_dir(40, 180), _dir(10, 90), _dir(75, 10)])
    est = mc.brdf(st, wi, wo, 50, seed=0)
    np.testing.assert_allclose(est.value, conductor_eval(wi, wo, eta, kappa, 0.3)[0], rtol=1e-12)


@pytest.mark.parametrize("eta, rho", [(1.5, 0.5), (1.3, 0.9)])
def test_brdf_of_the_interfaced_lambertian_closed_form(eta, rho):
    """f = T(mu_i) T(mu_o) rho / (pi eta^2 (1 - rho K)) for a smooth coat over a Lambertian
    base (the diffuse part; the coat's own reflection is a delta)."""
    k = _internal_diffuse_reflectance(eta)
    wi = np.stack([_dir(0), _dir(30), _dir(70, 40)])
    wo = np.stack([_dir(45, 180), _dir(60, 10), _dir(20, 300)])
    est = mc.brdf(Stack([Dielectric(eta), Diffuse(rho)]), wi, wo, 4000, seed=17)
    t = (1 - fresnel_dielectric(wi[:, 2], eta)) * (1 - fresnel_dielectric(wo[:, 2], eta))
    _within(est.value[:, 0], t * rho / (np.pi * eta**2 * (1 - rho * k)), est.stderr[:, 0])


@pytest.mark.slow
def test_random_stacks_conserve_energy_and_stay_finite():
    """Lossless-or-lossy random stacks: albedo finite, >= 0 and <= 1 within noise, brdf >= 0."""
    rng = np.random.default_rng(18)
    for _ in range(8):
        layers = []
        for _ in range(rng.integers(1, 4)):
            if rng.random() < 0.6:
                layers.append(Dielectric(float(rng.uniform(1.0, 2.2)),
                                         float(rng.choice([0.0, rng.uniform(0.01, 0.8)]))))
            if rng.random() < 0.6:
                layers.append(Medium(float(rng.uniform(0.0, 2.0)),
                                     tuple(rng.uniform(0, 3, 3)), tuple(rng.uniform(0, 0.5, 3)),
                                     float(rng.uniform(-0.9, 0.95))))
        if rng.random() < 0.5:
            layers.append(Conductor(tuple(rng.uniform(0.1, 2.0, 3)), tuple(rng.uniform(0, 5, 3)),
                                    float(rng.choice([0.0, rng.uniform(0.01, 0.8)]))))
        else:
            layers.append(Diffuse(tuple(rng.uniform(0, 1, 3))))
        st = Stack(layers, ambient_ior=float(rng.choice([1.0, 1.33])))
        est = mc.albedo(st, np.array([1.0, 0.4, 0.05]), 1000, seed=19)
        assert np.all(np.isfinite(est.value)) and np.all(est.value >= 0)
        assert np.all(est.value <= 1 + 3 * est.stderr + 1e-9), (st, est)
        f = mc.brdf(st, _dir(50), np.stack([_dir(50, 180), _dir(85, 20)]), 200, seed=20)
        assert np.all(np.isfinite(f.value)) and np.all(f.value >= 0) and np.all(f.stderr >= 0)


@pytest.mark.slow
def test_results_do_not_depend_on_batching(monkeypatch):
    """Counter-based random numbers: a direction's estimate is fixed by (stack, direction,
    n_samples, seed), whatever else is in the batch and however the walks are pooled."""
    st = Stack([Dielectric(1.5, 0.2), Medium(1.0, (3.0, 1.0, 0.3), 0.05, 0.5), Diffuse(0.6)])
    mu = np.array([0.9, 0.4, 0.7])
    full = mc.albedo(st, mu, 300, seed=21)
    monkeypatch.setattr(mc, "CHUNK", 120)  # at most 120 live walks: many refills
    monkeypatch.setattr(mc, "BATCH", 350)  # and several engine batches
    part = mc.albedo(st, mu[1:2], 300, seed=21)
    np.testing.assert_array_equal(part.value[0], full.value[1])
    np.testing.assert_array_equal(part.stderr[0], full.stderr[1])
    wi = np.stack([_dir(30), _dir(50, 40), _dir(10)])
    wo = np.stack([_dir(40, 180), _dir(60, 20), _dir(80, 300)])
    monkeypatch.setattr(mc, "CHUNK_ROUGH_TOP", 250)
    fb = mc.brdf(st, wi, wo, 200, seed=23)
    monkeypatch.setattr(mc, "CHUNK", 1 << 17)
    monkeypatch.setattr(mc, "CHUNK_ROUGH_TOP", 1 << 15)
    f1 = mc.brdf(st, wi[2], wo[2], 200, seed=23)
    np.testing.assert_array_equal(f1.value, fb.value[2])



def test_walks_dropped_at_the_event_cap_are_counted(monkeypatch):
    """A lossless slab keeps every walk's throughput at 1, so Russian roulette never ends it: with
    the cap lowered to 20 events, some walks of an optical depth 10 slab reach it and are
    counted; none do under the real cap."""
    from tm_core.mc import walk as mc_walk

    stack = Stack((Medium(10.0, 1.0, 0.0, 0.0), Conductor(0.5, 2.0, 0.0)))
    mu = np.array([1.0])
    s = mc.WalkStats()
    mc.albedo(stack, mu, n_samples=500, seed=1, stats=s)
    assert s.capped == 0
    monkeypatch.setattr(mc_walk, "MAX_DEPTH", 20)
    low = mc.WalkStats()
    mc.albedo(stack, mu, n_samples=500, seed=1, stats=low)
    assert 0 < low.capped < 500
