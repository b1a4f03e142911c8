"""The TM6 flux algebra (tm_core.models.transfer, with the transfer-form oracle of
tests/tm_core/transfer_oracle.py): closed forms against the matrix exponential of the thin-slab
generator, block products against dense products, the flux extraction against a direct 6x6 linear
solve, the overflow-free scaled form without a tau clamp, and the scattering (adding) form against
the transfer form (docs/tm6.md § Media, § Transfer form and scattering form)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from tests.tm_core import transfer_oracle as oracle
from tm_core.kernels.hg import backscatter_fraction_fit
from tm_core.models import transfer

RNG = np.random.default_rng(7)


def generator(sigma_t: float, sigma_f: float, sigma_b: float) -> np.ndarray:
    """The thin-slab generator K (dx/ds = K x, s downward along the path; docs/tm6.md § Transfer
    form and scattering form)."""
    K = np.zeros((6, 6))
    pd, pu, fd, fu, bd, bu = range(6)
    K[pd, pd] = -sigma_t
    K[pu, pu] = +sigma_t
    K[fd, fd], K[fd, pd], K[fd, bu] = -(sigma_t - sigma_f), sigma_f, sigma_b
    K[bu, bu], K[bu, pd], K[bu, fd] = +(sigma_t - sigma_f), -sigma_b, -sigma_b
    K[fu, fu], K[fu, pu], K[fu, bd] = +(sigma_t - sigma_f), -sigma_f, -sigma_b
    K[bd, bd], K[bd, pu], K[bd, fu] = -(sigma_t - sigma_f), sigma_b, sigma_b
    return K


def medium_coefficients(ss: float, sa: float, g: float, weighted: bool):
    sb = ss * float(backscatter_fraction_fit(g))
    sf = ss - sb
    st = ss + sa
    if weighted:  # K_g: sigma_f -> g sigma_f in every gain term, sigma_b -> -g sigma_b
        return st, sf * g, -sb * g
    return st, sf, sb


MEDIA = [  # (sigma_s, sigma_a, g, tau)
    (0.755, 0.0, 0.9, 1.0),
    (0.755, 0.0, 0.0, 2.0),
    (2.0, 0.3, 0.5, 0.7),
    (1.0, 1e-9, -0.4, 3.0),
    (0.2, 2.0, 0.95, 1.5),
    (3.0, 0.0, 0.7, 4.0),
]


@pytest.mark.parametrize("weighted", [False, True], ids=["energy", "asymmetry"])
@pytest.mark.parametrize(("ss", "sa", "g", "tau"), MEDIA)
def test_closed_form_medium_equals_matrix_exponential(ss, sa, g, tau, weighted):
    st, sf, sb = medium_coefficients(ss, sa, g, weighted)
    expected = scipy.linalg.expm(-generator(st, sf, sb) * tau)
    a, b = np.array([st - sf]), np.array([sb])
    M = transfer.medium_matrix(np.array([st]), a, b, np.array([tau]))
    np.testing.assert_allclose(oracle.to_dense(M)[0], expected, rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize(("ss", "sa", "g", "tau"), MEDIA)
def test_closed_form_medium_equals_the_hyperbolic_formulas(ss, sa, g, tau):
    """The overflow-free slab equals the sinh/cosh closed forms (docs/tm6.md § Media) and their
    limits."""
    st, sf, sb = medium_coefficients(ss, sa, g, False)
    a, b = st - sf, sb
    _, _, q, dn, gt = transfer.medium_slab(np.array(a), np.array(b), np.array(tau))
    R, T = b * q / dn, np.exp(-gt) / dn
    gamma = np.sqrt(max(a * a - b * b, 0.0))
    if gamma * tau > 1e-6:
        S, C = np.sinh(gamma * tau), np.cosh(gamma * tau)
        R_ref, T_ref = b * S / (gamma * C + a * S), gamma / (gamma * C + a * S)
    else:  # the lossless limit, where the hyperbolic forms are 0/0
        R_ref, T_ref = b * tau / (1 + a * tau), 1 / (1 + a * tau)
    np.testing.assert_allclose([R, T], [R_ref, T_ref], rtol=1e-6)


def test_sigma_a_to_zero_is_continuous():
    ss, g, tau = 0.755, 0.9, 1.0
    out = []
    for sa in (0.0, 1e-14, 1e-9, 1e-7):
        st, sf, sb = medium_coefficients(ss, sa, g, False)
        _, _, q, dn, gt = transfer.medium_slab(np.array(st - sf), np.array(sb), np.array(tau))
        out.append((sb * q / dn, np.exp(-gt) / dn))
    out = np.array(out)
    np.testing.assert_allclose(out, np.broadcast_to(out[0], out.shape), atol=2e-7)
    a = b = medium_coefficients(ss, 0.0, g, False)[2]
    np.testing.assert_allclose(out[0], [b * tau / (1 + a * tau), 1 / (1 + a * tau)], rtol=1e-14)


def random_interface(shape=(), c=1):
    r = RNG.uniform(0, 0.9, shape + (c,) * 0 + (8,))
    r, t = r[..., :4], 1 - r[..., :4] * RNG.uniform(0.8, 1.0, shape + (4,))
    args = [r[..., 0], t[..., 0], r[..., 1], t[..., 1], r[..., 2], t[..., 2], r[..., 3], t[..., 3]]
    return transfer.interface_matrix(*(x[..., None] for x in args))


def random_medium(shape=(), c=3, scale=1.0):
    ss = RNG.uniform(0.1, 2, shape + (c,)) * scale
    sa = RNG.uniform(0, 0.5, shape + (c,)) * scale
    g = 0.6
    sb = ss * float(backscatter_fraction_fit(g))
    sf = ss - sb
    st = ss + sa
    tau = RNG.uniform(0.2, 2, shape + (1,))
    return transfer.medium_matrix(st, st - sf, sb, tau)


def test_block_product_equals_dense_product():
    mats = [random_interface((4,)), random_medium((4,)), random_interface((4,)),
            random_medium((4,))]
    acc = mats[0]
    dense = oracle.to_dense(mats[0])
    for m in mats[1:]:
        acc = oracle.matmul(acc, m)
        dense = dense @ oracle.to_dense(m)
        np.testing.assert_allclose(
            oracle.to_dense(acc), dense, rtol=1e-10, atol=1e-10 * np.abs(dense).max()
        )


def direct_solve(M: np.ndarray, rho: float | np.ndarray) -> np.ndarray:
    """Solve x_top = M x_bot with (P, F, B)_dn(top) = (1, 0, 0) and ups = rho * downs at the
    bottom, as one 6x6 linear system; returns the top (P, F, B)_up."""
    n = M.shape[:-2]
    rho = np.broadcast_to(rho, n)
    # unknowns u = (P_up_top, F_up_top, B_up_top, P_dn_bot, F_dn_bot, B_dn_bot)
    A = np.zeros(n + (6, 6))
    rhs = np.zeros(n + (6,))
    rhs[..., 0] = 1.0  # P_dn at the top
    ups_top = {1: 0, 3: 1, 5: 2}
    for i in range(6):
        if i in ups_top:
            A[..., i, ups_top[i]] = -1.0
        for fam, (dn, up) in enumerate([(0, 1), (2, 3), (4, 5)]):
            A[..., i, 3 + fam] += M[..., i, dn] + M[..., i, up] * rho
    u = np.linalg.solve(A, rhs[..., None])[..., 0]
    return u[..., :3]


@pytest.mark.parametrize("rho", [None, 0.0, 0.9, 1.0])
def test_extraction_equals_direct_6x6_solve(rho):
    acc = random_interface((5,))
    for m in (
        random_medium((5,)),
        random_interface((5,)),
        random_medium((5,)),
        random_medium((5,)),
    ):
        acc = oracle.matmul(acc, m)
    rho_arr = None if rho is None else np.full((5, 3), rho)
    R = np.stack(oracle.reflectances(acc, rho_arr), axis=-1)  # (5, 3 channels, 3 fluxes)
    expected = direct_solve(oracle.to_dense(acc), 0.0 if rho is None else rho)
    np.testing.assert_allclose(R, expected, rtol=1e-9, atol=1e-12)


def test_extraction_of_a_single_medium_is_the_two_flux_slab():
    ss, sa, g, tau = 0.755, 0.05, 0.3, 1.3
    st, sf, sb = medium_coefficients(ss, sa, g, False)
    M = transfer.medium_matrix(np.array([st]), np.array([st - sf]), np.array([sb]), np.array([tau]))
    R_P, R_F, R_B = oracle.reflectances(M)
    _, _, q, dn, _ = transfer.medium_slab(np.array(st - sf), np.array(sb), np.array(tau))
    np.testing.assert_allclose(
        [R_P[0], R_F[0], R_B[0]], [0.0, 0.0, sb * q / dn], atol=1e-15, rtol=1e-13
    )


def test_thick_stacks_stay_finite_and_reach_the_semi_infinite_limit():
    """No tau clamp (docs/tm6.md § Decisions): a 40-slab stack with sigma_t tau up to 1e4 per slab
    neither overflows nor shortens the slabs; its reflectance reaches the semi-infinite two-flux
    value."""
    ss, sa, g = 5.0, 0.5, 0.5
    st, sf, sb = medium_coefficients(ss, sa, g, False)
    a, b = st - sf, sb
    r_inf = (a - np.sqrt(a * a - b * b)) / b
    acc = None
    for tau in np.geomspace(0.1, 2000.0, 40):
        m = transfer.medium_matrix(np.array([st]), np.array([a]), np.array([b]), np.array([tau]))
        acc = m if acc is None else oracle.matmul(acc, m)
    for e in oracle.entries(acc.P, acc.C, acc.E, acc.X, acc.Y):
        assert np.all(np.isfinite(e))
    assert np.all(np.isfinite(acc.kP)) and np.all(np.isfinite(acc.kF))
    R_P, R_F, R_B = oracle.reflectances(acc, np.array([0.8]))
    np.testing.assert_allclose(R_B, r_inf, rtol=1e-12)
    np.testing.assert_allclose([R_P, R_F], 0.0, atol=1e-15)


def test_conservative_slab_is_algebraic_in_tau_not_clamped():
    """No tau clamp: a white slab at grazing path length tau = 1e3 has R = b tau / (1 + b tau),
    not the value at a clamped tau."""
    b = 0.05
    tau = 1000.0
    M = transfer.medium_matrix(np.array([b]), np.array([b]), np.array([b]), np.array([tau]))
    R_B = oracle.reflectances(M)[2]
    np.testing.assert_allclose(R_B, b * tau / (1 + b * tau), rtol=1e-12)


def test_normalisation_does_not_change_the_matrix():
    acc = oracle.matmul(random_interface((3,)), random_medium((3,)), normalize=False)
    np.testing.assert_allclose(
        oracle.to_dense(oracle.normalized(acc)), oracle.to_dense(acc), rtol=1e-13, atol=1e-14
    )


def test_opaque_interface_is_guarded():
    one, zero = np.ones((2, 1)), np.zeros((2, 1))
    m = transfer.interface_matrix(one, zero, one, zero, one, zero, one, zero)
    acc = oracle.matmul(m, random_medium((2,)))
    R = oracle.reflectances(acc, np.full((2, 3), 0.5))
    np.testing.assert_allclose(R[0], 1.0)
    np.testing.assert_allclose(R[1:], 0.0, atol=1e-12)


# ----------------------------------------------------------------------------------------------
# Scattering (adding) form: same reflectances as the transfer form, stable where it is not
# ----------------------------------------------------------------------------------------------


def random_factors(n, rng):
    r = rng.uniform(0, 0.95, (8, n))
    r[1::2] = 1 - r[0::2] * rng.uniform(0.8, 1.0, (4, n))  # t = 1 - r - loss
    return r[:, None, :]  # (8, 1, n): channel axis 1


def random_slab(n, c, rng):
    ss = rng.uniform(0.1, 2, (c, 1))
    sa = rng.uniform(0, 0.5, (c, 1))
    g = 0.6
    sb = ss * float(backscatter_fraction_fit(g))
    sf = ss - sb
    st = ss + sa
    tau = rng.uniform(0.2, 2, n)
    return st, st - sf, sb, tau


@pytest.mark.parametrize("rho", [None, 0.0, 0.7, 1.0])
def test_star_product_equals_transfer_matrix(rho):
    rng = np.random.default_rng(11)
    n, c = 6, 3
    S, acc = None, None
    for k in range(5):
        if k % 2 == 0:
            f = random_factors(n, rng)
            sc, M = transfer.interface_scattering(*f), transfer.interface_matrix(*f)
        else:
            st, a, b, tau = random_slab(n, c, rng)
            _, _, q, dn, gt = transfer.medium_slab(a, b, tau)
            sc = transfer.medium_scattering(np.exp(-st * tau), b * q / dn, np.exp(-gt) / dn)
            M = transfer.medium_matrix(st, a, b, tau)
        S = sc if S is None else transfer.star(S, sc)
        acc = M if acc is None else oracle.matmul(acc, M)
        if rho is None:
            R_star = transfer.flux_reflectances(S.R)
            R_tm = oracle.reflectances(acc)
        else:
            rr = np.full((c, n), rho)
            R_star = transfer.flux_reflectances(transfer.over_substrate(S, rr))
            R_tm = oracle.reflectances(acc, rr)
        for x, y in zip(R_star, R_tm, strict=True):
            np.testing.assert_allclose(
                np.broadcast_to(x, (c, n)), np.broadcast_to(y, (c, n)), rtol=1e-10, atol=1e-13
            )


def test_star_product_is_stable_where_the_transfer_matrix_is_not():
    """A thick white slab over two nearly opaque TIR interfaces and a mirror: the transfer form
    loses its digits (1 - r'r ~ 1e-9 times entries ~ a tau); adding keeps the lossless total."""
    b, tau = 8.0, 1e5
    _, _, q, dn, gt = transfer.medium_slab(np.array(b), np.array(b), np.array(tau))
    slab = transfer.medium_scattering(np.array(0.0), b * q / dn, np.exp(-gt) / dn)
    t = np.array(1e-9)
    opaque = transfer.interface_scattering(1 - t, t, 1 - t, t, 1 - t, t, 1 - t, t)
    S = transfer.star(transfer.star(slab, opaque), opaque)
    R = transfer.flux_reflectances(transfer.over_substrate(S, np.array(1.0)))
    np.testing.assert_allclose(sum(R), 1.0, atol=1e-12)


def test_star_shared_scalar_parts_equal_the_plain_formula():
    """star computes (I - top.Ru bottom.R)^-1 from (I - bottom.R top.Ru)^-1 (perf, _swap_s):
    it must equal op_inv_one_minus(op_mul(top.Ru, bottom.R)) bit for bit, for interfaces
    (shared k+-) and media (distinct k+-)."""
    from tm_core.models import transfer as tr

    rng = np.random.default_rng(3)
    n = 64

    def iface():
        r = rng.uniform(0.0, 0.9, (2, 1, n))
        rs = rng.uniform(0.0, 0.9, (2, 1, n))
        return tr.interface_scattering(r, 1 - r, r, 1 - r, rs, 1 - rs, rs, 1 - rs)

    def medium():
        t_p = rng.uniform(0.0, 0.9, (2, 3, n))
        return tr.medium_scattering(
            t_p, rng.uniform(0.0, 0.5, (2, 3, n)), rng.uniform(0.0, 0.5, (2, 3, n))
        )

    for top, bottom in [
        (iface(), medium()),
        (medium(), iface()),
        (iface(), iface()),
        (medium(), medium()),
    ]:
        BR = tr.op_mul(bottom.R, top.Ru)
        got = tr._swap_s(bottom.R, top.Ru, BR, tr.op_inv_one_minus(BR))
        want = tr.op_inv_one_minus(tr.op_mul(top.Ru, bottom.R))
        for g, w in zip(got, want, strict=True):
            assert (g is None) == (w is None)
            if g is not None:
                np.testing.assert_array_equal(np.broadcast_to(g, np.shape(w)), w)
