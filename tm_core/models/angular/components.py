"""Per-component matrices of the angular solution, per azimuthal Fourier order.

Every component is a :class:`Block`: four flux matrices per order and channel (light arriving
from above: ``R`` back up in the region above, ``T`` down into the region below; from below:
``Rb`` back down, ``Tb`` up), in the Fourier projection of :mod:`tm_core.models.angular.grid`,
and the *delta* part of each (the flux that keeps its direction: Fresnel factors of smooth
surfaces, the unscattered transmission of media), which is the same diagonal for every order.
The full matrices include the delta parts.

The scattering conventions are those of the Monte Carlo reference (``tm_core.mc.kernels``):

* rough dielectric and rough conductor (alpha >= SMOOTH_ALPHA): the single-scattering GGX BSDF
  (Walter et al. 2007, uncorrelated Smith G2, exact Fresnel, flux form) evaluated from each
  ordinate at ``n_sub`` Gauss-Legendre cosines per output bin and ``n_phi + 1`` azimuths on
  [0, pi], projected on the orders (:func:`_project`); each column is then brought to the
  albedo of the deterministic visible-normal quadrature
  :func:`~tm_core.models.angular.grid.vndf_quadrature` (:func:`_normalise`);
* smooth dielectric: exact Fresnel reflection and transmission on the diagonal (the shared
  invariant grid makes a smooth interface diagonal), total internal reflection included;
* smooth conductor: exact complex Fresnel on the diagonal;
* Lambertian base: order 0 only;
* medium: the Henyey-Greenstein phase function integrated over the output bins and projected
  on the orders the same way (:func:`_phase`); the generator of the discrete ordinates is
  exponentiated over a thin slab (optical depth per cosine <= ``THIN``) and doubled to the
  thickness (adding of two identical slabs), which keeps flux conservation exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tm_core.kernels.fresnel import fresnel_conductor, fresnel_conductor_real, fresnel_dielectric
from tm_core.kernels.ggx import GRAZING_COS, SMOOTH_ALPHA, sample_vndf, smith_g1
from tm_core.kernels.hg import hg_phase
from tm_core.kernels.numerics import gauss_legendre
from tm_core.mc import kernels as mck
from tm_core.models.angular.grid import Grid, vndf_quadrature
from tm_core.stack import Component

__all__ = [
    "THIN",
    "Block",
    "Quadrature",
    "azimuths",
    "bin_nodes",
    "block",
    "delta_scalars",
    "microfacet_albedo",
]

#: Largest optical depth per ordinate cosine of the thin slab that is exponentiated: the
#: generator's 1-norm times the thickness is then <= 2 THIN = 1/32, where its Taylor polynomial
#: of degree 4 is exact to ~1e-9 of the thin slab's scattering (:func:`_thin_slab`).
THIN = 1.0 / 64.0
#: Orders of a phase function below this fraction of order 0 (largest entry) are dropped: the
#: medium scatters nothing in them (an isotropic medium has order 0 only).
ORDER_FLOOR = 1e-9


@dataclass(frozen=True)
class Quadrature:
    """Sizes of the per-component quadratures: visible-normal azimuths (on a half circle) and
    heights (the albedos of rough surfaces); Gauss-Legendre cosines per output bin and azimuth
    intervals on [0, pi] (the projections of rough surfaces and phase functions)."""

    n_az: int
    n_h: int
    n_sub: int
    n_phi: int


@dataclass(frozen=True, eq=False)
class Block:
    """A component's matrices (M, C or 1, out, in) and delta parts (C or 1, nodes).

    ``na``, ``nb``: node counts of the regions above and below (``nb`` = 0 for a base). The
    delta vectors ``t`` and ``tb`` cover the ``min(na, nb)`` nodes present on both sides.
    """

    na: int
    nb: int
    R: np.ndarray
    T: np.ndarray | None
    Rb: np.ndarray | None
    Tb: np.ndarray | None
    r: np.ndarray
    t: np.ndarray | None
    rb: np.ndarray | None
    tb: np.ndarray | None


def _away(mu: np.ndarray) -> np.ndarray:
    """Away directions (n, 1, 3) with cosines ``mu`` whose travel direction has azimuth 0."""
    m = np.maximum(mu, GRAZING_COS)[:, None]
    return np.stack(np.broadcast_arrays(-np.sqrt(1.0 - m * m), 0.0 * m, m), axis=-1)


def _microfacet(mu: np.ndarray, alpha: float, quad: Quadrature):
    """Visible-normal samples for arrivals with cosines ``mu``: x (n, 1, 3), h (n, Q, 3),
    x.h (n, Q), reflected away directions (n, Q, 3) and the quadrature weights (Q,)."""
    u1, u2, q = vndf_quadrature(quad.n_az, quad.n_h)
    x = _away(mu)
    h = sample_vndf(x, np.asarray(alpha), u1[None, :], u2[None, :])
    c = np.clip(np.sum(x * h, axis=-1), 0.0, 1.0)
    y = 2.0 * c[..., None] * h - x
    return x, h, c, y, q


def bin_nodes(g: Grid, n: float, n_sub: int) -> tuple[np.ndarray, np.ndarray]:
    """Sub-nodes of the bins of a region of index ``n``: cosines (m n_sub,), bin by bin, and
    their Gauss-Legendre weights in ``dmu``."""
    m = g.count(n)
    e = np.sqrt(np.maximum(1.0 - np.square(g.edges[:m + 1] / n), 0.0))  # descending
    x, w = gauss_legendre(n_sub)
    half = 0.5 * (e[:-1] - e[1:])
    mu_s = (0.5 * (e[:-1] + e[1:]))[:, None] + half[:, None] * x[None, :]
    return mu_s.ravel(), (half[:, None] * w[None, :]).ravel()


def azimuths(n_phi: int, orders: int) -> tuple[np.ndarray, np.ndarray]:
    """Azimuths (n_phi + 1,) on [0, pi] and the table (n_phi + 1, M) that maps the values of an
    even function of the azimuth there to its Fourier orders (the integral of f cos(m phi)
    over the circle, by the trapezoidal rule)."""
    phi = np.linspace(0.0, np.pi, n_phi + 1)
    tw = np.full(phi.size, np.pi / n_phi)
    tw[[0, -1]] *= 0.5
    return phi, 2.0 * tw[:, None] * np.cos(phi[:, None] * np.arange(orders)[None, :])


def _project(kernel, mu_in: np.ndarray, mu_s: np.ndarray, w_s: np.ndarray, n_sub: int,
             down: bool, orders: int, n_phi: int, n_ch: int) -> np.ndarray:
    """(M, C, m_out, n_in) flux matrices of a surface kernel ``kernel(x, y) -> (P, C)``
    (flux-form f for away directions in the frame whose +z is the arrival side) from inputs at
    cosines ``mu_in`` into the output bins of the sub-nodes ``mu_s`` (on the arrival side, or
    across the surface if ``down``): each entry integrates f |cos| over the bin and the
    azimuth with the weights of the order."""
    phi, cos_tab = azimuths(n_phi, orders)
    m_out = mu_s.size // n_sub
    sin_s = np.sqrt(np.maximum(1.0 - mu_s * mu_s, 0.0))
    y = np.stack(np.broadcast_arrays(sin_s[:, None] * np.cos(phi)[None, :],
                                     sin_s[:, None] * np.sin(phi)[None, :],
                                     (-mu_s if down else mu_s)[:, None]), axis=-1)
    y = y.reshape(-1, 3)
    x_all = _away(mu_in)[:, 0, :]
    out = np.empty((orders, n_ch, m_out, mu_in.size))
    step = max(1, 300_000 // y.shape[0])
    wmu = (w_s * mu_s)[None, :, None, None]
    for lo in range(0, mu_in.size, step):
        hi = min(mu_in.size, lo + step)
        x = np.repeat(x_all[lo:hi], y.shape[0], axis=0)
        f = kernel(x, np.tile(y, (hi - lo, 1))).reshape(hi - lo, mu_s.size, phi.size, -1)
        fm = np.einsum("nspc,pm->nscm", f, cos_tab) * wmu
        fm = fm.reshape(hi - lo, m_out, n_sub, f.shape[-1], orders).sum(axis=2)
        out[:, :, :, lo:hi] = np.transpose(fm, (3, 2, 1, 0))
    return out


def _normalise(M: np.ndarray, target: np.ndarray) -> np.ndarray:
    """M (M, C, out, in) with its order-0 column sums brought to ``target`` (C, in).

    A deficit is what the bin quadrature missed of a lobe narrower than the bins: it is added
    on the diagonal (the specular direction: the same invariant, travel azimuth 0, so the
    same value for every order; columns without a diagonal entry are scaled). An excess scales
    the column down."""
    s = M[0].sum(axis=-2)
    target = np.broadcast_to(target, np.broadcast_shapes(target.shape, s.shape))
    deficit = target - s
    k = min(M.shape[-2], M.shape[-1])
    add = np.zeros_like(deficit)
    add[:, :k] = np.maximum(deficit[:, :k], 0.0)
    scale = np.divide(target - add, s, out=np.zeros_like(deficit), where=s > 0)
    out = M * scale[None, :, None, :]
    idx = np.arange(k)
    out[:, :, idx, idx] += add[None, :, :k]
    return out


def _rough_dielectric_side(g: Grid, n_x: float, n_y: float, alpha: float, orders: int,
                           quad: Quadrature, n_above: float,
                           n_below: float) -> tuple[np.ndarray, np.ndarray]:
    """(R, T) of a rough dielectric for light arriving from the side of index ``n_x``: the
    single-scattering BSDF projected on the bins (:func:`_project`), each column scaled to
    the albedos of the visible-normal quadrature (exact energy also for lobes narrower than
    the bins)."""
    mu = g.mu(n_x)
    al = np.asarray(alpha)
    x, h, c, y, q = _microfacet(mu, alpha, quad)
    eta = n_y / n_x
    fr = fresnel_dielectric(c, np.asarray(eta))
    ok_r = y[..., 2] > GRAZING_COS
    a_r = np.sum(np.where(ok_r, fr * smith_g1(np.abs(y[..., 2]), al), 0.0) * q, axis=-1)
    cos_t = np.sqrt(np.maximum(1.0 - (1.0 - c * c) / (eta * eta), 0.0))
    yt = -x / eta + (c / eta - cos_t)[..., None] * h
    yt_z = yt[..., 2] / np.linalg.norm(yt, axis=-1)
    ok_t = (yt_z < -GRAZING_COS) & (fr < 1.0)
    a_t = np.sum(np.where(ok_t, (1.0 - fr) * smith_g1(np.abs(yt_z), al), 0.0) * q, axis=-1)
    flip = np.array([1.0, 1.0, 1.0 if n_x == n_above else -1.0])

    def kernel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return mck.dielectric_eval(a * flip, b * flip, n_above, n_below, alpha)[0][:, None]

    args = (quad.n_sub, orders, quad.n_phi, 1)
    R = _project(kernel, mu, *bin_nodes(g, n_x, quad.n_sub), args[0], False, *args[1:])
    T = _project(kernel, mu, *bin_nodes(g, n_y, quad.n_sub), args[0], True, *args[1:])
    return _normalise(R, a_r[None]), _normalise(T, a_t[None])


def microfacet_albedo(comp: Component, mu: np.ndarray, n_ch: int,
                      quad: Quadrature) -> np.ndarray:
    """(C, N) single-scattering reflection albedo of a rough dielectric or conductor for light
    from above at cosines ``mu`` (N,), by the quadrature of its reflection matrices."""
    out = np.zeros((n_ch, mu.size))
    step = max(1, 1_000_000 // (quad.n_az * quad.n_h))
    for lo in range(0, mu.size, step):
        sl = slice(lo, lo + step)
        _, _, c, y, q = _microfacet(mu[sl], comp.alpha, quad)
        g1 = np.where(y[..., 2] > GRAZING_COS, smith_g1(np.abs(y[..., 2]), np.asarray(comp.alpha)),
                      0.0) * q
        if comp.kind == "conductor":
            fr = fresnel_conductor_real(c[None], comp.eta[:, None, None],
                                        comp.kappa[:, None, None])
        else:
            fr = fresnel_dielectric(c, np.asarray(comp.n_below / comp.n_above))[None]
        out[:, sl] = np.sum(fr * g1[None], axis=-1)
    return out


def _diag(values: np.ndarray, n_out: int, n_in: int, orders: int) -> np.ndarray:
    """(M, C, n_out, n_in) with ``values`` (C, k) on the leading diagonal, for every order."""
    out = np.zeros((orders, values.shape[0], n_out, n_in))
    k = np.arange(values.shape[1])
    out[:, :, k, k] = values[None]
    return out


def delta_scalars(comp: Component, s: np.ndarray, n_ch: int):
    """Delta coefficients (r, t, rb, tb), each (C, len(s)), of a component at invariants ``s``:
    what keeps its direction (0 for rough surfaces and scattered light). Entries where ``s`` is
    outside a region are 0 for its transmissions."""
    shape = (n_ch, s.size)
    zero = np.zeros(shape)
    if comp.kind == "medium":
        mu = np.sqrt(np.maximum(1.0 - np.square(s / comp.n_above), 0.0))
        st = (comp.sigma_s + comp.sigma_a)[:, None]
        with np.errstate(divide="ignore", over="ignore"):
            t = np.where(mu > 0, np.exp(-st * comp.thickness / np.maximum(mu, 1e-300)), 0.0)
        if comp.thickness == 0:
            t = np.ones(shape)
        return zero, t, zero, t
    if comp.alpha >= SMOOTH_ALPHA or comp.kind == "diffuse":
        return zero, zero, zero, zero
    mu_a = np.sqrt(np.maximum(1.0 - np.square(s / comp.n_above), 0.0))
    if comp.kind == "conductor":
        r = fresnel_conductor(mu_a[None, :], comp.eta[:, None], comp.kappa[:, None])
        return r * np.ones(shape), zero, zero, zero
    inside = s < min(comp.n_above, comp.n_below)
    mu_b = np.sqrt(np.maximum(1.0 - np.square(s / comp.n_below), 0.0))
    r = fresnel_dielectric(mu_a, np.asarray(comp.n_below / comp.n_above))
    rb = fresnel_dielectric(mu_b, np.asarray(comp.n_above / comp.n_below))
    t = np.where(inside, 1.0 - r, 0.0)
    tb = np.where(inside, 1.0 - rb, 0.0)
    one = np.ones(shape)
    return r * one, t * one, rb * one, tb * one


def _smooth_block(comp: Component, g: Grid, n_ch: int, orders: int) -> Block:
    """A component whose matrices are all delta (diagonal)."""
    na = g.count(comp.n_above)
    nb = 0 if comp.kind == "conductor" else g.count(comp.n_below)
    r, t, rb, tb = delta_scalars(comp, g.s[:max(na, nb)], n_ch)
    if comp.kind == "conductor":
        return Block(na, 0, _diag(r[:, :na], na, na, orders), None, None, None,
                     r[:, :na], None, None, None)
    k = min(na, nb)
    return Block(na, nb, _diag(r[:, :na], na, na, orders), _diag(t[:, :k], nb, na, orders),
                 _diag(rb[:, :nb], nb, nb, orders), _diag(tb[:, :k], na, nb, orders),
                 r[:, :na], t[:, :k], rb[:, :nb], tb[:, :k])


def _rough_dielectric(comp: Component, g: Grid, orders: int, quad: Quadrature) -> Block:
    na, nb = g.count(comp.n_above), g.count(comp.n_below)
    n_a, n_b = comp.n_above, comp.n_below
    R, T = _rough_dielectric_side(g, n_a, n_b, comp.alpha, orders, quad, n_a, n_b)
    Rb, Tb = _rough_dielectric_side(g, n_b, n_a, comp.alpha, orders, quad, n_a, n_b)
    k = min(na, nb)
    z = np.zeros((1, k))
    return Block(na, nb, R, T, Rb, Tb, np.zeros((1, na)), z, np.zeros((1, nb)), z)


def _rough_conductor(comp: Component, g: Grid, orders: int, quad: Quadrature) -> Block:
    n = comp.n_above
    mu = g.mu(n)
    target = microfacet_albedo(comp, mu, comp.eta.size, quad)

    def kernel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return mck.conductor_eval(a, b, comp.eta, comp.kappa, comp.alpha)[0]

    R = _project(kernel, mu, *bin_nodes(g, n, quad.n_sub), quad.n_sub, False, orders,
                 quad.n_phi, comp.eta.size)
    R = _normalise(R, target)
    return Block(mu.size, 0, R, None, None, None, np.zeros((1, mu.size)), None, None, None)


def _diffuse(comp: Component, g: Grid, orders: int) -> Block:
    n = comp.n_above
    m = g.count(n)
    R = np.zeros((orders, comp.albedo.size, m, m))
    R[0] = 2.0 * comp.albedo[:, None, None] * (g.weight[:m] / (n * n))[None, :, None]
    return Block(m, 0, R, None, None, None, np.zeros((1, m)), None, None, None)


def _phase(g: Grid, n: float, gg: float, orders: int, quad: Quadrature):
    """HG phase matrices (M, 1, N, N) of down-going inputs at the ordinates: to down-going
    (``P_dd``) and to up-going (``P_du``) output bins; the up-going inputs are their mirror
    images. Each entry integrates the phase function over the output bin (``n_sub``
    Gauss-Legendre cosines per bin) and its Fourier order over the azimuth (trapezoidal rule on
    [0, pi] with ``n_phi`` intervals, the phase function being even in the azimuth). The columns
    are normalised to a scattered flux of exactly 1 (order 0)."""
    mu = g.mu(n)
    m = mu.size
    mu_s, w_s = bin_nodes(g, n, quad.n_sub)
    sin_s = np.sqrt(np.maximum(1.0 - mu_s * mu_s, 0.0))
    phi, cos_tab = azimuths(quad.n_phi, orders)
    sin_i = np.sqrt(np.maximum(1.0 - mu * mu, 0.0))
    out = np.empty((2, orders, m, m))
    step = max(1, 4_000_000 // (mu_s.size * phi.size))
    cphi = np.cos(phi)
    for lo in range(0, m, step):
        hi = min(m, lo + step)
        a = (sin_i[lo:hi, None, None] * sin_s[None, :, None]) * cphi[None, None, :]
        b = mu[lo:hi, None, None] * mu_s[None, :, None]
        for k, sign in enumerate((1.0, -1.0)):  # down-going, up-going outputs
            p = hg_phase(np.clip(a + sign * b, -1.0, 1.0), np.asarray(gg))  # (nb, n_s, n_phi + 1)
            fm = (p @ cos_tab) * w_s[None, :, None]  # (nb, n_s, M)
            fm = fm.reshape(hi - lo, m, quad.n_sub, orders).sum(axis=2)
            out[k, :, :, lo:hi] = np.transpose(fm, (2, 1, 0))
    # the scattered flux is exactly 1: what the quadrature missed of the forward peak goes to
    # the forward direction (the diagonal of P_dd), an excess scales the column down
    total = out[0, 0].sum(axis=0) + out[1, 0].sum(axis=0)
    deficit = np.maximum(1.0 - total, 0.0)
    out /= (total / (1.0 - deficit))[None, None, None, :]
    idx = np.arange(m)
    out[0, :, idx, idx] += deficit[:, None]
    return out[0][:, None], out[1][:, None], mu


def _thin_slab(A: np.ndarray, B: np.ndarray, d: float) -> tuple[np.ndarray, ...]:
    """The blocks (E11, E12, E21, E22) of exp(G d), G = [[A, B], [-B, -A]], by its Taylor
    polynomial of degree 4 (any polynomial of the generator keeps its conserved net flux
    exactly), for ||G d|| <= 2 THIN.

    In the variables u = x+ + x-, v = x+ - x- the generator is [[0, A - B], [A + B, 0]], whose
    square is block-diagonal: with E1 = (A - B)(A + B) d^2 and E2 = (A + B)(A - B) d^2 the
    polynomial is [[p(E1), q(E1) (A - B) d], [q(E2) (A + B) d, p(E2)]], p(E) = I + E/2 +
    E^2/24, q(E) = I + E/6 (a quarter of the products of the full 2m x 2m series)."""
    eye = np.eye(A.shape[-1])
    amb, apb = (A - B) * d, (A + B) * d
    e1, e2 = amb @ apb, apb @ amb
    p1, p2 = eye + e1 / 2.0 + e1 @ e1 / 24.0, eye + e2 / 2.0 + e2 @ e2 / 24.0
    q1, q2 = (eye + e1 / 6.0) @ amb, (eye + e2 / 6.0) @ apb
    # back to x+ = (u + v) / 2, x- = (u - v) / 2
    return ((p1 + q1 + q2 + p2) / 2.0, (p1 - q1 + q2 - p2) / 2.0,
            (p1 + q1 - q2 - p2) / 2.0, (p1 - q1 - q2 + p2) / 2.0)


def _slab(P_dd: np.ndarray, P_du: np.ndarray, mu: np.ndarray, ss: np.ndarray, st: np.ndarray,
          depth: float) -> tuple[np.ndarray, np.ndarray]:
    """(R, T), (M', C', m, m), of a slab of ``depth`` with phase matrices (M', 1, m, m) and
    coefficients (C',): the generator of the discrete ordinates (down fluxes x+, up fluxes x-,
    S = diag(1 / mu))::

        d/dz [x+; x-] = [[A, B], [-B, -A]] [x+; x-],  A = (-sigma_t + sigma_s P_dd) S,
                                                       B = sigma_s P_du S

    exponentiated over a thin slab (:func:`_thin_slab`), converted to reflection and
    transmission, and doubled."""
    m = mu.size
    k = max(0, int(np.ceil(np.log2(max(float(st.max()) * depth / (THIN * mu.min()), 1.0)))))
    S = (1.0 / mu)[None, None, None, :]
    sig_s = ss[None, :, None, None]
    A = (-st[None, :, None, None] * np.eye(m) + sig_s * P_dd) * S
    B = sig_s * P_du * S
    E11, E12, E21, E22 = _thin_slab(A, B, depth / 2.0**k)
    R = -np.linalg.solve(E22, E21)
    T = E11 + E12 @ R
    for _ in range(k):  # doubling: two identical slabs
        X = np.linalg.solve(np.swapaxes(np.eye(m) - R @ R, -1, -2), np.swapaxes(T, -1, -2))
        TX = np.swapaxes(X, -1, -2)  # T (I - R R)^-1
        R = R + TX @ R @ T
        T = TX @ T
    return R, T


def _medium(comp: Component, g: Grid, orders: int, quad: Quadrature) -> Block:
    n = comp.n_above
    m = g.count(n)
    ss = np.asarray(comp.sigma_s, dtype=float)
    st = ss + np.asarray(comp.sigma_a, dtype=float)
    n_ch = ss.size
    _, t_delta, _, _ = delta_scalars(comp, g.s[:m], n_ch)
    R = np.zeros((orders, n_ch, m, m))
    T = _diag(t_delta, m, m, orders)
    zero = np.zeros((n_ch, m))
    if not np.any(ss > 0):  # no scattering: all delta
        return Block(m, m, R, T, R, T, zero, t_delta, zero, t_delta)
    P_dd, P_du, mu = _phase(g, n, comp.g, orders, quad)
    # orders whose phase matrices vanish scatter nothing (isotropic: order 0 only)
    size = np.abs(P_dd).max(axis=(1, 2, 3)) + np.abs(P_du).max(axis=(1, 2, 3))
    active = np.flatnonzero(size > ORDER_FLOOR * size[0])
    # channels with equal coefficients are solved once
    pairs, inverse = np.unique(np.stack([ss, st], axis=1), axis=0, return_inverse=True)
    Rs, Ts = _slab(P_dd[active], P_du[active], np.maximum(mu, 1e-300), pairs[:, 0], pairs[:, 1],
                   float(comp.thickness))
    R[active] = Rs[:, inverse.ravel()]
    T[active] = Ts[:, inverse.ravel()]
    return Block(m, m, R, T, R, T, zero, t_delta, zero, t_delta)


def block(comp: Component, g: Grid, n_ch: int, orders: int, quad: Quadrature) -> Block:
    """The matrices of a non-null component on the grid ``g``."""
    if comp.kind == "medium":
        return _medium(comp, g, orders, quad)
    if comp.kind == "diffuse":
        return _diffuse(comp, g, orders)
    if comp.alpha < SMOOTH_ALPHA:
        return _smooth_block(comp, g, n_ch, orders)
    if comp.kind == "conductor":
        return _rough_conductor(comp, g, orders, quad)
    return _rough_dielectric(comp, g, orders, quad)
