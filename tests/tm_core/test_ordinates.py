"""The N-flux discrete-ordinate solver (tm_core.models.ordinates) against physics.

What is checked, and against what:

* the ordinate grid: the bins partition [0, max index] in the measure s ds with the Gauss-Legendre
  weights of the ordinates (exact quadrature of polynomials in each segment's cosine), every
  region holds exactly the ordinates with s < n, every ordinate lies inside its bin;
* smooth interfaces: exact Fresnel on the diagonal, total internal reflection beyond the critical
  invariant, R + T = 1, reciprocity (for bins in s the etendue of a bin is the same on both sides,
  so reciprocity of the BSDF, f(i,o)/n_o^2 = f(o,i)/n_i^2, becomes (T W)^T = T' W and (R W)^T =
  R W with W = diag(bin weights in s ds));
* rough interfaces and conductors: column sums against an independent brute-force quadrature of
  the Walter et al. 2007 single-scattering BRDF/BTDF over outgoing directions; the "conserving"
  convention sums to 1; reciprocity in the weak form <g, M W f> = <f, M' W g> for smooth test
  functions (the entries of a binned matrix carry the aliasing of a finite VNDF quadrature, the
  weak form does not; tolerance from the convergence study in n_segment below);
* HG phase matrices: columns of P_same + P_reverse sum to 1, the reversed fraction against an
  adaptive quadrature of the exact azimuthal fraction, tm_core.models.tmx.normal_backscatter;
* media: the expm + doubling slab equals expm of the generator over the whole thickness, an
  optically thin slab equals the single-scattering closed form, lossless slabs conserve, a pure
  absorber transmits exp(-tau/mu) on the diagonal and reflects nothing, thick slabs neither
  overflow nor transmit, a semi-infinite absorbing slab does not depend on the thickness;
* the solver: bare smooth conductor = Fresnel, smooth coat (+ absorber) over a smooth conductor =
  the Airy sum to 1e-12, lossless furnaces, agreement with tm_core.mc within 4 standard errors
  plus a discretisation allowance, convergence in n_segment, monotone partial reflectances,
  batching, null components, channels independent, the ``top=`` path.

Known deviations are strict xfails with the measured numbers in their reasons.

Discretisation allowance (convergence study, n_segment 16 vs 128, MC with 4e5 walks):
the albedo error at the default n_segment = 16 is at most 2.4e-3 for g in [-0.7, 0.6]
(isotropic absorbing slab at mu = 0.05: 0.2646 vs 0.2637 at n_segment = 128, mc 0.2622 +- 5e-4),
and 7.5e-3 for g = 0.95 at grazing incidence (0.3980 vs 0.3898 at 128, mc 0.3905 +- 8e-4).
``ALLOW`` = 3e-3 is used for the former, the g = 0.95 case is tested at n_segment = 64.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy import integrate

from tm_core import mc
from tm_core.kernels.fresnel import fresnel_conductor, fresnel_dielectric
from tm_core.kernels.ggx import sample_vndf, smith_g1
from tm_core.kernels.hg import hg_phase
from tm_core.models import ordinates, tmx
from tm_core.presets import PRESETS
from tm_core.stack import Conductor, Dielectric, Medium, Stack

#: Gold-like conductor (three channels).
GOLD = Conductor((0.18, 0.42, 1.37), (3.4, 2.35, 1.77), 0.0)
#: A lossless mirror: 1 - F <= 3e-8 at mu = 1e-4, <= 3e-11 for mu >= 0.1.
MIRROR = Conductor(1.0, 1e6)
#: Discretisation allowance of the default n_segment = 16 (module docstring).
ALLOW = 3e-3
MU = np.array([1.0, 0.6, 0.25, 0.07])


def weights(g: ordinates.Grid) -> np.ndarray:
    """Bin measures in s ds."""
    return 0.5 * np.diff(np.square(g.edges))


# --------------------------------------------------------------------------------------------
# Independent single-scattering GGX (Walter et al. 2007), brute force over outgoing directions
# --------------------------------------------------------------------------------------------
def _ndf(c, a):
    c2 = c * c
    return np.where(c > 0, a * a / (np.pi * np.square(c2 * (a * a - 1.0) + 1.0)), 0.0)


def _g1(mu, a):
    mu = np.maximum(mu, 1e-12)
    return 2.0 / (1.0 + np.sqrt(1.0 + a * a * (1.0 - mu * mu) / (mu * mu)))


def brute_albedo(mu_i, alpha, fres, eta=None, n=300):
    """(R, T) single-scattering albedos for incident cosines ``mu_i`` (M,) by a Gauss-Legendre
    product rule over outgoing (mu_o, phi_o): the BRDF F D G1 G1 / (4 cos_i cos_o) with
    ``fres(cos_ih)`` and, if ``eta`` is given (n_below / n_above), the BTDF
    |i.h||o.h| eta^2 (1 - F) D G1 G1 / (cos_i cos_o (i.h + eta o.h)^2)."""
    x, w = np.polynomial.legendre.leggauss(n)
    t, wt = 0.5 * (x + 1.0), 0.5 * w
    mi = np.asarray(mu_i, float)[:, None, None]
    i = np.stack(np.broadcast_arrays(np.sqrt(1 - mi * mi), 0 * mi, mi), -1)
    mo, ph = t[None, :, None], np.pi * t[None, None, :]
    so = np.sqrt(1 - mo * mo)
    o = np.stack(np.broadcast_arrays(so * np.cos(ph), so * np.sin(ph), mo), -1)
    W = 2.0 * np.pi * (wt[:, None] * wt[None, :])[None]  # both azimuth halves
    h = i + o
    h = h / np.linalg.norm(h, axis=-1, keepdims=True)
    ih = np.sum(i * h, -1)
    fr = fres(ih) * _ndf(h[..., 2], alpha) * _g1(mi, alpha) * _g1(mo, alpha) / (4 * mi)
    R = np.sum(fr * W, axis=(1, 2))
    if eta is None:
        return R, None
    ot = o * np.array([1.0, 1.0, -1.0])
    ht = -(i + eta * ot)
    ht = ht * np.sign(ht[..., 2:3])
    ht = ht / np.linalg.norm(ht, axis=-1, keepdims=True)
    ih, oh = np.sum(i * ht, -1), np.sum(ot * ht, -1)
    ok = (ih > 0) & (oh < 0)
    den = np.maximum(np.square(ih + eta * oh), 1e-300)
    ft = np.where(ok, np.abs(ih * oh) * eta * eta * (1 - fres(ih)) * _ndf(ht[..., 2], alpha)
                  * _g1(mi, alpha) * _g1(mo, alpha) / (mi * den), 0.0)
    return R, np.sum(ft * W, axis=(1, 2))


# --------------------------------------------------------------------------------------------
# The grid
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("breaks", [(1.0,), (1.0, 1.5), (1.0, 1.2, 1.33, 2.1), (1.2, 1.5)])
@pytest.mark.parametrize("n_segment", [3, 16])
def test_grid_bins_carry_the_quadrature_weights(breaks, n_segment):
    g = ordinates.grid(breaks, n_segment)
    w = weights(g)
    assert g.edges[0] == 0.0 and g.edges[-1] == breaks[-1]
    assert np.all(w > 0)
    assert g.s.size == n_segment * len(breaks)
    lo = 0.0
    for j, b in enumerate(breaks):
        seg = slice(j * n_segment, (j + 1) * n_segment)
        # the bins of segment j tile [lo, b] ...
        assert g.edges[j * n_segment] == pytest.approx(lo, abs=1e-15)
        assert g.edges[(j + 1) * n_segment] == b
        # ... and integrate polynomials in the region-b cosine exactly (degree <= 2n - 2):
        # int_lo^b mu^p s ds = b^2 mu_hi^(p + 2) / (p + 2), mu_hi the cosine of s = lo
        mu = g.mu(b)[seg]
        mu_hi = np.sqrt(1.0 - (lo / b) ** 2)
        for p in range(2 * n_segment - 1):
            exact = b * b * mu_hi ** (p + 2) / (p + 2)
            assert np.sum(w[seg] * mu ** p) == pytest.approx(exact, rel=1e-11, abs=1e-15), p
        lo = b


@pytest.mark.parametrize("breaks", [(1.0, 1.5), (1.0, 1.2, 1.33, 2.1), (1.33, 1.5, 1.8)])
def test_grid_regions_and_bins(breaks):
    g = ordinates.grid(breaks, 16)
    assert np.all(np.diff(g.s) > 0)
    # every ordinate inside its bin
    assert np.all((g.edges[:-1] < g.s) & (g.s < g.edges[1:]))
    for j, b in enumerate(breaks):
        m = g.count(b)
        assert m == 16 * (j + 1)
        assert np.all(g.s[:m] < b) and np.all(g.s[m:] >= b)
        assert g.edges[m] == b  # a region's bins end exactly at its index
        mu = g.mu(b)
        np.testing.assert_allclose(b * np.sqrt(1 - mu * mu), g.s[:m], rtol=1e-13)
        assert np.all((mu > 0) & (mu < 1))
    x = 0.5 * (breaks[0] + breaks[1])
    assert g.count(x) == np.sum(g.s < x)


# --------------------------------------------------------------------------------------------
# Interfaces
# --------------------------------------------------------------------------------------------
SMOOTH_PAIRS = [(1.0, 1.5), (1.5, 1.0), (1.5, 1.33), (1.33, 1.5), (1.0, 2.4)]


@pytest.mark.parametrize("n_a, n_b", SMOOTH_PAIRS)
def test_smooth_interface_fresnel_tir_reciprocity(n_a, n_b):
    g = ordinates.grid(tuple(sorted({1.0, 1.33, 1.5, 2.4})), 16)
    (R, T, Rb, Tb), scattered = ordinates._interface(0.0, n_a, n_b, g, "ss")
    assert all(not np.any(x) for x in scattered)
    m_a, m_b = g.count(n_a), g.count(n_b)
    mu_a, mu_b = g.mu(n_a), g.mu(n_b)
    assert R.shape == (m_a, m_a) and T.shape == (m_b, m_a) and Tb.shape == (m_a, m_b)
    for X in (R, Rb):
        assert not np.any(X - np.diag(np.diag(X)))
    np.testing.assert_allclose(np.diag(R), fresnel_dielectric(mu_a, n_b / n_a), atol=1e-15)
    np.testing.assert_allclose(np.diag(Rb), fresnel_dielectric(mu_b, n_a / n_b), atol=1e-15)
    # total internal reflection: every ordinate of the denser side with s >= the other index
    tir_a = g.s[:m_a] >= n_b
    assert np.all(np.diag(R)[tir_a] == 1.0) and not np.any(T[:, tir_a])
    assert np.all(np.diag(R)[~tir_a] < 1.0)
    # conservation and reciprocity: T W = (T' W)^T; for diagonal matrices T = T'^T
    np.testing.assert_allclose(R.sum(0) + T.sum(0), 1.0, atol=1e-14)
    np.testing.assert_allclose(Rb.sum(0) + Tb.sum(0), 1.0, atol=1e-14)
    w = weights(g)
    np.testing.assert_allclose(T * w[:m_a], (Tb * w[:m_b]).T, atol=1e-14)
    # flux in an s-bin is conserved across a smooth interface: T is the identity times 1 - F
    k = np.arange(min(m_a, m_b))
    np.testing.assert_allclose(T[k, k], 1.0 - fresnel_dielectric(mu_a[k], n_b / n_a), atol=1e-15)


ROUGH = [(0.3, 1.0, 1.5), (0.6, 1.0, 1.5), (0.1, 1.0, 1.5), (0.3, 1.5, 1.2), (0.5, 1.33, 1.0)]


def _rough_albedo_errors(alpha, n_a, n_b):
    """Largest |column sum - brute force| of R, T from each side: [(eta, err_R, err_T), ...]."""
    g = ordinates.grid(tuple(sorted({1.0, n_a, n_b})), 16)
    (R, T, Rb, Tb), _ = ordinates._interface(alpha, n_a, n_b, g, "ss")
    out = []
    for n_x, n_y, RR, TT in ((n_a, n_b, R, T), (n_b, n_a, Rb, Tb)):
        eta = n_y / n_x
        mu = g.mu(n_x)[::3]
        r, t = brute_albedo(mu, alpha, lambda c, eta=eta: fresnel_dielectric(c, eta), eta, n=200)
        assert np.all(RR.sum(0) + TT.sum(0) <= 1.0 + 1e-12)
        out.append((eta, np.abs(RR.sum(0)[::3] - r).max(), np.abs(TT.sum(0)[::3] - t).max()))
    return out


def test_bins_equal_the_binary_search():
    """_bins (a uniform look-up table and comparisons with the neighbouring edges) gives the
    binary search's bins at random invariants, at every edge and the floats on either side of it,
    at 0 and at the region's index; the grids include ones whose cells hold several edges and
    ones that fall back to the search (9 and 33 distinct indices)."""
    rng = np.random.default_rng(3)
    looked_up = 0
    many = tuple(1.0 + 0.1 * k for k in range(9))
    for breaks in ((1.0,), (1.0, 1.5), (1.0, 1.33, 1.5, 1.8), many, (0.5, 1.0, 3.9),
                   tuple(1.0 + 0.05 * k for k in range(33))):
        for n_segment in (2, 16, 24):
            g = ordinates.grid(breaks, n_segment)
            for n in breaks:
                m = g.count(n)
                looked_up += ordinates._bin_lookup(g, m) is not None
                e = g.edges[:m + 1]
                s = np.clip(np.concatenate([rng.uniform(0.0, n, 5000), e, np.nextafter(e, 0.0),
                                            np.nextafter(e, 9.0), [0.0, n]]), 0.0, n)
                want = np.minimum(np.searchsorted(g.edges[1:m], s, side="right"), m - 1)
                np.testing.assert_array_equal(ordinates._bins(g, m, s), want)
    assert looked_up >= 20  # the look-up path, not only the fallback, was tested


def test_vndf_scatter_equals_the_flat_quadrature():
    """The quadrature sampled on the product grid of its uniforms (cached visible normals, the
    refraction by components) equals the same quadrature on the flat list of nodes with the
    vector forms, to rounding."""
    mu = ordinates.grid((1.0, 1.5), 16).mu(1.5)
    u1, u2, q = ordinates.vndf_uniforms(ordinates.N_VNDF)
    for alpha, eta in ((0.2, 1.5), (0.2, 1 / 1.5), (0.05, 1.33), (0.7, 0.6)):
        wi = np.stack([np.sqrt(1 - np.maximum(mu, 1e-6) ** 2), 0 * mu, np.maximum(mu, 1e-6)],
                      axis=-1)[:, None, :]
        h = sample_vndf(np.broadcast_to(wi, (mu.size, q.size, 3)), np.asarray(alpha),
                                  np.broadcast_to(u1, (mu.size, q.size)),
                                  np.broadcast_to(u2, (mu.size, q.size)))
        c = np.clip(np.sum(wi * h, axis=-1), 0.0, 1.0)
        fr = fresnel_dielectric(c, eta)
        yr_z = 2.0 * c * h[..., 2] - wi[..., 2]
        cos_t = np.sqrt(np.maximum(1.0 - (1.0 - c * c) / (eta * eta), 0.0))
        yt = -wi / eta + (c / eta - cos_t)[..., None] * h
        yt_z = yt[..., 2] / np.linalg.norm(yt, axis=-1)
        g1r = smith_g1(np.abs(yr_z), np.asarray(alpha))
        g1t = smith_g1(np.abs(yt_z), np.asarray(alpha))
        w_r = np.where(yr_z > 1e-7, fr * g1r, 0.0) * q
        w_t = np.where((yt_z < -1e-7) & (fr < 1.0), (1.0 - fr) * g1t, 0.0) * q
        want = (np.clip(np.abs(yr_z), 0, 1), w_r, np.clip(np.abs(yt_z), 0, 1), w_t)
        for got, ref in zip(ordinates.vndf_scatter(mu, alpha, eta), want, strict=True):
            np.testing.assert_allclose(got, ref, rtol=1e-13, atol=1e-16)


@pytest.mark.parametrize("alpha, n_a, n_b", ROUGH)
def test_rough_interface_albedos_against_brute_force(alpha, n_a, n_b):
    """Column sums = R_ss, T_ss of an independent product quadrature (its own error: 1e-6 on R,
    <= 3e-4 on T, from n = 200..1200). Measured errors of the VNDF rule (N_VNDF = 40): eta > 1
    R <= 2.4e-4, T <= 2.3e-3 (grazing); eta < 1 (light from the denser side) R <= 5.1e-3,
    T <= 2.8e-3, at ordinates just inside the critical angle (the Fresnel kink); with
    N_VNDF = 32 (commit 09bb378) R <= 5.8e-3, T <= 5.4e-3."""
    for eta, err_r, err_t in _rough_albedo_errors(alpha, n_a, n_b):
        if eta > 1:
            assert err_r <= 6e-4 and err_t <= 3e-3, (eta, err_r, err_t)
        else:
            assert err_r <= 7e-3 and err_t <= 7e-3, (eta, err_r, err_t)


def test_rough_interface_internal_albedo_within_3e_3():
    """alpha 0.3, 1.5 -> 1.0 (light from the denser side): within 3e-3 of the brute force
    (measured 1.9e-3 with N_VNDF = 40; N_VNDF = 32 gave 5.8e-3: R_ss 0.4919 vs 0.4860 at
    mu = 0.695)."""
    for eta, err_r, err_t in _rough_albedo_errors(0.3, 1.5, 1.0):
        assert max(err_r, err_t) <= 3e-3, (eta, err_r, err_t)


@pytest.mark.parametrize("alpha", [0.1, 0.3, 0.7])
def test_rough_conductor_albedo_against_brute_force(alpha):
    """Measured |error| <= 9.4e-4 (alpha 0.1), 4.1e-4 (0.3), 2.5e-4 (0.7)."""
    g = ordinates.grid((1.0, 1.5), 16)
    eta, kappa = (0.2, 1.1), (3.0, 2.0)
    R, R_s = ordinates._conductor(alpha, eta, kappa, 1.5, g)
    assert R.shape == (2, 32, 32) and np.array_equal(R, R_s)
    mu = g.mu(1.5)[::3]
    for c in range(2):
        r, _ = brute_albedo(mu, alpha, lambda x, c=c: fresnel_conductor(x, eta[c], kappa[c]),
                            n=200)
        np.testing.assert_allclose(R[c].sum(0)[::3], r, atol=1.5e-3 if alpha < 0.2 else 6e-4)


@pytest.mark.parametrize("ambient", [1.0, 1.5])
def test_conductor_fresnel_at_nodes_matches_the_factor_per_point(ambient):
    """A rough conductor's grid matrix and a near-smooth one's albedo curve, with the Fresnel
    factor interpolated between the N_FRESNEL nodes of wi.h, against the same quadrature with
    the factor at every point: within 2e-5 for every preset metal (measured: 8e-6 on the
    matrices' albedos, 1.4e-5 on the curves, chromium under air; with nodes even in wi.h
    instead of its square root the matrices' albedos were 7e-5 off)."""
    g = ordinates.grid(tuple(sorted({1.0, ambient})), 16)
    mu = g.mu(ambient)
    for n, k in PRESETS.values():
        eta, kappa = tuple(x / ambient for x in n), tuple(x / ambient for x in k)
        assert ordinates._fresnel_nodes(eta, kappa) is not None
        for alpha in (0.01, 0.05, 0.3, 1.0):
            R, _ = ordinates._conductor.__wrapped__(alpha, eta, kappa, ambient, g)
            yz, w = ordinates._conductor_scatter(mu, alpha, eta, kappa, exact=True)
            per_point = ordinates._deposit(g, mu.size, ambient * np.sqrt(1 - yz * yz), w)
            np.testing.assert_allclose(R, per_point, rtol=0, atol=2e-5)
            np.testing.assert_allclose(R.sum(1), per_point.sum(1), rtol=0, atol=2e-5)
        for alpha in (0.001, 0.005):
            _, w = ordinates._conductor_scatter(ordinates._CURVE_MU, alpha, eta, kappa,
                                                   exact=True)
            np.testing.assert_allclose(ordinates._ss_conductor_curve.__wrapped__(alpha, eta, kappa),
                                       w.sum(-1), rtol=0, atol=2e-5)


def test_a_weak_absorber_keeps_the_fresnel_factor_per_point():
    """kappa = 0 below the incident index: the factor's critical-angle kink is no polynomial
    piece, so the nodes are refused and the matrix is the per-point quadrature's, exactly."""
    eta, kappa = (0.6, 0.9), (0.0, 0.05)
    assert ordinates._fresnel_nodes(eta, kappa) is None
    g = ordinates.grid((1.0,), 16)
    R, _ = ordinates._conductor.__wrapped__(0.2, eta, kappa, 1.0, g)
    yz, w = ordinates._conductor_scatter(g.mu(1.0), 0.2, eta, kappa, exact=True)
    np.testing.assert_array_equal(R, ordinates._deposit(g, 16, np.sqrt(1 - yz * yz), w))


@pytest.mark.parametrize("alpha, n_a, n_b", ROUGH)
def test_conserving_interface_sums_to_one(alpha, n_a, n_b):
    g = ordinates.grid(tuple(sorted({1.0, n_a, n_b})), 16)
    (R, T, Rb, Tb), _ = ordinates._interface(alpha, n_a, n_b, g, "conserving")
    np.testing.assert_allclose(R.sum(0) + T.sum(0), 1.0, atol=1e-12)
    np.testing.assert_allclose(Rb.sum(0) + Tb.sum(0), 1.0, atol=1e-12)
    assert min(R.min(), T.min(), Rb.min(), Tb.min()) >= 0.0


def _weak_reciprocity_error(alpha, n_a, n_b, n_segment):
    """Largest relative violation of <g, M W f> = <f, M' W g> over f, g in {1, mu, mu^3} for
    R, R' (M' = M) and T (M' = T'), for the rough interface on a grid of ``n_segment``."""
    g = ordinates.grid(tuple(sorted({1.0, n_a, n_b})), n_segment)
    (R, T, Rb, Tb), _ = ordinates._interface(alpha, n_a, n_b, g, "ss")
    w = weights(g)
    m_a, m_b = R.shape[0], Rb.shape[0]
    fa = [np.ones(m_a), g.mu(n_a), g.mu(n_a) ** 3]
    fb = [np.ones(m_b), g.mu(n_b), g.mu(n_b) ** 3]
    err = 0.0
    for p in range(3):
        for q in range(3):
            pairs = ((fa[q] @ (R * w[:m_a]) @ fa[p], fa[p] @ (R * w[:m_a]) @ fa[q]),
                     (fb[q] @ (Rb * w[:m_b]) @ fb[p], fb[p] @ (Rb * w[:m_b]) @ fb[q]),
                     (fb[q] @ (T * w[:m_a]) @ fa[p], fa[p] @ (Tb * w[:m_b]) @ fb[q]))
            err = max([err] + [abs(x - y) / abs(x) for x, y in pairs])
    return err


@pytest.mark.parametrize("alpha, n_a, n_b", [(0.3, 1.0, 1.5), (0.6, 1.0, 1.5), (0.3, 1.5, 1.2),
                                             (0.1, 1.0, 1.5)])
def test_rough_interface_reciprocity_weak_form(alpha, n_a, n_b):
    """Reciprocity of the single-scattering BSDF in the flux-per-s-bin form: R W symmetric,
    T W = (T' W)^T. Tested in the weak form with smooth test functions. Measured (N_VNDF = 40):
    max violation 3.6e-3..1.1e-2 at n_segment = 8, 4.8e-4..2.4e-3 at 16, 1.6e-4..1e-3 at 32,
    i.e. it is the discretisation of the input direction (point value vs bin average), first
    order in the bin width; the tolerance at 16 is 3e-3."""
    e8, e16, e32 = (_weak_reciprocity_error(alpha, n_a, n_b, n) for n in (8, 16, 32))
    assert e16 <= 3e-3
    assert e32 < e8


# --------------------------------------------------------------------------------------------
# HG phase matrices
# --------------------------------------------------------------------------------------------
def _exact_reversed(mu, g):
    """Fraction of HG(g) light scattered from a direction of cosine mu into the other vertical
    hemisphere: int p(c) arccos(-mu c / (sin sin_c)) / pi dc, adaptive quadrature."""
    out = []
    for m in mu:
        sm = np.sqrt(1 - m * m)

        def f(c, m=m, sm=sm):
            sc = np.sqrt(max(1 - c * c, 0.0))
            if sm * sc == 0:
                frac = 1.0 if m * c < 0 else 0.0
            else:
                frac = np.arccos(np.clip(m * c / (sm * sc), -1, 1)) / np.pi
            return 2 * np.pi * hg_phase(c, g) * frac

        out.append(integrate.quad(f, -1, 1, limit=200, points=[0.0])[0])
    return np.array(out)


@pytest.mark.parametrize("gg", [0.0, 0.5, 0.95, -0.7])
@pytest.mark.parametrize("n", [1.0, 1.5])
def test_phase_matrix_split(gg, n):
    """Columns of P_same + P_reverse sum to 1; the reversed fraction of a collimated ordinate
    equals the exact value within 1e-5 (the azimuth exact, N_PHASE Gauss nodes in the HG
    quantile: measured 2.7e-6; the former 96 x 24 midpoint points were 3.9e-3 off) and
    tm_core.models.tmx.normal_backscatter (the same fraction on its 65 cosine nodes, linearly
    interpolated: within 1e-3, measured 5.1e-4 for g = 0.95)."""
    g = ordinates.grid((1.0, 1.5), 16)
    p_same, p_rev = ordinates._phase(gg, n, g)
    assert min(p_same.min(), p_rev.min()) >= 0.0
    np.testing.assert_allclose((p_same + p_rev).sum(0), 1.0, atol=1e-13)
    mu = g.mu(n)
    exact = _exact_reversed(mu[::4], gg)
    np.testing.assert_allclose(p_rev.sum(0)[::4], exact, atol=1e-5)
    u, _ = tmx.normal_backscatter(mu, gg)
    np.testing.assert_allclose(p_rev.sum(0), u, atol=1e-3)
    if gg == 0.0:
        np.testing.assert_allclose(p_rev.sum(0), 0.5, atol=1e-13)
    # forward scattering keeps the light near its own ordinate: mean |cos| of the same-
    # hemisphere part follows the input cosine for g = 0.95
    if gg == 0.95:
        mean_mu = (mu @ p_same) / p_same.sum(0)
        assert np.all(np.abs(mean_mu - mu)[mu > 0.3] < 0.1)


@pytest.mark.parametrize("n", [1.0, 1.5])
def test_isotropic_phase_moments(n):
    """g = 0: the scattered light is uniform in the vertical cosine z on [-1, 1] whatever the
    incidence, so each hemisphere's part has moments int_0^1 mu^p dmu / 2 = 1 / (2 (p + 1)).
    Measured relative error: <= 1.5e-3 (p = 1, 2, 3), that of binning the exact distribution to
    the ordinates (the former 96 x 24 point rule: 3.5e-3, 7.1e-3, 1.2e-2)."""
    g = ordinates.grid((1.0, 1.5), 16)
    p_same, p_rev = ordinates._phase(0.0, n, g)
    mu = g.mu(n)
    for p in (1, 2, 3):
        for P in (p_same, p_rev):
            np.testing.assert_allclose(mu ** p @ P, 1.0 / (2 * (p + 1)), rtol=2e-3)


@pytest.mark.parametrize("gg", [-0.95, -0.3, 5e-4, 0.6, 0.99])
def test_scattered_below_is_the_hg_mass_below_each_cosine(gg):
    """ordinates.scattered_below(t, mu, g) against an adaptive quadrature over the scattering
    cosine of the exact azimuth fraction below t (independent of its range splitting and Gauss
    rule): within 2e-5 (measured 2.9e-6) for thresholds across [-1, 1] and cosines from grazing to
    normal."""
    mu = np.array([1e-3, 0.2, 0.55, 0.9, 1.0 - 1e-9])
    t = np.array([-0.999, -0.6, -0.1, 0.0, 0.25, 0.7, 0.97])
    got = ordinates.scattered_below(t, mu, gg)
    for i, m in enumerate(mu):
        sm = np.sqrt(1 - m * m)
        for j, x in enumerate(t):
            def f(c, m=m, sm=sm, x=x):
                sc = np.sqrt(max(1 - c * c, 0.0))
                if sm * sc == 0:
                    frac = 1.0 if m * c <= x else 0.0
                else:
                    frac = 1.0 - np.arccos(np.clip((x - m * c) / (sm * sc), -1, 1)) / np.pi
                return 2 * np.pi * hg_phase(c, gg) * frac
            # the fraction's kinks: the scattering cosines cos(theta_t -+ theta_i)
            th_i, th_t = np.arccos(m), np.arccos(x)
            pts = sorted({float(np.cos(th_t - th_i)), float(np.cos(th_t + th_i)), 0.0})
            want = integrate.quad(f, -1, 1, points=pts, limit=400, epsabs=1e-12)[0]
            assert got[i, j] == pytest.approx(want, abs=2e-5), (m, x)


@pytest.mark.parametrize("breaks", [(1.0,), (1.0, 1.5), (1.0, 1.33, 1.5, 2.0)])
def test_phase_matrix_shares_need_no_clipping(breaks):
    """The bin shares are differences of separately integrated fractions: they come out >= 0
    (to 1e-9) on their own, so the clip in _phase changes nothing (a negative share would be a
    bug there, not rounding)."""
    g = ordinates.grid(breaks, 16)
    for n in breaks:
        mu = g.mu(n)
        m = mu.size
        z = np.sqrt(np.maximum(1.0 - np.square(g.edges[1:m] / n), 0.0))
        t = np.concatenate([z, [0.0], -z[::-1]])
        for gg in (-0.9, 0.0, 0.5, 0.95, 0.999):
            cdf = np.concatenate([np.ones((m, 1)), ordinates.scattered_below(t, mu, gg),
                                  np.zeros((m, 1))], axis=1)
            assert np.diff(cdf, axis=1).max() <= 1e-9, (breaks, n, gg)


@pytest.mark.parametrize("n", [1.0, 1.5])
def test_isotropic_phase_matrix_is_each_bins_exact_share(n):
    """g = 0: the leaving cosine is uniform on [-1, 1], so each bin receives half its width in
    the region cosine, (z_k - z_(k+1)) / 2 with z_k = sqrt(1 - (s_k / n)^2) at its edges s_k,
    whatever the input ordinate: within 2e-5 (measured 1.2e-5; the former 96 x 24 point rule
    put single entries up to 238 % off in the narrow grazing bins)."""
    g = ordinates.grid((1.0, 1.5), 16)
    p_same, p_rev = ordinates._phase(0.0, n, g)
    m = g.count(n)
    z = np.sqrt(np.maximum(1.0 - np.square(g.edges[: m + 1] / n), 0.0))
    share = 0.5 * (z[:-1] - z[1:])
    for P in (p_same, p_rev):
        np.testing.assert_allclose(P, np.broadcast_to(share[:, None], P.shape), rtol=0, atol=2e-5)


@pytest.mark.xfail(strict=True, reason=(
    "g = 0 phase matrix is not proportional to the bin weights: the moment-consistent value "
    "would be P[k, i] = w_k / (2 n^2 mu_k) (w_k the bin's weight in s ds; then every moment is "
    "exact); the matrix holds each bin's exact share (z_k - z_(k+1)) / 2, which differs from it "
    "by up to 11.6% in the wide bins at the end of a segment (1 / z varies across them)"))
@pytest.mark.parametrize("n", [1.0, 1.5])
def test_isotropic_phase_matrix_is_the_bin_measure(n):
    g = ordinates.grid((1.0, 1.5), 16)
    p_same, p_rev = ordinates._phase(0.0, n, g)
    mu = g.mu(n)
    q = weights(g)[: mu.size] / (2.0 * n * n * mu)
    np.testing.assert_allclose(q.sum(), 0.5, rtol=1e-12)  # GL in mu: exact
    np.testing.assert_allclose(p_same, np.broadcast_to(q[:, None], p_same.shape), rtol=0.1)
    np.testing.assert_allclose(p_rev, np.broadcast_to(q[:, None], p_rev.shape), rtol=0.1)


# --------------------------------------------------------------------------------------------
# Media
# --------------------------------------------------------------------------------------------
def _generator(ss, st, gg, n, g):
    p_same, p_rev = ordinates._phase(gg, n, g)
    mu = g.mu(n)
    m = mu.size
    S = ss / mu
    Sig = np.diag(st / mu)
    return np.block([[-Sig + p_same * S, p_rev * S], [-p_rev * S, Sig - p_same * S]]), m


@pytest.mark.parametrize("gg, ss, sa, d", [(0.5, 1.0, 0.2, 0.05), (-0.7, 2.0, 0.0, 0.02),
                                           (0.95, 3.0, 0.5, 0.015), (0.0, 0.5, 0.5, 0.05)])
def test_medium_doubling_equals_one_exponential(gg, ss, sa, d):
    """expm over thin slabs + doubling = expm of the generator over the whole thickness (well
    conditioned here: the largest optical depth per ordinate cosine is <= 12, so the entries of
    the full exponential stay below e^12 and the reference is good to ~1e-11; 4-5 doublings)."""
    g = ordinates.grid((1.0,), 16)
    R, T, spec = ordinates._medium((ss,), (sa,), gg, d, 1.0, g)
    mu = g.mu(1.0)
    assert np.max((ss + sa) * d / mu) > 4 * ordinates.THIN  # doubling is exercised
    G, m = _generator(ss, ss + sa, gg, 1.0, g)
    M = scipy.linalg.expm(G * d)
    R_ref = -np.linalg.solve(M[m:, m:], M[m:, :m])
    T_ref = M[:m, :m] + M[:m, m:] @ R_ref
    np.testing.assert_allclose(R[0], R_ref, atol=1e-10)
    np.testing.assert_allclose(T[0], T_ref, atol=1e-10)
    np.testing.assert_allclose(spec[0], np.exp(-(ss + sa) * d / mu), rtol=1e-14)


@pytest.mark.parametrize("gg", [0.0, 0.6, -0.7])
def test_thin_medium_single_scattering(gg):
    """Optically thin slab: R[o, i] = P_rev[o, i] (s_s / mu_i) (1 - e^(-s_t d (1/mu_i + 1/mu_o)))
    / (s_t (1/mu_i + 1/mu_o)), the single-scattering closed form; multiple scattering is second
    order in the optical depth (tau = 1e-4 here: relative error <= ~1e-3 for mu >= 0.1)."""
    g = ordinates.grid((1.0,), 16)
    mu = g.mu(1.0)
    ss, sa, d = 1.0, 0.5, 1e-4
    st = ss + sa
    R, T, spec = ordinates._medium((ss,), (sa,), gg, d, 1.0, g)
    p_same, p_rev = ordinates._phase(gg, 1.0, g)
    k = 1.0 / mu[None, :] + 1.0 / mu[:, None]
    R_ss = p_rev * ss / mu[None, :] * -np.expm1(-st * d * k) / (st * k)
    kt = 1.0 / mu[:, None] - 1.0 / mu[None, :]  # down -> down, path of the two legs
    with np.errstate(divide="ignore", invalid="ignore"):
        leg = np.where(np.abs(kt) > 1e-12,
                       (np.exp(-st * d / mu[None, :]) - np.exp(-st * d / mu[:, None]))
                       / (st * kt), d * np.exp(-st * d / mu[None, :]))
    T_ss = p_same * ss / mu[None, :] * leg
    ok = np.outer(mu >= 0.1, mu >= 0.1)
    np.testing.assert_allclose(R[0][ok], R_ss[ok], rtol=2e-3, atol=2e-3 * R_ss[ok].max())
    T_scat = T[0] - np.diag(spec[0])
    np.testing.assert_allclose(T_scat[ok], T_ss[ok], rtol=2e-3, atol=2e-3 * T_ss[ok].max())


@pytest.mark.parametrize("gg", [0.0, 0.5, 0.95, -0.7])
@pytest.mark.parametrize("tau", [0.01, 1.0, 30.0, 1e4])
def test_lossless_medium_conserves(gg, tau):
    g = ordinates.grid((1.0, 1.5), 16)
    R, T, _ = ordinates._medium((tau,), (0.0,), gg, 1.0, 1.5, g)
    assert np.all(np.isfinite(R)) and np.all(np.isfinite(T))
    assert min(R.min(), T.min()) >= -1e-12
    np.testing.assert_allclose(R.sum(-2) + T.sum(-2), 1.0, atol=1e-10)
    if tau == 1e4:  # semi-infinite: everything is reflected (diffusion: T ~ 4 / (3 (1-g) tau))
        assert np.all(T.sum(-2) < 4.0 / ((1.0 - gg) * tau))


def test_pure_absorber_and_thick_media():
    g = ordinates.grid((1.0, 1.5), 16)
    mu = g.mu(1.5)
    # channel 0 absorbs only; channel 1 scatters, so the generator path is used for both
    R, T, _ = ordinates._medium((0.0, 2.0), (0.7, 0.1), 0.4, 0.8, 1.5, g)
    assert not np.any(R[0])
    np.testing.assert_allclose(T[0], np.diag(np.exp(-0.7 * 0.8 / mu)), atol=1e-13)
    assert not np.any(T[0] - np.diag(np.diag(T[0])))
    # all channels without scattering: the short cut agrees
    R2, T2, _ = ordinates._medium((0.0,), (0.7,), 0.4, 0.8, 1.5, g)
    np.testing.assert_allclose(T2[0], T[0], atol=1e-13)
    assert not np.any(R2)
    # thick absorbing slabs: no overflow, no transmission, R independent of the thickness
    Ra, Ta, _ = ordinates._medium((5.0,), (1.0,), 0.7, 20.0, 1.5, g)
    Rb, Tb, _ = ordinates._medium((5.0,), (1.0,), 0.7, 200.0, 1.5, g)
    assert np.all(np.isfinite(Ra)) and np.all(np.isfinite(Rb))
    assert np.abs(Ta).max() < 1e-12 and np.abs(Tb).max() < 1e-12
    np.testing.assert_allclose(Ra, Rb, atol=1e-12)


# --------------------------------------------------------------------------------------------
# The solver: exact limits
# --------------------------------------------------------------------------------------------
MU_FINE = np.array([1.0, 0.9, 0.6, 0.3, 0.1, 0.02, 1e-3])


@pytest.mark.parametrize("ambient", [1.0, 1.33])
def test_bare_smooth_conductor_is_fresnel(ambient):
    st = Stack((GOLD,), ambient_ior=ambient)
    R = ordinates.partial_reflectances(st, MU_FINE)
    assert R.shape == (MU_FINE.size, 1, 3)
    exact = fresnel_conductor(MU_FINE[:, None], np.array(GOLD.ior) / ambient,
                              np.array(GOLD.k) / ambient)
    np.testing.assert_allclose(R[:, 0], exact, atol=1e-14)


def _airy(mu, n0, n1, base, absorb=0.0):
    """Coat of index n1 (ambient n0), optional absorption optical thickness ``absorb`` along the
    normal, over a smooth conductor: the exact incoherent sum, (N, C)."""
    mu1 = np.sqrt(1.0 - (n0 / n1) ** 2 * (1.0 - mu * mu))[:, None]
    F = fresnel_dielectric(mu, n1 / n0)[:, None]
    Rc = fresnel_conductor(mu1, np.array(base.ior) / n1, np.array(base.k) / n1)
    a = np.exp(-2.0 * absorb / mu1)
    return F, F + (1 - F) ** 2 * Rc * a / (1 - F * Rc * a)


@pytest.mark.parametrize("n0, n1", [(1.0, 1.5), (1.0, 2.4), (1.33, 1.5)])
@pytest.mark.parametrize("absorb", [0.0, 0.3])
def test_smooth_coat_is_the_airy_sum(n0, n1, absorb):
    layers = [Dielectric(n1, 0.0)]
    if absorb:
        layers.append(Medium(1.0, 0.0, absorb))
    st = Stack(tuple(layers) + (GOLD,), ambient_ior=n0)
    R = ordinates.partial_reflectances(st, MU_FINE)
    F, exact = _airy(MU_FINE, n0, n1, GOLD, absorb)
    np.testing.assert_allclose(R[:, 0], np.broadcast_to(F, exact.shape), atol=1e-12)
    np.testing.assert_allclose(R[:, -1], exact, atol=1e-12)


def test_smooth_coat_under_denser_ambient():
    """Regression (found here and by the lead's fuzz, fixed in 8efed18): NaN beyond the critical
    angle, the beam adding r + t' rho t / (1 - r' rho) was 0 / 0 for t = 0, r' = rho = 1."""
    st = Stack((Dielectric(1.2, 0.0), GOLD), ambient_ior=1.5)
    R = ordinates.partial_reflectances(st, MU_FINE)
    mu1 = 1.0 - (1.5 / 1.2) ** 2 * (1.0 - MU_FINE ** 2)
    ok = mu1 > 0
    _, exact = _airy(MU_FINE[ok], 1.5, 1.2, GOLD)
    np.testing.assert_allclose(R[ok, -1], exact, atol=1e-12)
    np.testing.assert_allclose(R[~ok], 1.0, atol=1e-12)  # total reflection at the top


def test_two_smooth_coats_eta_below_one():
    """Regression (fixed in 8efed18 by LEAK): the ordinates of region 1.8 with 1.3 <= s < 1.8
    are totally reflected on both sides, I - R Ru in _importance was exactly singular."""
    st = Stack((Dielectric(1.8, 0.0), Dielectric(1.3, 0.0), GOLD))
    R = ordinates.partial_reflectances(st, MU_FINE)[:, -1]
    # exact: Airy sums nested from the bottom (the beam alone; nothing scatters)
    s = np.sqrt(1.0 - MU_FINE ** 2)
    mu1, mu2 = np.sqrt(1 - (s / 1.8) ** 2), np.sqrt(1 - (s / 1.3) ** 2)
    rho = fresnel_conductor(mu2[:, None], np.array(GOLD.ior) / 1.3, np.array(GOLD.k) / 1.3)
    for mu_a, eta in ((mu1, 1.3 / 1.8), (MU_FINE, 1.8)):
        F = fresnel_dielectric(mu_a, eta)[:, None]
        rho = F + (1 - F) ** 2 * rho / (1 - F * rho)
    np.testing.assert_allclose(R, rho, atol=1e-12)


LOSSLESS = [
    (Dielectric(1.5, 0.0), Medium(1.0, 0.8, 0.0, 0.5)),
    (Dielectric(1.5, 0.3), Medium(1.0, 0.8, 0.0, 0.5), Dielectric(1.2, 0.5),
     Medium(0.5, 3.0, 0.0, -0.3)),
    (Dielectric(1.5, 0.3),),
    (Medium(2.0, 30.0, 0.0, 0.95),),
]


@pytest.mark.parametrize("layers", LOSSLESS)
@pytest.mark.parametrize("ambient", [1.0, 1.33])
def test_lossless_furnace(layers, ambient):
    """Lossless media and conserving interfaces over a mirror reflect everything (the mirror
    absorbs <= 3e-8 per reflection at mu = 1e-4)."""
    st = Stack(layers + (MIRROR,), ambient_ior=ambient)
    R = ordinates.partial_reflectances(st, MU_FINE, microfacet="conserving")
    np.testing.assert_allclose(R[:, -1], 1.0, atol=1e-8)
    if not any(isinstance(x, Dielectric) and x.alpha > 0 for x in layers):  # no rough interface
        R_ss = ordinates.partial_reflectances(st, MU_FINE, microfacet="ss")
        np.testing.assert_allclose(R_ss[:, -1], 1.0, atol=1e-8)


# --------------------------------------------------------------------------------------------
# The solver: invariants
# --------------------------------------------------------------------------------------------
STACK_A = Stack((Dielectric(1.5, 0.3), Medium(1.0, (0.5, 2.0, 0.0), (0.1, 0.0, 0.3), 0.5),
                 Dielectric(1.3, 0.2), Conductor((0.2, 0.4, 1.3), (3.0, 2.4, 1.8), 0.2)))


def test_partial_reflectances_monotone_and_batched():
    mu = np.linspace(1.0, 0.01, 23)
    R = ordinates.partial_reflectances(STACK_A, mu)
    assert R.shape == (23, 4, 3)
    assert np.all(np.diff(R, axis=-2) >= -1e-12)
    assert np.all((R >= 0) & (R <= 1))
    one = np.stack([ordinates.partial_reflectances(STACK_A, np.array(m)) for m in mu])
    np.testing.assert_allclose(one, R, rtol=0, atol=1e-14)
    R2 = ordinates.partial_reflectances(STACK_A, mu.reshape(23, 1))
    assert R2.shape == (23, 1, 4, 3)
    np.testing.assert_allclose(R2[:, 0], R, atol=0)


def test_channels_are_independent():
    mu = np.array([1.0, 0.5, 0.1])
    R = ordinates.partial_reflectances(STACK_A, mu)
    for c in range(3):
        layers = []
        for x in STACK_A.layers:
            if isinstance(x, Medium):
                x = Medium(x.thickness, x.sigma_s[c], x.sigma_a[c], x.g)
            elif isinstance(x, Conductor):
                x = Conductor(x.ior[c], x.k[c], x.alpha)
            layers.append(x)
        Rc = ordinates.partial_reflectances(Stack(tuple(layers)), mu)
        np.testing.assert_allclose(Rc[..., 0], R[..., c], atol=1e-12)


def test_null_and_empty_media():
    base = (Dielectric(1.5, 0.3), Dielectric(1.2, 0.1), Conductor(0.5, 2.0, 0.2))
    mu = np.array([1.0, 0.5, 0.1])
    R0 = ordinates.partial_reflectances(Stack(base), mu)
    # zero thickness: a null component repeating the previous partial reflectance
    st = Stack(base[:1] + (Medium(0.0, 5.0, 1.0, 0.3),) + base[1:])
    R1 = ordinates.partial_reflectances(st, mu)
    assert R1.shape == (3, 4, 1)
    np.testing.assert_allclose(R1[:, [0, 2, 3]], R0, atol=1e-14)
    np.testing.assert_allclose(R1[:, 1], R1[:, 0], atol=0)
    # zero sigma: a medium that does nothing
    st = Stack(base[:1] + (Medium(3.0, 0.0, 0.0, 0.3),) + base[1:])
    R2 = ordinates.partial_reflectances(st, mu)
    np.testing.assert_allclose(R2[:, [0, 2, 3]], R0, atol=1e-13)
    # an index-matched interface is null too
    st = Stack(base[:1] + (Dielectric(1.5, 0.4),) + base[1:])
    R3 = ordinates.partial_reflectances(st, mu)
    np.testing.assert_allclose(R3[:, [0, 2, 3]], R0, atol=1e-14)


@pytest.mark.parametrize("layers", [(Dielectric(1.5, 0.4), Medium(1.0, 1.0, 0.2, 0.3),
                                     Conductor(0.5, 2.0, 0.0)),
                                    (Conductor((0.2, 1.1), (3.0, 2.0), 0.4),)])
def test_top_path_at_the_ordinates(layers):
    """top = (R_s, T_s column sums of the top component) at the ordinate cosines, where the
    interpolation between ordinates is exact, reproduces top=None."""
    st = Stack(layers)
    comps = st.components()
    top = comps[0]
    idx = {c.n_above for c in comps} | {c.n_below for c in comps if c.kind == "interface"}
    g = ordinates.grid(tuple(sorted(idx)), ordinates.N_SEGMENT)
    mu = g.mu(1.0)
    if top.kind == "interface":
        _, (R_s, T_s, _, _) = ordinates._interface(top.alpha, 1.0, top.n_below, g, "ss")
        r0 = np.repeat(R_s.sum(0)[:, None], st.n_channels, 1)
        t0 = np.repeat(T_s.sum(0)[:, None], st.n_channels, 1)
    else:
        R, _ = ordinates._conductor(top.alpha, tuple(top.eta), tuple(top.kappa), 1.0, g)
        r0, t0 = R.sum(1).T, np.zeros((mu.size, st.n_channels))
    a = ordinates.partial_reflectances(st, mu)
    b = ordinates.partial_reflectances(st, mu, top=(r0, t0))
    np.testing.assert_allclose(b, a, atol=1e-12)
    # and with twice the transmission, the light below the top counts twice
    if top.kind == "interface":
        c = ordinates.partial_reflectances(st, mu, top=(r0, 2 * t0))
        np.testing.assert_allclose(c[:, 1:] - c[:, :1], 2 * (a[:, 1:] - a[:, :1]), atol=1e-12)


# --------------------------------------------------------------------------------------------
# The solver against the Monte Carlo reference
# --------------------------------------------------------------------------------------------
COND = Conductor(0.5, 2.0, 0.0)
MC_STACKS = {
    "rough coat over gold": Stack((Dielectric(1.5, 0.3), GOLD)),
    "coat, medium, rough base": Stack((Dielectric(1.5, 0.3), Medium(1.0, 0.5, 0.1, 0.5),
                                       Conductor(0.2, 3.0, 0.2))),
    "index below the ambient": Stack((Dielectric(1.2, 0.3), Conductor(0.5, 2.0, 0.2)),
                                     ambient_ior=1.5),
    "eta < 1 inside": Stack((Dielectric(1.8, 0.2), Dielectric(1.3, 0.2),
                             Conductor(0.5, 2.0, 0.1))),
    "thick medium tau 24": Stack((Dielectric(1.5, 0.0), Medium(2.0, 10.0, 2.0, 0.6), COND)),
    "g = -0.7": Stack((Dielectric(1.5, 0.1), Medium(1.0, 3.0, 0.2, -0.7), COND)),
    "spectral sigma": Stack((Dielectric(1.5, 0.2), Medium(1.0, (0.0, 1.0, 4.0), (0.5, 0.1, 0.0),
                                                           0.3), GOLD)),
    "ambient 1.33": Stack((Dielectric(1.5, 0.4), Medium(0.5, 2.0, 0.2, 0.0), COND),
                          ambient_ior=1.33),
    "bare rough conductor": Stack((Conductor(0.5, 2.0, 0.5),)),
    "smooth coat, rough base": Stack((Dielectric(1.5, 0.0), Conductor(0.5, 2.0, 0.3))),
}


@pytest.mark.parametrize("name", [pytest.param(k, marks=pytest.mark.slow) if k == "spectral sigma"
                                  else k for k in MC_STACKS])
def test_agrees_with_monte_carlo(name):
    """|R - mc| <= 4 sigma + ALLOW, with and without the exact top albedos of tm_core.models.tmx
    (40000 walks per direction, seed 0)."""
    st = MC_STACKS[name]
    est = mc.albedo(st, MU, n_samples=40_000, seed=0)
    for top in (None, tmx.top_albedos(st, MU, "ss")):
        R = ordinates.partial_reflectances(st, MU, top=top)[:, -1]
        excess = np.abs(R - est.value) - ALLOW
        assert np.all(excess <= 4.0 * est.stderr), (R, est.value, est.stderr)


@pytest.mark.slow
def test_converges_in_n_segment():
    """The default n_segment = 16 is within ALLOW of n_segment = 32 on the MC stacks (measured
    max 1.8e-3, "eta < 1 inside" at mu = 0.07)."""
    for name, st in MC_STACKS.items():
        a = ordinates.partial_reflectances(st, MU, n_segment=16)
        b = ordinates.partial_reflectances(st, MU, n_segment=32)
        assert np.abs(a - b).max() <= ALLOW, name


G95 = Stack((Medium(1.0, 2.0, 0.3, 0.95), COND))


@pytest.mark.slow
def test_forward_peaked_medium_converges_to_monte_carlo():
    """g = 0.95 at grazing incidence needs finer ordinates: n_segment = 64 agrees with mc within
    4 sigma + 1e-3 (measured |64 - 128| <= 5.4e-4)."""
    mu = np.array([1.0, 0.5, 0.15, 0.05])
    est = mc.albedo(G95, mu, n_samples=40_000, seed=0)
    R = ordinates.partial_reflectances(G95, mu, n_segment=64)[:, -1]
    assert np.all(np.abs(R - est.value) - 1e-3 <= 4.0 * est.stderr), (R, est.value)


@pytest.mark.xfail(strict=True, reason=(
    "discretisation at the default n_segment = 16 for g = 0.95 at grazing incidence: "
    "Medium(1, 2, 0.3, g=0.95) over Conductor(0.5, 2): mu = 0.05 gives 0.3980 (n_segment 128: "
    "0.3898, 64: 0.3904, mc 0.3905 +- 8e-4), mu = 0.15 gives 0.2616 (64: 0.2566, 128: 0.2563): "
    "error 8e-3 > ALLOW"))
def test_forward_peaked_medium_default_resolution():
    mu = np.array([0.15, 0.05])
    a = ordinates.partial_reflectances(G95, mu)[:, -1]
    b = ordinates.partial_reflectances(G95, mu, n_segment=64)[:, -1]
    np.testing.assert_allclose(a, b, atol=ALLOW)


def test_near_smooth_rough_coat_at_grazing_incidence():
    """Near-smooth (alpha < NEAR_SMOOTH_ALPHA) interfaces and bases keep the light's direction with
    their single-scattering albedos. Binned to the ordinates instead, Dielectric(1.5, 1e-3) over
    Conductor(0.5, 2, 1e-3) gave 0.9044 at mu = 0.02 (mc 0.9137 +- 0.0013) and 0.9437 at
    mu = 0.005 (0.9508 +- 0.0009): the nearly specular light went to ordinates whose grazing exit
    cosines (0.0053, 0.028) bracket the beam's."""
    st = Stack((Dielectric(1.5, 1e-3), Conductor(0.5, 2.0, 1e-3)))
    mu = np.array([0.02, 0.005])
    est = mc.albedo(st, mu, n_samples=40_000, seed=0)
    R = ordinates.partial_reflectances(st, mu, top=tmx.top_albedos(st, mu, "ss"))[:, -1]
    assert np.all(np.abs(R - est.value) - ALLOW <= 4.0 * est.stderr), (R, est.value, est.stderr)


@pytest.mark.parametrize("kwargs", [{"microfacet": "foo"}, {"n_segment": 1},
                                    {"cos_theta_i": np.array([1.5])},
                                    {"cos_theta_i": np.array([-0.2])}])
def test_invalid_arguments_raise(kwargs):
    st = Stack((Dielectric(1.5, 0.3), Conductor(0.5, 2.0, 0.2)))
    kw = {"cos_theta_i": np.array([0.5])} | kwargs
    mu = kw.pop("cos_theta_i")
    with pytest.raises(ValueError):
        ordinates.partial_reflectances(st, mu, **kw)


@pytest.mark.parametrize("layers, tol", [
    ((Dielectric(1.5, 0.3), Medium(1.0, (0.5, 2.0), (0.1, 0.0), 0.5), Dielectric(1.0, 0.2),
      Medium(0.5, 1.0, 0.2, -0.3), Conductor((0.2, 0.4), (3.0, 2.4), 0.2)), 1e-13),
    (STACK_A.layers, 2e-4)])
def test_partial_stack_is_the_stack_over_a_black_base(layers, tol):
    """R_0c (light transmitted below component c lost, docs/tm6.md § Lobes) equals the albedo of
    the layers 0..c over an index-matched black base (Conductor(n, 0): F = 0, everything enters
    and is absorbed). Exact when the truncated stack has the same region indices (the same grid);
    otherwise the grids differ (STACK_A without its 1.3 layer: measured <= 8.6e-5)."""
    st = Stack(layers)
    mu = np.array([1.0, 0.6, 0.2, 0.04])
    R = ordinates.partial_reflectances(st, mu)
    n = 1.0
    for c, layer in enumerate(layers[:-1]):
        n = layer.ior if isinstance(layer, Dielectric) else n
        black = Stack(layers[: c + 1] + (Conductor(n, 0.0, 0.0),))
        Rc = ordinates.partial_reflectances(black, mu)
        for k in (-1, -2):  # the black base adds nothing
            np.testing.assert_allclose(np.broadcast_to(Rc[:, k], R[:, c].shape), R[:, c],
                                       atol=tol)


def test_first_partial_is_the_top_albedo():
    """R_00 of a rough top is its single-scattering reflectance: exactly r0 with ``top=``,
    within the interpolation between ordinates (and the VNDF rule) without; checked against
    the brute-force quadrature (measured <= 1.2e-3 without top at mu in [0.05, 1])."""
    st = Stack((Dielectric(1.5, 0.3), Medium(1.0, 1.0, 0.1, 0.3), GOLD))
    mu = np.array([1.0, 0.77, 0.45, 0.2, 0.05])
    r, t = brute_albedo(mu, 0.3, lambda c: fresnel_dielectric(c, 1.5), 1.5, n=200)
    R = ordinates.partial_reflectances(st, mu)
    np.testing.assert_allclose(R[:, 0], np.repeat(r[:, None], 3, 1), atol=2e-3)
    r0, t0 = np.repeat(r[:, None], 3, 1), np.repeat(t[:, None], 3, 1)
    Rt = ordinates.partial_reflectances(st, mu, top=(r0, t0))
    np.testing.assert_allclose(Rt[:, 0], r0, atol=1e-15)
    np.testing.assert_allclose(Rt, R, atol=3e-3)
