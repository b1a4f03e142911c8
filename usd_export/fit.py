"""Fit targets -> ``generalized_schlick_bsdf`` parameters (pure NumPy and SciPy).

(Over 600 lines: one fit whose steps share the lobes' moments: roughness and its curve, weight
and exponent, colours, the joint balance.)

The model's lobes have energies (and, for tm6 and tmx, roughnesses) that depend on the incident
angle; a MaterialX network has constants. Each exported lobe (one model lobe or a merged group,
:mod:`usd_export.merge`) gets

* one constant GGX roughness ``alpha``: the energy-weighted mean of the group's roughness over
  the incident angles (weighted by the cosine-weighted hemisphere measure mu dmu, i.e. by how much
  each angle contributes under uniform light), or the top interface's exact alpha for the exact
  top lobe (:func:`representative_alpha`); with ``alpha_view``, a lobe of one model lobe whose
  roughness varies with the angle also a roughness curve of N.V (:func:`alpha_curve`), and its
  moments are taken at the curve's roughness at each angle;
* a Schlick curve ``F(V.H) = color0 + (color90 - color0) (1 - V.H)^exponent`` (color82 = 1)
  and the node ``weight`` w, chosen so that the lobe's *rendered* directional albedo -- the
  integral of w D F G2 comp / (4 N.V) with MaterialX's energy compensation
  comp = 1 + F (1 - Ess) / Ess, see :mod:`usd_export.network` -- follows the group's energy over
  the fit angles (least squares); under a coat (``fit_targets(under=coat)``) the integral
  carries the coat's throughput at each quadrature node, so it is the albedo that reaches the
  viewer through MaterialX's layer. The energy model is quadratic in the colours (comp contains
  F); w < 1 with brighter colours lets the compensation keep a dim rough lobe's albedo flat in
  mu. (w, exponent) are the soft minimum of the error over a fixed grid (one per lobe, shared
  by the channels), the colours are solved per channel by Gauss-Newton from both corners of
  their box (:func:`fit_targets`);
* then (``balance``) all lobes' colours are re-solved together so that their *sum* (plus the
  coat's difference to its model lobe, ``offset``) follows the model's total albedo, each lobe
  held near its own target with weight lam (:func:`_balance`);
* with ``environment`` (the view scales on), every colour fit also holds each lobe's albedo
  under MaterialX's environment lighting to its albedo under a light (:func:`environment_moments`,
  docs/export.md section 15): the lobes come out nearly flat.

Every step is continuous in the targets (but for the colours' choice between two equally good
solutions, :func:`_solve_colors`), so one fit serves ``convert`` and the bake (which
interpolates fits made on a grid of stacks). The parameters are rounded to ``SIG_DIGITS``
significant digits before the albedo that is reported is computed, so the reported albedo is the
one of the parameters written. docs/export.md (sections 11, 12) describes what the exported
network can and cannot follow.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tm_core.kernels.ggx import ALPHA_MIN
from tm_core.kernels.numerics import TINY
from usd_export import network
from usd_export.network import GSLobe
from usd_export.view import ViewScale, fit_view_scale

__all__ = [
    "ALPHA_KNOTS",
    "ALPHA_VIEW_SPREAD",
    "DEFAULT_MAX_LOBES",
    "EXPONENT_RANGE",
    "FIT_THETA_DEG",
    "SIG_DIGITS",
    "LobeTarget",
    "alpha_curve",
    "binned_weights",
    "environment_moments",
    "fit_target",
    "fit_targets",
    "representative_alpha",
    "round_sig",
    "theta_weights",
]

#: Incident polar angles (degrees) the energies are fitted and measured on: every 2 deg to 88,
#: plus 89 (mu = 0.017).
FIT_THETA_DEG = np.r_[np.arange(0.0, 89.0, 2.0), 89.0]
#: Range of the Schlick exponent. Below 1, (1 - V.H)^p is infinitely steep at back-scatter
#: (V.H -> 1), where MaterialX's float32 differs from float64 by up to 21 % for p = 0.078; from
#: p = 1 on the float32 error of the power stays below 1e-4 of F once 1 - V.H > 1e-7. Measured
#: on the examples and the validation suite: flooring the exponent at 1 (was 0.012) changed
#: the mean of the worst albedo errors from 0.052 to 0.049 and the mean BRDF rel. L1 from 0.134
#: to 0.132.
EXPONENT_RANGE = (1.0, 40.0)
#: The search of each lobe's node weight w and Schlick exponent p (:func:`_weight_and_exponent`)
#: in z = (log(w / peak), log p), peak the target's largest energy, w in [peak, 1], p in
#: ``EXPONENT_RANGE``: the cost (the least-squares energy error of the best colours) on a
#: ``SEARCH_GRID`` of (w, p) nodes even in z; z = their soft minimum, the mean of the nodes
#: weighted by exp(-(f - f_min) / T), T = ``SEARCH_TEMPERATURE`` (f_min + ``SEARCH_FLOOR`` per
#: channel); then ``SEARCH_POLISH`` damped Newton steps along each axis (:func:`_polish_step`).
#: Each step is continuous in the targets: where two minima trade places the soft minimum moves
#: from one to the other over a range of stacks, where an argmin or a local search from a fixed
#: start (used before) jumps, and where the error is flat in w or p (a sharp lobe, whose
#: weight hardly matters) it takes the middle of the flat range. Measured on the bake's example
#: (`examples/textured/dusty_gold_textured.json`, 65 stacks along the coat's roughness, the
#: others at their middles): the local search's largest second difference of the exported
#: albedo was 0.023 (a jump at alpha 0.285-0.288), this search's 0.002 (the model's 0.0008);
#: along the dust's thickness 0.013 and 0.009 (where an exponent leaves its floor fast).
#: Measured alternatives: a 7 x 10 grid recovers representable lobes only to 2e-2; T = 0.3
#: raises the 18 stacks' mean BRDF rel. L2 from 0.202 to 0.225; a 2-D Newton polish with a
#: trust region recovers every representable lobe tested within 5e-4 but makes the fit steeper
#: (the bake benchmark's texels within 0.005 of their own exports: 317 of 400, against 384).
SEARCH_GRID = (9, 12)
SEARCH_TEMPERATURE = 0.1
SEARCH_FLOOR = 1e-8
SEARCH_POLISH = 6
POLISH_DAMPING = 0.25
#: Colour iterations per cost evaluation of the search (Gauss-Newton from each corner).
SEARCH_COLOR_ITERS = 3
#: Lawson rounds of the colours of a lobe fitted alone (a bare conductor: no coat, one lobe):
#: the largest albedo error over the angles, not the mean square, made small.
MINIMAX_ROUNDS = 4
#: Ridge of the joint colour balance towards each lobe's own least-squares colours, per fit
#: angle: it makes the balance's minimum unique where the lobes' sum is all that is seen (energy
#: can move between lobes of the same albedo at no cost), so the balance is continuous in the
#: targets. Measured on the examples and the validation suite (mean over stacks of the max albedo
#: error at 0-89 / 0-80 deg): 1e-5 0.066 / 0.021, 1e-4 0.065 / 0.019, 1e-3 0.069 / 0.020.
BALANCE_RIDGE = 1e-4
#: Schlick exponent written for a lobe whose two colours are equal (the exponent is then unseen),
#: and for the black lobe of a black stack: the classic Schlick curve.
FLAT_EXPONENT = 5.0
#: Significant digits of exported parameters (deterministic, float32-safe).
SIG_DIGITS = 6
#: The default largest number of exported lobes per material, the one definition (``convert``,
#: ``fit_stack``, ``merge_targets`` and the HTTP service take theirs from here).
DEFAULT_MAX_LOBES = 8


def round_sig(x: np.ndarray | float, digits: int = SIG_DIGITS) -> np.ndarray:
    """Round to ``digits`` significant digits (deterministic text in USD/MaterialX files)."""
    a = np.asarray(x, dtype=float)
    a = np.where(np.abs(a) < 1e-200, 0.0, a)     # (denormals would overflow the scale)
    with np.errstate(divide="ignore"):
        mag = np.where(a != 0, np.floor(np.log10(np.abs(np.where(a != 0, a, 1.0)))), 0.0)
    scale = 10.0 ** (digits - 1 - mag)
    return np.round(a * scale) / scale


def theta_weights(theta_deg: np.ndarray) -> np.ndarray:
    """Cosine-weighted hemisphere measure mu sin(theta) dtheta of each angle (M,), M = angles.

    Each angle stands for the cell between the midpoints to its neighbours (the first cell starts
    at the first angle, the last ends at 90 deg); sin(theta) is floored at 1e-3 so that normal
    incidence keeps a small weight.
    """
    th = np.radians(theta_deg)
    edges = np.concatenate([[th[0]], 0.5 * (th[1:] + th[:-1]), [np.pi / 2]])
    return np.cos(th) * np.sin(th).clip(1e-3) * np.diff(edges)


@dataclass(frozen=True)
class LobeTarget:
    """What one exported lobe must reproduce, on the fit angles ``FIT_THETA_DEG`` (M of them).

    energy : (M, C)   the group's directional albedo at each incident angle (>= 0)
    alpha : (M,)      the group's model roughness at each angle (energy-weighted within a group)
    retro : bool      centred on the retro-reflection direction
    members : tuple of int   model lobe indices merged into this target
    fixed_alpha : float or None   exact roughness (the top-interface lobe), used as is
    """

    energy: np.ndarray
    alpha: np.ndarray
    retro: bool
    members: tuple[int, ...]
    fixed_alpha: float | None = None

    @property
    def peak(self) -> float:
        return float(self.energy.max()) if self.energy.size else 0.0


def representative_alpha(target: LobeTarget, theta_deg: np.ndarray = FIT_THETA_DEG) -> float:
    """The one roughness exported for ``target`` (module docstring), in [ALPHA_MIN, 1].

    ``fixed_alpha`` if set; else the mean of ``alpha`` weighted by :func:`theta_weights` times the
    channel-mean energy (the plain mean if the target has no energy). ``ALPHA_MIN`` is
    ``tm_core.kernels.ggx.ALPHA_MIN`` (1e-4), the models' smooth-lobe roughness.
    """
    if target.fixed_alpha is not None:
        return float(np.clip(target.fixed_alpha, ALPHA_MIN, 1.0))
    w = theta_weights(theta_deg) * target.energy.mean(axis=-1)
    if w.sum() <= 0:
        return float(np.clip(target.alpha.mean(), ALPHA_MIN, 1.0))
    return float(np.clip((w * target.alpha).sum() / w.sum(), ALPHA_MIN, 1.0))


#: A target's roughness is written as a curve of N.V (``GSLobe.alpha_view``) where its model
#: roughness departs from the representative one by more than this fraction of it at some angle
#: that carries energy (the model's lobes under a rough coat widen towards grazing: 0.13 at
#: normal view to 0.83 at 80 deg for a clear alpha 0.3 coat over a mirror; its exported lobe
#: with one roughness, 0.22, gave that stack's BRDF rel. L1 0.33). Below it a constant is
#: written: the curve's nodes (14 per lobe) would change the lobe by less than its fit's error.
ALPHA_VIEW_SPREAD = 0.15
#: An angle "carries energy" where its share of the target's energy (theta_weights times the
#: channel mean) is at least this fraction of the largest share.
ALPHA_VIEW_ENERGY = 1e-3
#: Viewing angles (degrees) of the roughness curves' knots: a subset of the view scales'
#: (``usd_export.view.VIEW_KNOTS_DEG``), so that the curves share their hinge nodes.
ALPHA_KNOTS_DEG = (84.0, 75.0, 65.0, 55.0, 40.0)
ALPHA_KNOTS = tuple(float(np.cos(np.radians(t))) for t in ALPHA_KNOTS_DEG)


def alpha_curve(target: LobeTarget, theta_deg: np.ndarray = FIT_THETA_DEG,
                force: bool = False) -> ViewScale | None:
    """The roughness curve of N.V for ``target`` (``GSLobe.alpha_view``), or None for a
    constant: the model's roughness ``target.alpha`` at the angles that carry energy
    (``ALPHA_VIEW_ENERGY``), fitted by :func:`usd_export.view.fit_view_scale` (grey, in [0, 1]).
    None for the exact top lobe (``fixed_alpha``), a target without energy, and (unless
    ``force``) one whose roughness stays within ``ALPHA_VIEW_SPREAD`` of the representative
    or that merges several model lobes: their energy-weighted roughness is not the width of the
    one lobe that best follows their mixture (measured with curves on merged groups too:
    forward_chromium's BRDF rel. L1 0.058 -> 0.078, two_coats_titanium 0.041 -> 0.048; on
    single lobes only the 18 example and suite stacks' mean went 0.103 -> 0.084)."""
    if target.fixed_alpha is not None or (len(target.members) > 1 and not force):
        return None
    w = theta_weights(theta_deg) * target.energy.mean(axis=-1)
    if not np.any(w > 0):
        return None
    sel = w >= ALPHA_VIEW_ENERGY * w.max()
    rep = representative_alpha(target, theta_deg)
    a = np.clip(target.alpha, ALPHA_MIN, 1.0)
    if not force and np.max(np.abs(a[sel] - rep)) <= ALPHA_VIEW_SPREAD * rep:
        return None
    mu = np.cos(np.radians(theta_deg))[sel]
    return fit_view_scale(mu, np.ones((mu.size, 1)), a[sel, None], ALPHA_KNOTS, above_one=False)


def _lobe_alphas(targets: Sequence[LobeTarget], theta_deg: np.ndarray,
                 alpha_view: bool | Sequence[bool]) -> tuple[np.ndarray, list[ViewScale | None]]:
    """The representative roughness of each target (K,) and its curve (or None), per
    ``fit_targets``' ``alpha_view``."""
    reps = np.array([round_sig(representative_alpha(t, theta_deg)) for t in targets])
    if isinstance(alpha_view, bool):
        curves = [alpha_curve(t, theta_deg) if alpha_view else None for t in targets]
    else:
        if len(alpha_view) != len(targets):
            raise ValueError(f"alpha_view: one flag per target ({len(targets)}), got "
                             f"{len(alpha_view)}")
        curves = [alpha_curve(t, theta_deg, force=True) if on else None
                  for t, on in zip(targets, alpha_view, strict=True)]
    return reps, curves


#: Weight of the environment rows of ``fit_targets(environment=True)`` (the lobes' gaps between
#: MaterialX's environment and direct paths, target 0) against the direct rows. Measured on the
#: 18 example and suite stacks with the view scales (max gap over 0-85 deg by
#: ``usd_export.environment``, mean and worst over stacks; BRDF rel. L1 mean): 0 (off) 0.027,
#: 0.053, 0.084; 100 0.0044, 0.012, 0.076; 1e3 0.0034, 0.010, 0.064; 1e4 0.0030, 0.0097,
#: 0.061; 1e6 0.0030, 0.0097, 0.062. The joint balance's ridge grows with the rows' total
#: weight, so it holds the lobes' own solutions as it did. (Gap moments taken with the coat's
#: environment throughput instead darkened lobes under a coat towards black at weight 100.)
ENV_WEIGHT = 1e4


def environment_moments(mom: np.ndarray, mu: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The moments (K, M, 5) whose energy (``network.energy_from_moments``) is the lobes' albedo
    under MaterialX's environment lighting, from their direct moments ``mom`` (K, M, 5) at view
    cosines ``mu`` (M,) for exponents ``p`` (K,).

    Under the environment the compensation takes F at N.V (``usd_export.environment``): E_env =
    w (c0 m0 + c90 m1) (1 + k F(mu)) = the direct energy model with the moments
    (m0, m1, (1 - s) m0, ((1 - s) m1 + s m0) / 2, s m1), s = (1 - mu)^p. A flat Schlick curve
    (c0 = c90) has the same albedo under both (m0 + m1 = m2 + 2 m3 + m4)."""
    m0, m1 = mom[..., 0], mom[..., 1]
    s = np.power(1.0 - np.asarray(mu, dtype=float)[None, :], np.asarray(p, dtype=float)[:, None])
    return np.stack([m0, m1, (1.0 - s) * m0, 0.5 * ((1.0 - s) * m1 + s * m0), s * m1], axis=-1)


def _with_environment(mom: np.ndarray, mu: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``mom`` (K, M, 5) with rows appended whose energy is each lobe's gap between MaterialX's
    environment lighting and its direct lights (``fit_targets(environment=True)``): the
    difference of :func:`environment_moments` and ``mom``, scaled by sqrt(``ENV_WEIGHT``), with
    target 0. The rows pull a lobe's two colours towards one another, not towards black. The
    moments are the direct ones, a coat's throughput at each node included: the part of the gap
    a coat makes (its throughput under the environment takes F at N.V as well) is not the
    lobe's to fix."""
    return np.concatenate([mom, np.sqrt(ENV_WEIGHT) * (environment_moments(mom, mu, p) - mom)],
                          axis=1)


# ---------------------------------------------------------------------------------------------
# The colours of a lobe, for given moments: least squares, asymmetric, minimax
# ---------------------------------------------------------------------------------------------

def _phi(c0: np.ndarray, c90: np.ndarray) -> np.ndarray:
    """Monomials phi = (c0, c90, c0^2, c0 c90, c90^2, 1) (..., 6, 1)."""
    phi = np.empty(c0.shape + (6, 1))
    phi[..., 0, 0], phi[..., 1, 0], phi[..., 2, 0] = c0, c90, c0 * c0
    phi[..., 3, 0], phi[..., 4, 0], phi[..., 5, 0] = c0 * c90, c90 * c90, 1.0
    return phi


def _design(mom: np.ndarray, k: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Residual coefficients U (..., M, C, 6): r = U . phi(c) (see :func:`_solve_colors`)."""
    bshape = np.broadcast_shapes(mom.shape[:-1], k.shape)
    m0, m1 = (np.broadcast_to(mom[..., i], bshape) for i in range(2))
    u = np.stack([m0, m1, k * mom[..., 2], 2.0 * k * mom[..., 3], k * mom[..., 4]], axis=-1)
    shape = np.broadcast_shapes(u.shape[:-1], e.shape[:-1]) + (e.shape[-1], 5)
    u = np.broadcast_to(u[..., None, :], shape)
    return np.concatenate([u, -np.broadcast_to(e, shape[:-1])[..., None]], axis=-1)


def _solve_colors(mom: np.ndarray, k: np.ndarray, e: np.ndarray, omega: np.ndarray,
                  iters: int = 10, upper: np.ndarray | float = 1.0, want_max: bool = True,
                  corners: tuple[bool, ...] = (False, True)
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """Least-squares c0, c90 in [0, upper] for E(c) = c0 m0 + c90 m1 + k (c0^2 m2 + 2 c0 c90 m3
    + c90^2 m4).

    mom : (..., M, 5) moments; k : (..., M); e : (..., M, C) target; omega : (M,) or (..., M, C)
    weights (all leading axes broadcast).

    The residual is linear in the monomials phi(c) = (c0, c90, c0^2, c0 c90, c90^2, 1), r_m =
    U_m . phi, so the weighted sum of squares is phi^T G phi with the 6 x 6 Gram matrix
    G = sum_m w_m U_m U_m^T, computed once; Gauss-Newton steps (gradient J^T G phi, normal matrix
    J^T G J, J = d phi / d c) then cost nothing per angle. Steps are projected onto the box
    [0, upper]^2 (``upper`` broadcasts to (..., C)), with a tiny ridge towards c90 = c0 so that
    an exponent the data cannot see leaves a constant weight.

    The problem is not convex (the compensation is quadratic in the colours), so ``iters`` steps
    are taken from each of ``corners`` (False: c = 0, where the first step is the exact solve
    of the uncompensated, linear model; True: c = upper) and the smaller error is kept,
    element by element. One start alone can slide into another local minimum as the targets
    change, and its error then jumps; the best of both corners jumps only where two minima
    are equally good. Returns c0, c90 (..., C), the largest absolute residual over the angles
    (..., C; None unless ``want_max``) and the weighted sum of squares (..., C).
    """
    U = _design(mom, k, e)                                                  # (..., M, C, 6)
    W = np.broadcast_to(omega[:, None] if omega.ndim == 1 else omega, U.shape[:-1])
    Ut = np.moveaxis(U, -3, -2)                                             # (..., C, M, 6)
    G = np.swapaxes(Ut * np.moveaxis(W, -2, -1)[..., None], -1, -2) @ Ut    # (..., C, 6, 6)
    lam = 1e-8 * float(np.mean(W.sum(-2)))
    best: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
    for corner in corners:
        got = _descend(G, lam, upper, iters, corner)
        if best is None:
            best = got
        else:
            win = got[3] < best[3]
            best = (np.where(win, got[0], best[0]), np.where(win, got[1], best[1]),
                    np.where(win[..., None, None], got[2], best[2]),
                    np.minimum(got[3], best[3]))
    assert best is not None, "corners is empty"
    c0, c90, phi, f_cur = best
    rmax = None
    if want_max:
        rmax = np.abs((Ut @ phi)[..., 0]).max(-1)
    return c0, c90, rmax, f_cur


def _descend(G: np.ndarray, lam: float, upper: np.ndarray | float, iters: int,
             from_upper: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Projected Gauss-Newton of :func:`_solve_colors` on the Gram matrices G (..., C, 6, 6)
    from c = 0 or c = upper: (c0, c90, phi (..., C, 6, 1), weighted sum of squares).

    Per step, one product G [phi | J] gives the gradient J^T G phi and the normal matrix
    J^T G J, and one product G [phi_1 | phi_2] the errors phi_j^T G phi_j of both candidates."""
    c0 = np.zeros(G.shape[:-2])
    if from_upper:
        c0 = c0 + upper
    c90 = c0.copy()
    x = np.zeros(c0.shape + (6, 3))                # [phi | d phi / d c]: only 6 entries vary
    x[..., 5, 0] = x[..., 0, 1] = x[..., 1, 2] = 1.0
    cand = np.zeros(c0.shape + (6, 2))             # the candidates' phi, side by side
    cand[..., 5, :] = 1.0

    def fill_phi(out: np.ndarray, a: np.ndarray, b: np.ndarray) -> None:
        out[..., 0], out[..., 1], out[..., 2] = a, b, a * a
        out[..., 3], out[..., 4] = a * b, b * b

    fill_phi(x[..., 0], c0, c90)
    f_cur = np.einsum("...i,...ij,...j->...", x[..., 0], G, x[..., 0])       # SSE at the start
    steps = np.array((1.0, 0.35)).reshape((2,) + (1,) * c0.ndim)
    for _ in range(iters + 1):
        x[..., 2, 1], x[..., 3, 1] = 2.0 * c0, c90
        x[..., 3, 2], x[..., 4, 2] = c0, 2.0 * c90
        gx = G @ x                                                          # (..., C, 6, 3)
        g0 = np.einsum("...i,...i->...", x[..., 1], gx[..., 0])
        g9 = np.einsum("...i,...i->...", x[..., 2], gx[..., 0])
        h00 = np.einsum("...i,...i->...", x[..., 1], gx[..., 1])
        h01 = np.einsum("...i,...i->...", x[..., 1], gx[..., 2])
        h11 = np.einsum("...i,...i->...", x[..., 2], gx[..., 2])
        d = c0 - c90
        g0, g9 = g0 + lam * d, g9 - lam * d
        a00, a01, a11 = h00 + lam, h01 - lam, h11 + lam
        det = a00 * a11 - a01 * a01
        det = np.where(det > 0, det, TINY)
        d0, d9 = (a11 * g0 - a01 * g9) / det, (a00 * g9 - a01 * g0) / det
        # Backtracking over a few step lengths (the compensation term makes the problem
        # strongly nonlinear for small node weights): keep the best projected candidate.
        t0 = np.clip(c0 - steps * d0, 0.0, upper)
        t9 = np.clip(c90 - steps * d9, 0.0, upper)
        fill_phi(cand[..., 0], t0[0], t9[0])
        fill_phi(cand[..., 1], t0[1], t9[1])
        f = np.einsum("...ij,...ij->...j", cand, G @ cand)                  # (..., C, 2)
        better = f[..., 0] < f_cur
        best0, best9 = np.where(better, t0[0], c0), np.where(better, t9[0], c90)
        best_f = np.minimum(f[..., 0], f_cur)
        better = f[..., 1] < best_f
        c0, c90 = np.where(better, t0[1], best0), np.where(better, t9[1], best9)
        f_cur = np.minimum(f[..., 1], best_f)
        fill_phi(x[..., 0], c0, c90)
    return c0, c90, x[..., 0][..., None].copy(), f_cur


# ---------------------------------------------------------------------------------------------
# Moments: exact, or from a histogram of V.H for scanning many exponents
# ---------------------------------------------------------------------------------------------

def binned_weights(x: np.ndarray, w: np.ndarray, n_bins: int = 129) -> np.ndarray:
    """Quadrature weights (N, Q) binned by V.H (N, Q) onto a uniform grid with hat weights.

    Returns (N, n_bins).
    Moments of any function of V.H are then one small matrix product (second-order accurate),
    so scanning exponents costs no N * Q powers.
    """
    n = x.shape[0]
    pos = np.clip(x, 0.0, 1.0) * (n_bins - 1)
    i0 = np.minimum(pos.astype(int), n_bins - 2)
    fr = pos - i0
    base = (np.arange(n) * n_bins)[:, None]
    hist = (np.bincount((base + i0).ravel(), (w * (1.0 - fr)).ravel(), n * n_bins)
            + np.bincount((base + i0 + 1).ravel(), (w * fr).ravel(), n * n_bins))
    return hist.reshape(n, n_bins)


def _basis(exponents: np.ndarray, n_bins: int) -> np.ndarray:
    """(..., B, 5): (1-s), s, (1-s)^2, s(1-s), s^2 on the bin nodes, s = (1 - x)^p."""
    xb = np.linspace(0.0, 1.0, n_bins)
    s = np.power(1.0 - xb, np.asarray(exponents, dtype=float)[..., None])
    t = 1.0 - s
    return np.stack([t, s, t * t, s * t, s * s], axis=-1)


def _exact_moments(x: np.ndarray, w: np.ndarray, exponent: np.ndarray) -> np.ndarray:
    """Moments (N, 5) of N quadrature rows, each with its own exponent (N,) or one for all."""
    return network.schlick_moments(x, w, np.asarray(exponent, dtype=float).reshape(-1, 1))


def fit_targets(targets: Sequence[LobeTarget], theta_deg: np.ndarray = FIT_THETA_DEG,
                balance: float | None = None, under: network.Leaf | None = None,
                offset: np.ndarray | None = None, alpha_view: bool | Sequence[bool] = False,
                environment: bool = False) -> list[tuple[GSLobe, np.ndarray]]:
    """Fit every target; returns (exported lobe, its rendered albedo (M, C)) per target.

    Energy model of a lobe with node weight w and colours c = a / w (a: "effective" colours):
    E = a m0 + b m1 + (k / w) (a^2 m2 + 2 a b m3 + b^2 m4), k = (1 - Ess) / Ess, a, b in [0, w].
    A small w makes the compensation term carry the energy, which keeps a dim rough lobe's
    albedo flat in mu (with w = 1 it would follow c Ess(mu), rising towards grazing).

    All targets are fitted in one vectorised pass: one quadrature (``network.vndf_quadrature``)
    of K lobes x M angles; the node weight and the exponent as a soft minimum over a fixed
    grid (:func:`_weight_and_exponent`); then, with exact moments, the colours by least
    squares. Every step is a continuous function of the targets (no argmin over a grid, no
    switch between solvers), so neighbouring stacks get neighbouring parameters (the bake
    interpolates them, docs/export.md section 12). Parameters are rounded to ``SIG_DIGITS``
    significant digits (the exponent to 4) before the final albedo is computed, so that albedo
    is the one of the parameters actually written; a lobe whose two colours round to within
    1e-5 of each other is written with color90 = color0 and exponent ``FLAT_EXPONENT``.
    Colours have the targets' channel count C. With ``balance`` (the weight lam of the
    per-lobe terms) and more than one target or an ``offset``, the colours are finally
    re-solved jointly so that the lobes' sum follows the summed targets (:func:`_balance`).

    ``under``: the neutral node every lobe is layered under (the coat); the lobes' albedos are
    then those that reach the viewer through it, ``network.vndf_quadrature(..., under=)``.
    ``offset`` (M, C): added to the summed targets of the joint balance (the model's coat lobe
    minus the exported coat's albedo, so the sum makes up for the coat's difference).
    ``alpha_view``: True gives a target whose model roughness varies with the angle a curve of
    N.V (:func:`alpha_curve`; the lobe's moments are then taken at the curve's roughness at
    each angle); a sequence of flags, one per target, forces a curve or none (a given
    topology's); False (the default) one roughness per lobe. ``environment``: the colour fits
    also hold each lobe's albedo under MaterialX's environment lighting to its albedo under a
    light (rows of :func:`_with_environment`, weight ``ENV_WEIGHT``; what ``fit_stack`` does
    with the view scales, which then carry the colour over the angle).
    """
    if not targets:
        return []
    mu = np.cos(np.radians(theta_deg))
    m, kn = mu.size, len(targets)
    alphas, curves = _lobe_alphas(targets, theta_deg, alpha_view)
    a_km = np.stack([np.clip(c.at(mu)[:, 0], network.EPS, 1.0) if c is not None
                     else np.full(m, a) for a, c in zip(alphas, curves, strict=True)])  # (K, M)
    retro = np.repeat(np.array([t.retro for t in targets], dtype=bool), m)
    x, w, _ = network.vndf_quadrature(np.tile(mu, kn), a_km.reshape(-1), under=under,
                                      retro=retro)                              # (K*M, Q)
    ess = network.ess_analytic(mu[None, :], a_km)                               # (K, M)
    k = (1.0 - ess) / ess
    omega = np.full(m, 1.0 / m)
    e = np.stack([t.energy for t in targets])                                  # (K, M, C)
    wsel, p = _weight_and_exponent(binned_weights(x, w), k, e,
                                   np.array([t.peak for t in targets]), omega)
    wsel, p = round_sig(wsel), round_sig(p, 4)
    mom_p = _exact_moments(x, w, np.repeat(p, m)).reshape(kn, m, 5)
    up = wsel[:, None]
    def stack(mom: np.ndarray, p_: np.ndarray) -> np.ndarray:
        return _with_environment(mom, mu, p_) if environment else mom

    def rows(v: np.ndarray) -> np.ndarray:
        return np.concatenate([v, v], axis=1) if environment else v

    omega_s = np.concatenate([omega, omega]) if environment else omega
    e_s = np.concatenate([e, np.zeros_like(e)], axis=1) if environment else e
    a_eff, b_eff, _, _ = _solve_colors(stack(mom_p, p), rows(k) / up, e_s, omega_s, iters=6,
                                       upper=up)
    c0 = round_sig(np.clip(a_eff / up, 0.0, 1.0))
    c90 = round_sig(np.clip(b_eff / up, 0.0, 1.0))
    flat = np.all(np.abs(c90 - c0) <= 1e-5, axis=-1)
    c90 = np.where(flat[:, None], c0, c90)
    p = np.where(flat, FLAT_EXPONENT, p)
    mom_f = np.where(flat[:, None, None],
                     _exact_moments(x, w, np.array(FLAT_EXPONENT)).reshape(kn, m, 5)
                     if flat.any() else mom_p, mom_p)
    if balance is not None and (kn > 1 or offset is not None):
        c0, c90 = _balance(stack(mom_f, p), rows(k), wsel, c0, c90, e_s,
                           np.full(kn, float(balance)),
                           None if offset is None else np.concatenate(
                               [offset] + ([np.zeros_like(offset)] if environment else [])),
                           m * (1.0 + ENV_WEIGHT) if environment else None)
    else:
        a_eff, b_eff = _minimax_colors(stack(mom_f, p), rows(k) / up, e_s, upper=up)
        c0 = round_sig(np.clip(a_eff / up, 0.0, 1.0))
        c90 = np.where(flat[:, None], c0, round_sig(np.clip(b_eff / up, 0.0, 1.0)))
    energy = wsel[:, None, None] * network.energy_from_moments(mom_f, k, c0[:, None, :],
                                                               c90[:, None, :])
    out = []
    for i, t in enumerate(targets):
        lobe = GSLobe(tuple(float(v) for v in c0[i]), tuple(float(v) for v in c90[i]),
                      float(p[i]), float(alphas[i]), bool(t.retro), float(wsel[i]), curves[i])
        out.append((lobe, energy[i]))
    return out


def _minimax_colors(mom: np.ndarray, k: np.ndarray, e: np.ndarray, upper: np.ndarray,
                    rounds: int = MINIMAX_ROUNDS) -> tuple[np.ndarray, np.ndarray]:
    """Effective colours (K, C) towards the smallest *largest* energy error over the angles, for
    lobes fitted on their own (no joint balance): Lawson's algorithm, ``rounds`` weighted least
    squares, each angle's weight multiplied by its absolute residual (plus a floor so that no
    angle drops out), per channel. The last round is returned (a fixed number of continuous
    steps, so the result is continuous in the targets). mom : (K, M, 5); k : (K, M)
    compensation factor over the node weight; e : (K, M, C); upper : (K, 1) node weights.
    """
    m = mom.shape[-2]
    omega = np.full(e.shape, 1.0 / m)
    for i in range(rounds):
        c0, c90, _, _ = _solve_colors(mom, k, e, omega, iters=6, upper=upper)
        if i == rounds - 1:
            break
        r = np.abs(network.energy_from_moments(mom, k, c0[..., None, :], c90[..., None, :]) - e)
        omega = omega * (r + 1e-3 * r.max(-2, keepdims=True) + 1e-12)
        omega = omega / omega.sum(-2, keepdims=True)
    return c0, c90


def _search_cost(hist: np.ndarray, k: np.ndarray, e: np.ndarray, omega: np.ndarray,
                 w: np.ndarray, p: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Least-squares energy error (K, S), summed over channels, of the best colours of S
    (weight, exponent) candidates per lobe, on binned moments: weights w (K, S), exponents
    p[:, cols] (p (K, P) the distinct ones, whose moments are computed once each).

    The colours come from both corners of their box (:func:`_solve_colors`): the smallest
    error over the box is a continuous function of the candidate and the targets, and so is
    the best of two descents wherever neither slides into another minimum."""
    kn, m = k.shape
    h = hist.reshape(kn, m, -1)
    mom = (h[:, None] @ _basis(p, h.shape[-1]))[:, cols]                       # (K, S, M, 5)
    ww = w[:, :, None]
    _, _, _, sse = _solve_colors(mom, k[:, None, :] / ww, e[:, None], omega,
                                 iters=SEARCH_COLOR_ITERS, upper=ww, want_max=False)
    return sse.sum(-1)


def _weight_and_exponent(hist: np.ndarray, k: np.ndarray, e: np.ndarray, peak: np.ndarray,
                         omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One node weight and one Schlick exponent per lobe, (K,) each, all lobes at once.

    In z = (log(w / peak), log p), over the box of w in [peak, 1], p in ``EXPONENT_RANGE``:

    1. the cost f (:func:`_search_cost`) on the fixed ``SEARCH_GRID`` of the box (even in z);
       z = the soft minimum, the mean of the nodes weighted by exp(-(f - f_min) / T),
       T = ``SEARCH_TEMPERATURE`` (f_min + ``SEARCH_FLOOR`` per channel);
    2. ``SEARCH_POLISH`` rounds of a damped Newton step along each axis
       (:func:`_polish_step`), from the costs at a centre and +- h along each axis; the
       centre is z moved inside the box by h (so that a point on a bound sees the cost on
       both sides), and z moves to it only as far as the parabola is trusted (so that a point
       on a bound stays there where the cost only falls towards it); h starts at half the
       grid's spacing and halves each round. Near a minimum it is Newton's step; where the
       cost is flat or concave (between two minima) it does not move, so it does not pick
       one of them.

    Every step is a continuous function of the targets (module docstring, ``SEARCH_GRID``).

    hist : (K*M, B) binned quadrature (:func:`binned_weights`); k : (K, M); e : (K, M, C) targets;
    peak : (K,) the targets' largest energies; omega : (M,).
    """
    kn = k.shape[0]
    pk = np.clip(peak, 1e-6, 1.0)
    lo = np.stack([np.zeros(kn), np.full(kn, np.log(EXPONENT_RANGE[0]))], -1)   # (K, 2)
    hi = np.stack([np.log(1.0 / pk), np.full(kn, np.log(EXPONENT_RANGE[1]))], -1)
    n_w, n_p = SEARCH_GRID
    u = np.stack(np.meshgrid(np.linspace(0.0, 1.0, n_w), np.linspace(0.0, 1.0, n_p),
                             indexing="ij"), -1).reshape(-1, 2)                # (S, 2)
    pts = lo[:, None] + u[None] * (hi - lo)[:, None]                           # (K, S, 2)
    f = _search_cost(hist, k, e, omega, pk[:, None] * np.exp(pts[..., 0]),
                     np.exp(pts[:, :n_p, 1]), np.arange(n_w * n_p) % n_p)
    fmin = np.maximum(f.min(-1, keepdims=True), 0.0)
    soft = np.exp(-(f - fmin) / (SEARCH_TEMPERATURE * (fmin + SEARCH_FLOOR * e.shape[-1])))
    z = np.einsum("ks,ksd->kd", soft, pts) / soft.sum(-1)[:, None]
    h = 0.5 * (hi - lo) / (np.array(SEARCH_GRID) - 1.0)                        # (K, 2)
    # the centre, then -h and +h along w, then along p; the exponents' columns: 0, -h, +h
    cross = np.array([[0.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
    for _ in range(SEARCH_POLISH):
        # the stencil's centre is moved inside the box by its half-width, so that a point on a
        # bound (the soft minimum often is: p = 1, w = 1) sees the cost on both sides of it
        hh = np.minimum(h, 0.5 * (hi - lo))
        mid = np.clip(z, lo + hh, hi - hh)
        q = mid[:, None] + hh[:, None] * cross[None]
        f = _search_cost(hist, k, e, omega, pk[:, None] * np.exp(q[..., 0]),
                         np.exp(q[:, [0, 3, 4], 1]), np.array([0, 0, 0, 1, 2]))
        for axis, (i_lo, i_hi) in enumerate(((1, 2), (3, 4))):
            trust, step = _polish_step(f[:, i_lo], f[:, 0], f[:, i_hi])
            # from z towards the stencil's centre as far as the parabola is trusted, then its
            # step: a point on a bound stays there when the cost only falls towards it
            moved = z[:, axis] + trust * (mid[:, axis] - z[:, axis]) + step * hh[:, axis]
            z[:, axis] = np.clip(moved, lo[:, axis], hi[:, axis])
        h = 0.5 * h
    return pk * np.exp(z[:, 0]), np.exp(z[:, 1])


def _polish_step(fm: np.ndarray, f0: np.ndarray, fp: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The polish along one axis, from the costs at -h, 0, +h of the stencil's centre: the
    trust c^2 / (c^2 + d^2) in [0, 1] of the parabola through them and the step (f- - f+) / 2
    * c / (c^2 + d^2) in units of h, clipped to [-1, 1], with the curvature
    c = max(f- - 2 f0 + f+, 0) and d = ``POLISH_DAMPING`` (|f- - f0| + |f+ - f0|). Where
    c >> d (near a minimum) the trust is 1 and the step Newton's, to the parabola's vertex;
    both shrink to 0 where the cost is concave (between two minima), flat, or a slope with
    little curvature, so the polish never picks one of two minima. Continuous in the costs."""
    curv = np.maximum(fm - 2.0 * f0 + fp, 0.0)
    damp = POLISH_DAMPING * (np.abs(fm - f0) + np.abs(fp - f0))
    den = curv * curv + damp * damp + TINY
    return curv * curv / den, np.clip(0.5 * (fm - fp) * curv / den, -1.0, 1.0)


def _balance(mom: np.ndarray, k: np.ndarray, wt: np.ndarray, c0: np.ndarray, c90: np.ndarray,
             e: np.ndarray, lam: np.ndarray, offset: np.ndarray | None = None,
             data_weight: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Re-solve all lobes' colours together so that their *sum* follows the model's albedo.

    Minimises, per channel, sum_m (sum_j E_j - sum_j e_j)^2 + sum_j lam_j sum_m (E_j - e_j)^2
    + mu |c - c_start|^2 over every lobe's (color0, color90) in [0, 1], with each lobe's alpha,
    exponent and weight kept, mu = ``BALANCE_RIDGE`` * M. Where one lobe cannot follow its own
    target (a rough base lobe under a coat keeps too much energy at grazing), the others absorb
    the difference, so the material's albedo is right; the ``lam`` term keeps each lobe close
    to its own target (its share of the BRDF shape), the ridge makes the minimum unique. Solved
    by SciPy's bounded trust-region least squares (``least_squares(method="trf")``), all
    channels in one problem (a block-diagonal Jacobian), from the lobes' own colours. (A
    projected Gauss-Newton with an active set, used before, stopped short of the minimum where
    a colour sat on a bound, and its result jumped between neighbouring stacks.)

    mom : (K, M, 5); k : (K, M) = (1 - Ess) / Ess; wt : (K,) node weights; c0, c90 : (K, C)
    start; e : (K, M, C) targets; lam : (K,) weights of the per-lobe terms; offset : (M, C) or
    None, added to the summed targets; ``data_weight``: the rows' total weight in units of one
    row (default M, every row weight 1), which the ridge is proportional to. Returns c0, c90
    (K, C), rounded to 6 significant digits.
    """
    from scipy.optimize import least_squares

    kn, m = k.shape
    cn = e.shape[-1]
    etot = e.sum(0) + (0.0 if offset is None else offset)                    # (M, C)
    sq = np.sqrt(np.asarray(lam, dtype=float))[:, None, None]                # (K, 1, 1)
    m0, m1, m2, m3, m4 = (mom[..., i, None] for i in range(5))               # (K, M, 1)
    kk, w = k[..., None], wt[:, None, None]
    eye = np.arange(kn)
    eye2 = np.arange(2 * kn)
    rn = m + kn * m + 2 * kn                       # rows of one channel's residual block
    smu = np.sqrt(BALANCE_RIDGE * (m if data_weight is None else data_weight))
    zs = np.empty((cn, 2 * kn))                                               # the start
    zs[:, 0::2], zs[:, 1::2] = np.clip(c0, 0.0, 1.0).T, np.clip(c90, 0.0, 1.0).T

    def albedo(zf: np.ndarray) -> np.ndarray:
        """Per-lobe albedo (K, M, C) for the flat variables."""
        z = zf.reshape(cn, 2 * kn)
        a, b = z[:, 0::2].T[:, None, :], z[:, 1::2].T[:, None, :]
        return w * (a * m0 + b * m1 + kk * (a * a * m2 + 2 * a * b * m3 + b * b * m4))

    def fun(zf: np.ndarray) -> np.ndarray:
        """Per channel: the sum's error (M), each lobe's own (K M), the ridge (2K)."""
        ej = albedo(zf)
        out = np.empty((cn, rn))
        out[:, :m] = (ej.sum(0) - etot).T                                    # (C, M)
        out[:, m:m + kn * m] = (sq * (ej - e)).transpose(2, 0, 1).reshape(cn, kn * m)
        out[:, m + kn * m:] = smu * (zf.reshape(cn, -1) - zs)
        return out.ravel()

    # The Jacobian is block-diagonal over the channels, each block (M + K M + 2K, 2K): the
    # sum's rows, each lobe's own rows (nonzero in its two columns only), the constant ridge.
    # A template holds the zeros and the ridge; each call copies it and fills the rest by index.
    template = np.zeros((cn, rn, cn, 2 * kn))
    ch = np.arange(cn)
    template[ch[:, None], m + kn * m + eye2[None], ch[:, None], eye2[None]] = smu
    c3, l3, m3i = ch[:, None, None], eye[None, :, None], np.arange(m)[None, None, :]
    own_rows = m + l3 * m + m3i                                               # (1, K, M)
    c2, r2 = ch[:, None], np.arange(m)[None, :]

    def jac(zf: np.ndarray) -> np.ndarray:
        """Block-diagonal (C (M + K M + 2K), C 2K), columns (a_0, b_0, a_1, ...) per channel."""
        z = zf.reshape(cn, 2 * kn)
        a, b = z[:, 0::2].T[:, None, :], z[:, 1::2].T[:, None, :]
        da = w * (m0 + 2 * kk * (a * m2 + b * m3))                           # (K, M, C)
        db = w * (m1 + 2 * kk * (a * m3 + b * m4))
        full = template.copy()
        full[c2, r2, c2, 0::2] = da.transpose(2, 1, 0)                       # (C, M, K)
        full[c2, r2, c2, 1::2] = db.transpose(2, 1, 0)
        full[c3, own_rows, c3, 2 * l3] = (sq * da).transpose(2, 0, 1)
        full[c3, own_rows, c3, 2 * l3 + 1] = (sq * db).transpose(2, 0, 1)
        return full.reshape(cn * rn, cn * 2 * kn)

    res = least_squares(fun, zs.ravel(), jac=jac, bounds=(0.0, 1.0), method="trf",
                        xtol=1e-10, ftol=1e-12, gtol=1e-12, max_nfev=100)
    z = np.clip(res.x.reshape(cn, 2 * kn), 0.0, 1.0)
    return round_sig(z[:, 0::2].T), round_sig(z[:, 1::2].T)


def fit_target(target: LobeTarget, theta_deg: np.ndarray = FIT_THETA_DEG
               ) -> tuple[GSLobe, np.ndarray]:
    """Fit one target (see :func:`fit_targets`)."""
    return fit_targets([target], theta_deg)[0]
