"""Test oracle of the transfer form (``tm_core.models.transfer.BlockMatrix``): the product of
scaled five-block transfer matrices, the reflectance extraction from a cumulative transfer
matrix, and the dense 6x6 matrix. The package computes reflectances in the scattering (adding)
form; these reproduce the transfer-matrix route of ``docs/tm6.md`` § Transfer form and scattering
form, against which tests/tm_core/test_transfer.py and test_tm6.py check both.

The scaled representation: a :class:`BlockMatrix` stores its P-columns (blocks P, C, E) times
exp(-kP) and its F/B-columns (blocks X, Y) times exp(-kF). Every reflectance is homogeneous of
degree 0 in each column group separately, so :func:`reflectances` works on the stored blocks
directly; the scales only enter the products (:func:`matmul`), where the mixing terms carry
exp(kF - max(kP, kF)) factors (<= 1: terms that underflow are negligible).
"""

from __future__ import annotations

import numpy as np

from tm_core.models.common import TINY, ratio
from tm_core.models.transfer import BlockMatrix, Entry, Mat2, entry_add, entry_mul

__all__ = ["entries", "matmul", "normalized", "reflectances", "to_dense"]


def _mm(m: Mat2 | None, n: Mat2 | None) -> Mat2 | None:
    """2x2 product with structural zeros (a ``None`` block is the zero block)."""
    if m is None or n is None:
        return None
    a, b, c, d = m
    e, f, g, h = n
    return (
        entry_add(entry_mul(a, e), entry_mul(b, g)),
        entry_add(entry_mul(a, f), entry_mul(b, h)),
        entry_add(entry_mul(c, e), entry_mul(d, g)),
        entry_add(entry_mul(c, f), entry_mul(d, h)),
    )


def _madd(m: Mat2 | None, n: Mat2 | None) -> Mat2 | None:
    if m is None:
        return n
    if n is None:
        return m
    return (entry_add(m[0], n[0]), entry_add(m[1], n[1]), entry_add(m[2], n[2]),
            entry_add(m[3], n[3]))


def _mscale(m: Mat2 | None, s: np.ndarray) -> Mat2 | None:
    if m is None:
        return None
    return (entry_mul(m[0], s), entry_mul(m[1], s), entry_mul(m[2], s), entry_mul(m[3], s))


def entries(*blocks: Mat2 | None) -> list[np.ndarray]:
    return [e for b in blocks if b is not None for e in b if e is not None]


def _maxabs(*blocks: Mat2 | None) -> np.ndarray:
    out: np.ndarray | None = None
    for e in entries(*blocks):
        a = np.abs(e)
        out = a if out is None else np.maximum(out, a)
    assert out is not None  # a P block or an X block always exists
    return out


def normalized(m: BlockMatrix) -> BlockMatrix:
        """The same matrix with each column group rescaled to max |entry| = 1 (0 blocks stay)."""
        n1 = _maxabs(m.P, m.C, m.E)
        n2 = _maxabs(m.X, m.Y)
        # A group can only vanish through (near-)total underflow; keep its scale then.
        n1 = np.where(n1 > TINY, n1, 1.0)
        n2 = np.where(n2 > TINY, n2, 1.0)
        s1, s2 = 1.0 / n1, 1.0 / n2
        return BlockMatrix(
            _mscale(m.P, s1),  # type: ignore[arg-type]  # P is never None, nor its scaling
            _mscale(m.C, s1),
            _mscale(m.E, s1),
            _mscale(m.X, s2),  # type: ignore[arg-type]  # X is never None, nor its scaling
            _mscale(m.Y, s2),
            m.kP + np.log(n1),
            m.kF + np.log(n2),
        )




def matmul(m: BlockMatrix, n: BlockMatrix, normalize: bool = True) -> BlockMatrix:
    """The product ``m @ n`` (``m`` above ``n``: right-multiplication composes top to bottom).

    Block rule: ``P = Pm Pn``, ``C = Cm Pn + Xm Cn + Ym En``, ``E = Em Pn + Ym Cn + Xm En``,
    ``X = Xm Xn + Ym Yn``, ``Y = Xm Yn + Ym Xn``. With ``normalize`` the result is renormalised
    (:func:`normalized`). Skipping it is safe for a few products of interface
    matrices, whose stored entries are bounded by 1 (each product grows them by at most 2).
    """
    mixing = n.C is not None or n.E is not None
    if mixing:
        # The weights are per-element scalars, so they scale the (sparser) right-hand blocks.
        k = np.maximum(m.kP, m.kF)
        w1 = np.exp(m.kP - k)  # <= 1
        w2 = np.exp(m.kF - k)  # <= 1
        nP, nC, nE = _mscale(n.P, w1), _mscale(n.C, w2), _mscale(n.E, w2)
        P = _mm(m.P, nP)
        C = _madd(_mm(m.C, nP), _madd(_mm(m.X, nC), _mm(m.Y, nE)))
        E = _madd(_mm(m.E, nP), _madd(_mm(m.Y, nC), _mm(m.X, nE)))
        kP = k + n.kP
    else:
        P, C, E = _mm(m.P, n.P), _mm(m.C, n.P), _mm(m.E, n.P)
        kP = m.kP + n.kP
    X = _madd(_mm(m.X, n.X), _mm(m.Y, n.Y))
    Y = _madd(_mm(m.X, n.Y), _mm(m.Y, n.X))
    # products of the never-None P and X blocks are not None
    out = BlockMatrix(P, C, E, X, Y, kP, m.kF + n.kF)  # type: ignore[arg-type]
    return normalized(out) if normalize else out


def _val(e: Entry) -> np.ndarray | float:
    return 0.0 if e is None else e


def _collapse(z: Mat2 | None,
              rho: np.ndarray | None) -> tuple[np.ndarray | float, np.ndarray | float]:
    """``Z (1, rho)^T``: the (down, up) rows of a block under a substrate of reflectance rho."""
    if z is None:
        return 0.0, 0.0
    a, b, c, d = (_val(e) for e in z)
    if rho is None:
        return a, c
    return a + b * rho, c + d * rho


def reflectances(
    m: BlockMatrix | None, rho: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reflectances (R_P, R_F, R_B) of a (partial) stack for incident (P, F, B)_dn = (1, 0, 0):
    the boundary conditions (P, F, B)_dn = (1, 0, 0) at the top and ups = rho * downs at the
    bottom (no upward flux without a substrate), solved on the cumulative transfer matrix.

    Parameters
    ----------
    m : BlockMatrix or None   cumulative matrix of the stack (None: no component, identity)
    rho : (..., C) or None    substrate reflectance (None: no substrate, no upward flux below)

    Returns
    -------
    R_P, R_F, R_B : (..., C) ndarrays (broadcast shapes; 0 where a division is degenerate).
    Ill-conditioned inputs (see tm6's RG_BOUND) may give non-finite values; no
    floating-point warnings are raised for them.
    """
    if m is None:
        rp = np.asarray(0.0 if rho is None else rho, dtype=float)
        return rp, np.zeros_like(rp), np.zeros_like(rp)
    with np.errstate(over="ignore", invalid="ignore"):
        return _reflectances(m, rho)


def _reflectances(
    m: BlockMatrix, rho: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p1, p2 = _collapse(m.P, rho)
    if m.C is None and m.E is None and m.Y is None:  # no medium above: only the primary
        r_p = p2 * ratio(np.ones_like(np.asarray(p1, dtype=float)), p1)
        return r_p, np.zeros_like(r_p), np.zeros_like(r_p)
    c1, c2 = _collapse(m.C, rho)
    e1, e2 = _collapse(m.E, rho)
    x1, x2 = _collapse(m.X, rho)
    y1, y2 = _collapse(m.Y, rho)
    p = ratio(np.ones_like(np.asarray(p1, dtype=float)), p1)
    delta = (np.asarray(x1) - y1) * (np.asarray(x1) + y1)
    f = ratio(p * (y1 * e1 - x1 * c1), delta)
    b = ratio(p * (y1 * c1 - x1 * e1), delta)
    r_p = p2 * p
    r_f = c2 * p + x2 * f + y2 * b
    r_b = e2 * p + y2 * f + x2 * b
    shape = np.broadcast_shapes(np.shape(r_p), np.shape(r_f), np.shape(r_b))
    return (np.broadcast_to(r_p, shape), np.broadcast_to(r_f, shape), np.broadcast_to(r_b, shape))


def to_dense(m: BlockMatrix) -> np.ndarray:
    """The true (unscaled) 6x6 matrix, (..., 6, 6). For tests and cross-checks only: it overflows
    for thick stacks, which is why the algebra above never forms it."""
    s1, s2 = np.exp(m.kP), np.exp(m.kF)
    shape = np.broadcast_shapes(*(np.shape(e) for e in entries(m.P, m.C, m.E, m.X, m.Y)), s1.shape)
    out = np.zeros((*shape, 6, 6))

    def put(block: Mat2 | None, row: int, col: int, s: np.ndarray) -> None:
        if block is None:
            return
        for k, e in enumerate(block):
            if e is not None:
                out[..., row + k // 2, col + k % 2] = e * s

    put(m.P, 0, 0, s1)
    put(m.C, 2, 0, s1)
    put(m.E, 4, 0, s1)
    put(m.X, 2, 2, s2)
    put(m.X, 4, 4, s2)
    put(m.Y, 2, 4, s2)
    put(m.Y, 4, 2, s2)
    return out
