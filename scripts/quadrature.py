"""Deterministic quadratures of single-scattering GGX reflection (table generator and reference).

A build tool, not part of the shipped package: ``scripts/make_tables.py`` computes the packaged
tables of :mod:`tm_core.kernels.tables` with it, and the tests check those tables against it
(imported as ``scripts.quadrature``, with the repository root on ``sys.path``).

Two independent code paths compute the same integrals over outgoing directions wo of a GGX
reflection lobe about ``wi = (sqrt(1 - mu^2), 0, mu)`` (uncorrelated Smith; docs/kernels.md#tables):

* ``E_ss`` (GD): integral of D G1(wi) G1(wo) / (4 mu) over wo.z > 0 (F = 1);
* FGD: the same with the exact Fresnel factor F(wo.h; eta, kappa);
* upper fraction: integral of G1(wi) D / (4 mu) over wo.z > 0 (the mass of ``sample_vndf``
  reflections that stays in the upper hemisphere);
* TIR numerator: the E_ss integral restricted to 0 < wo.z < mu_c (mu_c = sqrt(1 - eta^2)).

**Generator** (:func:`hspace_nodes`; used by ``scripts/make_tables.py``). Integrates over microfacet
normals h in spherical coordinates (theta_h, phi_h). The GGX ``D cos(theta_h)`` measure becomes
uniform in phi and equal to ``sin(2 t) dt`` in the *stretched* polar angle
``t = atan(tan(theta_h) / alpha)``, so the peak of D is resolved for every alpha. With
``wo = reflect(wi, h)`` and dwo = 4 (wi.h) dh the integrand is
``G1(wi) (wi.h) / (mu cos(theta_h)) * q(h)``. Everything that would make the integrand non-smooth
is computed in closed form: for fixed phi_h,

* ``wi.h = R cos(theta_h - delta)`` and ``wo.z = R cos(2 theta_h - delta)`` with
  ``R = hypot(sin(theta_i) cos(phi_h), mu)`` and ``delta = atan2(sin(theta_i) cos(phi_h), mu)``,
  so the upper hemisphere wo.z > 0 is exactly ``theta_h < (delta + pi/2) / 2`` (which also implies
  wi.h > 0);
* the crossings of ``wi.h = c_crit`` (the Fresnel critical angle for eta < 1) and of
  ``wo.z = mu_c`` (the TIR bound) are ``theta_h = delta +- acos(c_crit / R)`` and
  ``theta_h = (delta +- acos(mu_c / R)) / 2``.

The theta_h range is split at these breakpoints and each piece gets its own Gauss-Legendre rule
in t; phi_h in [0, pi] (the lobe is symmetric in y) gets a composite Gauss-Legendre rule in
sigma, phi_h = pi/2 + eps sinh(sigma) with eps = mu / sin(theta_i), which resolves the swing of the
visibility limit near phi_h = pi/2 at grazing incidence. Every piece is then smooth, so the rule
converges fast and deterministically.

**Reference** (:func:`reference_integrals`; used only by the tests). A brute-force product rule
over *outgoing directions*: spherical coordinates (psi, chi) about the mirror direction
flip(wi), with tan(psi / 2) = alpha tan(v) to resolve the peak, composite Gauss-Legendre in v and
chi (the horizon, the TIR bound and the Fresnel critical cone are exact limits of psi for each
chi), the integrand evaluated with ``tm_core.kernels.ggx.ndf``. It shares no parametrisation with
the generator, so it can catch generator bugs; it is slower and, because the Fresnel critical
angle and the TIR bound are not breakpoints, less accurate there (about 1e-4).
"""

from __future__ import annotations

import numpy as np

from tm_core.kernels.fresnel import fresnel_conductor, fresnel_dielectric
from tm_core.kernels.ggx import ALPHA_MIN, ndf, smith_g1
from tm_core.testing import gauss_legendre

__all__ = [
    "MU_FLOOR",
    "endpoint_rule",
    "hspace_nodes",
    "reference_integrals",
]

#: Generator and reference evaluate mu = 0 at this cosine: the mu -> 0 limit of every quantity is
#: finite, and at 1e-6 it is reached to better than 1e-5 for alpha >= 1e-4 (G1(wi)/mu is finite).
MU_FLOOR = 1e-6


def endpoint_rule(n: int):
    """n-node rule on [0, 1] that is exact-ish for square-root endpoint behaviour at both ends.

    Gauss-Legendre in y with x = sin^2(pi y / 2): sqrt(x) and sqrt(1 - x) become smooth in y, so
    pieces that start or end at a Fresnel critical angle (F ~ sqrt) or at the onset of a
    breakpoint converge spectrally.
    """
    y, wy = gauss_legendre(n)
    return np.sin(0.5 * np.pi * y) ** 2, wy * 0.5 * np.pi * np.sin(np.pi * y)


def _stretch(theta: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Stretched polar angle t = atan(tan(theta) / alpha), valid up to theta = pi/2."""
    return np.arctan2(np.sin(theta), alpha * np.cos(theta))


def hspace_nodes(mu, alpha, *, c_crit=None, mu_c=None, n_phi=8, phi_panels=8, n_t=12,
                 horizon_layers=(2.0,)):
    """Quadrature nodes over microfacet normals whose reflection stays above the horizon.

    Parameters
    ----------
    mu : (M,) incident cosines in [0, 1] (floored at ``MU_FLOOR``)
    alpha : float or (M,) GGX roughness (floored at ``ALPHA_MIN``)
    c_crit : float, optional
        Add breakpoints where wi.h = c_crit (Fresnel critical angle).
    mu_c : float, optional
        Add breakpoints where wo.z = mu_c (TIR bound).
    n_phi, phi_panels : composite Gauss-Legendre rule in phi_h on [0, pi] (sinh-graded at pi/2)
    n_t : Gauss-Legendre nodes per theta piece
    horizon_layers : tuple of float
        Also split where wo.z = k alpha for each k (the Smith drop of G1(wo) near the horizon).

    Returns
    -------
    dict with arrays of shape (M, Q): ``c`` = wi.h, ``woz`` = wo.z, ``g1o`` = G1(wo) and ``w``, the
    weights of the measure G1(wi) D(h) / (4 mu) dwo restricted to wo.z > 0 (their sum is the upper
    fraction).
    """
    mu = np.maximum(np.asarray(mu, dtype=float), MU_FLOOR)[:, None]
    alpha = np.maximum(np.broadcast_to(np.asarray(alpha, dtype=float), mu.shape[:1]), ALPHA_MIN)
    alpha = alpha[:, None]
    sin_i = np.sqrt(1.0 - mu * mu)
    # phi_h = pi/2 + eps sinh(sigma), sigma uniform: near grazing the visibility limit theta_max
    # swings from pi/2 to 0 within |phi_h - pi/2| ~ eps = mu / sin(theta_i); cap eps at 10 (the map
    # is then linear to 0.4 %).
    with np.errstate(divide="ignore"):
        eps = np.minimum(np.divide(mu, sin_i), 10.0)
    sig_max = np.arcsinh(0.5 * np.pi / eps)  # (M, 1)
    # Panel edges in sigma: uniform, plus the azimuths where a theta breakpoint appears
    # (R = level, i.e. |cos(phi_h)| = sqrt(level^2 - mu^2) / sin(theta_i)): there the integrand over
    # phi_h has a kink (a square-root onset), so the rule must not straddle it.
    edges = [np.broadcast_to(np.linspace(-1.0, 1.0, phi_panels + 1), (mu.shape[0], phi_panels + 1))
             * sig_max]
    for level in {c_crit, mu_c} - {None}:  # (the two coincide for a dielectric's TIR table)
        with np.errstate(divide="ignore", invalid="ignore"):
            cp = np.sqrt(np.maximum(level * level - mu * mu, 0.0)) / sin_i
        ok = (mu < level) & (cp < 1.0)
        sg = np.arcsinh((np.arccos(np.where(ok, cp, 0.0)) - 0.5 * np.pi) / eps)  # phi < pi/2 side
        sg = np.where(ok, sg, -sig_max)  # absent: a zero-width panel at the end
        edges += [sg, -sg]
    edges = np.sort(np.concatenate(edges, axis=-1), axis=-1)  # (M, E)
    x, w_x = gauss_legendre(n_phi)
    s0, ds = edges[:, :-1, None], np.diff(edges, axis=-1)[..., None]
    sigma = (s0 + ds * x).reshape(mu.shape[0], -1)
    phi = 0.5 * np.pi + eps * np.sinh(sigma)  # (M, P)
    w_phi = (ds * w_x).reshape(mu.shape[0], -1) * eps * np.cosh(sigma)
    cphi = np.cos(phi)
    # (M, P) geometry of each phi_h half-plane
    r = np.hypot(sin_i * cphi, mu)
    delta = np.arctan2(sin_i * cphi, mu)
    theta_max = 0.5 * (delta + 0.5 * np.pi)
    breaks = [np.zeros_like(r), theta_max]
    with np.errstate(invalid="ignore"):
        if c_crit is not None:
            a = np.arccos(np.clip(c_crit / r, -1.0, 1.0))
            ok = c_crit < r
            breaks += [np.where(ok, delta - a, 0.0), np.where(ok, delta + a, 0.0)]
        # wo.z = z crossings: the TIR bound and the Smith layer above the horizon (G1(wo) drops to
        # 0 within wo.z ~ alpha, which the stretched angle compresses near theta_max).
        levels = [] if mu_c is None else [np.full_like(r, mu_c)]
        levels += [np.broadcast_to(k * alpha, r.shape) for k in horizon_layers]
        for z in levels:
            a = np.arccos(np.clip(z / r, -1.0, 1.0))
            ok = z < r
            breaks += [np.where(ok, 0.5 * (delta - a), 0.0), np.where(ok, 0.5 * (delta + a), 0.0)]
    edges = np.sort(np.clip(np.stack(breaks, axis=-1), 0.0, theta_max[..., None]), axis=-1)
    t_edges = _stretch(edges, alpha[..., None])  # (M, P, K)
    x, w_t = endpoint_rule(n_t)
    t0, dt = t_edges[..., :-1, None], np.diff(t_edges, axis=-1)[..., None]  # (M, P, K-1, 1)
    t = t0 + dt * x
    wt = dt * w_t
    theta = np.arctan2(alpha[..., None, None] * np.sin(t), np.cos(t))
    st, ct = np.sin(theta), np.cos(theta)
    cp = cphi[..., None, None]
    mu4 = mu[..., None, None]
    c = sin_i[..., None, None] * st * cp + mu4 * ct
    woz = 2.0 * c * ct - mu4
    g1i = smith_g1(mu, alpha)[..., None, None]
    # D cos dh = sin(2t) dt dphi / (2 pi); two symmetric phi half-ranges -> dphi / pi.
    w = (w_phi[..., None, None] / np.pi) * wt * np.sin(2.0 * t) * g1i * c / (mu4 * ct)
    g1o = smith_g1(woz, alpha[..., None, None])
    m = mu.shape[0]
    return {"c": c.reshape(m, -1), "woz": woz.reshape(m, -1), "g1o": g1o.reshape(m, -1),
            "w": w.reshape(m, -1)}


def reference_integrals(mu, alpha, eta=1.0, kappa=0.0, mu_c=0.0, *, n_v=16, v_panels=40,
                        n_chi=16, chi_panels=24):
    """Brute-force product rule over outgoing directions (test reference, independent path).

    wo = cos(psi) m + sin(psi) (cos(chi) e1 + sin(chi) e2) about the mirror direction m = flip(wi);
    tan(psi / 2) = alpha tan(v) resolves the peak; for each chi the horizon sits at
    psi_max = pi/2 + atan2(sin(theta_i) cos(chi), mu), the exact upper limit of v; the TIR bound
    wo.z = mu_c and (dielectric, eta < 1) the Fresnel critical cone wi.h = sqrt(1 - eta^2) split
    the psi range into up to five pieces. Composite Gauss-Legendre in v (v_panels / 5 panels per
    piece) and chi; D from ``tm_core.kernels.ggx.ndf``. The kinks of the integrand where a
    breakpoint appears (as a function of chi) are not resolved, so convergence is algebraic
    (~1e-4).

    Parameters
    ----------
    mu, alpha, eta, kappa, mu_c : float
        Incident cosine, GGX roughness, Fresnel constants (kappa = 0: dielectric) and the TIR bound.

    Returns
    -------
    dict of floats: ``gd`` (E_ss), ``fgd``, ``upper`` (upper fraction), ``tir`` (fraction of E_ss
    with wo.z < mu_c).
    """
    mu = max(float(mu), MU_FLOOR)
    alpha = max(float(alpha), ALPHA_MIN)
    s = np.sqrt(1.0 - mu * mu)
    wi = np.array([s, 0.0, mu])
    m = np.array([-s, 0.0, mu])
    e1 = np.array([mu, 0.0, s])
    e2 = np.array([0.0, 1.0, 0.0])
    x, wx = gauss_legendre(n_v, max(v_panels // 5, 1), 0.0, 1.0)
    chi, wchi = gauss_legendre(n_chi, chi_panels, 0.0, np.pi)
    # wo.z = R cos(psi - beta): horizon at beta + pi/2, TIR bound at beta +- acos(mu_c / R).
    # wi.wo = 2 (wi.h)^2 - 1 = Q cos(psi - gamma): the Fresnel critical angle of a dielectric
    # with eta < 1 (wi.h = sqrt(1 - eta^2)) is a cone about wi, at gamma +- acos((2 c^2 - 1) / Q).
    cchi = np.cos(chi)
    r = np.hypot(mu, s * cchi)
    beta = np.arctan2(s * cchi, mu)  # (n_chi,)
    psi_max = 0.5 * np.pi + beta
    edges = [np.zeros_like(r), psi_max]

    def crossings(level, amp, centre):
        a = np.arccos(np.clip(level / amp, -1.0, 1.0))
        ok = np.abs(level) < amp
        return [np.where(ok, centre - a, 0.0), np.where(ok, centre + a, 0.0)]

    edges += crossings(mu_c, r, beta)
    if kappa == 0 and eta < 1:
        c2 = 1.0 - eta * eta
        q = np.hypot(mu * mu - s * s, 2.0 * s * mu * cchi)
        edges += crossings(2.0 * c2 - 1.0, q, np.arctan2(2.0 * s * mu * cchi, mu * mu - s * s))
    else:
        edges += [np.zeros_like(r), np.zeros_like(r)]
    psi_e = np.sort(np.clip(np.stack(edges), 0.0, psi_max), axis=0)
    v_e = np.arctan(np.tan(0.5 * psi_e) / alpha)  # (6, n_chi): five pieces
    n_p = v_e.shape[0] - 1
    v = v_e[:-1, None, :] + np.diff(v_e, axis=0)[:, None, :] * x[None, :, None]
    v = v.reshape(-1, chi.size)
    dv = np.repeat(np.diff(v_e, axis=0), x.size, axis=0)  # (5 n_v, n_chi)
    wx = np.tile(wx, n_p)
    tv = np.tan(v)
    psi = 2.0 * np.arctan(alpha * tv)
    dpsi = 2.0 * alpha / (np.cos(v) ** 2 * (1.0 + (alpha * tv) ** 2)) * dv
    sp, cpsi = np.sin(psi)[..., None], np.cos(psi)[..., None]
    wo = cpsi * m + sp * (np.cos(chi)[None, :, None] * e1 + np.sin(chi)[None, :, None] * e2)
    weight = 2.0 * wx[:, None] * dpsi * wchi[None, :] * np.sin(psi)  # x2: chi in [0, pi] only
    hv = wi + wo
    hn = np.linalg.norm(hv, axis=-1, keepdims=True)
    h = np.divide(hv, hn, out=np.zeros_like(hv), where=hn > 0)
    cos_h = h[..., 2]
    cos_o = wo[..., 2]
    c = np.clip(h @ wi, 0.0, 1.0)
    d = ndf(cos_h, alpha)
    base = weight * d * smith_g1(mu, alpha) / (4.0 * mu)
    g1o = smith_g1(cos_o, alpha)
    f = fresnel_dielectric(c, eta) if kappa == 0 else fresnel_conductor(c, eta, kappa)
    gd = float(np.sum(base * g1o))
    return {
        "gd": gd,
        "fgd": float(np.sum(base * g1o * f)),
        "upper": float(np.sum(base)),
        "tir": float(np.sum(base * g1o * (cos_o < mu_c))) / gd if gd > 0 else 0.0,
    }
