"""Statistical and numerical test helpers, shipped with the package (like Mitsuba's ``mi.chi2``).

All deterministic:

* :func:`gauss_legendre`: a composite Gauss-Legendre rule on an interval;
* :func:`hemisphere_quadrature` / :func:`integrate_hemisphere`: a product quadrature over the upper
  hemisphere of outgoing directions (composite Gauss-Legendre in theta, periodic trapezoid in phi),
  for pdf normalisation and albedo checks;
* :func:`directional_albedo_by_integration`: the integral of ``f cos(theta_o)`` for a BRDF callable;
* :func:`chi2_test`: Pearson's chi-square goodness-of-fit test of a sampling routine against its
  claimed density, with pooling of sparse cells, a Sidak correction for a suite of tests
  (:func:`sidak_threshold`) and an optional dump of the observed / expected histograms;
  :func:`chi2_test_lobes` applies it to ``tm_core.bsdf.sample`` and ``pdf``;
* :func:`direction_from_angles`: unit vectors from polar and azimuth angles in degrees.

Conventions: directions are unit vectors in the local frame (z along the normal) pointing away from
the surface; phi is measured from +x, so phi = 180 deg is the mirror side of
wi = (sin ti, 0, cos ti).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

if TYPE_CHECKING:
    from tm_core.lobes import Lobes

__all__ = [
    "Chi2Result",
    "chi2_test",
    "chi2_test_lobes",
    "direction_from_angles",
    "directional_albedo_by_integration",
    "gauss_legendre",
    "hemisphere_quadrature",
    "integrate_hemisphere",
    "sidak_threshold",
]

#: Gauss-Legendre order of each theta panel of :func:`hemisphere_quadrature`.
_PANEL_ORDER = 8
#: Directions evaluated per call of the integrand (bounds the memory of a quadrature).
_DIRECTIONS_PER_CALL = 1 << 16


def direction_from_angles(
    theta_deg: np.ndarray | float, phi_deg: np.ndarray | float = 0.0
) -> np.ndarray:
    """Unit vector (..., 3) for polar angle ``theta_deg`` and azimuth ``phi_deg`` (degrees).

    ``(sin t cos p, sin t sin p, cos t)``: phi = 0 is the +x side (the retro side of an incident
    direction ``direction_from_angles(ti, 0)``), phi = 180 its mirror side.
    """
    t = np.radians(np.asarray(theta_deg, dtype=float))
    p = np.radians(np.asarray(phi_deg, dtype=float))
    t, p = np.broadcast_arrays(t, p)
    return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)


def gauss_legendre(
    n: int, panels: int = 1, a: float = 0.0, b: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Composite Gauss-Legendre rule on [a, b]: ``panels`` equal panels of ``n`` nodes each.

    Returns the nodes and weights, (panels * n,) each; the weights sum to b - a.

    >>> x, w = gauss_legendre(4, panels=3, a=0.0, b=2.0)
    >>> x.shape, round(float(w.sum()), 12), round(float(np.sum(w * x**7)), 12)  # exact: 2**8 / 8
    ((12,), 2.0, 32.0)
    """
    x, w = np.polynomial.legendre.leggauss(n)
    edges = np.linspace(a, b, panels + 1)
    half = 0.5 * np.diff(edges)[:, None]
    mid = 0.5 * (edges[1:] + edges[:-1])[:, None]
    return (mid + half * x).ravel(), (half * w).ravel()


def _phi_of_s(s: np.ndarray, phi0: float, phi_warp: float) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth warp phi(s) = phi0 + s - (c / 2) sin(2 s) and its derivative 1 - c cos(2 s).

    It is periodic and monotone for c = ``phi_warp`` in [0, 1), and packs nodes (by 1 / (1 - c))
    around phi0 and phi0 + pi: the plane of incidence, where every lobe of an isotropic BRDF is
    centred. Near grazing incidence reflected lobes are very narrow in azimuth (a GGX lobe of alpha
    0.05 at 85 deg is about 0.5 deg wide), so a uniform azimuth grid misses most of them.
    """
    if not 0.0 <= phi_warp < 1.0:
        raise ValueError(f"phi_warp: must be in [0, 1), got {phi_warp}")
    return phi0 + s - 0.5 * phi_warp * np.sin(2.0 * s), 1.0 - phi_warp * np.cos(2.0 * s)


def hemisphere_quadrature(
    n_theta: int = 256, n_phi: int = 512, phi0: float = 0.0, phi_warp: float = 0.9
) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and solid-angle weights of a product rule over the upper hemisphere.

    Theta in [0, pi/2] uses composite Gauss-Legendre (panels of order 8; ``n_theta`` is rounded up
    to a multiple of 8). The azimuth uses the periodic trapezoid rule with ``n_phi`` nodes in a
    warped variable s (:func:`_phi_of_s`) that packs nodes around the plane of incidence
    ``phi0`` / ``phi0 + pi`` (radians) by a factor ``1 / (1 - phi_warp)``; ``phi_warp = 0`` is the
    uniform rule. The weights include ``sin(theta)`` and the warp's Jacobian and sum to 2 pi up to
    rounding.

    Accuracy: integrands smooth on the scale of the node spacing. With the defaults, GGX lobes
    about directions in the plane ``phi0`` down to alpha = 0.05 integrate to about 1e-5 relative
    at incidence angles up to 85 deg. Nearly specular lobes (alpha < ~0.02) need more nodes.

    Returns
    -------
    wo : (M, 3) unit directions, M = n_theta' * n_phi
    weight : (M,) solid-angle weights (sr)
    """
    n_panels = max(1, math.ceil(n_theta / _PANEL_ORDER))
    theta, w_theta = gauss_legendre(_PANEL_ORDER, n_panels, 0.0, 0.5 * np.pi)
    s = (np.arange(n_phi) + 0.5) * (2.0 * np.pi / n_phi)
    phi, dphi_ds = _phi_of_s(s, phi0, phi_warp)
    w_phi = dphi_ds * (2.0 * np.pi / n_phi)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    wo = np.stack(np.broadcast_arrays(st * np.cos(phi), st * np.sin(phi), ct), axis=-1)
    weight = (w_theta * np.sin(theta))[:, None] * w_phi[None, :]
    return wo.reshape(-1, 3), weight.reshape(-1)


def integrate_hemisphere(
    fn: Callable[[np.ndarray], np.ndarray],
    n_theta: int = 256,
    n_phi: int = 512,
    phi0: float = 0.0,
    phi_warp: float = 0.9,
) -> np.ndarray:
    """Integral of ``fn(wo)`` over the upper hemisphere of directions (d omega in sr).

    Parameters
    ----------
    fn : callable
        Maps directions ``wo`` (M, 3) to values (M, ...); called on chunks of directions.
    n_theta, n_phi, phi0, phi_warp
        Resolution and azimuth warp of :func:`hemisphere_quadrature`; ``phi0`` (radians) should be
        the azimuth of the incident direction.

    Returns
    -------
    (...) ndarray  the integral, with the trailing shape of ``fn``'s values.
    """
    wo, weight = hemisphere_quadrature(n_theta, n_phi, phi0, phi_warp)
    total: np.ndarray | float = 0.0
    for start in range(0, len(weight), _DIRECTIONS_PER_CALL):
        values = np.asarray(fn(wo[start : start + _DIRECTIONS_PER_CALL]), dtype=float)
        w = weight[start : start + _DIRECTIONS_PER_CALL].reshape((-1,) + (1,) * (values.ndim - 1))
        total = total + np.sum(values * w, axis=0)
    return np.asarray(total)


def directional_albedo_by_integration(
    brdf_fn: Callable[[np.ndarray, np.ndarray], np.ndarray], wi: np.ndarray, n: int = 256
) -> np.ndarray:
    """Directional albedo ``integral of f(wi, wo) cos(theta_o) d omega_o`` by quadrature.

    Parameters
    ----------
    brdf_fn : callable
        ``brdf_fn(wi, wo) -> (..., C)``: f without cosines, broadcasting ``wi`` (1, 3) against
        ``wo`` (M, 3).
    wi : (3,) array_like
        Incident direction (z > 0), pointing away from the surface.
    n : int
        Theta resolution; phi uses ``2 n`` nodes (see :func:`hemisphere_quadrature`).

    Returns
    -------
    (C,) ndarray  (or the trailing shape of ``brdf_fn``'s values).

    Notes
    -----
    The azimuth grid is packed around the plane of incidence of ``wi`` (see
    :func:`hemisphere_quadrature`).
    """
    wi = np.asarray(wi, dtype=float).reshape(1, 3)
    phi0 = float(np.arctan2(wi[0, 1], wi[0, 0]))

    def integrand(wo: np.ndarray) -> np.ndarray:
        f = np.asarray(brdf_fn(wi, wo), dtype=float)
        return f * wo[:, 2].reshape((-1,) + (1,) * (f.ndim - 1))

    return integrate_hemisphere(integrand, n, 2 * n, phi0=phi0)


def sidak_threshold(significance: float, n_tests: int) -> float:
    """Per-test level so that ``n_tests`` independent tests keep ``significance`` overall.

    Sidak: ``1 - (1 - significance) ** (1 / n_tests)``.
    """
    if not 0.0 < significance < 1.0:
        raise ValueError(f"significance: must be in (0, 1), got {significance}")
    if n_tests < 1:
        raise ValueError(f"n_tests: must be >= 1, got {n_tests}")
    return float(-np.expm1(np.log1p(-significance) / n_tests))


@dataclass(frozen=True)
class Chi2Result:
    """Outcome of :func:`chi2_test`.

    accepted : bool           the null hypothesis (samples follow the pdf) is not rejected
    p_value : float           chi-square p-value of the pooled histogram
    threshold : float         per-test significance after the Sidak correction
    statistic : float         Pearson's chi-square statistic
    dof : int                 degrees of freedom (used cells - 1)
    n_cells, n_pooled : int   cells in the histogram, and cells merged because expected < 5
    pdf_integral : float      sum of the expected cell masses (should be the valid-sample fraction)
    valid_fraction : float    fraction of samples above the horizon
    reason : str              why the test was rejected before the chi-square (empty otherwise)
    report : str              a readable summary (include it in assertion messages)
    dump : Path or None       file with the observed / expected histograms, if dumped
    """

    accepted: bool
    p_value: float
    threshold: float
    statistic: float
    dof: int
    n_cells: int
    n_pooled: int
    pdf_integral: float
    valid_fraction: float
    reason: str
    report: str
    dump: Path | None


def _cell_edges(res: tuple[int, int], warp: str, phi_warp: float) -> tuple[np.ndarray, np.ndarray]:
    """Theta edges and azimuth edges (relative to phi0) of the histogram cells."""
    n_t, n_p = res
    if warp == "theta":
        t_edges = np.linspace(0.0, 0.5 * np.pi, n_t + 1)
    elif warp == "mu":  # uniform in cos(theta): cells of equal solid angle
        t_edges = np.arccos(np.clip(np.linspace(1.0, 0.0, n_t + 1), 0.0, 1.0))
    else:
        raise ValueError(f"warp: must be 'theta' or 'mu', got {warp!r}")
    p_edges, _ = _phi_of_s(np.linspace(0.0, 2.0 * np.pi, n_p + 1), 0.0, phi_warp)
    return t_edges, p_edges


def _expected_masses(
    pdf_fn: Callable[[np.ndarray], np.ndarray],
    t_edges: np.ndarray,
    p_edges: np.ndarray,
    order: int,
    phi0: float,
) -> np.ndarray:
    """Integral of the pdf over every (theta, phi) cell: product Gauss-Legendre of ``order``^2."""
    x, w = np.polynomial.legendre.leggauss(order)
    n_t, n_p = len(t_edges) - 1, len(p_edges) - 1
    ht, hp = 0.5 * np.diff(t_edges), 0.5 * np.diff(p_edges)
    theta = (0.5 * (t_edges[1:] + t_edges[:-1]))[:, None] + ht[:, None] * x  # (n_t, order)
    phi = phi0 + (0.5 * (p_edges[1:] + p_edges[:-1]))[:, None] + hp[:, None] * x  # (n_p, order)
    wt = ht[:, None] * w * np.sin(theta)  # (n_t, order), includes sin(theta)
    wp = hp[:, None] * w  # (n_p, order)
    st, ct = np.sin(theta), np.cos(theta)
    masses = np.zeros((n_t, n_p))
    cp, sp = np.cos(phi).ravel(), np.sin(phi).ravel()
    for i in range(n_t):  # loop over theta rows keeps memory at n_p * order^2 directions
        wo = np.stack(
            np.broadcast_arrays(
                st[i][:, None] * cp[None, :], st[i][:, None] * sp[None, :], ct[i][:, None]
            ),
            axis=-1,
        ).reshape(-1, 3)
        p = np.asarray(pdf_fn(wo), dtype=float).reshape(order, n_p, order)
        masses[i] = np.einsum("a,apb,pb->p", wt[i], p, wp)
    return masses


def chi2_test(
    sample_fn: Callable[[np.ndarray], np.ndarray],
    pdf_fn: Callable[[np.ndarray], np.ndarray],
    *,
    n_samples: int = 200_000,
    res: tuple[int, int] = (32, 64),
    warp: str = "theta",
    phi0: float = 0.0,
    phi_warp: float = 0.9,
    order: int = 6,
    seed: int = 0,
    significance: float = 0.01,
    n_tests: int = 1,
    integral_tol: float = 2e-3,
    dump_dir: str | Path | None = None,
    name: str = "chi2",
) -> Chi2Result:
    """Pearson chi-square test of a direction sampler against its density over the upper hemisphere.
 Draw ``n_samples`` directions from ``sample_fn`` with uniforms from
    ``np.random.default_rng(seed)``, histogram them over a (theta, phi) grid, and compare with the
    expected counts ``n_samples * integral of pdf_fn over each cell`` (scaled to the valid samples:
    a test of shape; the normalisation is checked separately). Cells with an expected count below 5
    are pooled (in order of increasing expectation) into one cell; the p-value comes from
    ``scipy.stats.chi2`` with ``used cells - 1`` degrees of freedom and is compared with the
    Sidak-corrected level
    :func:`sidak_threshold` (``significance``, ``n_tests``).

    Parameters
    ----------
    sample_fn : callable
        ``sample_fn(u) -> wo``: uniforms ``u`` (N, 3) in [0, 1) to directions (N, 3). A failed
        sample is marked by ``wo.z <= 0`` (e.g. a zero vector); it is not binned.
    pdf_fn : callable
        ``pdf_fn(wo) -> (M,)``: solid-angle density for directions (M, 3) with ``wo.z > 0``.
    n_samples : int
        Sample count.
    res : (int, int)
        Number of theta and phi cells.
    warp : {"theta", "mu"}
        Cells uniform in theta (finer near the normal), or uniform in cos(theta) (equal solid
        angle).
    phi0, phi_warp : float
        Azimuth cells are uniform in the warped variable of :func:`hemisphere_quadrature`: narrower,
        by ``1 - phi_warp``, around the plane of incidence ``phi0`` (radians; the azimuth of wi);
        ``phi_warp = 0`` gives uniform cells.
    order : int
        Gauss-Legendre order per cell and dimension for the expected masses.
    seed : int
        Seed of the uniforms.
    significance, n_tests : float, int
        Overall significance of a suite of ``n_tests`` tests.
    integral_tol : float
        Allowed difference between the pdf's integral over the cells and the fraction of valid
        samples (beyond 5 binomial standard errors).
    dump_dir : path, optional
        If given, write ``<name>.npz`` (observed, expected, edges) there.
    name : str
        Label used in the report and the dump file name.

    Returns
    -------
    Chi2Result
        ``.accepted`` and a readable ``.report``.

    Notes
    -----
    Sanity checks run before the chi-square and reject on their own: a negative or non-finite
    pdf, a pdf integral above ``1 + integral_tol`` or away from the fraction of valid samples, and
    samples in cells whose expected mass is (numerically) zero.
    Following Mitsuba's ``chi2`` module, the test is only as good as the quadrature of the expected
    masses: cells must be small compared with the features of the pdf (``res``, ``order``).
    """
    rng = np.random.default_rng(seed)
    wo = np.asarray(sample_fn(rng.random((n_samples, 3))), dtype=float).reshape(n_samples, 3)
    t_edges, p_edges = _cell_edges(res, warp, phi_warp)
    valid = np.isfinite(wo).all(axis=-1) & (wo[:, 2] > 0)
    observed = _histogram(wo[valid], t_edges, p_edges, phi0)
    masses = _expected_masses(pdf_fn, t_edges, p_edges, order, phi0)
    pdf_integral = float(masses.sum())
    valid_fraction = float(valid.mean())
    n_valid = int(valid.sum())
    # A shape test: the expected counts are scaled to the valid samples (the normalisation has its
    # own check in _rejection, with a tolerance for the quadrature of a normalising table).
    expected = masses * (n_valid / pdf_integral) if pdf_integral > 0 else masses * 0.0
    threshold = sidak_threshold(significance, n_tests)
    reason = _rejection(masses, observed, valid_fraction, n_valid, n_samples, integral_tol)
    cells = _pooled(observed.ravel(), expected.ravel())
    statistic, dof, p_value = _pearson(cells)
    accepted = not reason and p_value > threshold
    dump: Path | None = None
    if dump_dir is not None:
        dump = _dump(Path(dump_dir) / f"{name}.npz", observed, expected, t_edges, p_edges + phi0)
    report = (
        f"{name}: {'accepted' if accepted else 'REJECTED'}; p = {p_value:.4g} "
        f"(threshold {threshold:.3g}, Sidak over {n_tests}), chi2 = {statistic:.1f}, dof = {dof}, "
        f"cells {observed.size} ({cells.n_pooled} pooled), pdf integral {pdf_integral:.6f}, "
        f"valid samples {valid_fraction:.6f}"
        + (f"; {reason}" if reason else "")
        + (f"; dump {dump}" if dump else "")
    )
    return Chi2Result(
        accepted=accepted,
        p_value=p_value,
        threshold=threshold,
        statistic=statistic,
        dof=dof,
        n_cells=int(observed.size),
        n_pooled=cells.n_pooled,
        pdf_integral=pdf_integral,
        valid_fraction=valid_fraction,
        reason=reason,
        report=report,
        dump=dump,
    )


def _histogram(
    w: np.ndarray, t_edges: np.ndarray, p_edges: np.ndarray, phi0: float
) -> np.ndarray:
    """Counts of the directions ``w`` (N, 3), z > 0, in the (theta, phi - phi0) cells."""
    theta = np.arccos(np.clip(w[:, 2] / np.linalg.norm(w, axis=-1), -1.0, 1.0))
    phi = np.mod(np.arctan2(w[:, 1], w[:, 0]) - phi0, 2.0 * np.pi)
    observed, _, _ = np.histogram2d(theta, phi, bins=[t_edges, p_edges])
    return observed


def _rejection(
    masses: np.ndarray,
    observed: np.ndarray,
    valid_fraction: float,
    n_valid: int,
    n_samples: int,
    integral_tol: float,
) -> str:
    """Why the sampler fails before any chi-square (see :func:`chi2_test`'s Notes), or ""."""
    pdf_integral = float(masses.sum())
    if not np.all(np.isfinite(masses)) or np.any(masses < 0):
        return "pdf is negative or not finite in some cell"
    if pdf_integral > 1.0 + integral_tol:
        return f"pdf integrates to {pdf_integral:.6f} > 1 over the hemisphere"
    if n_valid == 0:
        return "no valid sample"
    variance = max(valid_fraction * (1.0 - valid_fraction), 1.0 / n_samples)
    binomial_se = math.sqrt(variance / n_samples)
    if abs(pdf_integral - valid_fraction) > integral_tol + 5.0 * binomial_se:
        return (
            f"pdf integral {pdf_integral:.6f} differs from the valid-sample fraction "
            f"{valid_fraction:.6f}"
        )
    # Samples where the pdf claims (almost) nothing: the sampler leaves the pdf's support.
    stray = observed[masses < 1e-8].sum()
    if stray > max(1e-5 * n_samples, 5):
        return f"{int(stray)} samples fell in cells with expected count ~0"
    return ""


class _Cells(NamedTuple):
    """Observed and expected counts of the cells after pooling, and how many cells were pooled."""

    observed: np.ndarray
    expected: np.ndarray
    n_pooled: int


def _pooled(obs: np.ndarray, exp: np.ndarray) -> _Cells:
    """Pool every cell with an expected count below 5 into one cell.

    Cells are taken in order of increasing expectation; if the pooled cell is still below 5, it
    keeps absorbing the next-sparsest cells until it reaches 5 (or nothing is left).
    """
    order_idx = np.argsort(exp, kind="stable")
    obs, exp = obs[order_idx], exp[order_idx]
    n_pool = int(np.searchsorted(exp, 5.0, side="left"))
    if n_pool and exp[:n_pool].sum() < 5.0:
        n_pool = min(len(exp), int(np.searchsorted(np.cumsum(exp), 5.0, side="left")) + 1)
    cells_obs = list(obs[n_pool:])
    cells_exp = list(exp[n_pool:])
    if n_pool:
        cells_obs.append(float(obs[:n_pool].sum()))
        cells_exp.append(float(exp[:n_pool].sum()))
    return _Cells(np.asarray(cells_obs), np.asarray(cells_exp), n_pool)


def _pearson(cells: _Cells) -> tuple[float, int, float]:
    """Pearson's statistic, its degrees of freedom (cells - 1) and the chi-square p-value."""
    o, e = cells.observed, cells.expected
    dof = max(len(e) - 1, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        statistic = float(np.sum(np.where(e > 0, (o - e) ** 2 / e, 0.0)))
    from scipy import stats  # lazily: scipy.stats takes a second or more to import

    return statistic, dof, float(stats.chi2.sf(statistic, dof))


def _dump(
    path: Path,
    observed: np.ndarray,
    expected: np.ndarray,
    theta_edges: np.ndarray,
    phi_edges: np.ndarray,
) -> Path:
    """Write the observed / expected histograms and their cell edges to ``path`` (.npz)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        path, observed=observed, expected=expected, theta_edges=theta_edges, phi_edges=phi_edges
    )
    return path


def chi2_test_lobes(lobes: Lobes, wi: np.ndarray, **kwargs: Any) -> Chi2Result:
    """:func:`chi2_test` of ``tm_core.bsdf.sample`` against ``tm_core.bsdf.pdf`` for one ``wi``.

    ``lobes`` must have an empty batch shape (one incident direction ``wi``, shape (3,)); keyword
    arguments go to :func:`chi2_test`.
    """
    from tm_core import bsdf

    wi = np.asarray(wi, dtype=float).reshape(3)
    if np.shape(lobes.cos_theta_i) != ():
        raise ValueError(f"lobes: expected an empty batch shape, got {np.shape(lobes.cos_theta_i)}")
    kwargs.setdefault("phi0", float(np.arctan2(wi[1], wi[0])))
    return chi2_test(
        lambda u: bsdf.sample(lobes, wi, u).wo,
        lambda wo: bsdf.pdf(lobes, wi, wo),
        **kwargs,
    )
