"""A lobe fitted alone as two ``generalized_schlick_bsdf`` lobes of one roughness (pure NumPy and
SciPy): the bare conductor's export.

A bare conductor is one model lobe with no coat above it. One Schlick lobe cannot follow its
albedo: a metal's Fresnel reflectance dips below its normal-incidence value before it rises to 1
at grazing (aluminium falls from 0.91-0.92 at 0 deg to 0.84-0.88 at 80 deg), a Schlick curve
c0 + (c90 - c0) (1 - V.H)^p with p >= 1 never dips, and MaterialX's energy compensation adds up
to 8 % more near grazing (its E_ss fit for a smooth lobe falls to 0.92 at 86 deg). The single
lobe's error, spread by its minimax over 0-89 deg, was 0.043 on smooth gold and 0.087 on smooth
aluminium. MaterialX 1.39's ``color82`` models the dip, but 1.38 has no such input; a sum of two
Schlick curves with different exponents can dip (the lobe with the larger exponent falls first),
and every MaterialX reads it.

:func:`fit_pair` takes the single lobe's fit (``usd_export.fit.fit_targets``) as lobe 1 and a
black lobe 2 with the same roughness, then solves every parameter of both (per channel: color0 and
color90 of each lobe; shared: each lobe's exponent and node weight) by SciPy's bounded
trust-region least squares with the analytic Jacobian, in ``PAIR_ROUNDS`` Lawson rounds (each
angle's weight multiplied by its absolute residual, towards the smallest largest error). Lobe 2
starts at the exponent of lobe 1 times each of ``PAIR_STARTS``; the start with the smaller largest
error is kept. The exponents, colours and weights stay in the ranges of the single lobe's fit
(exponents in ``EXPONENT_RANGE``, colours in [0, 1], weights in [``PAIR_WEIGHT_MIN``, 1]).

Moments are binned by V.H (``fit.binned_weights``) during the solve, so one evaluation costs a few
hundred powers; the energies reported are those of the rounded parameters on the exact
quadrature. **Not continuous in the target**: the choice between the two starts, and the local
minimum each start reaches, can change between neighbouring stacks (along alpha 0-0.5 the
exported albedo's error moved by up to 0.008 from one stack to the next). So the bake, which
interpolates fits of neighbouring stacks, does not use it (``fit_stack(..., pair=False)``):
a textured bare conductor is baked with one lobe. A continuous variant (a soft minimum over a
grid of exponent pairs, node weights 1, colours by Gauss-Newton from a fixed start) was tried
and measured worse: median 0.0058, worst 0.065 on the 54 stacks below.
"""

from __future__ import annotations

import numpy as np

from usd_export import network
from usd_export.fit import (
    EXPONENT_RANGE,
    FIT_THETA_DEG,
    LobeTarget,
    binned_weights,
    fit_targets,
    round_sig,
)
from usd_export.network import GSLobe

__all__ = ["PAIR_NFEV", "PAIR_ROUNDS", "PAIR_STARTS", "PAIR_WEIGHT_MIN", "fit_pair"]

#: Lawson rounds of the pair's solve (each a bounded least squares of at most ``PAIR_NFEV``
#: evaluations). Measured on 6 metals (the presets gold, aluminium, silver, copper, chromium,
#: titanium) x 9 roughnesses 0-1, largest albedo error at 0-89 deg over the 54 stacks, median
#: (max) and the pair's CPU time, one run: 3 rounds of 20 evaluations 0.0039 (0.0111) in 101 ms,
#: 2 of 20 0.0047 (0.0114) in 47 ms, 3 of 10 0.0047 (0.0104) in 42 ms.
PAIR_ROUNDS = 3
PAIR_NFEV = 20
#: Lobe 2's starting exponents, as multiples of lobe 1's. One start alone (4 or 0.25) left some
#: stacks in a local minimum (smooth chromium at 0.020, the worst 0.023-0.034); with both the
#: worst of the 54 stacks is 0.011.
PAIR_STARTS = (4.0, 0.25)
#: The smallest node weight of either lobe (> 0: the node is written).
PAIR_WEIGHT_MIN = 1e-2


class _Pair:
    """The energy model of two lobes over binned moments, with its Jacobian.

    Variables z (4 C + 4): color0 and color90 of lobe 1 (C each), then of lobe 2, then the log
    exponents (2), then the node weights (2). Lobe j's albedo at angle m, channel c:

        w_j [a T0 + d S1 + k (a^2 T0 + 2 a d S1 + d^2 S2)],  d = b - a

    with T0 = sum w_q, S1 = sum w_q s, S2 = sum w_q s^2, s = (1 - V.H)^p_j over the quadrature
    (here its histogram), k = (1 - E_ss) / E_ss.
    """

    def __init__(self, hist: np.ndarray, k: np.ndarray, n_channels: int) -> None:
        xb = np.linspace(0.0, 1.0, hist.shape[-1])
        self.hist = hist                                              # (M, B)
        self.log1mx = np.log(np.maximum(1.0 - xb, 1e-300))            # (B,); its s is 0 at x = 1
        self.t0 = hist.sum(-1)[:, None]                               # (M, 1)
        self.k = k[:, None]                                           # (M, 1)
        self.c = n_channels
        self.n = 4 * n_channels + 4

    def energies(self, z: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """The pair's albedo (M, C) at ``z`` and, with ``jac``, its Jacobian (M, C, 4 C + 4)."""
        c, t0, kk = self.c, self.t0, self.k
        cols = z[:4 * c].reshape(2, 2, c)
        p, w = np.exp(z[4 * c:4 * c + 2]), z[4 * c + 2:]
        e = np.zeros((t0.shape[0], c))
        jm = np.zeros((t0.shape[0], c, self.n)) if jac else None
        ch = np.arange(c)
        for j in range(2):
            s = np.exp(p[j] * self.log1mx)
            s[-1] = 0.0
            basis = np.stack([s, s * s, s * self.log1mx, 2.0 * s * s * self.log1mx], -1)
            s1, s2, ds1, ds2 = (v[:, None] for v in (self.hist @ basis).T)
            a, d = cols[j, 0][None], (cols[j, 1] - cols[j, 0])[None]
            ej = a * t0 + d * s1 + kk * (a * a * t0 + 2.0 * a * d * s1 + d * d * s2)
            e += w[j] * ej
            if jm is not None:
                da_ = t0 - s1 + kk * (2.0 * a * t0 + 2.0 * (d - a) * s1 - 2.0 * d * s2)
                db_ = s1 + kk * (2.0 * a * s1 + 2.0 * d * s2)
                jm[:, ch, 2 * j * c + ch] = w[j] * da_
                jm[:, ch, (2 * j + 1) * c + ch] = w[j] * db_
                jm[:, :, 4 * c + j] = w[j] * p[j] * (d * ds1 + kk * (2.0 * a * d * ds1
                                                                     + d * d * ds2))
                jm[:, :, 4 * c + 2 + j] = ej
        return e, jm


def fit_pair(target: LobeTarget, theta_deg: np.ndarray = FIT_THETA_DEG
             ) -> list[tuple[GSLobe, np.ndarray]]:
    """Two forward lobes of one roughness whose sum follows ``target`` (module docstring).

    Returns [(lobe, its albedo (M, C))] for lobe 1 and lobe 2, the albedos those of the rounded
    parameters (``SIG_DIGITS``; exponents to 4 digits) on the exact quadrature, as
    ``fit_targets`` reports them. ``target`` must be a forward lobe (not retroreflective).
    """
    from scipy.optimize import least_squares

    if target.retro:
        raise ValueError("fit_pair: a forward lobe only")
    (one, _), = fit_targets([target], theta_deg)
    mu = np.cos(np.radians(theta_deg))
    m, cn = mu.size, target.energy.shape[-1]
    x, wq, _ = network.vndf_quadrature(mu, one.alpha)
    ess = network.ess_analytic(mu, one.alpha)
    k = (1.0 - ess) / ess
    model = _Pair(binned_weights(x, wq), k, cn)
    e = target.energy
    log_p = np.log(np.asarray(EXPONENT_RANGE, dtype=float))
    lo = np.r_[np.zeros(4 * cn), log_p[0], log_p[0], PAIR_WEIGHT_MIN, PAIR_WEIGHT_MIN]
    hi = np.r_[np.ones(4 * cn), log_p[1], log_p[1], 1.0, 1.0]
    best: tuple[float, np.ndarray] | None = None
    for factor in PAIR_STARTS:
        z = np.clip(np.r_[one.color0, one.color90, np.zeros(2 * cn), np.log(one.exponent),
                          np.log(one.exponent * factor), one.weight, 1.0], lo, hi)
        omega = np.full((m, cn), 1.0 / m)
        for _ in range(PAIR_ROUNDS):
            root = np.sqrt(omega)

            def fun(zz: np.ndarray, root: np.ndarray = root) -> np.ndarray:
                return (root * (model.energies(zz, False)[0] - e)).ravel()

            def jac(zz: np.ndarray, root: np.ndarray = root) -> np.ndarray:
                jm = model.energies(zz, True)[1]
                assert jm is not None
                return (root[..., None] * jm).reshape(m * cn, -1)

            z = least_squares(fun, z, jac=jac, bounds=(lo, hi), method="trf", xtol=1e-10,
                              ftol=1e-12, gtol=1e-12, max_nfev=PAIR_NFEV).x
            r = np.abs(model.energies(z, False)[0] - e)
            omega = omega * (r + 1e-3 * r.max(0) + 1e-12)
            omega = omega / omega.sum(0)
        err = float(np.abs(model.energies(z, False)[0] - e).max())
        if best is None or err < best[0]:
            best = (err, z)
    assert best is not None
    z = best[1]
    out = []
    for j in range(2):
        c0 = round_sig(np.clip(z[2 * j * cn:(2 * j + 1) * cn], 0.0, 1.0))
        c90 = round_sig(np.clip(z[(2 * j + 1) * cn:(2 * j + 2) * cn], 0.0, 1.0))
        p = float(round_sig(np.clip(np.exp(z[4 * cn + j]), *EXPONENT_RANGE), 4))
        w = float(round_sig(np.clip(z[4 * cn + 2 + j], PAIR_WEIGHT_MIN, 1.0)))
        mom = network.schlick_moments(x, wq, p)                                   # (M, 5)
        energy = w * network.energy_from_moments(mom, k, c0[None], c90[None])
        out.append((GSLobe(tuple(float(v) for v in c0), tuple(float(v) for v in c90), p,
                           one.alpha, False, w), energy))
    return out
