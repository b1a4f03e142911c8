"""Composition of the component blocks by the adding method, order by order, and the tables of
the whole BSDF on the ambient ordinates.

For every Fourier order the components below the top surface are added bottom-up::

    R_new = R_j + Tb_j (I - R_below Rb_j)^-1 R_below T_j

(the fluxes of the inter-reflections between component j and everything below it summed as a
geometric series), and the delta parts (the diagonal of what keeps its direction) by the same
formula on scalars. At the top surface, ``Q = (I - R_B Rb_0)^-1 R_B`` is the reflection, at the
top of region 0, of everything below the top including the top's internal reflections. The part
of f that went below the top is then, on the ambient ordinates (o: out, i: in)::

    P_m[o, i] = n_0^2 sum_(l, k) D_m[l, o] Q_m[l, k] D_m[k, i] / W_l

where ``D_m`` is the top's transmission from each ambient ordinate into region 0 (a rough top:
its transmission matrix; a smooth top: the Fresnel transmittance on the diagonal; no top: the
identity), and the exit through the top uses reciprocity (the flux transmitted up from bin l
towards a direction o, per unit measure at o, is ``D[l, o] / W_l``). With a smooth or absent top
the delta part of Q is removed: its paths are purely specular, a delta lobe of the BSDF that f
does not contain. With media on top, the direct reflection of the first rough surface under them
is removed too: it is evaluated at the true directions.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from tm_core.kernels.ggx import SMOOTH_ALPHA
from tm_core.models.angular.components import Block, Quadrature, block, delta_scalars
from tm_core.models.angular.grid import Grid, make_grid
from tm_core.stack import Component, Stack

__all__ = ["LEAK", "System", "build", "delta_reflectance"]

#: Relative leak added to the diagonal of every (I - loop) matrix: ordinates totally reflected
#: on both sides of a lossless region form a closed loop (a singular matrix) that no light
#: reaches; with the leak their response is the series limit 0, any other loop changes by 1e-12
#: of itself.
LEAK = 1e-12


@dataclass(frozen=True, eq=False)
class System:
    """The direction-independent solution of a stack.

    ``top``: the top surface (the first component when it is an interface or the base), None
    when the stack starts with a medium; ``top_rough``: whether it is a rough one (its own
    reflection is evaluated at the true directions). ``exact``: the surface whose own
    reflection is evaluated at the true directions (a rough top, or the first rough surface under
    media on top), ``exact_tau`` (C,) the optical depth of the media above it.
    ``below``: the components under the top.
    ``mu_e`` (n_e,) descending cosines: the pole (1) and the ambient ordinates; ``P`` (n_e,
    n_e, M, C) the tables of f below the top at those cosines, [out, in, order, channel];
    ``albedo_e`` (C, n_e) what leaves the top after going below it (rough top), or the ratio of
    the scattered part of the albedo to its non-specular part (smooth or absent top, see
    :func:`_albedo_table`); ``n_channels``.
    """

    grid: Grid
    n_ambient: float
    top: Component | None
    top_rough: bool
    exact: Component | None
    exact_tau: np.ndarray
    below: tuple[Component, ...]
    mu_e: np.ndarray
    P: np.ndarray
    albedo_e: np.ndarray
    n_channels: int

    @cached_property
    def has_table(self) -> bool:
        """Whether any light that went below the top contributes to f."""
        return bool(np.any(self.P))


def _solve_loop(R_below: np.ndarray, Rb: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """(I (1 + LEAK) - R_below Rb)^-1 rhs, batched over orders and channels."""
    n = R_below.shape[-1]
    lhs = (1.0 + LEAK) * np.eye(n) - R_below @ Rb
    lead = np.broadcast_shapes(lhs.shape[:-2], rhs.shape[:-2])
    return np.linalg.solve(np.broadcast_to(lhs, lead + lhs.shape[-2:]),
                           np.broadcast_to(rhs, lead + rhs.shape[-2:]))


def _safe_ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    return np.divide(num, den, out=np.zeros(np.broadcast_shapes(num.shape, den.shape)),
                     where=den > 1e-300)


def _add(b: Block, R_below: np.ndarray, r_below: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Component ``b`` over the reflection (R_below, r_below) of everything below it."""
    assert b.T is not None and b.Rb is not None and b.Tb is not None
    assert b.t is not None and b.rb is not None and b.tb is not None
    Y = _solve_loop(R_below, np.broadcast_to(b.Rb, R_below.shape[:-2] + b.Rb.shape[-2:]),
                    np.broadcast_to(R_below @ b.T, R_below.shape[:-2] + (b.nb, b.na)))
    R = b.R + b.Tb @ Y
    k = b.t.shape[-1]
    n_ch = max(r_below.shape[0], b.r.shape[0], b.t.shape[0])
    r = np.array(np.broadcast_to(b.r, (n_ch, b.na)))
    r[:, :k] += _safe_ratio(b.tb * b.t * r_below[:, :k], 1.0 - r_below[:, :k] * b.rb[:, :k])
    return R, r


def delta_reflectance(comps: tuple[Component, ...], s: np.ndarray, n_ch: int) -> np.ndarray:
    """(C, len(s)) reflectance of the purely specular paths of the components ``comps`` (top to
    bottom, ending with the base) for light from above at invariants ``s``, by scalar adding."""
    rho = delta_scalars(comps[-1], s, n_ch)[0]
    for comp in reversed(comps[:-1]):
        r, t, rb, tb = delta_scalars(comp, s, n_ch)
        rho = r + _safe_ratio(tb * t * rho, 1.0 - rb * rho)
    return rho


def _top_entry(top: Component | None, blk: Block | None, g: Grid, n0: float,
               orders: int) -> tuple[np.ndarray, int, int]:
    """The top's entry matrices D (M or 1, 1, n_b, n_e), n_e, n_b (see the module docstring)."""
    n_e = g.count(n0)
    if top is None or blk is None:
        return np.eye(n_e)[None, None], n_e, n_e
    if top.alpha >= SMOOTH_ALPHA:
        assert blk.T is not None
        return blk.T, n_e, blk.nb
    assert blk.t is not None
    D = np.zeros((1, 1, blk.nb, n_e))
    k = np.arange(blk.t.shape[-1])
    D[0, 0, k, k] = blk.t[0]
    return D, n_e, blk.nb


def _scatters(c: Component) -> bool:
    """Whether a component scatters light out of its direction at all."""
    if c.kind == "medium":
        return bool(np.any(np.asarray(c.sigma_s) > 0))
    return c.kind == "diffuse" or c.alpha >= SMOOTH_ALPHA


def _exact_surface(top: Component | None, below: tuple[Component, ...],
                   n_ch: int) -> tuple[Component | None, np.ndarray, int]:
    """The surface whose own reflection is evaluated at the true directions: a rough top, or
    with media on top the first rough surface under them; the optical depth (C,) of the media
    above it and its index in ``below`` (-1 for the top)."""
    if top is not None:
        return (top if _scatters(top) else None), np.zeros(n_ch), -1
    tau = np.zeros(n_ch)
    for j, c in enumerate(below):
        if c.kind != "medium":
            ok = c.kind != "diffuse" and c.alpha >= SMOOTH_ALPHA
            return (c if ok else None), tau, j
        tau = tau + (np.asarray(c.sigma_s) + np.asarray(c.sigma_a)) * c.thickness
    return None, tau, -1


def build(stack: Stack, orders: int, n_mu: int, quad: Quadrature,
          progress: Callable[[float], None] | None = None) -> System:
    """The direction-independent solution of ``stack`` (see the module docstring).

    ``progress`` receives the fraction of the components' blocks built (0 to 1), after each.
    """
    comps = tuple(c for c in stack.components() if not c.is_null)
    n_ch, n0 = stack.n_channels, stack.ambient_ior
    idx = {n0} | {c.n_below for c in comps if c.kind == "interface"}
    g = make_grid(tuple(sorted(idx)), n_mu)
    first = comps[0]
    top = first if first.kind != "medium" else None
    below = comps[1:] if top is not None else comps
    top_rough = top is not None and top.kind != "diffuse" and top.alpha >= SMOOTH_ALPHA
    exact, tau, j_exact = _exact_surface(top, below, n_ch)
    mu_e = g.mu(n0)
    n_e = mu_e.size
    if not below or not any(_scatters(c) for c in comps):
        # a bare base (its reflection is all there is, evaluated analytically), or nothing
        # that scatters: f has no part below the top
        P = np.zeros((n_e + 1, n_e + 1, orders, n_ch))
        return System(g, n0, top, top_rough, exact, tau, below, np.concatenate([[1.0], mu_e]),
                      P, np.zeros((n_ch, n_e + 1)), n_ch)
    n_blocks = len(below) + (top is not None)
    blocks = []
    for c in below:
        blocks.append(block(c, g, n_ch, orders, quad))
        if progress is not None:
            progress(len(blocks) / n_blocks)
    R_B, r_B = blocks[-1].R, blocks[-1].r
    for b in reversed(blocks[:-1]):
        R_B, r_B = _add(b, R_B, r_B)
    R_B = np.broadcast_to(R_B, (orders, n_ch) + R_B.shape[-2:])
    r_B = np.broadcast_to(r_B, (n_ch, R_B.shape[-1]))
    top_blk = block(top, g, n_ch, orders, quad) if top is not None else None
    if progress is not None:
        progress(1.0)
    if top_blk is not None:
        assert top_blk.Rb is not None and top_blk.rb is not None
        Q = _solve_loop(R_B, np.broadcast_to(top_blk.Rb, R_B.shape), R_B)
        q = _safe_ratio(r_B, 1.0 - r_B * top_blk.rb)
    else:
        Q, q = R_B, r_B
    n_b = Q.shape[-1]
    D, n_e, _ = _top_entry(top, top_blk, g, n0, orders)
    if not top_rough:
        Q = Q.copy()
        k = np.arange(n_b)
        Q[:, :, k, k] -= q[None]
    QD = Q @ D  # (M, C, n_b, n_e)
    albedo_e = _albedo_table(top, top_blk, QD, comps, g, n0, n_ch)
    if exact is not None and j_exact >= 0:
        # the first rough surface under the top media: its direct reflection (through the
        # media's unscattered transmission) is evaluated exactly, so it leaves the tables
        t = np.exp(-tau[:, None] / np.maximum(g.mu(n0), 1e-300)[None, :])  # (C, n_e)
        QD = QD - t[None, :, :, None] * blocks[j_exact].R * t[None, :, None, :]
    W = g.weight[:n_b]
    P = n0 * n0 * (np.swapaxes(D, -1, -2) / W[None, None, None, :]) @ QD
    P, albedo_e, mu_e = _with_pole(np.transpose(P, (2, 3, 0, 1)), albedo_e, mu_e)
    return System(g, n0, top, top_rough, exact, tau, below, mu_e, np.ascontiguousarray(P),
                  albedo_e, n_ch)


def _with_pole(P: np.ndarray, albedo_e: np.ndarray,
               mu_e: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tables with a node at the pole (mu = 1) prepended: order 0 and the albedo
    extrapolated from the first ordinates by the Lagrange polynomial in the cosine (a smooth
    function of the direction is analytic in the cosine at the pole), at least 0; the higher
    orders 0 (a smooth function has no azimuthal dependence at the pole)."""
    k = min(4, mu_e.size)
    if k < 2:
        return P, albedo_e, mu_e
    xs = mu_e[:k]
    lam = np.array([np.prod([(1.0 - xs[m]) / (xs[j] - xs[m]) for m in range(k) if m != j])
                    for j in range(k)])

    def pole(a: np.ndarray, axis: int) -> np.ndarray:
        head = np.tensordot(lam, np.take(a, np.arange(k), axis=axis), axes=(0, axis))
        return np.concatenate([np.expand_dims(np.maximum(head, 0.0), axis), a], axis=axis)

    P = pole(pole(P, 0), 1)
    P[0, :, 1:] = 0.0
    P[:, 0, 1:] = 0.0
    return P, pole(albedo_e, 1), np.concatenate([[1.0], mu_e])


def _albedo_table(top: Component | None, top_blk: Block | None, QD: np.ndarray,
                  comps: tuple[Component, ...], g: Grid, n0: float, n_ch: int) -> np.ndarray:
    """(C, n_e) per ambient ordinate: the flux that leaves the top after going below it (rough
    top), or for a smooth or absent top the ratio of the scattered part of the albedo to its
    non-specular part ``1 - S`` (S: the albedo of the purely specular paths), which is 1 for a
    lossless stack and smooth in the cosine (the exact S is applied per direction)."""
    if top_blk is not None and top is not None and top.alpha >= SMOOTH_ALPHA:
        assert top_blk.Tb is not None
        u = top_blk.Tb[0].sum(axis=-2)  # (1, n_b): the flux that escapes from each bin
        return np.einsum("cl,cle->ce", np.broadcast_to(u, (n_ch, u.shape[-1])), QD[0])
    u = np.ones((n_ch, QD.shape[-2]))
    if top_blk is not None:
        assert top_blk.tb is not None
        u[:] = 0.0
        u[:, :top_blk.tb.shape[-1]] = top_blk.tb
    scat = np.einsum("cl,cle->ce", u, np.broadcast_to(QD[0], (n_ch,) + QD.shape[-2:]))
    spec = delta_reflectance(comps, g.s[:g.count(n0)], n_ch)
    return _safe_ratio(scat, 1.0 - spec)
