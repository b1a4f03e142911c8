"""Numeric guards shared by every part of tm_core: one definition each.

``TINY`` floors a denominator (or an argument of a logarithm) that may be exactly zero: a mirror
direction at grazing, a lossless closed loop, a zero-length vector. It is far below any value
that the models compute for a physical stack and above the smallest normal double (2.2e-308),
so that ``1 / TINY = 1e300`` stays finite and a floored quotient never becomes inf or NaN.
"""

from __future__ import annotations

__all__ = ["TINY"]

#: The floor of a denominator that may be exactly zero (see the module docstring).
TINY = 1e-300
