"""Stack -> fitted network, with the fit errors measured against the model.

(Over 600 lines: the one path from a stack's lobes to the written tree, whose steps -- plan,
fit, scales, measures -- share the topology's conventions.)

:func:`fit_stack` runs the model on the fit angles, refuses non-finite lobes, writes a
dielectric top interface as a neutral ``dielectric_bsdf`` coat, turns the other lobes into
targets (one per model lobe: its directional albedo per angle, its roughness per angle, its
retro flag), merges them (:func:`usd_export.merge.merge_targets`; or, into a given topology,
takes given groups, :func:`usd_export.merge.given_groups`), fits each group under the coat
(:func:`usd_export.fit.fit_targets`; a bare conductor's one lobe as two,
:func:`usd_export.pair.fit_pair`), layers the coat over their sum, and measures the result
with the NumPy evaluator of the exported network (:mod:`usd_export.network`); the errors are
rounded to 4 significant digits:

* albedo: exported minus model directional albedo on ``FIT_THETA_DEG`` (0..88 deg every 2 deg,
  and 89 deg), RMS and max over angles and channels, and the angle of the max;
* BRDF: relative L2 and L1 norms of the difference of f cos(theta_o), exported vs model, on a
  direction grid (:func:`brdf_grid`): incident angles ``BRDF_THETA_I_DEG``, outgoing directions
  on a half-vector grid graded towards the mirror direction (so sharp lobes are resolved),
  solid-angle weighted, summed over channels and incident angles.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np

import tm_core
from tm_core.api import DEFAULT_MODEL
from tm_core.kernels.ggx import ALPHA_MIN
from tm_core.lobes import Lobes
from usd_export import network, versions
from usd_export.environment import environment_albedo
from usd_export.fit import (
    DEFAULT_MAX_LOBES,
    FIT_THETA_DEG,
    FLAT_EXPONENT,
    LobeTarget,
    fit_targets,
    round_sig,
)
from usd_export.merge import given_groups, merge_targets, topology_groups
from usd_export.network import (
    ALPHA_VIEW,
    VIEW_SCALE,
    Add,
    DielectricBsdf,
    GSLobe,
    Layer,
    Leaf,
    Network,
    Node,
    Scale,
    unscaled,
)
from usd_export.pair import fit_pair
from usd_export.versions import DEFAULT_MATERIALX
from usd_export.view import fit_view_scale

__all__ = ["BRDF_THETA_I_DEG", "FitErrors", "MaterialFit", "brdf_grid", "fit_lobes", "fit_stack",
           "lobe_targets"]

#: Weight of each lobe's own energy error against the material's total in the joint colour
#: balance (``usd_export.fit``); None fits every lobe on its own. Measured on the examples and
#: the validation suite with tmx, the coat layered (mean over stacks of the max albedo error at
#: 0-89 / 0-80 deg, BRDF rel. L1): 0.02 -> 0.063 / 0.020, 0.116; 0.05 -> 0.065 / 0.021, 0.114;
#: 0.3 -> 0.069 / 0.022, 0.111 (measured with the grid-scan fit before the local search).
#: Smaller follows the total albedo more closely; larger keeps each
#: lobe closer to its own model lobe (its share of the BRDF's shape).
BALANCE: float | None = 0.05
#: Incident polar angles (degrees) of the BRDF error grid.
BRDF_THETA_I_DEG = np.array([0.0, 15.0, 30.0, 45.0, 60.0, 70.0, 80.0])


@dataclass(frozen=True)
class FitErrors:
    """Fit errors of one exported material, exported network vs model.

    albedo_rms, albedo_max : float   directional albedo error over the fit angles and channels
    albedo_max_theta_deg : float     incident angle of ``albedo_max``
    brdf_rel_l2, brdf_rel_l1 : float relative L2 / L1 norm of the f cos(theta_o) difference
    lobe_max : float                 largest albedo error of one exported lobe against its own
                                     model lobe (group), any angle and channel: its own fit
                                     error plus how far the joint balance moved energy, before
                                     the view scales (``usd_export.view``; they act on sums)
    environment_gap : float          largest |albedo under MaterialX's environment lighting (its
                                     FIS path, ``usd_export.environment``) - albedo under a
                                     light| of the written network at ``ENV_THETA_DEG`` (0-89)
                                     and every channel; NaN where not measured (then not
                                     written)
    All rounded to 4 significant digits.
    """

    albedo_rms: float
    albedo_max: float
    albedo_max_theta_deg: float
    brdf_rel_l2: float
    brdf_rel_l1: float
    lobe_max: float = 0.0
    environment_gap: float = float("nan")

    def to_dict(self) -> dict[str, float]:
        """The keys used in the files' provenance (``customData`` ``layertm:fit``)."""
        out = {
            "albedoRmsError": self.albedo_rms,
            "albedoMaxError": self.albedo_max,
            "albedoMaxErrorThetaDeg": self.albedo_max_theta_deg,
            "brdfRelL2Error": self.brdf_rel_l2,
            "brdfRelL1Error": self.brdf_rel_l1,
            "lobeAlbedoMaxError": self.lobe_max,
        }
        if np.isfinite(self.environment_gap):
            out["environmentAlbedoGap"] = self.environment_gap
        return out


@dataclass(frozen=True)
class MaterialFit:
    """The exported network of one stack and how well it reproduces the model.

    network : Network   the tree of BSDF nodes written for the material (RGB colours)
    errors : FitErrors
    theta_deg : (M,) fit angles; albedo_model, albedo_export : (M, C) directional albedos
    lobe_albedo : (K, M, C) directional albedo of each exported lobe
    groups : tuple of tuple of int   model lobe indices behind each exported lobe
    n_model_lobes : int
    model : str
    """

    network: Network
    errors: FitErrors
    theta_deg: np.ndarray
    albedo_model: np.ndarray
    albedo_export: np.ndarray
    lobe_albedo: np.ndarray
    groups: tuple[tuple[int, ...], ...]
    n_model_lobes: int
    model: str

    @property
    def lobes(self) -> tuple[Leaf, ...]:
        """The leaf BSDF nodes of ``network``, in the order written (depth first)."""
        return self.network.leaves

    @property
    def topology(self) -> tuple[object, ...]:
        """Hashable shape of ``network`` (``Network.topology``): equal for two fits iff they
        write the same tree of node categories with the same input names (values may differ).
        ``fit_stack(..., topology=fit.topology)`` fits another stack into the same tree."""
        return self.network.topology

    @property
    def retro(self) -> bool:
        return any(isinstance(lb, GSLobe) and lb.retro for lb in self.lobes)


def _per_lobe_albedo(lobes: Lobes) -> np.ndarray:
    """Directional albedo of each model lobe alone, (..., L, C), via ``tm_core.bsdf.albedo``."""
    from tm_core import bsdf

    n = lobes.n_lobes
    batch = np.shape(lobes.cos_theta_i)
    eye = np.eye(n, dtype=bool).reshape((n,) + (1,) * len(batch) + (n, 1))
    masked = Lobes(
        cos_theta_i=np.broadcast_to(lobes.cos_theta_i, (n,) + batch),
        energy=np.where(eye, lobes.energy[None], 0.0),
        alpha=np.broadcast_to(lobes.alpha, (n,) + lobes.alpha.shape),
        retro=lobes.retro,
        flux=lobes.flux,
        component=lobes.component,
        normalized=lobes.normalized,
        top=lobes.top,
    )
    return np.moveaxis(bsdf.albedo(masked), 0, -2)


def lobe_targets(lobes: Lobes) -> list[LobeTarget]:
    """One fit target per model lobe; ``lobes`` must be computed on ``FIT_THETA_DEG``."""
    per = _per_lobe_albedo(lobes)                                   # (M, L, C)
    out = []
    for j in range(lobes.n_lobes):
        fixed = float(lobes.top.alpha) if (lobes.top is not None and j == 0) else None
        out.append(LobeTarget(
            energy=np.maximum(per[:, j, :], 0.0),
            alpha=np.asarray(lobes.alpha[:, j], dtype=float),
            retro=bool(lobes.retro[j]),
            members=(j,),
            fixed_alpha=fixed,
        ))
    return out


@functools.lru_cache(maxsize=1)
def brdf_grid(n_theta_h: int = 32, n_phi: int = 24) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Direction grid of the BRDF error: wi (I, 1, 3), wo (I, N, 3), solid-angle weights (I, N).

    For each incident direction wi = (sin ti, 0, cos ti), outgoing directions are
    wo = reflect(wi, h) for microfacet normals h on a polar grid around the normal, graded as
    theta_h = (pi/2) u^3 (Gauss-Legendre in u), so GGX lobes down to alpha ~ 1e-4 are resolved
    at the mirror direction; azimuths are midpoints on [0, pi] (the BRDFs are symmetric about
    the plane of incidence; weights doubled). The weight is dw_o = 4 |wi.h| dw_h; directions
    below the horizon get weight 0.
    """
    ti = np.radians(BRDF_THETA_I_DEG)
    wi = np.stack([np.sin(ti), np.zeros_like(ti), np.cos(ti)], axis=-1)[:, None, :]
    u, wu = np.polynomial.legendre.leggauss(n_theta_h)
    u, wu = 0.5 * (u + 1.0), 0.5 * wu
    th = 0.5 * np.pi * u**3
    dth = 0.5 * np.pi * 3.0 * u**2 * wu
    ph = np.pi * (np.arange(n_phi) + 0.5) / n_phi
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    W = (dth[:, None] * np.sin(TH) * (2.0 * np.pi / n_phi)).ravel()    # dw_h, doubled by symmetry
    h = np.stack([np.sin(TH) * np.cos(PH), np.sin(TH) * np.sin(PH), np.cos(TH)], -1).reshape(-1, 3)
    d = np.sum(wi * h[None], axis=-1, keepdims=True)                    # (I, N, 1)
    wo = 2.0 * d * h[None] - wi
    weight = np.where((d[..., 0] > 0) & (wo[..., 2] > 1e-6), 4.0 * d[..., 0] * W[None], 0.0)
    wo = wo / np.linalg.norm(wo, axis=-1, keepdims=True)
    for arr in (wi, wo, weight):
        arr.setflags(write=False)
    return wi, wo, weight


def _brdf_errors(stack: tm_core.Stack, exported: Network, model: str, channels: int
                 ) -> tuple[float, float]:
    """Relative L2 and L1 norms of exported minus model f cos(theta_o) on :func:`brdf_grid`."""
    from tm_core import bsdf

    wi, wo, weight = brdf_grid()
    mu_i = wi[..., 2]                                                   # (I, 1)
    lobes = tm_core.lobes(stack, mu_i, model=model)
    ref = bsdf.evaluate(lobes, wi, wo) * wo[..., 2:3]                   # (I, N, C)
    ref = np.broadcast_to(ref, ref.shape[:-1] + (channels,)) if ref.shape[-1] == 1 else ref
    got = network.evaluate(exported, wi, wo)
    if channels == 1:
        got = got[..., :1]
    w = weight[..., None]
    with np.errstate(over="ignore", invalid="ignore"):
        num2 = float(np.sum(w * np.square(got - ref)))
        den2 = float(np.sum(w * np.square(ref)))
    num1 = float(np.sum(w * np.abs(got - ref)))
    den1 = float(np.sum(w * np.abs(ref)))
    l2 = np.sqrt(num2 / den2) if den2 > 0 else 0.0
    l1 = num1 / den1 if den1 > 0 else 0.0
    return float(l2), float(l1)


#: View angles (degrees) of ``FitErrors.environment_gap``, a subset of the fit angles (whose
#: direct-light albedo the fit has already): 10 of them cost about 2 ms, all 46 about 10.
ENV_THETA_DEG = np.array([0.0, 16.0, 30.0, 44.0, 60.0, 70.0, 76.0, 80.0, 84.0, 89.0])


def _environment_gap(net: Network, albedo_export: np.ndarray) -> float:
    """Largest |environment - direct-light albedo| of ``net`` at ``ENV_THETA_DEG``;
    ``albedo_export`` (M, C) its direct-light albedo at the fit angles."""
    rows = np.searchsorted(FIT_THETA_DEG, ENV_THETA_DEG)
    env = environment_albedo(net, np.cos(np.radians(ENV_THETA_DEG)))
    return float(np.abs(env[:, :albedo_export.shape[-1]] - albedo_export[rows]).max())


class _Clock:
    """Adds the time since the previous lap to ``sink[name]`` (if there is a sink)."""

    def __init__(self, sink: dict[str, float] | None, clock: Callable[[], float]) -> None:
        self.sink = sink
        self.clock = clock
        self.t = clock()

    def lap(self, name: str) -> None:
        now = self.clock()
        if self.sink is not None:
            self.sink[name] = self.sink.get(name, 0.0) + now - self.t
        self.t = now


def _rgb(c: tuple[float, ...]) -> tuple[float, ...]:
    """One channel as grey RGB; three unchanged."""
    return c * 3 if len(c) == 1 else c


def _require_finite(lobes: Lobes) -> None:
    """Raise FloatingPointError if the model returned a non-finite energy or roughness.

    Merging and fitting need finite lobes: a NaN roughness would otherwise surface deep in the
    fit (no pair left to merge for ``max_lobes = 1``, a NaN bin index for more), and a NaN
    energy would be dropped silently and leave NaN fit errors in the file.
    """
    for what, values in (("energy", lobes.energy), ("roughness", lobes.alpha)):
        bad = ~np.isfinite(values)
        if bad.any():
            i, j = (int(v) for v in np.argwhere(bad)[0][:2])
            theta = float(np.degrees(np.arccos(np.clip(np.ravel(lobes.cos_theta_i)[i], -1, 1))))
            raise FloatingPointError(
                f"model: lobe {j} ({lobes.flux[j]}, component {int(lobes.component[j])}) has a "
                f"non-finite {what} at {theta:.4g} deg incidence for this stack; nothing can be "
                "exported")


class _Plan(NamedTuple):
    """What the fit builds for one stack before any colour is chosen."""

    coat: DielectricBsdf | None        # the top interface, layered over the rest
    targets: list[LobeTarget]          # the model lobes to fit as GS lobes (under the coat)
    coat_energy: np.ndarray | None     # the model's coat lobe (M, C)
    coat_albedo: np.ndarray | None     # the exported coat's albedo (M, 1)


def _plan(lobes: Lobes, max_lobes: int, materialx: str) -> _Plan:
    """The coat (a dielectric top interface, when at least two nodes are allowed) and the
    targets; without ``retroreflective`` in ``materialx`` every target is a forward lobe."""
    targets = lobe_targets(lobes)
    if not versions.supports(materialx, "retroreflective"):
        targets = [dataclasses.replace(t, retro=False) for t in targets]
    top = lobes.top
    if top is None or max_lobes < 2 or np.any(np.asarray(top.kappa) != 0):
        return _Plan(None, targets, None, None)
    ior = float(round_sig(float(np.mean(top.eta))))
    coat = DielectricBsdf(ior, float(round_sig(max(float(top.alpha), ALPHA_MIN))))
    mu = np.cos(np.radians(FIT_THETA_DEG))
    return _Plan(coat, targets[1:], targets[0].energy, network.albedo(Network(coat), mu))


def _base_groups(plan: _Plan, max_lobes: int, topology: tuple[object, ...] | None,
                 groups: tuple[tuple[int, ...], ...] | None) -> list[LobeTarget]:
    """The groups fitted under the coat: merged to the budget; with ``topology``, the given
    ``groups`` (the coat's first when layered), else the merge's if they have the topology's
    shape, else the soft split (:func:`usd_export.merge.topology_groups`)."""
    budget = max_lobes - (plan.coat is not None)
    if topology is None:
        return merge_targets(plan.targets, budget)
    shape = _base_shape(plan, topology)
    if groups is not None:
        return given_groups(plan.targets, groups[1:] if plan.coat is not None else groups,
                            shape)
    merged = merge_targets(plan.targets, budget)
    if tuple(g.retro for g in merged) == shape:
        return merged
    return topology_groups(plan.targets, shape)


def _lone_lobe(plan: _Plan, parts: list[LobeTarget], max_lobes: int,
               topology: tuple[object, ...] | None, groups: tuple[tuple[int, ...], ...] | None,
               pair: bool) -> LobeTarget | None:
    """The one forward lobe of a stack with no coat (a bare conductor), fitted as two GS lobes
    of one roughness (:func:`usd_export.pair.fit_pair`) when two nodes are allowed; None for
    every other stack. ``parts``: the groups :func:`_base_groups` made. With ``topology``: when
    the tree is a sum of two forward lobes and either ``groups`` names the same model lobes
    twice (a pair's groups) or, without groups, the stack merges into one lobe. ``pair``
    False: never."""
    if plan.coat is not None or not pair:
        return None
    if topology is None:
        lone = parts if max_lobes >= 2 else []
    elif _base_shape(plan, topology) != (False, False):
        return None
    elif groups is not None:
        if len(groups) != 2 or sorted(groups[0]) != sorted(groups[1]):
            return None
        lone = parts[:1]  # both groups are the same model lobes
    else:
        lone = merge_targets(plan.targets, 2)
    if len(lone) != 1 or lone[0].retro or lone[0].peak <= 0.0:
        return None
    return lone[0]


def fit_lobes(lobes: Lobes, max_lobes: int = DEFAULT_MAX_LOBES, balance: float | None = BALANCE,
              materialx: str = DEFAULT_MATERIALX, topology: tuple[object, ...] | None = None,
              groups: tuple[tuple[int, ...], ...] | None = None, pair: bool = True,
              coat_offset: bool = True, alpha_view: bool = False, environment: bool = False
              ) -> tuple[Network, np.ndarray, list[tuple[int, ...]], float]:
    """Fit model lobes computed on ``FIT_THETA_DEG`` (batch shape (M,)) into a network (a tree
    without view scales; ``topology`` the tree's).

    ``coat_offset`` False: the lobes under a coat are fitted to their own energies, not to what
    MaterialX's rendering of the coat leaves of the total (``fit_stack`` with view scales, whose
    coat curve brings the coat to its model lobe). ``alpha_view``: lobes whose model roughness
    varies with the angle get a roughness curve of N.V (``usd_export.fit.alpha_curve``); with
    ``topology``, the topology's leaves say which. ``environment``: the lobes' colours are also
    fitted to give the same albedo under MaterialX's environment lighting as under its direct
    lights (``usd_export.fit.fit_targets(environment=True)``).

    ``max_lobes`` >= 1 is assumed (``fit_stack`` checks it). Returns the network (RGB colours),
    the albedo of each leaf as it reaches the viewer (K, M, C), the model lobe indices behind
    each leaf and the largest error of one leaf against its own model lobe (group; of a pair
    of leaves for one lobe, :func:`_lone_lobe`, their sum against it).

    Raises
    ------
    ValueError          a channel count other than 1 or 3; a ``topology`` the stack cannot take.
    FloatingPointError  the model returned a non-finite energy or roughness.
    """
    if lobes.n_channels not in (1, 3):
        raise ValueError(f"stack: export needs 1 or 3 spectral channels, got {lobes.n_channels}")
    _require_finite(lobes)
    plan = _plan(lobes, max_lobes, materialx)
    if topology is not None and (topology[0] == "layer") != (plan.coat is not None):
        raise ValueError("topology: the stack's top interface "
                         + ("is not a dielectric coat" if plan.coat is None else "is a coat")
                         + ", unlike the stack the topology came from")
    parts = _base_groups(plan, max_lobes, topology, groups)
    lone = _lone_lobe(plan, parts, max_lobes, topology, groups, pair)
    if lone is not None:
        parts = [lone, lone]
    mu = np.cos(np.radians(FIT_THETA_DEG))
    offset = None
    leaves: list[Leaf] = []
    per: list[np.ndarray] = []
    members: list[tuple[int, ...]] = []
    own = 0.0
    if plan.coat is not None and plan.coat_energy is not None and plan.coat_albedo is not None:
        coat_albedo = plan.coat_albedo
        offset = plan.coat_energy - coat_albedo
        leaves.append(plan.coat)
        per.append(np.broadcast_to(coat_albedo, plan.coat_energy.shape))
        members.append((0,))
        own = float(np.abs(offset).max())
        if not parts:  # a coat over black: keep a black base so the layer has two inputs
            parts = [LobeTarget(np.zeros_like(plan.coat_energy), np.ones(mu.size), False, ())]
    if lone is not None:
        fitted = fit_pair(lone)
        own = float(np.abs(fitted[0][1] + fitted[1][1] - lone.energy).max())
    else:
        curves: bool | tuple[bool, ...] = alpha_view
        if topology is not None:
            curves = _base_alpha_views(topology) if alpha_view else False
        fitted = fit_targets(parts, balance=balance, under=plan.coat,
                             offset=offset if coat_offset else None, alpha_view=curves,
                             environment=environment)
    for (lb, e), g in zip(fitted, parts, strict=True):
        leaves.append(GSLobe(_rgb(lb.color0), _rgb(lb.color90), lb.exponent, lb.alpha, lb.retro,
                             lb.weight, lb.alpha_view))
        per.append(e)
        members.append(g.members)
        if lone is None:
            own = max(own, float(np.abs(e - g.energy).max()) if e.size else 0.0)
    if not leaves:  # a black stack: one black lobe keeps the network valid
        leaves = [GSLobe((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), FLAT_EXPONENT, 1.0, False)]
        per = [np.zeros((mu.size, lobes.n_channels))]
        members = [()]
    if plan.coat is not None:
        base = leaves[1:]
        net = Network(Layer(leaves[0], base[0] if len(base) == 1 else Add(tuple(base))))
    else:
        net = Network.sum_of(leaves)
    return net, np.stack(per), members, own


#: Viewing angles (degrees) added to the fit angles for the view scales' fit only: the fit
#: angles are 2 deg apart, and a curve with knots 1 deg apart near grazing (``VIEW_KNOTS_DEG``)
#: needs points between them (without: 0.010 at 87 deg on a smooth coat over smooth gold); and
#: beyond the last fit angle, 89 deg, where MaterialX's network reflects more than 1 on a white
#: stack (1.043 at 89.9 deg on a smooth clear coat over a mirror), the scales must keep it <= 1.
VIEW_EXTRA_DEG = (85.0, 87.0, 88.5, 89.5, 89.9)


#: Viewing angles (degrees) of the knots of a base lobe's energy curve (:func:`_lobe_scales`): a
#: subset of the view scales' (``VIEW_KNOTS_DEG``), whose hinges they share, with the roughness
#: curves' five (``ALPHA_KNOTS_DEG``). Those five alone gave the same BRDF (the study's 57
#: stacks' mean rel. L1 0.0846) but, between the fit angles 84 and 86, 0.0013 more albedo
#: error: random36 0.0063 from its Monte Carlo reference at 85 deg (with these eight 0.0054,
#: as without the curves; all 15 knots: the same, with 14 more nodes per curve, 38 for 24).
LOBE_KNOTS_DEG = (88.0, 86.0, 84.0, 82.0, 75.0, 65.0, 55.0, 40.0)
LOBE_KNOTS = tuple(float(np.cos(np.radians(t))) for t in LOBE_KNOTS_DEG)


def _lobe_scales(parts: tuple[Node, ...], exported: np.ndarray, targets: np.ndarray,
                 cos_v: np.ndarray, flags: tuple[bool, ...] | None
                 ) -> tuple[tuple[Node, ...], np.ndarray]:
    """Each base leaf times a grey curve of N.V (a :class:`Scale` on the knots ``LOBE_KNOTS``)
    that brings its albedo (the channels' mean of ``exported`` (K, M, C), as the network has it)
    to its model group's, ``targets`` (K, M, C), at view cosines ``cos_v``; ``flags`` which
    leaves get one (a topology's), or None: every leaf when there are two or more (a lone
    leaf's curve would be the sum's). Returns the parts and the factors (K, M, 1) applied.
    (A threshold that left out curves within 0.02 of 1 changed none of the 57 study stacks'
    networks: it was taken out.)"""
    if flags is None:
        flags = (len(parts) > 1,) * len(parts)
    out, factors = [], []
    for part, e, t, on in zip(parts, exported, targets, flags, strict=True):
        if not on:
            out.append(part)
            factors.append(np.ones((cos_v.size, 1)))
            continue
        curve = fit_view_scale(cos_v, e.mean(-1, keepdims=True), t.mean(-1, keepdims=True),
                               LOBE_KNOTS)
        out.append(Scale(part, curve))
        factors.append(curve.at(cos_v)[:, :1])
    return tuple(out), np.stack(factors)


def _lobe_scale_flags(topology: tuple[object, ...] | None) -> tuple[bool, ...] | None:
    """Which base leaves of ``topology`` have an energy curve (a :class:`Scale` inside the
    base's), or None without a topology (then :func:`_lobe_scales` decides)."""
    if topology is None:
        return None
    return tuple(isinstance(p, tuple) and p[:1] == (VIEW_SCALE,) for p in _base_parts(topology))


def _scaled(stack: tm_core.Stack, model: str, lobes: Lobes, net: Network, per: np.ndarray,
            total: np.ndarray, members: tuple[tuple[int, ...], ...],
            flags: tuple[bool, ...] | Literal[False] | None) -> tuple[Network, np.ndarray]:
    """``net`` with view scales (:mod:`usd_export.view`) and its leaves' albedos (K, M, C) at the
    fit angles times them; ``lobes`` and ``total`` (M, C) are the model's there, ``members`` the
    model lobes behind each leaf, ``flags`` which base leaves get an energy curve (None:
    :func:`_lobe_scales` decides; False: none).
    The curves are fitted on the fit angles and ``VIEW_EXTRA_DEG`` (the model and the network
    evaluated there too; the network's leaf albedos there cost about 7 ms per stack). A coat
    gets a grey curve of at most 1 (one ``multiply``, which keeps the coat's throughput) that
    brings its reflection to the model's top lobe (MaterialX renders a coat up to 0.047 brighter
    near grazing) and keeps it neutral. Every other leaf may get a grey energy curve that brings
    its own albedo to its model group's (:func:`_lobe_scales`; a Schlick curve cannot fall as
    fast as light under a medium does, and the sum's one curve cannot move energy between
    lobes: docs/export.md section 16); then what is under the layer, or an uncoated sum, a colour
    curve that brings the total to the model's albedo, kept so that the total stays <= 1 at
    those angles (``fit_view_scale``'s ``room``)."""
    from tm_core import bsdf

    mu = np.cos(np.radians(FIT_THETA_DEG))
    mu_x = np.cos(np.radians(np.asarray(VIEW_EXTRA_DEG)))
    lobes_x = tm_core.lobes(stack, mu_x, model=model)
    both = np.concatenate([mu, mu_x])
    n_ch, m = per.shape[-1], mu.size
    # (K, M + X, C), the leaves RGB (equal channels for a grey stack, C = 1)
    at_x = network.leaf_albedos(net, mu_x)[..., :n_ch]
    per_all = np.concatenate([per, at_x], axis=1)
    total_all = np.concatenate([total, np.asarray(bsdf.albedo(lobes_x), dtype=float)])
    model_per = np.concatenate([_per_lobe_albedo(lobes), _per_lobe_albedo(lobes_x)])  # (M+X, L, C)
    root = net.root
    coated = isinstance(root, Layer)
    base = root.base if isinstance(root, Layer) else root
    parts = base.parts if isinstance(base, Add) else (base,)
    targets = np.stack([model_per[:, list(g), :n_ch].sum(axis=1) for g in members[coated:]])
    if flags is False:
        flags = tuple(False for _ in parts)
    parts, g_all = _lobe_scales(parts, per_all[coated:], targets, both, flags)
    base = Add(parts) if len(parts) > 1 else parts[0]
    per_all = np.concatenate([per_all[:coated], per_all[coated:] * g_all])
    per = np.concatenate([per[:coated], per[coated:] * g_all[:, :m]])
    if isinstance(root, Layer):
        top = np.maximum(model_per[:, 0, :1], 0.0)  # the top lobe
        coat_scale = fit_view_scale(both, per_all[0][:, :1], top, above_one=False)
        coat = per_all[0] * coat_scale.at(both)[:, :1]
        base_scale = fit_view_scale(both, per_all[1:].sum(axis=0), total_all - coat,
                                    room=1.0 - coat)
        scaled = Network(Layer(Scale(root.top, coat_scale), Scale(base, base_scale)))
        g = base_scale.at(mu)[:, :n_ch]
        return scaled, np.concatenate([coat[None, :m], per[1:] * g[None]])
    scale = fit_view_scale(both, per_all.sum(axis=0), total_all, room=np.ones_like(total_all))
    return Network(Scale(base, scale)), per * scale.at(mu)[None, :, :n_ch]


def _base_parts(topology: tuple[object, ...]) -> tuple[object, ...]:
    """The GS leaves' topologies under (or without) the coat (inside the base's view scale, if
    it has one)."""
    base = topology[2] if topology[0] == "layer" else topology
    if isinstance(base, tuple) and base[:1] == (VIEW_SCALE,):
        base = base[3]
    return base[1:] if isinstance(base, tuple) and base and base[0] == "add" else (base,)


def _base_alpha_views(topology: tuple[object, ...]) -> tuple[bool, ...]:
    """Which GS leaves of ``topology`` have a roughness curve (``network.ALPHA_VIEW``)."""
    return tuple(isinstance(part, tuple) and isinstance(part[-1], tuple)
                 and part[-1][:1] == (ALPHA_VIEW,) for part in _base_parts(topology))


def _base_shape(plan: _Plan, topology: tuple[object, ...]) -> tuple[bool, ...]:
    """The retro flags of the GS leaves ``topology`` asks for under (or without) the coat."""
    flags = []
    for part in _base_parts(topology):
        if not (isinstance(part, tuple) and part and part[0] == GSLobe.category):
            raise ValueError(f"topology: not a network this exporter writes: {part!r}")
        flags.append("retroreflective" in part)
    return tuple(flags)


def fit_stack(stack: tm_core.Stack, max_lobes: int = DEFAULT_MAX_LOBES, model: str = DEFAULT_MODEL,
              timings: dict[str, float] | None = None,
              clock: Callable[[], float] = time.perf_counter,
              balance: float | None = BALANCE, *, materialx: str = DEFAULT_MATERIALX,
              topology: tuple[object, ...] | None = None,
              groups: tuple[tuple[int, ...], ...] | None = None,
              brdf_errors: bool = True, pair: bool = True,
              view_scale: bool = True, view_roughness: bool = True,
              energy_curves: bool = True) -> MaterialFit:
    """Fit ``stack`` (module docstring) and measure the errors.

    ``model``: the ``tm_core`` model whose lobes are fitted (default ``tm_core.api.DEFAULT_MODEL``,
    tmx); the errors are measured against that model and ``MaterialFit.model`` records it.

    ``materialx`` (``usd_export.versions``): the oldest MaterialX that must read the network.
    Without ``retroreflective`` (the default "1.38"), back-scattered light is fitted by forward
    lobes.

    ``topology`` (a ``MaterialFit.topology``): fit into exactly that tree of nodes (only the
    values change; ``max_lobes`` is then ignored). ``groups`` (a ``MaterialFit.groups`` of the
    stack the topology came from): the model lobes behind each leaf, merged as given, so no
    merge decision is taken (the bake passes its centre's). Without ``groups``, the merge's
    groups if they have the topology's shape, else a soft split of the lobes between the
    tree's leaves (``merge.topology_groups``). The fit itself is the same as without
    ``topology``: continuous in the stack's parameters (no grid choice, no switch between
    solvers; ``usd_export.fit``), so with fixed groups neighbouring stacks get neighbouring
    values (the bake's interpolation), and ``fit_stack(s, topology=f.topology,
    groups=f.groups)`` of ``f = fit_stack(s)`` is ``f``. ValueError if the stack's structure
    does not fit the tree (a coat expected and missing, or the reverse).

    ``timings``, if given, receives the seconds spent in "model" (the model's lobes and
    albedo), "fit" (targets, merging, fitting) and "measure" (the BRDF error grid), added to
    any values already there, measured with ``clock`` (e.g. ``time.process_time`` for CPU time).
    ``balance``: weight of each lobe's own energy error in the joint colour balance
    (``usd_export.fit``); smaller follows the total albedo more closely and lets energy move
    between lobes; None or 0 fits each lobe on its own. ``brdf_errors`` False skips the BRDF
    error grid and the environment lighting's albedo (``errors.brdf_rel_l2``, ``brdf_rel_l1``
    and ``environment_gap`` are then NaN; the fit is the same): the bake, which never reports
    them, saves that grid's 8-9 ms per fit (docs/export.md).
    ``pair`` (default True): a stack with no coat whose lobes merge into one forward lobe (a
    bare conductor) is written as two lobes of one roughness (:mod:`usd_export.pair`; 0.0036
    instead of 0.043 on smooth gold) when ``max_lobes`` >= 2; False keeps one lobe. The pair's
    fit is not continuous in the stack, so the bake, which interpolates fits, passes False.
    ``view_scale`` (default True): the coat times a grey curve of N.V, what is under it (or an
    uncoated sum) times a colour curve, fitted so that the albedo follows the model's
    (:func:`_scaled`, :mod:`usd_export.view`; the largest error over the 18 example and suite
    stacks, mean 0.062 -> 0.0017); False writes the tree alone, as the bake does (the curves
    are not texture maps). ``view_roughness`` (default True; only with the view scales): a lobe
    whose model roughness varies with the angle gets a roughness curve of N.V
    (``GSLobe.alpha_view``, ``usd_export.fit.alpha_curve``; the 18 stacks' mean BRDF rel. L1
    0.103 -> 0.084 before section 15's fit, 0.099 -> 0.061 with it); False keeps one
    roughness per lobe (fewer nodes). ``energy_curves`` (default True; only with the view
    scales): each lobe of a sum of two or more under the sum's curve gets a grey curve of N.V
    of its own that brings its albedo to its model group's (:func:`_lobe_scales`; the 18
    stacks' mean BRDF rel. L1 0.061 -> 0.035, docs/export.md section 16); False leaves them
    out (about 50 fewer nodes).
    With a ``topology``, the topology decides all three.

    Raises
    ------
    ValueError
        ``max_lobes`` not an integer >= 1 (the one check of it on the way to the fitter),
        ``balance`` negative or not finite, ``materialx`` unknown, a ``topology`` the stack does
        not fit, ``groups`` without a topology or not one per leaf of it, a channel count
        other than 1 or 3, or a stack the model rejects.
    FloatingPointError
        The model returned a non-finite energy or roughness (:func:`fit_lobes`).
    """
    versions.check_materialx(materialx)
    if balance is not None and not (np.isfinite(balance) and balance >= 0):
        raise ValueError(f"balance: must be a number >= 0 or None, got {balance!r}")
    if balance == 0:
        balance = None
    if isinstance(max_lobes, bool) or int(max_lobes) != max_lobes or max_lobes < 1:
        raise ValueError(f"max_lobes: must be an integer >= 1, got {max_lobes!r}")
    if topology is not None and not (isinstance(topology, tuple) and topology):
        raise ValueError(f"topology: must be a MaterialFit.topology, got {topology!r}")
    if groups is not None and topology is None:
        raise ValueError("groups: only with a topology (the groups of its leaves)")
    from tm_core import bsdf

    lap = _Clock(timings, clock)
    mu = np.cos(np.radians(FIT_THETA_DEG))
    lobes = tm_core.lobes(stack, mu, model=model)
    albedo_model = np.asarray(bsdf.albedo(lobes), dtype=float)          # (M, C)
    lap.lap("model")
    tree, scaled = unscaled(topology) if topology is not None else (None, view_scale)
    # with the view scales: no pair (one lobe and its scale are as close, and agree under
    # MaterialX's environment lighting), and every lobe fitted for both of MaterialX's paths
    net, per_lobe, members, own = fit_lobes(lobes, int(max_lobes), balance, materialx, tree,
                                            groups, pair and not scaled, coat_offset=not scaled,
                                            alpha_view=scaled and (view_roughness
                                                                   or topology is not None),
                                            environment=scaled)
    if scaled:
        flags: tuple[bool, ...] | Literal[False] | None = (
            _lobe_scale_flags(topology) if topology is not None
            else None if energy_curves else False)
        net, per_lobe = _scaled(stack, model, lobes, net, per_lobe, albedo_model, tuple(members),
                                flags)
    lap.lap("fit")
    if topology is not None and net.topology != topology:
        raise ValueError("topology: the stack does not fit the given tree of nodes")
    albedo_export = per_lobe.sum(axis=0)
    diff = albedo_export - albedo_model
    i_max = int(np.argmax(np.abs(diff).max(axis=-1)))
    l2, l1 = (_brdf_errors(stack, net, model, lobes.n_channels) if brdf_errors
              else (float("nan"), float("nan")))
    gap = _environment_gap(net, albedo_export) if brdf_errors else float("nan")
    lap.lap("measure")
    errors = FitErrors(
        albedo_rms=float(round_sig(np.sqrt(np.mean(diff**2)), 4)),
        albedo_max=float(round_sig(np.abs(diff).max(), 4)),
        albedo_max_theta_deg=float(FIT_THETA_DEG[i_max]),
        brdf_rel_l2=float(round_sig(l2, 4)),
        brdf_rel_l1=float(round_sig(l1, 4)),
        lobe_max=float(round_sig(own, 4)),
        environment_gap=float(round_sig(gap, 4)) if np.isfinite(gap) else gap,
    )
    return MaterialFit(net, errors, FIT_THETA_DEG.copy(), albedo_model,
                       albedo_export, per_lobe, tuple(tuple(g) for g in members), lobes.n_lobes,
                       model)
