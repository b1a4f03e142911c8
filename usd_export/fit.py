"""Fit targets -> ``generalized_schlick_bsdf`` parameters (pure NumPy; ~600 lines: the energy
model, its solvers and the joint balance share their moment arrays).

The model's lobes have energies (and, for tm6 and tmx, roughnesses) that depend on the incident
angle; a MaterialX network has constants. Each exported lobe (one model lobe or a merged group,
:mod:`usd_export.merge`) gets

* one constant GGX roughness ``alpha``: the energy-weighted mean of the group's roughness over
  the incident angles (weighted by the cosine-weighted hemisphere measure mu dmu, i.e. by how much
  each angle contributes under uniform light), or the top interface's exact alpha for the exact
  top lobe (:func:`representative_alpha`);
* a Schlick curve ``F(V.H) = color0 + (color90 - color0) (1 - V.H)^exponent`` (color82 = 1)
  and the node ``weight`` w, chosen so that the lobe's *rendered* directional albedo -- the
  integral of w D F G2 comp / (4 N.V) with MaterialX's energy compensation
  comp = 1 + F (1 - Ess) / Ess, see :mod:`usd_export.network` -- follows the group's energy over
  the fit angles (least squares, or minimax where that meets ``ENERGY_TARGET``); under a
  coat (``fit_targets(under=coat)``) the integral carries the coat's throughput at each
  quadrature node, so it is the albedo that reaches the viewer through MaterialX's layer. The
  energy
  model is quadratic in the colours (comp contains F); w < 1 with brighter colours lets the
  compensation keep a dim rough lobe's albedo flat in mu. (w, exponent) are scanned on grids
  (one per lobe, shared by the channels), the colours solved per channel by Gauss-Newton
  (:func:`fit_targets`);
* then (``balance``) all lobes' colours are re-solved together so that their *sum* (plus the
  coat's difference to its model lobe, ``offset``) follows the model's total albedo, each lobe
  held near its own target with weight lam (:func:`_balance`).
* ``fixed=True`` (the topology-constrained fit): weight 1, exponent 5, least squares only.

The parameters are rounded to ``SIG_DIGITS`` significant digits before the albedo that is
reported is computed, so the reported albedo is the one of the parameters written. docs/export.md
(section 11) describes what the exported network can and cannot follow.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tm_core.kernels.ggx import ALPHA_MIN
from tm_core.kernels.numerics import TINY
from usd_export import network
from usd_export.network import GSLobe

__all__ = [
    "DEFAULT_MAX_LOBES",
    "ENERGY_TARGET",
    "EXPONENTS",
    "EXPONENT_RANGE",
    "FIT_THETA_DEG",
    "SIG_DIGITS",
    "LobeTarget",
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
#: Candidate Schlick exponents: a log grid from 1.05 to 40 (ratio 2^(1/4)); 5 is on it.
EXPONENTS = np.round(5.0 * 2.0 ** (np.arange(-9, 13) / 4.0), 4)
#: Energy target (absolute albedo error at every angle). When lobes fitted on their own miss
#: 0.2 x this somewhere, minimax colours are tried; they are kept where they meet the target or
#: halve the least-squares worst case (``_lone_colors``).
ENERGY_TARGET = 0.01
#: Least-squares weight of angles where a lobe that cannot follow its target is too bright.
OVERSHOOT_WEIGHT = 10.0
#: Rounds of the joint colour balance: plain least squares, then (from 2) Lawson reweighting
#: towards the smallest worst case. Under a layered coat the worst case sits at grazing
#: incidence, which no Schlick lobe under MaterialX's layer can follow (the layer applies the
#: coat's throughput on the view side only); Lawson rounds spread that error over every angle.
#: Measured on the examples and the validation suite (mean over stacks of the max albedo error
#: at 0-89 / 0-80 / 0-60 deg, BRDF rel. L1): 4 rounds 0.049 / 0.039 / 0.036, 0.132; 1 round
#: 0.065 / 0.021 / 0.017, 0.114. One round: the material right where it is seen most.
BALANCE_ROUNDS = 1
#: Candidate node weights, as multiples of the target's peak energy (capped at 1).
WEIGHT_FACTORS = np.array([1.0, 1.25, 1.6, 2.2, 3.2, 5.0, 10.0, 1e9])
#: Schlick exponent of every lobe in the topology-constrained fit (``fit_targets(fixed=True)``):
#: the classic Schlick curve.
FIXED_EXPONENT = 5.0
#: Significant digits of exported parameters (deterministic, float32-safe).
SIG_DIGITS = 6
#: The default largest number of exported lobes per material, the one definition (``convert``,
#: ``fit_stack``, ``merge_targets`` and the HTTP service take theirs from here).
DEFAULT_MAX_LOBES = 8


def round_sig(x: np.ndarray | float, digits: int = SIG_DIGITS) -> np.ndarray:
    """Round to ``digits`` significant digits (deterministic text in USD/MaterialX files)."""
    a = np.asarray(x, dtype=float)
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


# ---------------------------------------------------------------------------------------------
# The colours of a lobe, for given moments: least squares, asymmetric, minimax
# ---------------------------------------------------------------------------------------------

def _phi(c0: np.ndarray, c90: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Monomials phi = (c0, c90, c0^2, c0 c90, c90^2, 1) (..., 6, 1) and d phi / d c (..., 6, 2)."""
    phi = np.empty(c0.shape + (6, 1))
    phi[..., 0, 0], phi[..., 1, 0], phi[..., 2, 0] = c0, c90, c0 * c0
    phi[..., 3, 0], phi[..., 4, 0], phi[..., 5, 0] = c0 * c90, c90 * c90, 1.0
    jac = np.zeros(c0.shape + (6, 2))
    jac[..., 0, 0] = jac[..., 1, 1] = 1.0
    jac[..., 2, 0], jac[..., 3, 0] = 2.0 * c0, c90
    jac[..., 3, 1], jac[..., 4, 1] = c0, 2.0 * c90
    return phi, jac


def _sse(G: np.ndarray, c0: np.ndarray, c90: np.ndarray) -> np.ndarray:
    """Weighted sum of squared residuals phi^T G phi (..., C)."""
    phi, _ = _phi(c0, c90)
    return (np.swapaxes(phi, -1, -2) @ (G @ phi))[..., 0, 0]


def _design(mom: np.ndarray, k: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Residual coefficients U (..., M, C, 6): r = U . phi(c) (see :func:`_solve_colors`)."""
    bshape = np.broadcast_shapes(mom.shape[:-1], k.shape)
    m0, m1 = (np.broadcast_to(mom[..., i], bshape) for i in range(2))
    u = np.stack([m0, m1, k * mom[..., 2], 2.0 * k * mom[..., 3], k * mom[..., 4]], axis=-1)
    shape = np.broadcast_shapes(u.shape[:-1], e.shape[:-1]) + (e.shape[-1], 5)
    u = np.broadcast_to(u[..., None, :], shape)
    return np.concatenate([u, -np.broadcast_to(e, shape[:-1])[..., None]], axis=-1)


def _solve_colors(mom: np.ndarray, k: np.ndarray, e: np.ndarray, omega: np.ndarray,
                  iters: int = 10, upper: np.ndarray | float = 1.0,
                  scale: np.ndarray | None = None, want_max: bool = True
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """Least-squares c0, c90 in [0, upper] for E(c) = c0 m0 + c90 m1 + k (c0^2 m2 + 2 c0 c90 m3
    + c90^2 m4).

    mom : (..., M, 5) moments; k : (..., M); e : (..., M, C) target; omega : (M,) or (..., M, C)
    weights (all leading axes broadcast).

    The residual is linear in the monomials phi(c) = (c0, c90, c0^2, c0 c90, c90^2, 1), r_m =
    U_m . phi, so the weighted sum of squares is phi^T G phi with the 6 x 6 Gram matrix
    G = sum_m w_m U_m U_m^T, computed once; Gauss-Newton steps (gradient J^T G phi, normal matrix
    J^T G J, J = d phi / d c) then cost nothing per angle. The first step from c = 0 is the exact
    solve of the uncompensated (linear) model. Steps are projected onto the box [0, upper]^2
    (``upper`` broadcasts to (..., C)), with
    a tiny ridge towards c90 = c0 so that an exponent the data cannot see leaves a constant
    weight. ``scale`` (..., 6), optional, rescales the monomials (the node-weight scan: the
    compensation columns 2-4 scale by 1 / w, so G_w = D_w G D_w). Returns c0, c90 (..., C), the
    largest absolute residual over the angles (..., C; None unless ``want_max``, which needs
    no ``scale``) and the weighted sum of squares (..., C).
    """
    U = _design(mom, k, e)                                                  # (..., M, C, 6)
    W = np.broadcast_to(omega[:, None] if omega.ndim == 1 else omega, U.shape[:-1])
    Ut = np.moveaxis(U, -3, -2)                                             # (..., C, M, 6)
    G = np.swapaxes(Ut * np.moveaxis(W, -2, -1)[..., None], -1, -2) @ Ut    # (..., C, 6, 6)
    if scale is not None:
        G = np.asarray(G * scale[..., None, :, None] * scale[..., None, None, :])
    lam = 1e-8 * float(np.mean(W.sum(-2)))
    c0 = np.zeros(G.shape[:-2])
    c90 = np.zeros(G.shape[:-2])
    f_cur = G[..., 5, 5]                                                    # SSE at c = 0
    for _ in range(iters + 1):
        phi, jac = _phi(c0, c90)
        jt = np.swapaxes(jac, -1, -2)
        g = (jt @ (G @ phi))[..., 0]                                        # (..., C, 2)
        h = jt @ (G @ jac)                                                  # (..., C, 2, 2)
        d = c0 - c90
        g0, g9 = g[..., 0] + lam * d, g[..., 1] - lam * d
        a00, a01, a11 = h[..., 0, 0] + lam, h[..., 0, 1] - lam, h[..., 1, 1] + lam
        det = a00 * a11 - a01 * a01
        det = np.where(det > 0, det, TINY)
        d0, d9 = (a11 * g0 - a01 * g9) / det, (a00 * g9 - a01 * g0) / det
        # Backtracking over a few step lengths (the compensation term makes the problem
        # strongly nonlinear for small node weights): keep the best projected candidate.
        best0, best9 = c0, c90
        best_f = f_cur
        for t in (1.0, 0.35):
            t0 = np.clip(c0 - t * d0, 0.0, upper)
            t9 = np.clip(c90 - t * d9, 0.0, upper)
            f = _sse(G, t0, t9)
            better = f < best_f
            best0, best9 = np.where(better, t0, best0), np.where(better, t9, best9)
            best_f = np.minimum(f, best_f)
        c0, c90, f_cur = best0, best9, best_f
    rmax = None
    if want_max:
        phi, _ = _phi(c0, c90)
        rmax = np.abs((Ut @ phi)[..., 0]).max(-1)
    return c0, c90, rmax, f_cur


def _asymmetric_colors(mom: np.ndarray, k: np.ndarray, e: np.ndarray, rounds: int = 3,
                       upper: np.ndarray | float = 1.0, overshoot: float = OVERSHOOT_WEIGHT
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least squares with angles where the lobe is too bright weighted ``overshoot`` times more.

    Where a target curve cannot be followed (typically the grazing fall of a rough base lobe
    under a coat), too much energy is worse than too little: the lobes' sum must not exceed the
    model's albedo (and 1). Iteratively reweighted. mom : (..., M, 5); k : (..., M);
    e : (..., M, C); returns c0, c90 and the max absolute error over the angles, each (..., C).
    """
    m = mom.shape[-2]
    omega = np.full(e.shape, 1.0 / m)
    for i in range(rounds):
        c0, c90, err, _ = _solve_colors(mom, k, e, omega, iters=8, upper=upper)
        if i == rounds - 1:
            break
        r = network.energy_from_moments(mom, k, c0[..., None, :], c90[..., None, :]) - e
        omega = np.where(r > 0, overshoot, 1.0) / m
    assert err is not None  # want_max=True: _solve_colors returned the max residual
    return c0, c90, err


def _minimax_colors(mom: np.ndarray, k: np.ndarray, e: np.ndarray, rounds: int = 4,
                    upper: np.ndarray | float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Colours that (approximately) minimise the *maximum* energy error over the angles.

    Lawson's algorithm: repeated weighted least squares, each angle's weight multiplied by its
    absolute residual (plus a floor so that no angle drops out), per channel. Keeps the best
    (smallest max error) iterate. Shapes as in :func:`_asymmetric_colors`; returns c0, c90.
    """
    m = mom.shape[-2]
    omega = np.full(e.shape, 1.0 / m)
    best = None
    for _ in range(rounds):
        c0, c90, _, _ = _solve_colors(mom, k, e, omega, iters=4, upper=upper)
        x0, x9 = c0[..., None, :], c90[..., None, :]
        r = network.energy_from_moments(mom, k, x0, x9) - e
        err = np.abs(r).max(-2)                                               # (..., C)
        if best is None:
            best = (c0, c90, err)
        else:
            better = err < best[2]
            best = (np.where(better, c0, best[0]), np.where(better, c90, best[1]),
                    np.minimum(err, best[2]))
        a = np.abs(r) + 1e-3 * err[..., None, :] + 1e-12
        omega = omega * a
        omega = omega / omega.sum(-2, keepdims=True)
    assert best is not None  # rounds >= 1
    return best[0], best[1]


# ---------------------------------------------------------------------------------------------
# Moments: exact, or from a histogram of V.H for scanning many exponents
# ---------------------------------------------------------------------------------------------

def _histograms(x: np.ndarray, w: np.ndarray, n_bins: int = 129) -> np.ndarray:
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


def _binned_moments(hist: np.ndarray, exponents: np.ndarray) -> np.ndarray:
    """Approximate moments (N, P, 5) of N binned quadrature rows for P exponents."""
    n, b = hist.shape
    p = exponents.size
    basis = _basis(exponents, b)                                            # (P, B, 5)
    return (hist @ basis.transpose(1, 0, 2).reshape(b, p * 5)).reshape(n, p, 5)


def _exact_moments(x: np.ndarray, w: np.ndarray, exponent: np.ndarray) -> np.ndarray:
    """Moments (N, 5) of N quadrature rows, each with its own exponent (N,) or one for all."""
    return network.schlick_moments(x, w, np.asarray(exponent, dtype=float).reshape(-1, 1))


def _weights(targets: Sequence[LobeTarget]) -> np.ndarray:
    """Candidate node ``weight`` values (K, W): from the target's peak energy up to 1."""
    peak = np.array([max(t.peak, 1e-6) for t in targets])[:, None]
    return np.minimum(peak * WEIGHT_FACTORS[None, :], 1.0)


def fit_targets(targets: Sequence[LobeTarget], theta_deg: np.ndarray = FIT_THETA_DEG,
                balance: float | None = None, under: network.Leaf | None = None,
                offset: np.ndarray | None = None, fixed: bool = False
                ) -> list[tuple[GSLobe, np.ndarray]]:
    """Fit every target; returns (exported lobe, its rendered albedo (M, C)) per target.

    Energy model of a lobe with node weight w and colours c = a / w (a: "effective" colours):
    E = a m0 + b m1 + (k / w) (a^2 m2 + 2 a b m3 + b^2 m4), k = (1 - Ess) / Ess, a, b in [0, w].
    A small w makes the compensation term carry the energy, which keeps a dim rough lobe's
    albedo flat in mu (with w = 1 it would follow c Ess(mu), rising towards grazing).

    All targets are fitted in one vectorised pass: one quadrature (``network.vndf_quadrature``)
    of K lobes x M angles; the node weight and the exponent (:func:`_weight_and_exponent`);
    then, with exact moments, the colours (:func:`_lone_colors`, or plain least squares as the
    start of the joint balance). Parameters are rounded to ``SIG_DIGITS`` significant digits
    (the exponent to 4) before the final albedo is computed, so that albedo is the one of the
    parameters actually written; a lobe whose two colours round to within 1e-5 of each other
    is written with color90 = color0 and exponent 5. Colours have the targets' channel count C.
    With ``balance`` (the weight lam of the per-lobe terms) and more than one target, the
    colours are finally re-solved jointly so that the lobes' sum follows the summed targets
    (:func:`_balance`).

    ``under``: the neutral node every lobe is layered under (the coat); the lobes' albedos are
    then those that reach the viewer through it, ``network.vndf_quadrature(..., under=)``.
    ``offset`` (M, C): added to the summed targets of the joint balance (the model's coat lobe
    minus the exported coat's albedo, so the sum makes up for the coat's difference).
    ``fixed``: node weight 1 and exponent ``FIXED_EXPONENT`` for every lobe, colours by least
    squares from c = 0 (and the joint balance): no grid choice, so the colours vary smoothly
    with smoothly varying targets (the topology-constrained fit of the bake).
    """
    if not targets:
        return []
    mu = np.cos(np.radians(theta_deg))
    m, kn = mu.size, len(targets)
    joint = balance is not None and kn > 1
    alphas = np.array([round_sig(representative_alpha(t, theta_deg)) for t in targets])
    retro = np.repeat(np.array([t.retro for t in targets], dtype=bool), m)
    x, w, _ = network.vndf_quadrature(np.tile(mu, kn), np.repeat(alphas, m), under=under,
                                      retro=retro)                              # (K*M, Q)
    ess = network.ess_analytic(mu[None, :], alphas[:, None])                   # (K, M)
    k = (1.0 - ess) / ess
    omega = np.full(m, 1.0 / m)
    e = np.stack([t.energy for t in targets])                                  # (K, M, C)
    if fixed:
        wsel, p = np.ones(kn), np.full(kn, FIXED_EXPONENT)
    else:
        wsel, p = _weight_and_exponent(_histograms(x, w), k, e, round_sig(_weights(targets)),
                                       omega)
    mom_p = _exact_moments(x, w, np.repeat(p, m)).reshape(kn, m, 5)
    ksel = k / wsel[:, None]
    up = wsel[:, None]
    if joint or fixed:
        # the joint balance below re-solves every colour: plain least squares is a start
        a_eff, b_eff, _, _ = _solve_colors(mom_p, ksel, e, omega, iters=6, upper=up)
    else:
        a_eff, b_eff = _lone_colors(mom_p, ksel, e, up)
    c0 = round_sig(np.clip(a_eff / up, 0.0, 1.0))
    c90 = round_sig(np.clip(b_eff / up, 0.0, 1.0))
    flat = np.all(np.abs(c90 - c0) <= 1e-5, axis=-1) & (not fixed)
    c90 = np.where(flat[:, None], c0, c90)
    p = np.where(flat, 5.0, p)
    mom_f = np.where(flat[:, None, None],
                     _exact_moments(x, w, np.array(5.0)).reshape(kn, m, 5) if flat.any()
                     else mom_p, mom_p)
    if balance is not None and (joint or offset is not None):
        c0, c90 = _balance(mom_f, k, wsel, c0, c90, e, np.full(kn, float(balance)), offset,
                           rounds=1 if fixed else BALANCE_ROUNDS)
    energy = wsel[:, None, None] * network.energy_from_moments(mom_f, k, c0[:, None, :],
                                                               c90[:, None, :])
    out = []
    for i, t in enumerate(targets):
        lobe = GSLobe(tuple(float(v) for v in c0[i]), tuple(float(v) for v in c90[i]),
                      float(p[i]), float(alphas[i]), bool(t.retro), float(wsel[i]))
        out.append((lobe, energy[i]))
    return out


def _weight_and_exponent(hist: np.ndarray, k: np.ndarray, e: np.ndarray, wts: np.ndarray,
                         omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One node weight and one Schlick exponent per lobe, (K,) each, on binned moments.

    hist : (K*M, B) binned quadrature (:func:`_histograms`); k : (K, M); e : (K, M, C) targets;
    wts : (K, W) candidate weights; omega : (M,) angle weights.

    Each candidate is judged by the mean squared error of its least-squares colours over angles
    and channels (first on ties: deterministic): a 2-D scan of (weight, every other exponent),
    then the full exponent grid for the two best weights (the better pair is kept), then the
    exponent refined at the vertex of the parabola through the three grid costs around the best
    node (kept only if it is better).
    """
    kn, m = k.shape
    rows = np.arange(kn)
    mom_all = _binned_moments(hist, EXPONENTS).reshape(kn, m, -1, 5).transpose(0, 2, 1, 3)
    coarse = np.arange(int(np.argmin(np.abs(EXPONENTS - 5.0))) % 2, EXPONENTS.size, 2)
    scale = np.ones((kn, wts.shape[1], 1, 6))
    scale[..., 2:5] = 1.0 / wts[:, :, None, None]
    _, _, _, sse_wp = _solve_colors(mom_all[:, None, coarse], k[:, None, None, :], e[:, None, None],
                                    omega, iters=2, upper=wts[:, :, None, None], scale=scale,
                                    want_max=False)                            # (K, W, P/2, C)
    order = np.argsort(np.round(sse_wp.sum(-1), 14).min(-1), axis=-1, kind="stable")
    w2 = np.stack([wts[rows, order[:, 0]], wts[rows, order[:, 1]]], axis=-1)  # (K, 2)
    _, _, _, sse2 = _solve_colors(mom_all[:, None], k[:, None, None, :] / w2[:, :, None, None],
                                  e[:, None, None], omega, iters=2,
                                  upper=w2[:, :, None, None], want_max=False)  # (K, 2, P, C)
    cost2 = np.round(sse2.sum(-1), 14)
    pick = np.argmin(cost2.min(-1), axis=-1)
    wsel = w2[rows, pick]                                                      # (K,)
    costs = cost2[rows, pick]                                                  # (K, P)
    ip = np.argmin(costs, axis=-1)
    best_cost = costs[rows, ip]
    logp = np.log(EXPONENTS)
    j = np.clip(ip, 1, logp.size - 2)
    y0, y1, y2 = costs[rows, j - 1], costs[rows, j], costs[rows, j + 1]
    den = y0 - 2.0 * y1 + y2
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(den > 0, 0.5 * (y0 - y2) / np.where(den > 0, den, 1.0), 0.0)
    p_ref = round_sig(np.clip(np.exp(logp[j] + np.clip(off, -1.0, 1.0) * (logp[1] - logp[0])),
                              *EXPONENT_RANGE), 4)
    mom_ref = np.einsum("kmb,kbf->kmf", hist.reshape(kn, m, -1), _basis(p_ref, hist.shape[1]))
    f_ref = np.round(_solve_colors(mom_ref, k / wsel[:, None], e, omega, iters=2,
                                   upper=wsel[:, None], want_max=False)[3].sum(-1), 14)
    return wsel, np.where(f_ref < best_cost, p_ref, EXPONENTS[ip])


def _lone_colors(mom: np.ndarray, k: np.ndarray, e: np.ndarray, upper: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Effective colours (K, C) of lobes fitted each on its own (no joint balance).

    Least squares that weight excess energy ``OVERSHOOT_WEIGHT`` times more than missing energy
    (:func:`_asymmetric_colors`). If any lobe's worst error exceeds 0.2 ``ENERGY_TARGET``, the
    colours that minimise the worst-case error (:func:`_minimax_colors`) are computed for all
    and replace the least-squares ones of each lobe and channel where they meet
    ``ENERGY_TARGET`` at every angle or halve the worst case. (An unreachable target spread
    evenly over all angles by minimax would spoil the angles that could be right.)
    mom : (K, M, 5); k : (K, M) compensation factor over the node weight; e : (K, M, C).
    """
    a_eff, b_eff, err_ls = _asymmetric_colors(mom, k, e, upper=upper)
    if np.any(err_ls > 0.2 * ENERGY_TARGET):
        a_mm, b_mm = _minimax_colors(mom, k, e, upper=upper)
        err_mm = np.abs(network.energy_from_moments(mom, k, a_mm[:, None], b_mm[:, None])
                        - e).max(-2)
        use_mm = (err_mm <= ENERGY_TARGET) | (err_mm <= err_ls * 0.5)
        a_eff, b_eff = np.where(use_mm, a_mm, a_eff), np.where(use_mm, b_mm, b_eff)
    return a_eff, b_eff


def _balance(mom: np.ndarray, k: np.ndarray, wt: np.ndarray, c0: np.ndarray, c90: np.ndarray,
             e: np.ndarray, lam: np.ndarray, offset: np.ndarray | None = None,
             rounds: int = BALANCE_ROUNDS) -> tuple[np.ndarray, np.ndarray]:
    """Re-solve all lobes' colours together so that their *sum* follows the model's albedo.

    Minimises, per channel, sum_m (sum_j E_j - sum_j e_j)^2 + sum_j lam_j sum_m (E_j - e_j)^2 over
    every lobe's (color0, color90) in [0, 1], with each lobe's alpha, exponent and weight kept.
    Where one lobe cannot follow its own target (a rough base lobe under a coat keeps too much
    energy at grazing), the others absorb the difference, so the material's albedo is right;
    the ``lam`` term keeps each lobe close to its own target (its share of the BRDF shape).
    Projected Gauss-Newton with backtracking, vectorised over the channels; then
    ``BALANCE_ROUNDS`` - 1 Lawson rounds reweight the sum's term by the size of its error, and
    the round with the smallest worst-case error of the sum is kept.

    mom : (K, M, 5); k : (K, M) = (1 - Ess) / Ess; wt : (K,) node weights; c0, c90 : (K, C)
    start; e : (K, M, C) targets;
    lam : (K,) weights of the per-lobe terms; offset : (M, C) or None, added to the summed
    targets; rounds : the number of rounds (1: plain least squares, which varies smoothly with
    the targets; the best-of-rounds choice of more rounds may not).
    Returns c0, c90 (K, C), rounded to 6 significant digits.
    """
    kn, m = k.shape
    etot = e.sum(0) + (0.0 if offset is None else offset)                    # (M, C)
    sq = np.sqrt(np.asarray(lam, dtype=float))[:, None, None]                # (K, 1, 1)
    m0, m1, m2, m3, m4 = (mom[..., i, None] for i in range(5))               # (K, M, 1)
    kk, w = k[..., None], wt[:, None, None]
    eye = np.arange(kn)

    def parts(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, ...]:
        """Per-lobe albedo (K, M, C) and its derivatives in a and b, for colours (K, C)."""
        a, b = a[:, None, :], b[:, None, :]
        ej = w * (a * m0 + b * m1 + kk * (a * a * m2 + 2 * a * b * m3 + b * b * m4))
        return ej, w * (m0 + 2 * kk * (a * m2 + b * m3)), w * (m1 + 2 * kk * (a * m3 + b * m4))

    sw = np.ones((e.shape[-1], m))       # sqrt of the angle weights of the sum's error (C, M)

    def residual(ej: np.ndarray) -> np.ndarray:
        """(C, M + K M): the sum's (weighted) error, then each lobe's own (weighted) error."""
        r_tot = sw * (ej.sum(0) - etot).T                                    # (C, M)
        r_ind = np.moveaxis(sq * (ej - e), -1, 0).reshape(e.shape[-1], kn * m)
        return np.concatenate([r_tot, r_ind], axis=-1)

    def jacobian(da: np.ndarray, db: np.ndarray) -> np.ndarray:
        """(C, M + K M, 2K) with columns (a_0, b_0, a_1, b_1, ...)."""
        c = da.shape[-1]
        jt = np.empty((c, m, 2 * kn))
        jt[..., 0::2], jt[..., 1::2] = np.moveaxis(da, -1, 0).transpose(0, 2, 1), \
            np.moveaxis(db, -1, 0).transpose(0, 2, 1)
        jt *= sw[..., None]
        ji = np.zeros((c, kn, m, 2 * kn))
        ji[:, eye, :, 2 * eye] = np.moveaxis(sq * da, -1, 0).transpose(1, 0, 2)
        ji[:, eye, :, 2 * eye + 1] = np.moveaxis(sq * db, -1, 0).transpose(1, 0, 2)
        return np.concatenate([jt, ji.reshape(c, kn * m, 2 * kn)], axis=1)

    def solve(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Projected Gauss-Newton with backtracking, all channels at once (variables (C, 2K))."""
        ej, da, db = parts(a, b)
        r = residual(ej)
        f = np.sum(r * r, axis=-1)                                           # (C,)
        ridge = 1e-10 * np.eye(2 * kn)
        for _ in range(20):
            J = jacobian(da, db)
            g = (np.swapaxes(J, -1, -2) @ r[..., None])[..., 0]              # (C, 2K)
            z = np.empty_like(g)
            z[:, 0::2], z[:, 1::2] = a.T, b.T
            # Active set: a variable on a bound whose gradient points out of the box stays put.
            frozen = ((z <= 0.0) & (g > 0.0)) | ((z >= 1.0) & (g < 0.0))
            J = np.where(frozen[:, None, :], 0.0, J)
            H = np.swapaxes(J, -1, -2) @ J + ridge + frozen[..., None] * np.eye(2 * kn)
            step = np.linalg.solve(H, np.where(frozen, 0.0, g)[..., None])[..., 0]
            best = (a, b, f, ej, da, db)
            for t in (1.0, 0.5, 0.25):
                ta = np.clip(a - t * step[:, 0::2].T, 0.0, 1.0)
                tb = np.clip(b - t * step[:, 1::2].T, 0.0, 1.0)
                tej, tda, tdb = parts(ta, tb)
                tf = np.sum(residual(tej) ** 2, axis=-1)
                better = tf < best[2]
                if better.any():
                    sel = better[None, :]
                    best = (np.where(sel, ta, best[0]), np.where(sel, tb, best[1]),
                            np.where(better, tf, best[2]), np.where(sel[:, None], tej, best[3]),
                            np.where(sel[:, None], tda, best[4]),
                            np.where(sel[:, None], tdb, best[5]))
            if np.all(best[2] >= f * (1.0 - 1e-9)):
                break
            a, b, f, ej, da, db = best
            r = residual(ej)
        return a, b

    # Least squares first, then Lawson rounds that weight the sum's error by its size (towards
    # the smallest worst-case albedo error); keep the round with the smallest worst case.
    a, b = np.clip(c0, 0.0, 1.0), np.clip(c90, 0.0, 1.0)
    out0, out9, out_err = a, b, np.full(e.shape[-1], np.inf)
    omega = np.ones((e.shape[-1], m))
    for _ in range(rounds):
        sw = np.sqrt(omega)
        a, b = solve(a, b)
        r_tot = np.abs(parts(a, b)[0].sum(0) - etot).T                       # (C, M)
        err = r_tot.max(-1)
        better = err < out_err
        out0 = np.where(better[None, :], a, out0)
        out9 = np.where(better[None, :], b, out9)
        out_err = np.minimum(err, out_err)
        omega = omega * (r_tot + 0.05 * err[:, None] + 1e-12)
        omega = omega / omega.mean(-1, keepdims=True)
    return round_sig(out0), round_sig(out9)


def fit_target(target: LobeTarget, theta_deg: np.ndarray = FIT_THETA_DEG
               ) -> tuple[GSLobe, np.ndarray]:
    """Fit one target (see :func:`fit_targets`)."""
    return fit_targets([target], theta_deg)[0]
