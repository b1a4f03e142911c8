"""The BSDF of a GGX lobe mixture: ``evaluate`` / ``pdf`` / ``sample`` / ``albedo``.

The formulas and conventions: docs/kernels.md#the-lobe-mixture-bsdf.

Every analytic model (``tmx``, ``tm6``, ``belcour``) produces a :class:`tm_core.lobes.Lobes`; this
module turns it into a reflectance function, shared by all of them. (Over 600 lines: evaluate,
pdf, sample and albedo of one lobe layout, with the lobe centres between mirror, normal and
retro, kept together so that the four stay consistent.)

Conventions
-----------
* Local shading frame, z along the normal. ``wi`` and ``wo`` are unit vectors pointing *away* from
  the surface; ``mu_i = wi.z``, ``mu_o = wo.z``.
* With ``wi = (sin ti, 0, cos ti)``, ``wo = (sin to cos po, sin to sin po, cos to)``: phi = 180 deg
  is the mirror side, phi = 0 the retro-reflection side.
* :func:`evaluate` returns f, **without** any cosine.
* Lobe j has an incident proxy ``w_j = wi`` (mirror lobe) or ``flip(wi) = (-x, -y, z)`` (retro
  lobe, ``lobes.retro[j]``) and the half vector ``h_j = normalize(w_j + wo)``. With
  ``lobes.centre`` set, ``w_j = (k_j wi_x, k_j wi_y, sqrt(1 - k_j^2 (wi_x^2 + wi_y^2)))`` for
  its centre ``k_j`` in [-1, 1] (1 mirror, -1 retro, 0 the normal), and everything below that
  says ``mu_i`` of lobe j means the proxy's cosine ``w_j.z``.
* Uncorrelated Smith masking, ``G2 = G1(w_j) G1(wo)``, as in :mod:`tm_core.kernels.ggx`.

Batch shapes: the lobes' batch ``lobes.cos_theta_i.shape`` broadcasts with the batch shapes of
``wi`` / ``wo`` / ``u`` (their shape minus the trailing 3); results carry that broadcast shape.
"""

from __future__ import annotations

from functools import cache
from types import ModuleType
from typing import NamedTuple

import numpy as np

from tm_core.kernels.fresnel import fresnel_conductor_real
from tm_core.kernels.ggx import ALPHA_MIN, GRAZING_COS, reflect, sample_vndf
from tm_core.kernels.numerics import TINY
from tm_core.kernels.rng import splitmix64, unit_interval
from tm_core.lobes import Lobes, TopLobe

__all__ = ["MAX_ATTEMPTS", "LobeSample", "albedo", "evaluate", "pdf", "sample"]

#: Draws per sample before giving up on a lobe sample that keeps leaving the upper hemisphere.
#: An attempt from lobe j succeeds with probability ``upper_fraction(mu_i, a_j)``, which is at
#: least 1/2 (its minimum, exactly 1/2, is at normal incidence with alpha = 1; checked by Monte
#: Carlo on a 25 x 25 log grid of mu, alpha in [1e-4, 1]). A sample is therefore lost with
#: probability at most 2**-64 ~ 5e-20 (it gets weight 0, pdf 0, ``lobe = -1``).
MAX_ATTEMPTS = 64


class LobeSample(NamedTuple):
    """Result of :func:`sample` (batch shape ``...``, channels ``C``).

    wo : (..., 3)      sampled outgoing directions (zero vectors where the sample failed)
    weight : (..., C)  ``evaluate(wi, wo) * wo.z / pdf``, 0 where the sample failed
    pdf : (...)        solid-angle density :func:`pdf` of ``wo``, 0 where the sample failed
    lobe : (...) int   index of the lobe that was sampled, -1 where the sample failed
    """

    wo: np.ndarray
    weight: np.ndarray
    pdf: np.ndarray
    lobe: np.ndarray


# ----------------------------------------------------------------------------------------------
# Normalising tables (tm_core.kernels.tables: GD, FGD and the upper fraction)
# ----------------------------------------------------------------------------------------------


def _tables() -> ModuleType:
    """:mod:`tm_core.kernels.tables`, imported on first use (it reads the packaged data)."""
    from tm_core.kernels import tables

    return tables


class _CellTables(NamedTuple):
    """GD and upper-fraction tables as per-cell bilinear coefficients, (n_mu * n_alpha, 4) each.

    ``tables.gd`` / ``tables.upper_fraction`` interpolate bilinearly in (sqrt(mu), sqrt(alpha)) on
    a uniform grid and replace the alpha = 0 node by the exact smooth limit, which is 1 for both.
    Writing that 1 into the column gives the same interpolant, evaluated by :func:`_ss_lookup`
    with one gather per point of the cell's coefficients ``(c0, c1, c2, c3)``:
    ``v = c0 + fy c1 + fx (c2 + fy c3)``, several times faster than the general multilinear path
    of ``tables`` and equal to it to rounding (tests/tm_core/test_bsdf.py checks both).
    """

    n_mu: int
    n_alpha: int
    gd: np.ndarray
    upper: np.ndarray


@cache
def _cell_tables() -> _CellTables:
    """The :class:`_CellTables` of the packaged tables (built once, read-only)."""
    from tm_core.kernels.table_grid import load_tables

    t = load_tables()
    if t["gd"].shape != t["upper"].shape:
        raise RuntimeError(f"gd and upper tables differ: {t['gd'].shape}, {t['upper'].shape}")
    coefs = []
    for name in ("gd", "upper"):
        q00 = np.array(t[name], dtype=float)
        q00[:, 0] = 1.0
        q01 = np.roll(q00, -1, axis=1)  # (i, j + 1); the wrapped last column is never read
        q10 = np.roll(q00, -1, axis=0)  # (i + 1, j); the wrapped last row is never read
        q11 = np.roll(q10, -1, axis=1)
        coef = np.stack([q00, q01 - q00, q10 - q00, q11 - q10 - q01 + q00], axis=-1)
        coef = coef.reshape(-1, 4)  # one 32-byte row per cell: one gather per point
        coef.setflags(write=False)
        coefs.append(coef)
    n_mu, n_alpha = t["gd"].shape
    return _CellTables(int(n_mu), int(n_alpha), *coefs)


def _ss_lookup(mu: np.ndarray, alpha: np.ndarray, names: tuple[str, ...]) -> list[np.ndarray]:
    """GD ("gd") and/or upper fraction ("upper") at (mu, alpha), mu (n,) and alpha (L, n).

    The bilinear lookup of :class:`_CellTables`, equal to ``tables.gd`` /
    ``tables.upper_fraction``: values are clamped to [0, 1] on both axes and positive alphas
    floored at ``ALPHA_MIN`` (as in :mod:`tm_core.kernels.tables`); NaN counts as 0.
    """
    tabs = _cell_tables()
    n_mu, n_a = tabs.n_mu, tabs.n_alpha
    x = np.sqrt(np.fmin(np.fmax(mu, 0.0), 1.0)) * (n_mu - 1)
    i = np.minimum(x.astype(np.intp), n_mu - 2)
    fx = x - i
    # As tables: clamp to [0, 1], floor positive values at ALPHA_MIN, keep 0 (the exact limit).
    y = np.fmin(np.fmax(alpha, 0.0), 1.0)
    y = np.where(y > 0.0, np.maximum(y, ALPHA_MIN), 0.0)
    np.sqrt(y, out=y)
    y *= n_a - 1
    k = np.minimum(y.astype(np.intp), n_a - 2)
    fy = y - k
    k += i * n_a  # flat index of the cell, (L, n)
    out = []
    for name in names:
        c = np.take(getattr(tabs, name), k, axis=0)  # (L, n, 4)
        v = c[..., 3] * fy
        v += c[..., 2]
        v *= fx
        v += c[..., 1] * fy
        v += c[..., 0]
        out.append(v)
    return out


def _gd(mu: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """E_ss(mu, alpha), the albedo of a GGX lobe with F = 1, via ``tables.gd``."""
    return np.asarray(_tables().gd(mu, alpha), dtype=float)


# ----------------------------------------------------------------------------------------------
# Shared geometry. Internally every per-lobe array is lobe-major, (L, n), so that per-direction
# factors broadcast as contiguous rows (NumPy is several times slower on (n, L) arrays combined
# with (n, 1) ones, and on reductions over a short trailing axis).
# ----------------------------------------------------------------------------------------------

#: Floor of the normalising tables in divisions (GD >= 0.3 and the upper fraction >= 0.5 on the
#: whole domain; the floor only keeps entries finite).
_TABLE_FLOOR = 1e-12
#: Directions evaluated per pass: (L, chunk) temporaries stay in cache and peak memory stays
#: bounded whatever the batch size.
DIRECTIONS_PER_CHUNK = 8192


def _check_dirs(name: str, w: np.ndarray) -> np.ndarray:
    w = np.asarray(w, dtype=float)
    if w.ndim < 1 or w.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape (..., 3), got {w.shape}")
    return w


def _half_cos2(wi: np.ndarray, wo: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """cos^2(theta_h) of the mirror and retro half vectors, and wi.h of the mirror one, (n,).

    h_m = normalize(wi + wo), h_r = normalize(flip(wi) + wo); with p = wi_x wo_x + wi_y wo_y,
    |wi + wo|^2 = |wi|^2 + |wo|^2 + 2 (p + wi_z wo_z) and |flip(wi) + wo|^2 the same with -p.
    Entries where a sum vanishes (wo = -wi, below the horizon) are finite and masked later.
    """
    wx, wy, wz = wi[:, 0], wi[:, 1], wi[:, 2]
    ox, oy, oz = wo[:, 0], wo[:, 1], wo[:, 2]
    p = wx * ox + wy * oy
    zz = wz * oz
    ii = wx * wx + wy * wy + wz * wz
    nn = ii + (ox * ox + oy * oy + oz * oz)
    sz2 = np.square(wz + oz)
    # Squared norms floored at TINY: a zero norm only occurs for wo = -wi, masked anyway.
    n2_m = np.maximum(nn + 2.0 * (p + zz), TINY)
    n2_r = np.maximum(nn + 2.0 * (zz - p), TINY)
    cos_d = (ii + p + zz) / np.sqrt(n2_m)  # wi . h_m
    return sz2 / n2_m, sz2 / n2_r, cos_d


def _alpha2(alpha: np.ndarray | float) -> np.ndarray:
    return np.square(np.maximum(np.asarray(alpha, dtype=float), ALPHA_MIN))


def _tan2(mu: np.ndarray) -> np.ndarray:
    """tan^2(theta) from a cosine already clamped to >= GRAZING_COS (finite, <= 1e14)."""
    c2 = np.square(mu)
    return (1.0 - c2) / c2


def _one_plus_root(a2: np.ndarray, tan2: np.ndarray) -> np.ndarray:
    """1 + sqrt(1 + alpha^2 tan^2) = 2 / G1 (Smith, GGX), computed in place."""
    s = a2 * tan2
    s += 1.0
    np.sqrt(s, out=s)
    s += 1.0
    return s


def _ggx_t2(cos2_h: np.ndarray, a2: np.ndarray) -> np.ndarray:
    """(cos^2(theta_h) (alpha^2 - 1) + 1)^2 = alpha^2 / (pi D); in [alpha^4, 1] for alpha <= 1."""
    t = cos2_h * (a2 - 1.0)
    t += 1.0
    np.square(t, out=t)
    return t


class _Raw(NamedTuple):
    """The arrays of a :class:`Lobes` that evaluation needs, flattened to one batch axis n."""

    energy: np.ndarray  # (n, L, C)
    alpha: np.ndarray  # (n, L)
    retro: np.ndarray  # (L,) bool
    normalized: bool
    top: TopLobe | None
    centre: np.ndarray | None  # (L,) float, or None: +-1 from retro

    @classmethod
    def of(cls, lobes: Lobes, batch: tuple[int, ...]) -> _Raw:
        """Broadcast to ``batch`` and flatten it (a view when the lobes already have that shape)."""
        n = int(np.prod(batch, dtype=np.int64))
        n_lobes, n_channels = lobes.energy.shape[-2:]
        energy = np.asarray(lobes.energy, dtype=float)
        alpha = np.asarray(lobes.alpha, dtype=float)
        return cls(
            np.broadcast_to(energy, batch + (n_lobes, n_channels)).reshape(n, n_lobes, n_channels),
            np.broadcast_to(alpha, batch + (n_lobes,)).reshape(n, n_lobes),
            np.asarray(lobes.retro, dtype=bool),
            bool(lobes.normalized),
            lobes.top,
            None if lobes.centre is None else np.asarray(lobes.centre, dtype=float),
        )

    def rows(self, sl: slice) -> _Raw:
        return self._replace(energy=self.energy[sl], alpha=self.alpha[sl])


class _LobeMajor(NamedTuple):
    """One chunk of lobes in lobe-major layout."""

    energy: np.ndarray  # (L, C, n)
    alpha: np.ndarray  # (L, n)
    a2: np.ndarray  # (L, n)  max(alpha, ALPHA_MIN)^2
    weight: np.ndarray  # (L, n)  channel mean of the energy

    @classmethod
    def of(cls, raw: _Raw) -> _LobeMajor:
        energy = np.ascontiguousarray(np.moveaxis(raw.energy, 0, -1))
        alpha = np.ascontiguousarray(raw.alpha.T)
        weight = np.einsum("lcn->ln", energy) / energy.shape[1]  # einsum: 2x faster than mean
        return cls(energy, alpha, _alpha2(alpha), weight)


def _terms(
    raw: _Raw,
    lm: _LobeMajor,
    wi: np.ndarray,
    wo: np.ndarray,
    *,
    want_f: bool,
    want_pdf: bool,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """f (n, C) and the mixture pdf (n,) for one chunk, sharing one pass over the geometry.

    With t = cos^2(theta_h) (alpha^2 - 1) + 1 and s = 1 + sqrt(1 + alpha^2 tan^2(theta)):
    D = alpha^2 / (pi t^2) and G1 = 2 / s, so a lobe is
    ``D G1(w_j) G1(wo) / (4 mu_i mu_o) = alpha^2 / (pi mu_i mu_o t^2 s_i s_o)`` and its VNDF density
    ``G1(w_j) D / (4 mu_i) = alpha^2 / (2 pi mu_i t^2 s_i)``.
    """
    mu_i, mu_o = wi[:, 2], wo[:, 2]
    ok = (mu_i > GRAZING_COS) & (mu_o > GRAZING_COS)
    mi = np.maximum(mu_i, GRAZING_COS)  # (n,): clamped; masked by ``ok`` at the end
    mo = np.maximum(mu_o, GRAZING_COS)

    c2_m, c2_r, cos_d = _half_cos2(wi, wo)
    retro = raw.retro
    ratio = None  # (L, n) mu_i / w_j.z of centred lobes
    if raw.centre is not None:
        c2, mj = _centred_cos2(raw.centre, wi, wo)
        ratio = mi / mj
    elif not retro.any():
        c2, mj = c2_m, mi
    elif retro.all():
        c2, mj = c2_r, mi
    else:
        c2, mj = np.stack([c2_m, c2_r])[retro.astype(np.intp)], mi  # (L, n)
    a2 = lm.a2
    base = _ggx_t2(c2, a2)  # (L, n): t^2
    base *= _one_plus_root(a2, _tan2(mj))  # t^2 s_i
    names = ("gd",) * (want_f and raw.normalized) + ("upper",) * want_pdf
    looked = dict(zip(names, _ss_lookup(mj, lm.alpha, names), strict=True))

    f = p = None
    if want_f:
        den = _one_plus_root(a2, _tan2(mo))  # s_o
        den *= base
        if raw.normalized:
            den *= np.maximum(looked["gd"], _TABLE_FLOOR)
        coef = np.divide(a2, den, out=den)  # pi mu_i mu_o f_j / e_j
        if ratio is not None:
            coef *= ratio
        if raw.top is not None:
            coef[0] = 0.0  # lobe 0 is the exact top-interface term below
        f = np.einsum("ln,lcn->cn", coef, lm.energy)  # (C, n)
        f *= 1.0 / (np.pi * mi * mo)
        if raw.top is not None:
            f += _top_term(raw.top, lm.energy[0] != 0, c2_m, cos_d, mi, mo)
        f = np.where(ok, f, 0.0).T
    if want_pdf:
        total = lm.weight.sum(axis=0)  # (n,)
        base *= np.maximum(looked["upper"], _TABLE_FLOOR)
        pj = np.divide(a2, base, out=base)  # 2 pi mu_i p_j
        if ratio is not None:
            pj *= ratio
        num = np.einsum("ln,ln->n", lm.weight, pj)
        good = ok & (total > 0)
        p = np.where(good, num / (2.0 * np.pi * mi * np.where(total > 0, total, 1.0)), 0.0)
    return f, p


def _proxy_z(centre: np.ndarray, wi: np.ndarray) -> np.ndarray:
    """w_j.z of the centred proxies, (L, n) for centres (L,) and wi (n, 3), >= GRAZING_COS."""
    sxy2 = wi[:, 0] * wi[:, 0] + wi[:, 1] * wi[:, 1]
    k2 = np.square(centre)[:, None]
    return np.maximum(np.sqrt(np.maximum(1.0 - k2 * sxy2[None, :], 0.0)), GRAZING_COS)


def _centred_cos2(centre: np.ndarray, wi: np.ndarray,
                  wo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cos^2(theta_h) of h_j = normalize(w_j + wo) and the proxies' cosines w_j.z, (L, n) each,
    for the lobes' centres (L,) (``Lobes.centre``)."""
    zj = _proxy_z(centre, wi)
    k = centre[:, None]
    p = wi[:, 0] * wo[:, 0] + wi[:, 1] * wo[:, 1]
    oz = wo[:, 2]
    oo = wo[:, 0] * wo[:, 0] + wo[:, 1] * wo[:, 1] + oz * oz
    # |w_j|^2 = 1 for a unit wi; a zero norm only occurs for wo = -w_j, below the horizon
    n2 = np.maximum(1.0 + oo + 2.0 * (k * p + zj * oz), TINY)
    return np.square(zj + oz) / n2, zj


def _top_term(
    top: TopLobe,
    on: np.ndarray,
    c2_h: np.ndarray,
    cos_d: np.ndarray,
    mi: np.ndarray,
    mo: np.ndarray,
) -> np.ndarray:
    """[e_0 != 0] F(wi.h) D(h) G1(wi) G1(wo) / (4 mu_i mu_o) with the top interface's alpha.

    on : (C, n) e_0 != 0; c2_h, cos_d, mi, mo : (n,) cos^2 of the mirror half vector, wi.h and
    the clamped cosines. Returns (C, n).
    """
    a2 = _alpha2(top.alpha)
    den = _ggx_t2(c2_h, a2)
    den *= _one_plus_root(a2, _tan2(mi))
    den *= _one_plus_root(a2, _tan2(mo))
    den *= np.pi * mi * mo
    dg = np.divide(a2, den, out=den)  # D G1 G1 / (4 mu_i mu_o), (n,)
    eta = np.asarray(top.eta, dtype=float).reshape(-1)
    kappa = np.broadcast_to(np.asarray(top.kappa, dtype=float), eta.shape)
    if np.all(eta == eta[0]) and np.all(kappa == kappa[0]):  # achromatic: one row
        fr = fresnel_conductor_real(cos_d, eta[:1, None], kappa[:1, None])  # (1, n)
    else:
        fr = fresnel_conductor_real(cos_d, eta[:, None], kappa[:, None])  # (C, n)
    fr *= dg
    return np.where(on, fr, 0.0)


def _chunked(
    lobes: Lobes, wi: np.ndarray, wo: np.ndarray, *, want_f: bool, want_pdf: bool
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """:func:`_terms` over the broadcast batch, :data:`DIRECTIONS_PER_CHUNK` rows at a time."""
    batch = np.broadcast_shapes(lobes.energy.shape[:-2], wi.shape[:-1], wo.shape[:-1])
    n = int(np.prod(batch, dtype=np.int64))
    raw = _Raw.of(lobes, batch)
    wi_f = np.broadcast_to(wi, batch + (3,)).reshape(n, 3)
    wo_f = np.broadcast_to(wo, batch + (3,)).reshape(n, 3)
    f = np.empty((n, raw.energy.shape[-1])) if want_f else None
    p = np.empty(n) if want_pdf else None
    for start in range(0, n, DIRECTIONS_PER_CHUNK):
        sl = slice(start, start + DIRECTIONS_PER_CHUNK)
        chunk = raw.rows(sl)
        fc, pc = _terms(
            chunk, _LobeMajor.of(chunk), wi_f[sl], wo_f[sl], want_f=want_f, want_pdf=want_pdf
        )
        if f is not None:
            f[sl] = fc
        if p is not None:
            p[sl] = pc
    return (
        None if f is None else f.reshape(batch + f.shape[-1:]),
        None if p is None else p.reshape(batch),
    )


# ----------------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------------


def evaluate(lobes: Lobes, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """The BRDF f(wi, wo) of the lobe mixture, without cosines.

    Lobe j contributes ``e_j D_aj(h_j) G1(w_j) G1(wo) / (4 mu_i mu_o)``, divided by
    ``E_ss(mu_i, a_j) = tables.gd(mu_i, a_j)`` when ``lobes.normalized`` (TM6: lobe j then
    integrates, as ``f cos(theta_o)`` over the hemisphere, to ``e_j``) and not divided otherwise
    (Belcour 2018). If ``lobes.top`` is set, lobe 0 is replaced by the exact top-interface BRDF
    ``[e_0 != 0] F(wi.h; eta, kappa) D_alpha(h) G1(wi) G1(wo) / (4 mu_i mu_o)``, h =
    normalize(wi + wo), with the interface's own alpha (per channel: a channel with e_0 = 0 gets 0).

    Parameters
    ----------
    lobes : Lobes
        Mixture with batch shape ``B``: energy (B..., L, C), alpha (B..., L).
    wi, wo : (..., 3) array_like
        Incident and outgoing unit directions, pointing away from the surface. Their batch shapes
        broadcast with ``B``.

    Returns
    -------
    (..., C) ndarray
        f in 1/sr; 0 where ``wi.z <= 0`` or ``wo.z <= 0`` (below 1e-7: grazing).

    Notes
    -----
    ``mu_i`` is taken from ``wi`` (not from ``lobes.cos_theta_i``); pass the ``wi`` the lobes were
    computed for. NaN in a direction propagates to NaN in its result (no warning). Work is done in
    chunks of :data:`DIRECTIONS_PER_CHUNK` directions, so memory stays bounded for any batch size.

    Examples
    --------
    >>> import numpy as np
    >>> from tm_core.lobes import Lobes
    >>> lobes = Lobes(cos_theta_i=np.array(1.0), energy=np.array([[0.5, 0.5, 0.5]]),
    ...               alpha=np.array([0.3]), retro=np.array([False]), flux=("primary",),
    ...               component=np.array([0]))
    >>> f = evaluate(lobes, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]))
    >>> f.shape
    (3,)
    >>> bool(f[0] > 0)
    True
    """
    wi, wo = _check_dirs("wi", wi), _check_dirs("wo", wo)
    f, _ = _chunked(lobes, wi, wo, want_f=True, want_pdf=False)
    assert f is not None
    return f


def pdf(lobes: Lobes, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """Solid-angle density of :func:`sample`: the weighted mixture of the lobes' VNDF densities.

    ``p(wo) = sum_j w_j p_j(wo) / sum_j w_j`` with ``w_j`` the channel mean of ``e_j`` and
    ``p_j = G1(w_j) D_aj(h_j) / (4 mu_i) / upper_fraction(mu_i, a_j)``: the density of
    ``reflect(w_j, h)``, h drawn from the visible normals of D_aj seen from w_j
    (:func:`tm_core.kernels.ggx.reflection_pdf`), conditioned on ``wo.z > 0``. Each p_j, and hence
    the mixture, integrates to 1 over the upper hemisphere. Lobe 0 of a mixture with a ``top`` is
    sampled with its fitted ``alpha[..., 0]``, not the interface's alpha (unbiased all the same:
    docs/kernels.md#the-lobe-mixture-bsdf).

    Parameters
    ----------
    lobes : Lobes
        Mixture with batch shape ``B``.
    wi, wo : (..., 3) array_like
        Unit directions pointing away from the surface; batch shapes broadcast with ``B``.

    Returns
    -------
    (...) ndarray
        Density in 1/sr; 0 below the horizon and where every lobe weight is 0.
    """
    wi, wo = _check_dirs("wi", wi), _check_dirs("wo", wo)
    _, p = _chunked(lobes, wi, wo, want_f=False, want_pdf=True)
    assert p is not None
    return p


def albedo(lobes: Lobes) -> np.ndarray:
    """Directional albedo, the integral of ``f cos(theta_o)`` over the upper hemisphere.

    ``sum_j e_j`` for a normalised mixture, ``sum_j e_j E_ss(mu_i, a_j)`` otherwise, with
    ``mu_i = lobes.cos_theta_i``. With a ``top`` lobe, lobe 0 contributes its exact integral
    ``[e_0 != 0] FGD(mu_i, top.alpha, top.eta, top.kappa)`` (``tables.fgd``) instead.

    Parameters
    ----------
    lobes : Lobes
        energy (..., L, C), alpha (..., L), cos_theta_i (...).

    Returns
    -------
    (..., C) ndarray
    """
    mu = np.asarray(lobes.cos_theta_i, dtype=float)
    e = np.asarray(lobes.energy, dtype=float)
    if lobes.normalized:
        per_lobe = e
    else:
        mu_l = np.broadcast_to(mu[..., None], lobes.alpha.shape)
        per_lobe = e * _gd(mu_l, lobes.alpha)[..., None]
    if lobes.top is None:
        return per_lobe.sum(axis=-2)
    top = lobes.top
    fgd = np.asarray(
        _tables().fgd(mu[..., None], top.alpha, np.asarray(top.eta), np.asarray(top.kappa)),
        dtype=float,
    )
    top_albedo = np.where(e[..., 0, :] != 0, fgd, 0.0)
    return per_lobe[..., 1:, :].sum(axis=-2) + top_albedo


# ----------------------------------------------------------------------------------------------
# Sampling
# ----------------------------------------------------------------------------------------------

def _rehash_uniforms(u: np.ndarray, attempt: int) -> tuple[np.ndarray, np.ndarray]:
    """Two fresh uniforms in [0, 1) per row of ``u`` (N, 3) for redraw number ``attempt``.

    A hash chain over the IEEE bit patterns of the three uniforms and the attempt number:
    deterministic in ``u``, and pseudo-independent of ``u`` and of the other attempts.
    """
    bits = np.ascontiguousarray(u, dtype=np.float64).view(np.uint64)  # (N, 3)
    key = splitmix64(np.full(bits.shape[0], attempt, dtype=np.uint64))
    for k in range(3):
        key = splitmix64(key ^ bits[:, k])
    r1 = splitmix64(key ^ np.uint64(1))
    r2 = splitmix64(key ^ np.uint64(2))
    return unit_interval(r1), unit_interval(r2)


def _sample_rows(
    raw: _Raw, wi: np.ndarray, u: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`sample` on one chunk: raw (n, L, C), wi (n, 3), u (n, 3)."""
    lm = _LobeMajor.of(raw)
    n_lobes, n = lm.alpha.shape
    # Pick a lobe: the first j whose cumulative weight exceeds u0 * total (zero-weight lobes are
    # never picked, since their cumulative weight equals their predecessor's).
    cdf = np.cumsum(lm.weight, axis=0)  # (L, n)
    total = cdf[-1]
    lobe = np.minimum(np.sum(cdf <= u[:, 0] * total, axis=0), n_lobes - 1)
    valid = (total > 0) & (wi[:, 2] > GRAZING_COS)

    cols = np.arange(n)
    alpha_j = lm.alpha[lobe, cols]
    if raw.centre is None:
        wj = np.where(raw.retro[lobe][:, None], wi * np.array([-1.0, -1.0, 1.0]), wi)
    else:
        k = raw.centre[lobe]  # each sample's lobe centre, (n,)
        sxy2 = wi[:, 0] * wi[:, 0] + wi[:, 1] * wi[:, 1]
        zj = np.maximum(np.sqrt(np.maximum(1.0 - k * k * sxy2, 0.0)), GRAZING_COS)
        wj = np.stack([k * wi[:, 0], k * wi[:, 1], zj], axis=-1)

    wo = np.zeros((n, 3))
    pending = np.flatnonzero(valid)
    u1, u2 = u[pending, 1], u[pending, 2]
    for attempt in range(MAX_ATTEMPTS):
        if pending.size == 0:
            break
        w_new = reflect(wj[pending], sample_vndf(wj[pending], alpha_j[pending], u1, u2))
        up = w_new[:, 2] > 0
        wo[pending[up]] = w_new[up]
        pending = pending[~up]
        u1, u2 = _rehash_uniforms(u[pending], attempt)
    valid[pending] = False  # exhausted MAX_ATTEMPTS (probability <= 2**-64 per sample)

    f, p = _terms(raw, lm, wi, wo, want_f=True, want_pdf=True)
    assert f is not None and p is not None
    good = valid & (p > 0)
    weight = np.where(good[:, None], f * (wo[:, 2] / np.where(good, p, 1.0))[:, None], 0.0)
    wo[~good] = 0.0
    return wo, weight, np.where(good, p, 0.0), np.where(good, lobe, -1)


def sample(lobes: Lobes, wi: np.ndarray, u: np.ndarray) -> LobeSample:
    """Importance-sample outgoing directions from the lobe mixture.

    ``u[..., 0]`` picks lobe j with probability ``w_j / sum w`` (w_j the channel mean of ``e_j``);
    ``u[..., 1:]`` draw a visible normal h of ``D_aj`` seen from the proxy ``w_j``
    (:func:`tm_core.kernels.ggx.sample_vndf`) and ``wo = reflect(w_j, h)``. A draw below the horizon
    is rejected and redrawn from the same lobe with fresh uniforms hashed deterministically from the
    bits of ``u`` and the attempt number, up to :data:`MAX_ATTEMPTS` draws, so the density of ``wo``
    is exactly :func:`pdf` (each lobe's VNDF density conditioned on the upper hemisphere).

    Parameters
    ----------
    lobes : Lobes
        Mixture with batch shape ``B``.
    wi : (..., 3) array_like
        Incident unit directions (z > 0), pointing away from the surface.
    u : (..., 3) array_like
        Uniforms in [0, 1) (not checked). Batch shapes of ``lobes``, ``wi`` and ``u`` broadcast.

    Returns
    -------
    LobeSample
        ``wo`` (..., 3), ``weight = evaluate * wo.z / pdf`` (..., C), ``pdf`` (...), ``lobe`` (...).
        Failed samples (``wi.z <= 0``, all weights 0, or :data:`MAX_ATTEMPTS` draws below the
        horizon) have ``wo = 0``, ``weight = 0``, ``pdf = 0`` and ``lobe = -1``.

    Notes
    -----
    Deterministic: the same ``u`` gives the same samples, whatever the batch it is part of.
    """
    wi, u = _check_dirs("wi", wi), _check_dirs("u", u)
    batch = np.broadcast_shapes(lobes.energy.shape[:-2], wi.shape[:-1], u.shape[:-1])
    n = int(np.prod(batch, dtype=np.int64))
    flat = _Raw.of(lobes, batch)
    wi_f = np.broadcast_to(wi, batch + (3,)).reshape(n, 3)
    u_f = np.broadcast_to(u, batch + (3,)).reshape(n, 3)
    wo = np.empty((n, 3))
    weight = np.empty((n, flat.energy.shape[-1]))
    p = np.empty(n)
    lobe = np.empty(n, dtype=np.intp)
    for start in range(0, n, DIRECTIONS_PER_CHUNK):
        sl = slice(start, start + DIRECTIONS_PER_CHUNK)
        wo[sl], weight[sl], p[sl], lobe[sl] = _sample_rows(flat.rows(sl), wi_f[sl], u_f[sl])
    return LobeSample(
        wo=wo.reshape(batch + (3,)),
        weight=weight.reshape(batch + weight.shape[-1:]),
        pdf=p.reshape(batch),
        lobe=lobe.reshape(batch),
    )
