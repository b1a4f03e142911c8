"""The packaged microfacet tables against an independent quadrature, the reference values of
docs/kernels.md#tables and the exact limits.

The reference is ``scripts.quadrature.reference_integrals``: a product rule over *outgoing*
directions about the mirror direction, sharing no parametrisation with the table generator (which
integrates over microfacet normals with exact breakpoints).
"""

from __future__ import annotations

import numpy as np
import pytest

from scripts.quadrature import hspace_nodes, reference_integrals
from tm_core.kernels import table_grid, tables
from tm_core.kernels.fresnel import fresnel_conductor, fresnel_dielectric
from tm_core.kernels.ggx import reflect, sample_vndf

#: The tables' interpolation target (absolute error), met everywhere but in CORNERS.
TOL = 2e-3


#: A cheaper reference rule for the many off-grid points: its own error is <= 4e-4 (measured
#: against v_panels=100, chi_panels=48 at 30 random points: fgd 6e-5, gd 9e-5, upper 1.1e-4,
#: tir 3.7e-4; up to ~1e-3 at grazing mu < 3 alpha, where the truth is the generator instead).
FAST = {"n_v": 8, "v_panels": 15, "n_chi": 8, "chi_panels": 16}
#: For the stored-entry check (tolerance 5e-4).
MID = {"n_v": 12, "v_panels": 25, "n_chi": 12, "chi_panels": 16}


def ref(mu, alpha, eta=1.0, kappa=0.0, mu_c=0.0, **kw):
    return reference_integrals(mu, alpha, eta, kappa, mu_c, **kw)


# ------------------------------------------------------------------------------------------------
# Reference values (docs/kernels.md#tables)


@pytest.mark.parametrize(("mu", "alpha", "expected"),
                         [(1.0, 1.0, 0.307), (0.508, 0.508, 0.680), (1.0, 0.254, 0.913)])
def test_gd_reference_values(mu, alpha, expected):
    assert tables.gd(mu, alpha) == pytest.approx(expected, abs=3e-3)


@pytest.mark.parametrize(("mu", "alpha", "eta", "expected"),
                         [(0.508, 0.254, 0.508, 0.865), (0.762, 0.254, 0.762, 0.346),
                          (0.508, 1.0, 0.508, 0.782)])
def test_tir_reference_values(mu, alpha, eta, expected):
    assert tables.tir(mu, alpha, eta) == pytest.approx(expected, abs=5e-3)


def test_reference_reproduces_reference_values():
    """The independent quadrature itself reproduces the reference values (guards it)."""
    assert ref(1.0, 1.0)["gd"] == pytest.approx(0.307, abs=1e-3)
    assert ref(0.508, 0.508)["gd"] == pytest.approx(0.680, abs=1e-3)
    assert ref(1.0, 0.254)["gd"] == pytest.approx(0.913, abs=1e-3)
    assert ref(0.508, 1.0, mu_c=np.sqrt(1 - 0.508**2))["tir"] == pytest.approx(0.782, abs=1e-3)


# ------------------------------------------------------------------------------------------------
# Stored table entries recomputed by the independent quadrature


def _random_nodes(rng, shape, n):
    """n random node indices of a table, alpha index >= 1 (alpha = 0 is exact by construction)."""
    idx = [rng.integers(0, s, n) for s in shape]
    idx[1] = rng.integers(1, shape[1], n)
    return idx


@pytest.mark.slow
def test_random_entries_match_independent_quadrature():
    rng = np.random.default_rng(20261213)
    t = table_grid.load_tables()
    n = 5
    errs = []
    # gd / upper
    for i, j in zip(*_random_nodes(rng, table_grid.TABLE_SHAPES["gd"], n), strict=True):
        mu, a = table_grid.axis_nodes("mu", 129)[i], table_grid.axis_nodes("alpha", 129)[j]
        r = ref(mu, a, **MID)
        errs += [
            ("gd", mu, a, t["gd"][i, j] - r["gd"]),
            ("upper", mu, a, t["upper"][i, j] - r["upper"]),
        ]
    # dielectric eta >= 1
    n_mu, n_a, n_e = table_grid.TABLE_SHAPES["fgd_hi"]
    for i, j, k in zip(*_random_nodes(rng, (n_mu, n_a, n_e), n), strict=True):
        mu, a = table_grid.axis_nodes("mu", n_mu)[i], table_grid.axis_nodes("alpha", n_a)[j]
        eta = table_grid.axis_nodes("eta_hi", n_e)[k]
        errs.append(("fgd_hi", mu, a, eta, t["fgd_hi"][i, j, k] - ref(mu, a, eta, **MID)["fgd"]))
    # dielectric eta < 1 and TIR (critical-angle-relative mu axis)
    n_x, n_a, n_c = table_grid.TABLE_SHAPES["fgd_lo"]
    for i, j, k in zip(*_random_nodes(rng, (n_x, n_a, n_c), n), strict=True):
        eta = table_grid.axis_nodes("eta_lo", n_c)[k]
        mu_c = np.sqrt(max(1 - eta**2, 0.0))
        a = table_grid.axis_nodes("alpha", n_a)[j]
        z = table_grid.axis_nodes("warp", n_x)[i]
        mu = float(table_grid.unwarp_mu(z, mu_c, table_grid.lobe_width(a, eta)))
        r = ref(mu, a, eta, mu_c=mu_c, **MID)
        # the stored residual
        resid = r["fgd"] - table_grid.cv_weight(a) * fresnel_dielectric(mu, eta) * r["gd"]
        errs += [("fgd_lo", mu, a, eta, t["fgd_lo"][i, j, k] - resid),
                 ("tir", mu, a, eta, t["tir"][i, j, k] - r["tir"])]
    # conductor (kappa node >= 1: the kappa = 0 slice is replaced by the dielectric tables)
    n_mu, n_a, n_e, n_k = table_grid.TABLE_SHAPES["fgd_cond"]
    for i, j, k, m in zip(*_random_nodes(rng, (n_mu, n_a, n_e, n_k), n), strict=True):
        m = max(m, 1)
        mu, a = table_grid.axis_nodes("mu", n_mu)[i], table_grid.axis_nodes("alpha", n_a)[j]
        eta, kap = table_grid.axis_nodes("eta_cond", n_e)[k], table_grid.axis_nodes("kappa", n_k)[m]
        errs.append(("fgd_cond", mu, a, eta, kap,
                     t["fgd_cond"][i, j, k, m] - ref(mu, a, eta, kap, **MID)["fgd"]))
    worst = max(errs, key=lambda e: abs(e[-1]))
    assert abs(worst[-1]) < 5e-4, worst


# ------------------------------------------------------------------------------------------------
# Interpolation error at random off-grid points


def _points(rng, n):
    mu = rng.uniform(0.0, 1.0, n)
    alpha = rng.uniform(0.0, 1.0, n)
    return mu, alpha


@pytest.mark.slow
def test_interpolation_error_dielectric():
    rng = np.random.default_rng(1)
    n = 150
    mu, alpha = _points(rng, n)
    eta = np.where(rng.uniform(size=n) < 0.5, rng.uniform(0.2, 1.0, n), rng.uniform(1.0, 4.0, n))
    got = tables.fgd(mu, alpha, eta, 0.0)
    want = np.array([ref(*p, **FAST)["fgd"] for p in zip(mu, alpha, eta, strict=True)])
    err = np.abs(got - want)
    assert err.max() <= TOL, (err.max(), mu[err.argmax()], alpha[err.argmax()], eta[err.argmax()])


def _conductor_errors(seed, n, kappa_lo, kappa_hi):
    rng = np.random.default_rng(seed)
    mu, alpha = _points(rng, n)
    eta = np.exp(rng.uniform(np.log(0.1), np.log(4.0), n))
    kappa = rng.uniform(kappa_lo, kappa_hi, n)
    got = tables.fgd(mu, alpha, eta, kappa)
    want = np.array([ref(*p, **FAST)["fgd"] for p in zip(mu, alpha, eta, kappa, strict=True)])
    err = np.abs(got - want)
    i = err.argmax()
    return err, (err.max(), mu[i], alpha[i], eta[i], kappa[i])


@pytest.mark.slow
def test_interpolation_error_conductor():
    """Metals: kappa >= 0.5 (every preset metal has k / n_above >= 0.9 in the visible)."""
    err, worst = _conductor_errors(2, 150, 0.5, 10.0)
    assert err.max() <= TOL, worst


@pytest.mark.slow
def test_interpolation_error_near_critical_angle():
    """Rough enough lobes (alpha >= 0.03) within three lobe widths of the critical angle."""
    err = _corner_errors("near_critical", 0.03, 0.3, 60, seed=6)
    for name, (e, worst) in err.items():
        assert e.max() <= TOL, (name, worst)


def _corner_errors(kind, lo, hi, n, seed):
    """Errors of fgd (and tir) at random points of a hard corner of the domain.

    ``near_critical``: dielectric eta in [0.3, 0.95], alpha in [lo, hi], mu within three lobe
    widths of mu_c. ``weak_absorber``: eta in [0.6, 1.1], kappa in [lo, hi], alpha in [0, 0.3],
    mu in [0, 1].
    """
    rng = np.random.default_rng(seed)
    if kind == "grazing":
        pass
    elif kind == "near_critical":
        eta = rng.uniform(0.3, 0.95, n)
        mu_c = np.sqrt(1 - eta**2)
        alpha = rng.uniform(lo, hi, n)
        mu = np.clip(mu_c + rng.uniform(-3.0, 3.0, n) * table_grid.lobe_width(alpha, eta), 0, 1)
        kappa = np.zeros(n)
    else:
        eta, kappa = rng.uniform(0.6, 1.1, n), rng.uniform(lo, hi, n)
        mu, alpha = rng.uniform(0, 1, n), rng.uniform(0, 0.3, n)
        mu_c = np.sqrt(np.maximum(1 - eta**2, 0))
    if kind == "grazing":
        return _grazing_errors(lo, hi, n, rng)
    refs = [ref(*p, **FAST) for p in zip(mu, alpha, eta, kappa, mu_c, strict=True)]
    out = {}
    names = ("fgd", "tir") if kind == "near_critical" else ("fgd",)
    for name in names:
        got = tables.fgd(mu, alpha, eta, kappa) if name == "fgd" else tables.tir(mu, alpha, eta)
        e = np.abs(got - np.array([r[name] for r in refs]))
        i = e.argmax()
        out[name] = (e, (e.max(), mu[i], alpha[i], eta[i], kappa[i]))
    return out


def _grazing_errors(lo, hi, n, rng):
    """Grazing incidence on nearly smooth surfaces: mu in [0, 3 alpha], alpha in [lo, hi], metals
    (eta in [0.1, 4], kappa in [0.5, 10]) and dielectrics (eta in [1, 4]).

    Here (mu < alpha) the mirror-centred reference grid misses part of the lobe, so the truth is
    the generator's own quadrature at twice its order (checked against the reference where both
    are valid, test_random_entries_match_independent_quadrature).
    """
    alpha = rng.uniform(lo, hi, n)
    mu = rng.uniform(0.0, 3.0, n) * alpha
    metal = rng.uniform(size=n) < 0.5
    eta = np.where(metal, np.exp(rng.uniform(np.log(0.1), np.log(4.0), n)), rng.uniform(1, 4, n))
    kappa = np.where(metal, rng.uniform(0.5, 10.0, n), 0.0)
    want = []
    for m, a, e, k in zip(mu, alpha, eta, kappa, strict=True):
        q = hspace_nodes(np.array([m]), a, n_phi=16, phi_panels=16, n_t=16)
        want.append(np.sum(q["w"] * q["g1o"] * fresnel_conductor(q["c"], e, k)))
    err = np.abs(tables.fgd(mu, alpha, eta, kappa) - np.array(want))
    i = err.argmax()
    return {"fgd": (err, (err.max(), mu[i], alpha[i], eta[i], kappa[i]))}


GRAZING_BOUND = 0.08  # measured 0.067 (300 points, at mu = 8e-5, alpha = 1.2e-4)

#: The corners where 2e-3 is not met: (kind, lo, hi, quantity, bound); comment: measured max.
#: Measured with ``python benchmarks/bench_tables.py --corners --n 300`` (300 points each, other
#: draws than the 40 used here); the bound is that max rounded up. TM6 calls TIR with the incoming
#: lobe's equivalent roughness, never the interface's: for the collimated primary under a smooth
#: interface that is alpha(A = 1) = 1e-4, corner "tir_smooth"; FGD of a dielectric is called at the
#: interface's own alpha (corner "fgd_near_critical" only for alpha < 0.03 at eta < 1).
CORNERS = {
    "fgd_near_critical_alpha<4e-4": ("near_critical", 0.0, 4.3e-4, "fgd", 0.012),  # 0.0094
    "fgd_near_critical_alpha<0.03": ("near_critical", 4.3e-4, 0.03, "fgd", 0.012),  # 0.0094
    "tir_near_critical_alpha<4e-4": ("near_critical", 0.0, 4.3e-4, "tir", 0.007),  # 0.0058
    "fgd_weak_absorber_kappa<0.5": ("weak_absorber", 0.0, 0.5, "fgd", 0.06),  # 0.049
    "fgd_grazing_mu<3alpha_alpha<0.05": ("grazing", 1e-4, 0.05, "fgd", GRAZING_BOUND),
}


@pytest.mark.slow
@pytest.mark.parametrize("corner", sorted(CORNERS))
def test_corner_error_bound(corner):
    """The documented, measured error bound of each hard corner."""
    kind, lo, hi, name, bound = CORNERS[corner]
    e, worst = _corner_errors(kind, lo, hi, 40, seed=8)[name]
    assert e.max() <= bound, worst


@pytest.mark.slow
@pytest.mark.parametrize("corner", sorted(CORNERS))
@pytest.mark.xfail(strict=True, reason="known: the 2e-3 interpolation tolerance is not met in "
                   "this corner (measured bound in CORNERS; see the module notes)")
def test_corner_meets_tolerance(corner):
    kind, lo, hi, name, _ = CORNERS[corner]
    # the alpha < 0.03 FGD corner is bad only in a small part (99 % of points within 3e-3)
    n = 150 if corner == "fgd_near_critical_alpha<0.03" else 40
    e, worst = _corner_errors(kind, lo, hi, n, seed=8)[name]
    assert e.max() <= TOL, worst


# ------------------------------------------------------------------------------------------------
# Limits and identities


def test_smooth_limit_is_exact_fresnel():
    mu = np.linspace(0.0, 1.0, 41)
    for eta in (0.4, 0.9, 1.0, 1.5, 3.0):
        np.testing.assert_allclose(
            tables.fgd(mu, 0.0, eta), fresnel_dielectric(mu, eta), atol=1e-12
        )
    np.testing.assert_allclose(tables.fgd(mu, 0.0, 0.3, 4.0), fresnel_conductor(mu, 0.3, 4.0),
                               atol=1e-12)
    np.testing.assert_array_equal(tables.gd(mu, 0.0), 1.0)


@pytest.mark.parametrize("eta", [1.5, 2.5, 0.6])
def test_nearly_smooth_interface_approaches_fresnel(eta):
    """alpha = 1e-3: FGD differs from F(mu) only at grazing incidence and at the critical angle."""
    mu = np.linspace(0.1, 1.0, 37)
    if eta < 1:
        mu = mu[np.abs(mu - np.sqrt(1 - eta**2)) > 0.05]
    np.testing.assert_allclose(tables.fgd(mu, 1e-3, eta), fresnel_dielectric(mu, eta), atol=1e-3)
    np.testing.assert_allclose(tables.fgd(mu, 1e-3, eta, 2.0), fresnel_conductor(mu, eta, 2.0),
                               atol=1e-3)


def test_tir_smooth_limit_is_the_step():
    eta = np.array([0.3, 0.6, 0.9])[:, None]
    mu = np.linspace(0.0, 1.0, 101)[None, :]
    mu_c = np.sqrt(1 - eta**2)
    expected = np.where(mu < mu_c, 1.0, np.where(mu > mu_c, 0.0, 0.5))
    np.testing.assert_array_equal(tables.tir(mu, 0.0, eta), expected)
    assert np.all(tables.tir(mu, 0.5, np.array([1.0, 1.5, 4.0])[:, None]) == 0.0)


def test_kappa_to_zero_matches_dielectric():
    """Continuity at kappa = 0. The kappa axis is sqrt(kappa), so the approach is like
    sqrt(kappa / 0.00434) times the step to the first kappa node: for eta > 1 that step is only the
    difference of the conductor and dielectric tables (~3e-3, F is even in kappa); for eta < 1
    (TIR, where F is first order in kappa) it is up to ~0.1."""
    mu = np.linspace(0.0, 1.0, 23)
    for alpha in (0.05, 0.3, 0.9):
        for eta, tol in ((0.5, 1e-4), (1.2, 1e-5), (2.0, 1e-5)):
            np.testing.assert_allclose(tables.fgd(mu, alpha, eta, 1e-9), tables.fgd(mu, alpha, eta),
                                       atol=tol)
    # and, for eta > 1 where F is smooth in kappa, against the conductor reference at small kappa
    for mu_, a_, eta_ in [(0.7, 0.2, 1.5), (0.3, 0.5, 2.2)]:
        assert tables.fgd(mu_, a_, eta_, 0.1) == pytest.approx(ref(mu_, a_, eta_, 0.1)["fgd"],
                                                               abs=TOL)


def test_eta_one_dielectric_reflects_nothing():
    """An index-matched base (eta = 1, kappa = 0) is a valid input and has FGD = 0."""
    mu, alpha = np.meshgrid(np.linspace(0, 1, 11), np.linspace(0, 1, 11))
    np.testing.assert_allclose(tables.fgd(mu, alpha, 1.0, 0.0), 0.0, atol=1e-4)


def test_upper_fraction_closed_form_at_normal_incidence():
    """At mu = 1, wo.z > 0 iff theta_h < 45 deg: P = 1 / (1 + alpha^2) under D cos."""
    alpha = np.linspace(0.0, 1.0, 57)
    np.testing.assert_allclose(tables.upper_fraction(1.0, alpha), 1.0 / (1.0 + alpha**2), atol=1e-4)
    # away from the horizon only the far tail of D is lost: ~ alpha^2 / tan^2(32 deg) = 2.6e-4
    assert tables.upper_fraction(0.9, 0.01) == pytest.approx(1.0, abs=3e-4)
    # (2e-5: the uint16 quantisation step of the stored tables is 1.5e-5)
    assert tables.upper_fraction(0.9, 0.001) == pytest.approx(1.0, abs=2e-5)


def test_upper_fraction_matches_sample_vndf():
    """The quantity the mixture pdf normalises by, checked against the sampler it describes."""
    rng = np.random.default_rng(7)
    n = 200_000
    for mu, alpha in [(0.2, 0.5), (0.6, 0.9), (0.05, 0.1)]:
        wi = np.array([np.sqrt(1 - mu**2), 0.0, mu])
        h = sample_vndf(
            np.broadcast_to(wi, (n, 3)), alpha, rng.uniform(size=n), rng.uniform(size=n)
        )
        p = np.mean(reflect(wi, h)[:, 2] > 0)
        sigma = np.sqrt(p * (1 - p) / n)
        assert tables.upper_fraction(mu, alpha) == pytest.approx(p, abs=4 * sigma + 2e-4)


def test_ordering_fgd_le_gd_le_upper():
    rng = np.random.default_rng(11)
    mu, alpha = rng.uniform(size=500), rng.uniform(size=500)
    eta, kappa = rng.uniform(0.1, 4, 500), rng.uniform(0, 10, 500) * (rng.uniform(size=500) < 0.5)
    f, g, u = (
        tables.fgd(mu, alpha, eta, kappa),
        tables.gd(mu, alpha),
        tables.upper_fraction(mu, alpha),
    )
    assert np.all((f >= 0) & (f <= g + 1e-4) & (g <= u + 1e-4) & (u <= 1.0))


@pytest.mark.parametrize(
    ("mu", "alpha", "eta"),
    [(0.05, 0.5, 0.9), (0.3, 0.1, 0.7), (0.9, 0.01, 0.67), (0.02, 0.8, 1.5), (0.5, 0.3, 0.2)],
)
def test_generator_quadrature_is_converged(mu, alpha, eta):
    """The generator's rules (as in scripts/make_tables.py) against twice the order."""
    mu_c = np.sqrt(max(1 - eta**2, 0.0)) if eta < 1 else None
    fine = {"n_phi": 16, "phi_panels": 24, "n_t": 32}
    for rule in (
        {"n_phi": 8, "phi_panels": 12, "n_t": 16},
        {"n_phi": 8, "phi_panels": 8, "n_t": 10},
    ):
        vals = []
        for kw in (rule, fine):
            q = hspace_nodes(np.array([mu]), alpha, c_crit=mu_c, mu_c=mu_c, **kw)
            e = q["w"] * q["g1o"]
            vals.append([np.sum(e), np.sum(q["w"]), np.sum(e * fresnel_dielectric(q["c"], eta))])
        np.testing.assert_allclose(vals[0], vals[1], atol=3e-4)


# ------------------------------------------------------------------------------------------------
# API contract


def test_broadcasting_and_shapes():
    mu = np.linspace(0.1, 1.0, 3)[:, None, None]
    alpha = np.linspace(0.0, 1.0, 4)[None, :, None]
    eta = np.array([0.5, 1.5])
    assert tables.fgd(mu, alpha, eta).shape == (3, 4, 2)
    assert tables.fgd(mu, alpha, eta, np.array([0.0, 3.0])).shape == (3, 4, 2)
    assert tables.gd(mu, alpha).shape == (3, 4, 1)
    assert tables.tir(mu, alpha, eta).shape == (3, 4, 2)
    assert tables.upper_fraction(mu[..., 0], 0.3).shape == (3, 1)
    scalar = tables.fgd(0.5, 0.2, 1.5)
    assert np.ndim(scalar) == 0 and np.asarray(scalar).dtype == np.float64
    # batched equals one-at-a-time
    flat = [tables.fgd(m, a, e, k) for m, a, e, k in [(0.3, 0.2, 0.7, 0.0), (0.8, 0.6, 0.2, 3.0)]]
    np.testing.assert_array_equal(tables.fgd([0.3, 0.8], [0.2, 0.6], [0.7, 0.2], [0.0, 3.0]), flat)


def test_clamping_and_nan():
    assert tables.fgd(1.5, 0.2, 1.5) == tables.fgd(1.0, 0.2, 1.5)
    assert tables.fgd(0.5, 0.2, 9.0) == tables.fgd(0.5, 0.2, table_grid.ETA_MAX)
    kappa_max = table_grid.KAPPA_MAX
    assert tables.fgd(0.5, 0.2, 1.5, 99.0) > tables.fgd(0.5, 0.2, 1.5, kappa_max)  # not clamped
    assert tables.gd(0.5, -1.0) == 1.0
    out = tables.fgd(np.array([0.5, np.nan]), 0.2, 1.5)
    assert np.isfinite(out[0]) and np.isnan(out[1])
    assert np.isnan(tables.tir(0.5, np.nan, 0.5))


def test_tables_are_cached_and_read_only():
    t1, t2 = table_grid.load_tables(), table_grid.load_tables()
    assert t1 is t2
    with pytest.raises(ValueError):
        t1["gd"][0, 0] = 0.0


@pytest.mark.parametrize("kappa", [12.0, 25.0, 100.0])
@pytest.mark.parametrize(("mu", "alpha", "eta"), [(1.0, 0.3, 1.0), (0.5, 0.05, 0.5),
                                                  (0.3, 0.6, 2.0), (0.8, 1.0, 0.2)])
def test_fgd_beyond_kappa_max_matches_quadrature(mu, alpha, eta, kappa):
    # Beyond the tabulated kappa the deficit from a mirror is extrapolated (tables docstring);
    # the extrapolation must stay within the table's own tolerance of the direct integral.
    ref = reference_integrals(mu, alpha, eta, kappa)["fgd"]
    assert abs(float(tables.fgd(mu, alpha, eta, kappa)) - ref) <= 2e-3


def test_fgd_tends_to_a_perfect_mirror():
    mu = np.linspace(0.05, 1.0, 7)
    for alpha in (0.0, 0.1, 0.7):
        np.testing.assert_allclose(tables.fgd(mu, alpha, 1.0, 1e7), tables.gd(mu, alpha),
                                   atol=1e-9)
    # continuous across the table edge
    np.testing.assert_allclose(tables.fgd(mu, 0.2, 0.8, table_grid.KAPPA_MAX * (1 + 1e-9)),
                               tables.fgd(mu, 0.2, 0.8, table_grid.KAPPA_MAX), atol=1e-6)


# --- fast paths: value equality with the general path --------------------------


@pytest.mark.parametrize("seed", range(6))
def test_fgd_fixed_parameters_fast_path_equals_general_path(seed):
    """fgd with per-call parameter sets (per-channel eta/kappa, scalar alpha) over many cosines
    takes the tabulate-then-gather fast path; it must equal the general lookup to 1e-13."""
    rng = np.random.default_rng(seed)
    n = 3000
    mu = rng.uniform(0.0, 1.0, n) ** rng.uniform(0.5, 3.0)
    mu[:4] = [0.0, 1.0, 1e-12, 0.5]
    alpha = float(rng.uniform(0.001, 1.0) ** 2)
    if seed % 2:  # conductor, per-channel eta and kappa (as tm6 calls it)
        eta = rng.uniform(0.03, 4.0, 3)[:, None]
        kappa = rng.uniform(0.01, 10.0, 3)[:, None]
    else:  # dielectric eta >= 1, scalar
        eta, kappa = float(rng.uniform(1.0, 4.0)), 0.0
    fast = tables._fgd_fixed(mu[None, :], alpha, eta, kappa)
    assert fast is not None  # the fast path was taken
    slow = tables._fgd_general(mu[None, :], alpha, eta, kappa)
    assert fast.shape == slow.shape
    np.testing.assert_array_equal(fast, slow)  # same bits: batch-independent results
    # against the plain multilinear lookup (sums in another order)
    m, a, e, k = (
        v.reshape(-1) for v in np.broadcast_arrays(mu[None, :], tables._alpha(alpha), eta, kappa)
    )
    plain = tables._fgd_points(m, a, e, k).reshape(fast.shape)
    np.testing.assert_allclose(fast, plain, rtol=1e-13, atol=1e-15)
    # one point at a time (fast path, cached rows) equals the batch
    for i in range(0, n, 397):
        np.testing.assert_array_equal(
            tables.fgd(mu[i : i + 1], alpha, eta, kappa),
            tables.fgd(mu, alpha, eta, kappa)[..., i : i + 1],
        )


def test_fgd_fast_path_declines_exact_limit_nodes():
    """Parameters that touch an exact-limit node (alpha below the first rough node, kappa below
    its first node, eta < 1 dielectric, kappa beyond KAPPA_MAX) or NaN go the general way."""
    mu = np.linspace(0.0, 1.0, 5000)
    for alpha, eta, kappa in [(1e-4, 2.0, 1.0), (0.1, 2.0, 0.001), (0.1, 0.7, 0.0),
                              (0.1, 2.0, 20.0), (np.nan, 2.0, 1.0)]:
        assert tables._fgd_fixed(mu, alpha, eta, kappa) is None
    assert tables._fgd_fixed(mu, np.full(65, 0.1), 2.0, 1.0) is None  # too many parameter sets
    m = mu.copy()
    m[7] = np.nan
    out = tables.fgd(m, 0.1, 2.0, 1.0)
    assert np.isnan(out[7]) and np.isfinite(np.delete(out, 7)).all()


@pytest.mark.parametrize("eta", [0.01, 0.03, 0.2, 1.0 / 1.5, 0.95, 0.9999])
def test_tir_single_eta_fast_path_equals_general_path(eta):
    """tir with one eta (as tm6 calls it) slices the table along eta once; it must equal the
    general trilinear lookup to 1e-13, including alpha = 0, the tiny-alpha branch, mu = mu_c
    and NaN inputs."""
    rng = np.random.default_rng(7)
    n = 4000
    mu = rng.uniform(0.0, 1.0, n)
    alpha = rng.uniform(0.0, 1.0, n) ** 3
    alpha[:5] = [0.0, 1e-6, 1e-4, 3e-4, 1.0]
    mu[:8] = [0.0, 1.0, np.sqrt(1.0 - max(eta, table_grid.ETA_MIN) ** 2), 1e-12, 0.5, 0.3, 0.7, 0.9]
    mu[9], alpha[10] = np.nan, np.nan
    fast = tables.tir(mu.reshape(40, 100), alpha.reshape(40, 100), np.asarray(eta))
    slow = tables._tir_general(mu.reshape(40, 100), alpha.reshape(40, 100), eta)
    assert fast.shape == slow.shape == (40, 100)
    np.testing.assert_array_equal(fast, slow)  # same bits (NaN where NaN)
    # single points too (the per-call overhead path), and a batch of mixed etas
    for i in range(12):
        assert np.array_equal(tables.tir(mu[i], alpha[i], eta), slow.reshape(-1)[i], equal_nan=True)
    mixed = tables.tir(mu[:12], alpha[:12], np.r_[eta, 0.5, 1.2, 0.999, np.full(8, eta)])
    np.testing.assert_array_equal(
        mixed[[0, 4, 5, 6, 7, 8, 11]], slow.reshape(-1)[[0, 4, 5, 6, 7, 8, 11]]
    )
