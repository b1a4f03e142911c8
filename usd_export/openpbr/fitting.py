"""One ``open_pbr_surface`` per stack, fitted to the model's BSDF.

What is set from the physics and what is fitted (docs/openpbr.md):

* **coat** (when the top layer is an interface): ``coat_weight`` 1, ``coat_ior`` the top
  interface's relative index, ``coat_roughness`` = sqrt(alpha). Not fitted: the coat is the
  neutral dielectric it is, so its reflection is the same in every channel.
* **metal base**: ``base_color`` (F0), ``specular_color`` (the F82 edge tint) and
  ``specular_roughness``, started from the conductor's Fresnel in the medium above it and its
  alpha (less the roughening the graph adds under a coat), then fitted.
* **coat_color**, fitted when a medium absorbs under a coat: the tint of everything under it.
* **fuzz** (``fuzz_weight``, ``fuzz_color``, ``fuzz_roughness``), fitted when a medium scatters
  (optical depth of scattering > ``FUZZ_MIN_DEPTH``): the retro- and wide-scattered light.

Objective: the directional albedo on ``usd_export.fit.FIT_THETA_DEG`` (0-89 deg, every
channel; the coat included), weighted by ``ALBEDO_WEIGHT``, plus the relative L2 difference of
f cos(theta_o) on a coarser copy of the lobe network's BRDF grid (``usd_export.pipeline.brdf_grid``
at ``FIT_GRID``, theta_i 0-80 deg) without the coat's own reflection on either side (fixed, and
sharp enough to swamp the rest of an L2 norm). It is minimised by a projected Levenberg-Marquardt
(:func:`_solve`), the metal first, then the fuzz (:func:`fit_openpbr`). The errors reported are
the lobe target's measures on the whole BSDF and the full grid (``usd_export.pipeline.FitErrors``;
``lobe_max`` is 0: there are no lobes, and the provenance leaves it out).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

import tm_core
from tm_core.api import DEFAULT_MODEL
from tm_core.kernels.fresnel import fresnel_conductor
from tm_core.lobes import Lobes
from usd_export.fit import FIT_THETA_DEG, round_sig
from usd_export.openpbr import surface
from usd_export.openpbr.surface import OpenPBRSurface
from usd_export.pipeline import FitErrors, brdf_grid

__all__ = ["ALBEDO_WEIGHT", "FUZZ_MIN_DEPTH", "OpenPBRFit", "fit_openpbr"]

#: Weight of the albedo residuals (per angle and channel, RMS-normalised) against the BRDF's
#: relative L2 norm: 20 makes an RMS albedo error of 0.005 cost as much as a relative L2 of 0.1.
ALBEDO_WEIGHT = 20.0
#: Scattering optical depth (sum of sigma_s * thickness, any channel) above which a fuzz layer
#: is fitted.
FUZZ_MIN_DEPTH = 1e-3
#: Absorption optical depth under a coat above which ``coat_color`` is fitted.
TINT_MIN_DEPTH = 1e-4
_RGB = 3
#: Iterations (Jacobians) of the least-squares solver at most.
MAX_ITER = 40
#: Forward-difference step of the Jacobian, and the relative decrease of the cost that stops.
FD_STEP = 1e-6
REL_TOL = 1e-5
#: (n_theta_h, n_phi) of the objective's BRDF grid (the errors use the default, (32, 24)).
FIT_GRID = (16, 12)
#: The fuzz's starting weight in the second stage of the fit.
FUZZ_START_WEIGHT = 0.1


@dataclass(frozen=True)
class OpenPBRFit:
    """The fitted surface of one stack and how well it reproduces the model.

    surface : OpenPBRSurface
    errors : FitErrors (the lobe target's measures; ``lobe_max`` 0)
    theta_deg : (M,) fit angles; albedo_model, albedo_export : (M, C) directional albedos
    n_model_lobes : int; model : str
    """

    surface: OpenPBRSurface
    errors: FitErrors
    theta_deg: np.ndarray
    albedo_model: np.ndarray
    albedo_export: np.ndarray
    n_model_lobes: int
    model: str


@dataclass(frozen=True)
class _Plan:
    """What the stack has: the coat (or None), and whether to fit a tint and a fuzz."""

    coat_ior: float | None
    coat_roughness: float
    tint: bool
    fuzz: bool
    f0: np.ndarray
    f82: np.ndarray
    alpha_base: float
    albedo_s: np.ndarray
    depth_s: np.ndarray
    depth_a: np.ndarray


def _plan(stack: tm_core.Stack) -> _Plan:
    if not isinstance(stack.base, tm_core.Conductor):
        raise ValueError("stack: the openpbr target needs a conductor base")
    comps = [c for c in stack.components() if not c.is_null]
    top = comps[0]
    coat = top.kind == "interface"
    depth_s = np.zeros(stack.n_channels)
    depth_a = np.zeros(stack.n_channels)
    for c in comps:
        if c.kind == "medium":
            depth_s = depth_s + c.thickness * np.asarray(c.sigma_s)
            depth_a = depth_a + c.thickness * np.asarray(c.sigma_a)
    base = comps[-1]
    f0 = fresnel_conductor(np.asarray(1.0), base.eta, base.kappa)
    f_82 = fresnel_conductor(np.asarray(1.0 / 7.0), base.eta, base.kappa)
    ext = depth_s + depth_a
    albedo_s = np.divide(depth_s, ext, out=np.ones_like(ext), where=ext > 0)
    return _Plan(
        coat_ior=float(top.eta[0]) if coat else None,
        coat_roughness=float(np.sqrt(top.alpha)) if coat else 0.0,
        tint=coat and float(depth_a.max()) > TINT_MIN_DEPTH,
        fuzz=float(depth_s.max()) > FUZZ_MIN_DEPTH,
        f0=_rgb(f0), f82=_rgb(np.clip(surface.f82_tint(f0, f_82), 0.0, 1.0)),
        alpha_base=float(base.alpha), albedo_s=_rgb(albedo_s), depth_s=_rgb(depth_s),
        depth_a=_rgb(depth_a),
    )


def _rgb(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float).reshape(-1)
    return np.repeat(v, _RGB) if v.size == 1 else v


def _start(plan: _Plan) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Initial parameter vector and its bounds, from the physics."""
    rc4 = 2.0 * plan.coat_roughness**4 if plan.coat_ior is not None else 0.0
    rs = max(plan.alpha_base**2 - rc4, 0.0) ** 0.25
    x = [*plan.f0, *plan.f82, rs]
    lo, hi = [0.0] * 7, [1.0] * 7
    if plan.tint:
        x += list(np.exp(-2.0 * plan.depth_a))
        lo, hi = lo + [0.0] * 3, hi + [1.0] * 3
    if plan.fuzz:
        x += [float(np.clip(1.0 - np.exp(-plan.depth_s.mean()), 0.05, 0.95)),
              *np.clip(plan.albedo_s, 0.0, 1.0), 0.5]
        lo += [0.0, 0.0, 0.0, 0.0, surface.FUZZ_ROUGHNESS_MIN]
        hi += [1.0] * 5
    lo_a, hi_a = np.array(lo), np.array(hi)
    eps = 1e-6
    return np.clip(np.array(x, dtype=float), lo_a + eps, hi_a - eps), lo_a, hi_a


def _surface(plan: _Plan, x: np.ndarray) -> OpenPBRSurface:
    """The surface of parameter vector ``x`` (the layout of :func:`_start`)."""
    def c3(i: int) -> tuple[float, float, float]:
        return (float(x[i]), float(x[i + 1]), float(x[i + 2]))

    kw: dict[str, object] = {}
    i = 7
    if plan.coat_ior is not None:
        kw.update(coat_weight=1.0, coat_ior=plan.coat_ior, coat_roughness=plan.coat_roughness)
    if plan.tint:
        kw["coat_color"] = c3(i)
        i += 3
    if plan.fuzz:
        kw.update(fuzz_weight=float(x[i]), fuzz_color=c3(i + 1), fuzz_roughness=float(x[i + 4]))
    return OpenPBRSurface(c3(0), c3(3), float(x[6]), **kw)  # type: ignore[arg-type]  # typed above


def _without_top(lobes: Lobes) -> Lobes:
    """The mixture without its exact top-interface lobe (lobe 0 when ``top`` is set): the
    coat's reflection, when the top interface is the coat (a bare conductor's is the metal's)."""
    if lobes.top is None:
        return lobes
    energy = lobes.energy.copy()
    energy[..., 0, :] = 0.0
    return Lobes(lobes.cos_theta_i, energy, lobes.alpha, lobes.retro, lobes.flux,
                 lobes.component, lobes.normalized, None)


def _channels(a: np.ndarray, c: int) -> np.ndarray:
    return a[..., :1] if c == 1 else a


@dataclass(frozen=True)
class _Problem:
    """The fit's targets: model albedo (M, C) at cosines ``mu`` and the coat-free f cos on the
    objective's grid (``ref``, with sqrt solid-angle weights ``sw`` and directions wi, wo)."""

    mu: np.ndarray
    albedo: np.ndarray
    ref: np.ndarray
    sw: np.ndarray
    wi: np.ndarray
    wo: np.ndarray
    channels: int

    def residuals(self, plan: _Plan, x: np.ndarray) -> np.ndarray:
        s = _surface(plan, x)
        c = self.channels
        k_alb = ALBEDO_WEIGHT / np.sqrt(self.albedo.size)
        norm = float(np.sqrt(np.sum(np.square(self.sw * self.ref)))) or 1.0
        r_alb = (_channels(surface.albedo(s, self.mu), c) - self.albedo) * k_alb
        got = _channels(surface.evaluate(s, self.wi, self.wo, coat_reflection=False), c)
        return np.concatenate([r_alb.ravel(), (self.sw * (got - self.ref) / norm).ravel()])


def _solve(problem: _Problem, plan: _Plan, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray
           ) -> tuple[np.ndarray, float]:
    """Levenberg-Marquardt from ``x0``, projected onto [lo, hi]: the solution and its cost.

    The damped normal equations are n x n (n <= 15): no SVD of the m x n Jacobian, which with
    BLAS threads on a shared machine took 0.1-0.2 s each (scipy's bounded solvers). The
    Jacobian is a forward difference, stepped inwards at a bound.
    """
    x = np.array(x0, dtype=float)
    r = problem.residuals(plan, x)
    cost = float(r @ r)
    lam = 1e-3
    for _ in range(MAX_ITER):
        step = np.where(x + FD_STEP <= hi, FD_STEP, -FD_STEP)
        jac = np.empty((r.size, x.size))
        for j in range(x.size):
            xp = x.copy()
            xp[j] += step[j]
            jac[:, j] = (problem.residuals(plan, xp) - r) / step[j]
        a, g = jac.T @ jac, jac.T @ r
        for _ in range(12):
            dx = np.linalg.solve(a + lam * np.diag(np.diag(a) + 1e-12), -g)
            xn = np.clip(x + dx, lo, hi)
            rn = problem.residuals(plan, xn)
            cn = float(rn @ rn)
            if cn < cost:
                break
            lam *= 4.0
        else:
            break
        gain = cost - cn
        x, r, cost, lam = xn, rn, cn, max(lam / 3.0, 1e-9)
        if gain < REL_TOL * cost:
            break
    return x, 0.5 * cost


def fit_openpbr(stack: tm_core.Stack, model: str = DEFAULT_MODEL) -> OpenPBRFit:
    """Fit one ``open_pbr_surface`` to ``stack``'s BSDF under ``model`` (module docstring).

    Raises
    ------
    ValueError
        A base that is not a conductor, a channel count other than 1 or 3, or a stack the model
        rejects.
    """
    from tm_core import bsdf

    plan = _plan(stack)
    mu = np.cos(np.radians(FIT_THETA_DEG))
    lobes = tm_core.lobes(stack, mu, model=model)
    if lobes.n_channels not in (1, _RGB):
        raise ValueError(f"stack: export needs 1 or 3 spectral channels, got {lobes.n_channels}")
    c = lobes.n_channels
    albedo_model = np.asarray(bsdf.albedo(lobes), dtype=float)               # (M, C)
    wi, wo, weight = brdf_grid()
    grid_lobes = tm_core.lobes(stack, wi[..., 2], model=model)
    ref_full = bsdf.evaluate(grid_lobes, wi, wo) * wo[..., 2:3]              # (I, N, C)
    # The objective's grid: coarser (a quarter of the directions) and without the coat.
    wi, wo, weight = brdf_grid(*FIT_GRID)
    fixed = _without_top(grid_lobes) if plan.coat_ior is not None else grid_lobes
    ref = bsdf.evaluate(fixed, wi, wo) * wo[..., 2:3]
    problem = _Problem(mu, albedo_model * 1.0, ref, np.sqrt(weight)[..., None], wi, wo, c)
    # Stage 1: the metal (and the coat's tint); stage 2, for a scattering medium, adds the fuzz
    # from stage 1's metal, and is kept only if it fits better (the fuzz may not help: a
    # forward-scattering medium mostly widens the metal's lobe).
    metal = replace(plan, fuzz=False)
    x0, lo, hi = _start(metal)
    x_fit, cost = _solve(problem, metal, x0, lo, hi)
    if plan.fuzz:
        x0, lo, hi = _start(plan)
        x0[: x_fit.size] = np.clip(x_fit, lo[: x_fit.size] + 1e-6, hi[: x_fit.size] - 1e-6)
        x0[x_fit.size] = FUZZ_START_WEIGHT
        x_fuzz, cost_fuzz = _solve(problem, plan, x0, lo, hi)
        if cost_fuzz < cost:
            x_fit, metal = x_fuzz, plan
    plan = metal
    s = _rounded(_surface(plan, x_fit))
    albedo_export = _channels(surface.albedo(s, mu), c)
    return OpenPBRFit(s, _errors(s, albedo_export, albedo_model, ref_full, c),
                      FIT_THETA_DEG.copy(), albedo_model, albedo_export, lobes.n_lobes,
                      model if isinstance(model, str) else "custom")


def _rounded(s: OpenPBRSurface) -> OpenPBRSurface:
    """``s`` with every value at 6 significant digits (what the files hold)."""
    def r(v: float) -> float:
        return float(round_sig(v, 6))

    def r3(c: tuple[float, float, float]) -> tuple[float, float, float]:
        return (r(c[0]), r(c[1]), r(c[2]))

    return OpenPBRSurface(r3(s.base_color), r3(s.specular_color), r(s.specular_roughness),
                          r(s.coat_weight), r3(s.coat_color), r(s.coat_roughness), r(s.coat_ior),
                          r(s.coat_darkening), r(s.fuzz_weight), r3(s.fuzz_color),
                          r(s.fuzz_roughness))


def _errors(s: OpenPBRSurface, albedo_export: np.ndarray, albedo_model: np.ndarray,
            ref: np.ndarray, c: int) -> FitErrors:
    """The lobe target's error measures (``usd_export.pipeline``) of the fitted surface."""
    wi, wo, weight = brdf_grid()
    got = _channels(surface.evaluate(s, wi, wo), c)
    w = weight[..., None]
    with np.errstate(over="ignore", invalid="ignore"):
        num2, den2 = float(np.sum(w * (got - ref) ** 2)), float(np.sum(w * ref**2))
    num1, den1 = float(np.sum(w * np.abs(got - ref))), float(np.sum(w * np.abs(ref)))
    # a black stack (nothing under a coat, or no light back at all): 0, as the lobe target's
    l2 = float(np.sqrt(num2 / den2)) if den2 > 0 else 0.0
    l1 = num1 / den1 if den1 > 0 else 0.0
    diff = albedo_export - albedo_model
    i_max = int(np.argmax(np.abs(diff).max(axis=-1)))
    return FitErrors(
        albedo_rms=float(round_sig(np.sqrt(np.mean(diff**2)), 4)),
        albedo_max=float(round_sig(np.abs(diff).max(), 4)),
        albedo_max_theta_deg=float(FIT_THETA_DEG[i_max]),
        brdf_rel_l2=float(round_sig(l2, 4)),
        brdf_rel_l1=float(round_sig(l1, 4)),
    )
