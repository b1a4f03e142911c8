"""The four-flux-class model over a whole stack (``docs/tmx.md`` § Flux classes
and composition): TM6's component
factors in the class model's asymmetry units, the class matrices of every component from the
state carried down the stack, and the lobes from the class adding pass."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from tm_core.lobes import TopLobe
from tm_core.models import tm6
from tm_core.models.common import (
    TINY,
    FgdFn,
    Slot,
    TirFn,
    lobe_asymmetry,
    lobe_slots,
    ratio,
    supported_components,
    top_lobe,
)
from tm_core.models.tmx.algebra import ClassMatrices, class_deltas
from tm_core.models.tmx.features import Features, asymmetry_maps
from tm_core.models.tmx.interfaces import InterfaceContext, conductor_classes, interface_classes
from tm_core.models.tmx.media import BeamWeights, medium_classes
from tm_core.stack import Component, Stack

__all__ = ["CLASS_BLOCK", "ClassLobes", "class_components", "class_lobes_at"]

#: Directions per block of the class model: its blocks hold 4 x 4 class matrices of every
#: component, several times tm6's temporaries per direction.
CLASS_BLOCK = 4096


def _returned_asymmetry(comps: list[Component], facs: list[tm6.Factors]) -> dict[int, np.ndarray]:
    """Asymmetry (relative to the incoming lobe) of the primary light that the substack below
    each interface sends back up: a bottom-up P-only adding pass with energy and g-weighted
    factors (r, t = 1 - r, reflection g_r, transmissions g_t, g_t'; media attenuate at the mean
    direction), channel means. Returns {k: (n,) ratio Rg/R} for the interfaces k."""
    out = {}
    R = Rg = np.zeros(0)
    for k in range(len(facs) - 1, -1, -1):
        f = facs[k]
        if isinstance(f, tm6.ConductorFactors):
            R = np.mean(f.rho, axis=-1)
            Rg = R * f.g_r
        elif isinstance(f, tm6.MediumFactors):
            c = comps[k]
            att = np.exp(-2.0 * float(np.mean(np.asarray(c.sigma_s) + np.asarray(c.sigma_a)))
                         * c.thickness / f.mu)
            R, Rg = R * att, Rg * att
        elif isinstance(f, tm6.InterfaceFactors):
            out[k] = np.clip(ratio(Rg, R, tm6.RATIO_EPS), 0.0, 1.0)
            r = f.e.r
            t = 1.0 - r
            gr, gt, gtu = f.g_r, f.g_t, f.g_t_up
            R_new = r + t * t * R / np.maximum(1.0 - r * R, TINY)
            Rg = r * gr + t * gt * t * gtu * Rg / np.maximum(1.0 - r * gr * Rg, TINY)
            R = R_new
    return out


def _g_fs_estimate(comps: list[Component], facs: list[tm6.Factors], k: int, nxt: int,
                   n: int) -> np.ndarray:
    """Lobe-like share of F light arriving at interface k from below: the scattered-only forward
    asymmetry of the first medium below (0 if none) times the next reflector's g."""
    for j in range(k + 1, nxt):
        if isinstance(facs[j], tm6.MediumFactors):
            g = comps[j].g
            if g <= 0:
                return np.zeros(n)
            return np.full(n, g) * _g_r(facs[nxt])
    return np.zeros(n)


def _g_r(f: tm6.Factors) -> np.ndarray:
    assert isinstance(f, tm6.InterfaceFactors | tm6.ConductorFactors)
    return f.g_r


class _Down(NamedTuple):
    """State carried down the stack, each (n,): the running primary asymmetry A (TM6's), the
    asymmetry of the primary coming back up to the last interface (None before the first), the
    scattered forward asymmetry of the nearest medium above, the trapped light's specular
    share."""

    A: np.ndarray
    A_up: np.ndarray | None
    g_fs_above: np.ndarray
    s_T: np.ndarray


def _interface_step(k: int, f: tm6.InterfaceFactors, comps: list[Component],
                    facs: list[tm6.Factors], ret: dict[int, np.ndarray], st: _Down,
                    tir: TirFn, microfacet: str,
                    features: Features) -> tuple[ClassMatrices, _Down]:
    n = f.mu.size
    media, nxt = tm6.below(facs, k)
    g_media = tm6.media_g_tf(media, f.mu.shape)
    g_next = _g_r(facs[nxt])
    # the asymmetry of the primary light the substack below returns (off: TM6's A_jR)
    g_back = ret[k] if features.returned else g_next
    x_p = None
    if f.eta > 1.0:
        if np.array_equal(g_back, g_next):  # TM6's own A_jR: reuse its TIR fraction
            x_p = np.where(f.e.r < 1.0, 1.0 - ratio(f.e.t_up, 1.0 - f.e.r, tm6.RATIO_EPS), 1.0)
        else:
            a_back = asymmetry_maps(features).alpha_of_g(f.g.t * f.running.A * g_back)
            x_p = tir(f.mu_t, a_back, np.asarray(1.0 / f.eta))
        x_p = np.clip(x_p, 0.0, 1.0)
    # round-trip retention of trapped light: the media below twice and the returned asymmetry
    # (the coat's own reflection spread is already in the trapped statistics r_trap, t_trap: a
    # rough coat reflects trapped light about a direction beyond the critical angle, so only
    # what lies below can re-randomise it)
    ctx = InterfaceContext(
        w_f_dn=np.clip(st.A * st.g_fs_above, 0, 1),
        w_f_up=_g_fs_estimate(comps, facs, k, nxt, n),
        g_rt=g_media * g_media * g_back,
        x_p=x_p,
        s_prev=st.s_T,
        g_base=g_back,
    )
    cm, s_T = interface_classes(f, comps[k], microfacet, ctx, features)
    A = f.g.t * f.running.A  # A_j of TM6
    return cm, _Down(A, A * g_back, np.zeros(n), s_T)


def _medium_step(k: int, f: tm6.MediumFactors, comps: list[Component], facs: list[tm6.Factors],
                 st: _Down, n_ch: int, features: Features) -> tuple[ClassMatrices, _Down]:
    n = f.mu.size
    g_next = _g_r(facs[tm6.below(facs, k)[1]])
    w = BeamWeights(
        p_dn=np.clip(st.A, 0, 1),
        p_up=np.clip(st.A * g_next if st.A_up is None else st.A_up, 0, 1),
        t_dn=st.s_T,
        t_up=st.s_T * g_next,
    )
    if not features.beams:
        w = BeamWeights(np.ones(n), np.ones(n), np.ones(n), np.ones(n))
    cm, g_fs = medium_classes(comps[k], f.mu, w, n_ch, features)
    return cm, st._replace(g_fs_above=g_fs)


def class_components(
    comps: list[Component], mu0: np.ndarray, n_ch: int, fgd: FgdFn, tir: TirFn, microfacet: str,
    features: Features,
) -> list[ClassMatrices | None]:
    """Class matrices of every component (``None`` for a no-component) at the flat cosines
    ``mu0`` (n,)."""
    facs = tm6.component_factors(comps, mu0, n_ch, fgd, tir, keep=False,
                                 maps=asymmetry_maps(features))
    n = mu0.size
    ret = _returned_asymmetry(comps, facs)
    out: list[ClassMatrices | None] = [None] * len(facs)
    st = _Down(A=np.ones(n), A_up=None, g_fs_above=np.zeros(n), s_T=np.ones(n))
    for k, f in enumerate(facs):
        if isinstance(f, tm6.InterfaceFactors):
            out[k], st = _interface_step(k, f, comps, facs, ret, st, tir, microfacet, features)
        elif isinstance(f, tm6.MediumFactors):
            out[k], st = _medium_step(k, f, comps, facs, st, n_ch, features)
        elif isinstance(f, tm6.ConductorFactors):
            w_f_dn = np.clip(st.A * st.g_fs_above, 0, 1)
            out[k] = conductor_classes(f, comps[k], fgd, w_f_dn, st.s_T)
    return out


class ClassLobes(NamedTuple):
    """The class model's lobes at flat cosines: energy (N, L, C), alpha (N, L), the layout."""

    energy: np.ndarray
    alpha: np.ndarray
    slots: list[Slot]
    top: TopLobe | None


def class_lobes_at(stack: Stack, mu0: np.ndarray, microfacet: str, fgd: FgdFn, tir: TirFn,
                   features: Features) -> ClassLobes:
    """The four-class model at the flat cosines ``mu0`` with the lobe energies from its own
    adding pass."""
    comps = supported_components(stack, "tmx")
    n, n_ch = mu0.size, stack.n_channels
    slots = lobe_slots(comps)
    energy = np.zeros((n, len(slots), n_ch))
    alpha = np.zeros((n, len(slots)))
    maps = asymmetry_maps(features)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for lo in range(0, max(n, 1), CLASS_BLOCK):
            mu = mu0[lo : lo + CLASS_BLOCK]
            cl = class_components(comps, mu, n_ch, fgd, tir, microfacet, features)
            dR, dRG = class_deltas(cl, slots, mu.size, n_ch)
            energy[lo : lo + CLASS_BLOCK] = np.moveaxis(np.maximum(dR, 0.0), -1, 0)
            alpha[lo : lo + CLASS_BLOCK] = maps.alpha_of_g(lobe_asymmetry(dR, dRG)).T
    return ClassLobes(energy, alpha, slots, top_lobe(comps, slots[0][0], n_ch))
