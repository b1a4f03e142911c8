"""Numeric guards shared by every part of tm_core: one definition each.

``TINY`` floors a denominator (or an argument of a logarithm) that may be exactly zero: a mirror
direction at grazing, a lossless closed loop, a zero-length vector. It is far below any value
that the models compute for a physical stack and above the smallest normal double (2.2e-308),
so that ``1 / TINY = 1e300`` stays finite and a floored quotient never becomes inf or NaN.
"""

from __future__ import annotations

from functools import cache

import numpy as np

__all__ = ["TINY", "gauss_legendre"]

#: The floor of a denominator that may be exactly zero (see the module docstring).
TINY = 1e-300


@cache
def gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``numpy.polynomial.legendre.leggauss(n)`` (nodes, weights on [-1, 1]), read-only, computed
    once per ``n`` per process: constants (an eigenvalue problem of 0.25 ms at n = 16, which a
    new stack's ordinate grid would otherwise pay; the few sizes used hold a few KB), so not
    under tm_core's cache budget, and not cleared by ``tm_core.clear_caches``."""
    x, w = np.polynomial.legendre.leggauss(n)
    for a in (x, w):
        a.setflags(write=False)
    return x, w
