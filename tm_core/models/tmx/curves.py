"""The class model's single-scattering curves of a rough dielectric, tabulated over (alpha, eta).

For light arriving from the side of index 1 at a rough (GGX) interface into relative index eta,
on the cosine nodes of ``single.mu_grid()``, four curves (``CURVES``):

* ``r``, ``t``: the single-scattering albedos R_ss, T_ss (``ordinates.ss_albedos`` of
  ``ordinates.vndf_scatter`` with ``N_U`` uniforms per axis);
* ``e``, ``c``: the first-return statistics of a coat (``single.return_statistics``): the
  expectations, over the transmitted single-scattering distribution, of R_ss from below (the
  curve of 1 / eta, interpolated on ``mu_grid()``) and of R_ss times the escape cone.

:func:`node_curves` is the one definition of these curves. The generator
(``scripts/make_interface_curves.py``) evaluates it at the nodes of a grid over
``ALPHA_RANGE`` (log-uniform, ``N_ALPHA``) and eta in [``ETA_LO``, ``ETA_HI``] (log-uniform in
|eta - 1| on each side of 1, ``N_ETA`` nodes each) and packages it; :func:`lookup` interpolates
the 4 x 4 nodes around a query cubically (in log alpha and log |eta - 1|). For eta >= 1 a
node's curves are stored on ``mu_grid()`` itself. For eta < 1 (light from the denser side)
they have a kink at the critical cosine mu_c = sqrt(1 - eta^2), which moves with eta: they are
stored on ``N_LO`` nodes placed relative to it (:func:`lo_nodes`: mu_c in the middle, crowded
on both sides of it), interpolated at equal relative position, and resampled onto
``mu_grid()`` at the query's own mu_c. Outside the grid's range, within ``ETA_GAP`` of
eta = 1 and for eta < 1 below ``LO_ALPHA_MIN`` it returns None and the caller computes the
curves (:func:`node_curves`); the return statistics are read for eta > 1 only (where the class
model uses them) and alpha >= ``RETURN_ALPHA_MIN`` (``single.return_statistics``).
"""

from __future__ import annotations

import warnings
from functools import cache
from importlib import resources

import numpy as np

from tm_core.kernels.ggx import SMOOTH_ALPHA
from tm_core.models import ordinates
from tm_core.models.common import TINY

__all__ = [
    "ALPHA_RANGE",
    "CURVES",
    "ETA_GAP",
    "ETA_HI",
    "ETA_LO",
    "LO_ALPHA_MIN",
    "MU_NODES",
    "N_ALPHA",
    "N_ETA",
    "N_LO",
    "N_U",
    "RETURN_ALPHA_MIN",
    "TABLE_FILE",
    "grid_nodes",
    "lo_nodes",
    "lookup",
    "node_curves",
]

#: Cosine nodes of the curves, those of ``single.mu_grid()`` (which takes them from here).
MU_NODES = 65
#: VNDF uniforms per axis of the quadrature that defines the curves.
N_U = 32
CURVES = ("r", "t", "e", "c")
ALPHA_RANGE = (SMOOTH_ALPHA, 1.0)
#: Below this roughness the table serves R_ss and T_ss but not the return statistics ``e``,
#: ``c``: for a nearly smooth coat the transmitted light lands on the critical-angle step of
#: R_ss from below, and they change faster with alpha and eta than the grid resolves (measured
#: interpolation errors up to 0.04 at alpha 0.02-0.05, 0.4 below; from 0.05 <= 0.0126 over 1500
#: random points, eta > 1).
RETURN_ALPHA_MIN = 0.05
#: Below this roughness the table does not serve eta < 1 (light from the denser side): the
#: near-step of R_ss and T_ss at the critical cosine is then narrower than the nodes follow
#: (measured within +-0.05 of mu_c: 0.021 off at alpha < 3e-3, 0.010 at 0.01-0.02, <= 0.0067
#: from 0.02, where the 32-uniform rule's own error is of that size).
LO_ALPHA_MIN = 0.02
N_ALPHA = 33
ETA_LO, ETA_HI = 0.4, 2.5
#: The table leaves out |eta - 1| < ETA_GAP: at eta = 1 there is no interface (F = 0) while just
#: off it F still rises to 1 at grazing incidence, so the curves change on the scale of
#: |eta - 1| itself there; the eta nodes are log-uniform in |eta - 1| on each side.
ETA_GAP = 0.01
N_ETA = 33
N_LO = 97
TABLE_FILE = "interface_curves.npz"


def _mu_grid() -> np.ndarray:
    return ordinates.curve_nodes(MU_NODES)


def lo_nodes(eta: float) -> np.ndarray:
    """(N_LO,) cosines for eta < 1: mu_c = sqrt(1 - eta^2) at the middle node, each half mapped
    by (1 - cos(pi s)) / 2 (s in [0, 1]), so the nodes crowd at both ends of [0, mu_c] and of
    [mu_c, 1]."""
    mu_c = np.sqrt(max(1.0 - eta * eta, 0.0))
    h = (N_LO - 1) // 2
    s = 0.5 * (1.0 - np.cos(np.pi * np.linspace(0.0, 1.0, h + 1)))
    return np.concatenate([mu_c * s, mu_c + (1.0 - mu_c) * s[1:]])


def node_curves(alpha: float, eta: float, mu: np.ndarray | None = None) -> np.ndarray:
    """(4, M) curves ``CURVES`` at cosines ``mu`` (default ``mu_grid()``), light from the side of
    index 1 into relative index ``eta``: the one definition of the tabulated quantities."""
    grid = _mu_grid()
    mu = grid if mu is None else mu
    _, w_r, yt_z, w_t = ordinates.vndf_scatter(mu, alpha, eta, n_u=N_U)
    below = ordinates.vndf_scatter(grid, alpha, 1.0 / eta, n_u=N_U)[1].sum(axis=1)
    r_b = np.interp(yt_z, grid, below)
    cone = yt_z > np.sqrt(max(1.0 - 1.0 / (eta * eta), 0.0))
    t = w_t.sum(axis=1)
    den = np.maximum(t, TINY)
    return np.stack([w_r.sum(axis=1), t, (w_t * r_b).sum(1) / den, (w_t * r_b * cone).sum(1) / den])


def grid_nodes() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The table's nodes: alpha (N_ALPHA,), and eta (N_ETA,) below 1 (descending from
    1 - ETA_GAP to ETA_LO) and above (ascending from 1 + ETA_GAP to ETA_HI)."""
    alpha = np.geomspace(ALPHA_RANGE[0], ALPHA_RANGE[1], N_ALPHA)
    return (alpha, 1.0 - np.geomspace(ETA_GAP, 1.0 - ETA_LO, N_ETA),
            1.0 + np.geomspace(ETA_GAP, ETA_HI - 1.0, N_ETA))


@cache
def _table() -> dict[str, np.ndarray] | None:
    """The packaged table: ``lo`` (N_ALPHA, N_ETA, 4, N_LO) and ``hi`` (N_ALPHA, N_ETA, 4,
    MU_NODES) as float64, or None when the file is absent (then every call computes)."""
    try:
        ref = resources.files("tm_core.models.tmx") / "data" / TABLE_FILE
        with resources.as_file(ref) as path, np.load(path) as data:
            return {k: np.asarray(data[k], dtype=float) for k in ("lo", "hi")}
    except FileNotFoundError:
        warnings.warn(f"tm_core/models/tmx/data/{TABLE_FILE} is missing: tmx computes every "
                      "curve (slower first calls); regenerate it with "
                      "scripts/make_interface_curves.py", RuntimeWarning, stacklevel=2)
        return None


def _stencil(x: float, lo: float, hi: float, n: int) -> tuple[int, np.ndarray]:
    """First index s and weights (4,) of the cubic Lagrange interpolant through nodes s..s+3 of
    n log-uniform nodes on [lo, hi] at x (the stencil shifted inside at the ends)."""
    u = np.log(x / lo) / np.log(hi / lo) * (n - 1)
    s = int(np.clip(np.floor(u) - 1, 0, n - 4))
    t = u - s
    k = np.arange(4.0)
    w = np.array([np.prod([(t - k[m]) / (k[j] - k[m]) for m in range(4) if m != j])
                  for j in range(4)])
    return s, w


def lookup(alpha: float, eta: float) -> np.ndarray | None:
    """(4, MU_NODES) curves on ``mu_grid()`` interpolated in the table (cubic in log alpha and
    log |eta - 1|), or None where (alpha, eta) is outside its range (or the table is absent)."""
    tab = _table()
    gap = abs(eta - 1.0)
    if (tab is None or not ALPHA_RANGE[0] <= alpha <= ALPHA_RANGE[1]
            or not ETA_LO <= eta <= ETA_HI or gap < ETA_GAP
            or (eta < 1.0 and alpha < LO_ALPHA_MIN)):
        return None
    i, wa = _stencil(alpha, ALPHA_RANGE[0], ALPHA_RANGE[1], N_ALPHA)
    side = "lo" if eta < 1.0 else "hi"
    j, we = _stencil(gap, ETA_GAP, 1.0 - ETA_LO if side == "lo" else ETA_HI - 1.0, N_ETA)
    out = np.einsum("a,e,aecm->cm", wa, we, tab[side][i:i + 4, j:j + 4])
    if side == "lo":
        mu = lo_nodes(eta)
        out = np.stack([np.interp(_mu_grid(), mu, v) for v in out])
    # the cubic may overshoot by ~1e-4 where a curve bends sharply: keep the definition's bounds
    # (R, T >= 0, R + T <= 1, the statistics in [0, 1])
    out = np.clip(out, 0.0, 1.0)
    out[1] = np.minimum(out[1], 1.0 - out[0])
    return out
