"""The six-flux transfer-matrix model TM6 (Randrianandrasana et al. 2021), faithful mode.

(Over 600 lines: TM6's five steps and the typed factors they pass on, which tmx builds on, in the
order of ``docs/tm6.md``.)

Entry point: :func:`stack_to_lobes` (``model="tm6"`` in :mod:`tm_core.api`). :func:`tm6_result`
returns the same lobes plus the intermediate quantities (per-lobe asymmetries, cumulative
reflectances, component factors) for tests and diagnostics.

The algorithm, in the order of ``docs/tm6.md`` § What is computed:

1. mean-direction cosines down the stack (Snell, clamped past the critical angle);
2. transfer factors of each component: interfaces and the conductor from FGD, media from the
   two-flux closed forms (:func:`tm_core.models.transfer.medium_slab`);
3. first-order asymmetry corrections and TIR (:func:`component_factors`);
4. the operators of every component and the cumulative reflectances of every partial stack,
   computed by adding (star products of the scattering operators,
   :func:`tm_core.models.transfer.star`), which gives the transfer-matrix values without their
   loss of precision for thick layers;
5. lobes from the differences of successive cumulative reflectances
   (:mod:`tm_core.models.common`).

Everything is vectorised over the incident cosines (flattened to ``N``) and the channels ``C``;
the only Python loops run over components. The factors are public (:class:`InterfaceFactors`,
:class:`MediumFactors`, :class:`ConductorFactors`, :func:`component_factors`): tmx's four-class
model is built on them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np

from tm_core.kernels.hg import backscatter_fraction_fit, ggx_to_hg, hg_to_ggx, refract_asymmetry
from tm_core.lobes import FLUXES, Lobes
from tm_core.models import transfer
from tm_core.models.common import (
    DIRECTION_BLOCK,
    FgdFn,
    Slot,
    TirFn,
    bounded_stack,
    lobe_asymmetry,
    lobe_slots,
    make_lobes,
    ratio,
    supported_components,
    tables_or_default,
    top_lobe,
)
from tm_core.stack import Component, Stack

__all__ = [
    "MU_T_MIN",
    "RATIO_EPS",
    "RHO_MAX",
    "TM6_MAPS",
    "T_MIN",
    "AsymmetryMaps",
    "ConductorFactors",
    "EffectiveAsymmetries",
    "Factors",
    "InterfaceEnergies",
    "InterfaceFactors",
    "MediumDiagnostics",
    "MediumFactors",
    "NullFactors",
    "Running",
    "TM6Result",
    "TwoFluxBlock",
    "below",
    "component_factors",
    "media_g_tf",
    "refracted_cos",
    "stack_to_lobes",
    "tm6_result",
]

#: Smallest refracted mean-direction cosine. Past the critical angle (eta < 1) Snell has no
#: solution; the mean direction is then taken as grazing (``docs/tm6.md`` § Mean cosines).
#: 1e-3 is ~89.94 degrees: a medium below is then ~1000x thicker along the path, and s_dn stays
#: finite.
MU_T_MIN = 1e-3
#: Interface transmittances are floored here (and r = 1 - t). A perfectly opaque interface
#: (t = 0, r' = 1: smooth TIR, FGD = 1 at grazing) over a perfect reflector is a 0/0 trap
#: (1 - r' rho = 0 in the adding denominators); the floor keeps them >= 1e-9 and changes
#: reflectances by <= ~1e-9.
T_MIN = 1e-9
#: Substrate reflectances are capped here, for the same reason (a slab with R_b rounding to 1).
RHO_MAX = 1.0 - 1e-12
#: Denominators of asymmetry ratios at or below this count as 0 (:func:`common.ratio`): the
#: refraction map can raise a vanishing asymmetry to a finite one, so A_jRT / A_jR of two
#: underflowing values would overflow (alpha(g) = 1 long before).
RATIO_EPS = 1e-12
#: g-weighted reflectances beyond this multiple of the energy are numerical garbage (_sane).
RG_BOUND = 1e3


def refracted_cos(mu: np.ndarray, eta: float) -> np.ndarray:
    """Cosine of the Snell-refracted mean direction, ``sqrt(1 - (1 - mu^2)/eta^2)``.

    Parameters
    ----------
    mu : (...) ndarray   incident cosine above the interface, (0, 1]
    eta : float          relative index n_below / n_above (> 0)

    Returns
    -------
    (...) ndarray in [MU_T_MIN, 1]; :data:`MU_T_MIN` past the critical angle.
    """
    c2 = 1.0 - (1.0 - mu * mu) / (eta * eta)
    return np.sqrt(np.maximum(c2, MU_T_MIN * MU_T_MIN))


@dataclass(frozen=True)
class AsymmetryMaps:
    """The maps between GGX roughness, lobe asymmetry and refraction used by
    :func:`component_factors`: ``g_of_alpha`` (the asymmetry of a microfacet lobe),
    ``alpha_of_g`` (its inverse, for the TIR tables), ``refract(g, ratio)`` (the asymmetry after a
    smooth refraction, ratio = n_i / n_j). The defaults are the paper's fits G(alpha), alpha(g), h
    (``docs/tm6.md`` § Fits); ``tm_core.models.tmx`` passes its own (``docs/tmx.md``)."""

    g_of_alpha: Callable[[np.ndarray], np.ndarray] = ggx_to_hg
    alpha_of_g: Callable[[np.ndarray], np.ndarray] = hg_to_ggx
    refract: Callable[[np.ndarray, np.ndarray], np.ndarray] = refract_asymmetry


#: TM6's maps (the paper's fits).
TM6_MAPS = AsymmetryMaps()


# --------------------------------------------------------------------------------------------
# Component factors (steps 1-3), typed per kind of component
# --------------------------------------------------------------------------------------------
class InterfaceEnergies(NamedTuple):
    """The eight energy factors of an interface (N,), in the argument order of
    :func:`tm_core.models.transfer.interface_scattering`: primary reflection and transmission
    from above (r, t) and from below (r_up, t_up), and the secondary ones (``s``). After TIR and
    the floor :data:`T_MIN`; r + t = 1 for each pair."""

    r: np.ndarray
    t: np.ndarray
    r_up: np.ndarray
    t_up: np.ndarray
    rs: np.ndarray
    ts: np.ndarray
    rs_up: np.ndarray
    ts_up: np.ndarray


class EffectiveAsymmetries(NamedTuple):
    """The effective transmission asymmetries of an interface (N,) after the first-order
    corrections (``docs/tm6.md`` § Asymmetry corrections): t = A_j / A, t_up = A_jRT / A_jR and the
    secondary ts, ts_up from A_s."""

    t: np.ndarray
    t_up: np.ndarray
    ts: np.ndarray
    ts_up: np.ndarray


class Running(NamedTuple):
    """Running first-order asymmetries (N,) at an interface (``docs/tm6.md`` § Asymmetry
    corrections): of the primary lobe arriving from above (A) and of the secondary (A_s), and of
    the lobes coming back up after the next reflecting component (A_jR, As_jR)."""

    A: np.ndarray
    A_s: np.ndarray
    A_jR: np.ndarray
    As_jR: np.ndarray


class TwoFluxBlock(NamedTuple):
    """The (U_dn = (P+F)_dn, B_up) two-flux block [[a, b], [c, d]] of a slab, stored times
    exp(-log_scale), entries (2, C, N) (axis 0: energy, g-weighted)."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    log_scale: np.ndarray


class MediumDiagnostics(NamedTuple):
    """A slab's two-flux factors (N, C) (``docs/tm6.md`` § Media): unscattered transmission
    T_p, back reflection R_b, forward transmission T_f, and the g-weighted R_b, T_f."""

    T_p: np.ndarray
    R_b: np.ndarray
    T_f: np.ndarray
    R_b_g: np.ndarray
    T_f_g: np.ndarray


@dataclass(frozen=True, eq=False)
class NullFactors:
    """A no-component (index-matched interface, zero-thickness medium): nothing happens."""

    kind: str
    mu: np.ndarray  # (N,) mean cosine above
    null: ClassVar[bool] = True
    reflecting: ClassVar[bool] = False


@dataclass(frozen=True, eq=False)
class InterfaceFactors:
    """A dielectric interface for the flat batch (N,); its operators are achromatic.

    ``mu`` the mean cosine above, ``mu_t`` below (:func:`refracted_cos`), ``eta`` the channel
    mean relative index; ``g_r`` = G(alpha), ``g_t``, ``g_t_up`` the raw transmission
    asymmetries; ``e`` the energies after TIR, ``g`` the effective asymmetries, ``running`` the
    asymmetries they came from; ``S`` the scattering form, ``M`` the transfer matrix (only with
    ``keep``, for diagnostics).
    """

    mu: np.ndarray
    eta: float
    mu_t: np.ndarray
    g_r: np.ndarray
    g_t: np.ndarray
    g_t_up: np.ndarray
    e: InterfaceEnergies
    g: EffectiveAsymmetries
    running: Running
    S: transfer.Scattering
    M: transfer.BlockMatrix | None = None
    kind: ClassVar[str] = "interface"
    null: ClassVar[bool] = False
    reflecting: ClassVar[bool] = True


@dataclass(frozen=True, eq=False)
class MediumFactors:
    """A homogeneous slab for the flat batch (N,): ``mu`` the mean cosine inside, ``km`` its
    two-flux block (for :func:`media_g_tf`), ``S`` its scattering form; with ``keep`` also ``M``
    (transfer matrix) and ``diag``."""

    mu: np.ndarray
    km: TwoFluxBlock
    S: transfer.Scattering
    M: transfer.BlockMatrix | None = None
    diag: MediumDiagnostics | None = None
    kind: ClassVar[str] = "medium"
    null: ClassVar[bool] = False
    reflecting: ClassVar[bool] = False


@dataclass(frozen=True, eq=False)
class ConductorFactors:
    """The conductor base for the flat batch (N,): ``rho`` (N, C) = FGD (capped at
    :data:`RHO_MAX`), ``rho2`` (2, C, N) = (rho, rho g_c), ``g_r`` (N,) = G(alpha)."""

    mu: np.ndarray
    rho: np.ndarray
    rho2: np.ndarray
    g_r: np.ndarray
    kind: ClassVar[str] = "conductor"
    null: ClassVar[bool] = False
    reflecting: ClassVar[bool] = True


#: The factors of one component.
Factors = NullFactors | InterfaceFactors | MediumFactors | ConductorFactors


@dataclass(frozen=True, eq=False)
class _Geometry:
    """Step 1-2 of an interface, before the corrections of step 3 (which need what is below)."""

    comp: Component
    mu: np.ndarray
    eta: float
    mu_t: np.ndarray
    r: np.ndarray  # FGD, clipped to [0, 1]
    g_r: np.ndarray
    g_t: np.ndarray
    g_t_up: np.ndarray
    null: ClassVar[bool] = False
    reflecting: ClassVar[bool] = True


def _geometry(comp: Component, mu: np.ndarray, fgd: FgdFn, maps: AsymmetryMaps) -> _Geometry:
    eta = float(np.mean(comp.eta))  # the release takes the channel mean for dielectrics
    mu_t = refracted_cos(mu, eta)
    r = np.asarray(fgd(mu, np.asarray(comp.alpha), np.asarray(eta), np.asarray(0.0)))
    r = np.minimum(np.maximum(np.broadcast_to(r, mu.shape), 0.0), 1.0)
    s_dn = np.abs(mu / eta - mu_t) / mu_t
    s_up = np.abs(mu - eta * mu_t) / mu
    return _Geometry(
        comp, mu, eta, mu_t, r,
        g_r=np.full(mu.shape, float(maps.g_of_alpha(np.asarray(comp.alpha)))),
        g_t=maps.g_of_alpha(0.5 * s_dn * comp.alpha),
        g_t_up=maps.g_of_alpha(0.5 * s_up * comp.alpha),
    )


def _medium(comp: Component, mu: np.ndarray, keep: bool) -> MediumFactors:
    ss, sa, g = comp.sigma_s[:, None], comp.sigma_a[:, None], comp.g  # (C, 1)
    tau = comp.thickness / mu  # (N,): path length along the mean direction
    sb = ss * backscatter_fraction_fit(np.asarray(g))  # hemispheres about the propagation direction
    sf = ss - sb
    st = ss + sa
    # Energy (a, b) and asymmetry (a_g, b_g) two-flux coefficients, fused on axis 0: (2, C, 1).
    a = np.stack([st - sf, st - sf * g])
    b = np.stack([sb, -sb * g])
    slab = transfer.medium_slab(a, b, tau)
    _, _, q, dn, gt = slab  # (2, C, N)
    # The (U_dn, B_up) block [[a_M, -b_M], [b_M, d_M]] of the slab stored times exp(-gamma tau):
    # combined over consecutive media by media_g_tf.
    bq = b * q
    km = TwoFluxBlock(dn, -bq, bq, (np.exp(-2.0 * gt) - bq * bq) / dn, gt)
    t_p = np.exp(-st * tau)  # (C, N), the same for the g-weighted matrix (primary g = 1)
    S = transfer.medium_scattering(t_p, bq / dn, np.exp(-gt) / dn)
    if not keep:
        return MediumFactors(mu, km, S)
    r_b, t_f = b * q / dn, np.exp(-gt) / dn
    diag = MediumDiagnostics(np.exp(-st * tau).T, r_b[0].T, t_f[0].T, r_b[1].T, t_f[1].T)
    return MediumFactors(mu, km, S, transfer.medium_matrix(st[None], a, b, tau, slab), diag)


def _conductor(comp: Component, mu: np.ndarray, n_ch: int, fgd: FgdFn,
               maps: AsymmetryMaps) -> ConductorFactors:
    rho = fgd(mu[None, :], np.asarray(comp.alpha), comp.eta[:, None], comp.kappa[:, None])
    rho = np.minimum(np.maximum(np.broadcast_to(rho, (n_ch, mu.size)), 0.0), RHO_MAX)  # (C, N)
    g_c = float(maps.g_of_alpha(np.asarray(comp.alpha)))
    return ConductorFactors(mu, rho.T, np.stack([rho, rho * g_c]), np.full(mu.shape, g_c))


def media_g_tf(media: list[MediumFactors], shape: tuple[int, ...]) -> np.ndarray:
    """g_Tf = (T_f g) / T_f of the consecutive media between two reflecting components (N,).

    The media are composed as one two-flux slab (the product of their (U_dn, B_up) blocks), so
    splitting a medium in two changes nothing (a plain product of per-medium g_Tf differs from
    it by ~1e-4; ``docs/tm6.md`` § Asymmetry corrections). Channel average of the per-channel
    ratios. No media: 1.
    """
    if not media:
        return np.ones(shape)
    a, b, c, d, k = media[0].km
    for f in media[1:]:
        e, f_, g, h, k2 = f.km
        a, b, c, d = a * e + b * g, a * f_ + b * h, c * e + d * g, c * f_ + d * h
        k = k + k2
        # renormalise (a >= 1/2 grows at most like prod(1 + a tau))
        s = np.abs(a)
        a, b, c, d, k = a / s, b / s, c / s, d / s, k + np.log(s)
    # T = exp(-k) / a for energy (axis 0 index 0) and g (index 1), formed in logs: both can
    # underflow. |T_f g| <= T_f (HG path weights |g|^n <= 1), so the log is <= 0 up to rounding.
    log_ratio = np.minimum(k[0] - k[1] + np.log(a[0] / a[1]), 0.0)  # (C, N)
    return np.mean(np.exp(log_ratio), axis=0)


def below(facs: list, k: int) -> tuple[list[MediumFactors], int]:
    """The non-null media between component ``k`` and the next reflecting component below it
    (an interface or the conductor), and the index of that component."""
    j = k + 1
    media = []
    while not facs[j].reflecting:
        if isinstance(facs[j], MediumFactors):
            media.append(facs[j])
        j += 1
    return media, j


def _running(geo: _Geometry, A: np.ndarray, A_s: np.ndarray, g_media: np.ndarray,
             g_next: np.ndarray, maps: AsymmetryMaps
             ) -> tuple[Running, EffectiveAsymmetries, np.ndarray, np.ndarray]:
    """Step 3a: the first-order asymmetries at an interface and its effective transmission
    asymmetries; also A_j, As_j, the running asymmetries below it."""
    down, up = np.asarray(1.0 / geo.eta), np.asarray(geo.eta)  # n_i / n_j of each crossing
    A_j = maps.refract(A, down) * geo.g_t
    A_jR = A_j * g_next
    A_jRT = maps.refract(A_jR, up) * geo.g_t_up
    As_j = maps.refract(A_s, down) * geo.g_t
    As_jR = As_j * g_media * g_next * g_media
    As_jRT = maps.refract(As_jR, up) * geo.g_t_up
    eff = EffectiveAsymmetries(
        t=ratio(A_j, A, RATIO_EPS),
        t_up=ratio(A_jRT, A_jR, RATIO_EPS),
        ts=ratio(As_j, A_s, RATIO_EPS),
        ts_up=ratio(As_jRT, As_jR, RATIO_EPS),
    )
    return Running(A, A_s, A_jR, As_jR), eff, A_j, As_j


def _moved(r: np.ndarray, t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(r, t) after the fraction x of t is reflected instead."""
    return r + x * t, t - x * t


def _floored(pair: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(r, t) with t floored at T_MIN and r = 1 - t: no perfectly opaque interface."""
    t = np.maximum(pair[1], T_MIN)
    return 1.0 - t, t


def _tir(geo: _Geometry, run: Running, tir: TirFn, maps: AsymmetryMaps) -> InterfaceEnergies:
    """Step 3b: TIR moves x t from transmission to reflection, for the lobes going down into a
    rarer medium (eta < 1, at the spreads of A, A_s) or coming back up from a denser one (at mu_t
    and the spreads of A_jR, As_jR); then the floor T_MIN, r = 1 - t."""
    r = geo.r
    t = 1.0 - r
    down = up = down_s = up_s = (r, t)
    if geo.eta < 1.0:
        a_in = maps.alpha_of_g(np.concatenate([run.A, run.A_s]))
        x = tir(np.concatenate([geo.mu, geo.mu]), a_in, np.asarray(geo.eta))
        x = np.minimum(np.maximum(np.asarray(x).reshape(2, -1), 0.0), 1.0)
        down, down_s = _moved(r, t, x[0]), _moved(r, t, x[1])
    else:
        x = tir(
            np.concatenate([geo.mu_t, geo.mu_t]),
            maps.alpha_of_g(np.concatenate([run.A_jR, run.As_jR])),
            np.asarray(1.0 / geo.eta),
        )
        x = np.minimum(np.maximum(np.asarray(x).reshape(2, -1), 0.0), 1.0)
        up, up_s = _moved(r, t, x[0]), _moved(r, t, x[1])
    return InterfaceEnergies(*_floored(down), *_floored(up), *_floored(down_s), *_floored(up_s))


def _interface(geo: _Geometry, run: Running, eff: EffectiveAsymmetries, tir: TirFn,
               maps: AsymmetryMaps, keep: bool) -> InterfaceFactors:
    e = _tir(geo, run, tir, maps)
    # (2, 1, N): (energy, g-weighted) factors; interfaces are achromatic.
    g_of = (geo.g_r, eff.t, geo.g_r, eff.t_up, geo.g_r, eff.ts, geo.g_r, eff.ts_up)
    fused = [np.stack([x, x * g])[:, None, :] for x, g in zip(e, g_of, strict=True)]
    S = transfer.interface_scattering(*fused)
    M = transfer.interface_matrix(*fused) if keep else None
    return InterfaceFactors(geo.mu, geo.eta, geo.mu_t, geo.g_r, geo.g_t, geo.g_t_up, e, eff, run,
                            S, M)


def component_factors(
    comps: list[Component], mu0: np.ndarray, n_ch: int, fgd: FgdFn, tir: TirFn, keep: bool,
    maps: AsymmetryMaps | None = None,
) -> list[Factors]:
    """Steps 1-3 for a flat batch of incident cosines ``mu0`` (N,): mean cosines down the stack,
    the factors of every component and their operators (``keep``: also the transfer matrices and
    a medium's diagnostics). ``maps`` are the roughness / asymmetry maps (default
    :data:`TM6_MAPS`; ``tm_core.models.tmx`` passes its own)."""
    maps = TM6_MAPS if maps is None else maps
    # 1-2. Mean-direction cosines and component factors.
    first: list[Factors | _Geometry] = []
    mu = mu0
    for comp in comps:
        if comp.is_null:
            first.append(NullFactors(comp.kind, mu))
        elif comp.kind == "interface":
            geo = _geometry(comp, mu, fgd, maps)
            first.append(geo)
            mu = geo.mu_t
        elif comp.kind == "medium":
            first.append(_medium(comp, mu, keep))
        else:
            first.append(_conductor(comp, mu, n_ch, fgd, maps))
    # 3. First-order asymmetry corrections and TIR, top down.
    facs: list[Factors] = []
    A = np.ones_like(mu0)
    A_s = np.ones_like(mu0)
    for k, f in enumerate(first):
        if not isinstance(f, _Geometry):
            facs.append(f)
            continue
        media, j = below(first, k)
        nxt = first[j]
        assert isinstance(nxt, InterfaceFactors | ConductorFactors | _Geometry)
        run, eff, A, A_s = _running(f, A, A_s, media_g_tf(media, mu0.shape), nxt.g_r, maps)
        facs.append(_interface(f, run, eff, tir, maps, keep))
    return facs


# --------------------------------------------------------------------------------------------
# Cumulative reflectances and lobes (steps 4-5)
# --------------------------------------------------------------------------------------------
def _sane(R: tuple[np.ndarray | float, ...], shape: tuple[int, ...]) -> tuple[np.ndarray, ...]:
    """Sanitise the g-weighted reflectances RG (axis 0 index 1) of a fused extraction.

    The g-weighted operators are not bounded by 1 (the h() narrowing at eta < 1 interfaces gives
    effective asymmetries > 1, and thick g < 0 slabs have g-weighted gains above their primary
    decay), so in extreme stacks the multiple-reflection factors 1 / (1 - k) of the g half can
    blow up. A safety net: non-finite RG become 0 and |RG| is bounded by RG_BOUND * R (faithful
    values satisfy |RG| <~ R, so only garbage is touched). The energy half is returned unchanged.
    """
    out = []
    for r in R:
        r = np.broadcast_to(r, shape)
        bound = RG_BOUND * np.abs(r[0])
        ok = np.abs(r[1]) <= bound  # False for NaN too
        if not ok.all():  # rare: copy and repair
            r = np.array(r, dtype=float)
            g = np.where(np.isfinite(r[1]), r[1], 0.0)
            r[1] = np.clip(g, -bound, bound)
        out.append(r)
    return tuple(out)


def _deltas(
    facs: list[Factors], slots: list[Slot], n: int, n_ch: int, keep: bool
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """Step 4: cumulative reflectances and their differences per lobe slot.

    Returns dR, dRG (L, C, n) (batch last) and, if ``keep``, the cumulative (R, RG) per component
    (n, 3, C).
    """
    where: dict[Slot, int] = {s: i for i, s in enumerate(slots)}
    D = np.zeros((len(slots), 2, n_ch, n))  # (slot, energy|g, C, n)
    zero = np.zeros((2, 1, n))
    prev: tuple[np.ndarray, ...] = (zero, zero, zero)
    S: transfer.Scattering | None = None
    shape = (2, n_ch, n)
    cum_R: list[np.ndarray] = []
    cum_RG: list[np.ndarray] = []
    for k, f in enumerate(facs):
        # Cumulative reflectances by adding (star products of the scattering form of the
        # component matrices): the same numbers as the transfer-matrix extraction, but without
        # its loss of precision for optically thick layers over trapping interfaces
        # (docs/tm6.md § Transfer form and scattering form).
        if isinstance(f, NullFactors):
            R = prev  # no component: the lobes stay zero
        elif isinstance(f, ConductorFactors):
            rho2 = f.rho2  # substrate rho (energy), rho g_c (g)
            top: transfer.Op = (
                (rho2, rho2, rho2, None, None) if S is None else transfer.over_substrate(S, rho2))
            R = _sane(transfer.flux_reflectances(top), shape)
        else:
            S = f.S if S is None else transfer.star(S, f.S)
            R = _sane(transfer.flux_reflectances(S.R), shape)
        if not f.null:
            for x in range(3):
                i = where.get((k, x))
                if i is not None:
                    np.subtract(R[x], prev[x], out=D[i])
        if keep:
            full = [np.broadcast_to(v, (2, n_ch, n)) for v in R]
            cum_R.append(np.stack([v[0].T for v in full], axis=-2))
            cum_RG.append(np.stack([v[1].T for v in full], axis=-2))
        prev = R
    return D[:, 0], D[:, 1], cum_R, cum_RG


def tm6_result(
    stack: Stack,
    cos_theta_i: np.ndarray | float,
    *,
    fgd: FgdFn | None = None,
    tir: TirFn | None = None,
) -> TM6Result:
    """TM6 lobes of ``stack`` with the intermediate quantities (see :class:`TM6Result`).

    Same computation as :func:`stack_to_lobes`, in one block, keeping the per-component factors
    (with their transfer matrices) and the cumulative reflectances.

    Parameters
    ----------
    stack : Stack
        Dielectrics and media over one conductor base (a diffuse base raises ``ValueError``).
    cos_theta_i : (...) array_like
        Incident cosines in (0, 1].
    fgd : callable, optional
        ``fgd(mu, alpha, eta, kappa)`` broadcasting, the directional albedo of single-scattering
        GGX reflection with Fresnel. Default :func:`tm_core.kernels.tables.fgd`. Injectable for
        tests.
    tir : callable, optional
        ``tir(mu, alpha, eta)`` with eta < 1, the totally internally reflected fraction of a lobe
        (``docs/tm6.md`` § TIR). Default :func:`tm_core.kernels.tables.tir`.

    Returns
    -------
    TM6Result
    """
    fgd, tir = tables_or_default(fgd, tir)
    comps = supported_components(stack, "tm6")
    mu_in = np.asarray(cos_theta_i, dtype=float)
    mu0 = mu_in.reshape(-1)
    n_ch = stack.n_channels
    facs = component_factors(comps, mu0, n_ch, fgd, tir, keep=True)
    slots = lobe_slots(comps)
    dR, dRG, cum_R, cum_RG = _deltas(facs, slots, mu0.size, n_ch, keep=True)
    g = lobe_asymmetry(dR, dRG).T  # (n, L)
    dR = np.moveaxis(dR, -1, 0)  # (n, L, C)
    energy = np.maximum(dR, 0.0)  # clamped; g uses the unclamped difference (docs/tm6.md § Lobes)
    lobes = make_lobes(mu_in, energy, hg_to_ggx(g), slots, top_lobe(comps, slots[0][0], n_ch))
    batch = mu_in.shape
    return TM6Result(
        lobes=lobes,
        g=g.reshape(*batch, len(slots)),
        delta=dR.reshape(*batch, len(slots), n_ch),
        cumulative=[c.reshape(*batch, 3, n_ch) for c in cum_R],
        cumulative_g=[c.reshape(*batch, 3, n_ch) for c in cum_RG],
        factors=facs,
    )


@dataclass(frozen=True)
class TM6Result:
    """TM6 lobes with their intermediate quantities (batch ``...``, lobes ``L``, channels ``C``).

    lobes : Lobes                  the result of :func:`stack_to_lobes`
    g : (..., L)                   lobe asymmetries (channel average of dRG/dR)
    delta : (..., L, C)            unclamped lobe energies dR (``lobes.energy`` = max(0, delta))
    cumulative : list of (..., 3, C)    per component, (R_P, R_F, R_B) of the partial stack
    cumulative_g : list of (..., 3, C)  the same from the asymmetry matrix
    factors : list of Factors      per-component factors on the flattened batch, for tests
    """

    lobes: Lobes
    g: np.ndarray
    delta: np.ndarray
    cumulative: list[np.ndarray]
    cumulative_g: list[np.ndarray]
    factors: list[Factors]

    def flux_totals(self) -> np.ndarray:
        """(..., 3, C) total energy per flux (P, F, B) over all lobes."""
        e = self.lobes.energy
        return np.stack(
            [e[..., [f == name for f in self.lobes.flux], :].sum(axis=-2) for name in FLUXES],
            axis=-2,
        )


def stack_to_lobes(
    stack: Stack,
    cos_theta_i: np.ndarray,
    *,
    fgd: FgdFn | None = None,
    tir: TirFn | None = None,
) -> Lobes:
    """TM6 GGX lobe mixture of ``stack`` for incident cosines ``cos_theta_i`` (docs/tm6.md).

    Parameters
    ----------
    stack : Stack
        Dielectrics and media over a conductor base, top to bottom.
    cos_theta_i : (...) ndarray
        Incident cosines in (0, 1].
    fgd, tir : callable, optional
        Replacement tables (see :func:`tm6_result`); default :mod:`tm_core.kernels.tables`.

    Returns
    -------
    Lobes
        ``1 + 3 (K - 1)`` lobes for ``K`` components (zero-energy lobes kept for no-components).
        Lobe 0 is the single lobe of the first physical component: its primary reflection (with
        ``top`` = the exact interface BRDF) for an interface or conductor, its back-scatter
        (retro, ``top=None``) for a medium directly under the ambient. Then (P, F, B) for every
        other component in order; B lobes are retro-reflective. ``normalized=True``.

    Raises
    ------
    ValueError
        For a diffuse base.

    Examples
    --------
    >>> import numpy as np
    >>> from tm_core import Conductor, Dielectric, Medium, Stack
    >>> s = Stack((Dielectric(1.5, 0.1), Medium(1.0, 0.755, 0.0, 0.9), Conductor(0.2, 3.0, 0.05)))
    >>> lobes = stack_to_lobes(s, np.array([1.0, 0.5]))
    >>> lobes.energy.shape, lobes.flux[:4]
    ((2, 7, 1), ('primary', 'primary', 'forward', 'backward'))
    """
    fgd, tir = tables_or_default(fgd, tir)
    stack = bounded_stack(stack)  # extreme coefficients as their finite equivalents
    comps = supported_components(stack, "tm6")
    mu_in = np.asarray(cos_theta_i, dtype=float)
    mu0 = mu_in.reshape(-1)
    n, n_ch = mu0.size, stack.n_channels
    slots = lobe_slots(comps)
    energy = np.zeros((n, len(slots), n_ch))
    alpha = np.zeros((n, len(slots)))
    # Blocks of DIRECTION_BLOCK directions, each fully vectorised: the ~100 temporaries of a
    # block then stay in cache (about 3x faster than one pass over 1e5 directions) and peak
    # memory is bounded.
    for lo in range(0, max(n, 1), DIRECTION_BLOCK):
        sl = slice(lo, lo + DIRECTION_BLOCK)
        facs = component_factors(comps, mu0[sl], n_ch, fgd, tir, keep=False)
        dR, dRG, _, _ = _deltas(facs, slots, mu0[sl].size, n_ch, keep=False)
        # energies clamped, the asymmetry from the unclamped dR (docs/tm6.md § Lobes)
        energy[sl] = np.moveaxis(np.maximum(dR, 0.0), -1, 0)
        alpha[sl] = hg_to_ggx(lobe_asymmetry(dR, dRG)).T
    return make_lobes(mu_in, energy, alpha, slots, top_lobe(comps, slots[0][0], n_ch))
