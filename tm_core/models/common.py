"""What the analytic models share: guarded division, the FGD / TIR tables, the edge check of the
stack, and the lobe layout of the flux models (tm6 and tmx).

The lobe layout (``docs/tm6.md`` § Lobes): the energy of a component's lobes is the difference of
the cumulative reflectances of the partial stacks that end at it and just above it; lobe 0 is the
single lobe of the first physical component (its primary reflection for an interface or a
conductor, its back-scatter for a medium directly under the ambient), then one (P, F, B) triple
per other component.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tm_core.kernels.numerics import TINY
from tm_core.lobes import FLUXES, Lobes, TopLobe
from tm_core.stack import Component, Conductor, Medium, Stack

__all__ = [
    "DIRECTION_BLOCK",
    "KAPPA_CAP",
    "LOBE_EPS",
    "SIGMA_SAFE",
    "TAU_MAX",
    "TINY",
    "FgdFn",
    "Slot",
    "TirFn",
    "bounded_stack",
    "lobe_asymmetry",
    "lobe_slots",
    "make_lobes",
    "positive_ratio",
    "ratio",
    "reciprocal",
    "supported_components",
    "tables_or_default",
    "top_lobe",
]

#: ``fgd(mu, alpha, eta, kappa)``: directional albedo of single-scattering GGX reflection.
FgdFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
#: ``tir(mu, alpha, eta)`` with eta < 1: the totally internally reflected fraction of a lobe.
TirFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
#: A lobe's place in the layout: (component index, flux index 0 = P, 1 = F, 2 = B).
Slot = tuple[int, int]

#: Directions per block of the per-direction passes of tm6 and of tmx's ordinate energies: each
#: block is fully vectorised, and the block bounds the size of its temporaries (tm6: ~100 arrays
#: of a block stay in a 1-2 MB cache).
DIRECTION_BLOCK = 8192
#: A lobe's asymmetry averages the per-channel ratios dRG/dR over the channels with |dR| above
#: this (a channel without energy has no lobe to describe).
LOBE_EPS = 1e-12


# --------------------------------------------------------------------------------------------
# Guarded division. Two rules, because the sign of the denominator means different things:
# in the transfer and asymmetry algebra a negative denominator is a legitimate value (g-weighted
# entries, determinants), only a vanishing one is degenerate; in adding denominators 1 - r r'
# and in albedos a denominator <= 0 means light that cannot get there (trapped between two total
# reflectors), whose numerator is 0 too.
# --------------------------------------------------------------------------------------------
def ratio(num: np.ndarray | float, den: np.ndarray | float, eps: float = 0.0) -> np.ndarray:
    """``num / den`` (broadcast), 0 where ``|den| <= eps``.

    ``eps = 0``: 0 only for an exactly zero denominator (the algebra of the transfer form).
    tm6 passes ``RATIO_EPS`` for its effective asymmetries A_jRT / A_jR: the refraction map can
    raise a vanishing asymmetry to a finite one, so the ratio of two underflowing values would
    overflow; they count as 0.
    """
    n, d = np.broadcast_arrays(np.asarray(num, dtype=float), np.asarray(den, dtype=float))
    return np.divide(n, d, out=np.zeros(n.shape), where=np.abs(d) > eps)


def positive_ratio(num: np.ndarray | float, den: np.ndarray | float,
                   eps: float = 0.0) -> np.ndarray:
    """``num / den`` (broadcast) where ``den > eps``, else 0: for denominators that are energies or
    multiple-reflection sums ``1 - r r'``, where ``den <= 0`` is light trapped between total
    reflectors (or no light at all), and the numerator vanishes with it."""
    n, d = np.broadcast_arrays(np.asarray(num, dtype=float), np.asarray(den, dtype=float))
    return np.divide(n, d, out=np.zeros(n.shape), where=d > eps)



def reciprocal(den: np.ndarray | float) -> np.ndarray | float:
    """``1 / den`` with ``|den| <= TINY`` replaced by ``TINY``: the multiple-reflection factors
    1 / (1 - k) and the inverses of (I - M) blocks. An exact trap (k = 1: r' = 1 over a perfect
    mirror, light held forever in a lossless cavity) only ever multiplies zero transmittances,
    whose product then stays 0 instead of becoming 0 * inf."""
    tiny = np.abs(den) <= TINY
    if tiny.any():  # rare: test first
        den = np.where(tiny, TINY, den)
    return 1.0 / den


# --------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------
#: Largest optical depth (sigma_s + sigma_a) * thickness a medium is given to the models: a deeper
#: one is replaced by one of this depth with the same single-scattering albedo and g. Its diffuse
#: transmission, about 1 / (1 + 0.75 (1 - g) TAU_MAX), is below 1.4e-5 for g < 0.9 and 1.4e-4
#: for g < 0.99, as that of any deeper slab (only a nearly unscattering slab, g within 1e-4 of 1,
#: transmits more). Deeper slabs overflow or cancel in the models' arithmetic (tm6 composes media
#: through products of entries ~ tau / mu, whose differences lose all digits beyond ~1e8), and
#: tmx's ordinate solution of a lossless slab gains energy ~1e-11 tau through rounding (1e-3 at
#: a depth of 1e8, 9e-6 at this one).
TAU_MAX = 1e6
#: A medium with a coefficient or a thickness above this is given to the models as the medium of
#: thickness 1 and coefficients equal to its optical depths (the same slab: the models depend on
#: sigma and thickness through their products only); below it the models' arithmetic (squares of
#: sigma, products with thickness / mu) cannot overflow, and the medium is passed unchanged.
SIGMA_SAFE = 1e100
#: A conductor's extinction coefficient is capped at ``KAPPA_CAP * max(1, ior)``: beyond, its
#: Fresnel reflectance differs from 1 by less than 4 n_above / KAPPA_CAP^2 <= 4e-15 (a perfect
#: mirror either way), and the squares in the Fresnel formulas would overflow.
KAPPA_CAP = 1e9


def _floats(v: tuple[float, ...] | float) -> tuple[float, ...]:
    return v if isinstance(v, tuple) else (float(v),)


def _bounded_medium(layer: Medium) -> Medium:
    """``layer``, or the same slab in the models' safe range (``TAU_MAX``, ``SIGMA_SAFE``)."""
    d = layer.thickness
    s, a = _floats(layer.sigma_s), _floats(layer.sigma_a)
    if d <= SIGMA_SAFE and max(s) <= SIGMA_SAFE and max(a) <= SIGMA_SAFE:
        n = max(len(s), len(a))
        # (in Python floats, cheap; 1 + 1e-9: a capped slab's depth rounds to TAU_MAX)
        if max((s[i % len(s)] + a[i % len(a)]) * d for i in range(n)) <= TAU_MAX * (1 + 1e-9):
            return layer
    ss, sa = np.broadcast_arrays(np.asarray(layer.sigma_s, dtype=float),
                                 np.asarray(layer.sigma_a, dtype=float))
    top = np.maximum(ss, sa)
    if d == 0.0:  # no slab at all
        return Medium(0.0, tuple(np.zeros(ss.shape)), 0.0, layer.g)
    # optical depths in logarithms (sigma d may overflow), capped at TAU_MAX
    pos = top > 0.0
    fs = np.where(pos, ss / np.where(pos, top, 1.0), 0.0)
    fa = np.where(pos, sa / np.where(pos, top, 1.0), 0.0)
    with np.errstate(divide="ignore"):
        log_t = np.log(fs + fa) + np.log(np.where(pos, top, 1.0)) + np.log(d)
    tau = np.where(pos, np.exp(np.minimum(log_t, np.log(TAU_MAX))), 0.0)
    share = np.where(pos, fs / np.where(pos, fs + fa, 1.0), 0.0)
    return Medium(1.0, tuple(tau * share), tuple(tau * (1.0 - share)), layer.g)


def bounded_stack(stack: Stack) -> Stack:
    """The stack the analytic models compute: ``stack`` itself, unless a medium or a conductor
    lies beyond the range where their arithmetic is finite (any finite value is valid input):

    * a medium with a coefficient or its thickness above ``SIGMA_SAFE``, or an optical depth
      above ``TAU_MAX``: the same slab as thickness 1 and coefficients equal to its optical
      depths, capped at ``TAU_MAX`` with the single-scattering albedo kept (see ``TAU_MAX``);
    * a conductor's k above ``KAPPA_CAP * max(1, ior)``: capped there (see ``KAPPA_CAP``).

    Every stack with coefficients and thicknesses up to ``SIGMA_SAFE``, optical depths up to
    ``TAU_MAX`` and k up to ``KAPPA_CAP`` is returned as is (the same object, so its results and
    cache keys are unchanged). tmx, tm6 and belcour call it on their input.
    """
    layers = []
    for layer in stack.layers:
        if isinstance(layer, Medium):
            layer = _bounded_medium(layer)
        elif isinstance(layer, Conductor) and max(_floats(layer.k)) > KAPPA_CAP:
            n = np.asarray(layer.ior, dtype=float)
            k = np.asarray(layer.k, dtype=float)
            cap = KAPPA_CAP * np.maximum(1.0, n)
            if np.any(k > cap):
                layer = Conductor(tuple(np.broadcast_to(n, np.broadcast_shapes(n.shape, k.shape))),
                                  tuple(np.minimum(k, cap)), layer.alpha)
        layers.append(layer)
    if all(a is b for a, b in zip(layers, stack.layers, strict=True)):
        return stack
    return Stack(tuple(layers), ambient_ior=stack.ambient_ior, name=stack.name)


def tables_or_default(fgd: FgdFn | None, tir: TirFn | None) -> tuple[FgdFn, TirFn]:
    """The given FGD and TIR functions, :mod:`tm_core.kernels.tables`' where ``None``."""
    if fgd is None or tir is None:
        from tm_core.kernels import tables  # loads the tables on first use

        fgd = tables.fgd if fgd is None else fgd
        tir = tables.tir if tir is None else tir
    return fgd, tir


def supported_components(stack: Stack, model: str) -> list[Component]:
    """``stack.components()``; ``ValueError`` naming ``model`` for a diffuse base, which the
    analytic models do not have (the Monte Carlo reference :func:`tm_core.mc.albedo` does)."""
    comps = stack.components()
    for comp in comps:
        if comp.kind == "diffuse":
            raise ValueError(
                f"layers[{comp.layer}]: a diffuse base is not supported by model={model!r} (no "
                "analytic model has one; the Monte Carlo reference tm_core.mc.albedo does)"
            )
    return comps


# --------------------------------------------------------------------------------------------
# The lobe layout of the flux models
# --------------------------------------------------------------------------------------------
def lobe_slots(comps: list[Component]) -> list[Slot]:
    """Lobe layout (component, flux index): lobe 0 is the single lobe of the first physical
    component (P for an interface or conductor, B for a lone medium, whose R_P = R_F = 0); then
    (P, F, B) for every other component in order."""
    c0 = next(k for k, c in enumerate(comps) if not c.is_null)
    x0 = 2 if comps[c0].kind == "medium" else 0
    return [(c0, x0)] + [(k, x) for k in range(len(comps)) if k != c0 for x in range(3)]


def top_lobe(comps: list[Component], c0: int, n_ch: int) -> TopLobe | None:
    """The exact top lobe of the first physical component ``c0``: an interface (its channel-mean
    index, as the flux models use it) or a conductor; ``None`` for a medium under the ambient."""
    comp0 = comps[c0]
    if comp0.kind == "interface":
        return TopLobe(np.full(n_ch, float(np.mean(comp0.eta))), np.zeros(n_ch), comp0.alpha)
    if comp0.kind == "conductor":
        return TopLobe(comp0.eta.copy(), comp0.kappa.copy(), comp0.alpha)
    return None


def lobe_asymmetry(dR: np.ndarray, dRG: np.ndarray) -> np.ndarray:
    """A lobe's asymmetry: the channel mean of dRG/dR over the channels with |dR| > LOBE_EPS,
    else 0 (``docs/tm6.md`` § Lobes). dR, dRG : (L, C, n); returns (L, n)."""
    valid = np.abs(dR) > LOBE_EPS
    n_valid = valid.sum(axis=1)
    g_sum = np.sum(np.where(valid, dRG, 0.0) / np.where(valid, dR, 1.0), axis=1)
    return np.where(n_valid > 0, g_sum / np.maximum(n_valid, 1), 0.0)


def make_lobes(
    mu_in: np.ndarray, energy: np.ndarray, alpha: np.ndarray, slots: list[Slot],
    top: TopLobe | None,
) -> Lobes:
    """Normalised :class:`Lobes` of the layout ``slots`` from flat energies (N, L, C) and
    roughnesses (N, L), reshaped to the batch of ``mu_in``; B lobes are retro-reflective."""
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
