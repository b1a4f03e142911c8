"""The six-flux transfer-matrix model TM6 (Randrianandrasana et al. 2021), faithful mode.

Entry point: :func:`stack_to_lobes` (``model="tm6"`` in :mod:`tm_core.api`). :func:`tm6_result`
returns the same lobes plus the intermediate quantities (per-lobe asymmetries, cumulative
reflectances, component factors) for tests and diagnostics.

The algorithm, in the order of ``docs/tm6.md`` and the spec (``tm6_model.md``):

1. mean-direction cosines down the stack (Snell, clamped past the critical angle, pitfall 4);
2. transfer factors of each component (spec 2.3): interfaces from FGD, the conductor from FGD,
   media from the two-flux closed forms (:func:`tm_core.models.transfer.medium_slab`);
3. first-order asymmetry corrections and TIR (spec 2.4 with errata E4, E10);
4. energy and asymmetry matrices of every component (spec 2.5) and the cumulative reflectances
   of every partial stack (spec 2.6), computed by adding (star products of the equivalent
   scattering operators, :func:`tm_core.models.transfer.star`), which gives the transfer-matrix values
   without their loss of precision for thick layers (``docs/tm6.md``);
5. lobes from the differences of successive cumulative reflectances (spec 2.7).

Everything is vectorised over the incident cosines (flattened to ``N``) and the channels ``C``;
the only Python loops run over components.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tm_core.models import transfer
from tm_core.kernels.hg import backscatter_fraction_fit, ggx_to_hg, hg_to_ggx, refract_asymmetry
from tm_core.lobes import FLUXES, Lobes, TopLobe
from tm_core.stack import Component, Stack

__all__ = ["CHUNK", "MU_T_MIN", "RHO_MAX", "T_MIN", "TM6Result", "refracted_cos", "stack_to_lobes", "tm6_result"]

#: Smallest refracted mean-direction cosine. Past the critical angle (eta < 1) Snell has no
#: solution; the mean direction is then taken as grazing (pitfall 4). 1e-3 is ~89.94 degrees:
#: a medium below is then ~1000x thicker along the path, and s_dn stays finite.
MU_T_MIN = 1e-3
#: Interface transmittances are floored here (and r = 1 - t). A perfectly opaque interface
#: (t = 0, r' = 1: smooth TIR, FGD = 1 at grazing) over a perfect reflector is a 0/0 trap
#: (1 - r' rho = 0 in the adding denominators); the floor keeps them >= 1e-9 and changes
#: reflectances by <= ~1e-9.
T_MIN = 1e-9
#: Substrate reflectances are capped here, for the same reason (a slab with R_b rounding to 1).
RHO_MAX = 1.0 - 1e-12
#: Running asymmetries below this count as 0 in the effective-g ratios (alpha(g) = 1 long before).
RATIO_EPS = 1e-12
#: g-weighted reflectances beyond this multiple of the energy are numerical garbage (_sane).
RG_BOUND = 1e3
#: A lobe's asymmetry averages the per-channel ratios dRG/dR over channels with |dR| above this
#: (a channel without energy has no lobe to describe).
LOBE_EPS = 1e-12
#: Directions per block in :func:`stack_to_lobes` (fits the temporaries in a 1-2 MB cache).
CHUNK = 8192

FgdFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
TirFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def refracted_cos(mu: np.ndarray, eta: float) -> np.ndarray:
    """Cosine of the Snell-refracted mean direction, ``sqrt(1 - (1 - mu^2)/eta^2)`` (spec 2.3).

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


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """num / den, 0 where |den| <= RATIO_EPS (the release's "zero if the denominator is zero",
    spec 2.4, widened to underflowing asymmetries: h() can raise a vanishing g to a finite one,
    so A_jRT / A_jR would overflow)."""
    num, den = np.broadcast_arrays(num, den)
    return np.divide(num, den, out=np.zeros(num.shape), where=np.abs(den) > RATIO_EPS)


@dataclass
class _Factors:
    """Transfer factors of one component for the flat batch (N,): ``e`` (energies) and ``g``
    (asymmetries) hold (N,) arrays for interfaces, (N, C) diagnostics for media and the
    conductor; the matrices hold fused (2, C or 1, N) entries."""

    kind: str
    mu: np.ndarray  # (N,) incident mean cosine in the medium above / inside
    null: bool = False
    # interfaces (scalar over channels): energies and asymmetries, primary and secondary
    eta: float = 1.0
    e: dict[str, np.ndarray] = field(default_factory=dict)
    g: dict[str, np.ndarray] = field(default_factory=dict)
    # The fused matrix (spec 2.5). Internal layout of its entries: (2, C, N) or (2, 1, N), axis 0
    # = (energy matrix, asymmetry matrix), the batch *last* so that NumPy's inner loops run over
    # the long axis even where channels broadcast (a trailing C = 3 axis is ~4x slower).
    M: transfer.BlockMatrix | None = None  # transfer form: built only for diagnostics (keep)
    S: transfer.Scattering | None = None  # scattering form: what the reflectances are computed with


def _medium(comp: Component, mu: np.ndarray, keep: bool) -> _Factors:
    ss, sa, g = comp.sigma_s[:, None], comp.sigma_a[:, None], comp.g  # (C, 1)
    tau = comp.thickness / mu  # (N,): path length along the mean direction
    sb = ss * backscatter_fraction_fit(g)  # hemispheres about the propagation direction
    sf = ss - sb
    st = ss + sa
    # Energy (a, b) and asymmetry (a_g, b_g) two-flux coefficients, fused on axis 0: (2, C, 1).
    a = np.stack([st - sf, st - sf * g])
    b = np.stack([sb, -sb * g])
    st2 = st[None]
    out = _Factors("medium", mu)
    slab = transfer.medium_slab(a, b, tau)
    if keep:
        out.M = transfer.medium_matrix(st2, a, b, tau, slab)
    _, _, q, dn, gt = slab  # (2, C, N)
    if keep:  # diagnostics (spec 2.3 names), (N, C)
        r_b, t_f = b * q / dn, np.exp(-gt) / dn
        out.e = {"T_p": np.exp(-st * tau).T, "R_b": r_b[0].T, "T_f": t_f[0].T}
        out.g = {"R_b": r_b[1].T, "T_f": t_f[1].T}
    # The (U_dn = (P+F)_dn, B_up) two-flux block of the slab, [[a_M, -b_M], [b_M, d_M]] stored
    # times exp(-gamma tau): combined over consecutive media for g_Tf (E10, _media_g_tf).
    bq = b * q
    out.e["km"] = (dn, -bq, bq, (np.exp(-2.0 * gt) - bq * bq) / dn, gt)
    t_p = np.exp(-st * tau)  # (C, N), the same for the g-weighted matrix (primary g = 1)
    out.S = transfer.medium_scattering(t_p, bq / dn, np.exp(-gt) / dn)
    return out


def _media_g_tf(media: list[_Factors], shape: tuple[int, ...]) -> np.ndarray:
    """g_Tf = (T_f g) / T_f of the consecutive media between two reflecting components (N,).

    The media are composed as one two-flux slab (the product of their (U_dn, B_up) blocks), so
    one medium gives the spec's g_Tf(c+1) and splitting a medium changes nothing (errata E10; a
    plain product of per-medium g_Tf differs from it by ~1e-4). Channel average of the
    per-channel ratios (spec 2.3). No media: 1.
    """
    if not media:
        return np.ones(shape)
    a, b, c, d, k = media[0].e["km"]
    for f in media[1:]:
        e, f_, g, h, k2 = f.e["km"]
        a, b, c, d = a * e + b * g, a * f_ + b * h, c * e + d * g, c * f_ + d * h
        k = k + k2
        # renormalise (a >= 1/2 grows at most like prod(1 + a tau))
        s = np.abs(a)
        a, b, c, d, k = a / s, b / s, c / s, d / s, k + np.log(s)
    # T = exp(-k) / a for energy (axis 0 index 0) and g (index 1), formed in logs: both can
    # underflow. |T_f g| <= T_f (HG path weights |g|^n <= 1), so the log is <= 0 up to rounding.
    log_ratio = np.minimum(k[0] - k[1] + np.log(a[0] / a[1]), 0.0)  # (C, N)
    return np.mean(np.exp(log_ratio), axis=0)


def _is_reflecting(f: _Factors) -> bool:
    return f.kind == "conductor" or (f.kind == "interface" and not f.null)


def _slots(facs: list[_Factors]) -> list[tuple[int, int]]:
    """Lobe layout (component, flux index): lobe 0 is the single lobe of the first physical
    component (P for an interface or conductor, B for a lone medium, whose R_P = R_F = 0); then
    (P, F, B) for every other component in order."""
    c0 = next(k for k, f in enumerate(facs) if not f.null)
    x0 = 2 if facs[c0].kind == "medium" else 0
    return [(c0, x0)] + [(k, x) for k in range(len(facs)) if k != c0 for x in range(3)]


def _check(stack: Stack) -> list[Component]:
    comps = stack.components()
    for comp in comps:
        if comp.kind == "diffuse":
            raise ValueError(
                f"layers[{comp.layer}]: a diffuse base is not supported by tm6 (use model='mc')"
            )
    return comps


def _tables(fgd: FgdFn | None, tir: TirFn | None) -> tuple[FgdFn, TirFn]:
    if fgd is None or tir is None:
        from tm_core.kernels import tables

        fgd = tables.fgd if fgd is None else fgd
        tir = tables.tir if tir is None else tir
    return fgd, tir


@dataclass(frozen=True)
class AsymmetryMaps:
    """The maps between GGX roughness, lobe asymmetry and refraction used by :func:`_factors`:
    ``g_of_alpha`` (the asymmetry of a microfacet lobe), ``alpha_of_g`` (its inverse, for the TIR
    tables), ``refract(g, ratio)`` (the asymmetry after a smooth refraction, ratio = n_i / n_j).
    The defaults are the paper's fits G(alpha), alpha(g), h (spec 2.4-2.5); ``tm_core.models.tmx``
    passes its own (docs/tmx.md)."""

    g_of_alpha: Callable[[np.ndarray], np.ndarray] = ggx_to_hg
    alpha_of_g: Callable[[np.ndarray], np.ndarray] = hg_to_ggx
    refract: Callable[[np.ndarray, np.ndarray], np.ndarray] = refract_asymmetry


#: TM6's maps (the paper's fits).
TM6_MAPS = AsymmetryMaps()


def _factors(
    comps: list[Component], mu0: np.ndarray, n_ch: int, fgd: FgdFn, tir: TirFn, keep: bool,
    maps: AsymmetryMaps = TM6_MAPS,
) -> list[_Factors]:
    """Steps 1-3: cosines, component factors and their matrices, for a flat batch (N,)."""
    # 1-2. Mean-direction cosines and component factors (spec 2.3).
    facs: list[_Factors] = []
    mu = mu0
    for comp in comps:
        if comp.kind == "interface":
            eta = float(np.mean(comp.eta))  # the release takes the channel mean for dielectrics
            f = _Factors("interface", mu, null=comp.is_null, eta=eta)
            if not f.null:
                mu_t = refracted_cos(mu, eta)
                r = np.asarray(fgd(mu, np.asarray(comp.alpha), np.asarray(eta), np.asarray(0.0)))
                r = np.minimum(np.maximum(np.broadcast_to(r, mu.shape), 0.0), 1.0)
                s_dn = np.abs(mu / eta - mu_t) / mu_t
                s_up = np.abs(mu - eta * mu_t) / mu
                f.e = {"r": r, "mu_t": mu_t}
                f.g = {
                    "r": np.full(mu.shape, float(maps.g_of_alpha(comp.alpha))),
                    "t": maps.g_of_alpha(0.5 * s_dn * comp.alpha),
                    "t_up": maps.g_of_alpha(0.5 * s_up * comp.alpha),
                }
                mu = mu_t
            facs.append(f)
        elif comp.kind == "medium":
            facs.append(_Factors("medium", mu, null=True) if comp.is_null else _medium(comp, mu, keep))
        else:  # conductor
            f = _Factors("conductor", mu)
            rho = fgd(mu[None, :], np.asarray(comp.alpha), comp.eta[:, None], comp.kappa[:, None])
            rho = np.minimum(np.maximum(np.broadcast_to(rho, (n_ch, mu.size)), 0.0), RHO_MAX)  # (C, N)
            g_c = float(maps.g_of_alpha(comp.alpha))
            f.e = {"rho": rho.T, "rho2": np.stack([rho, rho * g_c])}  # (N, C), (2, C, N)
            f.g = {"r": np.full(mu.shape, g_c)}
            facs.append(f)

    # 3. First-order asymmetry corrections and TIR (spec 2.4, errata E4, E10).
    A = np.ones_like(mu0)
    A_s = np.ones_like(mu0)
    for k, f in enumerate(facs):
        if f.kind != "interface" or f.null:
            continue
        eta, r = f.eta, f.e["r"]
        mu_i, mu_t = f.mu, f.e["mu_t"]
        # E10: the next *reflecting* component below, and the media in between.
        j = k + 1
        media = []
        while not _is_reflecting(facs[j]):
            if facs[j].kind == "medium" and not facs[j].null:
                media.append(facs[j])
            j += 1
        g_media = _media_g_tf(media, mu0.shape)
        g_next = facs[j].g["r"]
        g_t, g_tu = f.g["t"], f.g["t_up"]
        A_j = maps.refract(A, 1.0 / eta) * g_t
        A_jR = A_j * g_next
        A_jRT = maps.refract(A_jR, eta) * g_tu
        As_j = maps.refract(A_s, 1.0 / eta) * g_t
        As_jR = As_j * g_media * g_next * g_media
        As_jRT = maps.refract(As_jR, eta) * g_tu
        f.g.update(
            t_eff=_ratio(A_j, A),
            t_up_eff=_ratio(A_jRT, A_jR),
            ts_eff=_ratio(As_j, A_s),
            ts_up_eff=_ratio(As_jRT, As_jR),
            A=A, A_s=A_s, A_jR=A_jR, As_jR=As_jR,
        )
        t = 1.0 - r
        e = {"r": r, "t": t, "r_up": r, "t_up": t, "rs": r, "ts": t, "rs_up": r, "ts_up": t}
        if eta < 1.0:
            # Going down into a rarer medium: TIR of the incoming lobes (alpha of A, A_s; E4).
            a_in = maps.alpha_of_g(np.concatenate([A, A_s]))
            x = tir(np.concatenate([mu_i, mu_i]), a_in, np.asarray(eta))
            x = np.minimum(np.maximum(np.asarray(x).reshape(2, -1), 0.0), 1.0)
            e["r"], e["t"] = r + x[0] * t, t - x[0] * t
            e["rs"], e["ts"] = r + x[1] * t, t - x[1] * t
        else:
            # Coming back up from the denser layer: TIR of the lobes reflected from below.
            x = tir(
                np.concatenate([mu_t, mu_t]),
                maps.alpha_of_g(np.concatenate([A_jR, As_jR])),
                np.asarray(1.0 / eta),
            )
            x = np.minimum(np.maximum(np.asarray(x).reshape(2, -1), 0.0), 1.0)
            e["r_up"], e["t_up"] = r + x[0] * t, t - x[0] * t
            e["rs_up"], e["ts_up"] = r + x[1] * t, t - x[1] * t
        for name in ("", "_up", "s", "s_up"):  # no perfectly opaque interface (T_MIN), r + t = 1
            e["t" + name] = np.maximum(e["t" + name], T_MIN)
            e["r" + name] = 1.0 - e["t" + name]
        f.e.update(e)
        A, A_s = A_j, As_j
        # (2, 1, N): (energy, g-weighted) factors; interfaces are achromatic.
        gr, gt_ = f.g["r"], {"t": f.g["t_eff"], "ts": f.g["ts_eff"]}
        gt_.update(t_up=f.g["t_up_eff"], ts_up=f.g["ts_up_eff"])
        fused = [np.stack([e[n], e[n] * (gt_[n] if n in gt_ else gr)])[:, None, :] for n in _ORDER]
        f.S = transfer.interface_scattering(*fused)
        if keep:
            f.M = transfer.interface_matrix(*fused)
    return facs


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
    facs: list[_Factors], slots: list[tuple[int, int]], n: int, n_ch: int, keep: bool
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """Step 4: cumulative reflectances (spec 2.5-2.6) and their differences per lobe slot.

    Returns dR, dRG (L, C, n) (batch last) and, if ``keep``, the cumulative (R, RG) per component
    (n, 3, C).
    """
    where: dict[tuple[int, int], int] = {s: i for i, s in enumerate(slots)}
    D = np.zeros((len(slots), 2, n_ch, n))  # (slot, energy|g, C, n)
    zero = np.zeros((2, 1, n))
    prev = (zero, zero, zero)
    S: transfer.Scattering | None = None
    shape = (2, n_ch, n)
    cum_R: list[np.ndarray] = []
    cum_RG: list[np.ndarray] = []
    for k, f in enumerate(facs):
        # Cumulative reflectances by adding (star products of the scattering form of the spec
        # 2.5 matrices): the same numbers as the transfer-matrix extraction of spec 2.6, but
        # without its loss of precision for optically thick layers over trapping interfaces.
        if f.null:
            R = prev  # no component: the lobes stay zero
        elif f.kind == "conductor":
            rho2 = f.e["rho2"]  # substrate rho (energy), rho g_c (g)
            top = transfer.over_substrate(S, rho2) if S is not None else (rho2, rho2, rho2, None, None)
            R = _sane(transfer.flux_reflectances(top), shape)
        else:
            assert f.S is not None  # noqa: S101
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


def _lobe_g(dR: np.ndarray, dRG: np.ndarray) -> np.ndarray:
    """Step 5 (spec 2.7): g = channel mean of dRG/dR over channels with |dR| > LOBE_EPS, else 0.

    dR, dRG : (L, C, n); returns (L, n).
    """
    valid = np.abs(dR) > LOBE_EPS
    n_valid = valid.sum(axis=1)
    g_sum = np.sum(np.where(valid, dRG, 0.0) / np.where(valid, dR, 1.0), axis=1)
    return np.where(n_valid > 0, g_sum / np.maximum(n_valid, 1), 0.0)


def _top(comps: list[Component], facs: list[_Factors], c0: int, n_ch: int) -> TopLobe | None:
    comp0 = comps[c0]
    if comp0.kind == "interface":
        return TopLobe(np.full(n_ch, facs[c0].eta), np.zeros(n_ch), comp0.alpha)
    if comp0.kind == "conductor":
        return TopLobe(comp0.eta.copy(), comp0.kappa.copy(), comp0.alpha)
    return None  # a medium directly under the ambient: no top interface


def _make_lobes(
    mu_in: np.ndarray, energy: np.ndarray, alpha: np.ndarray, slots: list[tuple[int, int]],
    top: TopLobe | None,
) -> Lobes:
    batch, n_l = mu_in.shape, len(slots)
    return Lobes(
        cos_theta_i=mu_in,
        energy=energy.reshape(*batch, n_l, energy.shape[-1]),
        alpha=alpha.reshape(*batch, n_l),
        retro=np.array([x == 2 for _, x in slots]),
        flux=tuple(FLUXES[x] for _, x in slots),
        component=np.array([k for k, _ in slots], dtype=int),
        normalized=True,
        top=top,
    )


def tm6_result(
    stack: Stack,
    cos_theta_i: np.ndarray | float,
    *,
    fgd: FgdFn | None = None,
    tir: TirFn | None = None,
) -> TM6Result:
    """TM6 lobes of ``stack`` with the intermediate quantities (see :class:`TM6Result`).

    Same computation as :func:`stack_to_lobes`, in one block (no chunking), keeping the
    per-component factors and cumulative reflectances.

    Parameters
    ----------
    stack : Stack
        Dielectrics and media over one conductor base (a diffuse base raises ``ValueError``).
    cos_theta_i : (...) array_like
        Incident cosines in (0, 1].
    fgd : callable, optional
        ``fgd(mu, alpha, eta, kappa)`` broadcasting, the directional albedo of single-scattering
        GGX reflection with Fresnel. Default :func:`tm_core.kernels.tables.fgd`. Injectable for tests.
    tir : callable, optional
        ``tir(mu, alpha, eta)`` with eta < 1, the totally internally reflected fraction (TM
        semantics). Default :func:`tm_core.kernels.tables.tir`.

    Returns
    -------
    TM6Result
    """
    fgd, tir = _tables(fgd, tir)
    comps = _check(stack)
    mu_in = np.asarray(cos_theta_i, dtype=float)
    mu0 = mu_in.reshape(-1)
    n_ch = stack.n_channels
    facs = _factors(comps, mu0, n_ch, fgd, tir, keep=True)
    slots = _slots(facs)
    dR, dRG, cum_R, cum_RG = _deltas(facs, slots, mu0.size, n_ch, keep=True)
    g = _lobe_g(dR, dRG).T  # (n, L)
    dR = np.moveaxis(dR, -1, 0)  # (n, L, C)
    energy = np.maximum(dR, 0.0)  # pitfall 9: clamp, but g uses the unclamped difference
    lobes = _make_lobes(mu_in, energy, hg_to_ggx(g), slots, _top(comps, facs, slots[0][0], n_ch))
    batch = mu_in.shape
    return TM6Result(
        lobes=lobes,
        g=g.reshape(*batch, len(slots)),
        delta=dR.reshape(*batch, len(slots), n_ch),
        cumulative=[c.reshape(*batch, 3, n_ch) for c in cum_R],
        cumulative_g=[c.reshape(*batch, 3, n_ch) for c in cum_RG],
        factors=facs,
    )


_ORDER = ("r", "t", "r_up", "t_up", "rs", "ts", "rs_up", "ts_up")


@dataclass(frozen=True)
class TM6Result:
    """TM6 lobes with their intermediate quantities (batch ``...``, lobes ``L``, channels ``C``).

    lobes : Lobes                  the result of :func:`stack_to_lobes`
    g : (..., L)                   lobe asymmetries (channel average of dRG/dR, spec 2.7)
    delta : (..., L, C)            unclamped lobe energies dR (``lobes.energy`` = max(0, delta))
    cumulative : list of (..., 3, C)    per component, (R_P, R_F, R_B) of the partial stack
    cumulative_g : list of (..., 3, C)  the same from the asymmetry matrix
    factors : list                 internal per-component factors (flattened batch), for tests
    """

    lobes: Lobes
    g: np.ndarray
    delta: np.ndarray
    cumulative: list[np.ndarray]
    cumulative_g: list[np.ndarray]
    factors: list[_Factors]

    def flux_totals(self) -> np.ndarray:
        """(..., 3, C) total energy per flux (P, F, B) over all lobes."""
        e = self.lobes.energy
        return np.stack(
            [e[..., [f == name for f in self.lobes.flux], :].sum(axis=-2) for name in FLUXES], axis=-2
        )


def stack_to_lobes(
    stack: Stack,
    cos_theta_i: np.ndarray,
    *,
    fgd: FgdFn | None = None,
    tir: TirFn | None = None,
) -> Lobes:
    """TM6 GGX lobe mixture of ``stack`` for incident cosines ``cos_theta_i`` (spec 2.7).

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
    fgd, tir = _tables(fgd, tir)
    comps = _check(stack)
    mu_in = np.asarray(cos_theta_i, dtype=float)
    mu0 = mu_in.reshape(-1)
    n, n_ch = mu0.size, stack.n_channels
    slots: list[tuple[int, int]] | None = None
    top: TopLobe | None = None
    energy = alpha = np.zeros(0)
    # Blocks of CHUNK directions, each fully vectorised: the ~100 temporaries of a block then
    # stay in cache (about 3x faster than one pass over 1e5 directions) and peak memory is bounded.
    for lo in range(0, max(n, 1), CHUNK):
        mu = mu0[lo : lo + CHUNK]
        facs = _factors(comps, mu, n_ch, fgd, tir, keep=False)
        if slots is None:
            slots = _slots(facs)
            top = _top(comps, facs, slots[0][0], n_ch)
            energy = np.zeros((n, len(slots), n_ch))
            alpha = np.zeros((n, len(slots)))
        dR, dRG, _, _ = _deltas(facs, slots, mu.size, n_ch, keep=False)
        energy[lo : lo + CHUNK] = np.moveaxis(np.maximum(dR, 0.0), -1, 0)  # pitfall 9: g uses
        alpha[lo : lo + CHUNK] = hg_to_ggx(_lobe_g(dR, dRG)).T  # the unclamped dR
    assert slots is not None  # noqa: S101
    return _make_lobes(mu_in, energy, alpha, slots, top)
