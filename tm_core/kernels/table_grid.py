"""Grids, axis coordinates and storage format of the microfacet tables of :mod:`tables`.

Shared by the lookups (:mod:`tm_core.kernels.tables`) and by the generator that computes the
tables (``scripts/make_tables.py``): the domain and shape of every table, the map of each axis
to a grid coordinate in [0, 1] (the grids are uniform in it), the critical-angle warp of the
eta < 1 tables, and the uint16 encoding of the packaged file.

Axes
----
* mu: ``x = sqrt(mu)`` (resolves the Smith drop at mu < alpha);
* alpha: ``y = sqrt(alpha)``; the lookups replace the alpha = 0 node by the exact smooth limit
  at the query point;
* dielectric eta >= 1: ``sqrt(log(eta))``; dielectric eta < 1 and TIR: ``acos(eta)`` (uniform in
  the complement of the critical angle, mu_c = sqrt(1 - eta^2) = sin(acos(eta))) and a
  *critical-angle-relative*, roughness-scaled mu axis (:func:`warp_mu`) that puts mu_c at the
  middle node for every eta and spends half the nodes within a few lobe widths of it, so the
  near-step of FGD and TIR at the critical angle neither smears across the eta axis nor across
  the alpha axis (column j is sampled at mu = unwarp(z, w(alpha_j)); a query blends the alpha
  nodes at the z of its own lobe width, i.e. at equal (mu - mu_c) / w near mu_c). The eta < 1
  FGD table stores the control-variate residual FGD - b(alpha) F(mu) E_ss(mu, alpha)
  (:func:`cv_weight`);
* conductor: ``x = sqrt(mu)``, ``log(eta)`` on [ETA_MIN, ETA_MAX], ``sqrt(kappa / KAPPA_MAX)``
  (grid 49 x 49 x 65 x 49); the lookups replace its kappa = 0 node by the dielectric tables and
  its alpha = 0 node by the exact conductor Fresnel factor. (Between kappa = 0 and the first
  node, 0.00434, alpha = 0 blends the two.)
"""

from __future__ import annotations

import json
from functools import cache
from importlib import resources

import numpy as np

__all__ = [
    "DOMAIN",
    "ETA_MAX",
    "ETA_MIN",
    "FORMAT_VERSION",
    "KAPPA_MAX",
    "MU_C_MAX",
    "QUANT",
    "TABLE_FILE",
    "TABLE_SHAPES",
    "WARP_CORE",
    "axis_nodes",
    "clamp",
    "coordinate",
    "cv_weight",
    "decode",
    "encode",
    "load_tables",
    "lobe_width",
    "unwarp_mu",
    "warp_mu",
]

TABLE_FILE = "microfacet_tables.npz"
FORMAT_VERSION = 6

#: Domain of the inputs (values outside are clamped to these bounds).
ETA_MIN = 0.03
ETA_MAX = 4.0
KAPPA_MAX = 10.0
DOMAIN = {
    "mu": (0.0, 1.0),
    "alpha": (0.0, 1.0),
    "eta": (ETA_MIN, ETA_MAX),
    "kappa": (0.0, KAPPA_MAX),
    "tir_eta": (ETA_MIN, 1.0),
}
#: Largest critical cosine on the grid (eta = ETA_MIN).
MU_C_MAX = float(np.sqrt(1.0 - ETA_MIN**2))

#: Table name -> grid shape. The axes are documented in :func:`axis_nodes`.
TABLE_SHAPES = {
    "gd": (129, 129),  # (mu, alpha)
    "upper": (129, 129),  # (mu, alpha)
    "fgd_hi": (65, 65, 49),  # (mu, alpha, eta in [1, ETA_MAX]), kappa = 0
    "fgd_lo": (65, 49, 41),  # (warped mu, alpha, eta in [ETA_MIN, 1] as acos(eta)), kappa = 0
    "tir": (65, 49, 41),  # (warped mu, alpha, eta in [ETA_MIN, 1] as acos(eta))
    "fgd_cond": (49, 49, 65, 49),  # (mu, alpha, eta in [ETA_MIN, ETA_MAX], kappa)
}

QUANT = 65535.0  # tables are stored as uint16: round((value - lo) / (hi - lo) * QUANT)


def clamp(x, lo, hi):
    """``np.clip(x, lo, hi)`` for float input (NaN propagated; ``hi=None``: no upper bound),
    without np.clip's Python overhead."""
    x = np.maximum(x, lo)
    return x if hi is None else np.minimum(x, hi)


# ---------------------------------------------------------------------------------------------
# Axis mappings: value <-> grid coordinate in [0, 1] (the grid is uniform in the coordinate).


#: Share of the critical-angle warp given to the roughness-scaled core (the rest is the
#: roughness-independent background map).
WARP_CORE = 0.5


def lobe_width(alpha, eta):
    """Spread of wo.z (and wi.h) of a GGX(alpha) lobe at the critical cosine: 2 alpha (eta + alpha).

    (Reflection tilts wo by about 2 alpha; at the critical angle sin(theta) = eta, so wo.z moves by
    2 alpha eta to first order and 2 alpha^2 to second.) Floored at 1e-6.
    """
    return np.maximum(2.0 * np.asarray(alpha, dtype=float) * (np.asarray(eta, dtype=float) + alpha),
                      1e-6)


def cv_weight(alpha):
    """Weight b(alpha) = 1 / (1 + (alpha / 0.05)^2) of the control variate F(mu) E_ss in the
    eta < 1 FGD table: full for nearly smooth lobes (where FGD follows F(mu) and its cusp), fading
    for rough ones (where FGD is smooth and subtracting the cusp would only add structure)."""
    return 1.0 / (1.0 + np.square(np.asarray(alpha, dtype=float) / 0.05))


def warp_mu(mu, mu_c, w):
    """Critical-angle-relative coordinate z in [0, 1] of mu: z(0) = 0, z(mu_c) = 1/2, z(1) = 1.

    A monotone blend of two maps on each side of mu_c (weight ``WARP_CORE`` for the first):

    * a roughness-scaled core ``sqrt(atan(|mu - mu_c| / w) / atan(range / w))``, which spends
      nodes within a few lobe widths ``w`` (:func:`lobe_width`) of mu_c, where FGD and TIR have
      their near-step; there the tables are nearly self-similar in t = (mu - mu_c) / w, so
      interpolating along alpha at fixed z is accurate; the square root makes t quadratic in z at
      mu_c, so the sqrt(t) cusp of the Fresnel factor (in the FGD residual) becomes smooth;
    * a background that covers the whole range: below mu_c ``1 - sqrt(mu / mu_c)`` (nodes
      cluster at mu = 0, where the Smith term drops), above ``(mu - mu_c) / (1 - mu_c)``.

    For mu_c = 0 (eta = 1) the lower half collapses onto mu = 0.

    Parameters
    ----------
    mu, mu_c, w : (...) array_like
        Cosine in [0, 1], critical cosine in [0, 1), lobe width > 0 (broadcast).
    """
    mu, mu_c, w = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (mu, mu_c, w)))
    lam = WARP_CORE
    with np.errstate(divide="ignore", invalid="ignore"):
        d_lo = clamp(mu_c - mu, 0.0, None)
        core_lo = np.sqrt(np.arctan(d_lo / w) / np.arctan(mu_c / w))
        back_lo = 1.0 - np.sqrt(clamp(mu / mu_c, 0.0, 1.0))
        lo = 0.5 - 0.5 * (lam * core_lo + (1.0 - lam) * back_lo)
        d_hi = clamp(mu - mu_c, 0.0, None)
        core_hi = np.sqrt(np.arctan(d_hi / w) / np.arctan((1.0 - mu_c) / w))
        back_hi = clamp(d_hi / (1.0 - mu_c), 0.0, 1.0)
        hi = 0.5 + 0.5 * (lam * core_hi + (1.0 - lam) * back_hi)
    lo = np.where(mu_c > 0, lo, 0.5)
    return clamp(np.where(mu < mu_c, lo, hi), 0.0, 1.0)


def unwarp_mu(z, mu_c, w, iterations=64):
    """Inverse of :func:`warp_mu` by bisection (used by the table generator and the tests)."""
    z, mu_c, w = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (z, mu_c, w)))
    lo = np.where(z < 0.5, 0.0, mu_c)
    hi = np.where(z < 0.5, mu_c, 1.0)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        below = warp_mu(mid, mu_c, w) < z
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    out = 0.5 * (lo + hi)
    out = np.where(z <= 0.0, 0.0, np.where(z >= 1.0, 1.0, out))
    return np.where(z == 0.5, mu_c, out)


def coordinate(name: str, v):
    """Grid coordinate in [0, 1] of value ``v`` on axis ``name`` (values clamped)."""
    v = np.asarray(v, dtype=float)
    if name == "mu":
        return np.sqrt(clamp(v, 0.0, 1.0))
    if name == "alpha":
        return np.sqrt(clamp(v, 0.0, 1.0))
    if name == "eta_hi":
        return np.sqrt(np.log(clamp(v, 1.0, ETA_MAX)) / np.log(ETA_MAX))
    if name == "eta_lo":
        return np.arccos(clamp(v, ETA_MIN, 1.0)) / np.arccos(ETA_MIN)
    if name == "eta_cond":
        return np.log(clamp(v, ETA_MIN, ETA_MAX) / ETA_MIN) / np.log(ETA_MAX / ETA_MIN)
    if name == "kappa":
        return np.sqrt(clamp(v, 0.0, KAPPA_MAX) / KAPPA_MAX)
    raise KeyError(name)


def axis_nodes(name: str, n: int) -> np.ndarray:
    """The n node values of axis ``name`` (inverse of the coordinate map on a uniform grid).

    Axes: ``mu`` (x = sqrt mu), ``alpha`` (sqrt), ``eta_hi`` (sqrt(log eta) on [1, ETA_MAX]:
    near eta = 1 the grazing Fresnel rise has width sqrt(eta^2 - 1)),
    ``eta_lo`` (uniform in acos(eta) on [ETA_MIN, 1]; acos(eta) is the complement of the critical
    angle, so mu_c = sin of it), ``eta_cond`` (log eta on [ETA_MIN, ETA_MAX]),
    ``kappa`` (sqrt(kappa / KAPPA_MAX)), ``warp`` (coordinate s of :func:`warp_mu`).
    """
    s = np.linspace(0.0, 1.0, n)
    if name in ("mu", "alpha"):
        return s * s
    if name == "eta_hi":
        return ETA_MAX ** (s * s)
    if name == "eta_lo":
        return np.cos(s * np.arccos(ETA_MIN))
    if name == "eta_cond":
        return ETA_MIN * (ETA_MAX / ETA_MIN) ** s
    if name == "kappa":
        return KAPPA_MAX * s * s
    if name == "warp":
        return s
    raise KeyError(name)


# ---------------------------------------------------------------------------------------------
# Data


def encode(table, lo, hi):
    """Quantise values in [lo, hi] to uint16, difference along axis 0 (mod 2^16) and split the
    high and low bytes into two planes: smooth tables then deflate 2-3x better.

    Returns a (2,) + table.shape uint8 array; :func:`decode` inverts it exactly.
    """
    q = np.round((clamp(table, lo, hi) - lo) / (hi - lo) * QUANT).astype(np.int64)
    d = (np.diff(q, axis=0, prepend=0) % 65536).astype("<u2")
    return np.ascontiguousarray(np.stack([d >> 8, d & 0xFF]).astype(np.uint8))


def decode(planes, lo, hi):
    """Inverse of :func:`encode`: float64 values."""
    d = (planes[0].astype(np.uint16) << 8) | planes[1].astype(np.uint16)
    q = np.cumsum(d, axis=0, dtype=np.uint16)  # wraps mod 2^16, undoing the difference
    return lo + (hi - lo) * (q.astype(np.float64) / QUANT)


@cache
def load_tables() -> dict[str, np.ndarray]:
    """The packaged tables as float64 arrays (read once, cached; read-only).

    ``fgd_lo`` holds the residual FGD - b(alpha) F(mu) E_ss (see :func:`cv_weight`), in [-1, 1].
    """
    ref = resources.files("tm_core.kernels").joinpath("data", TABLE_FILE)
    with ref.open("rb") as fh, np.load(fh, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        if meta.get("version") != FORMAT_VERSION:
            raise RuntimeError(f"{TABLE_FILE}: format version {meta.get('version')} != "
                               f"{FORMAT_VERSION}; run `python scripts/make_tables.py`")
        out = {}
        for name, shape in TABLE_SHAPES.items():
            a = z[name]
            if a.shape != (2, *shape):
                raise RuntimeError(f"{TABLE_FILE}: table {name} has shape {a.shape[1:]}, expected "
                                   f"{shape}; run `python scripts/make_tables.py`")
            lo, hi = meta["range"][name]
            t = decode(a, lo, hi)
            t.setflags(write=False)
            out[name] = t
    return out
