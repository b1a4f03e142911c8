"""Direction-independent quadratures of single components for the class model (cached per
parameter set): single-scattering albedos of a rough dielectric, its averages over diffuse and
trapped light, the first-return statistics of a coat, the normal-relative HG split and a
conductor's hemispherical albedo (``docs/tmx.md`` § The changes against TM6, C1-C4)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from tm_core.cache import bounded_cache
from tm_core.kernels.fresnel import fresnel_dielectric
from tm_core.kernels.ggx import SMOOTH_ALPHA
from tm_core.models import ordinates
from tm_core.models.common import FgdFn
from tm_core.models.tmx import curves

__all__ = [
    "MU_NODES",
    "InterfaceAverages",
    "diffuse_interface",
    "hemispherical",
    "mu_grid",
    "normal_backscatter",
    "return_statistics",
    "rho_hemi",
    "ss_dielectric",
]

#: Cosine nodes of the albedo curves on ``mu_grid()`` (dense at grazing).
MU_NODES = curves.MU_NODES
_GL_X, _GL_W = np.polynomial.legendre.leggauss(24)
_HEMI_MU = 0.5 * (_GL_X + 1.0)  # Gauss-Legendre nodes on (0, 1)
_HEMI_W = 0.5 * _GL_W


def mu_grid() -> np.ndarray:
    """The cosine nodes of tmx's albedo curves, :func:`ordinates.curve_nodes` (``MU_NODES``)."""
    return ordinates.curve_nodes(MU_NODES)


@bounded_cache(maxsize=256)
def _computed(alpha: float, eta: float) -> np.ndarray:
    """The four curves of :mod:`.curves` (4, MU_NODES) by their quadrature (where the table does
    not serve them)."""
    return curves.node_curves(alpha, eta)


@bounded_cache(maxsize=256)
def _looked_up(alpha: float, eta: float) -> np.ndarray | None:
    """:func:`curves.lookup`, once per (alpha, eta) for both of its readers below."""
    return curves.lookup(alpha, eta)


@bounded_cache(maxsize=256)
def _ss_nodes(alpha: float, eta: float) -> tuple[np.ndarray, np.ndarray]:
    """(R_ss, T_ss) on ``mu_grid()``: the packaged table's (:func:`curves.lookup`), else their
    quadrature (:func:`ordinates.ss_albedos`)."""
    c = _looked_up(alpha, eta)
    if c is None:
        c = _computed(alpha, eta)
    return c[0], c[1]


def hemispherical(values: np.ndarray) -> np.ndarray:
    """2 int_0^1 f(mu) mu dmu from values at the 24 Gauss-Legendre cosines (last axis)."""
    return 2.0 * np.sum(values * (_HEMI_W * _HEMI_MU), axis=-1)


def ss_dielectric(mu: np.ndarray, alpha: float, eta: float) -> tuple[np.ndarray, np.ndarray]:
    """Single-scattering reflection and transmission albedos (R_ss, T_ss) of a GGX dielectric.

    Parameters
    ----------
    mu : (...) incident cosine on the side of index 1, in [0, 1]
    alpha : float GGX roughness; below SMOOTH_ALPHA the smooth Fresnel values (``tm_core.mc``
        treats such interfaces as delta events)
    eta : float relative index of the far side (n_far / n_near)

    Returns
    -------
    R_ss, T_ss : (...) ndarrays; R_ss + T_ss <= 1, the rest is the single-scattering loss. Off the
    smooth case, interpolated on ``mu_grid()`` in the albedos of :func:`ordinates.ss_albedos`
    (Walter et al. 2007: VNDF expectations of F G1 of the reflected and (1 - F) G1 of the
    refracted direction, as the Monte Carlo reference samples them).
    """
    mu = np.clip(np.asarray(mu, dtype=float), 0.0, 1.0)
    if alpha < SMOOTH_ALPHA:
        f = fresnel_dielectric(mu, np.asarray(eta))
        return f, 1.0 - f
    r, t = _ss_nodes(float(alpha), float(eta))
    grid = mu_grid()
    return np.interp(mu, grid, r), np.interp(mu, grid, t)


class InterfaceAverages(NamedTuple):
    """Direction-independent albedos of a dielectric interface: ``r_d``, ``t_d`` for
    cosine-weighted diffuse light from above, ``r_di``, ``t_di`` from below, ``r_trap``,
    ``t_trap`` for cosine-weighted light from below beyond the critical angle (eta > 1)."""

    r_d: float
    t_d: float
    r_di: float
    t_di: float
    r_trap: float
    t_trap: float


@bounded_cache(maxsize=256)
def diffuse_interface(alpha: float, eta: float, microfacet: str) -> InterfaceAverages:
    """Direction-independent averages of a dielectric interface (relative index ``eta`` below).

    ``ss``: the hemispherical averages of :func:`ss_dielectric` from both sides (R_ss is the
    integrand of FGD). ``conserving``: t = 1 - r with r from the same average, the internal
    diffuse escape by reciprocity (1 - r_d) / eta^2, trapped light reflected totally.
    """
    mu = _HEMI_MU
    r_a, t_a = ss_dielectric(mu, alpha, eta)
    if microfacet == "conserving":
        r_d = float(hemispherical(r_a))
        t_di = min(1.0, (1.0 - r_d) / (eta * eta))
        return InterfaceAverages(r_d, 1.0 - r_d, 1.0 - t_di, t_di, 1.0, 0.0)
    r_b, t_b = ss_dielectric(mu, alpha, 1.0 / eta)
    r_trap, t_trap = 1.0, 0.0
    if eta > 1.0:
        mu_c = np.sqrt(1.0 - 1.0 / (eta * eta))
        x = mu_c * _HEMI_MU
        r_c, t_c = ss_dielectric(x, alpha, 1.0 / eta)
        w = _HEMI_W * x
        r_trap = float(np.sum(r_c * w) / np.sum(w))
        t_trap = float(np.sum(t_c * w) / np.sum(w))
    return InterfaceAverages(float(hemispherical(r_a)), float(hemispherical(t_a)),
                             float(hemispherical(r_b)), float(hemispherical(t_b)), r_trap, t_trap)


@bounded_cache(maxsize=256)
def return_statistics(alpha: float, eta: float) -> tuple[np.ndarray, np.ndarray]:
    """First return of light transmitted down by a rough coat and sent back up along the mirror
    of each refracted direction (a smooth base): per cosine node of ``mu_grid()``, the
    expectations over the single-scattering transmitted distribution of R_ss from below and of
    R_ss in the escape cone (:func:`curves.node_curves`; from the table for eta > 1, where the
    class model uses them, and alpha >= ``curves.RETURN_ALPHA_MIN``, below which they follow the
    critical-angle step of R_ss from below too closely to interpolate; for eta < 1 the table's
    are not checked: where T_ss vanishes they are 0 by the TINY floor and the cubic blends that
    with their neighbours)."""
    c = _looked_up(alpha, eta) if alpha >= curves.RETURN_ALPHA_MIN and eta > 1.0 else None
    if c is None:
        c = _computed(alpha, eta)
    return c[2], c[3]


@bounded_cache(maxsize=64)
def _backscatter_table(g: float) -> tuple[np.ndarray, float]:
    """u(mu) on ``mu_grid()`` and its mu-average (see :func:`normal_backscatter`): the HG mass
    scattered below the horizontal from a beam going down, :func:`ordinates.scattered_below` at
    t = 0 (the azimuth exactly)."""
    u = ordinates.scattered_below(np.zeros(1), mu_grid(), g)[:, 0]
    u.setflags(write=False)
    return u, float(np.trapezoid(u, mu_grid()))


def normal_backscatter(mu: np.ndarray, g: float) -> tuple[np.ndarray, float]:
    """HG mass scattered into the opposite vertical hemisphere (``docs/tmx.md``, C4).

    For a beam travelling with |cos| = ``mu`` to the slab normal, the fraction of HG(g)-scattered
    light whose vertical direction is reversed: 1/2 at grazing, B_exact(g) at normal incidence.

    Returns
    -------
    u : (...) ndarray, the fraction for each ``mu``
    u_d : float, its average over mu in (0, 1) (isotropic radiance: the diffuse-light value)
    """
    tab, u_d = _backscatter_table(float(g))
    return np.interp(np.asarray(mu, dtype=float), mu_grid(), tab), u_d


@bounded_cache(maxsize=64)
def rho_hemi(fgd: FgdFn, alpha: float, eta: tuple[float, ...],
             kappa: tuple[float, ...]) -> np.ndarray:
    """Hemispherical (cosine-weighted) albedo of a conductor, per channel (C,)."""
    vals = fgd(_HEMI_MU[None, :], np.asarray(alpha), np.asarray(eta)[:, None],
               np.asarray(kappa)[:, None])
    return hemispherical(np.asarray(vals))
