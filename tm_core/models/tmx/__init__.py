"""``model="tmx"``: a transfer-matrix layered model that fixes the measured deficiencies of TM6.

Same formalism and interface as :mod:`tm_core.models.tm6` (constant cost per direction,
noise-free, linear flux transport through per-component matrices, lobes from the differences of
cumulative reflectances of partial stacks, GGX lobe mixtures for :mod:`tm_core.bsdf`, TM6's
``Lobes`` layout), in two parts (``docs/tmx.md``):

* the components' lobe **energies** come from the N-flux discrete-ordinate solution of
  :mod:`tm_core.models.ordinates` (one flux per bin of the Snell invariant instead of six),
  which agrees with the Monte Carlo reference to its noise;
* the **split** of a component's energy among its primary / forward / backward lobes and the
  lobes' roughnesses come from a four-flux-class extension of TM6 (:mod:`.classes`), evaluated
  at fixed angles (``SHAPE_THETA_DEG``) and interpolated. Its classes: ``P`` primary (never
  scattered by a medium; TM6's factors), ``F``, ``B`` the scattered forward / backward
  families, ``T`` trapped (light reflected back down by a coat from below, re-escaping at its
  own rate). Its changes against TM6, each a switch of :class:`Features`: the ground truth's
  single-scattering microfacet transmission (``microfacet="ss"``, default; ``"conserving"``
  keeps TM6's 1 - FGD), TIR memory (class T), diffuse transport of scattered light, the
  normal-relative HG split, delta-Eddington beams and forward peak, the substack's returned
  asymmetry for the TIR of light coming back, asymmetries in variance units.
  ``energies="classes"`` gives this model with its own energies (for comparison).

The package: :mod:`.features` (options, variance units), :mod:`.single` (direction-independent
quadratures of one component), :mod:`.algebra` (class matrices and their adding),
:mod:`.media` and :mod:`.interfaces` (each component's class matrices), :mod:`.classes` (the
class model over a stack), and here the model itself.
"""

from __future__ import annotations

import numpy as np

from tm_core.cache import bounded_cache
from tm_core.kernels.ggx import SMOOTH_ALPHA
from tm_core.lobes import Lobes, TopLobe
from tm_core.models import ordinates
from tm_core.models.common import (
    TINY,
    FgdFn,
    Slot,
    TirFn,
    bounded_stack,
    make_lobes,
    positive_ratio,
    supported_components,
    tables_or_default,
)
from tm_core.models.tmx.classes import class_lobes_at
from tm_core.models.tmx.features import (
    MICROFACET,
    VARIANCE_MAPS,
    Features,
    alpha_of_g,
    g_of_alpha,
    hg_g,
    refract_g,
)
from tm_core.models.tmx.fit import fitted_lobes
from tm_core.models.tmx.single import (
    InterfaceAverages,
    diffuse_interface,
    normal_backscatter,
    ss_dielectric,
)
from tm_core.stack import Component, Stack

__all__ = [
    "MICROFACET",
    "SHAPE_THETA_DEG",
    "VARIANCE_MAPS",
    "Features",
    "InterfaceAverages",
    "alpha_of_g",
    "class_lobes",
    "diffuse_interface",
    "g_of_alpha",
    "hg_g",
    "normal_backscatter",
    "refract_g",
    "ss_dielectric",
    "stack_to_lobes",
    "top_albedos",
]

#: Incident angles (degrees) at which the flux classes are evaluated for the lobe split and
#: shapes; other angles interpolate linearly in the angle (``docs/tmx.md`` § The lobe split and
#: roughnesses).
SHAPE_THETA_DEG = np.concatenate([np.linspace(0.0, 88.0, 45), [89.0, 89.9]])


@bounded_cache(maxsize=64)
def _shape_nodes(stack: Stack, microfacet: str,
                 features: Features) -> tuple[np.ndarray, np.ndarray, list[Slot], TopLobe | None]:
    """Per-component energy shares (M, L, C) and roughnesses (M, L) of the lobes at the angles
    ``SHAPE_THETA_DEG``, and the layout (slots, top)."""
    fgd, tir = tables_or_default(None, None)
    cl = class_lobes_at(stack, np.cos(np.radians(SHAPE_THETA_DEG)), microfacet, fgd, tir,
                        features)
    return _shares(cl.energy, cl.slots), cl.alpha, cl.slots, cl.top


def _shares(energy: np.ndarray, slots: list[Slot]) -> np.ndarray:
    """Each lobe's share of its component's energy (..., L, C); a component without energy gives
    its whole share to its first lobe."""
    comp = np.array([k for k, _ in slots])
    share = np.zeros_like(energy)
    for k in np.unique(comp):
        sel = np.flatnonzero(comp == k)
        tot = energy[..., sel, :].sum(axis=-2, keepdims=True)
        share[..., sel, :] = positive_ratio(energy[..., sel, :], tot, TINY)
        share[..., sel[0], :] = np.where(tot[..., 0, :] > TINY, share[..., sel[0], :], 1.0)
    return share


def top_albedos(stack: Stack, mu0: np.ndarray, microfacet: str,
                comps: list[Component] | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """(r, t) (N, C) of the top interface or conductor for the ordinate solution (None for a
    medium on top): r = FGD from the tables, the integral :func:`tm_core.bsdf.albedo` gives the
    exact top lobe (so the mixture integrates to the ordinate solution's albedo, also where the
    tables clamp the index to their range [0.03, 4]); t the single-scattering (``ss``) or 1 - FGD
    (``conserving``, and every smooth interface) transmission, at most 1 - r."""
    comps = stack.components() if comps is None else comps
    top = next(c for c in comps if not c.is_null)
    if top.kind == "medium":
        return None
    fgd, _ = tables_or_default(None, None)
    n_ch = stack.n_channels
    mu = mu0[:, None]
    r = np.broadcast_to(fgd(mu, np.asarray(top.alpha), top.eta[None, :], top.kappa[None, :]),
                        (mu0.size, n_ch))
    r = np.clip(r, 0.0, 1.0)
    if top.kind == "conductor":
        return r, np.zeros_like(r)
    if microfacet == "conserving" or top.alpha < SMOOTH_ALPHA:
        return r, 1.0 - r
    eta = float(np.mean(top.eta))
    t = np.broadcast_to(ss_dielectric(mu, top.alpha, eta)[1], r.shape)
    return r, np.minimum(t, 1.0 - r)  # the table and the quadrature agree to ~1e-4


def _interpolated_shapes(stack: Stack, mu0: np.ndarray, microfacet: str, features: Features
                         ) -> tuple[np.ndarray, np.ndarray, list[Slot], TopLobe | None]:
    """The class model's shares (N, L, C) and roughnesses (N, L) at ``mu0``, linear in the
    incident angle between the nodes ``SHAPE_THETA_DEG``; and the layout."""
    share_n, alpha_n, slots, top = _shape_nodes(stack, microfacet, features)
    theta = np.degrees(np.arccos(np.clip(mu0, 0.0, 1.0)))
    k1 = np.clip(np.searchsorted(SHAPE_THETA_DEG, theta), 1, SHAPE_THETA_DEG.size - 1)
    t = np.clip((theta - SHAPE_THETA_DEG[k1 - 1])
                / (SHAPE_THETA_DEG[k1] - SHAPE_THETA_DEG[k1 - 1]), 0.0, 1.0)
    share = share_n[k1 - 1] * (1.0 - t)[:, None, None] + share_n[k1] * t[:, None, None]
    alpha = alpha_n[k1 - 1] * (1.0 - t)[:, None] + alpha_n[k1] * t[:, None]
    return share, alpha, slots, top


def stack_to_lobes(
    stack: Stack,
    cos_theta_i: np.ndarray,
    *,
    microfacet: str | None = None,
    energies: str = "ordinates",
    fgd: FgdFn | None = None,
    tir: TirFn | None = None,
    features: Features = Features(),  # noqa: B008 (a frozen dataclass: an immutable default)
    n_segment: int = ordinates.N_SEGMENT,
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
        the default; ``features.ss`` off makes "conserving" the default) or TM6's
        energy-conserving 1 - FGD.
    energies : {"ordinates", "classes"}
        Where the components' energies come from: the N-flux ordinate solution
        (:mod:`tm_core.models.ordinates`, the model) or the four flux classes alone (the model as
        it was before the ordinates; kept for the comparison in docs/tmx.md). With "classes" the
        lobes are evaluated at ``cos_theta_i`` directly, not interpolated.
    fgd, tir : callable, optional
        Replacement tables as in :func:`tm_core.models.tm6.tm6_result` (tests; only with
        "classes").
    features : Features
        Switches of the individual changes (ablation studies); the default is the model.
    n_segment : int
        Ordinates per segment of the Snell invariant of the ordinate energies
        (:func:`tm_core.models.ordinates.partial_reflectances`; convergence studies).

    Returns
    -------
    Lobes
        The layout of :func:`tm_core.models.tm6.stack_to_lobes` (1 + 3 (K - 1) lobes; trapped
        light is reported in the forward lobes). The energy of component c is the difference of
        the ordinate reflectances of the partial stacks 0..c and 0..c-1 (lobe 0 of a top
        interface is its exact microfacet BRDF), split among its lobes by the four classes'
        shares; the shares and roughnesses are interpolated in the incident angle from
        ``SHAPE_THETA_DEG``.

    Raises
    ------
    ValueError
        For a diffuse base, an unknown ``microfacet`` or ``energies``, or tables without
        ``energies="classes"``.
    """
    if microfacet is None:
        microfacet = "ss" if features.ss else "conserving"
    if microfacet not in MICROFACET:
        raise ValueError(f"microfacet: must be one of {MICROFACET}, got {microfacet!r}")
    if energies not in ("ordinates", "classes"):
        raise ValueError(f"energies: must be 'ordinates' or 'classes', got {energies!r}")
    stack = bounded_stack(stack)  # extreme coefficients as their finite equivalents
    mu_in = np.asarray(cos_theta_i, dtype=float)
    mu0 = mu_in.reshape(-1)
    if energies == "classes":
        fgd, tir = tables_or_default(fgd, tir)
        cl = class_lobes_at(stack, mu0, microfacet, fgd, tir, features)
        return make_lobes(mu_in, cl.energy, cl.alpha, cl.slots, cl.top)
    if fgd is not None or tir is not None:
        raise ValueError("fgd, tir: only with energies='classes'")
    comps = supported_components(stack, "tmx")
    if features.fit and sum(not c.is_null for c in comps) > 1:
        R = ordinates.partial_reflectances(stack, mu0, microfacet=microfacet,
                                           n_segment=n_segment,
                                           top=top_albedos(stack, mu0, microfacet, comps))
        return fitted_lobes(stack, mu_in, R)
    share, alpha, slots, top = _interpolated_shapes(stack, mu0, microfacet, features)
    R = ordinates.partial_reflectances(stack, mu0, microfacet=microfacet,
                                       n_segment=n_segment,
                                       top=top_albedos(stack, mu0, microfacet, comps))  # (N, K, C)
    dR = np.maximum(np.diff(R, axis=-2, prepend=0.0), 0.0)
    comp = np.array([k for k, _ in slots])
    energy = share * dR[:, comp]
    return make_lobes(mu_in, energy, alpha, slots, top)


def class_lobes(
    stack: Stack,
    cos_theta_i: np.ndarray,
    *,
    features: Features = Features(),  # noqa: B008 (a frozen dataclass: an immutable default)
) -> Lobes:
    """The four flux classes alone (``energies="classes"``): tmx as it was before the ordinate
    energies, kept for the comparisons of docs/tmx.md (``scripts/accuracy_study.py``)."""
    return stack_to_lobes(stack, cos_theta_i, energies="classes", features=features)
