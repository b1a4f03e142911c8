"""The four flux classes' matrix algebra (``docs/tmx.md`` § Flux classes
and composition): sparse class matrices of
one component, dense (4, 4, ...) products and inverses (batch last), and the top-down adding
pass that gives the lobe energies of the class model.

Classes: ``P`` primary (never scattered by a medium), ``F``, ``B`` the scattered forward and
backward families, ``T`` trapped (light reflected back down by a coat from below). No class feeds
the primary: every class matrix has a zero P row except [P, P], so products are done block-wise
(a scalar P part and a 3x3 part), 39 instead of 64 multiply-adds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tm_core.models.common import Slot, reciprocal

__all__ = ["NC", "B", "ClassMatrices", "F", "P", "T", "class_deltas", "set_entry"]

#: Number of flux classes and their indices.
NC = 4
P, F, B, T = range(NC)

#: A sparse class matrix: {(out class, in class): (2, C or 1, n) entry}, axis 0 = (energy,
#: g-weighted); absent entries are exact zeros. Insertion order is the order of summation in
#: the products below, so it is part of the arithmetic.
Sparse = dict[tuple[int, int], np.ndarray]


@dataclass(eq=False)
class ClassMatrices:
    """Class matrices of one component (sparse): ``R`` light from above reflected up, ``T`` from
    above transmitted down, ``Rp`` from below reflected down, ``Tp`` from below transmitted up.
    ``conductor``: the base, which has only ``R``."""

    R: Sparse = field(default_factory=dict)
    T: Sparse = field(default_factory=dict)
    Rp: Sparse = field(default_factory=dict)
    Tp: Sparse = field(default_factory=dict)
    conductor: bool = False


def set_entry(m: Sparse, out: int, inp: int, e: np.ndarray | float,
              g: np.ndarray | float) -> None:
    """Set entry (out, inp) of ``m`` to energy ``e`` with asymmetry ``g`` (the g-weighted entry
    is e g); (n,) entries (interfaces: achromatic) become (2, 1, n), (C, n) ones (2, C, n)."""
    e, eg = np.broadcast_arrays(np.asarray(e, dtype=float), np.asarray(e, dtype=float) * g)
    st = np.stack([e, eg])
    m[(out, inp)] = st[:, None, :] if st.ndim == 2 else st


def _mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros(np.broadcast_shapes(a.shape, b.shape))
    out[P, P] = a[P, P] * b[P, P]
    out[1:, 1:] = np.einsum("ij...,jk...->ik...", a[1:, 1:], b[1:, 1:])
    out[1:, P] = a[1:, P] * b[P, P] + np.einsum("ij...,j...->i...", a[1:, 1:], b[1:, P])
    return out


def _mv(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    out = np.empty(np.broadcast_shapes(a.shape[1:], v.shape))
    out[P] = a[P, P] * v[P]
    out[1:] = a[1:, P] * v[P] + np.einsum("ij...,j...->i...", a[1:, 1:], v[1:])
    return out


def _inv_i_minus(m: np.ndarray) -> np.ndarray:
    """(I - m)^-1 for class matrices (4, 4, ...): the P block inverts as a scalar and the rest
    as a 3x3 (:func:`_adjugate_inverse`)."""
    out = np.zeros_like(m)
    ipp = reciprocal(1.0 - m[P, P])
    out[P, P] = ipp
    io = _adjugate_inverse(m[1:, 1:])
    out[1:, 1:] = io
    out[1:, P] = np.einsum("ij...,j...->i...", io, m[1:, P]) * ipp
    return out


def _adjugate_inverse(m: np.ndarray) -> np.ndarray:
    """(I - m)^-1 of a (3, 3, ...) block by the adjugate. ``I - m`` is column diagonally dominant
    (energy matrices: non-negative, column sums < 1; g-weighted ones are bounded by them), so the
    determinant is bounded away from 0 except for light trapped forever in a lossless cavity,
    where :func:`reciprocal` floors it."""
    a = -m
    a00, a01, a02 = 1.0 + a[0, 0], a[0, 1], a[0, 2]
    a10, a11, a12 = a[1, 0], 1.0 + a[1, 1], a[1, 2]
    a20, a21, a22 = a[2, 0], a[2, 1], 1.0 + a[2, 2]
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    inv_det = reciprocal(a00 * c00 + a01 * c01 + a02 * c02)
    out = np.empty_like(m)
    out[0, 0] = c00 * inv_det
    out[1, 0] = c01 * inv_det
    out[2, 0] = c02 * inv_det
    out[0, 1] = (a02 * a21 - a01 * a22) * inv_det
    out[1, 1] = (a00 * a22 - a02 * a20) * inv_det
    out[2, 1] = (a01 * a20 - a00 * a21) * inv_det
    out[0, 2] = (a01 * a12 - a02 * a11) * inv_det
    out[1, 2] = (a02 * a10 - a00 * a12) * inv_det
    out[2, 2] = (a00 * a11 - a01 * a10) * inv_det
    return out


def _ds(a: np.ndarray, b: Sparse) -> np.ndarray:
    """dense (4, 4, ...) times sparse."""
    out = np.zeros_like(a)
    for (j, k), v in b.items():
        out[:, k] += a[:, j] * v
    return out


def _sd(a: Sparse, b: np.ndarray) -> np.ndarray:
    """sparse times dense (4, 4, ...) or a vector (4, ...)."""
    out = np.zeros_like(b)
    for (i, j), v in a.items():
        out[i] += v * b[j]
    return out


def class_deltas(cl: list[ClassMatrices | None], slots: list[Slot], n: int,
                 n_ch: int) -> tuple[np.ndarray, np.ndarray]:
    """Top-down adding of the components' class matrices (``None``: a no-component). Returns the
    differences of the cumulative reflectances dR, dRG (L, C, n) for the lobe ``slots`` (the F
    and T classes merged into the forward lobe)."""
    where = {s: i for i, s in enumerate(slots)}
    D = np.zeros((len(slots), 2, n_ch, n))
    shape = (2, n_ch, n)
    eye = np.zeros((NC, NC) + shape)
    for i in range(NC):
        eye[i, i] = 1.0
    Rcol = np.zeros((NC,) + shape)
    Tcol = np.zeros((NC,) + shape)
    Tcol[P] = 1.0
    Rp = np.zeros((NC, NC) + shape)
    Tp = eye.copy()
    prev = np.zeros((3,) + shape)
    first = True  # nothing above yet: R'_0 = 0, so D = I
    for k, c in enumerate(cl):
        if c is None:
            continue
        D1 = eye if first else _inv_i_minus(_ds(Rp, c.R))
        first = False
        v = _mv(D1, Tcol)
        Rcol = Rcol + _mv(Tp, _sd(c.R, v))
        if not c.conductor:
            Y = _mm(D1, _ds(Rp, c.Tp))
            Tcol = _sd(c.T, v)
            Rp = _sd(c.T, Y)
            for key, val in c.Rp.items():
                Rp[key] += val
            TpY = _sd(c.R, Y)
            for key, val in c.Tp.items():
                TpY[key] += val
            Tp = _mm(Tp, TpY)
        cur = np.stack([Rcol[P], Rcol[F] + Rcol[T], Rcol[B]])
        for x in range(3):
            slot = where.get((k, x))
            if slot is not None:
                D[slot] = cur[x] - prev[x]
        prev = cur
    return D[:, 0], D[:, 1]
