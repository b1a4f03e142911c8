"""``model="tmx"``: a transfer-matrix layered model that fixes the measured deficiencies of TM6.

Same formalism and interface as :mod:`tm_core.models.tm6` (constant cost per direction, noise-free,
linear flux transport through per-component matrices, lobes from the differences of cumulative
reflectances of partial stacks, GGX lobe mixtures for :mod:`tm_core.bsdf`, TM6's ``Lobes``
layout), in two parts (``docs/tmx.md``):

* the components' lobe **energies** come from the N-flux discrete-ordinate solution of
  :mod:`tm_core.models.ordinates` (one flux per bin of the Snell invariant instead of six), which agrees
  with the Monte Carlo reference to its noise;
* the **split** of a component's energy among its primary / forward / backward lobes and the
  lobes' roughnesses come from a four-flux-class extension of TM6, evaluated at fixed angles
  (``SHAPE_THETA_DEG``) and interpolated. Its classes: ``P`` primary (never scattered by a
  medium; TM6's factors), ``F``, ``B`` the scattered forward / backward families, ``T`` trapped
  (light reflected back down by a coat from below, re-escaping at its own rate); its changes
  against TM6: the ground truth's single-scattering microfacet transmission
  (``microfacet="ss"``, default; ``"conserving"`` keeps TM6's 1 - FGD), TIR memory (class T),
  diffuse transport of scattered light (E6), the normal-relative HG split (pitfall 14) and
  delta-Eddington beams and forward peak, the substack's returned asymmetry for the TIR of light
  coming back. ``energies="classes"`` gives this model with its own energies (for comparison).

Both are composed with the adding (star-product) form of the transfer-matrix relation, which
solves the same linear system as a product of transfer matrices without forming the
exponentially growing ``1/T`` entries.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from tm_core.models import belcour, ordinates, tm6, transfer
from tm_core.kernels.fresnel import fresnel_dielectric
from tm_core.kernels.hg import sample_hg
from tm_core.lobes import Lobes
from tm_core.stack import Component, Stack

__all__ = ["MICROFACET", "diffuse_interface", "normal_backscatter", "ss_dielectric", "stack_to_lobes"]

#: Microfacet conventions for rough dielectric transmission.
MICROFACET = ("ss", "conserving")
NC = 4  # flux classes


@dataclass(frozen=True)
class Features:
    """Switches of tmx's individual changes against TM6, for ablation studies
    (``scripts/accuracy_study.py --ablate``); all on in the model (the defaults).

    ss : the default microfacet convention is "ss" (off: "conserving").
    trap : the trapped class T (off: internal reflections stay in their class, as TM6).
    split : the normal-relative HG split :func:`normal_backscatter` (off: TM6's B(g)).
    beams : delta-Eddington-weighted collimated sub-beams in media (off: the collimated beams keep
        the mean direction's path).
    returned : the substack's returned asymmetry for the TIR of light coming back (off: TM6's
        A_jR).
    delta : delta-Eddington scaling of the HG forward peak (f = g^2 stays in the beam).
    first_return : the specular share of trapped light from the exact single-scattering first
        return of the light a coat transmitted (microfacet "ss" only).
    variance : the asymmetries in one unit system, g = exp(-variance) with Belcour 2018's lobe
        variances (off: TM6's fits G(alpha), alpha(g), h and the physical HG g).
    """

    ss: bool = True
    trap: bool = True
    split: bool = True
    beams: bool = True
    returned: bool = True
    delta: bool = True
    first_return: bool = True
    variance: bool = True


P, F, B, T = range(NC)
#: Directions per block (as tm6.CHUNK).
CHUNK = 4096

# --------------------------------------------------------------------------------------------
# Deterministic quadratures (cached per parameter set; direction-independent work)
# --------------------------------------------------------------------------------------------
_MU_NODES = 65
_GL_X, _GL_W = np.polynomial.legendre.leggauss(24)
_HEMI_MU = 0.5 * (_GL_X + 1.0)  # Gauss-Legendre nodes on (0, 1)
_HEMI_W = 0.5 * _GL_W


def _hemi(values: np.ndarray) -> np.ndarray:
    """2 int_0^1 f(mu) mu dmu from values at ``_HEMI_MU`` (last axis)."""
    return 2.0 * np.sum(values * (_HEMI_W * _HEMI_MU), axis=-1)


@lru_cache(maxsize=256)
def _ss_nodes(alpha: float, eta: float) -> tuple[np.ndarray, np.ndarray]:
    """Single-scattering (R, T) albedos of a rough dielectric on ``mu_grid`` nodes, light arriving
    from the side of index 1 into relative index ``eta`` (Walter 2007, VNDF expectation of
    F G1(reflected) and (1 - F) G1(refracted), as ``tm_core.mc.kernels.dielectric_sample``)."""
    _, w_r, _, w_t = _vndf_nodes(alpha, eta)
    return np.sum(w_r, axis=1), np.sum(w_t, axis=1)


@lru_cache(maxsize=256)
def _vndf_nodes(alpha: float, eta: float):
    """``ordinates.vndf_scatter`` on the ``mu_grid`` nodes (32 x 32 uniforms), shared by the
    single-scattering albedos and the first-return statistics."""
    return ordinates.vndf_scatter(_mu_grid(), alpha, eta, n_u=32)


@lru_cache(maxsize=256)
def _return_nodes(alpha: float, eta: float) -> tuple[np.ndarray, np.ndarray]:
    """First return of light transmitted down by a rough coat and sent back up along the mirror
    of each refracted direction (a smooth base): per incident cosine node, the expectations over
    the single-scattering transmitted distribution of R_ss from below and of R_ss in the escape
    cone."""
    _, _, yt_z, w = _vndf_nodes(alpha, eta)
    r_b, _ = ss_dielectric(yt_z, alpha, 1.0 / eta)
    cone = yt_z > np.sqrt(max(1.0 - 1.0 / (eta * eta), 0.0))
    den = np.maximum(w.sum(axis=1), 1e-300)
    return (w * r_b).sum(1) / den, (w * r_b * cone).sum(1) / den


@lru_cache(maxsize=1)
def _mu_grid() -> np.ndarray:
    return np.linspace(0.0, 1.0, _MU_NODES) ** 1.5  # denser near grazing


def ss_dielectric(mu: np.ndarray, alpha: float, eta: float) -> tuple[np.ndarray, np.ndarray]:
    """Single-scattering reflection and transmission albedos (R_ss, T_ss) of a GGX dielectric.

    Parameters
    ----------
    mu : (...) incident cosine on the side of index 1, in [0, 1]
    alpha : float GGX roughness; below 1e-3 the smooth Fresnel values (``tm_core.mc`` treats such
        interfaces as delta events)
    eta : float relative index of the far side (n_far / n_near)

    Returns
    -------
    R_ss, T_ss : (...) ndarrays; R_ss + T_ss <= 1, the rest is the single-scattering loss.
    """
    mu = np.clip(np.asarray(mu, dtype=float), 0.0, 1.0)
    if alpha < 1e-3:
        f = fresnel_dielectric(mu, eta)
        return f, 1.0 - f
    r, t = _ss_nodes(float(alpha), float(eta))
    grid = _mu_grid()
    return np.interp(mu, grid, r), np.interp(mu, grid, t)


@lru_cache(maxsize=256)
def diffuse_interface(alpha: float, eta: float, microfacet: str) -> dict[str, float]:
    """Direction-independent averages of a dielectric interface (relative index ``eta`` below).

    Returns a dict: ``r_d``, ``t_d`` (cosine-weighted diffuse light from above), ``r_di``,
    ``t_di`` (diffuse from below), ``r_trap``, ``t_trap`` (cosine-weighted light from below
    restricted to beyond the critical angle, eta > 1). ``conserving``: t = 1 - r with r from
    FGD, the internal diffuse escape by reciprocity (1 - r_d) / eta^2, trapped light reflected
    totally.
    """
    mu = _HEMI_MU
    r_a, t_a = ss_dielectric(mu, alpha, eta)  # R_ss is FGD's integrand (spec 2.2), computed here
    if microfacet == "conserving":
        r_d = float(_hemi(r_a))
        t_di = min(1.0, (1.0 - r_d) / (eta * eta))
        return {"r_d": r_d, "t_d": 1.0 - r_d, "r_di": 1.0 - t_di, "t_di": t_di,
                "r_trap": 1.0, "t_trap": 0.0}
    r_b, t_b = ss_dielectric(mu, alpha, 1.0 / eta)
    out = {"r_d": float(_hemi(r_a)), "t_d": float(_hemi(t_a)), "r_di": float(_hemi(r_b)),
           "t_di": float(_hemi(t_b)), "r_trap": 1.0, "t_trap": 0.0}
    if eta > 1.0:
        mu_c = np.sqrt(1.0 - 1.0 / (eta * eta))
        x = mu_c * _HEMI_MU
        r_c, t_c = ss_dielectric(x, alpha, 1.0 / eta)
        w = _HEMI_W * x
        out["r_trap"] = float(np.sum(r_c * w) / np.sum(w))
        out["t_trap"] = float(np.sum(t_c * w) / np.sum(w))
    return out


@lru_cache(maxsize=64)
def _backscatter_table(g: float) -> tuple[np.ndarray, float]:
    """u(mu) on ``_mu_grid`` and its mu-average (see :func:`normal_backscatter`)."""
    n_xi = 512
    xi = (np.arange(n_xi) + 0.5) / n_xi
    c = sample_hg(np.asarray(g), xi)  # HG-distributed cosines to the beam, (X,)
    mu = _mu_grid()[:, None]
    s = np.sqrt(np.maximum(1.0 - mu * mu, 0.0)) * np.sqrt(np.maximum(1.0 - c * c, 0.0))
    ratio = np.divide(mu * c, s, out=np.where(mu * c > 0, 2.0, -2.0) * np.ones_like(s), where=s > 0)
    frac = np.arccos(np.clip(ratio, -1.0, 1.0)) / np.pi  # azimuth fraction going upward
    u = frac.mean(axis=1)
    grid = _mu_grid()
    u_d = float(np.trapezoid(u, grid))
    return u, u_d


def normal_backscatter(mu: np.ndarray, g: float) -> tuple[np.ndarray, float]:
    """HG mass scattered into the opposite vertical hemisphere (pitfall 14, derivation).

    For a beam travelling with |cos| = ``mu`` to the slab normal, the fraction of HG(g)-scattered
    light whose vertical direction is reversed: 1/2 at grazing, B_exact(g) at normal incidence.

    Returns
    -------
    u : (...) ndarray, the fraction for each ``mu``
    u_d : float, its average over mu in (0, 1) (isotropic radiance: the diffuse-light value)
    """
    tab, u_d = _backscatter_table(float(g))
    return np.interp(np.asarray(mu, dtype=float), _mu_grid(), tab), u_d


# --------------------------------------------------------------------------------------------
# Lobe asymmetries in variance units (docs/tmx.md, "Asymmetries as variances")
# --------------------------------------------------------------------------------------------
def g_of_alpha(alpha: np.ndarray) -> np.ndarray:
    """Asymmetry exp(-variance) of a GGX lobe of roughness ``alpha`` (Belcour's variance
    alpha^1.1 / (1 - alpha^1.1)); replaces TM6's fit G(alpha)."""
    return np.exp(-belcour.roughness_to_variance(np.clip(np.asarray(alpha, dtype=float), 0.0, 1.0)))


def alpha_of_g(g: np.ndarray) -> np.ndarray:
    """Inverse of :func:`g_of_alpha`, clamped to [1e-4, 1]; replaces TM6's alpha(g) (whose floor
    at g = 0.2 sends every broader lobe to alpha = 1)."""
    g = np.clip(np.asarray(g, dtype=float), 1e-300, 1.0)
    return np.clip(belcour.variance_to_roughness(-np.log(g)), 1e-4, 1.0)


def refract_g(g: np.ndarray, ratio: np.ndarray) -> np.ndarray:
    """Asymmetry after a smooth refraction with ``ratio`` = n_i / n_j: the variance scales by the
    ratio (the Jacobian of Snell's map at the normal), g -> g^ratio; replaces TM6's fit h."""
    return np.clip(np.asarray(g, dtype=float), 0.0, 1.0) ** np.asarray(ratio, dtype=float)


def hg_g(g: float) -> float:
    """exp(-variance) of an HG lobe of asymmetry |g| (Belcour's HG variance), with g's sign."""
    a = abs(float(g))
    return 0.0 if a <= 0.0 else float(np.sign(g) * np.exp(-belcour.hg_variance(a)))


VARIANCE_MAPS = tm6.AsymmetryMaps(g_of_alpha=g_of_alpha, alpha_of_g=alpha_of_g, refract=refract_g)


def _maps(features: Features) -> tm6.AsymmetryMaps:
    return VARIANCE_MAPS if features.variance else tm6.TM6_MAPS


# --------------------------------------------------------------------------------------------
# 4x4 class-matrix algebra on (4, 4, ...) arrays (batch last)
# --------------------------------------------------------------------------------------------
# No class feeds the primary: every class matrix has a zero P row except [P, P], so products
# are done block-wise (a scalar P part and a 3x3 part), 39 instead of 64 multiply-adds.
def _mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros(np.broadcast_shapes(a.shape, b.shape))
    out[P, P] = a[P, P] * b[P, P]
    out[1:, 1:] = np.einsum("ij...,jk...->ik...", a[1:, 1:], b[1:, 1:])
    out[1:, P] = a[1:, P] * b[P, P] + np.einsum("ij...,j...->i...", a[1:, 1:], b[1:, P])
    return out


def _mv(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    out = np.empty(np.broadcast_shapes(a.shape[1:], v.shape))
    out[P] = a[P, P] * v[P]
    out[1:] = a[1:, P] * v[P] + np.einsum("ij...,j...->i...", a[1:, 1:], v[1:])
    return out


def _inv_i_minus(m: np.ndarray) -> np.ndarray:
    """(I - m)^-1 for class matrices (4, 4, ...): no class feeds the primary (row P is zero but
    for [P, P]), so the P block inverts as a scalar and the rest as a 3x3 (:func:`_gj`)."""
    out = np.zeros_like(m)
    ipp = 1.0 / np.where(np.abs(1.0 - m[P, P]) > 1e-300, 1.0 - m[P, P], 1e-300)
    out[P, P] = ipp
    io = _gj(m[1:, 1:])
    out[1:, 1:] = io
    out[1:, P] = np.einsum("ij...,j...->i...", io, m[1:, P]) * ipp
    return out


def _gj(m: np.ndarray) -> np.ndarray:
    """(I - m)^-1 of a (3, 3, ...) block by the adjugate. ``I - m`` is column diagonally dominant
    (energy matrices: non-negative, column sums < 1; g-weighted ones are bounded by them), so the
    determinant is bounded away from 0 except for light trapped forever in a lossless cavity,
    where it is floored at 1e-300."""
    a = -m
    a00, a01, a02 = 1.0 + a[0, 0], a[0, 1], a[0, 2]
    a10, a11, a12 = a[1, 0], 1.0 + a[1, 1], a[1, 2]
    a20, a21, a22 = a[2, 0], a[2, 1], 1.0 + a[2, 2]
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    det = a00 * c00 + a01 * c01 + a02 * c02
    inv_det = 1.0 / np.where(np.abs(det) > 1e-300, det, 1e-300)
    out = np.empty_like(m)
    out[0, 0] = c00 * inv_det
    out[1, 0] = c01 * inv_det
    out[2, 0] = c02 * inv_det
    out[0, 1] = (a02 * a21 - a01 * a22) * inv_det
    out[1, 1] = (a00 * a22 - a02 * a20) * inv_det
    out[2, 1] = (a01 * a20 - a00 * a21) * inv_det
    out[0, 2] = (a01 * a12 - a02 * a11) * inv_det
    out[1, 2] = (a02 * a10 - a00 * a12) * inv_det
    out[2, 2] = (a00 * a11 - a01 * a10) * inv_det
    return out


class _Comp:
    """Class matrices of one component: R (down->up, top), T (down->down), Rp (up->down, bottom),
    Tp (up->up); each (4, 4, 2, C, n) with axis 2 = (energy, g-weighted)."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        # sparse: {(out, in): (2, C or 1, n) array}; absent entries are exact zeros
        self.R: dict[tuple[int, int], np.ndarray] = {}
        self.T: dict[tuple[int, int], np.ndarray] = {}
        self.Rp: dict[tuple[int, int], np.ndarray] = {}
        self.Tp: dict[tuple[int, int], np.ndarray] = {}
        self.conductor = False


def _set(m: dict, out: int, inp: int, e: np.ndarray, g: np.ndarray | float) -> None:
    e, eg = np.broadcast_arrays(np.asarray(e, dtype=float), np.asarray(e, dtype=float) * g)
    st = np.stack([e, eg])
    m[(out, inp)] = st[:, None, :] if st.ndim == 2 else st  # (2, n): achromatic (interfaces)


def _ds(a: np.ndarray, b: dict) -> np.ndarray:
    """dense (4, 4, ...) times sparse."""
    out = np.zeros_like(a)
    for (j, k), v in b.items():
        out[:, k] += a[:, j] * v
    return out


def _sd(a: dict, b: np.ndarray) -> np.ndarray:
    """sparse times dense (4, 4, ...) or a vector (4, ...)."""
    out = np.zeros_like(b)
    for (i, j), v in a.items():
        out[i] += v * b[j]
    return out


# --------------------------------------------------------------------------------------------
# Media: collimated sub-beams with sources into a Kubelka-Munk pair
# --------------------------------------------------------------------------------------------
def _source(a, b, k, s_f, s_b, d, R_d, T_d):
    """Diffuse response of a slab (KM pair a, b per depth; slab R_d, T_d) to a collimated beam
    entering at the top with decay rate k (per depth) that feeds the down flux at s_f and the up
    flux at s_b. Returns (R_src up at top, T_src down at bottom, E = exp(-k d))."""

    def solve(kk):
        det = np.broadcast_to(kk * kk - (a * a - b * b), np.broadcast_shapes(kk.shape, a.shape))
        ok = det != 0  # det = 0 only without scattering (sigma_t = 0): no sources
        A = tm6._ratio(-(a + kk) * s_f - b * s_b, np.where(ok, det, 0.0))
        Bc = tm6._ratio(-(a - kk) * s_b - b * s_f, np.where(ok, det, 0.0))
        E = np.exp(-kk * d)
        return Bc - R_d * A - T_d * Bc * E, A * E - T_d * A - R_d * Bc * E

    gamma = np.sqrt(np.maximum(a * a - b * b, 0.0))
    near = np.abs(k - gamma) < 1e-4 * np.maximum(k, 1e-300)
    if np.any(near):
        r1, t1 = solve(np.where(near, k * (1 + 1e-4), k))
        r2, t2 = solve(np.where(near, k * (1 - 1e-4), k))
        r, t = 0.5 * (r1 + r2), 0.5 * (t1 + t2)
    else:
        r, t = solve(k)
    return r, t, np.exp(-k * d)


def _medium(comp: Component, mu: np.ndarray, keep: dict, n_ch: int, features: Features) -> _Comp:
    """Class matrices of a homogeneous HG slab (docs/tmx.md, sections M1-M4)."""
    n = mu.size
    out = _Comp((2, n_ch, n))
    d = comp.thickness
    ss, sa, g = comp.sigma_s[:, None], comp.sigma_a[:, None], comp.g  # (C, 1)
    if features.delta:
        # delta-Eddington: the forward peak f = g^2 of HG stays in the beam (Joseph et al. 1976)
        fpk = max(g, 0.0) ** 2
        ss, g = ss * (1.0 - fpk), (g - fpk) / (1.0 - fpk)
    st = ss + sa
    gw = hg_g(g) if features.variance else g  # the asymmetry of the g-weighted rows
    u_mu, u_d = normal_backscatter(mu, g)  # (n,), float: the split keeps the physical g
    if not features.split:
        from tm_core.kernels.hg import backscatter_fraction_fit

        u_d = float(backscatter_fraction_fit(g))
        u_mu = np.full(n, u_d)
    # Diffuse Kubelka-Munk pair (path factor 2), energy and g-weighted, stacked on axis 0.
    a = np.stack([2.0 * (sa + ss * u_d), 2.0 * (st - gw * ss * (1.0 - u_d))])  # (2, C, 1)
    b = np.stack([2.0 * ss * u_d, -2.0 * gw * ss * u_d])
    gam, uu, q, dn, gt = transfer.medium_slab(a, b, np.full((1, 1, 1), d))
    R_d0 = b * q / dn  # (2, C, 1): direction-independent
    T_d0 = np.exp(-gt) / dn
    R_d, T_d = np.broadcast_to(R_d0, (2, n_ch, n)), np.broadcast_to(T_d0, (2, n_ch, n))
    gs = np.array([1.0, gw])[:, None, None]
    gb = np.array([1.0, -gw])[:, None, None]

    def beam(inv_mu, u):
        """Collimated sub-beam with path factor inv_mu (m,) and back fraction u (m,)."""
        k = (st * inv_mu)[None]  # (1, C, m)
        sf = gs * (ss * inv_mu * (1.0 - u))[None]
        sb = gb * (ss * inv_mu * u)[None]
        return _source(a, b, k, sf, sb, d, R_d0, T_d0)

    inv_mu = 1.0 / mu
    col = beam(inv_mu, u_mu)  # retained (mean-direction) sub-beam, (2, C, n)
    dif = beam(np.full(1, 2.0), np.full(1, u_d))  # diffuse sub-beam: direction-independent
    w_dn, w_up, w_tdn, w_tup = keep["w_p_dn"], keep["w_p_up"], keep["w_t_dn"], keep["w_t_up"]

    def mix(w):
        return tuple(w * x + (1.0 - w) * y for x, y in zip(col, dif))

    (rp_d, tp_d, ep_d), (rp_u, tp_u, ep_u) = mix(w_dn), mix(w_up)
    (rt_d, tt_d, et_d), (rt_u, tt_u, et_u) = mix(w_tdn), mix(w_tup)
    for M, (r_, t_, e_, rt_, tt_, et_) in (
        ((out.R, out.T), (rp_d, tp_d, ep_d, rt_d, tt_d, et_d)),
        ((out.Rp, out.Tp), (rp_u, tp_u, ep_u, rt_u, tt_u, et_u)),
    ):
        Rm, Tm = M
        e_ = np.broadcast_to(e_, (2, n_ch, n))
        et_ = np.broadcast_to(et_, (2, n_ch, n))
        Rm[(B, P)] = r_
        Tm[(P, P)] = e_
        Tm[(F, P)] = t_
        Rm[(B, F)] = R_d
        Rm[(F, B)] = R_d
        Tm[(F, F)] = T_d
        Tm[(B, B)] = T_d
        Rm[(B, T)] = rt_
        Tm[(T, T)] = et_
        Tm[(F, T)] = tt_
    # scattered-only forward asymmetry of the retained down beam (E5): weight of the lobe-like
    # part of F light at the next components
    keep["g_fs"] = np.clip(np.mean(tm6._ratio(col[1][1], col[1][0]), axis=0), 0.0, 1.0)
    if features.delta and features.variance and comp.g > 0.0:
        _peak_to_forward(out, comp, mu, keep, n_ch)
    return out


def _peak_to_forward(out: _Comp, comp: Component, mu: np.ndarray, keep: dict, n_ch: int) -> None:
    """Move the delta-Eddington forward peak from P to F (for the lobe split only; the energies are
    the ordinates'): the primary class then carries the truly unscattered light (exp(-sigma_t d/mu)
    for the retained part of the beam, exp(-2 sigma_t d) for its diffuse part), and the peak joins
    the forward class with the asymmetry of the full HG lobe."""
    d, f_pk = comp.thickness, comp.g * comp.g
    ss = np.asarray(comp.sigma_s, dtype=float)[:, None]
    st = ss + np.asarray(comp.sigma_a, dtype=float)[:, None]
    g_pk = hg_g(comp.g)
    for Tm, w, down in ((out.T, keep["w_p_dn"], True), (out.Tp, keep["w_p_up"], False)):
        e0 = w * np.exp(-st * d / mu) + (1.0 - w) * np.exp(-2.0 * st * d)
        st_pk = st - f_pk * ss
        pk = w * np.exp(-st_pk * d / mu) + (1.0 - w) * np.exp(-2.0 * st_pk * d) - e0
        Tm[(P, P)] = np.stack([e0, e0])
        tf = np.array(np.broadcast_to(Tm[(F, P)], (2, n_ch, mu.size)))
        tf[0] += pk
        tf[1] += pk * g_pk
        Tm[(F, P)] = tf
        if down:  # the forward class's scattered-only asymmetry now includes the peak
            keep["g_fs"] = np.clip(np.mean(tm6._ratio(tf[1], tf[0]), axis=0), 0.0, 1.0)


# --------------------------------------------------------------------------------------------
# Interfaces and the conductor
# --------------------------------------------------------------------------------------------
def _interface(f, comp: Component, n_ch: int, microfacet: str, ctx: dict,
               features: Features) -> _Comp:
    n = f.mu.size
    out = _Comp((2, 1, n))
    e, g = f.e, f.g
    eta = f.eta
    alpha = float(comp.alpha)
    mu, mu_t = f.mu, e["mu_t"]
    r = e["r"]
    dif = diffuse_interface(alpha, eta, microfacet)
    w_dn = ctx["w_f_dn"]  # lobe-like fraction of F light arriving from above
    w_up = ctx["w_f_up"]  # ... from below
    g_r = g["r"]
    if eta < 1.0:
        # Into a rarer medium: no trapping below. TM6 factors, transmissions scaled by the
        # single-scattering / conserving ratio at the mean direction.
        lam = np.ones(n)
        if microfacet == "ss":
            _, t_ss = ss_dielectric(mu, alpha, eta)
            lam = np.minimum(tm6._ratio(t_ss, 1.0 - r), 1.0)
        _set(out.R, P, P, e["r"], g_r)
        _set(out.T, P, P, e["t"] * lam, g["t_eff"])
        _set(out.Rp, P, P, e["r_up"], g_r)
        _set(out.Tp, P, P, e["t_up"] * lam, g["t_up_eff"])
        s_prev = ctx["s_prev"]
        _set(out.R, T, T, s_prev * e["r"] + (1.0 - s_prev) * dif["r_d"], g_r)
        _set(out.T, T, T, s_prev * e["t"] * lam, g["t_eff"])
        _set(out.T, F, T, (1.0 - s_prev) * dif["t_d"], g["ts_eff"])
        for X in (F, B, T):
            if X == T:
                rsu = s_prev * e["r_up"] + (1.0 - s_prev) * dif["r_di"]
                tsu = s_prev * e["t_up"] * lam + (1.0 - s_prev) * dif["t_di"]
                _set(out.Rp, X, X, rsu, g_r)
                _set(out.Tp, X, X, tsu, g["ts_up_eff"])
                continue
            rs = w_dn * e["rs"] + (1.0 - w_dn) * dif["r_d"]
            ts = (w_dn * e["ts"] * lam + (1.0 - w_dn) * dif["t_d"])
            _set(out.R, X, X, rs, g_r)
            _set(out.T, X, X, ts, g["ts_eff"])
            rsu = w_up * e["rs_up"] + (1.0 - w_up) * dif["r_di"]
            tsu = w_up * e["ts_up"] * lam + (1.0 - w_up) * dif["t_di"]
            _set(out.Rp, X, X, rsu, g_r)
            _set(out.Tp, X, X, tsu, g["ts_up_eff"])
        ctx["s_T"] = s_prev  # trapped light from above keeps its specular share
        return out

    # eta > 1: a coat over a denser medium.
    if microfacet == "ss":
        _, t_ss = ss_dielectric(mu, alpha, eta)
        r_in, t_in = ss_dielectric(mu_t, alpha, 1.0 / eta)  # at the refracted mean direction
    else:
        t_ss = 1.0 - r
        r_in, t_in = r, 1.0 - r  # TM6: the upward factors reuse the downward value at mu
    # TIR fractions of the primary and secondary lobes coming up (TM6's x, spec 2.4 / E4)
    # x_p: TIR fraction of the primary lobe coming back up, its spread from the asymmetry the
    # substack below actually returns (energy-weighted over its reflections, ctx), not from the
    # next reflecting component alone (TM6's A_jR).
    x_p = np.asarray(ctx["x_p"]).reshape(n)
    x_s = np.clip(1.0 - tm6._ratio(e["ts_up"], 1.0 - r), 0.0, 1.0)
    x_s = np.where(1.0 - r > 0, x_s, 1.0)
    # primary: down exactly TM6 (t from the convention), up = in-cone part + trapped part
    tp_up = (1.0 - x_p) * t_in + x_p * dif["t_trap"]
    rp_up = (1.0 - x_p) * r_in + x_p * dif["r_trap"]
    # in-cone (specular, memory-free) share of the reflected light
    rs_in = (1.0 - x_p) * r_in
    if microfacet == "ss" and alpha >= 1e-3 and features.first_return:
        # the retained part of the returning primary is the mirror image of the light this coat
        # transmitted: its reflection (and the share of it in the escape cone) are expectations
        # over that distribution
        re_, rc = (np.interp(mu, _mu_grid(), v) for v in _return_nodes(alpha, eta))
        gb = np.clip(ctx["g_base"], 0.0, 1.0)
        rs_in = gb * rc * tm6._ratio(rp_up, gb * re_ + (1.0 - gb) * dif["r_di"])
    _set(out.R, P, P, r, g_r)
    _set(out.T, P, P, t_ss, g["t_eff"])
    _set(out.Tp, P, P, tp_up, g["t_up_eff"])
    _set(out.Rp, T if features.trap else P, P, rp_up, g_r)  # reflected back down: trapped
    s_T = np.clip(tm6._ratio(rs_in, rp_up), 0.0, 1.0)
    g_rt = np.clip(ctx["g_rt"], 0.0, 1.0)
    ctx["s_T"] = s_T
    # secondary families
    for X in (F, B):
        wd = w_dn if X == F else 0.0
        wu = w_up if X == F else 0.0
        _set(out.R, X, X, wd * r + (1.0 - wd) * dif["r_d"], g_r)
        _set(out.T, X, X, wd * t_ss + (1.0 - wd) * dif["t_d"], g["ts_eff"])
        lobe_t = (1.0 - x_s) * t_in + x_s * dif["t_trap"]
        lobe_r = (1.0 - x_s) * r_in + x_s * dif["r_trap"]
        _set(out.Tp, X, X, wu * lobe_t + (1.0 - wu) * dif["t_di"], g["ts_up_eff"])
        _set(out.Rp, T if features.trap else X, X, wu * lobe_r + (1.0 - wu) * dif["r_di"], g_r)
    # trapped class from above (light trapped under a coat higher up, coming down onto this
    # interface): its specular share s_prev meets the interface like the primary, the rest as
    # diffuse light (and leaves the trapped class)
    s_prev = ctx["s_prev"]
    _set(out.R, T, T, s_prev * r + (1.0 - s_prev) * dif["r_d"], g_r)
    _set(out.T, T, T, s_prev * t_ss, g["t_eff"])
    _set(out.T, F, T, (1.0 - s_prev) * dif["t_d"], g["ts_eff"])
    # from below: retained part with the memory statistics, randomised part diffuse
    mem_t = s_T * t_in + (1.0 - s_T) * dif["t_trap"]
    mem_r = s_T * r_in + (1.0 - s_T) * dif["r_trap"]
    _set(out.Tp, T, T, g_rt * mem_t + (1.0 - g_rt) * dif["t_di"], g["ts_up_eff"])
    _set(out.Rp, T, T, g_rt * mem_r + (1.0 - g_rt) * dif["r_di"], g_r)
    return out


@lru_cache(maxsize=64)
def _rho_hemi(fgd, alpha: float, eta: tuple, kappa: tuple) -> np.ndarray:
    """Hemispherical (cosine-weighted) albedo of the conductor, per channel."""
    vals = fgd(_HEMI_MU[None, :], np.asarray(alpha), np.asarray(eta)[:, None], np.asarray(kappa)[:, None])
    return _hemi(np.asarray(vals))


def _conductor(f, comp: Component, n_ch: int, fgd, ctx: dict) -> _Comp:
    n = f.mu.size
    out = _Comp((2, n_ch, n))
    out.conductor = True
    rho = f.e["rho"].T  # (C, n)
    g_c = float(f.g["r"][0]) if f.g["r"].size else 1.0
    rho_d = _rho_hemi(fgd, float(comp.alpha), tuple(comp.eta), tuple(comp.kappa))[:, None]  # (C, 1)
    w = ctx["w_f_dn"]
    s_T = ctx.get("s_T_base", np.ones(n))
    _set(out.R, P, P, rho, g_c)
    _set(out.R, F, F, w * rho + (1.0 - w) * rho_d, g_c)
    _set(out.R, B, B, rho_d + 0.0 * rho, g_c)
    _set(out.R, T, T, s_T * rho + (1.0 - s_T) * rho_d, g_c)
    return out


# --------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------
def _components(comps, mu0, n_ch, fgd, tir, microfacet, features: Features):
    facs = tm6._factors(comps, mu0, n_ch, fgd, tir, keep=False, maps=_maps(features))
    n = mu0.size
    K = len(facs)
    ret = _returned_asymmetry(comps, facs, n)
    refl = [k for k, f in enumerate(facs) if tm6._is_reflecting(f)]
    out: list[_Comp | None] = [None] * K
    # Running primary asymmetry A (TM6 spec 2.4), the lobe-like weights, the trapped share.
    A = np.ones(n)
    A_up = None
    g_fs_above = np.zeros(n)  # scattered forward asymmetry of the nearest medium above
    s_T = np.ones(n)
    for k, f in enumerate(facs):
        if f.null:
            out[k] = None
            continue
        if f.kind == "interface":
            nxt = next(j for j in refl if j > k)
            media = [facs[j] for j in range(k + 1, nxt) if facs[j].kind == "medium" and not facs[j].null]
            g_media = tm6._media_g_tf(media, mu0.shape)
            # round-trip retention of trapped light: the media below twice and the substack's
            # returned asymmetry
            g_back = ret[k]  # asymmetry of the primary light the substack below returns
            if not features.returned:
                g_back = facs[nxt].g["r"]
            # (the coat's own reflection spread is already in the trapped statistics r_trap,
            # t_trap: a rough coat reflects trapped light about a direction beyond the critical
            # angle, so only what lies below can re-randomise it)
            g_rt = g_media * g_media * g_back
            g_fs_below = _g_fs_estimate(comps, facs, k, nxt, mu0, n_ch)
            A_j = f.g["t_eff"] * f.g["A"]
            x_p = None
            if f.eta > 1.0:
                if np.array_equal(g_back, facs[nxt].g["r"]):  # TM6's own A_jR: reuse its x
                    x_p = np.where(f.e["r"] < 1.0, 1.0 - tm6._ratio(f.e["t_up"], 1.0 - f.e["r"]), 1.0)
                else:
                    a_back = _maps(features).alpha_of_g(A_j * g_back)
                    x_p = tir(f.e["mu_t"], a_back, np.asarray(1.0 / f.eta))
                x_p = np.clip(x_p, 0.0, 1.0)
            ctx = {"w_f_dn": np.clip(A * g_fs_above, 0, 1), "w_f_up": g_fs_below, "g_rt": g_rt,
                   "x_p": x_p, "s_prev": s_T, "g_base": g_back}
            out[k] = _interface(f, comps[k], n_ch, microfacet, ctx, features)
            s_T = ctx["s_T"]
            A = f.g["t_eff"] * f.g["A"]  # A_j of TM6 (spec 2.4)
            A_up = A * g_back
            g_fs_above = np.zeros(n)
        elif f.kind == "medium":
            nxt = next(j for j in refl if j > k)
            g_next = facs[nxt].g["r"]
            keep = {
                "w_p_dn": np.clip(A, 0, 1),
                "w_p_up": np.clip(A * g_next if A_up is None else A_up, 0, 1),
                "w_t_dn": s_T,
                "w_t_up": s_T * g_next,
            }
            if not features.beams:
                keep = {key: np.ones(n) for key in keep}
            out[k] = _medium(comps[k], f.mu, keep, n_ch, features)
            g_fs_above = keep["g_fs"]
        else:
            ctx = {"w_f_dn": np.clip(A * g_fs_above, 0, 1), "s_T_base": s_T}
            out[k] = _conductor(f, comps[k], n_ch, fgd, ctx)
    return facs, out


def _returned_asymmetry(comps, facs, n):
    """Asymmetry (relative to the incoming lobe) of the primary light that the substack below
    each interface sends back up: a bottom-up P-only adding pass with energy and g-weighted
    factors (r, t = 1 - r, reflection g_r, transmissions g_t, g_t'; media attenuate at the mean
    direction), channel means. Returns {k: (n,) ratio Rg/R} for the interfaces k."""
    out = {}
    R = Rg = None
    for k in range(len(facs) - 1, -1, -1):
        f = facs[k]
        if f.null:
            continue
        if f.kind == "conductor":
            R = np.mean(f.e["rho"], axis=-1)
            Rg = R * f.g["r"]
        elif f.kind == "medium":
            c = comps[k]
            att = np.exp(-2.0 * float(np.mean(np.asarray(c.sigma_s) + np.asarray(c.sigma_a)))
                         * c.thickness / f.mu)
            R, Rg = R * att, Rg * att
        else:
            out[k] = np.clip(tm6._ratio(Rg, R), 0.0, 1.0)
            r = f.e["r"]
            t = 1.0 - r
            gr, gt, gtu = f.g["r"], f.g["t"], f.g["t_up"]
            R_new = r + t * t * R / np.maximum(1.0 - r * R, 1e-300)
            Rg = r * gr + t * gt * t * gtu * Rg / np.maximum(1.0 - r * gr * Rg, 1e-300)
            R = R_new
    return out


def _g_fs_estimate(comps, facs, k, nxt, mu0, n_ch):
    """Lobe-like share of F light arriving at interface k from below: the scattered-only forward
    asymmetry of the first medium below (0 if none) times the next reflector's g."""
    for j in range(k + 1, nxt):
        if facs[j].kind == "medium" and not facs[j].null:
            comp = comps[j]
            g = comp.g
            if g <= 0:
                return np.zeros(mu0.shape)
            return np.full(mu0.shape, g) * facs[nxt].g["r"]
    return np.zeros(mu0.shape)


def _deltas(cl: list[_Comp | None], facs, slots, n: int, n_ch: int):
    """Top-down adding; returns dR, dRG (L, C, n) for the lobe slots (F and T merged)."""
    where = {s: i for i, s in enumerate(slots)}
    D = np.zeros((len(slots), 2, n_ch, n))
    shape = (2, n_ch, n)
    eye = np.zeros((NC, NC) + shape)
    for i in range(NC):
        eye[i, i] = 1.0
    Rcol = np.zeros((NC,) + shape)
    Tcol = np.zeros((NC,) + shape)
    Tcol[P] = 1.0
    Rp = np.zeros((NC, NC) + shape)
    Tp = eye.copy()
    prev = np.zeros((3,) + shape)
    first = True  # nothing above yet: R'_0 = 0, so D = I
    for k, c in enumerate(cl):
        if c is None:
            continue
        D1 = eye if first else _inv_i_minus(_ds(Rp, c.R))
        first = False
        v = _mv(D1, Tcol)
        Rcol = Rcol + _mv(Tp, _sd(c.R, v))
        if not c.conductor:
            Y = _mm(D1, _ds(Rp, c.Tp))
            Tcol = _sd(c.T, v)
            Rp = _sd(c.T, Y)
            for key, val in c.Rp.items():
                Rp[key] += val
            TpY = _sd(c.R, Y)
            for key, val in c.Tp.items():
                TpY[key] += val
            Tp = _mm(Tp, TpY)
        cur = np.stack([Rcol[P], Rcol[F] + Rcol[T], Rcol[B]])
        for x in range(3):
            i = where.get((k, x))
            if i is not None:
                D[i] = cur[x] - prev[x]
        prev = cur
    return D[:, 0], D[:, 1]


def _class_lobes(stack: Stack, mu0: np.ndarray, microfacet: str, fgd, tir, features: Features):
    """The four-class model at the flat cosines ``mu0``: (energy (N, L, C), alpha (N, L), slots,
    top) with the lobe energies from its own adding pass (docs/tmx.md, "flux classes")."""
    comps = tm6._check(stack)
    n, n_ch = mu0.size, stack.n_channels
    slots = top = None
    energy = alpha = np.zeros(0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for lo in range(0, max(n, 1), CHUNK):
            mu = mu0[lo : lo + CHUNK]
            facs, cl = _components(comps, mu, n_ch, fgd, tir, microfacet, features)
            if slots is None:
                slots = tm6._slots(facs)
                top = tm6._top(comps, facs, slots[0][0], n_ch)
                energy = np.zeros((n, len(slots), n_ch))
                alpha = np.zeros((n, len(slots)))
            dR, dRG = _deltas(cl, facs, slots, mu.size, n_ch)
            energy[lo : lo + CHUNK] = np.moveaxis(np.maximum(dR, 0.0), -1, 0)
            alpha[lo : lo + CHUNK] = _maps(features).alpha_of_g(tm6._lobe_g(dR, dRG)).T
    return energy, alpha, slots, top


#: Incident angles (degrees) at which the flux classes are evaluated for the lobe split and
#: shapes; other angles interpolate linearly in the angle (docs/tmx.md, "lobes").
SHAPE_THETA_DEG = np.concatenate([np.linspace(0.0, 88.0, 45), [89.0, 89.9]])


@lru_cache(maxsize=64)
def _shape_nodes(stack: Stack, microfacet: str, features: Features):
    """Per-component energy shares (M, L, C) and roughnesses (M, L) of the lobes at the angles
    ``SHAPE_THETA_DEG``, and the layout (slots, top)."""
    fgd, tir = tm6._tables(None, None)
    energy, alpha, slots, top = _class_lobes(
        stack, np.cos(np.radians(SHAPE_THETA_DEG)), microfacet, fgd, tir, features)
    return _shares(energy, slots), alpha, slots, top


def _shares(energy: np.ndarray, slots) -> np.ndarray:
    """Each lobe's share of its component's energy (..., L, C); a component without energy gives
    its whole share to its first lobe."""
    comp = np.array([k for k, _ in slots])
    share = np.zeros_like(energy)
    for k in np.unique(comp):
        sel = np.flatnonzero(comp == k)
        tot = energy[..., sel, :].sum(axis=-2, keepdims=True)
        e_k = energy[..., sel, :]
        share[..., sel, :] = np.divide(e_k, tot, out=np.zeros_like(e_k), where=tot > 1e-300)
        share[..., sel[0], :] = np.where(tot[..., 0, :] > 1e-300, share[..., sel[0], :], 1.0)
    return share


def _top_albedos(stack: Stack, mu0: np.ndarray, microfacet: str, comps=None):
    """(r, t) (N, C) of the top interface or conductor for the ordinate solution (None for a
    medium on top): r = FGD from the tables, the integral :func:`tm_core.bsdf.albedo` gives the
    exact top lobe (so the mixture integrates to the ordinate solution's albedo, also where the
    tables clamp the index to their range [0.03, 4]); t the single-scattering (``ss``) or 1 - FGD
    (``conserving``, and every smooth interface) transmission, at most 1 - r."""
    comps = stack.components() if comps is None else comps
    top = next(c for c in comps if not c.is_null)
    if top.kind == "medium":
        return None
    fgd, _ = tm6._tables(None, None)
    n_ch = stack.n_channels
    mu = mu0[:, None]
    r = np.broadcast_to(fgd(mu, top.alpha, top.eta[None, :], top.kappa[None, :]), (mu0.size, n_ch))
    r = np.clip(r, 0.0, 1.0)
    if top.kind == "conductor":
        return r, np.zeros_like(r)
    if microfacet == "conserving" or top.alpha < ordinates.SMOOTH_ALPHA:
        return r, 1.0 - r
    eta = float(np.mean(top.eta))
    t = np.broadcast_to(ss_dielectric(mu, top.alpha, eta)[1], r.shape)
    return r, np.minimum(t, 1.0 - r)  # the table and the quadrature agree to ~1e-4


def stack_to_lobes(
    stack: Stack,
    cos_theta_i: np.ndarray,
    *,
    microfacet: str | None = None,
    energies: str = "ordinates",
    fgd=None,
    tir=None,
    features: Features = Features(),
) -> Lobes:
    """tmx GGX lobe mixture of ``stack`` for incident cosines ``cos_theta_i`` (docs/tmx.md).

    Parameters
    ----------
    stack : Stack
        Dielectrics and media over a conductor base, top to bottom.
    cos_theta_i : (...) ndarray
        Incident cosines in (0, 1].
    microfacet : {"ss", "conserving"}, optional
        Rough dielectric transmission: single-scattering GGX (the ground truth's convention,
        the default) or TM6's energy-conserving 1 - FGD.
    energies : {"ordinates", "classes"}
        Where the components' energies come from: the N-flux ordinate solution
        (:mod:`tm_core.models.ordinates`, the model) or the four flux classes alone (the model as it was
        before the ordinates; kept for the comparison in docs/tmx.md). With "classes" the lobes
        are evaluated at ``cos_theta_i`` directly, not interpolated.
    fgd, tir : callable, optional
        Replacement tables as in :func:`tm_core.models.tm6.tm6_result` (tests; only with "classes").
    features : Features
        Switches of the individual changes (ablation studies); the default is the model.

    Returns
    -------
    Lobes
        The layout of :func:`tm_core.models.tm6.stack_to_lobes` (1 + 3 (K - 1) lobes; trapped light is
        reported in the forward lobes). The energy of component c is the difference of the
        ordinate reflectances of the partial stacks 0..c and 0..c-1 (lobe 0 of a top interface
        is its exact microfacet BRDF), split among its lobes by the four classes' shares; the
        shares and roughnesses are interpolated in the incident angle from ``SHAPE_THETA_DEG``.
    """
    if microfacet is None:
        microfacet = "ss" if features.ss else "conserving"
    if microfacet not in MICROFACET:
        raise ValueError(f"microfacet: must be one of {MICROFACET}, got {microfacet!r}")
    if energies not in ("ordinates", "classes"):
        raise ValueError(f"energies: must be 'ordinates' or 'classes', got {energies!r}")
    mu_in = np.asarray(cos_theta_i, dtype=float)
    mu0 = mu_in.reshape(-1)
    if energies == "classes":
        fgd, tir = tm6._tables(fgd, tir)
        energy, alpha, slots, top = _class_lobes(stack, mu0, microfacet, fgd, tir, features)
        return tm6._make_lobes(mu_in, energy, alpha, slots, top)
    if fgd is not None or tir is not None:
        raise ValueError("fgd, tir: only with energies='classes'")
    comps = tm6._check(stack)
    share_n, alpha_n, slots, top = _shape_nodes(stack, microfacet, features)
    theta = np.degrees(np.arccos(np.clip(mu0, 0.0, 1.0)))
    k1 = np.clip(np.searchsorted(SHAPE_THETA_DEG, theta), 1, SHAPE_THETA_DEG.size - 1)
    t = np.clip((theta - SHAPE_THETA_DEG[k1 - 1])
                / (SHAPE_THETA_DEG[k1] - SHAPE_THETA_DEG[k1 - 1]), 0.0, 1.0)
    share = share_n[k1 - 1] * (1.0 - t)[:, None, None] + share_n[k1] * t[:, None, None]
    alpha = alpha_n[k1 - 1] * (1.0 - t)[:, None] + alpha_n[k1] * t[:, None]
    R = ordinates.partial_reflectances(stack, mu0, microfacet=microfacet,
                                       n_segment=ordinates.N_SEGMENT,
                                       top=_top_albedos(stack, mu0, microfacet, comps))  # (N, K, C)
    dR = np.maximum(np.diff(R, axis=-2, prepend=0.0), 0.0)
    comp = np.array([k for k, _ in slots])
    energy = share * dR[:, comp]
    return tm6._make_lobes(mu_in, energy, alpha, slots, top)


def class_lobes(
    stack: Stack, cos_theta_i: np.ndarray, *, features: Features = Features()
) -> Lobes:
    """The four flux classes alone (``energies="classes"``): tmx as it was before the ordinate
    energies, kept for the comparisons of docs/tmx.md (``scripts/accuracy_study.py``)."""
    return stack_to_lobes(stack, cos_theta_i, energies="classes", features=features)
